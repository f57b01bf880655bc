"""The numerical error that comes with every run: a twin of the run at finer numerics, and the differences.

* Reduced-order finger (in process or FMU): the plant alone replays the valve commands the run recorded, at the
  same times, with the adaptive method at ``TIGHTENING`` times the run's tolerance, in one kernel call with dense
  output at the run's communication points. A schedule's commands are known before the run: its twin
  (``schedule_twin``) runs in a thread beside the run, started once the run's own plant is built (building a plant
  is Python, which holds the GIL: two built at once only take turns), so that the user waits for it only as long as
  it outlasts the run. Its own plant is built and its kernel loaded in the caller's thread before that thread
  starts: Python in the thread would trade the GIL with the run's master at the interpreter's switch interval
  (5 ms). The commands are the run's own (the schedule's or the firmware's), so the twin measures the plant's
  integration error, not the closed loop's (the firmware's sampling is part of the model, docs/numerics.md). With
  an error roughly proportional to the tolerance, the run's error is the difference times
  ``TIGHTENING / (TIGHTENING - 1)``.
* pymunk fingers: the scene again over a window from its start, at half the coupling step and half the pymunk step
  (operator splitting and pymunk's integrator are first order: Richardson factor 2). The window is as long as the
  cost budget allows (``PYMUNK_BUDGET`` of the run) and says so; what lies beyond it is not estimated.
"""

import math
import time
from dataclasses import replace

import numpy as np

from cosim.blocks import exact

TIGHTENING = 8.0             # the replay twin's tolerance is the run's divided by this (its error ~1/7 of the run's)
# ...and its largest step the run's divided by TIGHTENING ** (1/3): the same factor for a third-order method's error.
# Where the largest step, not the tolerance, sets a free-stepping run's steps (loose tolerances, the approach to pad
# contact), a twin with the run's largest step shares the run's error and their difference misses it.
# ...and its Newton stopping fraction the run's divided by TIGHTENING ** 4: the Newton error a stopping test relative
# to the tolerance leaves does not follow the method's order, and at loose tolerances (rtol 1e-4) a twin whose Newton
# stopped as the run's does read the onset's and contact time's errors 0.38 and 0.33 of their size (0.03-0.2 with an
# earlier test on the updates' size at kappa / 8 or / 1); at kappa / 8^4, 0.90 and 0.81, in 13 % fewer iterations
# than that earlier test took at kappa / 64 for 0.73 and 0.67 (docs/numerics.md, "Newton").
SDIRK2_TWIN_RTOL = 1e-8      # tolerance of the replay twin of a fixed-step (sdirk2, rk4) run
PYMUNK_BUDGET = 0.3          # the pymunk twin may cost this fraction of the run (it runs at half steps: 2x per s)


def commands_from_columns(t, columns, inputs):
    """The valve commands [(t, input, value)] that produced the recorded input columns.

    Row k >= 1 of an input column holds the value held over [t_{k-1}, t_k) (the master records a source's or a
    sampled block's output after the step it drove), row 0 the value at t_0.
    """
    out = []
    for name in inputs:
        values = columns[name][1]
        last = None
        for k in range(1, len(t)):
            if values[k] != last:
                out.append((float(t[k - 1]), name, float(values[k])))
                last = values[k]
    out.sort(key=lambda c: c[0])
    return out


def first_snap(events):
    """(onset, contact) of the first snap in a plant's events list, either None."""
    onset = next((t for t, kind, d in events if kind == "leave_open" and d < 0), None)
    if onset is None:
        return None, None
    return onset, next((t for t, kind, d in events if kind == "pad_contact" and d < 0 and t >= onset), None)


def _twin_tolerance(numerics):
    """(twin's rtol, Richardson factor, what the twin is) for a run with ``numerics``."""
    if numerics.method == "esdirk3":
        rtol = numerics.rtol / TIGHTENING
        return (rtol, TIGHTENING / (TIGHTENING - 1.0),
                f"the plant replaying the run's valve commands at rtol {rtol:.3g} (the run's / {TIGHTENING:g})")
    return (SDIRK2_TWIN_RTOL, 1.0,
            f"the plant replaying the run's valve commands with esdirk3 at rtol {SDIRK2_TWIN_RTOL:.3g}")


class ReplayTwin:
    """The replay twin of a reduced-order run: the plant alone, the run's commands at their times, in one kernel call
    with dense output at the run's communication points; ``start()`` prepares it in the caller's thread (its plant
    built, its kernel loaded: Python) and integrates it in a thread of its own (the kernel releases the GIL, so on a
    second core it costs the run little), ``join()`` waits for it.

    ``commands``: [(t, input, value)]; ``times``: the communication points (s)."""

    def __init__(self, scene, commands, times):
        self.scene, self.commands, self.times = scene, commands, np.asarray(times, dtype=float)
        self.x = self.events = self.error = None
        self.cpu_s = self.wall_s = 0.0
        self._thread = self._plant = self._integrate = None

    def prepare(self):
        """The twin's plant and all its replay needs but the integration (Python, in the caller's thread: in another
        it would hold the GIL against the caller's own Python)."""
        from plant_models.gripper import NEWTON_KAPPA, GripperPlant, Numerics

        cpu0, wall0 = time.thread_time(), time.perf_counter()
        try:
            num = self.scene.numerics
            adaptive = num.method == "esdirk3"
            step = num.step / TIGHTENING ** (1.0 / 3.0) if adaptive else max(num.step, 5e-3)
            kappa = (num.newton_kappa if adaptive else NEWTON_KAPPA) / TIGHTENING ** 4
            self._plant = GripperPlant(self.scene.params, Numerics(method="esdirk3", rtol=_twin_tolerance(num)[0],
                                                                   step=step, newton_kappa=kappa))
            self._integrate = self._plant.prepare_replay(self.commands, self.times)
        except BaseException as exc:         # reported by join(), in the caller's thread
            self.error = exc
        self.cpu_s, self.wall_s = time.thread_time() - cpu0, time.perf_counter() - wall0
        return self

    def integrate(self):
        """The replay's integration, once prepared (a kernel call, which releases the GIL)."""
        cpu0, wall0 = time.thread_time(), time.perf_counter()
        if self.error is None:
            try:
                self.x = self._integrate()
                self.events, self.prm = self._plant.events, self._plant.prm
            except BaseException as exc:     # reported by join(), in the caller's thread
                self.error = exc
        self.cpu_s += time.thread_time() - cpu0
        self.wall_s += time.perf_counter() - wall0
        return self

    def run(self):
        return self.prepare().integrate()

    def start(self):
        """Prepare here, integrate in a thread beside the caller."""
        import threading

        self.prepare()
        self._thread = threading.Thread(target=self.integrate, name="hcm-replay-twin", daemon=True)
        self._thread.start()
        return self

    def join(self):
        if self._thread is not None:
            self._thread.join()
        if self.error is not None:
            raise self.error
        return self


def schedule_twin(scene):
    """A ReplayTwin of a schedule-driven reduced-order scene, not started yet (``start()``): its commands and its
    communication points (the macro grid with every command time on it, as the master lands on them) are known
    before the run."""
    from cosim.blocks import exact

    commands = sorted((c.t, name, value) for c in scene.commands for name, value in c.values.items())
    step, stop = exact(scene.macro_step), exact(scene.duration)
    stops = [float(exact(t)) for t, _, _ in commands if 0 < t < stop] + [float(stop)]
    grid = np.sort(np.concatenate((macro_grid(step, stop), stops)))
    # sorted and unique, as np.union1d (which imports numpy.ma, 0.03 s of a short run, to ask if it is masked)
    return ReplayTwin(scene, commands, grid[np.concatenate(([True], grid[1:] != grid[:-1]))])


def macro_grid(step, stop):
    """float(k * step) for k = 0 .. floor(stop / step), for exact fractions ``step`` = p/q and ``stop``: the master's
    communication times, as doubles. (k p) / q is one IEEE division of integers below 2**53, so each element is the
    correctly rounded value of the exact fraction, as float(Fraction) gives, without millions of Fractions."""
    n = (stop.numerator * step.denominator) // (stop.denominator * step.numerator)
    if (n + 1) * step.numerator >= 2 ** 53:
        return np.array([float(step * k) for k in range(n + 1)])
    return np.arange(n + 1, dtype=np.float64) * step.numerator / step.denominator


def replay_estimate(scene, t, columns, summary, inputs, twin=None):
    """The reduced-order plant's error by the replay twin (see the module docstring): ``twin`` started beforehand
    (schedule_twin) when its communication points are the run's, else one replaying the recorded commands now."""
    from plant_models.lumped import P_C, Q1, gap

    if twin is None or not np.array_equal(twin.join().times, t):
        twin = ReplayTwin(scene, commands_from_columns(t, columns, inputs), t).run().join()
    x = twin.x
    rtol, factor, what = _twin_tolerance(scene.numerics)
    p_twin = x[:, P_C] - scene.params.env.atmosphere_pressure
    contact = scene.params.finger.payload_diameter
    gap_twin = np.maximum(gap.py_func(x[:, Q1], twin.prm), contact)         # the gap is linear in q1
    onset, closed = first_snap(twin.events)
    twin_snap = {"t_start_s": onset, "t_closed_s": closed,
                 "pressure_kPa": None if onset is None else float(np.interp(onset, t, p_twin)) / 1e3}
    est = _differences(summary["snap"], twin_snap, factor)
    est.update(reference=what, richardson_factor=factor,
               chamber_pressure_kPa=float(np.max(np.abs(columns["chamber_pressure"][1] - p_twin))) * factor / 1e3,
               finger_gap_mm=float(np.max(np.abs(columns["finger_gap"][1] - gap_twin))) * factor * 1e3,
               window_s=[float(t[0]), float(t[-1])], check_cpu_time_s=twin.cpu_s, check_wall_time_s=twin.wall_s)
    return est


def pymunk_estimate(scene, t, columns, summary, simulate):
    """The pymunk plant's error by a windowed half-step twin; ``simulate(scene, numerics)`` runs a scene like the run
    and returns (time, columns, summary). The window is the budget's share of the scene, stretched to cover the first
    snap (its contact and 10 ms after) where the run has one."""
    factor = 2.0
    window = PYMUNK_BUDGET * scene.duration / 2.0
    closed = summary["snap"].get("t_closed_s")
    if closed is not None:
        window = max(window, closed + 0.01)
    # a whole number of communication steps, as the master needs (exact decimal fractions), within the run: it may
    # have ended before duration_s, at its pull-out ([pull] end_at_pull_out), and the twin runs its whole window
    window = min(float(math.ceil(window / scene.macro_step - 1e-9) * exact(scene.macro_step)), float(t[-1]))
    chain = replace(scene.chain, step_safety=scene.chain.step_safety / 2.0,
                    dt=None if scene.chain.dt is None else scene.chain.dt / 2.0)
    numerics = replace(scene.numerics, coupling_step=scene.numerics.coupling_step / 2.0)
    pull = None if scene.pull is None else replace(scene.pull, end_run=False)
    twin_scene = replace(scene, chain=chain, duration=window, error_estimate=False, pull=pull)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    t2, columns2, summary2 = simulate(twin_scene, numerics)
    n = len(t2)
    est = _differences(summary["snap"], summary2["snap"], factor, until=t2[-1])
    if "chamber_pressure" in columns:           # a scene without a closing chamber has no pressure to compare
        est["chamber_pressure_kPa"] = float(np.max(np.abs(columns["chamber_pressure"][1][:n]
                                                          - columns2["chamber_pressure"][1]))) * factor / 1e3
    est.update(reference=f"the scene over [0, {window:.3g}] s at half the coupling and pymunk steps",
               richardson_factor=factor,
               finger_gap_mm=float(np.max(np.abs(columns["finger_gap"][1][:n] - columns2["finger_gap"][1])))
               * factor * 1e3,
               window_s=[float(t2[0]), float(t2[-1])],
               check_cpu_time_s=time.process_time() - cpu0, check_wall_time_s=time.perf_counter() - wall0)
    return est


def _differences(snap, twin, factor, until=math.inf):
    """Differences of the snap's onset, duration, contact and pressure (ms, kPa), times the Richardson factor."""
    def diff(a, b, scale):
        return None if a is None or b is None or a > until else abs(a - b) * factor * scale

    dur = (lambda s: None if s.get("t_closed_s") is None or s.get("t_start_s") is None
           else s["t_closed_s"] - s["t_start_s"])
    out = {
        "snap_t_start_ms": diff(snap.get("t_start_s"), twin.get("t_start_s"), 1e3),
        "contact_time_ms": diff(snap.get("t_closed_s"), twin.get("t_closed_s"), 1e3),
        "snap_duration_ms": diff(dur(snap), dur(twin), 1e3),
        "triggered_agrees": (snap.get("t_closed_s") is None) == (twin.get("t_closed_s") is None)
        if snap.get("t_start_s") is None or snap["t_start_s"] <= until else None,
    }
    if "pressure_kPa" in snap:
        out["snap_pressure_kPa"] = diff(snap.get("pressure_kPa"), twin.get("pressure_kPa"), 1.0)
    return out
