"""The gripper plant: two pneumatic chambers (closing and release) with their valves, driving the finger pair.

:class:`GripperPlant` is the one stepped block that ``hcm run``, the co-simulation master and the FMU slave advance,
for either finger model. It owns the ports (``plant_models.signals``), the valves, the chambers' and bending units'
state, the ``do_step`` guard, the integrator and the state get/set; the finger plugs in:

* :class:`ReducedOrderFinger` (``finger_rom``): the two-mode finger integrated with the chambers in one state array
  by the compiled kernel (``lumped``, ``dirk``), events located inside steps;
* ``gripper_pymunk.PymunkFinger``: pymunk chains, coupled to the same chambers by operator splitting.

The closing chamber's bending units rest against the ribbon in its open state and push it toward -w; the release
chamber's units rest where the free ribbon's closed state would be and push it toward +w. Each chamber feeds one unit
per finger, so that energy is spent only at a mode change, in either direction (paper II.B, IV.B).
"""

import math
from dataclasses import dataclass, field

import numpy as np

from plant_models import dirk, jit, lumped, signals, stepper
from plant_models.chamber import RATES, ChamberParams, Environment
from plant_models.constants import R_AIR
from plant_models.errors import ModelConfigError, PlantNumericalError, UnstableStepError
from plant_models.finger_rom import FingerParams, rom_finger, static_reference
from plant_models.lumped import M_C, M_R, M_SUP, M_VENT, P_C, P_R, Q1, Q2, STATE, V1, V2  # noqa: F401
from plant_models.valve import HISTORY, ValveParams, command_index
from plant_models.valve import pack as pack_valve

INPUTS = signals.INPUTS
OUTPUTS = {s.name: (s.unit, s.description) for s in signals.outputs("rom")}   # the reduced-order plant's

RK4_SAFETY = 0.8          # fraction of RK4's linearised stability limit that a step may use
RK4_STABILITY = 2.785     # |h lambda| on the negative real axis
HULL_SLACK = 0.05         # Pa a chamber may overshoot its reservoirs' hull within a step (5x sdirk2's Newton scale)
# Typical magnitudes of the state (Pa, kg, m, m/s, kg): the adaptive step's absolute tolerance is rtol times these.
TYPICAL = np.array([1e5, 1e-5, 1e5, 1e-5, 1e-2, 1e-2, 1.0, 1.0, 1e-5, 1e-5])
# sdirk2's Newton scales (the fixed-step method's, unchanged from its introduction)
NEWTON_ATOL = np.array([10.0, 1e-9, 10.0, 1e-9, 1e-6, 1e-6, 1e-4, 1e-4, 1e-9, 1e-9])
METHODS = ("esdirk3", "sdirk2", "rk4", "scipy")
SCIPY_ATOL_FRACTION = 1e-4  # the scipy reference's absolute tolerances, as a fraction of NEWTON_ATOL
# esdirk3's Newton stops when an iterate is this fraction of the error scale off (its update below it, or the update
# times theta / (1 - theta), theta the updates' contraction: plant_models.dirk). With dirk's stage predictors and a
# test on the update alone, 0.01 left a Newton error that the run and its replay twin share, so their difference
# missed it (the demo's contact time at rtol 1e-3: estimate 0.10 of the error); 0.003 kept the estimates about where
# 0.01 without predictors had them (docs/parameters.md).
NEWTON_KAPPA = 0.003
EVENT_CAPACITY = 64
SEGMENTS = 256            # segments one plant step may hold before its scratch arrays grow


@dataclass(frozen=True)
class MotorPush:
    """A motor pushing the ribbon's middle closed with a constant force (the paper's motor-driven gripper, III.B).

    ``force`` (N, > 0 closes) acts from ``t_on`` to ``t_off`` (s); it adds to the pneumatic units' push.
    """

    force: float = 0.0
    t_on: float = 0.0
    t_off: float = math.inf

    def at(self, t):
        return self.force if self.t_on <= t < self.t_off else 0.0


@dataclass(frozen=True)
class GripperParams:
    """Everything the plant needs (SI). Defaults: the paper's pneumatic gripper at 150 kPa gauge supply."""

    env: Environment = field(default_factory=Environment)
    close_chamber: ChamberParams = field(default_factory=ChamberParams)
    release_chamber: ChamberParams = field(default_factory=ChamberParams)
    inlet: ValveParams = field(default_factory=ValveParams)
    exhaust: ValveParams = field(default_factory=ValveParams)
    release_inlet: ValveParams = field(default_factory=ValveParams)
    release_exhaust: ValveParams = field(default_factory=ValveParams)
    finger: FingerParams = field(default_factory=FingerParams)
    motor: MotorPush = field(default_factory=MotorPush)
    state_band: float = 0.05     # open/closed band, fraction of the open-to-closed gap stroke (docs/architecture.md)

    @property
    def valves(self):
        return (self.inlet, self.exhaust, self.release_inlet, self.release_exhaust)


@dataclass(frozen=True)
class Numerics:
    """How the plant integrates (docs/numerics.md)."""

    method: str = "esdirk3"      # "esdirk3" (adaptive, implicit), "sdirk2" (fixed, implicit), "rk4", "scipy"
    step: float = 5.0e-3         # s: the largest internal step (esdirk3), the fixed one (sdirk2, rk4)
    on_unstable: str = "refuse"  # rk4 beyond its stability limit: "refuse" or "substep"
    rtol: float = 1e-6           # esdirk3: relative error tolerance (absolute: rtol x TYPICAL); sdirk2: Newton's
    newton_kappa: float = NEWTON_KAPPA   # esdirk3: Newton stops at an iterate this fraction of the error scale off
    scipy_rtol: float = 1e-10
    coupling_step: float = 5e-4  # s: the operator-splitting step between the pymunk fingers and the chambers

    def __post_init__(self):
        if self.method not in METHODS:
            raise ModelConfigError(f"numerics.method = {self.method!r} is not allowed: one of {', '.join(METHODS)}")


class ReducedOrderFinger:
    """The finger plug-in of the reduced-order model: its modes share the chambers' state array and kernel."""

    kind = "rom"
    can_roll_back = True

    def __init__(self, params: GripperParams):
        self.model = rom_finger(params.finger)
        self.reference = static_reference(params)
        self.parameters = lumped.pack(params, self.model.q1_open, self.model, self.reference.gap_leave)
        self.params = params
        fp = params.finger
        self._payload = fp.payload_mass > 0.0 and fp.payload_diameter > 0.0

    def initial_deflection(self):
        return self.model.q1_open

    def advance(self, plant, t, h):
        plant.step_chambers(t, t + h)

    def outputs(self, plant, y):
        """Finger outputs beyond the kernel's (``y``: the kernel's outputs, lumped.OUTPUT order): payload_held."""
        closed = y[lumped.O_CLOSED] > 0.0
        return {"payload_held": self._payload and closed and self.model.squeeze_capacity(y[lumped.O_SQUEEZE])}

    def output_columns(self, plant, Y):
        """:meth:`outputs` for many rows at once (``Y``: rows of the kernel's outputs): {name: array}."""
        closed = Y[:, lumped.O_CLOSED] > 0.0
        held = closed & self.model.squeeze_capacity(Y[:, lumped.O_SQUEEZE]) if self._payload else closed & False
        return {"payload_held": held}

    def get_state(self):
        return ()

    def set_state(self, state):
        pass


class GripperPlant:
    """The stepped plant block: inputs, do_step, outputs, whole-state get/set (see the module docstring).

    ``finger``: the finger plug-in (default: the reduced-order finger of ``params``). ``t0``: start time, s.
    State: ``x`` (lumped.STATE) at the plant's time, the valves' openings and coil energies, the command histories of
    the valves and the supply (``plant_models.stepper``), and with free steps the integrator's last step, which may
    reach past the plant's time, with the events found past it; one compiled call advances all of it per step.
    """

    INPUTS = INPUTS
    INPUT_DEFAULTS = signals.OPTIONAL_INPUTS     # inputs a diagram may leave unconnected, and what they hold
    OUTPUTS = OUTPUTS      # the reduced-order plant's; an instance has its finger's (plant_models.signals)

    def __init__(self, params: GripperParams | None = None, numerics: Numerics | None = None, finger=None, t0=0.0):
        self.params = params or GripperParams()
        self.numerics = numerics or Numerics()
        self.finger = finger if finger is not None else ReducedOrderFinger(self.params)
        self.reference = self.finger.reference
        self.prm = self.finger.parameters
        self.OUTPUTS = {s.name: (s.unit, s.description) for s in signals.outputs(self.finger.kind)}
        p = self.params
        self._VP = np.array([pack_valve(v) for v in p.valves])
        self._tau = np.ascontiguousarray(self._VP[:, 0])
        self._motor = np.array([p.motor.force, p.motor.t_on, p.motor.t_off])
        self._env2 = np.array([p.env.atmosphere_pressure, p.env.supply_pressure - p.env.atmosphere_pressure])
        self._history(HISTORY)
        self._y_open = np.zeros(4)             # every valve starts de-energised, seated
        self._e_coil = np.zeros(4)
        self.x = self.initial_state()
        self.time = t0
        self.events = []                      # (t, kind, direction of q1), kinds dirk.EVENT_NAMES
        self.left_open_time = -1.0
        self.contact_time = -1.0
        self._armed = True
        self._kstats = np.zeros(dirk.N_STATS, dtype=np.int64)
        self.stats = {"substeps_for_stability": 0}
        self._h = np.zeros(2)          # the kernel's step to try next, last contact direction
        self._look = np.zeros(dirk.N_LOOK)      # the integrator's last step when it runs ahead (free steps)
        self._pending = []             # events it found past the clock: released as the clock passes them
        self._setup_method()
        self._ev = np.zeros((EVENT_CAPACITY, 3))
        self._n_ev = np.zeros(1, dtype=np.int64)
        self._scratch = stepper.scratch(SEGMENTS)
        self._k_out = np.zeros(lumped.N_OUTPUT + stepper.N_EXTRA)
        self._rates = (np.zeros(RATES), np.zeros(RATES), np.zeros((2, 5)))   # scratch of the Python paths
        self._layout_outputs()
        env = self.params.env            # what _check calls a blow-up: pressures past 10 x the highest, the finger
        self._bounds = (10.0 * max(env.supply_pressure, env.atmosphere_pressure),   # past ten ribbon lengths
                        10.0 * self.params.finger.ribbon.length)
        self._refresh()

    def _history(self, capacity):
        """(Re)allocate the command histories with ``capacity`` entries per row, keeping what they hold."""
        old = getattr(self, "_H_t", None)
        H_t, H_u = np.full((5, capacity), math.inf), np.zeros((5, capacity))
        if old is None:
            H_t[:, 0] = -math.inf
            H_u[stepper.SUPPLY, 0] = signals.INPUT_START["supply_on"]
            self._H_n = np.ones(5, dtype=np.int64)
        else:
            n = old.shape[1]
            H_t[:, :n], H_u[:, :n] = old, self._H_u
        self._H_t, self._H_u = H_t, H_u

    def _setup_method(self):
        num = self.numerics
        if num.method in ("esdirk3", "sdirk2"):
            self._tab = dirk.tableau(num.method)
        else:                                  # rk4 and scipy integrate in Python; esdirk3 is there for replay
            self._tab = dirk.tableau("esdirk3")
        adaptive = num.method != "sdirk2"
        self._atol = num.rtol * TYPICAL if adaptive else NEWTON_ATOL
        order = dirk.TABLEAUS["esdirk3" if adaptive else "sdirk2"]["embedded_order"]
        self._ctl = np.zeros(dirk.N_CONTROL)
        self._ctl[dirk.K_ADAPTIVE] = 1.0 if adaptive else 0.0
        self._ctl[dirk.K_RTOL] = num.rtol
        self._ctl[dirk.K_H_MAX] = num.step
        self._ctl[dirk.K_H_MIN] = 1e-12 if adaptive else 1e-9
        self._ctl[dirk.K_H_FIXED] = num.step
        self._ctl[dirk.K_NEWTON_KAPPA] = num.newton_kappa if adaptive else 1e-3
        self._ctl[dirk.K_MAX_NEWTON] = 8 if adaptive else 10
        self._ctl[dirk.K_EVENTS] = 1.0
        self._ctl[dirk.K_HULL_SLACK] = HULL_SLACK
        self._ctl[dirk.K_ERR_EXPONENT] = -1.0 / (order + 1) if order else 0.0
        # free steps: the reduced-order finger's steps go past the communication points (dense output). The pymunk
        # finger moves the state between its coupling steps, so its chambers' steps end at each of them.
        self._ctl[dirk.K_DENSE] = 1.0 if num.method == "esdirk3" and self.finger.kind == "rom" else 0.0
        self._ctl[dirk.K_NEWTON_CONTRACTION] = 1.0 if adaptive else 0.0    # sdirk2: its update is its tolerance

    def initial_state(self):
        """Both chambers vented at atmospheric pressure and temperature, finger open at rest."""
        env, x = self.params.env, np.zeros(lumped.N_STATE)
        for ip, cp in ((P_C, self.params.close_chamber), (P_R, self.params.release_chamber)):
            x[ip] = env.atmosphere_pressure
            x[ip + 1] = env.atmosphere_pressure * cp.dead_volume / (R_AIR * env.atmosphere_temperature)
        x[Q1] = self.finger.initial_deflection()
        return x

    # ---- ports -----------------------------------------------------------------------------------------------
    def set_input(self, name, value):
        """Command a valve, or the supply (0..1), from the current time on."""
        if self._command(self.time, name, value):
            self._restart()
            self._refresh()

    def set_inputs(self, names, values):
        changed = False
        for name, value in zip(names, values):
            changed = self._command(self.time, name, value) or changed
        if changed:
            self._restart()
            self._refresh()

    def _restart(self):
        """An input changed now: the steps the integrator took past the clock held the old inputs. Forget them and
        their events; the next step starts from the state now. Pad contact crossings alternate, so the last one's
        direction before the first forgotten one is the opposite of it."""
        self._look[dirk.L_VALID] = 0.0
        contacts = [d for _, kind, d in self._pending if kind == dirk.EV_CONTACT]
        if contacts:
            self._h[1] = -contacts[0]
        self._pending = []

    def _command(self, t, name, value):
        """Record a command at t; True if it changed the input."""
        i, value = command_index(INPUTS, name, value)
        n = self._H_n[i]
        if value == self._H_u[i, n - 1]:
            return False
        last = self._H_t[i, n - 1]
        if t < last:
            raise ValueError(f"{name} command at t={t} s precedes the last one at {last} s")
        if t == last:
            self._H_u[i, n - 1] = value
            return True
        if n == self._H_t.shape[1]:
            self._history(2 * n)
        self._H_t[i, n], self._H_u[i, n] = t, value
        self._H_n[i] = n + 1
        return True

    def supply_pressure(self, t):
        """The supply's absolute pressure at time t (s): the atmosphere plus supply_on times its gauge pressure."""
        return stepper._supply_at(self._H_t, self._H_u, self._H_n, self._env2, t)

    def _layout_outputs(self):
        """Where each output comes from: the kernel's output vector, or Python (the finger's, the events')."""
        kernel_names = list(lumped.OUTPUT) + [f"{v}_valve_opening" for v in signals.VALVE_NAMES] + [
            "valve_energy", "valve_power"]
        self._names = list(self.OUTPUTS)
        self._pos = {n: i for i, n in enumerate(self._names)}
        self._kmap = [kernel_names.index(n) if n in kernel_names else -1 for n in self._names]
        self._bools = {i for i, n in enumerate(self._names) if signals.BY_NAME[n].kind == "Boolean"}

    def _refresh(self):
        """The outputs now (after a command), from the kernel's vector and the finger."""
        stepper.write_outputs(float(self.time), self.x, self._y_open, self._e_coil, self._H_t, self._H_u, self._H_n,
                              self._VP, self._motor, self._env2, self.prm, self._k_out)
        self._values = None

    def _outputs_list(self):
        if self._values is None:
            y = self._k_out.tolist()
            vals = [y[k] if k >= 0 else 0.0 for k in self._kmap]
            pos = self._pos
            for name, value in self.finger.outputs(self, y).items():
                vals[pos[name]] = value
            ref = self.reference
            vals[pos["finger_open"]] = vals[pos["finger_gap"]] >= ref.gap_open - ref.band
            vals[pos["left_open_time"]] = self.left_open_time
            vals[pos["contact_time"]] = self.contact_time
            for i in self._bools:
                vals[i] = bool(vals[i])
            self._values = vals
        return self._values

    def outputs(self):
        """{name: value} of every output now (SI, gauge pressures)."""
        return dict(zip(self._names, self._outputs_list()))

    def output(self, name):
        return self._outputs_list()[self._pos[name]]

    def get_outputs(self, names):
        vals, pos = self._outputs_list(), self._pos
        return [vals[pos[n]] for n in names]

    # ---- stepping --------------------------------------------------------------------------------------------
    def do_step(self, t, h):
        """Advance from t (must equal self.time) to t + h, s."""
        if abs(t - self.time) > 1e-12 * max(1.0, abs(t)):
            raise ValueError(f"do_step at t={t} s but the plant is at {self.time} s")
        if not h > 0.0:
            raise ValueError(f"step h={h} s must be positive")
        t, h = float(t), float(h)
        self._check(t, self.x)
        self.finger.advance(self, t, h)
        self.time = t + h
        self._check(self.time, self.x)
        self._values = None

    @property
    def can_step_many(self):
        """Whether :meth:`do_steps` may advance it over many steps in one call (the reduced-order finger on the
        compiled step)."""
        return self.finger.kind == "rom" and self.numerics.method in ("esdirk3", "sdirk2")

    def do_steps(self, t_starts, hs, names):
        """Steps (t_starts[k] -> t_starts[k] + hs[k], consecutive, the first at the plant's time) with the inputs
        held, in one compiled call; returns each step's ``get_outputs(names)`` as row k of a float array (a boolean
        output as 0.0 / 1.0). The same arithmetic, and so the same numbers, as ``do_step`` and ``get_outputs`` after
        each step."""
        t_starts, hs = np.asarray(t_starts, dtype=float), np.asarray(hs, dtype=float)
        if abs(t_starts[0] - self.time) > 1e-12 * max(1.0, abs(t_starts[0])):
            raise ValueError(f"do_steps from t={t_starts[0]} s but the plant is at {self.time} s")
        if not np.all(hs > 0.0):
            raise ValueError("do_steps: every step must be positive")
        self._check(float(t_starts[0]), self.x)
        n = len(t_starts)
        outs = np.empty((n, len(self._k_out)))
        table = np.empty((n, len(names)))
        ev = np.zeros((EVENT_CAPACITY + 8 * n, 3))
        done = 0
        while done < n:
            n_ev = np.zeros(1, dtype=np.int64)
            status, k = stepper.plant_steps(*self._stepping_args(t_starts[done:], hs[done:], ev, n_ev), outs[done:])
            if k:                                    # a call that failed on its first step took none
                ends = t_starts[done:done + k] + hs[done:done + k]
                self._table_from(outs[done:done + k], ends, ev[:n_ev[0]].tolist(), names, table[done:done + k])
            done += k
            if status == stepper.FAIL_CAPACITY:
                t0 = float(t_starts[done])
                self._grow_scratch(t0, t0 + float(hs[done]))
                continue
            if status != dirk.OK:
                t0 = float(t_starts[done])
                self.time = t0
                raise PlantNumericalError(self._failure(status, t0, t0 + float(hs[done])))
        self.time = float(t_starts[-1] + hs[-1])
        self._check(self.time, self.x)
        self._values = None
        return table

    def _stepping_args(self, first, second, ev, n_ev):
        """The arguments ``stepper.plant_step`` takes (``first``, ``second``: t0, t1) and ``stepper.plant_steps``
        takes before its output rows (the step starts and lengths): the plant's arrays and the event log."""
        seg, buf, pts = self._scratch
        A, b, bhat, c = self._tab
        return (first, second, self.x, self._y_open, self._e_coil, self._H_t, self._H_u, self._H_n, self._VP,
                self._tau, self._motor, self._env2, self.prm, A, b, bhat, c, self._ctl, self._atol, ev, n_ev,
                self._kstats, self._h, self._look, seg, buf, pts, self._k_out)

    def load_code(self, many=True, replay=False):
        """Load the compiled code the plant's steps run, without running it (``jit.bind``: arguments of the types
        those calls pass): :meth:`do_steps`' (``many``) or :meth:`do_step`'s, and with ``replay``
        :meth:`prepare_replay`'s. For a caller that times its simulation and counts loading code, as importing
        modules, before it. The steps of rk4 and scipy run in Python (nothing to load); the replay is esdirk3's
        whatever the plant's own method. Nothing at all with ``HCM_KERNEL=python``."""
        one, t_out = np.ones(1), np.ones(2)
        ev, n_ev = np.zeros((1, 3)), np.zeros(1, dtype=np.int64)
        if self.can_step_many and many:
            jit.bind(stepper.plant_steps, *self._stepping_args(one, one, ev, n_ev), np.empty((1, len(self._k_out))))
        elif self.can_step_many:
            jit.bind(stepper.plant_step, *self._stepping_args(0.0, 1.0, ev, n_ev))
        if replay:
            jit.bind(stepper.replay, *self._replay_args(0.0, self._ctl, t_out, np.empty((2, lumped.N_STATE)), ev, n_ev,
                                                        self._scratch))

    def _table_from(self, outs, ends, events, names, table):
        """get_outputs(names) rows into ``table`` from the kernel's output rows at the step ends, the events taken in
        order (those pending from earlier steps first; those past the last end stay pending): the same values as
        :meth:`_outputs_list` after each step, a column at a time."""
        n, pos = len(ends), self._pos
        timing = {"left_open_time": np.empty(n), "contact_time": np.empty(n)}
        due = self._due_events(events, ends[-1])
        row = 0
        for te, kind, direction in due:             # an event at te shows from the first step ending at or after it
            upto = int(np.searchsorted(ends, te, side="left"))
            timing["left_open_time"][row:upto], timing["contact_time"][row:upto] = self.left_open_time, self.contact_time
            row = max(row, upto)
            self.record_event(float(te), dirk.EVENT_NAMES[int(kind)], int(direction))
        timing["left_open_time"][row:], timing["contact_time"][row:] = self.left_open_time, self.contact_time
        self._k_out[:] = outs[-1]
        self._values = None
        finger = self.finger.output_columns(self, outs)
        ref = self.reference
        for j, name in enumerate(names):
            i = pos[name]
            if name in timing:
                col = timing[name]
            elif name in finger:
                col = finger[name]
            elif name == "finger_open":
                col = outs[:, self._kmap[pos["finger_gap"]]] >= ref.gap_open - ref.band
            elif self._kmap[i] >= 0:
                col = outs[:, self._kmap[i]]
            else:
                col = np.zeros(n)
            table[:, j] = col.astype(bool) if i in self._bools else col

    def step_chambers(self, t0, t1):
        """Advance the state array, the valves and the histories from t0 to t1 (the plant's method), then write
        the kernel's outputs at t1; events are recorded. The finger's plug-in calls this."""
        t0, t1 = float(t0), float(t1)          # one compiled signature: an int time would compile another
        if self.numerics.method not in ("esdirk3", "sdirk2"):    # rk4, scipy: integrated in Python
            seg = self.segments(t0, t1)
            self.integrate(t0, seg, t1)
            buf, pts = stepper.finish_scratch(t0, t1, self._H_n, self.params.valves)
            stepper.finish_step(t0, t1, self.x, self._y_open, self._e_coil, self._H_t, self._H_u, self._H_n,
                                self._VP, self._motor, self._env2, self.prm, buf, pts, self._k_out)
            self._values = None
            return
        while True:
            self._n_ev[0] = 0
            status = stepper.plant_step(*self._stepping_args(t0, t1, self._ev, self._n_ev))
            if status != stepper.FAIL_CAPACITY:
                break
            self._grow_scratch(t0, t1)
        if self._n_ev[0] or self._pending:
            self._take_events(self._due_events(self._ev[:self._n_ev[0]].tolist(), t1))
        self._values = None
        if status != dirk.OK:
            raise PlantNumericalError(self._failure(status, t0, t1))

    def _due_events(self, found, t):
        """The pending events and those just ``found`` (rows t, kind, direction; both in time order, the found ones
        later) up to time t (s), in order; the later ones stay pending."""
        events = self._pending + [tuple(e) for e in found]
        due = [e for e in events if e[0] <= t]
        self._pending = events[len(due):]
        return due

    def _grow_scratch(self, t0, t1):
        """A plant step from t0 to t1 found its segment scratch too small: twice the rows, and room for every command
        and PWM edge up to a free step past t1."""
        rows = self._scratch[0].shape[0]
        self._scratch = stepper.scratch(2 * rows + 8 * int(self._H_n.sum())
                                        + self._pwm_edges(t0, t1 + self._ctl[dirk.K_H_MAX]))

    def _segment_scratch(self, t0, t1):
        """stepper.scratch large enough for the segments over [t0, t1] of the commands in the histories."""
        return stepper.scratch(8 * (int(self._H_n.sum()) + 8) + 4 * self._pwm_edges(t0, t1))

    def _pwm_edges(self, t0, t1):
        return sum(int(2 * (t1 - t0) * v.pwm_frequency) + 4 for v in self.params.valves if v.drive == "pwm")

    def segments(self, t0, t1):
        """The inputs over [t0, t1] as dirk segments: intervals on which every valve opening is one exponential and
        the motor push and supply are constant (rows dirk.S_*). t0 must be the plant's time."""
        if abs(t0 - self.time) > 1e-12 * max(1.0, abs(t0)):
            raise ValueError(f"segments from t={t0} s but the plant is at {self.time} s")
        seg, buf, pts = self._segment_scratch(t0, t1)
        n = stepper.build_segments(t0, t1, self._y_open, self._H_t, self._H_u, self._H_n, self._VP, self._motor,
                                   self._env2, seg, buf, pts)
        if n < 0:
            raise AssertionError("the segments' scratch is sized from the histories and the PWM edges")
        return seg[:n].copy()

    def replay(self, commands, t_out):
        """A whole run of the commands ``[(t, input, value), ...]`` (t ascending, >= the plant's time) in one kernel
        call, the state interpolated at each time of ``t_out`` (ascending; the last one ends the run): an array of
        shape (len(t_out), N_STATE). The adaptive method only (esdirk3: dense output); events are recorded."""
        return self.prepare_replay(commands, t_out)()

    def prepare_replay(self, commands, t_out):
        """:meth:`replay` in two parts: everything but the integration now (the commands, the scratch, the kernel's
        compiled code loaded), and a callable returned that integrates and returns the states. Called in another
        thread, that callable holds the GIL only to pass the kernel its arguments and to take the events after it."""
        if self.numerics.method != "esdirk3":
            raise ModelConfigError(f"replay needs numerics.method = 'esdirk3', not {self.numerics.method!r}")
        for t, name, value in commands:
            self._command(t, name, value)
        t_out = np.asarray(t_out, dtype=float)
        t_end = float(t_out[-1])
        seg, buf, pts = self._segment_scratch(self.time, t_end)
        x_out = np.empty((len(t_out), lumped.N_STATE))
        ctl = self._ctl.copy()
        ctl[dirk.K_DENSE] = 1.0
        ev = np.zeros((max(EVENT_CAPACITY, 8 * len(commands) + 64), 3))
        n_ev = np.zeros(1, dtype=np.int64)
        integrate = jit.bind(stepper.replay, *self._replay_args(t_end, ctl, t_out, x_out, ev, n_ev, (seg, buf, pts)))

        def finish():
            status = integrate()
            if status == stepper.FAIL_CAPACITY:
                raise AssertionError("the replay's scratch is sized from the histories and the PWM edges")
            self._take_events(ev[:n_ev[0]])
            self._look[dirk.L_VALID] = 0.0          # x is the end of a step
            if status != dirk.OK:
                raise PlantNumericalError(self._failure(status, self.time, t_end))
            self.time = t_end
            self._values = None
            return x_out
        return finish

    def _replay_args(self, t_end, ctl, t_out, x_out, ev, n_ev, scratch):
        """``stepper.replay``'s arguments: from the plant's time to ``t_end`` with the control vector ``ctl``, the
        states at ``t_out`` into ``x_out``, the event log, the segment scratch (seg, buf, pts)."""
        A, b, bhat, c = self._tab
        return (self.time, t_end, self.x, self._y_open, self._e_coil, self._H_t, self._H_u, self._H_n, self._VP,
                self._tau, self._motor, self._env2, self.prm, A, b, bhat, c, ctl, self._atol, t_out, x_out, ev, n_ev,
                self._kstats, self._h, *scratch, self._k_out)

    def _failure(self, status, t0, t1):
        what = {dirk.FAIL_STEP: "no step converged down to the smallest allowed",
                dirk.FAIL_DOMAIN: "the state left the model's domain (a pressure, air mass or volume not positive)",
                dirk.FAIL_EVENTS: "more finger events in one step than the event log holds"}[status]
        return f"the {self.numerics.method} integration from t={t0:.9g} s to {t1:.9g} s failed: {what}"

    def _take_events(self, rows):
        for te, kind, direction in rows:
            self.record_event(float(te), dirk.EVENT_NAMES[int(kind)], int(direction))

    def record_event(self, t, kind, direction):
        """Note a finger event (dirk.EVENT_NAMES; direction of the middle's motion, -1 closing) at time t, s.

        A snap's onset is the first time the gap falls below the open well's end after the finger was last reopened
        (at the start, or after a pad contact, once the gap rises past it again): a finger that rocks about the well's
        end before it snaps keeps its first crossing. Its contact is the first pad contact after the onset.
        """
        self.events.append((t, kind, direction))
        if kind == "leave_open":
            if direction < 0 and self._armed:
                self.left_open_time, self.contact_time, self._armed = t, -1.0, False
            elif direction > 0 and self.contact_time >= 0.0:
                self._armed = True
        elif kind == "pad_contact" and direction < 0 and self.left_open_time >= 0.0 and self.contact_time < 0.0:
            self.contact_time = t

    # ---- the explicit and the scipy reference paths (Python) --------------------------------------------------
    def integrate(self, t0, seg, t_end):
        """Integrate the state array from t0 to t_end over the input segments ``seg`` in Python: rk4 or scipy (a
        subclass may bring its own method: cosim.baseline). The valves are moved on by the caller."""
        (self._integrate_rk4 if self.numerics.method == "rk4" else self._integrate_scipy)(t0, seg, t_end)

    def _step_events(self, t, h, x0, x1):
        """The finger's events inside one step of the explicit or scipy path, located as the kernel locates them
        (the cubic Hermite interpolant of q1 on the step's ends), so that these paths report the snap too."""
        if self.prm[lumped.F_MODE] != lumped.MODAL or h <= 0.0:
            return
        levels = np.zeros(3)
        dirk._event_levels(self.prm, levels)
        last = self._h[1] if self._h[1] != 0.0 else (1.0 if x0[Q1] > levels[dirk.EV_CONTACT] else -1.0)
        self._n_ev[0] = 0
        status, _, self._h[1] = dirk._log_events(t, h, x0, x1, levels, self._ev, self._n_ev, self._kstats, last)
        if status != dirk.OK:
            raise PlantNumericalError(self._failure(status, t, t + h))
        self._take_events(self._ev[:self._n_ev[0]])

    def _f(self, t, x, seg, k, u, dx):
        dirk.inputs_at(t, seg, k, self._tau, u)
        if not lumped.rhs(t, x, u, self.prm, dx, *self._rates):
            raise PlantNumericalError(f"the state left the model's domain at t={t:.9g} s")
        return dx.copy()

    def _jac(self, t, x, seg, k, u):
        J = np.zeros((lumped.N_STATE, lumped.N_STATE))
        dirk.inputs_at(t, seg, k, self._tau, u)
        lumped.jacobian(t, x, u, self.prm, J, *self._rates)
        return J

    def _integrate_rk4(self, t0, seg, t_end):
        """Classical RK4 at the fixed step, refused or sub-stepped beyond RK4_SAFETY times its linearised stability
        limit (the larger of the Jacobian's spectral radius and the chambers' stiffness bound, before every step)."""
        u, dx = np.zeros(lumped.N_INPUT), np.zeros(lumped.N_STATE)
        t = t0
        for k in range(seg.shape[0]):
            tb = min(seg[k, dirk.S_TB], t_end)
            while t < tb - 1e-15:
                f = lambda tt, xx: self._f(tt, xx, seg, k, u, dx)   # noqa: E731
                remaining = tb - t
                n = max(1, math.ceil(remaining / self.numerics.step - 1e-9))
                h = remaining / n
                rho = max(float(np.max(np.abs(np.linalg.eigvals(self._jac(t, self.x, seg, k, u))))),
                          self.pneumatic_stiffness_bound(seg[k]))
                h_max = RK4_SAFETY * RK4_STABILITY / rho
                if h > h_max:
                    if self.numerics.on_unstable == "refuse":
                        raise UnstableStepError(f"explicit rk4 at t={t:.6g} s", h, h_max)
                    h = remaining / math.ceil(remaining / h_max)
                    self.stats["substeps_for_stability"] += 1
                x = self.x
                k1 = f(t, x)
                k2 = f(t + 0.5 * h, x + 0.5 * h * k1)
                k3 = f(t + 0.5 * h, x + 0.5 * h * k2)
                k4 = f(t + h, x + h * k3)
                self.x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
                self._step_events(t, h, x, self.x)
                t = tb if h >= remaining * (1 - 1e-12) else t + h
                self._kstats[dirk.ST_STEPS] += 1

    def _integrate_scipy(self, t0, seg, t_end):
        """The adaptive reference: solve_ivp (Radau, the analytic Jacobian) across each segment."""
        from scipy.integrate import solve_ivp

        u, dx = np.zeros(lumped.N_INPUT), np.zeros(lumped.N_STATE)
        # absolute floors 1e-4 of Newton's scales (1e-3 Pa, 1e-13 kg, 1e-10 m): resolving the states' round-off
        # instead (TYPICAL x rtol: 1e-7 Pa, 1e-17 kg) drives Radau to 0.2 us steps once a chamber nears the supply
        atol = NEWTON_ATOL * SCIPY_ATOL_FRACTION
        for k in range(seg.shape[0]):
            ta, tb = max(seg[k, dirk.S_TA], t0), min(seg[k, dirk.S_TB], t_end)
            if tb <= ta:
                continue
            sol = solve_ivp(lambda tt, xx: self._f(tt, xx, seg, k, u, dx), (ta, tb), self.x, method="Radau",
                            jac=lambda tt, xx: self._jac(tt, xx, seg, k, u), rtol=self.numerics.scipy_rtol,
                            atol=atol)
            if not sol.success:
                raise PlantNumericalError(f"scipy Radau from t={ta:.9g} s: {sol.message}")
            for i in range(len(sol.t) - 1):
                self._step_events(sol.t[i], sol.t[i + 1] - sol.t[i], sol.y[:, i], sol.y[:, i + 1])
            self.x = sol.y[:, -1].copy()
            self._kstats[dirk.ST_RHS] += sol.nfev
            self._kstats[dirk.ST_STEPS] += len(sol.t) - 1

    def explicit_stable_step(self):
        """The smallest step explicit RK4 may take anywhere in the plant's range, s: RK4_SAFETY times its stability
        limit over the larger of the Jacobian's spectral radius now and the chambers' stiffness bound with every valve
        fully open (what sub-stepping falls to while the valves are open)."""
        row = np.zeros(dirk.SEG_COLS)
        row[dirk.S_Y0:dirk.S_Y0 + 4] = 1.0
        u = np.zeros(lumped.N_INPUT)
        rho = float(np.max(np.abs(np.linalg.eigvals(self._jac(self.time, self.x, self.segments(self.time, self.time
                                                                                                + 1e-3), 0, u)))))
        return RK4_SAFETY * RK4_STABILITY / max(rho, self.pneumatic_stiffness_bound(row), 1e-300)

    def pneumatic_stiffness_bound(self, seg_row):
        """Upper bound on the chambers' eigenvalues, 1/s: n R T / V times the steepest flow slope of the open valves.

        The ISO 6358 slope is steepest at p2/p1 -> 1, on the laminar branch (slope ``a`` of ``phi``); a state inside
        a step can get there even when the Jacobian at the step's start (choked flow, slope 0) shows no stiffness.
        """
        from plant_models.constants import RHO_REF, T_REF
        from plant_models.flow import flow_function

        p = self.params
        bound = 0.0
        for cp, ip, valves, j0 in ((p.close_chamber, P_C, (p.inlet, p.exhaust), 0),
                                   (p.release_chamber, P_R, (p.release_inlet, p.release_exhaust), 2)):
            V = cp.dead_volume + cp.wall_compliance * max(self.x[ip] - p.env.atmosphere_pressure, 0.0)
            T = self.x[ip] * V / (self.x[ip + 1] * R_AIR)
            slope = 0.0
            for j, v in enumerate(valves, start=j0):
                y_max = max(seg_row[dirk.S_Y0 + j], seg_row[dirk.S_TARGET + j], 0.0)
                slope += (y_max * v.sonic_conductance * RHO_REF * math.sqrt(T_REF / T)
                          * -flow_function(1.0, v.critical_ratio, v.laminar_ratio)[1])
            bound = max(bound, cp.polytropic_exponent * R_AIR * T / V * slope)
        return bound

    # ---- checks ----------------------------------------------------------------------------------------------
    def _check(self, t, x):
        v = x.tolist()
        p_c, p_r, q1 = v[P_C], v[P_R], v[Q1]
        p_hi, q1_max = self._bounds
        if math.isfinite(sum(v)) and 0.0 < p_c < p_hi and 0.0 < p_r < p_hi and abs(q1) <= q1_max:
            return
        if not math.isfinite(sum(v)):
            bad = [STATE[i] for i in np.flatnonzero(~np.isfinite(x))]
            raise PlantNumericalError(f"non-finite state {', '.join(bad)} at t={t:.6g} s")
        for i, p in ((P_C, p_c), (P_R, p_r)):
            if not 0.0 < p < p_hi:
                raise PlantNumericalError(f"{STATE[i]} = {p:.6g} Pa at t={t:.6g} s: the integration blew up")
        raise PlantNumericalError(f"finger deflection {q1:.6g} m at t={t:.6g} s: the integration blew up")

    # ---- statistics and state ----------------------------------------------------------------------------------
    def statistics(self):
        """How the integration went so far: the kernel's counters and the finger's. ``events``: the finger events
        recorded (``self.events``); ``events_located``: those the integrator located, which with free steps also
        counts the ones on steps past the clock that an input change then dropped (as steps and Newton iterations
        count those steps: they were computed)."""
        out = {name: int(v) for name, v in zip(dirk.STAT_NAMES, self._kstats)}
        out["events_located"] = out.pop("events")
        out["events"] = len(self.events)
        out.update(self.stats)
        out.update(getattr(self.finger, "stats", {}))
        return out

    def get_state(self):
        if not self.finger.can_roll_back:
            raise NotImplementedError(f"the {self.finger.kind} finger cannot be rolled back bit-exactly")
        arrays = (self.x, self._y_open, self._e_coil, self._H_t, self._H_u, self._H_n, self._kstats, self._h,
                  self._look, self._k_out)
        return (self.time, tuple(a.copy() for a in arrays), dict(self.stats), list(self.events), list(self._pending),
                self.left_open_time, self.contact_time, self._armed, self.finger.get_state())

    def set_state(self, state):
        (self.time, arrays, stats, events, pending, self.left_open_time, self.contact_time, self._armed,
         finger) = state
        (self.x, self._y_open, self._e_coil, self._H_t, self._H_u, self._H_n, self._kstats, self._h, self._look,
         self._k_out) = (a.copy() for a in arrays)
        self.stats = dict(stats)
        self.events = list(events)
        self._pending = list(pending)
        self.finger.set_state(finger)
        self._values = None
