"""ISO 6358 flow: branches, continuity of value and slope, reversal, p2/p1 -> 1 from both sides."""

import math

import numpy as np
import pytest

from plant_models.constants import RHO_REF, T_REF
from plant_models.flow import flow_function, mass_flow

C, B, RL = 4e-9, 0.38, 0.995


def test_choked_flow_is_the_iso_formula():
    q = mass_flow(5e5, 293.15, 1e5, 293.15, C, B, RL)[0]
    assert q == pytest.approx(C * RHO_REF * 5e5, rel=1e-12)
    hot = mass_flow(5e5, 4 * T_REF, 1e5, 293.15, C, B, RL)[0]
    assert hot == pytest.approx(0.5 * C * RHO_REF * 5e5, rel=1e-12)   # sqrt(T0 / T1)


def test_subsonic_flow_is_the_iso_ellipse():
    r = 0.7
    q = mass_flow(2e5, T_REF, r * 2e5, T_REF, C, B, RL)[0]
    expected = C * RHO_REF * 2e5 * math.sqrt(1 - ((r - B) / (1 - B)) ** 2)
    assert q == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("r0", [B, RL])
def test_value_and_slope_continuous_at_branch_points(r0):
    eps = 1e-9
    lo, hi = flow_function(r0 - eps, B, RL), flow_function(r0 + eps, B, RL)
    assert abs(lo[0] - hi[0]) < 1e-7
    assert lo[1] == pytest.approx(hi[1], rel=1e-5, abs=1e-3)   # slopes within O(eps * curvature)


def test_reversed_difference_reverses_flow():
    fwd = mass_flow(2e5, T_REF, 1.5e5, T_REF, C, B, RL)
    rev = mass_flow(1.5e5, T_REF, 2e5, T_REF, C, B, RL)
    assert rev[0] == pytest.approx(-fwd[0], rel=1e-14)
    assert rev[1] == pytest.approx(-fwd[2]) and rev[2] == pytest.approx(-fwd[1])


def test_ratio_to_one_from_both_sides_is_continuous_and_finite():
    p = 2e5
    ratios = 1 - np.logspace(-1, -14, 60)
    fwd = [mass_flow(p, T_REF, p * r, T_REF, C, B, RL) for r in ratios]
    rev = [mass_flow(p * r, T_REF, p, T_REF, C, B, RL) for r in ratios]
    for a, b in zip(fwd, rev):
        assert all(math.isfinite(v) for v in a + b)
        assert b[0] == pytest.approx(-a[0], rel=1e-12, abs=1e-30)
    # linear (laminar) approach: q / (1 - r) tends to the finite slope a at r -> 1
    slopes = [f[0] / (C * RHO_REF * p * (1 - r)) for f, r in zip(fwd, ratios)]
    assert slopes[-1] == pytest.approx(-flow_function(1.0, B, RL)[1], rel=1e-6)
    assert mass_flow(p, T_REF, p, T_REF, C, B, RL)[0] == 0.0


def test_derivatives_match_finite_differences():
    for p2 in (0.5e5, 1.5e5, 1.99e5, 2.0e5 * (1 - 1e-4), 2.3e5):
        q, d1, d2, dT1, dT2 = mass_flow(2e5, 300.0, p2, 280.0, C, B, RL)
        h = 1e-3
        n1 = (mass_flow(2e5 + h, 300.0, p2, 280.0, C, B, RL)[0] - mass_flow(2e5 - h, 300.0, p2, 280.0, C, B, RL)[0]) / (2 * h)
        n2 = (mass_flow(2e5, 300.0, p2 + h, 280.0, C, B, RL)[0] - mass_flow(2e5, 300.0, p2 - h, 280.0, C, B, RL)[0]) / (2 * h)
        assert d1 == pytest.approx(n1, rel=1e-5, abs=1e-14)
        assert d2 == pytest.approx(n2, rel=1e-5, abs=1e-14)
