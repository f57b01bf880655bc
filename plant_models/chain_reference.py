"""Independent reference for the pymunk fingers: the same discrete chain in angle coordinates, integrated stiffly.

State ``x = (theta, omega)``: the N segment angles to the chord and their rates. The ends are held by the two
constraints ``g(theta) = a sum(cos theta_i, sin theta_i) - (c, 0) = 0`` with Lagrange multipliers, solved together
with the accelerations at every evaluation (index-1 form with Baumgarte terms)::

    [ M(theta)  -G^T ] [ omega' ]   [ Q(t, theta, omega) - m a^2 (B o S) omega^2 ]
    [ G          0   ] [ lambda ] = [ a sum e_i omega_i^2 - 2 alpha G omega - beta^2 g ]

``M_ik = m a^2 B_ik cos(theta_i - theta_k)``, ``S_ik = sin(theta_i - theta_k)``, ``Q`` the bending torques (the same
joints as the pymunk chain: k = EI/a, 2EI/a at a clamped end, Kelvin-Voigt damping tau k), gravity and the push at
the middle node. scipy's Radau integrates it with the analytic Jacobian below (checked against finite differences in
the tests). Nothing here uses pymunk: only the chain's definition (``ChainGeometry``) is shared.
"""

from dataclasses import dataclass

import numpy as np

from plant_models.errors import PlantNumericalError
from plant_models.pymunk_finger import ChainGeometry, ChainParams
from plant_models.ribbon import RibbonParams


@dataclass(frozen=True)
class ReferenceResult:
    """A reference run: times (s), middle deflection w and rate (m, m/s), push force (N) and the scipy status."""

    t: np.ndarray
    w: np.ndarray
    w_dot: np.ndarray
    force: np.ndarray
    message: str


class ChainReference:
    """The discrete chain's equations of motion in angle coordinates, their Jacobian and a scipy driver."""

    def __init__(self, ribbon: RibbonParams, chain: ChainParams = ChainParams(), baumgarte=1000.0):
        self.geom = g = ChainGeometry(ribbon, chain)
        self.theta_open, lam = g.open_state(+1.0)
        self.tau = g.damping_time(self.theta_open, lam)
        self.C = self.tau * g.K                                # joint damping matrix, N m s/rad
        self.alpha = self.beta = float(baumgarte)              # 1/s
        N, a, m = g.N, g.a, g.m
        self.ma2B = m * a * a * g.B
        W = np.tril(np.ones((N, N)), -1) + 0.5 * np.eye(N)     # d(centre s)/d(theta_k) = a W_sk e_k^perp
        self.grav_weight = m * a * W.sum(axis=0)
        # gravity in the chord frame of the left finger (world -y), for a finger tilted inward by tilt
        ct, st = np.cos(ribbon.tilt), np.sin(ribbon.tilt)
        d, n = np.array([st, -ct]), np.array([-ct, -st])
        self.g_loc = chain.gravity * np.array([-d[1], -n[1]])

    # ---- right-hand side -----------------------------------------------------------------------------------------
    def _parts(self, t, x, force_law):
        g = self.geom
        N, a, mid = g.N, g.a, g.mid
        th, om = x[:N], x[N:]
        cos, sin = np.cos(th), np.sin(th)
        dth = th[:, None] - th[None, :]
        Cm, Sm = np.cos(dth), np.sin(dth)
        M = self.ma2B * Cm
        G = a * np.vstack([-sin, cos])
        w = a * np.sum(sin[:mid])
        wd = a * np.sum(cos[:mid] * om[:mid])
        F, F_w, F_wd = force_law(t, w, wd)
        push = a * cos * g.mid_mask
        grav = self.grav_weight * (-sin * self.g_loc[0] + cos * self.g_loc[1])
        Q = -g.K @ th + g.b_phi - self.C @ om + F * push + grav
        cor = (self.ma2B * Sm) @ (om * om)
        gpos = g.constraint(th)
        gamma = a * np.array([np.sum(cos * om * om), np.sum(sin * om * om)]) - 2 * self.alpha * G @ om \
            - self.beta ** 2 * gpos
        A = np.zeros((N + 2, N + 2))
        A[:N, :N] = M
        A[:N, N:] = -G.T
        A[N:, :N] = G
        rhs = np.concatenate([Q - cor, gamma])
        return dict(th=th, om=om, cos=cos, sin=sin, Cm=Cm, Sm=Sm, G=G, A=A, rhs=rhs, F=F, F_w=F_w, F_wd=F_wd,
                    push=push, w=w, wd=wd)

    def rhs(self, t, x, force_law):
        p = self._parts(t, x, force_law)
        y = np.linalg.solve(p["A"], p["rhs"])
        return np.concatenate([p["om"], y[:self.geom.N]])

    def jacobian(self, t, x, force_law):
        """Analytic d(rhs)/dx: differentiates A(theta) y = b(theta, omega) as dy = A^-1 (db - dA y)."""
        g = self.geom
        N, a = g.N, g.a
        p = self._parts(t, x, force_law)
        A, om, cos, sin, Cm, Sm = p["A"], p["om"], p["cos"], p["sin"], p["Cm"], p["Sm"]
        y = np.linalg.solve(A, p["rhs"])
        acc, lam = y[:N], y[N:]
        mask = g.mid_mask
        om2 = om * om
        # d rhs / d theta --------------------------------------------------------------------------------------
        Rt = np.zeros((N + 2, N))
        # push: Q_i = F a cos_i mask_i with F = F(w, wd), w = a sum mask sin, wd = a sum mask cos om
        dw = a * cos * mask
        dwd_t = -a * sin * om * mask
        Rt[:N] += np.outer(p["push"], p["F_w"] * dw + p["F_wd"] * dwd_t)
        Rt[:N] += np.diag(-p["F"] * a * sin * mask)
        Rt[:N] += -g.K
        Rt[:N] += np.diag(self.grav_weight * (-cos * self.g_loc[0] - sin * self.g_loc[1]))
        # Coriolis: cor_i = sum_k ma2B_ik S_ik om_k^2
        Bc = self.ma2B * Cm
        dcor = -Bc * om2[None, :]
        dcor[np.diag_indices(N)] = (Bc @ om2) - np.diag(Bc) * om2
        Rt[:N] -= dcor
        # gamma = a sum e_i om_i^2 - 2 alpha G om - beta^2 g
        Rt[N:] += a * np.vstack([-sin * om2, cos * om2])
        Rt[N:] += 2 * self.alpha * a * np.vstack([cos * om, sin * om])
        Rt[N:] -= self.beta ** 2 * p["G"]
        # - dA/dtheta_j y : mass part (dM/dtheta_j acc) and constraint columns/rows
        Bs = self.ma2B * Sm
        dMacc = Bs * acc[None, :]                               # (i != j): + ma2B_ij S_ij acc_j
        dMacc[np.diag_indices(N)] = -(Bs @ acc) + np.diag(Bs) * acc
        Rt[:N] -= dMacc
        # top block has -G^T lam: d/dtheta_j of (-G^T lam)_j = a (cos_j lam_x + sin_j lam_y)
        Rt[:N] -= np.diag(a * (cos * lam[0] + sin * lam[1]))
        # bottom block G acc: d/dtheta_j = -a e_j acc_j
        Rt[N:] -= -a * np.vstack([cos * acc, sin * acc])
        # d rhs / d omega ---------------------------------------------------------------------------------------
        Ro = np.zeros((N + 2, N))
        Ro[:N] += np.outer(p["push"], p["F_wd"] * a * cos * mask) - self.C
        Ro[:N] -= 2.0 * self.ma2B * Sm * om[None, :]
        Ro[N:] += 2 * a * np.vstack([cos * om, sin * om]) - 2 * self.alpha * p["G"]
        X = np.linalg.solve(A, np.hstack([Rt, Ro]))[:N]
        J = np.zeros((2 * N, 2 * N))
        J[:N, N:] = np.eye(N)
        J[N:] = X
        return J

    # ---- driver --------------------------------------------------------------------------------------------------
    def simulate(self, t_end, force_law, x0=None, rtol=1e-8, atol=1e-10, max_step=np.inf, t_eval=None,
                 stop_below=None):
        """Integrate from x0 (default: the open state at rest) to t_end with Radau and the analytic Jacobian.

        ``force_law(t, w, w_dot) -> (F, dF/dw, dF/dw_dot)``: the push at the middle (N along +w). ``stop_below``:
        stop when the middle deflection falls below this w (m).
        """
        from scipy.integrate import solve_ivp      # here, not at import: scipy.integrate costs 0.3 s, only to integrate

        N = self.geom.N
        if x0 is None:
            x0 = np.concatenate([self.theta_open, np.zeros(N)])
        events = None
        if stop_below is not None:
            events = lambda t, x, law: self.geom.middle(x[:N]) - stop_below
            events.terminal, events.direction = True, -1
        sol = solve_ivp(self.rhs, (0.0, t_end), x0, method="Radau", jac=self.jacobian, args=(force_law,),
                        rtol=rtol, atol=atol, max_step=max_step, t_eval=t_eval, events=events)
        if not sol.success:
            raise PlantNumericalError(f"chain reference failed at t = {sol.t[-1]:.6g} s: {sol.message}")
        g = self.geom
        w = np.array([g.middle(x[:N]) for x in sol.y.T])
        wd = np.array([g.middle(x[:N], x[N:])[1] for x in sol.y.T])
        F = np.array([force_law(t, wi, wdi)[0] for t, wi, wdi in zip(sol.t, w, wd)])
        return ReferenceResult(sol.t, w, wd, F, sol.message), sol
