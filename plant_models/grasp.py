"""Grasp-and-lift with the pymunk fingers, and the payload capacity by bisection (SI).

Protocol (:class:`GraspProtocol`): the payload rests on the table between the open fingers, centred at the height of
their middles; both bending units push the middles closed with ``close_force_factor`` times the chain's snap force
for ``close_time``, then the push ramps to zero over ``release_time`` (the bistable fingers hold without force);
after ``settle_time`` the base lifts at ``lift_speed`` by
``lift_distance`` and then holds still for ``hold_time``. Slip is the payload's drop relative to the base from the
start of the lift to the end (elastic sag of the fingers included). Held: the payload is off the table at the end
and its slip is below ``slip_limit``. A run stops early, not held, once the slip exceeds it. The slip can fall
back from its peak: by at most 0.8 mm for eight masses of 30 g-3 kg on the dome ribbon, run to the end of a
0.3 s hold. So a trial stopped this way could have ended up to about that far inside the limit.
"""

import math
from dataclasses import dataclass, replace

from plant_models.payload import PayloadParams, TableParams
from plant_models.pymunk_finger import ChainGeometry, ChainParams, PymunkFingers
from plant_models.ribbon import RIBBON_PNEUMATIC, RibbonParams

# The pneumatic ribbon with the buckled dome's bending rigidity, about 11x the flat ribbon's (paper II.A, ref. [22]):
# a what-if that lets the planar 0.381 mm finger hold a 30 mm roll; no scene uses it (every scene has the flat EI,
# docs/pymunk_finger.md "One calibration").
RIBBON_PNEUMATIC_DOME = RIBBON_PNEUMATIC.with_(rigidity_factor=11.0)


@dataclass(frozen=True)
class GraspProtocol:
    close_force_factor: float = 2.0   # closing push, times the chain's static snap force (assumed)
    close_time: float = 0.15          # s at full push
    release_time: float = 0.05        # s, the push ramps down to zero (a chamber venting; a step rebounds)
    settle_time: float = 0.1          # s after the push ends
    lift_speed: float = 0.05          # m/s (assumed: a slow pick)
    lift_distance: float = 0.02       # m
    hold_time: float = 2.0            # s, held still after the lift (issue: at least 2 s)
    slip_limit: float = 0.005         # m: more drop than this is "not held"
    table: TableParams | None = TableParams()
    outer_step: float = 1e-3          # s, one step() call


@dataclass(frozen=True)
class GraspResult:
    mass_g: float
    held: bool
    slip_mm: float
    squeeze_N: float                  # mean normal force per finger at the end (0 if dropped)
    gap_mm: float
    mirrored: bool


def grasp_and_lift(ribbon: RibbonParams, chain: ChainParams, payload: PayloadParams,
                   protocol: GraspProtocol = GraspProtocol()):
    """Run the grasp-and-lift protocol; returns a :class:`GraspResult`."""
    F_close = -protocol.close_force_factor * ChainGeometry(ribbon, chain).snap_point()[0]
    fingers = PymunkFingers(ribbon, chain, payload=payload, table=protocol.table)
    h = protocol.outer_step

    def run(duration, push):
        """``push()``: the push on each middle for the next outer step, N along +w. A push held over the step is
        the units' law with no units and that motor force: the compiled sub-step loop, the same numbers as
        ``step(h, lambda w, wd: push())`` without a Python call per sub-step."""
        for _ in range(max(1, round(duration / h))):
            fingers.step_units(h, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, motor_force=-push())
            if abs(fingers.slip) > protocol.slip_limit:
                return                                 # dropped (see the module's docstring)
    run(protocol.close_time, lambda: F_close)
    t_release = fingers.time + protocol.release_time
    run(protocol.release_time, lambda: F_close * max(0.0, t_release - fingers.time) / protocol.release_time)
    run(protocol.settle_time, lambda: 0.0)
    fingers.mark_slip_reference()
    fingers.lift(protocol.lift_speed)
    run(protocol.lift_distance / protocol.lift_speed, lambda: 0.0)
    fingers.lift(0.0)
    run(protocol.hold_time, lambda: 0.0)
    slip = fingers.slip
    held = (not fingers.payload_on_table()) and abs(slip) < protocol.slip_limit
    return GraspResult(payload.mass * 1e3, bool(held), slip * 1e3, fingers.squeeze if held else 0.0,
                       fingers.gap * 1e3, fingers.mirrored)


def capacity(ribbon: RibbonParams, chain: ChainParams, payload: PayloadParams,
             protocol: GraspProtocol = GraspProtocol(), m_low=0.001, m_high=1.0, tol=0.05):
    """Largest payload mass held (kg) by bisection on ``payload.mass`` to a relative tolerance ``tol``.

    Assumes held(m) is monotone. Returns (capacity_kg, results) with every trial's :class:`GraspResult`.
    """
    trials = []

    def held(m):
        r = grasp_and_lift(ribbon, chain, replace(payload, mass=m), protocol)
        trials.append(r)
        return r.held
    return largest_held(held, m_low, m_high, tol), trials


def largest_held(held, m_low, m_high, tol):
    """Largest m in [m_low, m_high] with held(m), by geometric bisection to a ratio 1 + tol (held monotone).

    0 if even m_low is not held; m_high if it is held.
    """
    if not held(m_low):
        return 0.0
    if held(m_high):
        return m_high
    while m_high / m_low > 1.0 + tol:
        m = math.sqrt(m_low * m_high)
        if held(m):
            m_low = m
        else:
            m_high = m
    return m_low


def payload_summary(result: GraspResult, capacity_kg=None):
    """The summary.json ``"payload"`` block: mass_g, held, slip_mm and capacity_g (None unless a capacity run)."""
    return {"mass_g": result.mass_g, "held": result.held, "slip_mm": result.slip_mm,
            "capacity_g": None if capacity_kg is None else capacity_kg * 1e3}


def pull_summary(t, pull, pulled_out, t_start):
    """The pull test's part of summary.json ``"hold"`` from the recorded columns (SI arrays, flags as 0/1).

    ``pull_out_N``: the pull at which the payload slipped (0.0 if it was not held when the pull began; None if it
    had not slipped by the end); ``pull_max_N``: the largest pull applied; ``pulled_out``; ``t_pull_out_s``.
    """
    import numpy as np
    out = np.flatnonzero(np.asarray(pulled_out) > 0.5)
    before = np.asarray(pull)[:out[0]] if out.size else np.asarray(pull)
    peak = float(np.max(before)) if before.size else 0.0
    return {"pull_out_N": peak if out.size else None, "pull_max_N": float(np.max(pull)) if len(pull) else 0.0,
            "pulled_out": bool(out.size), "t_pull_out_s": float(t[out[0]]) if out.size else None,
            "pull_start_s": t_start}


def fabric_summary(fabric, sheets_lifted, top_sheet_only, pull=None):
    """summary.json ``"fabric"``: the fabric's name and sheets, what was lifted at the end, the pull-out force."""
    return {"fabric": fabric.name, "sheets": fabric.sheets, "sheets_lifted": int(round(float(sheets_lifted[-1]))),
            "top_sheet_only": bool(top_sheet_only[-1] > 0.5),
            "pull_out_N": None if pull is None else pull["pull_out_N"]}
