"""Writing a run's results into an output folder (``controller.outdir`` makes it safe and atomic).

``hcm run`` streams ``timeseries.csv`` as it goes (``cosim.recorder.StreamingRecorder``), or, a run short enough to
keep whole, has its recorder write it here; ``write_results`` adds the summary, the plot and the CAN log, and writes
the time series too when the run kept it in memory.
"""

import csv
import json
import math
import shutil
from pathlib import Path

import numpy as np

from cosim.errors import NumericalError
from cosim.recorder import format_rows


def write_results(folder, result, plot=True, before_summary=None):
    """Write timeseries.csv (unless streamed), plot.png, the CAN log and, last, summary.json into ``folder``.

    ``plot``: True draws it here, False leaves it out, or a ``cosim.plot_worker.PlotWorker``, which draws while the
    rest is written (the time series, the CAN log) and an error estimate the run left to do
    (``RunResult.complete_estimate``) is made here.
    ``before_summary(summary)``: called just before summary.json is written (the whole run's timing,
    ``cosim.timing.finish``).
    """
    folder = Path(folder)
    worker = None if plot is True or plot is False else plot
    if worker is not None:
        worker.start_drawing(folder / "plot.png", result)
    if not result.streamed:
        write_timeseries(folder / "timeseries.csv", result.time, result.columns)
    elif getattr(result, "pending_csv", None) is not None:
        result.pending_csv()
    if getattr(result, "can_log", None):
        shutil.copyfile(result.can_log, folder / Path(result.can_log).name)
    if getattr(result, "pending_estimate", None) is not None:
        result.complete_estimate()
    if worker is not None:
        worker.finish_drawing(folder / "plot.png", result)
    elif plot:
        from cosim.plot import plot_run
        plot_run(folder / "plot.png", result)
    if before_summary is not None:
        before_summary(result.summary)
    write_json(folder / "summary.json", result.summary)
    return folder


def column_name(name, unit):
    return name if unit == "1" else f"{name}_{unit.replace('/', '_per_')}"


def write_timeseries(path, t, columns):
    """CSV with SI columns; each header names its unit (``chamber_pressure_Pa``; dimensionless ones bare)."""
    names = ["time_s"] + [column_name(n, u) for n, (u, _) in columns.items()]
    block = np.array([np.asarray(v, dtype=float) for _, v in columns.values()]).T.reshape(len(t), len(columns))
    with open(path, "w", newline="", encoding="utf-8") as f:
        csv.writer(f).writerow(names)
        f.write(format_rows(np.asarray(t, dtype=float), block))


def write_json(path, data):
    def check(obj, where):
        if isinstance(obj, float) and not math.isfinite(obj):
            raise NumericalError(f"summary {where} = {obj} is not finite: the run blew up; nothing written")
        if isinstance(obj, dict):
            for k, v in obj.items():
                check(v, f"{where}.{k}" if where else k)
        elif isinstance(obj, (list, tuple)):
            for i, v in enumerate(obj):
                check(v, f"{where}[{i}]")
    check(data, "")
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=2, allow_nan=False)
        f.write("\n")
