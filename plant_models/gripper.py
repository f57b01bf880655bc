"""The gripper plant: two pneumatic chambers (closing and release) with their valves, driving the finger pair.

``rhs(t, x)`` and ``jacobian(t, x)`` are the continuous model on the state array (layout in ``STATE``); the valve
openings are exact functions of time computed by the valve actuators. :class:`GripperPlant` is the stepped block
that ``hcm run``, the co-simulation master and the FMU slave all advance.

The closing chamber's bending units rest against the ribbon in its open state and push it toward -w; the release
chamber's units rest where the free ribbon's closed state would be and push it toward +w. Each chamber feeds one unit
per finger, so that energy is spent only at a mode change, in either direction (paper II.B, IV.B).
"""

import math
from dataclasses import dataclass, field

import numpy as np

from plant_models import integrators as ig
from plant_models.chamber import ChamberParams, ChamberRates, Environment
from plant_models.constants import R_AIR
from plant_models.errors import PlantNumericalError, UnstableStepError
from plant_models.finger_rom import FingerParams, RomFinger
from plant_models.valve import ValveActuator, command_index, ValveParams

RK4_SAFETY = 0.8   # fraction of RK4's linearised stability limit that a step may use (the Jacobian changes within it)

BOUND_SLACK = 5e-3  # pressure-hull slack in units of the pressure tolerance atol (10 Pa): 0.05 Pa, 5x Newton's

STATE = ("p_close", "m_close", "p_release", "m_release", "q1", "q2", "v1", "v2", "m_supplied", "m_vented")
P_C, M_C, P_R, M_R, Q1, Q2, V1, V2, M_SUP, M_VENT = range(len(STATE))

INPUTS = ("inlet_valve_cmd", "exhaust_valve_cmd", "release_inlet_valve_cmd", "release_exhaust_valve_cmd")

OUTPUTS = {  # name: (unit, description)
    "chamber_pressure": ("Pa", "closing chamber pressure, gauge"),
    "release_chamber_pressure": ("Pa", "release chamber pressure, gauge"),
    "chamber_temperature": ("K", "closing chamber air temperature"),
    "finger_gap": ("m", "gap between the fingers' pads at their middles"),
    "finger_deflection": ("m", "ribbon middle deflection from its chord, + toward open"),
    "finger_velocity": ("m/s", "rate of finger_deflection"),
    "finger_closed": ("1", "the ribbon's middle is past its chord, in the closed well (docs/architecture.md)"),
    "finger_open": ("1", "finger within the open band"),
    "pad_contact": ("1", "a pad touches the other finger or the payload"),
    "squeeze_force": ("N", "pad contact force on one finger"),
    "push_force": ("N", "bending units' net force on one ribbon's middle, + toward open"),
    "air_mass_used": ("kg", "air mass drawn from the supply"),
    "valve_energy": ("J", "electrical energy of all valve coils"),
    "valve_power": ("W", "electrical power of all valve coils now"),
    "payload_held": ("1", "payload present, gripper closed and friction 2 mu F >= m g"),
    "inlet_valve_opening": ("1", "closing-chamber inlet valve opening"),
    "exhaust_valve_opening": ("1", "closing-chamber exhaust valve opening"),
    "release_inlet_valve_opening": ("1", "release-chamber inlet valve opening"),
    "release_exhaust_valve_opening": ("1", "release-chamber exhaust valve opening"),
}


@dataclass(frozen=True)
class MotorPush:
    """A motor pushing the ribbon's middle closed with a constant force (the paper's motor-driven gripper, III.B).

    ``force`` (N, > 0 closes) acts from ``t_on`` to ``t_off`` (s); replaces the pneumatic units' push.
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
    """How the plant integrates."""

    method: str = "sdirk2"       # "sdirk2" (implicit), "rk4" (explicit) or "scipy" (adaptive reference)
    step: float = 1.0e-4         # internal step, s (sdirk2, rk4); the macro step is split into steps <= this
    on_unstable: str = "refuse"  # rk4 beyond its stability limit: "refuse" or "substep"
    rtol: float = 1e-6           # Newton / scipy relative tolerance
    scipy_rtol: float = 1e-10


class GripperModel:
    """The continuous model: rhs, Jacobian, outputs, equilibria. Valve openings come from ``openings(t)``."""

    def __init__(self, params: GripperParams):
        self.params = params
        self.finger = RomFinger(params.finger)
        env = params.env
        self.close = ChamberRates(params.close_chamber, params.inlet, params.exhaust, env)
        self.release = ChamberRates(params.release_chamber, params.release_inlet, params.release_exhaust, env)
        self.w_close_rest = self.finger.q1_open       # closing units' rest point (open ribbon)
        self.w_release_rest = -self.finger.q1_open    # release units' rest point (free closed ribbon)
        self.atol = np.array([10.0, 1e-9, 10.0, 1e-9, 1e-6, 1e-6, 1e-4, 1e-4, 1e-9, 1e-9])
        self.gap_open = self.finger.gap(self.finger.q1_open)
        self.gap_closed = max(self.finger.contact_gap, self.finger.gap(-self.finger.q1_open))
        self.fold_force, self.q1_fold = self.finger.fold()
        self.gap_leave = self.finger.gap(self.q1_fold)   # the open well ends here (docs/architecture.md)
        self.openings = lambda t: (0.0, 0.0, 0.0, 0.0)

    def initial_state(self):
        """Both chambers vented at atmospheric pressure and temperature, finger open at rest."""
        env, x = self.params.env, np.zeros(len(STATE))
        for ip, im, ch in ((P_C, M_C, self.close), (P_R, M_R, self.release)):
            cp = ch.cp
            V = cp.dead_volume
            x[ip] = env.atmosphere_pressure
            x[im] = env.atmosphere_pressure * V / (R_AIR * env.atmosphere_temperature)
        x[Q1] = self.finger.q1_open
        return x

    def _evaluate(self, t, x):
        y = self.openings(t)
        c = self.close.evaluate(x[P_C], x[M_C], self.w_close_rest - x[Q1], -x[V1], y[0], y[1])
        r = self.release.evaluate(x[P_R], x[M_R], x[Q1] - self.w_release_rest, x[V1], y[2], y[3])
        F = r.force - c.force - self.params.motor.at(t)
        a1, a2, J = self.finger.accelerations(x[Q1], x[Q2], x[V1], x[V2], F)
        return c, r, F, a1, a2, J

    def rhs(self, t, x):
        c, r, _, a1, a2, _ = self._evaluate(t, x)
        return np.array([c.pdot, c.mdot, r.pdot, r.mdot, x[V1], x[V2], a1, a2,
                         c.q_in + r.q_in, c.q_out + r.q_out])

    def jacobian(self, t, x):
        c, r, _, _, _, (J1, J2) = self._evaluate(t, x)
        n = len(STATE)
        J = np.zeros((n, n))
        # chamber derivatives are ordered (p, m, s_r, s_r_dot); s_r = rest - q1 (closing), q1 - rest (release)
        for ch, ip, im, sgn in ((c, P_C, M_C, -1.0), (r, P_R, M_R, 1.0)):
            for row, d in ((ip, ch.d_pdot), (im, ch.d_mdot)):
                J[row, ip], J[row, im], J[row, Q1], J[row, V1] = d[0], d[1], sgn * d[2], sgn * d[3]
            for row, d in ((M_SUP, ch.d_q_in), (M_VENT, ch.d_q_out)):
                J[row, ip] += d[0]
                J[row, im] += d[1]
                J[row, Q1] += sgn * d[2]
                J[row, V1] += sgn * d[3]
        J[Q1, V1] = J[Q2, V2] = 1.0
        # push force F = F_release - F_close and its derivatives
        dF = np.zeros(n)
        dF[P_C], dF[M_C] = -c.d_force[0], -c.d_force[1]
        dF[P_R], dF[M_R] = r.d_force[0], r.d_force[1]
        dF[Q1] = c.d_force[2] + r.d_force[2]
        for row, Jr in ((V1, J1), (V2, J2)):
            J[row, Q1] += Jr[0]
            J[row, Q2] += Jr[1]
            J[row, V1] += Jr[2]
            J[row, V2] += Jr[3]
            J[row] += Jr[4] * dF
        return J

    # ---- outputs ---------------------------------------------------------------------------------------------
    def pneumatic_stiffness_bound(self, t, x):
        """Upper bound on the chambers' eigenvalues, 1/s: n R T / V times the steepest flow slope of the open valves.

        The ISO 6358 slope is steepest at p2/p1 -> 1, on the laminar branch (slope ``a`` of ``phi``); a state inside
        a step can get there even when the Jacobian at the step's start (choked flow, slope 0) shows no stiffness.
        """
        from plant_models.constants import RHO_REF, T_REF
        from plant_models.flow import flow_function

        y = self.openings(t)
        bound = 0.0
        for ch, ip, im, ys in ((self.close, P_C, M_C, y[:2]), (self.release, P_R, M_R, y[2:])):
            cp = ch.cp
            V = cp.dead_volume + cp.wall_compliance * max(x[ip] - self.params.env.atmosphere_pressure, 0.0)
            T = x[ip] * V / (x[im] * R_AIR)
            slope = sum(yv * v.sonic_conductance * RHO_REF * math.sqrt(T_REF / T)
                        * -flow_function(1.0, v.critical_ratio, v.laminar_ratio)[1]
                        for yv, v in zip(ys, (ch.inlet, ch.exhaust)))
            bound = max(bound, cp.polytropic_exponent * R_AIR * T / V * slope)
        return bound

    def band(self):
        return self.params.state_band * (self.gap_open - self.gap_closed)

    def outputs(self, t, x, valves):
        c, r, F, _, _, _ = self._evaluate(t, x)
        env, finger = self.params.env, self.finger
        g = finger.gap(x[Q1])
        squeeze = finger.contact(x[Q1], x[V1])[0]
        closed = x[Q1] < 0.0
        payload = self.params.finger.payload_mass > 0.0 and self.params.finger.payload_diameter > 0.0
        out = {
            "chamber_pressure": x[P_C] - env.atmosphere_pressure,
            "release_chamber_pressure": x[P_R] - env.atmosphere_pressure,
            "chamber_temperature": c.T,
            "finger_gap": g,
            "finger_deflection": x[Q1],
            "finger_velocity": x[V1],
            "finger_closed": bool(closed),
            "pad_contact": bool(g < finger.contact_gap),
            "finger_open": bool(g >= self.gap_open - self.band()),
            "squeeze_force": squeeze,
            "push_force": F,
            "air_mass_used": x[M_SUP],
            "valve_energy": sum(v.energy for v in valves),
            "valve_power": sum(v.p.coil_power * v.drive(t) for v in valves),
            "payload_held": bool(payload and closed and finger.squeeze_capacity(squeeze)),
        }
        for name, v in zip(("inlet", "exhaust", "release_inlet", "release_exhaust"), valves):
            out[f"{name}_valve_opening"] = v.opening(t)
        return out

    # ---- statics ---------------------------------------------------------------------------------------------
    def snap_pressure(self):
        """Quasi-static closing-chamber gauge pressure at which the open well vanishes, Pa.

        At the fold the unit pushes with F_fold while the ribbon has moved (q1_open - q1_fold) into it:
        ``A p = F_fold + k (q1_open - q1_fold)``.
        """
        cp = self.params.close_chamber
        return (self.fold_force + cp.unit_stiffness * (self.finger.q1_open - self.q1_fold)) / cp.unit_area


class GripperPlant:
    """The stepped plant block: inputs, do_step, outputs, whole-state get/set (see docs/architecture.md)."""

    INPUTS = INPUTS
    OUTPUTS = OUTPUTS

    def __init__(self, params: GripperParams | None = None, numerics: Numerics | None = None, t0=0.0):
        self.params = params or GripperParams()
        self.numerics = numerics or Numerics()
        self.model = GripperModel(self.params)
        self.valves = [ValveActuator(v, t0) for v in self.params.valves]
        self.model.openings = self._openings
        self._opening_cache = {}
        self.x = self.model.initial_state()
        self.time = t0
        self.stats = {"steps": 0, "newton_iterations": 0, "halvings": 0, "substeps_for_stability": 0}
        self._out = None

    # ---- ports -----------------------------------------------------------------------------------------------
    def set_input(self, name, value):
        """Command a valve (0..1) from the current time on."""
        i, value = command_index(INPUTS, name, value)
        self.valves[i].command(self.time, value)
        self._opening_cache.clear()
        self._out = None

    def outputs(self):
        if self._out is None:
            self._out = self.model.outputs(self.time, self.x, self.valves)
        return self._out

    def output(self, name):
        return self.outputs()[name]

    def _openings(self, t):
        """Valve openings at t (memoised: Newton evaluates the same stage time several times)."""
        y = self._opening_cache.get(t)
        if y is None:
            y = self._opening_cache[t] = tuple(v.opening(t) for v in self.valves)
        return y

    # ---- stepping --------------------------------------------------------------------------------------------
    def do_step(self, t, h):
        """Advance from t (must equal self.time) to t + h, s."""
        if abs(t - self.time) > 1e-12 * max(1.0, abs(t)):
            raise ValueError(f"do_step at t={t} s but the plant is at {self.time} s")
        if h <= 0.0:
            raise ValueError(f"step h={h} s must be positive")
        num = self.numerics
        t_end = t + h
        self._check(t, self.x)
        if num.method == "scipy":
            x, nfev = ig.scipy_advance(self.model.rhs, self.model.jacobian, t, t_end, self.x,
                                       rtol=num.scipy_rtol, atol=self.model.atol * 1e-4)
            self.stats["rhs_evaluations"] = self.stats.get("rhs_evaluations", 0) + nfev
            self._commit(t_end, x)
        else:
            n = max(1, math.ceil(h / num.step - 1e-9))
            for i in range(n):
                ta, tb = t + i * h / n, t + (i + 1) * h / n
                self._advance_fixed(ta, tb - ta)
        self.time = t_end
        self._out = None

    def _advance_fixed(self, t, h):
        if self.numerics.method == "rk4":
            self._advance_rk4(t, h)
            return
        model = self.model
        steps = ig.sdirk2_halving(model.rhs, model.jacobian, t, self.x, h, model.atol, self.numerics.rtol,
                                  check=self._check_bounds)
        try:
            for t_end, x, iters, halvings in steps:
                self.stats["newton_iterations"] += iters
                self.stats["halvings"] += halvings
                self._commit(t_end, x)
        except ig.ConvergenceError as exc:
            raise PlantNumericalError(str(exc)) from exc

    def _advance_rk4(self, t, h):
        """Explicit RK4, refused or sub-stepped beyond RK4_SAFETY times its linearised stability limit.

        The limit is re-estimated before every sub-step from the larger of the Jacobian's spectral radius and the
        chambers' stiffness bound (opening a valve, or reaching the laminar branch, stiffens a chamber within a step).
        """
        model, t_end = self.model, t + h
        while t < t_end - 1e-15:
            remaining = t_end - t
            rho = max(ig.spectral_radius(model.jacobian(t, self.x)), model.pneumatic_stiffness_bound(t, self.x))
            h_max = RK4_SAFETY * ig.RK4_STABILITY / rho
            n = 1
            if remaining > h_max:
                if self.numerics.on_unstable == "refuse":
                    raise UnstableStepError(f"explicit rk4 at t={t:.6g} s", remaining, h_max)
                n = math.ceil(remaining / h_max)
                self.stats["substeps_for_stability"] += 1
            hs = remaining / n
            self._commit(t + hs, ig.rk4_step(model.rhs, t, self.x, hs))
            t += hs

    def _check_bounds(self, t, x):
        """Reject (for halving) a step whose chamber pressure leaves what its reservoirs and its start allow.

        A chamber's pressure stays within the hull of the supply, the atmosphere and its own pressure at the step's
        start, unless the ribbon compresses its bending units (contact while the ribbon moves into the unit).
        An L-stable method at a step far beyond the chamber's time constant may overshoot that hull by a little;
        a shorter step removes it.
        """
        env = self.params.env
        for ip, cp, sgn, rest in ((P_C, self.params.close_chamber, -1.0, self.model.w_close_rest),
                                  (P_R, self.params.release_chamber, 1.0, self.model.w_release_rest)):
            p0 = self.x[ip]
            slack = BOUND_SLACK * self.model.atol[ip]     # what Newton's tolerance leaves undetermined
            lo = min(env.supply_pressure, env.atmosphere_pressure, p0) - slack
            hi = max(env.supply_pressure, env.atmosphere_pressure, p0) + slack
            pg = x[ip] - env.atmosphere_pressure
            contact = cp.units > 0 and cp.unit_area * pg / cp.unit_stiffness > sgn * (x[Q1] - rest)
            compressing = contact and sgn * x[V1] < 0.0
            if x[ip] < lo or (x[ip] > hi and not compressing):
                raise ig.ConvergenceError(f"{STATE[ip]} = {x[ip]:.9g} Pa at t={t:.9g} s is outside its reservoirs")

    def _commit(self, t, x):
        self._check(t, x)
        for v in self.valves:
            v.advance(t)
        self._opening_cache.clear()
        self.x = x
        self.stats["steps"] += 1

    def _check(self, t, x):
        env = self.params.env
        if not np.all(np.isfinite(x)):
            bad = [STATE[i] for i in np.flatnonzero(~np.isfinite(x))]
            raise PlantNumericalError(f"non-finite state {', '.join(bad)} at t={t:.6g} s")
        p_hi = 10.0 * max(env.supply_pressure, env.atmosphere_pressure)
        for i in (P_C, P_R):
            if not 0.0 < x[i] < p_hi:
                raise PlantNumericalError(f"{STATE[i]} = {x[i]:.6g} Pa at t={t:.6g} s: the integration blew up")
        if abs(x[Q1]) > 10.0 * self.params.finger.ribbon.length:
            raise PlantNumericalError(f"finger deflection {x[Q1]:.6g} m at t={t:.6g} s: the integration blew up")

    # ---- state -----------------------------------------------------------------------------------------------
    def get_state(self):
        return (self.time, self.x.copy(), [v.get_state() for v in self.valves], dict(self.stats))

    def set_state(self, state):
        self.time, x, valves, stats = state
        self.x = x.copy()
        for v, s in zip(self.valves, valves):
            v.set_state(s)
        self._opening_cache.clear()
        self.stats = dict(stats)
        self._out = None
