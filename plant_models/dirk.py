"""The plant's integrator kernel: diagonally implicit Runge-Kutta steps over piecewise-smooth inputs, with events.

``advance`` integrates the lumped model (``plant_models.lumped``) from ``t0`` across the *segments* of one call:
intervals ``[t_a, t_b]`` on which every input is smooth (valve openings are exact exponentials between their
breakpoints, see ``plant_models.valve``; the motor push and the supply pressure are constant). Steps never cross
a segment's end, land exactly on every requested output time, and locate the finger's events inside a step:

* ``EV_LEAVE``: the gap crosses ``gap_leave`` (the open well's end: the snap's onset);
* ``EV_CONTACT``: the gap crosses the contact gap (pad contact begins or ends). The contact force switches on there,
  a kink in the right-hand side, so a step that crosses it is retaken to end at the crossing;
* ``EV_CLOSED``: the middle crosses its chord (q1 = 0).
Event times come from the cubic Hermite interpolant of q1 (values and rates at both ends of the step): they are
interpolated, not read off a step or output grid.

Methods (``TABLEAUS``): ``esdirk3``, Kennedy & Carpenter's ESDIRK3(2)4L[2]SA (L-stable, stiffly accurate, third
order with a second-order embedded solution; Appl. Numer. Math. 44 (2003), the implicit part of ARK3(2)4L[2]SA),
with an adaptive step; ``sdirk2``, Alexander's two-stage second-order L-stable SDIRK at a fixed step, halved when
Newton fails. Stages are solved by a simplified Newton iteration on the analytic Jacobian (one LU per step), each
from a predictor (the linearised stage after an explicit first one, then extrapolation through the step's stages); the
error estimate is filtered through the same LU (Hairer & Wanner, Solving ODEs II, IV.8), so that stiff components do
not inflate it. A step is also refused when a chamber's pressure leaves the hull of its reservoirs (supply,
atmosphere, its own pressure at the step's start) without the ribbon compressing its units.
"""

import math

import numpy as np

from plant_models.chamber import CHAMBER_SLOTS, C_A, C_K, C_REST, C_SIGN, C_UNITS, RATES
from plant_models.jit import kernel
from plant_models.lumped import (CLOSE, ENV, F_CONTACT, F_LEAVE, F_MODE, MODAL, N_INPUT, N_STATE, P_C, P_R,
                                 Q1, RELEASE, U_PSUP, V1, gap, jacobian, rhs)

# segment columns: t_a, t_b, the valves' openings at t_a and the targets they relax to, motor force, supply
S_TA, S_TB, S_Y0, S_TARGET, S_MOTOR, S_PSUP = 0, 1, 2, 6, 10, 11
SEG_COLS = 12

# control vector
(K_ADAPTIVE, K_RTOL, K_H_MAX, K_H_MIN, K_H_FIXED, K_NEWTON_KAPPA, K_MAX_NEWTON, K_EVENTS, K_HULL_SLACK,
 K_ERR_EXPONENT, K_DENSE, K_NEWTON_CONTRACTION) = range(12)
N_CONTROL = 12

# statistics (accumulated across calls)
(ST_STEPS, ST_REJECTED, ST_NEWTON_FAILURES, ST_NEWTON_ITERATIONS, ST_RHS, ST_JACOBIANS, ST_HULL_REJECTIONS,
 ST_EVENT_RETAKES, ST_EVENTS) = range(9)
N_STATS = 9
STAT_NAMES = ("steps", "rejected_steps", "newton_failures", "newton_iterations", "rhs_evaluations",
              "jacobian_evaluations", "hull_rejections", "event_retakes", "events")

# the last step of a dense call (``advance``'s ``look``): valid flag, its start and end time, then the state and its
# derivative at the start and at the end, N_STATE each
L_VALID, L_TA, L_TB, L_XA = 0, 1, 2, 3
L_FA, L_XB, L_FB = L_XA + N_STATE, L_XA + 2 * N_STATE, L_XA + 3 * N_STATE
N_LOOK = L_XA + 4 * N_STATE

EV_LEAVE, EV_CONTACT, EV_CLOSED = 0, 1, 2
EVENT_NAMES = ("leave_open", "pad_contact", "closed")

OK, FAIL_STEP, FAIL_DOMAIN, FAIL_EVENTS = 0, 1, 2, 3

_G = 1767732205903.0 / 4055673282236.0
TABLEAUS = {
    "esdirk3": dict(
        A=[[0.0, 0.0, 0.0, 0.0],
           [_G, _G, 0.0, 0.0],
           [2746238789719.0 / 10658868560708.0, -640167445237.0 / 6845629431997.0, _G, 0.0],
           [1471266399579.0 / 7840856788654.0, -4482444167858.0 / 7529755066697.0,
            11266239266428.0 / 11593286722821.0, _G]],
        b_hat=[2756255671327.0 / 12835298489170.0, -10771552573575.0 / 22201958757719.0,
               9247589265047.0 / 10645013368117.0, 2193209047091.0 / 5459859503100.0],
        order=3, embedded_order=2),
    "sdirk2": dict(
        A=[[1.0 - math.sqrt(2.0) / 2.0, 0.0], [math.sqrt(2.0) / 2.0, 1.0 - math.sqrt(2.0) / 2.0]],
        b_hat=None, order=2, embedded_order=None),
}


def tableau(name):
    """(A, b, b_hat, c) arrays of a method in ``TABLEAUS`` (b = the last row of A: stiffly accurate)."""
    t = TABLEAUS[name]
    A = np.array(t["A"], dtype=float)
    b = A[-1].copy()
    b_hat = np.array(t["b_hat"], dtype=float) if t["b_hat"] is not None else b.copy()
    return A, b, b_hat, A.sum(axis=1)


# ---- linear algebra (small dense systems; no LAPACK needed in the kernel) -------------------------------------
@kernel
def lu_factor(M, piv):
    """LU with partial pivoting in place, U's diagonal kept as its reciprocals (lu_solve multiplies by them: a
    division's latency is several multiplications', and each Newton iteration solves once); False if singular."""
    n = M.shape[0]
    for k in range(n):
        p = k
        big = abs(M[k, k])
        for i in range(k + 1, n):
            if abs(M[i, k]) > big:
                big, p = abs(M[i, k]), i
        if big == 0.0 or not math.isfinite(big):
            return False
        piv[k] = p
        if p != k:
            for j in range(n):
                M[k, j], M[p, j] = M[p, j], M[k, j]
        inv = 1.0 / M[k, k]
        M[k, k] = inv
        for i in range(k + 1, n):
            M[i, k] *= inv
            f = M[i, k]
            if f != 0.0:
                for j in range(k + 1, n):
                    M[i, j] -= f * M[k, j]
    return True


@kernel
def lu_solve(M, piv, b):
    """Solve in place with the factors of lu_factor."""
    n = M.shape[0]
    for k in range(n):
        p = piv[k]
        if p != k:
            b[k], b[p] = b[p], b[k]
    for i in range(n):
        s = b[i]
        for j in range(i):
            s -= M[i, j] * b[j]
        b[i] = s
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= M[i, j] * b[j]
        b[i] = s * M[i, i]


# ---- inputs on a segment ----------------------------------------------------------------------------------------
@kernel
def inputs_at(t, seg, k, tau, u):
    """Inputs at time t on segment k: each valve relaxes from its opening at t_a toward its target with its lag
    ``tau`` (s; 0: at once), clipped at the seat (0)."""
    ta = seg[k, S_TA]
    for j in range(4):
        target = seg[k, S_TARGET + j]
        y = target
        if tau[j] > 0.0:
            y = target + (seg[k, S_Y0 + j] - target) * math.exp(-(t - ta) / tau[j])
        u[j] = y if y > 0.0 else 0.0
    u[4] = seg[k, S_MOTOR]
    u[5] = seg[k, S_PSUP]


# ---- one step -----------------------------------------------------------------------------------------------------
@kernel
def _inside_hull(x0, x1, u, prm, slack):
    """Whether each chamber's pressure stays within its reservoirs' hull (or the ribbon compresses its units)."""
    p_atm = prm[ENV + 1]
    for base, ip in ((CLOSE, P_C), (RELEASE, P_R)):
        ch = prm[base:base + CHAMBER_SLOTS]
        lo = min(u[U_PSUP], p_atm, x0[ip]) - slack
        hi = max(u[U_PSUP], p_atm, x0[ip]) + slack
        p = x1[ip]
        if p < lo:
            return False
        if p > hi:
            sign = ch[C_SIGN]
            s_r = sign * (x1[Q1] - ch[C_REST])
            pushing = ch[C_UNITS] > 0.0 and ch[C_A] * (p - p_atm) / ch[C_K] > s_r
            if not (pushing and sign * x1[V1] < 0.0):
                return False
    return True


@kernel
def _step(t, x, h, seg, k, tau, prm, A, b, bhat, c, ctl, atol, K, x_new, err, stats, w):
    """One DIRK step of size h from (t, x): x_new, and the filtered error estimate in err. False when Newton does not
    converge, an iterate leaves the model's domain, or a chamber leaves its reservoirs' hull: a smaller step."""
    s = A.shape[0]
    n = N_STATE
    u, dx, rc, rr, Jf, J, piv, z, base, scale = w
    rtol, kappa, max_newton = ctl[K_RTOL], ctl[K_NEWTON_KAPPA], int(ctl[K_MAX_NEWTON])
    by_contraction = ctl[K_NEWTON_CONTRACTION] > 0.0
    gh = A[s - 1, s - 1] * h
    theta = 1.0                     # Newton's contraction (none measured yet)
    inputs_at(t, seg, k, tau, u)
    if not jacobian(t, x, u, prm, J, rc, rr, Jf):
        return False
    stats[ST_JACOBIANS] += 1
    for i in range(n):
        for j in range(n):
            J[i, j] = -gh * J[i, j]
        J[i, i] += 1.0
        scale[i] = atol[i] + rtol * abs(x[i])
    if not lu_factor(J, piv):
        return False
    for i in range(s):
        tc = t + c[i] * h
        inputs_at(tc, seg, k, tau, u)
        for j in range(n):
            acc = x[j]
            for m in range(i):
                acc += h * A[i, m] * K[m, j]
            base[j] = acc
        if A[i, i] == 0.0:                       # explicit first stage
            if not rhs(tc, base, u, prm, dx, rc, rr, Jf):
                return False
            stats[ST_RHS] += 1
            K[i, :] = dx
            continue
        if i >= 2:
            # Newton starts from the stage derivative extrapolated (Lagrange in c, up to quadratic) through the
            # step's earlier stages: their nonlinearity carries over, where the linearised stage below would not
            m0 = max(0, i - 3)
            K[i, :] = 0.0
            for m in range(m0, i):
                wgt = 1.0
                for l in range(m0, i):
                    if l != m:
                        wgt *= (c[i] - c[l]) / (c[m] - c[l])
                for j in range(n):
                    K[i, j] += wgt * K[m, j]
        elif i == 1 and A[0, 0] == 0.0:
            # after an explicit first stage, Newton starts from the stage of the problem linearised at (t, x), which
            # saves it the first iteration: (I - gh J) K_1 = K_0 + a_10 h J K_0, that is
            # K_1 = (1 + r) (I - gh J)^-1 K_0 - r K_0 with r = a_10 / a_11, one solve with the step's LU
            r = A[1, 0] / A[1, 1]
            for j in range(n):
                K[i, j] = K[0, j]
            lu_solve(J, piv, K[i])
            for j in range(n):
                K[i, j] = (1.0 + r) * K[i, j] - r * K[0, j]
        elif i > 0:
            K[i, :] = K[i - 1, :]
        else:
            K[i, :] = 0.0
        converged = False
        conv_prev = math.inf
        for it in range(max_newton):
            for j in range(n):
                z[j] = base[j] + gh * K[i, j]
            stats[ST_NEWTON_ITERATIONS] += 1
            stats[ST_RHS] += 1
            if not rhs(tc, z, u, prm, dx, rc, rr, Jf):
                return False                     # an iterate left the domain
            for j in range(n):
                dx[j] -= K[i, j]
            lu_solve(J, piv, dx)
            conv = 0.0
            for j in range(n):
                K[i, j] += dx[j]
                e = abs(gh * dx[j]) / scale[j]
                if not (e <= conv):              # also catches NaN
                    conv = e if math.isfinite(e) else math.inf
            if conv == math.inf:
                return False
            # converged: an update below kappa or, with ctl[K_NEWTON_CONTRACTION], an iterate whose remaining error,
            # about theta / (1 - theta) times the update, is below it (theta: the contraction of the last two
            # updates, this stage's or, before its second, the step's last; Hairer & Wanner, Solving ODEs II, IV.8)
            if it > 0:
                theta = conv / conv_prev
            if conv < kappa or (by_contraction and theta < 1.0 and conv * theta < kappa * (1.0 - theta)):
                converged = True
                break
            conv_prev = conv
        if not converged:
            return False
    for j in range(n):
        acc = x[j]
        e = 0.0
        for m in range(s):
            acc += h * b[m] * K[m, j]
            e += h * (b[m] - bhat[m]) * K[m, j]
        x_new[j] = acc
        err[j] = e
    lu_solve(J, piv, err)
    inputs_at(t + h, seg, k, tau, u)
    if not _inside_hull(x, x_new, u, prm, ctl[K_HULL_SLACK]):
        stats[ST_HULL_REJECTIONS] += 1
        return False
    return True


@kernel
def _error_norm(x, x_new, err, atol, rtol):
    e = 0.0
    for j in range(N_STATE):
        sc = atol[j] + rtol * max(abs(x[j]), abs(x_new[j]))
        r = abs(err[j]) / sc
        if not (r <= e):
            e = r if math.isfinite(r) else math.inf
    return e


# ---- events -------------------------------------------------------------------------------------------------------
@kernel
def _hermite_q1(tau, q0, v0, q1, v1, h):
    """q1 at fraction tau of a step of size h from the cubic Hermite interpolant."""
    t2, t3 = tau * tau, tau * tau * tau
    return ((2.0 * t3 - 3.0 * t2 + 1.0) * q0 + (t3 - 2.0 * t2 + tau) * h * v0
            + (-2.0 * t3 + 3.0 * t2) * q1 + (t3 - t2) * h * v1)


@kernel
def _hermite_state(tau, h, x0, f0, x1, f1, out):
    """The state at fraction tau of a step from its values and derivatives at both ends (cubic Hermite).

    Written from x0 (h00 = 1 - h01), so that a component at rest over the step (x1 = x0, no rate), such as the air
    used during an unpowered hold, is exactly x0 and not x0 (h00 + h01), which rounds."""
    t2, t3 = tau * tau, tau * tau * tau
    h10, h01, h11 = t3 - 2.0 * t2 + tau, -2.0 * t3 + 3.0 * t2, t3 - t2
    for j in range(out.shape[0]):
        out[j] = x0[j] + h01 * (x1[j] - x0[j]) + h * (h10 * f0[j] + h11 * f1[j])


@kernel
def _event_levels(prm, levels):
    """q1 at which each event function vanishes: gap = gap_leave, gap = contact gap, q1 = 0."""
    g0 = gap(0.0, prm)
    slope = gap(1.0, prm) - g0                  # the gap is linear in q1
    levels[EV_LEAVE] = (prm[F_LEAVE] - g0) / slope
    levels[EV_CONTACT] = (prm[F_CONTACT] - g0) / slope
    levels[EV_CLOSED] = 0.0


@kernel
def _locate(level, q0, v0, q1, v1, h):
    """Fraction of the step at which the Hermite interpolant of q1 crosses ``level`` (a sign change is known)."""
    a, b = 0.0, 1.0
    fa = q0 - level
    for _ in range(60):
        m = 0.5 * (a + b)
        fm = _hermite_q1(m, q0, v0, q1, v1, h) - level
        if (fm < 0.0) == (fa < 0.0):
            a, fa = m, fm
        else:
            b = m
        if b - a < 1e-15:
            break
    return 0.5 * (a + b)


# ---- the driver ---------------------------------------------------------------------------------------------------
@kernel
def _log_events(t, h, x, x_new, levels, ev, n_ev, stats, last_contact):
    """Log the events inside the step (t, x) -> (t + h, x_new). Returns (status, the fraction of the step at which
    a new pad contact crossing lies or -1, the direction of the last contact crossing).

    Contact crossings alternate (begin, end, begin ...): one in the direction of the last is the same crossing again,
    found again because the step retaken to end at it stopped a rounding error short of it."""
    q0, v0, q1, v1 = x[Q1], x[V1], x_new[Q1], x_new[V1]
    retake = -1.0
    for kind in range(3):
        lv = levels[kind]
        if not ((q0 - lv) * (q1 - lv) < 0.0 or (q1 == lv and q0 != lv)):
            continue
        frac = _locate(lv, q0, v0, q1, v1, h)
        te = t + frac * h
        direction = 1.0 if q1 > q0 else -1.0
        if kind == EV_CONTACT:
            if direction == last_contact:
                continue
            last_contact = direction
            if frac < 1.0 - 1e-6:
                retake = frac
        if n_ev[0] >= ev.shape[0]:
            return FAIL_EVENTS, retake, last_contact
        ev[n_ev[0], 0] = te
        ev[n_ev[0], 1] = kind
        ev[n_ev[0], 2] = direction
        n_ev[0] += 1
        stats[ST_EVENTS] += 1
    return OK, retake, last_contact


@kernel
def advance(x, t0, seg, tau, prm, A, b, bhat, c, ctl, atol, t_out, x_out, ev, n_ev, stats, hstate, look):
    """Integrate from (t0, x) over the segments ``seg`` (rows S_*, contiguous, seg[0, S_TA] == t0), storing the
    state at each time of ``t_out`` (ascending, the last one = the last segment's end) in the rows of ``x_out``:
    steps land on each, or, with ``ctl[K_DENSE]`` (an explicit first stage and a stiffly accurate method: esdirk3),
    steps go their own way and the outputs are interpolated (cubic Hermite on both ends' derivatives).

    ``x`` is updated in place to the state at the end. ``hstate[0]``: the step to try first (in; <= 0: the largest),
    the step to try next (out); ``hstate[1]``: the direction of the last pad contact crossing (0: none yet). ``ev``
    (rows t, kind, direction of q1) receives the events found from row ``n_ev[0]`` on (updated). ``stats`` (ST_*)
    accumulates. Returns OK, FAIL_STEP (no step down to the smallest allowed succeeds), FAIL_DOMAIN (the state left
    the model's domain) or FAIL_EVENTS (the event log is full). A dense call also leaves its last step in ``look``
    (L_*: the step's ends, their states and derivatives), from which a later time inside it is interpolated.
    """
    n = N_STATE
    adaptive = ctl[K_ADAPTIVE] > 0.0
    rtol, h_max, h_min, h_fixed = ctl[K_RTOL], ctl[K_H_MAX], ctl[K_H_MIN], ctl[K_H_FIXED]
    exponent = ctl[K_ERR_EXPONENT]
    events = ctl[K_EVENTS] > 0.0 and prm[F_MODE] == MODAL
    dense = ctl[K_DENSE] > 0.0
    last = A.shape[0] - 1
    w = (np.empty(N_INPUT), np.empty(n), np.empty(RATES), np.empty(RATES), np.empty((2, 5)), np.empty((n, n)),
         np.empty(n, dtype=np.int64), np.empty(n), np.empty(n), np.empty(n))
    K = np.empty((A.shape[0], n))
    x_new, err, kept, kept_f = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    levels = np.empty(3)
    _event_levels(prm, levels)
    # contact crossings alternate: hstate[1] carries the last one's direction across calls (0: none yet, then the
    # first crossing goes away from the state's side)
    last_contact = hstate[1] if hstate[1] != 0.0 else (1.0 if x[Q1] > levels[EV_CONTACT] else -1.0)
    t = t0
    h_try = hstate[0] if hstate[0] > 0.0 else h_max
    grow = 5.0                                      # the step may grow by this, but not right after a rejection
    h_retry = math.inf                              # a fixed step that failed is retried at half its size
    j_out = 0
    for k in range(seg.shape[0]):
        t_b = seg[k, S_TB]
        while t < t_b:
            t_stop = t_b if dense else min(t_b, t_out[j_out])
            remaining = t_stop - t
            h = min(h_try, h_max) if adaptive else min(h_fixed, h_retry)
            if h >= remaining * (1.0 - 1e-9):
                h = remaining
            elif not adaptive and h_retry == math.inf:
                h = remaining / math.ceil(remaining / h - 1e-9)    # fixed steps: split what is left evenly
            if not _step(t, x, h, seg, k, tau, prm, A, b, bhat, c, ctl, atol, K, x_new, err, stats, w):
                stats[ST_NEWTON_FAILURES] += 1
                if h <= h_min:
                    return FAIL_STEP
                if adaptive:
                    h_try = max(0.25 * h, h_min)
                else:
                    h_retry = max(0.5 * h, h_min)
                continue
            h_retry = math.inf
            if adaptive:
                e = _error_norm(x, x_new, err, atol, rtol)
                if e > 1.0:
                    stats[ST_REJECTED] += 1
                    if h <= h_min:
                        return FAIL_STEP
                    h_try = max(h * max(0.2, 0.9 * e ** exponent), h_min)
                    grow = 1.0
                    continue
                h_try = h * (grow if e == 0.0 else min(grow, max(0.2, 0.9 * e ** exponent)))
                grow = 5.0
            t_new = t_stop if h == remaining else t + h
            if events:
                status, retake, last_contact = _log_events(t, t_new - t, x, x_new, levels, ev, n_ev, stats,
                                                           last_contact)
                if status != OK:
                    return status
                h_cut = retake * (t_new - t)
                if retake > 0.0 and h_cut > h_min:
                    # end the step at the pad contact: the contact force's kink then lies on a step boundary
                    kept[:] = x_new
                    kept_f[:] = K[last]
                    stats[ST_EVENT_RETAKES] += 1
                    if _step(t, x, h_cut, seg, k, tau, prm, A, b, bhat, c, ctl, atol, K, x_new, err, stats, w):
                        t_new = t + h_cut
                    else:
                        x_new[:] = kept
                        K[last, :] = kept_f
            for j in range(n):
                if not math.isfinite(x_new[j]):
                    return FAIL_DOMAIN
            if dense:
                while j_out < t_out.shape[0] and t_out[j_out] <= t_new:
                    _hermite_state((t_out[j_out] - t) / (t_new - t), t_new - t, x, K[0], x_new, K[last],
                                   x_out[j_out])
                    j_out += 1
                if j_out == t_out.shape[0]:
                    look[L_VALID], look[L_TA], look[L_TB] = 1.0, t, t_new
                    for j in range(n):
                        look[L_XA + j], look[L_FA + j] = x[j], K[0, j]
                        look[L_XB + j], look[L_FB + j] = x_new[j], K[last, j]
            for j in range(n):
                x[j] = x_new[j]
            t = t_new
            stats[ST_STEPS] += 1
            if dense:
                if j_out == t_out.shape[0]:
                    hstate[0], hstate[1] = h_try, last_contact
                    return OK
            elif t == t_out[j_out]:
                x_out[j_out, :] = x
                j_out += 1
                if j_out == t_out.shape[0]:
                    hstate[0], hstate[1] = h_try, last_contact
                    return OK
    hstate[0], hstate[1] = h_try, last_contact
    return OK
