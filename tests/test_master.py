"""The co-simulation master against analytic solutions, with an independent FMU (a damped oscillator).

The oscillator FMU advances the exact solution for its force held over a step, so every difference from the
analytic solution below is the master's coupling: zero for a force that only changes on the grid, first order in the
communication step for a feedback loop closed through the master.
"""

import logging
from fractions import Fraction

import numpy as np
import pytest

from cosim.blocks import FmuBlock, PythonBlock, SampleTime
from cosim.errors import ConfigError, InterfaceError
from cosim.fmu import build
from cosim.master import AdaptiveStep, Diagram, Master, MasterSettings
from fmus import OSCILLATOR_SOURCE, OSCILLATOR_VARIABLES, free_response, step_response

M, K, C = 1.0, 40.0, 0.4        # the oscillator's defaults (tests/fmus/oscillator.py)
X0 = 0.01


@pytest.fixture(scope="module")
def oscillator_fmu(tmp_path_factory):
    """Built once with pythonfmu; its outputs declared free of direct feedthrough (they change only in doStep)."""
    return build(OSCILLATOR_SOURCE, tmp_path_factory.mktemp("osc"), variables=OSCILLATOR_VARIABLES,
                 outputs_feed_through=False)


@pytest.fixture(scope="module")
def raw_oscillator_fmu(tmp_path_factory):
    """The same model as pythonfmu leaves it: outputs without dependencies, i.e. feeding through every input."""
    from pythonfmu import FmuBuilder

    return FmuBuilder.build_FMU(OSCILLATOR_SOURCE, dest=tmp_path_factory.mktemp("raw"), canGetAndSetFMUstate=True)


class StepForce:
    """A source: force 0 before t_on, F after; its output is the value at its current time."""

    INPUTS = ()
    OUTPUTS = ("force",)

    def __init__(self, t_on, force):
        self.t_on, self.force, self.t = t_on, force, 0.0

    def initialize(self, t0):
        self.t = t0

    def set_input(self, name, value):
        raise KeyError(name)

    def output(self, name):
        return self.force if self.t >= self.t_on - 1e-12 else 0.0

    def do_step(self, t, h):
        self.t = t + h

    def get_state(self):
        return self.t

    def set_state(self, state):
        self.t = state


class SpringDamper:
    """A static feedback law force = -k2 x - c2 v: its output follows its inputs instantly (direct feedthrough)."""

    INPUTS = ("x", "v")
    OUTPUTS = ("force",)

    def __init__(self, k2, c2):
        self.k2, self.c2, self.x, self.v = k2, c2, 0.0, 0.0

    def set_input(self, name, value):
        setattr(self, name, value)

    def output(self, name):
        return -self.k2 * self.x - self.c2 * self.v

    def do_step(self, t, h):
        pass

    def get_state(self):
        return self.x, self.v

    def set_state(self, state):
        self.x, self.v = state


class Sampler:
    """A sampled block that notes the times it is stepped at and holds the position it read."""

    INPUTS = ("x",)
    OUTPUTS = ("held",)

    def __init__(self):
        self.x, self.held, self.calls = 0.0, 0.0, []

    def set_input(self, name, value):
        self.x = value

    def output(self, name):
        return self.held

    def do_step(self, t, h):
        self.calls.append((t, h))
        self.held = self.x


def step_force_diagram(fmu, t_on=0.05, force=2.0):
    d = Diagram()
    d.add(FmuBlock("osc", fmu, parameters={"x0": 0.0}))
    d.add(PythonBlock("src", StepForce(t_on, force)))
    d.connect("src.force", "osc.force")
    return d


def feedback_diagram(fmu, k2=20.0, c2=0.2):
    d = Diagram()
    d.add(FmuBlock("osc", fmu, parameters={"x0": X0}))
    d.add(PythonBlock("ctrl", SpringDamper(k2, c2), feedthrough={("x", "force"), ("v", "force")}))
    d.connect("osc.position", "ctrl.x")
    d.connect("osc.velocity", "ctrl.v")
    d.connect("ctrl.force", "osc.force")
    return d


def test_fmu_block_alone_is_exact_for_a_force_changing_on_the_grid(oscillator_fmu):
    # Jacobi reads the source at t_n: the FMU sees the step exactly at t_on. Gauss-Seidel steps the source first
    # (the connections put it before the oscillator), so the FMU already sees the force at the end of the step:
    # the step acts one communication step early. Both are exact solutions of their piecewise-constant forcing,
    # so they must meet the closed form to round-off (1e-12 of the 0.05 m static deflection).
    h, t_on, F = 1e-3, 0.05, 2.0
    for order, lead in (("jacobi", 0.0), ("gauss-seidel", h)):
        settings = MasterSettings(step=h, stop_time=0.3, order=order, record=("osc.position",))
        result = Master(step_force_diagram(oscillator_fmu, t_on, F), settings).run()
        expected = [step_response(t - (t_on - lead), M, K, C, F) for t in result.time]
        np.testing.assert_allclose(result["osc.position"], expected, rtol=0, atol=1e-12 * F / K)


def test_closed_loop_converges_at_first_order_and_gauss_seidel_beats_jacobi(oscillator_fmu):
    # The feedback force -k2 x - c2 v closes the loop through the master, held over each step: the coupled result
    # tends to the analytic free response of (m, k + k2, c + c2) with an error proportional to h (zero-order-hold
    # coupling is first order). Jacobi adds a step of delay on the ctrl -> osc connection, so its error is larger.
    k2, c2, T = 20.0, 0.2, 1.0
    errors = {}
    for order in ("gauss-seidel", "jacobi"):
        for h in (2e-3, 1e-3, 5e-4):
            settings = MasterSettings(step=h, stop_time=T, order=order, record=("osc.position",))
            r = Master(feedback_diagram(oscillator_fmu, k2, c2), settings).run()
            exact = np.array([free_response(t, M, K + k2, C + c2, X0, 0.0) for t in r.time])
            errors[order, h] = np.max(np.abs(r["osc.position"] - exact))
    for order in ("gauss-seidel", "jacobi"):
        for h in (2e-3, 1e-3):
            ratio = errors[order, h] / errors[order, h / 2]
            assert 1.8 < ratio < 2.2, (order, h, ratio)     # first order: halving h halves the error
        assert errors[order, 5e-4] < 0.05 * X0
    for h in (2e-3, 1e-3, 5e-4):
        assert errors["gauss-seidel", h] < 0.75 * errors["jacobi", h]


def test_communication_points_do_not_drift(oscillator_fmu):
    # 1e-4 summed 10^4 times is 0.9999999999999062; point n is the exact n / 10^4 s rounded once, so the last one is
    # 1.0 exactly and each is the double nearest its time (n * 1e-4 in floating point misses 3241 of them).
    settings = MasterSettings(step=1e-4, stop_time=1.0, record=("osc.position",))
    r = Master(step_force_diagram(oscillator_fmu), settings).run()
    assert len(r.time) == 10_001
    assert r.time[-1] == 1.0
    assert r.time.tolist() == [float(Fraction(n, 10_000)) for n in range(10_001)]


def test_sample_times_are_hit_exactly_on_the_common_grid(oscillator_fmu):
    # step 0.3 ms, sampler every 1 ms from 0.5 ms: the grid is gcd(0.3, 1, 0.5) ms = 0.1 ms and the sampler is stepped
    # at exactly 0.5, 1.5, 2.5 ... ms with h = 1 ms, reading the oscillator's position there.
    d = step_force_diagram(oscillator_fmu)
    sampler = Sampler()
    d.add(PythonBlock("sampler", sampler, sample_time=SampleTime(1e-3, 5e-4)))
    d.connect("osc.position", "sampler.x")
    settings = MasterSettings(step=3e-4, stop_time=0.02, record=("osc.position", "sampler.held"))
    r = Master(d, settings).run()
    times = [t for t, _ in sampler.calls]
    np.testing.assert_allclose(times, 5e-4 + 1e-3 * np.arange(20), rtol=0, atol=1e-17)
    assert all(h == 1e-3 for _, h in sampler.calls)
    grid = np.round(r.time / 1e-4).astype(int)
    assert r.time.tolist() == [float(Fraction(int(k), 10_000)) for k in grid]  # every point on the 0.1 ms grid
    assert max(np.diff(r.time)) <= 3e-4 + 1e-15
    at_samples = np.isin(np.round(r.time * 1e4).astype(int), np.round((np.array(times)) * 1e4).astype(int))
    held = r["sampler.held"][at_samples]
    np.testing.assert_array_equal(held, r["osc.position"][at_samples])     # read at the instant (Gauss-Seidel)


def test_build_errors_name_the_port_and_what_is_allowed(oscillator_fmu, raw_oscillator_fmu):
    d = feedback_diagram(oscillator_fmu)
    with pytest.raises(ConfigError, match=r"osc\.postion: .*no output 'postion' \(did you mean 'position'\?\)"):
        d.connect("osc.postion", "ctrl.x")
    with pytest.raises(ConfigError, match=r"no block named 'os' \(did you mean 'osc'\?\)"):
        d.connect("os.position", "ctrl.x")
    with pytest.raises(ConfigError, match=r"ctrl\.x: input already driven by osc\.position"):
        d.connect("osc.velocity", "ctrl.x")
    dangling = Diagram()
    dangling.add(FmuBlock("osc", oscillator_fmu))
    with pytest.raises(ConfigError, match=r"dangling input osc\.force"):
        Master(dangling, MasterSettings(step=1e-3, stop_time=0.01))
    with pytest.raises(ConfigError, match=r"stop_time - start_time = 0.0105 s .* whole number"):
        Master(feedback_diagram(oscillator_fmu), MasterSettings(step=1e-3, stop_time=0.0105))
    with pytest.raises(ConfigError, match=r"FMU osc: parameter 'mas' = 2.0 is not a variable .*did you mean 'mass'"):
        FmuBlock("osc", oscillator_fmu, parameters={"mas": 2.0})
    with pytest.raises(ConfigError, match=r"order = 'jacoby' is not allowed: .*did you mean 'jacobi'"):
        MasterSettings(step=1e-3, stop_time=1.0, order="jacoby")
    stuck = feedback_diagram(oscillator_fmu)
    stuck.blocks["ctrl"].can_rollback = False
    with pytest.raises(ConfigError, match=r"adaptive step needs every block to roll back; ctrl cannot"):
        Master(stuck, MasterSettings(step=1e-3, stop_time=0.1, adaptive=AdaptiveStep(("osc.position",))))


def test_algebraic_loop_refused_for_gauss_seidel_and_run_delayed_by_jacobi(raw_oscillator_fmu, oscillator_fmu):
    # Without declared dependencies every FMU output feeds through its input (FMI 2.0): with the feedthrough
    # controller that closes a loop of instantaneous dependencies.
    loop = feedback_diagram(raw_oscillator_fmu)
    with pytest.raises(ConfigError, match=r"algebraic loop osc\.position -> ctrl\.x -> ctrl\.force -> osc\.force -> "
                                          r"osc\.position: .*order = 'jacobi'"):
        Master(loop, MasterSettings(step=1e-3, stop_time=0.1))
    settings = MasterSettings(step=1e-3, stop_time=0.1, order="jacobi", record=("osc.position",))
    raw = Master(feedback_diagram(raw_oscillator_fmu), settings).run()
    patched = Master(feedback_diagram(oscillator_fmu), settings).run()
    # the same model under Jacobi: the declared dependencies change nothing but the check
    np.testing.assert_array_equal(raw["osc.position"], patched["osc.position"])


def test_gauss_seidel_order_follows_the_connections(oscillator_fmu):
    d = Diagram()
    d.add(PythonBlock("ctrl", SpringDamper(20.0, 0.2), feedthrough={("x", "force"), ("v", "force")}))
    d.add(FmuBlock("osc", oscillator_fmu))
    d.connect("osc.position", "ctrl.x")
    d.connect("osc.velocity", "ctrl.v")
    d.connect("ctrl.force", "osc.force")
    # ctrl was added first, but it reads osc through a feedthrough: osc must step first
    assert Master(d, MasterSettings(step=1e-3, stop_time=0.1)).order == ["osc", "ctrl"]
    with pytest.raises(ConfigError, match=r"ctrl reads osc\.position through a direct feedthrough"):
        Master(d, MasterSettings(step=1e-3, stop_time=0.1, gauss_seidel_order=("ctrl", "osc")))


def test_an_fmu_blocks_library_is_released_once(oscillator_fmu, monkeypatch):
    # The library an instance was loaded with is released once at terminate (fmpy's freeInstance() releases it
    # too: a second release took another instance's reference with it, below)
    import fmpy.fmi1

    released = []
    free_library = fmpy.fmi1.freeLibrary
    monkeypatch.setattr(fmpy.fmi1, "freeLibrary", lambda handle: released.append(handle) or free_library(handle))
    master = Master(feedback_diagram(oscillator_fmu), MasterSettings(step=1e-3, stop_time=0.01))
    master.initialize()
    handle = master.diagram.blocks["osc"]._fmu.dll._handle
    master.terminate()
    assert released == [handle]


TWO_INSTANCES_AFTER_THE_PLANT_FMU = """
import sys
from cosim.blocks import FmuBlock
from cosim.fmu import cached_fmu
from cosim.master import Diagram, Master, MasterSettings
sys.path.insert(0, sys.argv[2])
from test_master import feedback_diagram

plant = Diagram()
plant.add(FmuBlock("plant", cached_fmu()))
for name in ("inlet_valve_cmd", "exhaust_valve_cmd", "release_inlet_valve_cmd", "release_exhaust_valve_cmd"):
    plant.fix(f"plant.{name}", 0.0)
plant.fix("plant.supply_on", 1.0)
Master(plant, MasterSettings(step=5e-4, stop_time=2e-3)).run()
# GripperPlant.fmu's pythonfmu binary, loaded first, stays (its unique symbols); the oscillator's can be unloaded
a, b = (Master(feedback_diagram(sys.argv[1]), MasterSettings(step=1e-3, stop_time=0.01)) for _ in range(2))
a.initialize(), b.initialize()
a.advance(1e-3), b.advance(1e-3)
a.terminate(), b.terminate()
print("terminated")
"""


def test_two_instances_of_an_unloadable_fmu_terminate_one_after_the_other(oscillator_fmu):
    # The suite found it by its order: after a CAN scene had loaded GripperPlant.fmu, the oscillator's binary was a
    # later pythonfmu copy, which glibc unloads; the first instance's terminate released the library twice and the
    # second's fmi2Terminate ran in unmapped memory (SIGSEGV). Any FMU whose binary unloads would do the same. (With
    # the oscillator's binary loaded first, its exit would meet pythonfmu's double destruction, which only
    # GripperPlant's slave works around: docs/fmu.md.)
    import subprocess
    import sys
    from pathlib import Path

    here = Path(__file__).resolve().parent
    done = subprocess.run([sys.executable, "-X", "faulthandler", "-c", TWO_INSTANCES_AFTER_THE_PLANT_FMU,
                           str(oscillator_fmu), str(here)],
                          capture_output=True, text=True, cwd=str(here.parent), timeout=300)
    assert done.returncode == 0 and done.stdout.strip() == "terminated", done.stderr[-2000:]


def test_rollback_then_smaller_step_equals_the_smaller_step_taken_once(oscillator_fmu):
    settings = MasterSettings(step=1e-3, stop_time=1.0, record=("osc.position",))
    a = Master(feedback_diagram(oscillator_fmu), settings)
    b = Master(feedback_diagram(oscillator_fmu), settings)
    a.initialize(), b.initialize()
    try:
        for master in (a, b):
            for _ in range(7):
                master.advance(1e-3)
        snapshot = a.save()
        a.advance(8e-3)                      # a step that a controller would reject ...
        a.restore(snapshot)
        a.release(snapshot)
        a.advance(1e-3)                      # ... redone smaller
        b.advance(1e-3)
        for port in ("position", "velocity"):
            assert a.diagram.blocks["osc"].get_output(port) == b.diagram.blocks["osc"].get_output(port)
        assert a.time == b.time
    finally:
        a.terminate(), b.terminate()


def test_adaptive_step_rejects_redoes_and_replays_bitwise(oscillator_fmu):
    # A tolerance that the largest step cannot meet: steps are rejected, restored through fmi2SetFMUstate and redone
    # smaller. Replaying the accepted step sizes on a fresh master gives the same trajectory bit for bit, so nothing
    # of a rejected attempt leaks into the result.
    adaptive = AdaptiveStep(outputs=("osc.position",), rtol=1e-6, atol=1e-10, min_step=1e-5)
    settings = MasterSettings(step=1e-2, stop_time=0.5, record=("osc.position", "osc.velocity"), adaptive=adaptive)
    r = Master(feedback_diagram(oscillator_fmu), settings).run()
    assert r.rejected > 0
    assert min(r.step_sizes) < 1e-3                     # halved below the largest accepted half step of 5 ms
    replay = Master(feedback_diagram(oscillator_fmu), settings)     # the same fine grid, stepped by hand
    replay.initialize()
    try:
        rows = [replay.diagram.blocks["osc"].get_output("position")]
        for h in r.step_sizes:
            replay.advance(h)
            rows.append(replay.diagram.blocks["osc"].get_output("position"))
    finally:
        replay.terminate()
    np.testing.assert_array_equal(rows, r["osc.position"])
    # a tighter tolerance gives a smaller global error against the analytic solution (the local estimate bounds
    # each step's coupling error, not the accumulated phase error, so the gain is modest: 9.1e-5 -> 3.1e-5 m)
    errors = []
    for rtol in (1e-3, 1e-6):
        s = MasterSettings(step=1e-2, stop_time=0.5, record=("osc.position",),
                           adaptive=AdaptiveStep(outputs=("osc.position",), rtol=rtol, atol=1e-10, min_step=1e-6))
        run = Master(feedback_diagram(oscillator_fmu), s).run()
        exact = np.array([free_response(t, M, K + 20.0, C + 0.2, X0, 0.0) for t in run.time])
        errors.append(np.max(np.abs(run["osc.position"] - exact)))
    assert errors[1] < 0.5 * errors[0]


def test_fmu_log_reaches_python_logging_and_the_error(oscillator_fmu, caplog):
    d = Diagram()
    d.add(FmuBlock("osc", oscillator_fmu, parameters={"mass": -1.0}))
    d.add(PythonBlock("src", StepForce(0.0, 0.0)))
    d.connect("src.force", "osc.force")
    with caplog.at_level(logging.INFO, logger="cosim.fmu.osc"):
        with pytest.raises(InterfaceError, match=r"fmi2ExitInitializationMode failed \(fatal\); the FMU logged: "
                                                 r"\[error/logStatusError\] parameter mass = -1.0 is not allowed"):
            Master(d, MasterSettings(step=1e-3, stop_time=0.01)).run()
    errors = [rec for rec in caplog.records if rec.name == "cosim.fmu.osc" and rec.levelno == logging.ERROR]
    assert errors and "parameter mass = -1.0 is not allowed: must be > 0" in errors[0].getMessage()


def test_adaptive_steps_still_hit_every_sample_instant(oscillator_fmu):
    # Step doubling chooses its own steps, but a step never crosses a sample instant: the sampler (every 1 ms from
    # 0.5 ms) is stepped at exactly its instants, and each of them is a recorded communication point.
    class RollbackSampler(Sampler):
        def get_state(self):
            return self.x, self.held, len(self.calls)

        def set_state(self, state):
            self.x, self.held = state[:2]
            del self.calls[state[2]:]          # a rolled-back call did not happen

    d = feedback_diagram(oscillator_fmu)
    sampler = RollbackSampler()
    d.add(PythonBlock("sampler", sampler, sample_time=SampleTime(1e-3, 5e-4)))
    d.connect("osc.position", "sampler.x")
    adaptive = AdaptiveStep(outputs=("osc.position",), rtol=1e-6, atol=1e-10, min_step=1e-6)
    r = Master(d, MasterSettings(step=4e-3, stop_time=0.02, record=("osc.position",), adaptive=adaptive)).run()
    expected = 5e-4 + 1e-3 * np.arange(20)
    np.testing.assert_allclose([t for t, _ in sampler.calls], expected, rtol=0, atol=1e-17)
    assert all(np.any(np.abs(r.time - t) < 1e-15) for t in expected)
    assert max(r.step_sizes) <= 1e-3 + 1e-15          # the 4 ms step is cut at every instant


# --- incremental use: initialize, advance_to / advance_until, terminate ----------------------------------------------

def test_stepping_in_pieces_records_exactly_what_run_records(oscillator_fmu):
    # run() is initialize + advance_to(stop) + terminate: stepping to times in between (off the grid: each goes to
    # the first grid point at or after it; here every grid point is one of run()'s communication points) and until a
    # condition must give the same record bit for bit, the sampled block stepped at the same instants
    def build():
        d = feedback_diagram(oscillator_fmu)
        sampler = Sampler()
        d.add(PythonBlock("sampler", sampler, sample_time=SampleTime(1e-3, 5e-4)))
        d.connect("osc.position", "sampler.x")
        return d, sampler

    settings = MasterSettings(step=5e-4, stop_time=0.2, record=("osc.position", "sampler.held"))
    d, sampler = build()
    whole = Master(d, settings).run()
    d, pieces_sampler = build()
    master = Master(d, settings)
    master.initialize()
    try:
        assert master.advance_to(0.03712) == pytest.approx(0.0375, abs=1e-15)   # 75 steps of 0.5 ms
        crossed = master.advance_until(lambda: d.blocks["osc"].get_output("position") < X0 / 2, 0.15)  # ~0.135 s
        assert master.advance_to(0.2) == 0.2
    finally:
        master.terminate()
    assert crossed
    pieces = master.result()
    np.testing.assert_array_equal(pieces.time, whole.time)
    for name in settings.record:
        np.testing.assert_array_equal(pieces[name], whole[name])
    assert pieces.step_sizes == whole.step_sizes and pieces_sampler.calls == sampler.calls


@pytest.mark.parametrize("adaptive", [None, AdaptiveStep(outputs=("osc.position",), rtol=1e-6, atol=1e-10,
                                                         min_step=1e-5)])
def test_advance_until_stops_after_the_first_step_at_which_the_condition_holds(oscillator_fmu, adaptive):
    settings = MasterSettings(step=1e-3, stop_time=1.0, record=("osc.position",), adaptive=adaptive)
    master = Master(feedback_diagram(oscillator_fmu), settings)
    osc = master.diagram.blocks["osc"]
    master.initialize()
    try:
        assert master.advance_until(lambda: osc.get_output("position") < 0.0, 1.0)
        stopped = master.time
        record = master.result()["osc.position"]
        assert record[-1] < 0.0 and record[-2] >= 0.0 and np.all(record[:-1] >= 0.0)
        # the free response of the combined oscillator first crosses zero near a quarter period (damping shifts it
        # a little): sqrt(m / (k + k2)) pi / 2 = 0.203 s; the coupling error moves it by about a step
        assert stopped == pytest.approx(np.pi / 2 * np.sqrt(M / (K + 20.0)), abs=0.02)
        assert not master.advance_until(lambda: False, stopped + 0.0105)   # never true: the first point at or after
        assert master.time == pytest.approx(stopped + 0.011, abs=1e-12)
    finally:
        master.terminate()


def test_run_until_ends_at_the_first_step_at_which_the_condition_holds(oscillator_fmu):
    """run(until=...) is the run to the stop time cut at advance_until's step: the same points up to there."""
    settings = MasterSettings(step=1e-3, stop_time=0.5, record=("osc.position",))
    whole = Master(feedback_diagram(oscillator_fmu), settings).run()["osc.position"]
    master = Master(feedback_diagram(oscillator_fmu), settings)
    osc = master.diagram.blocks["osc"]
    cut = master.run(until=lambda: osc.get_output("position") < 0.0)
    first = int(np.argmax(whole < 0.0))
    assert whole[first] < 0.0 and len(cut["osc.position"]) == first + 1 < len(whole)
    np.testing.assert_array_equal(cut["osc.position"], whole[:first + 1])
    assert cut.time[-1] == pytest.approx(first * 1e-3, abs=1e-12)


def test_advance_to_lands_on_the_grid_and_refuses_to_pass_the_stop(oscillator_fmu):
    master = Master(step_force_diagram(oscillator_fmu), MasterSettings(step=1e-3, stop_time=0.05))
    master.initialize()
    try:
        assert master.advance_to(0.0101) == pytest.approx(0.011, abs=1e-15)
        assert master.advance_to(0.011 + 5e-11) == pytest.approx(0.011, abs=1e-15)  # within 0.1 ns: on the point
        assert master.advance_to(0.011 + 1e-9) == pytest.approx(0.012, abs=1e-15)   # 1 ns past: the next point
        assert master.advance_to(0.005) == pytest.approx(0.012, abs=1e-15)          # the past: nothing to do
        with pytest.raises(ConfigError, match=r"t = 0\.06 s is past stop_time = 0\.05 s"):
            master.advance_to(0.06)
    finally:
        master.terminate()


def test_an_open_ended_master_keeps_no_history_unless_asked(oscillator_fmu):
    quiet = Master(step_force_diagram(oscillator_fmu), MasterSettings(step=1e-3, stop_time=None))
    quiet.initialize()
    try:
        assert quiet.advance_to(2.0) == pytest.approx(2.0, abs=1e-12)
        r = quiet.result()
        assert len(r.time) == 0 and r.step_sizes == [] and r.signals == {}   # constant memory, however long
    finally:
        quiet.terminate()
    with pytest.raises(ConfigError, match="run\\(\\) needs MasterSettings.stop_time"):
        Master(step_force_diagram(oscillator_fmu), MasterSettings(step=1e-3, stop_time=None)).run()
    asked = Master(step_force_diagram(oscillator_fmu), MasterSettings(step=1e-3, stop_time=None,
                                                                      record=("osc.position",)))
    asked.initialize()
    try:
        asked.advance_to(0.1)
    finally:
        asked.terminate()
    r = asked.result()
    assert len(r.time) == len(r["osc.position"]) == 101
    # the step force (2 N from 0.05 s) against the closed form of the step response, exact for a force on the grid
    # (Gauss-Seidel steps the source first, so the oscillator sees the force one step early, as in the test above)
    expected = [step_response(t - (0.05 - 1e-3), M, K, C, 2.0) for t in r.time]
    np.testing.assert_allclose(r["osc.position"], expected, rtol=0, atol=1e-12 * 2.0 / K)


class BlowsUp:
    """A source whose ``value`` turns to ``bad`` from t_bad on, beside a text output (a state's name) and one that is
    None until then (``maybe``)."""

    INPUTS = ()
    OUTPUTS = ("value", "state", "maybe")

    def __init__(self, t_bad, bad):
        self.t_bad, self.bad, self.t = t_bad, bad, 0.0

    def set_input(self, name, value):
        raise KeyError(name)

    def output(self, name):
        if name == "state":
            return "FAILED" if self.t >= self.t_bad - 1e-12 else "IDLE"
        if name == "maybe":
            return self.bad if self.t >= self.t_bad - 1e-12 else None
        return self.bad if self.t >= self.t_bad - 1e-12 else 1.0e300    # large and finite: their sum overflows

    def do_step(self, t, h):
        self.t = t + h


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("with_text", [True, False])
def test_a_recorded_output_that_is_not_finite_stops_the_run_naming_it_and_its_time(bad, with_text):
    # Every recorded row is screened (the sum of its numbers, then each value where that is not finite), also rows
    # with a text output; finite values whose sum overflows are not an error. The recorder is aborted: nothing of
    # the run is kept.
    from cosim.errors import NumericalError
    from cosim.recorder import MemoryRecorder

    def diagram():
        d = Diagram()
        d.add(PythonBlock("a", BlowsUp(0.03, bad)))
        d.add(PythonBlock("b", BlowsUp(1.0, bad)))
        return d

    record = ["b.value", "a.state", "a.value"] if with_text else ["b.value", "a.value"]
    aborted = []

    class Watched(MemoryRecorder):
        def abort(self):
            aborted.append(True)
            super().abort()

    master = Master(diagram(), MasterSettings(step=0.01, stop_time=0.1, record=record))
    with pytest.raises(NumericalError, match=rf"^a\.value = {bad} at t = 0\.03 s: the simulation blew up$"):
        master.run(Watched())
    assert aborted == [True]
    fine = Master(diagram(), MasterSettings(step=0.01, stop_time=0.02, record=record)).run()
    assert fine["b.value"].tolist() == [1.0e300] * 3
    # a slot that held something else than a number or text before (None) is screened once it holds a number
    late = Master(diagram(), MasterSettings(step=0.01, stop_time=0.1, record=["a.state", "a.maybe"]))
    with pytest.raises(NumericalError, match=rf"^a\.maybe = {bad} at t = 0\.03 s: the simulation blew up$"):
        late.run()


class Integrator:
    """y' = u, stepped one point at a time or over many in one call (``do_steps``, as the master's spans); y turns
    to ``bad`` from t_bad on."""

    INPUTS = ("u",)
    OUTPUTS = ("y",)

    def __init__(self, t_bad=None, bad=None):
        self.u = self.y = self.t = 0.0
        self.t_bad, self.bad = t_bad, bad

    def set_input(self, name, value):
        self.u = value

    def do_step(self, t, h):
        self.y += self.u * h
        self.t = t + h

    def output(self, name):
        return self.bad if self.t_bad is not None and self.t >= self.t_bad - 1e-12 else self.y

    def do_steps(self, t_starts, hs, names):
        rows = []
        for t, h in zip(t_starts, hs):
            self.do_step(t, h)
            rows.append([self.output(n) for n in names])
        return np.array(rows, dtype=float)


class Schedule:
    """A piecewise-constant source: u = 1 then 3 from 0.05 s, and the phase's name (a text output)."""

    INPUTS = ()
    OUTPUTS = ("u", "phase")
    BREAKPOINTS = (0.05,)
    PIECEWISE_CONSTANT = True

    def __init__(self):
        self.t = 0.0

    def set_input(self, name, value):
        raise KeyError(name)

    def do_step(self, t, h):
        self.t = t

    def output(self, name):
        late = self.t >= 0.05 - 1e-12
        return ("late" if late else "early") if name == "phase" else (3.0 if late else 1.0)


@pytest.mark.parametrize("record", [["plant.y", "src.u"], ["plant.y", "src.phase", "src.u"]])
def test_spans_record_what_stepping_point_by_point_records_and_screen_every_row(record, monkeypatch):
    # The master's spans (one do_steps call between breakpoints, the rows handed over as a table, or as rows where a
    # recorded source holds text) against the same diagram stepped point by point: the same record; and a value
    # that is not finite inside a span stops the run naming it and the point it is recorded at, as point by point.
    from cosim.errors import NumericalError

    def run(plant, stop=0.1):
        d = Diagram()
        d.add(PythonBlock("src", Schedule()))
        d.add(PythonBlock("plant", plant))
        d.connect("src.u", "plant.u")
        return Master(d, MasterSettings(step=0.01, stop_time=stop, record=record)).run()

    spans = run(Integrator())
    with monkeypatch.context() as m:
        m.setattr(Master, "_batch_plan", lambda self, sources: None)
        points = run(Integrator())
    assert spans.time.tolist() == points.time.tolist() and len(spans.time) == 11
    for name in record:
        assert spans[name].tolist() == points[name].tolist(), name
    assert spans["plant.y"][-1] == pytest.approx(0.05 * 1.0 + 0.05 * 3.0)
    for spanned in (True, False):
        with monkeypatch.context() as m:
            if not spanned:
                m.setattr(Master, "_batch_plan", lambda self, sources: None)
            with pytest.raises(NumericalError, match=r"^plant\.y = nan at t = 0\.03 s: the simulation blew up$"):
                run(Integrator(t_bad=0.03, bad=float("nan")))
