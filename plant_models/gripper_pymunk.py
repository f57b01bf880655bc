"""The pymunk fingers as the finger plug-in of ``gripper.GripperPlant``, coupled to its chambers by operator splitting.

Each coupling step ``dt`` (``Numerics.coupling_step``): (1) the fingers advance by ``dt`` in their own stable
sub-steps, each finger pushed by its bending units with the chamber pressures held at the step's start and the
contact evaluated at that finger's current middle deflection (the unilateral push of ``chamber.py``); (2) the
chambers advance by ``dt`` with the plant's integrator, seeing the fingers' mean middle deflection move linearly over
the step (the kernel's PRESCRIBED finger: the units' swept volume, both ways). The splitting is first order in
``dt`` in the coupling.

Payloads rest between two simulated fingers; ``Lift`` raises the gripper base after the grasp.
"""

import functools
import math
from dataclasses import dataclass

from plant_models import lumped
from plant_models.errors import ModelConfigError
from plant_models.lumped import P_C, P_R, Q1, V1
from plant_models.reference import StaticReference


@dataclass(frozen=True)
class Lift:
    """The gripper base rises at ``speed`` (m/s) from ``t_start`` (s) by ``distance`` (m)."""

    t_start: float = math.inf
    speed: float = 0.05
    distance: float = 0.02


class PymunkFinger:
    """The pymunk chain fingers (``pymunk_finger.PymunkFingers``) as a finger plug-in; see the module docstring."""

    kind = "pymunk"
    can_roll_back = False     # pymunk's warm-start caches cannot be restored bit-exactly (docs/pymunk_finger.md)

    def __init__(self, params, chain, payload=None, table=None, lift=None, coupling_step=5e-4, pull=None,
                 drive=None, descend=None):
        from plant_models.drive import DriveState
        from plant_models.pymunk_finger import PymunkFingers

        if not coupling_step > 0.0:
            raise ModelConfigError(f"numerics.coupling_step = {coupling_step!r} s: must be > 0")
        self.params, self.chain, self.payload, self.lift_plan = params, chain, payload, lift or Lift()
        self.coupling_step = coupling_step
        self.fingers = PymunkFingers(params.finger.ribbon, chain, payload=payload, table=table, pull=pull,
                                     descend=descend)
        self.drive = None if drive is None else DriveState(drive)        # plant_models.drive: the motor's crank
        self.reference = reference(params, chain, payload)
        self.parameters = lumped.pack(params, self.fingers.w_open)
        self.payload_start = self._payload_y()
        self.stats = {"pymunk_step_s": self.fingers.dt, "mirrored": self.fingers.mirrored,
                      "fingers_simulated": len(self.fingers.fingers)}
        self._lift_phase = "before"        # before, lifting, done
        self._gap = self._surface_gap()
        self._in_contact = False

    def initial_deflection(self):
        return self.fingers.w

    # ---- stepping --------------------------------------------------------------------------------------------
    def advance(self, plant, t, h):
        n = max(1, math.ceil(h / self.coupling_step - 1e-9))
        gaps = [(t, self._gap)]
        for i in range(n):
            ta, tb = t + i * h / n, t + (i + 1) * h / n
            self._couple(plant, ta, tb - ta)
            gaps.append((tb, self._surface_gap()))
        self._gap = gaps[-1][1]
        self._events(plant, gaps)

    def _couple(self, plant, t, dt):
        self._update_lift(t)
        f, x = self.fingers, plant.x
        w0 = f.w
        law, rate = self._units(x[P_C], x[P_R], t, dt, w0)
        f.step_units(dt, *law, self.params.motor.at(t), close_s_rate=rate)
        w1 = f.w
        x[Q1], x[V1] = w0, (w1 - w0) / dt          # the chambers see the middle move linearly over the step
        plant.step_chambers(t, t + dt)
        x[Q1] = w1

    def _units(self, p_close, p_release, t, dt, w):
        """The units' push law for ``PymunkFingers.step_units``, pressures held over the step: ((k_c, free_c, w_c,
        k_r, free_r, w_r) as N/m, m, m, with F(w) = k_r max(free_r - (w - w_r), 0) - k_c max(free_c - (w_c - w), 0)
        along +w; rate of free_c, m/s). A scene's drive takes the closing unit's place (its tip moves in the step)."""
        p = self.params
        p_atm = p.env.atmosphere_pressure
        w_c, w_r = self.fingers.w_open, -self.fingers.w_open
        cc, cr = p.close_chamber, p.release_chamber
        free_c = cc.unit_area * (p_close - p_atm) / cc.unit_stiffness if cc.units else -math.inf
        free_r = cr.unit_area * (p_release - p_atm) / cr.unit_stiffness if cr.units else -math.inf
        k_c, k_r, rate = cc.unit_stiffness, cr.unit_stiffness, 0.0
        if self.drive is not None:
            k_c, free_c, rate = self.drive.unit(t, dt, w, w_c)
        return (k_c, free_c, w_c, k_r, free_r, w_r), rate

    def _events(self, plant, gaps):
        """The snap's onset and the pads' contact over one plant step, interpolated linearly in the gap between the
        coupling steps (``gaps``: (t, surface gap)). Contact itself is pymunk's, read at the step's end."""
        ref = self.reference
        for (ta, ga), (tb, gb) in zip(gaps[:-1], gaps[1:]):
            if (ga >= ref.gap_leave > gb) or (ga < ref.gap_leave <= gb):
                plant.record_event(ta + (tb - ta) * (ga - ref.gap_leave) / (ga - gb), "leave_open",
                                   -1 if gb < ga else 1)
        touching = self.fingers.pads_touch()
        if touching == self._in_contact:
            return
        self._in_contact = touching
        t_event = gaps[-1][0]
        for (ta, ga), (tb, gb) in zip(gaps[:-1], gaps[1:]):
            if (ga - ref.gap_closed) * (gb - ref.gap_closed) <= 0.0 and ga != gb:
                t_event = ta + (tb - ta) * (ga - ref.gap_closed) / (ga - gb)
        plant.record_event(t_event, "pad_contact", -1 if touching else 1)

    def _update_lift(self, t):
        """Start the lift at its time and stop it at its end, once each (a stop also empties the fingers' output
        caches: repeated at every coupling step of a hold, it cost the recomputation of the middles)."""
        plan = self.lift_plan
        if self._lift_phase == "before" and t >= plan.t_start - 1e-12:
            self.fingers.mark_slip_reference()
            self.fingers.lift(plan.speed)
            self._lift_phase = "lifting"
        if self._lift_phase == "lifting" and t >= plan.t_start + plan.distance / plan.speed - 1e-12:
            self.fingers.lift(0.0)
            self._lift_phase = "done"

    # ---- outputs ---------------------------------------------------------------------------------------------
    def _surface_gap(self):
        """Gap between the pads' surfaces at the middles, m (negative where pymunk lets them overlap)."""
        return self.fingers.gap - 2.0 * self.fingers.pad_radius

    def _payload_y(self):
        body = self.fingers.payload.body if self.fingers.payload is not None else None
        return None if body is None else float(body.position[1])

    def outputs(self, plant, y):
        f = self.fingers
        g = self._surface_gap()
        floor = self.reference.gap_closed if self.payload is not None else 0.0
        py = self._payload_y()
        return {
            "finger_gap": max(g, floor),
            "pad_penetration": max(0.5 * (floor - g), 0.0),
            "finger_deflection": f.w,
            "finger_velocity": f.w_dot,
            "finger_closed": bool(f.w < 0.0),
            "pad_contact": bool(f.pads_touch()),
            "squeeze_force": f.squeeze,
            "payload_held": bool(f.payload_held),
            "payload_slip": f.slip,
            "payload_height": 0.0 if py is None else py - self.payload_start,
            **self._test_outputs(y),
        }

    def _test_outputs(self, y):
        """The pull test's, the fabric's and the drive's outputs (plant_models.signals; 0 / False without them) and
        the push with the drive's in it."""
        f = self.fingers
        lifted = f.payload.lifted() if hasattr(f.payload, "lifted") else []
        out = {"payload_pull": f.pull_force, "payload_pulled_out": f.pull_out is not None,
               "payload_sheets_lifted": float(len(lifted)),
               "payload_top_sheet_only": bool(lifted) and lifted == [len(f.payload.sheets) - 1],
               "drive_angle": 0.0, "drive_force": 0.0}
        if self.drive is not None:
            out.update(self.drive.outputs())
            out["push_force"] = float(y[lumped.OUTPUT.index("push_force")]) - self.drive.force
        return out

    def get_state(self):
        raise NotImplementedError("the pymunk fingers cannot be rolled back bit-exactly (docs/pymunk_finger.md)")

    def set_state(self, state):
        raise NotImplementedError("the pymunk fingers cannot be rolled back bit-exactly (docs/pymunk_finger.md)")


def PymunkGripperPlant(params, numerics, chain, payload=None, table=None, lift=None, t0=0.0, pull=None, drive=None,
                       descend=None):
    """The gripper plant with the pymunk fingers: ``GripperPlant`` with a :class:`PymunkFinger` plugged in.
    ``pull``, ``drive``, ``descend``: the scene's pull test, servo drive and descent (plant_models.payload, .drive)."""
    from plant_models.gripper import GripperPlant

    finger = PymunkFinger(params, chain, payload, table, lift, numerics.coupling_step, pull, drive, descend)
    return GripperPlant(params, numerics, finger=finger, t0=t0)


@functools.lru_cache(maxsize=32)
def reference(params, chain, payload=None):
    """The static reference of the pymunk fingers: gap_open from the chain's open equilibrium, gap_leave at its fold
    under a middle push, gap_closed where the pads meet each other or the payload (docs/architecture.md)."""
    from plant_models.pymunk_finger import ChainGeometry

    r = params.finger.ribbon
    geom = ChainGeometry(r, chain)
    w_open = geom.middle(geom.open_state(+1.0)[0])
    F_snap, w_fold = geom.snap_point()
    cos_t, sin_t = math.cos(r.tilt), math.sin(r.tilt)
    pads = 2.0 * (0.5 * r.t + chain.pad_thickness)       # the pads' surfaces lie this much inside the centre lines

    def gap(w):
        return r.L_f + 2.0 * (w * cos_t - 0.5 * r.chord * sin_t) - pads
    contact = payload.contact_width if payload is not None else 0.0
    return StaticReference.build(params, gap, w_open, w_fold, F_snap, contact)
