"""Integrators and the plant on stiff and extreme cases: stability, refusal of unstable explicit steps, no NaN."""

import math

import numpy as np
import pytest

from plant_models import integrators as ig
from plant_models.chamber import ChamberParams, Environment
from plant_models.errors import UnstableStepError
from plant_models.gripper import M_C, P_C, P_R, Q1, GripperParams, GripperPlant, Numerics
from plant_models.valve import ValveParams
from tests.plant_helpers import chamber_plant, run

P_ATM = 101325.0
STIFF_VALVE = ValveParams(sonic_conductance=1e-8)   # C = 1 l/(s bar)


def test_sdirk2_is_second_order():
    f = lambda t, y: np.array([-y[0] + math.sin(t)])
    jac = lambda t, y: np.array([[-1.0]])
    exact = lambda t: 0.5 * (math.sin(t) - math.cos(t)) + 1.5 * math.exp(-t)
    errs = []
    for n in (20, 40, 80):
        y, h = np.array([1.0]), 2.0 / n
        for i in range(n):
            y = ig.sdirk2_step(f, jac, i * h, y, h, np.array([1e-12]), 1e-12)[0]
        errs.append(abs(y[0] - exact(2.0)))
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.1)
    assert errs[1] / errs[2] == pytest.approx(4.0, rel=0.1)


def test_sdirk2_is_l_stable_on_a_very_stiff_problem():
    lam = -1e7
    f = lambda t, y: np.array([lam * (y[0] - math.cos(t))])
    jac = lambda t, y: np.array([[lam]])
    y, h = np.array([5.0]), 1e-2
    for i in range(100):
        y = ig.sdirk2_step(f, jac, i * h, y, h, np.array([1e-9]), 1e-9)[0]
        # |R(h lambda)| ~ (1 - 2 gamma) / (gamma^2 h |lambda|) = 5e-5 per step: the transient of 4 is gone in two
        if i >= 1:
            assert abs(y[0] - math.cos((i + 1) * h)) < 1e-5


def test_rk4_stability_limit_from_the_jacobian():
    J = np.array([[-2e4, 0.0], [0.0, -10.0]])
    assert ig.rk4_largest_stable_step(J) == pytest.approx(2.785 / 2e4)
    f = lambda t, y: J @ y
    for factor, bounded in ((0.98, True), (1.05, False)):
        h, y = factor * ig.rk4_largest_stable_step(J), np.array([1.0, 1.0])
        for _ in range(2000):
            y = ig.rk4_step(f, 0.0, y, h)
        assert bool(abs(y[0]) < 1.0) is bounded


def _stiff_plant(numerics, units=0):
    cp = ChamberParams(dead_volume=0.05e-6, wall_compliance=0.0 if units == 0 else 2e-11, units=units)
    params = GripperParams(close_chamber=cp, inlet=STIFF_VALVE, exhaust=STIFF_VALVE)
    return GripperPlant(params, numerics)


@pytest.mark.parametrize("units", [0, 2])
def test_tiny_dead_volume_at_one_millisecond_is_stable_on_the_implicit_path(units):
    plant = _stiff_plant(Numerics(method="sdirk2", step=1e-3), units)
    ps = plant.params.env.supply_pressure
    rows = run(plant, {5: {"inlet_valve_cmd": 1.0}, 150: {"inlet_valve_cmd": 0.0, "exhaust_valve_cmd": 1.0}},
               0.25, 1e-3)
    p = np.array([x[P_C] for _, x in rows])
    assert np.all(np.isfinite(p))
    slack = 0.05    # Pa: the plant's BOUND_SLACK, 5x what its Newton tolerance leaves undetermined
    assert p.min() >= P_ATM - slack
    # rigid: strictly below the supply; with bending units the ribbon bouncing off the other finger pushes back into
    # the closing units and compresses the air a little above the supply (physical, ~50 Pa here)
    assert p.max() <= ps + slack if units == 0 else p.max() <= ps + 1e3
    assert p[140] == pytest.approx(ps, rel=1e-4) and p[-1] == pytest.approx(P_ATM, rel=1e-4)


def test_explicit_step_beyond_stability_is_refused_with_the_largest_stable_step():
    plant = _stiff_plant(Numerics(method="rk4", step=1e-3))
    plant.set_input("inlet_valve_cmd", 1.0)
    with pytest.raises(UnstableStepError) as err:
        plant.do_step(0.0, 1e-3)
    # the ribbon's stretching mode alone (omega ~ 1e4 rad/s) limits RK4 to ~0.2 ms
    assert 1e-5 < err.value.largest_stable < 1e-3
    assert f"{err.value.largest_stable:.3g} s" in str(err.value)


def test_explicit_path_substeps_automatically_and_agrees_with_the_implicit_one():
    cmds = {2: {"inlet_valve_cmd": 1.0}}
    sub = _stiff_plant(Numerics(method="rk4", step=1e-3, on_unstable="substep"))
    imp = _stiff_plant(Numerics(method="sdirk2", step=1e-5))
    a, b = run(sub, cmds, 0.008, 1e-3), run(imp, cmds, 0.008, 1e-3)
    assert sub.stats["substeps_for_stability"] > 0
    for (_, xa), (_, xb) in zip(a, b):
        assert xa[P_C] == pytest.approx(xb[P_C], rel=1e-3)


@pytest.mark.parametrize("supply_gauge", [0.0, 1e6])
def test_extreme_supplies_give_finite_bounded_results(supply_gauge):
    params = GripperParams(env=Environment(supply_pressure=P_ATM + supply_gauge))
    plant = GripperPlant(params, Numerics(step=1e-4))
    rows = run(plant, {10: {"inlet_valve_cmd": 1.0}, 120: {"inlet_valve_cmd": 0.0, "exhaust_valve_cmd": 1.0}},
               0.15, 1e-3)
    xs = np.array([x for _, x in rows])
    assert np.all(np.isfinite(xs))
    assert xs[:, P_C].min() >= P_ATM * (1 - 1e-6) and xs[:, P_C].max() <= (P_ATM + supply_gauge) * (1 + 1e-3)
    closed = bool(xs[:, Q1].min() < 0.0)
    assert closed is (supply_gauge > 0.0)        # 0 gauge: nothing moves; 1 MPa: snaps


def test_pressure_ratio_to_one_from_both_sides():
    """Filling to the supply approaches it from below; a chamber above the supply flows back and approaches from
    above; both monotonically, without overshoot or chatter in the laminar branch."""
    plant = chamber_plant(supply_gauge=150e3, volume=5e-6, numerics=Numerics(step=1e-4))
    ps = plant.params.env.supply_pressure
    below = np.array([x[P_C] for _, x in run(plant, {0: {"inlet_valve_cmd": 1.0}}, 0.08, 1e-3)])
    plant = chamber_plant(supply_gauge=150e3, volume=5e-6, numerics=Numerics(step=1e-4))
    plant.x[P_C] = ps + 50e3
    plant.x[M_C] *= (ps + 50e3) / P_ATM   # same temperature, more air
    above = np.array([x[P_C] for _, x in run(plant, {0: {"inlet_valve_cmd": 1.0}}, 0.08, 1e-3)])
    assert np.all(np.diff(below) >= -1e-9 * ps) and below[-1] == pytest.approx(ps, rel=1e-6)
    assert np.all(np.diff(above) <= 1e-9 * ps) and above[-1] == pytest.approx(ps, rel=1e-6)
    assert below.max() <= ps and above.min() >= ps


def test_blow_up_is_reported_not_written():
    from plant_models.errors import PlantNumericalError
    plant = GripperPlant(numerics=Numerics(step=1e-4))
    plant.x[P_R] = float("nan")
    with pytest.raises(PlantNumericalError, match="non-finite"):
        plant.do_step(0.0, 1e-3)
