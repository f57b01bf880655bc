"""One plant step as one kernel: the inputs as segments, the integration, the valves and the outputs.

``plant_step`` is what ``GripperPlant.do_step`` runs (one call from Python per communication step): it cuts
``[t0, t1]`` (with free steps, ``[t0, t1 + h_max]``: see ``plant_step``) into segments on which every input is smooth
(``build_segments``: the valves' delayed commands and PWM edges and seating instants, the motor's switching, the
supply's commands), integrates the state over them (``dirk.advance``), moves each valve's opening and coil energy to
``t1`` and forgets what can no longer act, and writes the outputs at ``t1``.

Command histories: arrays ``H_t``, ``H_u`` (rows: the four valves, then the supply) with counts ``H_n``; parameters:
``VP`` (a valve's row per ``valve.pack``), ``VP_SUP`` (the supply's: no delay, proportional), ``motor`` (force,
t_on, t_off), ``env2`` (atmosphere, supply gauge).
"""

import numpy as np

from plant_models import lumped
from plant_models.chamber import RATES
from plant_models.dirk import (K_DENSE, K_H_MAX, L_FA, L_FB, L_TA, L_TB, L_VALID, L_XA, L_XB, N_LOOK, OK, S_MOTOR,
                               S_PSUP, S_TA, S_TARGET, S_TB, S_Y0, SEG_COLS, _hermite_state, advance)
from plant_models.jit import kernel
from plant_models.valve import (V_DEAD, V_POWER, breaks, coil, energy, forget, max_breaks, opening, relax, seat_time,
                                target)

SUPPLY = 4                      # the supply's row in the command histories
N_EXTRA = 6                     # outputs after the model's: the four openings, coil energy, coil power
FAIL_CAPACITY = -1              # a scratch array is too small: the caller grows it and calls again

SUPPLY_PARAMS = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 0.0])     # a "valve" with no delay or lag, proportional


@kernel(inline=True)
def _motor_at(motor, t):
    return motor[0] if motor[1] <= t < motor[2] else 0.0


@kernel(inline=True)
def _supply_at(H_t, H_u, H_n, env2, t):
    u = coil(SUPPLY_PARAMS, H_t[SUPPLY], H_u[SUPPLY], H_n[SUPPLY], t)
    return env2[0] + u * env2[1]


@kernel
def build_segments(t0, t1, y0, H_t, H_u, H_n, VP, motor, env2, seg, buf, pts):
    """Cut [t0, t1] into rows of ``seg`` (dirk.S_* columns) on which every input is one smooth piece; returns the
    number of rows, or FAIL_CAPACITY when ``seg``, ``buf`` or ``pts`` is too small. ``y0``: openings at t0."""
    need = H_n[SUPPLY] + 2
    for j in range(4):
        need += max_breaks(VP[j], H_n[j], t0, t1)
    if need > buf.shape[0] or need + 2 > pts.shape[0]:
        return FAIL_CAPACITY
    m = 0
    for j in range(4):
        m = breaks(VP[j], H_t[j], H_u[j], H_n[j], t0, t1, VP[j, V_DEAD], buf, m)
    m = breaks(SUPPLY_PARAMS, H_t[SUPPLY], H_u[SUPPLY], H_n[SUPPLY], t0, t1, 0.0, buf, m)
    if m < 0 or m + 2 > buf.shape[0]:
        return FAIL_CAPACITY
    for tc in (motor[1], motor[2]):
        if t0 < tc < t1:
            buf[m] = tc
            m += 1
    # sorted unique break points with the ends
    if m > 32:
        buf[:m] = np.sort(buf[:m])
    for i in range(1, m):
        v = buf[i]
        j = i - 1
        while j >= 0 and buf[j] > v:
            buf[j + 1] = buf[j]
            j -= 1
        buf[j + 1] = v
    pts[0] = t0
    k = 1
    for i in range(m):
        if buf[i] > pts[k - 1] and buf[i] < t1:
            pts[k] = buf[i]
            k += 1
    pts[k] = t1
    k += 1
    y = y0.copy()
    goal = np.empty(4)
    rows = 0
    for i in range(k - 1):
        a, b = pts[i], pts[i + 1]
        mid = 0.5 * (a + b)
        for j in range(4):
            goal[j] = target(VP[j], coil(VP[j], H_t[j], H_u[j], H_n[j], mid - VP[j, V_DEAD]))
        while True:                              # split the piece where an armature seats
            cut = b
            for j in range(4):
                cut = min(cut, seat_time(VP[j], a, y[j], goal[j]))
            if cut <= a:                         # an armature a rounding error from its seat: it is seated
                for j in range(4):
                    if seat_time(VP[j], a, y[j], goal[j]) <= a:
                        y[j] = 0.0
                continue
            if rows >= seg.shape[0]:
                return FAIL_CAPACITY
            seg[rows, S_TA], seg[rows, S_TB] = a, cut
            for j in range(4):
                seg[rows, S_Y0 + j] = y[j]
                seg[rows, S_TARGET + j] = goal[j]
            seg[rows, S_MOTOR] = _motor_at(motor, 0.5 * (a + cut))
            seg[rows, S_PSUP] = _supply_at(H_t, H_u, H_n, env2, 0.5 * (a + cut))
            rows += 1
            for j in range(4):
                seated = seat_time(VP[j], a, y[j], goal[j]) <= cut
                y[j] = 0.0 if seated else relax(VP[j], y[j], goal[j], cut - a)
            if cut >= b:
                break
            a = cut
    return rows


@kernel
def plant_step(t0, t1, x, y_open, e_coil, H_t, H_u, H_n, VP, tau, motor, env2, prm, A, b, bhat, c, ctl, atol,
               ev, n_ev, stats, hstate, look, seg, buf, pts, out):
    """Advance the plant from t0 to t1 (see the module docstring). ``out``: the model's outputs (lumped.OUTPUT) then
    the four openings, the coil energy (J) and the coil power (W), at t1. Returns dirk's status, or FAIL_CAPACITY
    (nothing changed: grow ``seg``/``buf``/``pts`` and call again).

    With ``ctl[K_DENSE]`` (free steps) the integration is not cut at t1: its steps go their own way over the inputs
    as they stand, up to ``h_max`` past t1, and ``x`` at t1 is interpolated in the step that holds it (cubic
    Hermite). That step is kept in ``look`` (dirk.L_*); the next call starts from its end, or, if it reaches past
    that call's t1 too, only interpolates. The caller clears ``look[L_VALID]`` when an input changes: the steps past
    t1 assumed the inputs held, so the next call starts from ``x`` at t1 again. Events of the steps past t1 are
    logged too; the caller releases them when the clock passes them."""
    if ctl[K_DENSE] > 0.0 and look[L_VALID] > 0.0 and look[L_TB] >= t1:
        if not _fits(t0, t1, H_n, VP, buf, pts):
            return FAIL_CAPACITY
        _interpolate(look, t1, x)
        return finish_step(t0, t1, x, y_open, e_coil, H_t, H_u, H_n, VP, motor, env2, prm, buf, pts, out)
    t_end = t1 + ctl[K_H_MAX] if ctl[K_DENSE] > 0.0 else t1
    rows = build_segments(t0, t_end, y_open, H_t, H_u, H_n, VP, motor, env2, seg, buf, pts)
    if rows < 0 or not _fits(t0, t_end, H_n, VP, buf, pts):
        return FAIL_CAPACITY
    t_out = np.empty(1)
    t_out[0] = t1
    x_out = np.empty((1, x.shape[0]))
    if ctl[K_DENSE] > 0.0:
        if look[L_VALID] > 0.0:                      # go on from the end of the last step
            t_s, x_s = look[L_TB], look[L_XB:L_XB + x.shape[0]].copy()
        else:
            t_s, x_s = t0, x.copy()
        status = advance(x_s, t_s, seg[:rows], tau, prm, A, b, bhat, c, ctl, atol, t_out, x_out, ev, n_ev, stats,
                         hstate, look)
        if status == OK:
            x[:] = x_out[0]
    else:
        status = advance(x, t0, seg[:rows], tau, prm, A, b, bhat, c, ctl, atol, t_out, x_out, ev, n_ev, stats,
                         hstate, look)
    if status != OK:
        return status
    return finish_step(t0, t1, x, y_open, e_coil, H_t, H_u, H_n, VP, motor, env2, prm, buf, pts, out)


@kernel(inline=True)
def _interpolate(look, t, x):
    """The state at t inside the step kept in ``look`` (dirk.L_*) into ``x``."""
    n = x.shape[0]
    h = look[L_TB] - look[L_TA]
    _hermite_state((t - look[L_TA]) / h, h, look[L_XA:L_XA + n], look[L_FA:L_FA + n], look[L_XB:L_XB + n],
                   look[L_FB:L_FB + n], x)


@kernel
def plant_steps(t_starts, hs, x, y_open, e_coil, H_t, H_u, H_n, VP, tau, motor, env2, prm, A, b, bhat, c, ctl, atol,
                ev, n_ev, stats, hstate, look, seg, buf, pts, out, outs):
    """``plant_step`` over consecutive steps (t_starts[k], t_starts[k] + hs[k]), each step's outputs into row k of
    ``outs``: the same arithmetic as one call per step. Returns (status, steps done)."""
    for k in range(t_starts.shape[0]):
        status = plant_step(t_starts[k], t_starts[k] + hs[k], x, y_open, e_coil, H_t, H_u, H_n, VP, tau, motor, env2,
                            prm, A, b, bhat, c, ctl, atol, ev, n_ev, stats, hstate, look, seg, buf, pts, out)
        if status != OK:
            return status, k
        outs[k, :] = out
    return OK, t_starts.shape[0]


@kernel
def replay(t0, t_end, x, y_open, e_coil, H_t, H_u, H_n, VP, tau, motor, env2, prm, A, b, bhat, c, ctl, atol, t_out,
           x_out, ev, n_ev, stats, hstate, seg, buf, pts, out):
    """The plant from t0 to t_end over the commands in its histories in one call: the segments, the integration
    (``ctl`` with K_DENSE: the state interpolated at each time of ``t_out`` into the rows of ``x_out``), then the
    valves and outputs at t_end (``out``, as plant_step). Returns dirk's status, or FAIL_CAPACITY when ``seg``, ``buf``
    or ``pts`` is too small (sized by the caller from the histories and the PWM edges)."""
    rows = build_segments(t0, t_end, y_open, H_t, H_u, H_n, VP, motor, env2, seg, buf, pts)
    if rows < 0:
        return FAIL_CAPACITY
    status = advance(x, t0, seg[:rows], tau, prm, A, b, bhat, c, ctl, atol, t_out, x_out, ev, n_ev, stats, hstate,
                     np.zeros(N_LOOK))
    if status != OK:
        return status
    return finish_step(t0, t_end, x, y_open, e_coil, H_t, H_u, H_n, VP, motor, env2, prm, buf, pts, out)


@kernel(inline=True)
def _fits(t0, t1, H_n, VP, buf, pts):
    """Whether ``buf`` and ``pts`` can hold any one valve's breaks over [t0, t1]."""
    for j in range(4):
        if max_breaks(VP[j], H_n[j], t0, t1) + 2 > min(buf.shape[0], pts.shape[0]):
            return False
    return True


@kernel
def finish_step(t0, t1, x, y_open, e_coil, H_t, H_u, H_n, VP, motor, env2, prm, buf, pts, out):
    """After the state reached t1: the valves' openings and coil energy at t1, the histories trimmed, the outputs.
    Returns OK, or FAIL_CAPACITY with nothing changed when ``buf``/``pts`` cannot hold a valve's breaks."""
    if not _fits(t0, t1, H_n, VP, buf, pts):
        return FAIL_CAPACITY
    for j in range(4):
        y_open[j] = opening(VP[j], H_t[j], H_u[j], H_n[j], y_open[j], t0, t1, buf, pts)
        e_coil[j] += energy(VP[j], H_t[j], H_u[j], H_n[j], t0, t1, buf, pts)
        H_n[j] = forget(H_t[j], H_u[j], H_n[j], t1, VP[j])
    H_n[SUPPLY] = forget(H_t[SUPPLY], H_u[SUPPLY], H_n[SUPPLY], t1, SUPPLY_PARAMS)
    write_outputs(t1, x, y_open, e_coil, H_t, H_u, H_n, VP, motor, env2, prm, out)
    return OK


@kernel
def write_outputs(t, x, y_open, e_coil, H_t, H_u, H_n, VP, motor, env2, prm, out):
    """The outputs at t (see plant_step) into ``out``; False outside the model's domain."""
    u = np.empty(lumped.N_INPUT)
    for j in range(4):
        u[j] = y_open[j]
    u[lumped.U_MOTOR] = _motor_at(motor, t)
    u[lumped.U_PSUP] = _supply_at(H_t, H_u, H_n, env2, t)
    ok = lumped.outputs(t, x, u, prm, out, np.empty(RATES), np.empty(RATES), np.empty((2, 5)))
    n = lumped.N_OUTPUT
    power = 0.0
    total = 0.0
    for j in range(4):
        out[n + j] = y_open[j]
        total += e_coil[j]
        power += VP[j, V_POWER] * coil(VP[j], H_t[j], H_u[j], H_n[j], t)
    out[n + 4] = total
    out[n + 5] = power
    return ok


def finish_scratch(t0, t1, H_n, valves):
    """(buf, pts) large enough for finish_step over [t0, t1] (``valves``: the plant's ValveParams)."""
    need = max(int(n) + (2 * (int((t1 - t0) * v.pwm_frequency) + 3) if v.drive == "pwm" else 0)
               for n, v in zip(H_n, valves)) + 8
    return np.empty(need), np.empty(need + 2)


def scratch(rows):
    """Scratch arrays for ``rows`` segments: (seg, buf, pts)."""
    return np.empty((rows, SEG_COLS)), np.empty(rows + 16), np.empty(rows + 18)
