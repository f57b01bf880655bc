"""Chamber mass and energy balance against closed forms and an independent scipy solution."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_models.constants import R_AIR, RHO_REF, T_REF
from plant_models.gripper import M_C, M_R, M_SUP, M_VENT, P_C, GripperPlant, Numerics
from tests.plant_helpers import INSTANT, chamber_plant, run

P_ATM = 101325.0
C, B = INSTANT.sonic_conductance, INSTANT.critical_ratio


def test_choked_isothermal_fill_rises_linearly():
    """Rigid chamber, n = 1, p/p_s <= b: dp/dt = R T0 C rho0 p_s / V, a constant."""
    V, ps = 5e-6, P_ATM + 900e3
    plant = chamber_plant(supply_gauge=900e3, volume=V)
    slope = R_AIR * T_REF * C * RHO_REF * ps / V
    t_choke_end = (B * ps - P_ATM) / slope
    rows = run(plant, {0: {"inlet_valve_cmd": 1.0}}, 0.9 * t_choke_end, 1e-5)
    for t, x in rows:
        # a constant rate is integrated exactly by any Runge-Kutta method: round-off only
        assert x[P_C] == pytest.approx(P_ATM + slope * t, rel=1e-12)


def _reference_isothermal(V, ps, p0, t_end, valve_side):
    """The same equations written independently: rigid isothermal chamber, ISO 6358 with the laminar branch."""
    rl = INSTANT.laminar_ratio

    def phi(r):
        if r <= B:
            return 1.0
        if r <= rl:
            return math.sqrt(1 - ((r - B) / (1 - B)) ** 2)
        e = 1 - rl
        s = (rl - B) / (1 - B)
        f = math.sqrt(1 - s * s)
        d = s / ((1 - B) * f)          # -dphi/dr at rl
        a, c = 2 * f / e - d, (d * e - f) / e ** 2
        return a * (1 - r) + c * (1 - r) ** 2

    def q(pu, pd):
        return C * RHO_REF * pu * phi(pd / pu) if pu >= pd else -C * RHO_REF * pd * phi(pu / pd)

    def f(t, y):
        flow = q(ps, y[0]) if valve_side == "inlet" else -q(y[0], P_ATM)
        return [R_AIR * T_REF / V * flow]

    return solve_ivp(f, (0, t_end), [p0], method="LSODA", rtol=1e-12, atol=1e-6, dense_output=True)


def _fill_and_vent_error(method, step):
    """Max pressure error (fraction of the swing) of a fill to the supply then a discharge, against scipy."""
    V, ps = 2e-6, P_ATM + 150e3
    plant = chamber_plant(supply_gauge=150e3, volume=V, numerics=Numerics(method=method, step=step))
    h, t_fill = 1e-4, 0.03
    rows = run(plant, {0: {"inlet_valve_cmd": 1.0},
                       round(t_fill / h): {"inlet_valve_cmd": 0.0, "exhaust_valve_cmd": 1.0}}, 0.06, h)
    fill = _reference_isothermal(V, ps, P_ATM, t_fill, "inlet")
    vent = _reference_isothermal(V, ps, fill.y[0, -1], 0.03, "exhaust")
    assert rows[len(rows) // 2 - 1][1][P_C] == pytest.approx(ps, rel=1e-4)   # filled to the supply
    assert rows[-1][1][P_C] == pytest.approx(P_ATM, rel=1e-4)                # vented to atmosphere
    err = max(abs(x[P_C] - (fill.sol(t)[0] if t <= t_fill + 1e-12 else vent.sol(t - t_fill)[0])) for t, x in rows)
    return err / (ps - P_ATM)


def test_subsonic_fill_and_discharge_converge_to_scipy_at_second_order():
    """SDIRK2 is second order: halving the step divides the error by about 4 (3..5 allowing for the kinks where
    the valves switch and the flow changes branch; at 4e-5 s those kinks already spoil the ratio); at 1e-5 s, 1/100
    of the ~1 ms fill time constant, the error (h / tau)^2 ~ 1e-4 is a bound the actual error must stay under."""
    coarse, fine = _fill_and_vent_error("sdirk2", 2e-5), _fill_and_vent_error("sdirk2", 1e-5)
    assert 3.0 < coarse / fine < 5.0
    assert fine < 1e-4


def test_subsonic_fill_and_discharge_match_scipy_on_the_reference_path():
    """The plant's adaptive scipy path (Radau, rtol 1e-10) agrees with the independent LSODA solution."""
    assert _fill_and_vent_error("scipy", 1e-4) < 1e-6


def test_adiabatic_fill_gives_the_closed_form_temperature():
    """n = 1.4, rigid: dm = V dp / (gamma R T_s), so T = p V / (m R) is known at every instant."""
    V, gamma = 5e-6, 1.4
    plant = chamber_plant(supply_gauge=400e3, volume=V, n=gamma)
    m0 = P_ATM * V / (R_AIR * T_REF)
    rows = run(plant, {0: {"inlet_valve_cmd": 1.0}}, 0.02, 1e-4)
    for _, x in rows:
        m = m0 + (x[P_C] - P_ATM) * V / (gamma * R_AIR * T_REF)
        assert x[M_C] == pytest.approx(m, rel=1e-10)
    p_end = rows[-1][1][P_C]
    T_end = p_end * V / (rows[-1][1][M_C] * R_AIR)
    m_end = m0 + (p_end - P_ATM) * V / (gamma * R_AIR * T_REF)
    assert T_end == pytest.approx(p_end * V / (m_end * R_AIR), rel=1e-10)
    assert T_REF * 1.25 < T_end < gamma * T_REF   # well heated, below the charge-from-vacuum limit gamma T_s


def test_air_mass_is_conserved_to_round_off_over_fill_and_vent():
    plant = GripperPlant(numerics=Numerics(step=2.5e-4))   # the full gripper, units coupled to the finger
    x0 = plant.x.copy()
    h = 5e-4
    cmds = {20: {"inlet_valve_cmd": 1.0}, 200: {"inlet_valve_cmd": 0.0, "exhaust_valve_cmd": 1.0},
            300: {"release_inlet_valve_cmd": 1.0, "exhaust_valve_cmd": 0.0},
            450: {"release_inlet_valve_cmd": 0.0, "release_exhaust_valve_cmd": 1.0}}
    rows = run(plant, cmds, 0.3, h)
    scale = x0[M_C] + x0[M_R] + max(x[M_SUP] for _, x in rows)
    for _, x in rows:
        balance = (x[M_C] + x[M_R]) - (x0[M_C] + x0[M_R]) - (x[M_SUP] - x[M_VENT])
        assert abs(balance) < 1e-12 * scale


def test_polytropic_pressure_stays_between_atmosphere_and_supply():
    plant = chamber_plant(supply_gauge=150e3, volume=5e-6, n=1.4)
    rows = run(plant, {0: {"inlet_valve_cmd": 1.0}, 100: {"inlet_valve_cmd": 0.0, "exhaust_valve_cmd": 1.0}},
               0.02, 1e-4)
    p = np.array([x[P_C] for _, x in rows])
    assert p.min() >= P_ATM * (1 - 1e-9) and p.max() <= (P_ATM + 150e3) * (1 + 1e-9)
