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
"""

from dataclasses import dataclass

from plant_models.constants import R_AIR
from plant_models.flow import mass_flow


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


class ChamberRates:
    """Rates of one chamber and their partial derivatives with respect to (p, m, s_r, ds_r/dt).

    Attributes after ``evaluate``: ``pdot``, ``mdot``, ``force`` (unit push on one finger, N), ``q_in`` (from the
    supply), ``q_out`` (to atmosphere through exhaust and leak), ``T`` (K), ``V`` (m^3), and for each of those
    derivative lists ``d_pdot``, ``d_mdot``, ``d_force``, ``d_q_in``, ``d_q_out`` ordered (p, m, s_r, s_r_dot).
    """

    def __init__(self, cp: ChamberParams, inlet, exhaust, env: Environment):
        self.cp, self.inlet, self.exhaust, self.env = cp, inlet, exhaust, env
        self.leak = _Orifice(cp.leak_conductance, cp.leak_critical_ratio, 0.995)

    def evaluate(self, p, m, s_r, s_r_dot, y_in, y_ex):
        cp, env = self.cp, self.env
        n, A, k = cp.polytropic_exponent, cp.unit_area, cp.unit_stiffness
        pg = p - env.atmosphere_pressure
        s_free = A * pg / k
        contact = cp.units > 0 and s_free > s_r
        if contact:
            s_u, ds_dp, ds_ds = s_r, 0.0, 1.0
            self.force, self.d_force = k * (s_free - s_r), [A, 0.0, -k, 0.0]
        else:
            s_u, ds_dp, ds_ds = s_free, A / k, 0.0
            self.force, self.d_force = 0.0, [0.0, 0.0, 0.0, 0.0]
        V = cp.dead_volume + cp.wall_compliance * pg + cp.units * A * s_u
        Vp = cp.wall_compliance + cp.units * A * ds_dp
        Vs = cp.units * A * ds_ds
        T = p * V / (m * R_AIR)
        dT = [(V + p * Vp) / (m * R_AIR), -T / m, p * Vs / (m * R_AIR), 0.0]

        # Flows into the chamber, each with the temperature of the air it carries.
        q_in, dq_in, H_in, dH_in = self._flow_in(
            self.inlet, y_in, env.supply_pressure, env.supply_temperature, p, T, dT)
        q_ex, dq_ex, H_ex, dH_ex = self._flow_in(
            self.exhaust, y_ex, env.atmosphere_pressure, env.atmosphere_temperature, p, T, dT)
        q_lk, dq_lk, H_lk, dH_lk = self._flow_in(
            self.leak, 1.0 if cp.leak_conductance > 0.0 else 0.0,
            env.atmosphere_pressure, env.atmosphere_temperature, p, T, dT)

        H = H_in + H_ex + H_lk
        dH = [a + b + c for a, b, c in zip(dH_in, dH_ex, dH_lk)]
        self.mdot = q_in + q_ex + q_lk
        self.d_mdot = [a + b + c for a, b, c in zip(dq_in, dq_ex, dq_lk)]
        self.q_in, self.d_q_in = q_in, dq_in
        self.q_out = -(q_ex + q_lk)
        self.d_q_out = [-(a + b) for a, b in zip(dq_ex, dq_lk)]

        num = n * (R_AIR * H - p * Vs * s_r_dot)
        den = V + n * p * Vp
        self.pdot = num / den
        d_num = [n * (R_AIR * dH[0] - Vs * s_r_dot), n * R_AIR * dH[1], n * R_AIR * dH[2], -n * p * Vs]
        d_den = [Vp + n * Vp, 0.0, Vs, 0.0]
        self.d_pdot = [(dn - self.pdot * dd) / den for dn, dd in zip(d_num, d_den)]
        self.T, self.V = T, V
        return self

    @staticmethod
    def _flow_in(valve, y, p_ext, T_ext, p, T, dT):
        """Flow from an external reservoir (p_ext, T_ext) into the chamber through a valve of opening y.

        Returns q, dq, H = q T_carried, dH; derivatives ordered (p, m, s_r, s_r_dot).
        """
        if y <= 0.0:
            zero = [0.0, 0.0, 0.0, 0.0]
            return 0.0, zero, 0.0, zero
        q, _, dq_dp, _, dq_dT = mass_flow(p_ext, T_ext, p, T, valve.sonic_conductance, valve.critical_ratio,
                                          valve.laminar_ratio)
        q, dq_dp, dq_dT = y * q, y * dq_dp, y * dq_dT
        dq = [dq_dT * dT[0] + dq_dp, dq_dT * dT[1], dq_dT * dT[2], 0.0]
        if q >= 0.0:
            return q, dq, q * T_ext, [T_ext * d for d in dq]
        return q, dq, q * T, [T * d + q * e for d, e in zip(dq, dT)]


@dataclass(frozen=True)
class _Orifice:
    sonic_conductance: float
    critical_ratio: float
    laminar_ratio: float
