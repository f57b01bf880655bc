"""The HIL campaign's machinery: a case is a scene, changes to it, a bench schedule, faults and checks.

    result = run_case(case, Context())     # -> CaseResult: figures (value, bound, source), passed, the run
    result.passed, [f for f in result.figures if not f.ok]

``cosim/cases.py`` defines the cases (``CASES``); ``hil_tests/test_campaign.py`` and ``hcm verify`` run those same
objects, so the tests and the campaign report cannot drift apart. A case's scene is its base scene file with the
case's ``changes`` applied (``{"section.key": value}``, the scene file's own keys and units), written out as TOML:
that file and the case's seed are what a report gives to replay it. A case runs through ``cosim.chain.run_chain``
(bench -> CAN -> firmware_py -> plant, the FMU built once per Context), unless it brings its own ``runner``.
"""

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Figure:
    """One checked number: ``value`` against ``bound`` (text, in the figure's ``unit``), and where the bound comes
    from. ``ok`` is the verdict."""

    name: str
    value: object
    bound: str
    ok: bool
    unit: str = ""
    source: str = ""

    def line(self):
        value = f"{self.value:.6g}" if isinstance(self.value, float) else str(self.value)
        return f"{self.name} = {value}{(' ' + self.unit) if self.unit else ''} ({self.bound}; {self.source})"


def at_most(name, value, limit, unit, source):
    ok = value is not None and math.isfinite(value) and value <= limit
    return Figure(name, value, f"<= {limit:.6g}", ok, unit, source)


def at_least(name, value, limit, unit, source):
    ok = value is not None and math.isfinite(value) and value >= limit
    return Figure(name, value, f">= {limit:.6g}", ok, unit, source)


def between(name, value, lo, hi, unit, source):
    ok = value is not None and math.isfinite(value) and lo <= value <= hi
    return Figure(name, value, f"in [{lo:.6g}, {hi:.6g}]", ok, unit, source)


def equal(name, value, expected, source, unit=""):
    return Figure(name, value, f"== {expected!r}", value == expected, unit, source)


def flag(name, holds, bound, source):
    """A yes/no figure: ``holds`` is both the value and the verdict; ``bound`` says what was required."""
    return Figure(name, bool(holds), bound, bool(holds), "", source)


@dataclass(frozen=True)
class Case:
    """One HIL case. ``check(ctx, run) -> [Figure]``; ``runner(ctx, case) -> run`` replaces the chain run."""

    name: str
    title: str
    scene: str                                   # base scene, relative to the repository
    check: object
    changes: dict = field(default_factory=dict)  # {"section.key": value} in the scene file's keys and units
    faults: tuple = ()                           # cosim.faults injections
    bench: dict = field(default_factory=dict)    # controller.bench.BenchParams fields
    runner: object = None
    marks: tuple = ()                            # (t s, label) to mark on the case's plot
    can_faults: dict = field(default_factory=dict)   # cosim.simbus.FaultConfig fields no scene key carries

    def scene_text(self):
        """The case's scene file: the base scene with ``changes`` applied, as TOML."""
        data = tomllib.loads((ROOT / self.scene).read_text(encoding="utf-8"))
        data["name"] = self.name
        for dotted, value in self.changes.items():
            *sections, key = dotted.split(".")
            table = data
            for section in sections:
                table = table.setdefault(section, {})
            table[key] = value
        return dump_toml(data)


def dump_toml(data):
    """TOML text of a scene's data: top-level keys, then one table per section ([valves.x] nested once)."""
    lines, tables = [], []
    for key, value in data.items():
        (tables if isinstance(value, dict) else lines).append((key, value))
    out = [f"{k} = {_toml_value(v)}" for k, v in lines]
    for name, table in tables:
        flat = [(k, v) for k, v in table.items() if not isinstance(v, dict)]
        out += ["", f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in flat]
        for sub, subtable in ((k, v) for k, v in table.items() if isinstance(v, dict)):
            out += ["", f"[{name}.{sub}]"] + [f"{k} = {_toml_value(v)}" for k, v in subtable.items()]
    return "\n".join(out) + "\n"


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else repr(v)


class Context:
    """What the cases of one campaign share: the FMU cache, a work folder for scene files, measured values
    (``cache``: e.g. a payload capacity that two cases use)."""

    def __init__(self, workdir=None):
        import tempfile

        from cosim.chain import FmuCache

        self._tmp = None if workdir is not None else tempfile.TemporaryDirectory(prefix="hcm-campaign-")
        self.workdir = Path(workdir if workdir is not None else self._tmp.name)
        self.fmus = FmuCache(self.workdir / "fmu")
        self.cache = {}

    def scene(self, case):
        """The case's scene, loaded from its written file (``workdir/<case>/scene.toml``)."""
        from cosim.scene import load_scene

        from dataclasses import replace

        folder = self.workdir / case.name
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "scene.toml"
        path.write_text(case.scene_text(), encoding="utf-8")
        scene = load_scene(path)
        if case.can_faults:
            scene = replace(scene, can=replace(scene.can, faults=dict(scene.can.faults, **case.can_faults)))
        return scene

    def close(self):
        if self._tmp is not None:
            self._tmp.cleanup()


@dataclass
class CaseResult:
    case: Case
    figures: list
    run: object
    wall_s: float
    error: str = None

    @property
    def passed(self):
        return self.error is None and bool(self.figures) and all(f.ok for f in self.figures)

    def explain(self):
        bad = [f.line() for f in self.figures if not f.ok]
        return self.error or "; ".join(bad) or "no figures"


def run_case(case, ctx):
    """Run one case and evaluate its checks; a run that raises a bench error is a failed case, not a crash."""
    import time

    from cosim.errors import BenchError

    start = time.perf_counter()
    try:
        run = case.runner(ctx, case) if case.runner else chain_run(ctx, case)
        figures = list(case.check(ctx, run))
        return CaseResult(case, figures, run, time.perf_counter() - start)
    except BenchError as exc:
        return CaseResult(case, [], None, time.perf_counter() - start, error=f"{type(exc).__name__}: {exc}")


def chain_run(ctx, case, scene=None):
    """The case's scene through the bench chain with its bench parameters and faults."""
    from controller.bench import BenchParams
    from cosim.chain import ChainBench, run_chain

    scene = scene or ctx.scene(case)
    params = BenchParams(**case.bench)

    def bench(network, channel):
        return ChainBench(network, channel, scene.can.schedule, params)

    run = run_chain(scene, ctx.fmus, bench=bench, faults=case.faults)
    run.extra["reference"] = reference(scene)
    return run


def reference(scene):
    """The model's static gaps, band, fold gap and snap pressure (cosim.run.static_reference), SI."""
    from cosim.summary import static_reference
    return static_reference(scene)


# ---- helpers the checks share -------------------------------------------------------------------------------------
def snap_of(run, t0=0.0, t1=None):
    """cosim.analysis.snap over [t0, t1] of the run."""
    from cosim import analysis

    ref = run.extra["reference"]
    w = run.window(t0, run.time[-1] if t1 is None else t1)
    s = run.signals
    return analysis.snap(run.time[w], s["finger_gap"][w], s["chamber_pressure"][w], ref.gap_leave,
                         s["pad_contact"][w], ref.snap_pressure)


def state_entered(run, state, after=0.0):
    """First recorded time at or after ``after`` at which the firmware was in ``state`` (its own state column)."""
    idx = np.flatnonzero((run.signals["state_names"] == state) & (run.time >= after - 1e-12))
    return float(run.time[idx[0]]) if idx.size else None


def valves_off_from(run, t0):
    """Every valve the firmware commands is off from t0 to the end."""
    from cosim.simhal import VALVE_INPUTS

    w = run.window(t0, run.time[-1])
    return all(float(np.max(np.abs(run.signals[n][w]))) == 0.0 for n in VALVE_INPUTS)


def antisymmetric_period(scene):
    """2 pi / omega2: the period of the ribbon's antisymmetric mode about its open state, s (finger_rom)."""
    from plant_models.finger_rom import rom_finger

    f = rom_finger(scene.params.finger)
    return 2.0 * math.pi * math.sqrt(f.M[1] / ((f.P[1] - f.P[0]) * f.b[1]))
