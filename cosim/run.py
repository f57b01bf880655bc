"""Run a scene: build only the blocks it names, wire them in a diagram, step the master, analyse the result.

``run_scene(scene)`` returns a :class:`RunResult` (time series in SI and the summary dict); writing files is
``cosim.output``'s job, so a run that fails writes nothing.
"""

import functools
import tempfile
import time
from dataclasses import dataclass

import numpy as np

from cosim import budget, collector
from cosim.blocks import PythonBlock
from cosim.errors import ConfigError, NumericalError, SceneError
from cosim.master import Diagram, Master, MasterSettings
from cosim.output import column_name
from cosim.progress import Progress, mode_for, notice_compilation
from cosim.schedule import Schedule
from cosim.summary import absent_signals, static_reference, summarize  # noqa: F401 (re-exported)
from plant_models import signals
from plant_models.errors import PlantNumericalError
from plant_models.signals import INPUTS


@dataclass
class RunResult:
    time: np.ndarray          # s
    columns: dict             # name -> (unit, array), SI
    summary: dict
    scene: object
    can_log: str = None       # the CAN log written during the run (a temporary file until write_results)
    _log_dir: object = None   # keeps that temporary directory alive
    plot: tuple = None        # (time, columns) for the plot when ``columns`` holds only what the summary needs
    streamed: bool = False    # timeseries.csv is the recorder's to write (cosim.recorder.StreamingRecorder): as the
    #                           run went, or, for a short run it held back, by write_held (``pending_csv``)
    pending_estimate: object = None   # the error estimate still to make (run_scene(..., estimate_later=True))
    estimate_waited_s: float = 0.0    # how long complete_estimate took
    pending_csv: object = None        # writes the time series a recorder held back (StreamingRecorder.write_held)

    def complete_estimate(self):
        """Make the error estimate run_scene left to do and put it in the summary (``numerics.error_estimate``;
        ``run.error_estimate_s`` is then its time). Raises NumericalError when the twin fails."""
        if self.pending_estimate is not None:
            wall0 = time.perf_counter()
            estimate, self.pending_estimate = self.pending_estimate(), None
            self.estimate_waited_s = time.perf_counter() - wall0
            self.summary["numerics"]["error_estimate"] = estimate
            self.summary["run"]["error_estimate_s"] = self.estimate_waited_s
        return self.summary


def build_plant_block(scene, numerics, workdir):
    """The plant as a block: GripperPlant in process, or GripperPlant.fmu built from the same code (kept in the
    bench's cache, cosim.fmu.cached_fmu; built into ``workdir()``, a folder made on demand, where the cache cannot
    be written)."""
    if scene.plant == "fmu":
        from cosim.plant_fmu import build_fmu, cached_fmu, plant_fmu_block
        fmu = cached_fmu(scene.finger) or build_fmu(workdir(), finger=scene.finger)
        return plant_fmu_block(fmu, params=scene.params, numerics=numerics,
                               chain=scene.chain if scene.finger == "pymunk" else None,
                               payload=scene.payload, table=scene.table, lift=scene.lift)
    return PythonBlock("plant", build_plant(scene, numerics))


def build_plant(scene, numerics):
    """The in-process plant of the scene: GripperPlant with the scene's finger plugged in, or the plant a numerics
    brings (``numerics.build_plant``: the scipy baseline, cosim.baseline)."""
    if hasattr(numerics, "build_plant"):
        return numerics.build_plant(scene)
    if scene.finger == "pymunk":
        from plant_models.gripper_pymunk import PymunkGripperPlant
        return PymunkGripperPlant(scene.params, numerics, scene.chain, scene.payload, scene.table, scene.lift,
                                  pull=scene.pull, drive=scene.drive, descend=scene.descend)
    from plant_models.gripper import GripperPlant
    return GripperPlant(scene.params, numerics)


def run_scene(scene, progress=None, recorder=None, estimate_later=False):
    """Simulate a validated scene; raises NumericalError (nothing written) when the integration fails.

    With ``scene.error_estimate`` a twin at finer numerics estimates the run's numerical error
    (``summary.numerics.error_estimate``, cosim.error_estimate, docs/numerics.md). ``summary.run`` gets
    ``simulate_s`` and ``error_estimate_s`` (wall, s); the writer adds the rest of the whole run's timing
    (cosim.output). ``progress``: None shows it (a bar on a terminal, a line every few seconds off one), False
    not. ``recorder``: a ``cosim.recorder`` recorder for the run's rows (default: all in memory); a streaming one
    writes timeseries.csv as the run goes. ``estimate_later``: a reduced-order scene's estimate (a replay, no
    progress to show) is left for the writer to make (``RunResult.complete_estimate``) once it has handed the plot
    to its worker process: the two then go on at once.
    """
    budget.check(scene)
    mode = mode_for(progress)
    if mode is not None:
        notice_compilation()
    log_dir = tempfile.TemporaryDirectory(prefix="hcm-can-") if scene.can is not None else None
    can_log = None if log_dir is None else f"{log_dir.name}/{scene.can.log}"
    then = "then the error estimate" if scene.error_estimate else ""
    twin = None
    if twin_beside(scene):
        from cosim.error_estimate import schedule_twin
        twin = schedule_twin(scene)            # beside the run: its commands are the schedule's
    t, columns, wall, cpu, stats, can_summary, plot = _simulate(scene, scene.numerics, mode, "run", can_log,
                                                                recorder, then, twin and twin.start)
    summary = summarize(scene, t, columns, wall, cpu, stats, scene.numerics)
    if can_summary is not None:
        summary["can"] = can_summary
        summary["cycles"] = can_cycles(scene, t, columns)
    est_s, pending = 0.0, None
    if scene.error_estimate and estimate_later and scene.finger == "rom":
        pending = functools.partial(estimate_error, scene, t, columns, summary, None, twin)
    elif scene.error_estimate:
        wall0 = time.perf_counter()
        summary["numerics"]["error_estimate"] = estimate_error(scene, t, columns, summary, mode, twin)
        est_s = time.perf_counter() - wall0
    summary["run"].update(simulate_s=wall, error_estimate_s=est_s)
    streamed = recorder is not None and recorder.path is not None
    pending_csv = recorder.write_held if streamed and getattr(recorder, "held", False) else None
    return RunResult(t, columns, summary, scene, can_log, log_dir, plot, streamed, pending, pending_csv=pending_csv)


def load_code(scene, progress=None):
    """Load the compiled kernels a run of ``scene`` calls in process, without running them
    (``GripperPlant.load_code``): the plant's steps (a schedule's run takes many in one call, the master steps a CAN
    scene's point by point) and, with the error estimate on, its twin's replay. ``hcm run`` does it as it imports its
    modules, in its start-up (``startup_s``), while the plot worker imports matplotlib beside it. A scene whose plant
    runs no such kernel (the pymunk fingers, the scipy baseline) loads nothing here. On this code's first
    run on a machine they are compiled here: ``progress`` as for ``run_scene`` (not False: that is said first)."""
    if scene.finger != "rom" or hasattr(scene.numerics, "build_plant"):
        return
    if mode_for(progress) is not None:
        notice_compilation()
    # the master steps a schedule's in-process plant many points a call; a CAN scene's one point a call, and an FMU
    # one fmi2DoStep a point, whose slave runs this process's plant_models (docs/fmu.md)
    many = scene.can is None and scene.plant != "fmu"
    build_plant(scene, scene.numerics).load_code(many=many, replay=bool(scene.error_estimate))


def twin_beside(scene):
    """Whether ``run_scene`` integrates the error estimate's twin in a thread beside the run: a schedule-driven
    reduced-order scene with the estimate on (its commands are known before the run). The run and its twin then
    keep both cores busy."""
    return bool(scene.error_estimate) and scene.finger == "rom" and scene.can is None


def can_cycles(scene, t, columns):
    """summary["cycles"] of a CAN scene: one entry per GRASP its bench sent (cosim/cycles.py)."""
    from cosim.can_scene import FIRMWARE_STATE
    from cosim.cycles import cycles

    signals = {k: v for k, (_, v) in columns.items()}
    return cycles(t, signals, scene.can.schedule, static_reference(scene).gap_leave, FIRMWARE_STATE)


def estimate_error(scene, t, columns, summary, mode=None, twin=None):
    """The run's numerical error (cosim.error_estimate): the replay twin (``twin``: one started beside the run), or
    the pymunk fingers' windowed twin."""
    from cosim import error_estimate as ee

    try:
        if scene.finger == "pymunk":
            def simulate(twin_scene, numerics):
                t2, cols2, wall2, cpu2, stats2, _, _ = _simulate(twin_scene, numerics, mode, "error estimate")
                return t2, cols2, summarize(twin_scene, t2, cols2, wall2, cpu2, stats2, numerics)
            return ee.pymunk_estimate(scene, t, columns, summary, simulate)
        return ee.replay_estimate(scene, t, columns, summary, [n for n in INPUTS if n in columns], twin)
    except PlantNumericalError as exc:
        raise NumericalError(f"{scene.path}: the error estimate's twin run failed: {exc}") from exc


def _simulate(scene, numerics, progress, label, can_log=None, recorder=None, then="", start_beside=None):
    """One pass of the scene with the given numerics:
    (time, columns, wall s, cpu s, plant statistics, can summary, plot series or None).

    A scene with [can] gets the firmware, bench and bus blocks (cosim.can_scene) driving the plant's valves;
    otherwise the [[commands]] schedule drives them. ``can_log``: path of the CAN log to write. ``progress``: None,
    or the progress mode ("bar", "lines"). ``recorder``: where the rows go (default: memory). ``start_beside()``:
    called first, inside the pass's time (run_scene starts the error estimate's twin there: its preparation is Python
    and holds the GIL, its integration does not, and runs on the second core while this builds the run's plant).
    """
    wall0, cpu0 = time.perf_counter(), time.process_time()      # the blocks' building (an FMU's, numba's) included
    if start_beside is not None:
        start_beside()
    diagram = Diagram()
    workdirs = []            # a folder to build the FMU in, made only when the cache cannot serve it

    def workdir():
        workdirs.append(tempfile.TemporaryDirectory(prefix="hcm-fmu-"))
        return workdirs[-1].name
    plant = diagram.add(build_plant_block(scene, numerics, workdir))
    can_blocks, order = None, None
    if scene.can is not None:
        from cosim.can_scene import CanBlocks
        can_blocks = CanBlocks(scene.can, diagram, can_log)
        source, order = "firmware", list(CanBlocks.ORDER)
    else:
        diagram.add(PythonBlock("schedule", Schedule(scene.commands, INPUTS, signals.INPUT_START)))
        for name in INPUTS:
            diagram.connect(f"schedule.{name}", f"plant.{name}")
        source = "schedule"
    bar = None
    if progress:
        bar = Progress(scene.duration, label, progress, recorder=recorder, then=then,
                       ends="at the pull-out" if ends_at_pull_out(scene) else "")
        diagram.add(PythonBlock("progress", bar))
        order = order and order + ["progress"]
    absent = absent_signals(scene)
    standard = {s.name for s in signals.SIGNALS if s.recorded}
    recorded = [n for n in plant.outputs if n in standard and n not in absent]
    driven = [n for n in INPUTS if n in diagram.blocks[source].outputs and n not in absent]
    record = [f"plant.{n}" for n in recorded] + [f"{source}.{n}" for n in driven]
    record += ["firmware.firmware_state"] if can_blocks else []
    extra = [name for name in scene.record if name not in record]
    record += extra
    layout = _layout(diagram, record)
    if recorder is not None:
        recorder.header = {name: column_name(col, unit) for name, col, unit in layout}
        if getattr(recorder, "on_columns", None) is not None:
            recorder.on_columns([col for _, col, _ in layout])
    settings = MasterSettings(step=scene.macro_step, stop_time=scene.duration, record=record,
                              gauss_seidel_order=tuple(order) if order else None)
    can_summary = None
    try:
        try:
            master = Master(diagram, settings)
        except ConfigError as exc:
            raise SceneError(f"{scene.path}: record: {exc}") from None
        collector.simulation_starts()
        result = master.run(recorder, until=pull_out_ends(scene, plant))
        stats = plant.statistics()
        if can_blocks is not None:
            can_summary = can_blocks.summary(scene.can.log)
    except PlantNumericalError as exc:
        raise NumericalError(f"{scene.path}: {exc}") from exc
    finally:
        if bar is not None:
            bar.close()
        for folder in workdirs:
            folder.cleanup()
        if can_blocks is not None:
            can_blocks.close()
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    columns = _columns(layout, result.signals)
    _check_finite(scene, result.time, columns)
    plot = getattr(recorder, "plot", None)
    plot = None if plot is None else (plot[0], _columns(layout, plot[1]))
    return result.time, columns, wall, cpu, stats, can_summary, plot


def ends_at_pull_out(scene):
    """Whether the scene's run ends at its pull-out (``[pull] end_at_pull_out``)."""
    return getattr(scene, "pull", None) is not None and scene.pull.end_run


def pull_out_ends(scene, plant):
    """The condition that ends a run at its pull-out, or None: the plant's own output, in process or through the
    FMU's interface."""
    if not ends_at_pull_out(scene):
        return None
    return lambda: bool(plant.get_output("payload_pulled_out"))


def _layout(diagram, record):
    """(record name, column name, unit) of each recorded output: plant outputs and the plant's inputs by their port
    name, other blocks' outputs as ``block_port``; units as the blocks declare them."""
    layout = []
    for name in record:
        block, port = name.split(".", 1)
        unit = diagram.blocks[block].units.get(port, "1")
        if block == "plant" or port in INPUTS or name == "firmware.firmware_state":
            layout.append((name, port, unit))
        else:
            layout.append((name, name.replace(".", "_"), unit))
    return layout


def _columns(layout, recorded):
    """{column name: (unit, float array)} of the recorded signals present in ``signals``."""
    return {col: (unit, np.asarray(recorded[name], dtype=float)) for name, col, unit in layout if name in recorded}


def _check_finite(scene, t, columns):
    for name, (_, values) in columns.items():
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise NumericalError(f"{scene.path}: {name} is not finite at t = {t[bad[0]]:.6g} s: the run blew up")
