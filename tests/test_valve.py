"""Valve actuator: dead time, exact first-order lag, drive modes, PWM duty and coil energy."""

import math

import numpy as np
import pytest

from plant_models.valve import ValveActuator, ValveParams


def test_dead_time_then_exact_first_order_lag():
    v = ValveActuator(ValveParams(time_constant=2e-3, dead_time=1e-3))
    v.command(0.01, 1.0)
    for t in np.linspace(0.0, 0.03, 61):
        expected = 0.0 if t <= 0.011 else 1.0 - math.exp(-(t - 0.011) / 2e-3)
        assert v.opening(t) == pytest.approx(expected, abs=1e-12)
    v.advance(0.02)
    assert v.y == pytest.approx(1.0 - math.exp(-9e-3 / 2e-3), abs=1e-12)


def test_opening_is_independent_of_how_time_is_split():
    a, b = ValveActuator(ValveParams()), ValveActuator(ValveParams())
    for v in (a, b):
        v.command(0.0, 1.0)
    a.advance(0.0037)
    for t in np.linspace(0, 0.0037, 38)[1:]:
        b.advance(t)
    assert a.y == pytest.approx(b.y, abs=1e-14) and a.energy == pytest.approx(b.energy, rel=1e-12)


@pytest.mark.parametrize("drive, u, level", [("onoff", 0.4, 0.0), ("onoff", 0.6, 1.0), ("proportional", 0.3, 0.3)])
def test_drive_modes(drive, u, level):
    v = ValveActuator(ValveParams(drive=drive, time_constant=1e-3, dead_time=0.0))
    v.command(0.0, u)
    v.advance(0.05)                       # 50 time constants: settled
    assert v.y == pytest.approx(level, abs=1e-12)
    assert v.energy == pytest.approx(v.p.coil_power * level * 0.05, rel=1e-12)


@pytest.mark.parametrize("duty", [0.1, 0.35, 0.8])
def test_pwm_switches_at_the_carrier_with_the_commanded_duty(duty):
    p = ValveParams(drive="pwm", pwm_frequency=200.0, time_constant=1e-3, dead_time=0.5e-3)
    v = ValveActuator(p)
    v.command(0.0, duty)
    # energy over whole periods is exactly P * duty * T
    v.advance(0.1 + p.dead_time)
    assert v.energy == pytest.approx(p.coil_power * duty * 0.1, rel=1e-9)
    # a period starts (delayed) now: the opening rises while the coil is on and falls after it switches off
    t0, period = v.t, 1.0 / 200.0
    y0, y_on, y_off = v.y, v.opening(t0 + duty * period), v.opening(t0 + period)
    assert v.drive(t0 + 1e-6) == 1.0 and v.drive(t0 + (duty + 0.01) * period) == 0.0
    assert y_on > y0 and y_off < y_on
    assert y_on == pytest.approx(1.0 - (1.0 - y0) * math.exp(-duty * period / 1e-3), rel=1e-12)


def test_state_round_trip():
    v = ValveActuator(ValveParams())
    v.command(0.0, 1.0)
    v.advance(0.002)
    s = v.get_state()
    v.advance(0.004)
    y4, e4 = v.y, v.energy
    v.set_state(s)
    v.advance(0.004)
    assert (v.y, v.energy) == (y4, e4)
