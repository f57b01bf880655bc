"""The pymunk chain's static equilibrium (``ChainGeometry.equilibrium``) as a compiled Newton iteration.

Why. Every pymunk scene starts with its static reference: the snap point follows the displacement-controlled path
over 200 equilibria of the chain (``ChainGeometry.snap_point``), about 800 Newton steps of a 19 x 19 KKT system.
In numpy the 200 equilibria took 0.09-0.15 s per process, mostly the calls' overhead on such small arrays; compiled,
0.011 s (snap_point's stability check of each point, still numpy, is most of its 0.045 s now).

The system is the one ``ChainGeometry.equilibrium`` builds (its numpy form stays the reference: the two agree to
1e-12, ``tests/test_chain_statics.py``). Unknowns: the segment angles theta (N), the end reaction lam (2) and, with
the middle held at ``w_target``, the push F along +w (1).
"""

import math

from plant_models.dirk import lu_factor, lu_solve
from plant_models.jit import kernel


@kernel
def newton(th, lam, F, held, w_target, K, b_phi, mid_mask, a, c, tol, max_iter, A, r, piv):
    """Newton on the KKT system of the chain's equilibrium, in place on ``th`` (rad) and ``lam`` (N).

    ``F``: the push along +w (N; the unknown when ``held``, the middle then held at ``w_target`` in m); ``K``,
    ``b_phi``, ``mid_mask``, ``a`` (segment length, m), ``c`` (chord, m): ``ChainGeometry``'s; ``A`` (n x n), ``r``
    (n) and ``piv`` (n, int64): work arrays, n = N + 2 (+ 1 when held). Converged when the angle step is below
    ``tol`` (rad) and the constraints' residual below 1e-9, as the numpy form. Returns (iterations, F):
    iterations = -1 when not converged in ``max_iter`` or the system is singular.
    """
    N = th.shape[0]
    n = A.shape[0]
    for it in range(max_iter):
        A[:, :] = 0.0
        cx, sy, w = -c / a, 0.0, 0.0
        for i in range(N):
            ci, si = math.cos(th[i]), math.sin(th[i])
            dw = a * ci * mid_mask[i]
            s = -b_phi[i] - a * (-si * lam[0] + ci * lam[1]) - F * dw
            for j in range(N):
                s += K[i, j] * th[j]
                A[i, j] = K[i, j]
            r[i] = s
            A[i, i] += a * (lam[0] * ci + lam[1] * si) + F * a * si * mid_mask[i]
            A[i, N], A[i, N + 1] = a * si, -a * ci                 # -G.T
            A[N, i], A[N + 1, i] = -a * si, a * ci                 # G
            if held:
                A[i, N + 2], A[N + 2, i] = -dw, dw
                w += a * si * mid_mask[i]
            cx += ci
            sy += si
        r[N], r[N + 1] = a * cx, a * sy
        if held:
            r[N + 2] = w - w_target
        for k in range(n):
            r[k] = -r[k]
        residual = max(abs(r[N]), abs(r[N + 1]))
        if held:
            residual = max(residual, abs(r[N + 2]))
        if not lu_factor(A, piv):
            return -1, F
        lu_solve(A, piv, r)                                        # r is the step now
        largest = 0.0
        for i in range(N):
            th[i] += r[i]
            largest = max(largest, abs(r[i]))
        lam[0] += r[N]
        lam[1] += r[N + 1]
        if held:
            F += r[N + 2]
        if largest < tol and residual < 1e-9:
            return it + 1, F
    return -1, F
