"""The chain's compiled equilibrium (plant_models.chain_statics) against ChainGeometry's numpy Newton."""

import numpy as np
import pytest

from plant_models import jit
from plant_models.errors import PlantNumericalError
from plant_models.pymunk_finger import ChainGeometry, ChainParams
from plant_models.ribbon import RIBBON_MOTOR, RIBBON_PNEUMATIC

pytestmark = pytest.mark.skipif(jit.KERNEL != "compiled", reason=f"no compiled kernels ({jit.WHY_PYTHON})")


def _both(geometry, call):
    geometry.compiled_statics = True
    compiled = call()
    geometry.compiled_statics = False
    return compiled, call()


@pytest.mark.parametrize("ribbon", [RIBBON_PNEUMATIC, RIBBON_MOTOR], ids=["pneumatic", "motor"])
@pytest.mark.parametrize("N", [16, 24])
def test_the_compiled_newton_finds_the_numpy_equilibria(ribbon, N):
    g = ChainGeometry(ribbon, ChainParams(N=N))
    open_c, open_n = _both(g, lambda: g.open_state(+1.0))
    assert np.allclose(open_c[0], open_n[0], rtol=0, atol=1e-12) and np.allclose(open_c[1], open_n[1], rtol=1e-12)
    w0 = g.middle(open_n[0])
    for w in (0.9 * w0, 0.5 * w0):                           # the middle held: the push is an unknown too
        (th_c, F_c, lam_c), (th_n, F_n, lam_n) = _both(g, lambda: g.equilibrium(open_n[0], w_target=w))
        assert np.allclose(th_c, th_n, rtol=0, atol=1e-12)
        assert F_c == pytest.approx(F_n, rel=1e-12) and np.allclose(lam_c, lam_n, rtol=1e-12)
    snap_c, snap_n = _both(g, g.snap_point)
    assert snap_c == pytest.approx(snap_n, rel=1e-12)


def test_a_newton_that_does_not_converge_is_refused_alike():
    g = ChainGeometry(RIBBON_PNEUMATIC, ChainParams())
    guess = g.initial_shape(+1.0)
    for compiled in (True, False):
        g.compiled_statics = compiled
        with pytest.raises(PlantNumericalError, match="did not converge"):
            g.equilibrium(guess, lam=(g.ribbon.buckling_load(0), 0.0), max_iter=1)
