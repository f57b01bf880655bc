"""The lumped plant as a function: ``f(t, x, u, params)``, its Jacobian and its outputs, on arrays (kernels).

State ``x`` (``STATE``): the closing and release chambers' pressure and air mass, the finger's two modal coordinates
and their rates, the air drawn from the supply and vented. Input ``u`` (``INPUT``): the four valve openings (0..1),
the motor's push on the ribbon's middle (N, > 0 closes) and the supply pressure (Pa absolute). Parameters ``prm``:
one float vector laid out by :func:`pack` from the plant's frozen dataclasses (``GripperParams`` and the finger's
modal constants). Pressures inside are absolute, SI throughout.

The finger has two modes (``prm[F_MODE]``):
* ``MODAL``: the reduced-order finger's modal equations (``plant_models.finger_rom``), pushed by the bending units
  and the motor, stopped by the pads (penalty contact);
* ``PRESCRIBED``: the finger moves as it is told, ``q1(t) = q1 + v1 (t - t0)`` (the modal accelerations are zero):
  the pymunk fingers, stepped by pymunk, hand the chambers their middle's motion over each splitting step.
Either way the chambers see the ribbon through their bending units (``plant_models.chamber``), both ways.
"""

import math

import numpy as np

from plant_models.chamber import (CHAMBER_SLOTS, C_REST, C_SIGN, R_D_FORCE, R_D_MDOT, R_D_PDOT, R_D_QIN,
                                  R_D_QOUT, R_FORCE, R_MDOT, R_PDOT, R_QIN, R_QOUT, R_T, chamber_rates, pack_chamber,
                                  pack_environment)
from plant_models.jit import kernel

STATE = ("p_close", "m_close", "p_release", "m_release", "q1", "q2", "v1", "v2", "m_supplied", "m_vented")
P_C, M_C, P_R, M_R, Q1, Q2, V1, V2, M_SUP, M_VENT = range(len(STATE))
N_STATE = len(STATE)

INPUT = ("y_inlet", "y_exhaust", "y_release_inlet", "y_release_exhaust", "motor_force", "supply_pressure")
U_Y, U_MOTOR, U_PSUP = 0, 4, 5
N_INPUT = len(INPUT)

MODAL, PRESCRIBED = 0.0, 1.0

# parameter vector: environment, closing chamber, release chamber, finger
ENV = 0
CLOSE = 3
RELEASE = CLOSE + CHAMBER_SLOTS
FINGER = RELEASE + CHAMBER_SLOTS
(F_P1, F_P2, F_B1, F_B2, F_M1, F_M2, F_DRAG1, F_DRAG2, F_PHI1, F_PHI2, F_KAX, F_D, F_ETA, F_COS, F_SIN, F_LF,
 F_CHORD, F_CONTACT, F_PAD_K, F_PAD_C, F_LEAVE, F_MODE, F_ETA_AX) = range(FINGER, FINGER + 23)
N_PARAMS = F_ETA_AX + 1

# outputs of the model (``outputs``), SI, pressures gauge
OUTPUT = ("chamber_pressure", "release_chamber_pressure", "chamber_temperature", "finger_gap", "finger_deflection",
          "finger_velocity", "finger_closed", "pad_contact", "pad_penetration", "squeeze_force", "push_force",
          "air_mass_used", "air_mass_vented")
(O_P_CLOSE, O_P_RELEASE, O_T_CLOSE, O_GAP, O_DEFLECTION, O_VELOCITY, O_CLOSED, O_CONTACT, O_PENETRATION, O_SQUEEZE,
 O_PUSH, O_AIR, O_VENTED) = range(len(OUTPUT))
N_OUTPUT = len(OUTPUT)


def pack(params, w_open, finger=None, gap_leave=0.0):
    """The parameter vector from ``GripperParams`` and the open middle deflection ``w_open`` (m: the closing units
    rest there, the release units at ``-w_open``). With ``finger``, the reduced-order finger's modal constants
    (``finger_rom.RomFinger``) and the gap at which its open well ends (m): MODAL; without, PRESCRIBED."""
    prm = np.zeros(N_PARAMS)
    prm[ENV:CLOSE] = pack_environment(params.env)
    prm[CLOSE:RELEASE] = pack_chamber(params.close_chamber, params.inlet, params.exhaust, -1.0, w_open)
    prm[RELEASE:FINGER] = pack_chamber(params.release_chamber, params.release_inlet, params.release_exhaust, 1.0,
                                       -w_open)
    if finger is None:
        prm[F_MODE] = PRESCRIBED
    else:
        pack_finger(prm, finger, gap_leave)
    return prm


def pack_finger(prm, finger, gap_leave, mode=MODAL):
    """Write the finger's slice of ``prm`` from its modal constants (``finger_rom.RomFinger``)."""
    r, fp = finger.r, finger.fp
    prm[F_P1:F_P2 + 1] = finger.P
    prm[F_B1:F_B2 + 1] = finger.b
    prm[F_M1:F_M2 + 1] = finger.M
    prm[F_DRAG1:F_DRAG2 + 1] = finger.drag
    prm[F_PHI1:F_PHI2 + 1] = finger.phiF
    prm[F_KAX], prm[F_D], prm[F_ETA], prm[F_ETA_AX] = finger.kax, r.D, finger.eta, finger.eta_axial
    prm[F_COS], prm[F_SIN], prm[F_LF], prm[F_CHORD] = math.cos(r.tilt), math.sin(r.tilt), r.L_f, r.chord
    prm[F_CONTACT], prm[F_PAD_K], prm[F_PAD_C] = fp.payload_diameter, fp.pad_stiffness, fp.pad_damping
    prm[F_LEAVE], prm[F_MODE] = gap_leave, mode


# ---- the finger ------------------------------------------------------------------------------------------------
@kernel(inline=True)
def gap(q1, prm):
    """Pad-to-pad gap between the mirrored fingers at their middles for middle deflection q1 (m), unclipped."""
    return prm[F_LF] + 2.0 * (q1 * prm[F_COS] - 0.5 * prm[F_CHORD] * prm[F_SIN])


@kernel(inline=True)
def contact(q1, v1, prm):
    """Pad contact force on one finger (N, >= 0, toward +w) and its derivatives by q1, v1."""
    pen = 0.5 * (prm[F_CONTACT] - gap(q1, prm))
    if pen <= 0.0:
        return 0.0, 0.0, 0.0
    f = prm[F_PAD_K] * pen + prm[F_PAD_C] * (-prm[F_COS] * v1)
    if f <= 0.0:
        return 0.0, 0.0, 0.0
    return f, -prm[F_PAD_K] * prm[F_COS], -prm[F_PAD_C] * prm[F_COS]


@kernel(inline=True)
def accelerations(q1, q2, v1, v2, F, prm, J):
    """Modal accelerations for the push F on the middle (N, along +w); J (2 x 5) gets d a_i / d (q1, q2, v1, v2, F).

    ``M_i a_i = -(P_i - N) b_i q_i - eta P_i b_i v_i - c_i v_i |v_i| + F phi_i(x_F)`` (+ the pad force on mode 1),
    ``N = kax (D - (b1 q1^2 + b2 q2^2) / 2 - eta_ax (b1 q1 v1 + b2 q2 v2))``: Kelvin-Voigt on the bending (time eta)
    and on the stretch (time eta_ax), each the material's loss factor over its own mode's frequency.
    """
    P1, P2, b1, b2, M1, M2 = prm[F_P1], prm[F_P2], prm[F_B1], prm[F_B2], prm[F_M1], prm[F_M2]
    kax, cos_t, eta_ax = prm[F_KAX], prm[F_COS], prm[F_ETA_AX]
    N = kax * (prm[F_D] - 0.5 * (b1 * q1 * q1 + b2 * q2 * q2) - eta_ax * (b1 * q1 * v1 + b2 * q2 * v2))
    dN1, dN2 = -kax * b1 * (q1 + eta_ax * v1), -kax * b2 * (q2 + eta_ax * v2)
    dNv1, dNv2 = -kax * eta_ax * b1 * q1, -kax * eta_ax * b2 * q2
    fc, dfc_q, dfc_v = contact(q1, v1, prm)
    c1, c2 = prm[F_ETA] * P1 * b1, prm[F_ETA] * P2 * b2
    d1, d2 = prm[F_DRAG1], prm[F_DRAG2]
    f1, f2 = prm[F_PHI1], prm[F_PHI2]
    Q1 = -(P1 - N) * b1 * q1 - c1 * v1 - d1 * v1 * abs(v1) + F * f1 + fc * cos_t
    Q2 = -(P2 - N) * b2 * q2 - c2 * v2 - d2 * v2 * abs(v2) + F * f2
    i1, i2 = 1.0 / M1, 1.0 / M2
    J[0, 0] = (-(P1 - N) * b1 + b1 * q1 * dN1 + dfc_q * cos_t) * i1
    J[0, 1] = b1 * q1 * dN2 * i1
    J[0, 2] = (-c1 - 2.0 * d1 * abs(v1) + b1 * q1 * dNv1 + dfc_v * cos_t) * i1
    J[0, 3] = b1 * q1 * dNv2 * i1
    J[0, 4] = f1 * i1
    J[1, 0] = b2 * q2 * dN1 * i2
    J[1, 1] = (-(P2 - N) * b2 + b2 * q2 * dN2) * i2
    J[1, 2] = b2 * q2 * dNv1 * i2
    J[1, 3] = (-c2 - 2.0 * d2 * abs(v2) + b2 * q2 * dNv2) * i2
    J[1, 4] = f2 * i2
    return Q1 * i1, Q2 * i2


# ---- the whole plant -------------------------------------------------------------------------------------------
@kernel(inline=True)
def _chambers(x, u, prm, rc, rr):
    """Both chambers' rates into rc, rr; False outside the model's domain."""
    q1, v1 = x[Q1], x[V1]
    env = prm[ENV:CLOSE]
    ok = True
    for base, ip, rates, y_in, y_ex in ((CLOSE, P_C, rc, u[U_Y], u[U_Y + 1]),
                                        (RELEASE, P_R, rr, u[U_Y + 2], u[U_Y + 3])):
        ch = prm[base:base + CHAMBER_SLOTS]
        sign = ch[C_SIGN]
        ok = ok and chamber_rates(x[ip], x[ip + 1], sign * (q1 - ch[C_REST]), sign * v1, y_in, y_ex, u[U_PSUP],
                                  env, ch, rates)
    return ok


@kernel
def rhs(t, x, u, prm, dx, rc, rr, Jf):
    """dx/dt into ``dx``; scratch: rc, rr (RATES each), Jf (2 x 5). Returns False outside the model's domain."""
    if not _chambers(x, u, prm, rc, rr):
        return False
    F = rr[R_FORCE] - rc[R_FORCE] - u[U_MOTOR]
    dx[P_C], dx[M_C], dx[P_R], dx[M_R] = rc[R_PDOT], rc[R_MDOT], rr[R_PDOT], rr[R_MDOT]
    dx[Q1], dx[Q2] = x[V1], x[V2]
    if prm[F_MODE] == MODAL:
        dx[V1], dx[V2] = accelerations(x[Q1], x[Q2], x[V1], x[V2], F, prm, Jf)
    else:
        dx[V1], dx[V2] = 0.0, 0.0
    dx[M_SUP] = rc[R_QIN] + rr[R_QIN]
    dx[M_VENT] = rc[R_QOUT] + rr[R_QOUT]
    return True


@kernel
def jacobian(t, x, u, prm, J, rc, rr, Jf):
    """d(dx/dt)/dx into ``J`` (N_STATE x N_STATE); False outside the model's domain."""
    if not _chambers(x, u, prm, rc, rr):
        return False
    J[:, :] = 0.0
    # chamber derivatives are by (p, m, s_r, s_r_dot), s_r = sign (q1 - rest)
    for rates, ip, sign in ((rc, P_C, -1.0), (rr, P_R, 1.0)):
        for row, d in ((ip, R_D_PDOT), (ip + 1, R_D_MDOT)):
            J[row, ip] = rates[d]
            J[row, ip + 1] = rates[d + 1]
            J[row, Q1] = sign * rates[d + 2]
            J[row, V1] = sign * rates[d + 3]
        for row, d in ((M_SUP, R_D_QIN), (M_VENT, R_D_QOUT)):
            J[row, ip] += rates[d]
            J[row, ip + 1] += rates[d + 1]
            J[row, Q1] += sign * rates[d + 2]
            J[row, V1] += sign * rates[d + 3]
    J[Q1, V1] = 1.0
    J[Q2, V2] = 1.0
    if prm[F_MODE] != MODAL:
        return True
    F = rr[R_FORCE] - rc[R_FORCE] - u[U_MOTOR]
    accelerations(x[Q1], x[Q2], x[V1], x[V2], F, prm, Jf)
    # F = F_release - F_close: its derivatives by the state (the unit force depends on p and s_r only)
    dF_pc, dF_mc = -rc[R_D_FORCE], -rc[R_D_FORCE + 1]
    dF_pr, dF_mr = rr[R_D_FORCE], rr[R_D_FORCE + 1]
    dF_q1 = rc[R_D_FORCE + 2] + rr[R_D_FORCE + 2]
    for k, row in ((0, V1), (1, V2)):
        J[row, Q1] += Jf[k, 0] + Jf[k, 4] * dF_q1
        J[row, Q2] += Jf[k, 1]
        J[row, V1] += Jf[k, 2]
        J[row, V2] += Jf[k, 3]
        J[row, P_C] += Jf[k, 4] * dF_pc
        J[row, M_C] += Jf[k, 4] * dF_mc
        J[row, P_R] += Jf[k, 4] * dF_pr
        J[row, M_R] += Jf[k, 4] * dF_mr
    return True


@kernel
def outputs(t, x, u, prm, y, rc, rr, Jf):
    """The model's outputs (``OUTPUT``) into ``y``; False outside the model's domain.

    ``finger_gap`` never falls below the contact gap (0, or the payload's diameter): what the penalty contact lets
    the pads overlap is ``pad_penetration`` (m, per pad). ``squeeze_force``: the pads' contact force on one finger.
    """
    if not _chambers(x, u, prm, rc, rr):
        return False
    p_atm = prm[ENV + 1]
    g = gap(x[Q1], prm)
    pen = max(0.5 * (prm[F_CONTACT] - g), 0.0)
    y[O_P_CLOSE] = x[P_C] - p_atm
    y[O_P_RELEASE] = x[P_R] - p_atm
    y[O_T_CLOSE] = rc[R_T]
    y[O_GAP] = g + 2.0 * pen
    y[O_DEFLECTION] = x[Q1]
    y[O_VELOCITY] = x[V1]
    y[O_CLOSED] = 1.0 if x[Q1] < 0.0 else 0.0
    y[O_CONTACT] = 1.0 if pen > 0.0 else 0.0
    y[O_PENETRATION] = pen
    y[O_SQUEEZE] = contact(x[Q1], x[V1], prm)[0] if prm[F_MODE] == MODAL else 0.0
    y[O_PUSH] = rr[R_FORCE] - rc[R_FORCE] - u[U_MOTOR]
    y[O_AIR] = x[M_SUP]
    y[O_VENTED] = x[M_VENT]
    return True
