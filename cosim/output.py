"""Writing a run's results atomically: everything goes to a temporary sibling directory that replaces DIR at the end.

A run that fails before ``write_results`` returns leaves DIR as it was (absent, or the previous results).
"""

import csv
import json
import math
import os
import shutil
import tempfile
from pathlib import Path

from cosim.errors import ConfigError


def write_results(out_dir, result, extra_files=()):
    """Write timeseries.csv, summary.json and plot.png (and ``extra_files``: (name, writer(path))) into out_dir."""
    out_dir = Path(out_dir)
    parent = out_dir.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=parent))
    except OSError as exc:
        raise ConfigError(f"--out {out_dir}: cannot create the output directory ({exc.strerror})") from None
    try:
        write_timeseries(tmp / "timeseries.csv", result.time, result.columns)
        write_json(tmp / "summary.json", result.summary)
        from cosim.plot import plot_run
        plot_run(tmp / "plot.png", result)
        if getattr(result, "can_log", None):
            shutil.copyfile(result.can_log, tmp / Path(result.can_log).name)
        for name, writer in extra_files:
            writer(tmp / name)
        if out_dir.exists():
            shutil.rmtree(out_dir)
        os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def column_name(name, unit):
    return name if unit == "1" else f"{name}_{unit.replace('/', '_per_')}"


def write_timeseries(path, t, columns):
    """CSV with SI columns; each header names its unit (``chamber_pressure_Pa``; dimensionless ones bare)."""
    names = ["time_s"] + [column_name(n, u) for n, (u, _) in columns.items()]
    arrays = [t] + [v for _, v in columns.values()]
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(names)
        for row in zip(*arrays):
            w.writerow([f"{x:.12g}" for x in row])


def write_json(path, data):
    def check(obj, where):
        if isinstance(obj, float) and not math.isfinite(obj):
            raise ValueError(f"summary {where} = {obj} is not finite")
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
