"""The angle-coordinate reference chain: its Jacobian, its statics against planar theory, its rest state."""

import numpy as np
import pytest

from plant_models.chain_reference import ChainReference
from plant_models.pymunk_finger import ChainGeometry, ChainParams
from plant_models.ribbon import RIBBON_MOTOR, RIBBON_PNEUMATIC, snap_force


def test_jacobian_matches_central_differences():
    ref = ChainReference(RIBBON_PNEUMATIC, ChainParams(N=8))
    rng = np.random.default_rng(3)
    x = np.concatenate([ref.theta_open + 0.05 * rng.standard_normal(8), 3.0 * rng.standard_normal(8)])
    law = lambda t, w, wd: (-0.2 - 3.0 * (w - 0.01) - 0.5 * wd, -3.0, -0.5)
    J = ref.jacobian(0.0, x, law)
    eps = 1e-7
    Jn = np.column_stack([(ref.rhs(0.0, x + e, law) - ref.rhs(0.0, x - e, law)) / (2 * eps)
                          for e in eps * np.eye(16)])
    # central differences are accurate to ~eps^2 |f'''| + round-off/eps ~ 1e-8 of the entries' scale
    assert np.max(np.abs(J - Jn)) < 1e-6 * np.max(np.abs(Jn))


def test_open_state_is_at_rest_and_closed():
    ref = ChainReference(RIBBON_PNEUMATIC, ChainParams(N=16, gravity=0.0))
    x0 = np.concatenate([ref.theta_open, np.zeros(16)])
    acc = ref.rhs(0.0, x0, lambda t, w, wd: (0.0, 0.0, 0.0))[16:]
    assert np.max(np.abs(acc)) < 1e-6                        # rad/s^2: Newton converged to 1e-11 rad
    assert np.max(np.abs(ref.geom.constraint(ref.theta_open))) < 1e-12


@pytest.mark.parametrize("ribbon", [RIBBON_PNEUMATIC, RIBBON_MOTOR])
def test_snap_force_converges_to_planar_theory(ribbon):
    # The discrete chain's limit force converges as 1/N^2 (Richardson); the continuum limit differs from the
    # shallow (inextensible, small-slope) planar formula by its slope terms, O(D/L) ~ 10 %: checked at 8 %.
    F = [ChainGeometry(ribbon, ChainParams(N=N)).snap_point()[0] for N in (16, 32)]
    F_inf = (4 * F[1] - F[0]) / 3
    assert abs(F[1] - F_inf) / F_inf < 0.02
    assert abs(F_inf - snap_force(ribbon)) / snap_force(ribbon) < 0.08
    assert F[0] < F[1]                                       # converges from below


def test_pinned_chain_snaps_at_lower_force():
    clamped = ChainGeometry(RIBBON_PNEUMATIC, ChainParams(N=16)).snap_point()[0]
    pinned = ChainGeometry(RIBBON_PNEUMATIC.with_(ends="pinned"), ChainParams(N=16)).snap_point()[0]
    theory_ratio = snap_force(RIBBON_PNEUMATIC.with_(ends="pinned")) / snap_force(RIBBON_PNEUMATIC)
    assert pinned < clamped
    assert abs(pinned / clamped - theory_ratio) < 0.1 * theory_ratio
