"""Integrators for the plant's ODE ``dx/dt = f(t, x)``: an L-stable implicit fixed step, explicit RK4, and scipy.

* ``sdirk2``: Alexander's two-stage, second-order, L-stable, stiffly accurate SDIRK method with a simplified Newton
  iteration on the analytic Jacobian (one LU per step). A step whose Newton iteration does not converge is halved.
* ``rk4``: the classical explicit method. Its real-axis stability limit is ``h |lambda| <= 2.785``; the plant estimates
  the spectral radius from its Jacobian and refuses (or sub-steps) a step beyond it.
* ``scipy``: ``solve_ivp`` (Radau, analytic Jacobian, tight tolerances): the adaptive reference.

Newton's convergence is judged on per-state scales (``atol + rtol |x|``): the plant mixes pascals, kilograms, metres.
"""

import math

import numpy as np
from scipy.integrate import solve_ivp

GAMMA = 1.0 - math.sqrt(2.0) / 2.0
RK4_STABILITY = 2.785          # |h lambda| on the negative real axis
METHODS = ("sdirk2", "rk4", "scipy")


class ConvergenceError(ArithmeticError):
    """Newton's iteration did not converge within the allowed iterations."""


def sdirk2_step(f, jac, t, x, h, atol, rtol, max_iter=10):
    """One SDIRK2 step of size h from (t, x); returns (x_new, newton_iterations).

    Newton stops when the stage update, weighted by ``gamma h / (atol + rtol |x|)``, is below 1e-3.
    """
    J = jac(t, x)
    try:
        # The 10x10 iteration matrix is inverted once per step: cheaper than LU solves at this size.
        inv = np.linalg.inv(np.eye(len(x)) - GAMMA * h * J)
    except np.linalg.LinAlgError as exc:
        raise ConvergenceError(f"singular Newton matrix at t={t:.9g} s") from exc
    iters = 0

    def stage(tc, base, k):
        nonlocal iters
        weight = GAMMA * h / (atol + rtol * np.abs(base))
        for _ in range(max_iter):
            iters += 1
            try:
                dk = inv @ (f(tc, base + GAMMA * h * k) - k)
            except (ValueError, ZeroDivisionError, OverflowError) as exc:   # an iterate left the physical domain
                raise ConvergenceError(f"stage at t={tc:.9g} s left the model's domain ({exc})") from exc
            k = k + dk
            conv = float(np.max(np.abs(dk) * weight))
            if not math.isfinite(conv):
                raise ConvergenceError(f"non-finite stage at t={tc:.9g} s")
            if conv < 1e-3:
                return k
        raise ConvergenceError(f"Newton did not converge in {max_iter} iterations at t={tc:.9g} s")

    # Start the first stage from k = 0 (stage value x): an explicit slope overshoots far on stiff problems.
    k1 = stage(t + GAMMA * h, x, np.zeros_like(x))
    base2 = x + (1.0 - GAMMA) * h * k1
    k2 = stage(t + h, base2, k1)
    return base2 + GAMMA * h * k2, iters


def sdirk2_halving(f, jac, t, x, h, atol, rtol, check=None, min_step=1e-9):
    """Cover [t, t + h] with SDIRK2 steps, halving a step whose Newton iteration fails or that ``check`` rejects.

    Yields ``(t_end, x_new, newton_iterations, halvings)`` for each accepted sub-step in order; the caller commits
    it (a generator, so that what the caller keeps, such as valve states, advances with the accepted steps).
    ``check(t_end, x_new)`` may raise ConvergenceError to reject a step. Raises ConvergenceError with the last
    reason once a step below ``min_step`` still fails.
    """
    todo, halvings = [(t, h)], 0
    while todo:
        ts, hs = todo.pop(0)
        try:
            x_new, iters = sdirk2_step(f, jac, ts, x, hs, atol, rtol)
            if check is not None:
                check(ts + hs, x_new)
        except ConvergenceError as exc:
            if hs < min_step:
                raise ConvergenceError(f"{exc}; still at a step of {hs:.3g} s") from exc
            halvings += 1
            todo[:0] = [(ts, hs / 2), (ts + hs / 2, hs / 2)]
            continue
        x = x_new
        yield ts + hs, x_new, iters, halvings
        halvings = 0


def rk4_step(f, t, x, h):
    k1 = f(t, x)
    k2 = f(t + 0.5 * h, x + 0.5 * h * k1)
    k3 = f(t + 0.5 * h, x + 0.5 * h * k2)
    k4 = f(t + h, x + h * k3)
    return x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def spectral_radius(J):
    """Largest eigenvalue magnitude of the Jacobian, 1/s."""
    return float(np.max(np.abs(np.linalg.eigvals(J))))


def rk4_largest_stable_step(J):
    """Largest RK4 step that the linearisation J allows, s (inf for a Jacobian with no dynamics)."""
    rho = spectral_radius(J)
    return math.inf if rho == 0.0 else RK4_STABILITY / rho


def scipy_advance(f, jac, t0, t1, x, rtol=1e-10, atol=None):
    """Adaptive reference: solve_ivp (Radau with the analytic Jacobian) from t0 to t1."""
    sol = solve_ivp(f, (t0, t1), x, method="Radau", jac=jac, rtol=rtol, atol=atol if atol is not None else 1e-12)
    if not sol.success:
        raise ConvergenceError(sol.message)
    return sol.y[:, -1], sol.nfev
