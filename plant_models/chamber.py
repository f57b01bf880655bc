"""A lumped pneumatic chamber that drives bending units pushing on the ribbon: mass and energy balance.

State per chamber: absolute pressure ``p`` (Pa) and air mass ``m`` (kg); the temperature follows from the gas law,
``T = p V / (m R)``. With a polytropic exponent ``n`` (1 isothermal ... 1.4 adiabatic) the balances are

    dm/dt = sum(q_k)
    dp/dt (V + n p dV/dp) = n (R sum(q_k T_k) - p dV/ds ds/dt)

where ``q_k`` are the mass flows into the chamber (inlet, exhaust, leak; an outflow is negative) and ``T_k`` the
temperature of the air each carries (its upstream side). The volume is the dead volume plus the wall's elastomer
compliance plus what the bending units sweep:

    V = V_dead + C_wall (p - p_atm) + n_units A s_u,   s_u = min(A (p - p_atm) / k, s_r)

A bending unit is a massless pusher of effective area ``A`` and tip stiffness ``k``: its free deflection is
``A p_gauge / k``; while the ribbon (at ``s_r`` from the unit's rest point, measured in the push direction) blocks it,
it pushes with ``F = k (A p_gauge / k - s_r)``, and it leaves the ribbon when that would be negative (unilateral
contact: the unit cannot pull the ribbon back). Work is consistent: ``p dV`` of the swept part equals ``F ds``.

:func:`chamber_rates` is the kernel (``plant_models.jit``) that both fingers' plants integrate; its parameters are a
slice of the plant's parameter vector laid out by :func:`pack_chamber`. :class:`ChamberRates` calls it from Python
(controller tuning, tests).
"""

from dataclasses import dataclass

import numpy as np

from plant_models.constants import R_AIR
from plant_models.flow import mass_flow
from plant_models.jit import kernel


@dataclass(frozen=True)
class ChamberParams:
    """One chamber and its bending units (SI)."""

    dead_volume: float = 5.0e-6          # m^3 (assumed: 0.5 m of 2 mm tube 1.6 cm^3 + two units' cavities 3.4 cm^3)
    wall_compliance: float = 2.0e-11     # m^3/Pa (assumed: silicone cavities grow ~3 cm^3 over 150 kPa)
    polytropic_exponent: float = 1.2     # n (assumed: fills of ~10 ms lie between isothermal and adiabatic)
    leak_conductance: float = 0.0        # C of a leak orifice to atmosphere, m^3/(s Pa) (0: tight)
    leak_critical_ratio: float = 0.3     # b of the leak orifice (assumed)
    unit_area: float = 2.0e-6            # bending unit's effective area, tip force per gauge pressure, m^2
    unit_stiffness: float = 2.0          # bending unit's tip stiffness, N/m
    units: int = 2                       # bending units fed by this chamber (one per finger)


@dataclass(frozen=True)
class Environment:
    """Supply and atmosphere (SI, absolute)."""

    supply_pressure: float = 101325.0 + 150e3   # Pa absolute (paper IV.B: actuated at ~150 kPa gauge)
    supply_temperature: float = 293.15          # K
    atmosphere_pressure: float = 101325.0       # Pa
    atmosphere_temperature: float = 293.15      # K


LEAK_LAMINAR_RATIO = 0.995       # laminar branch of the leak orifice (as the valves' default, facts.md)

# A chamber's slice of the parameter vector (pack_chamber), and its environment's three entries before it.
E_T_SUP, E_P_ATM, E_T_ATM = range(3)
(C_V0, C_CW, C_N, C_A, C_K, C_UNITS, C_LEAK_C, C_LEAK_B, C_IN_C, C_IN_B, C_IN_RL, C_EX_C, C_EX_B, C_EX_RL,
 C_REST, C_SIGN) = range(16)
CHAMBER_SLOTS = 16

# What chamber_rates writes: rates, then the derivatives of five of them by (p, m, s_r, s_r_dot).
R_PDOT, R_MDOT, R_FORCE, R_QIN, R_QOUT, R_T, R_V = range(7)
R_D_PDOT, R_D_MDOT, R_D_FORCE, R_D_QIN, R_D_QOUT = 7, 11, 15, 19, 23
RATES = 27


def pack_environment(env: Environment):
    return [env.supply_temperature, env.atmosphere_pressure, env.atmosphere_temperature]


def pack_chamber(cp: ChamberParams, inlet, exhaust, sign, rest):
    """The chamber's parameter slice. ``sign``: -1 for units pushing toward -w (closing), +1 toward +w (release);
    ``rest``: the units' rest point in w, m. Valves: their ``sonic_conductance``, ``critical_ratio``,
    ``laminar_ratio``."""
    return [cp.dead_volume, cp.wall_compliance, cp.polytropic_exponent, cp.unit_area, cp.unit_stiffness,
            float(cp.units), cp.leak_conductance, cp.leak_critical_ratio,
            inlet.sonic_conductance, inlet.critical_ratio, inlet.laminar_ratio,
            exhaust.sonic_conductance, exhaust.critical_ratio, exhaust.laminar_ratio, rest, sign]


@kernel(inline=True)
def _flow_in(C, b, r_lam, y, p_ext, T_ext, p, T, dT0, dT1, dT2):
    """Flow q from a reservoir (p_ext, T_ext) into the chamber through an opening y, the enthalpy carrier
    H = q T_k (T_k: the upstream temperature) and their derivatives by the chamber's (p, m, s_r).

    Returns (q, H, dH_dp, dH_dm, dH_ds, dq_dp, dq_dm, dq_ds).
    """
    if y <= 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    q, _, dq_dp, _, dq_dT = mass_flow(p_ext, T_ext, p, T, C, b, r_lam)
    q, dq_dp, dq_dT = y * q, y * dq_dp, y * dq_dT
    d0, d1, d2 = dq_dT * dT0 + dq_dp, dq_dT * dT1, dq_dT * dT2
    if q >= 0.0:
        return q, q * T_ext, T_ext * d0, T_ext * d1, T_ext * d2, d0, d1, d2
    return q, q * T, T * d0 + q * dT0, T * d1 + q * dT1, T * d2 + q * dT2, d0, d1, d2


@kernel(inline=True)
def chamber_rates(p, m, s_r, s_r_dot, y_in, y_ex, p_sup, env, ch, out):
    """Rates of one chamber into ``out`` (RATES entries, layout R_*); returns False outside the model's domain.

    p, m: state (Pa absolute, kg); s_r, s_r_dot: the ribbon's position from the units' rest point in their push
    direction and its rate (m, m/s); y_in, y_ex: valve openings (0..1); p_sup: supply pressure (Pa absolute);
    env, ch: the environment's and the chamber's parameter slices (pack_environment, pack_chamber).
    """
    p_atm = env[E_P_ATM]
    n, A, k, units = ch[C_N], ch[C_A], ch[C_K], ch[C_UNITS]
    pg = p - p_atm
    s_free = A * pg / k
    if units > 0.0 and s_free > s_r:
        s_u, ds_dp, ds_ds = s_r, 0.0, 1.0
        out[R_FORCE] = k * (s_free - s_r)
        out[R_D_FORCE], out[R_D_FORCE + 1], out[R_D_FORCE + 2], out[R_D_FORCE + 3] = A, 0.0, -k, 0.0
    else:
        s_u, ds_dp, ds_ds = s_free, A / k, 0.0
        out[R_FORCE] = 0.0
        out[R_D_FORCE], out[R_D_FORCE + 1], out[R_D_FORCE + 2], out[R_D_FORCE + 3] = 0.0, 0.0, 0.0, 0.0
    V = ch[C_V0] + ch[C_CW] * pg + units * A * s_u
    if not (p > 0.0 and m > 0.0 and V > 0.0):
        return False
    Vp = ch[C_CW] + units * A * ds_dp
    Vs = units * A * ds_ds
    inv_mR = 1.0 / (m * R_AIR)            # reciprocals of denominators used more than once: one division each
    T = p * V * inv_mR
    dT0, dT1, dT2 = (V + p * Vp) * inv_mR, -T / m, p * Vs * inv_mR

    q_i, H_i, Hp_i, Hm_i, Hs_i, qp_i, qm_i, qs_i = _flow_in(ch[C_IN_C], ch[C_IN_B], ch[C_IN_RL], y_in, p_sup,
                                                           env[E_T_SUP], p, T, dT0, dT1, dT2)
    q_e, H_e, Hp_e, Hm_e, Hs_e, qp_e, qm_e, qs_e = _flow_in(ch[C_EX_C], ch[C_EX_B], ch[C_EX_RL], y_ex, p_atm,
                                                           env[E_T_ATM], p, T, dT0, dT1, dT2)
    y_leak = 1.0 if ch[C_LEAK_C] > 0.0 else 0.0
    q_l, H_l, Hp_l, Hm_l, Hs_l, qp_l, qm_l, qs_l = _flow_in(ch[C_LEAK_C], ch[C_LEAK_B], LEAK_LAMINAR_RATIO, y_leak,
                                                           p_atm, env[E_T_ATM], p, T, dT0, dT1, dT2)
    H = H_i + H_e + H_l
    out[R_MDOT] = q_i + q_e + q_l
    out[R_D_MDOT], out[R_D_MDOT + 1], out[R_D_MDOT + 2] = qp_i + qp_e + qp_l, qm_i + qm_e + qm_l, qs_i + qs_e + qs_l
    out[R_D_MDOT + 3] = 0.0
    out[R_QIN] = q_i
    out[R_D_QIN], out[R_D_QIN + 1], out[R_D_QIN + 2], out[R_D_QIN + 3] = qp_i, qm_i, qs_i, 0.0
    out[R_QOUT] = -(q_e + q_l)
    out[R_D_QOUT], out[R_D_QOUT + 1], out[R_D_QOUT + 2] = -(qp_e + qp_l), -(qm_e + qm_l), -(qs_e + qs_l)
    out[R_D_QOUT + 3] = 0.0

    num = n * (R_AIR * H - p * Vs * s_r_dot)
    inv_den = 1.0 / (V + n * p * Vp)
    pdot = num * inv_den
    out[R_PDOT] = pdot
    dd0, dd2 = Vp + n * Vp, Vs
    out[R_D_PDOT] = (n * (R_AIR * (Hp_i + Hp_e + Hp_l) - Vs * s_r_dot) - pdot * dd0) * inv_den
    out[R_D_PDOT + 1] = n * R_AIR * (Hm_i + Hm_e + Hm_l) * inv_den
    out[R_D_PDOT + 2] = (n * R_AIR * (Hs_i + Hs_e + Hs_l) - pdot * dd2) * inv_den
    out[R_D_PDOT + 3] = -n * p * Vs * inv_den
    out[R_T], out[R_V] = T, V
    return True


class ChamberRates:
    """One chamber's rates from Python: ``evaluate(p, m, s_r, s_r_dot, y_in, y_ex)`` sets ``pdot``, ``mdot``,
    ``force`` (unit push on one finger, N), ``q_in``, ``q_out``, ``T`` (K), ``V`` (m^3) and the derivative lists
    ``d_pdot``, ``d_mdot``, ``d_force``, ``d_q_in``, ``d_q_out`` ordered (p, m, s_r, s_r_dot)."""

    def __init__(self, cp: ChamberParams, inlet, exhaust, env: Environment, sign=-1.0, rest=0.0):
        self.cp, self.inlet, self.exhaust, self.env = cp, inlet, exhaust, env
        self._env = np.array(pack_environment(env))
        self._ch = np.array(pack_chamber(cp, inlet, exhaust, sign, rest))
        self._out = np.zeros(RATES)

    def evaluate(self, p, m, s_r, s_r_dot, y_in, y_ex):
        o = self._out
        if not chamber_rates(p, m, s_r, s_r_dot, y_in, y_ex, self.env.supply_pressure, self._env, self._ch, o):
            raise ValueError(f"chamber state p = {p} Pa, m = {m} kg is outside the model's domain")
        self.pdot, self.mdot, self.force = o[R_PDOT], o[R_MDOT], o[R_FORCE]
        self.q_in, self.q_out, self.T, self.V = o[R_QIN], o[R_QOUT], o[R_T], o[R_V]
        for name, i in (("d_pdot", R_D_PDOT), ("d_mdot", R_D_MDOT), ("d_force", R_D_FORCE), ("d_q_in", R_D_QIN),
                        ("d_q_out", R_D_QOUT)):
            setattr(self, name, [float(v) for v in o[i:i + 4]])
        return self
