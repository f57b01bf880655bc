"""Reduced-order bistable finger: the buckled ribbon's first symmetric and first antisymmetric buckling modes.

Shallow-beam (von Karman) kinematics with the ribbon's axial stretch: for middle-plane deflection
``w(x) = q1 phi1(x) + q2 phi2(x)`` the compressive axial force is ``N = (E A / L) (D - (b1 q1^2 + b2 q2^2) / 2)``
(``b_i = int(phi_i'^2)``), and, because buckling modes satisfy ``int(EI phi_i''^2) = P_i b_i`` and are mutually
orthogonal, the modal equations decouple except through ``N``:

    M_i q_i'' = -(P_i - N) b_i q_i - eta P_i b_i q_i' + F phi_i(x_F)      (Kelvin-Voigt damping, time eta)

with the axial force's own Kelvin-Voigt part, ``N -= kax eta_ax (b1 q1 q1' + b2 q2 q2')`` (the material's loss acts on
the stretch too: without it the stretching mode, ~6e3 rad/s, rings undamped after an impact)

``phi1(L/2) = 1``, ``phi2(L/2) = 0``, so ``q1`` is the middle deflection ``w``. The open state ``N = P1`` has
``q1 = +w0``; the antisymmetric mode takes over when ``N`` reaches ``P2``, which sets the snap force
``(P2 - P1) b1 q1`` (planar buckled-beam theory). The pushing force acts a small distance ``e`` off the middle
(the seeded imperfection: a perfectly symmetric model never leaves the symmetric path).

The mirrored finger pair meets at the centre line (or on a payload of diameter ``d``) through a penalty contact at
the middle of each ribbon's silicone pad.
"""

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from plant_models import lumped
from plant_models.constants import GRAVITY
from plant_models.errors import ModelConfigError
from plant_models.reference import StaticReference
from plant_models.ribbon import CLAMPED_MODE_FACTORS, RibbonParams

# tan(x) = x: the antisymmetric clamped buckling mode has phi2 = 1 - 2x/L - cos(2 N x / L) + sin(2 N x / L) / N.
_N_ANTI = math.sqrt(CLAMPED_MODE_FACTORS[1]) * math.pi / 2.0


@dataclass(frozen=True)
class FingerParams:
    """The reduced-order finger pair (SI)."""

    ribbon: RibbonParams = field(default_factory=RibbonParams)
    loss_factor: float = 0.1             # ribbon loss factor (2 x modal damping ratio; docs/parameters.md)
    load_offset: float = 0.01            # push point's offset from the middle, fraction of 2l (seeded imperfection)
    pad_stiffness: float = 2000.0        # contact stiffness of the silicone pad, N/m (assumed: 1 mm Ecoflex on PETG)
    pad_damping: float = 1.0             # contact damping, N s/m (assumed: about half critical on mode 1)
    drag_coefficient: float = 1.2        # C_d of the ribbon moving broadside through air (assumed: flat plate of aspect
                                         # ratio ~12, Hoerner, Fluid-Dynamic Drag 3-16: 1.2)
    air_density: float = 1.2             # kg/m^3 (air at 20 C)
    payload_diameter: float = 0.0        # diameter of a payload held between the middles, m (0: none)
    payload_mass: float = 0.0            # kg
    friction: float = 1.0                # pad-payload friction coefficient (assumed: silicone coating, paper III)


def mode_shapes(ends, L):
    """(phi1, phi2) as functions of x in [0, L] for "clamped" or "pinned" ends."""
    if ends == "clamped":
        k = 2.0 * _N_ANTI / L
        return (lambda x: 0.5 * (1.0 - np.cos(2.0 * np.pi * x / L)),
                lambda x: 1.0 - 2.0 * x / L - np.cos(k * x) + np.sin(k * x) / _N_ANTI)
    return (lambda x: np.sin(np.pi * x / L), lambda x: np.sin(2.0 * np.pi * x / L))


class RomFinger:
    """Modal constants and forces of the reduced-order finger; stateless (the state lives in the plant's array)."""

    def __init__(self, fp: FingerParams):
        r = fp.ribbon
        self.fp, self.r = fp, r
        L = r.length
        x = np.linspace(0.0, L, 4001)
        shapes = mode_shapes(r.ends, L)
        phi = [f(x) for f in shapes]
        dphi = [np.gradient(ph, x, edge_order=2) for ph in phi]
        self.b = [float(np.trapezoid(d * d, x)) for d in dphi]
        self.M = [r.rho * r.area * float(np.trapezoid(ph * ph, x)) for ph in phi]
        # quadratic air drag, projected on each mode on its own: Q_i = -c_i v_i |v_i|, c_i = rho C_d h int|phi_i|^3 / 2
        self.drag = [0.5 * fp.air_density * fp.drag_coefficient * r.h * float(np.trapezoid(np.abs(ph) ** 3, x))
                     for ph in phi]
        self.P = [r.buckling_load(0), r.buckling_load(1)]
        if not 0.0 < self.P[0] < self.P[1] < math.inf:
            raise ModelConfigError(f"ribbon.E = {r.E:.3g} Pa with ribbon.rigidity_factor = {r.rigidity_factor:.3g}: "
                                   f"buckling loads P1 = {self.P[0]:.3g} N, P2 = {self.P[1]:.3g} N; the bending "
                                   f"rigidity E I = {r.EI:.3g} N m^2 is too small to compute with (P2 > P1 > 0 needed)")
        xF = 0.5 * L * (1.0 + 2.0 * fp.load_offset)
        self.phiF = [float(f(xF)) for f in shapes]
        self.kax = r.EA / L
        self.eta = self._kelvin_voigt_time()
        self.q1_open = math.sqrt(2.0 * (r.D - self.P[0] / self.kax) / self.b[0])
        self.eta_axial = self._axial_kelvin_voigt_time()
        self.cos_t, self.sin_t = math.cos(r.tilt), math.sin(r.tilt)
        self._prm = np.zeros(lumped.N_PARAMS)
        lumped.pack_finger(self._prm, self, 0.0)

    def _axial_kelvin_voigt_time(self):
        """eta_ax = loss_factor / omega_ax, omega_ax the stretching mode's frequency about the open state: the
        axial stiffness the buckled ribbon's middle feels, kax b1^2 q1^2, on mode 1's mass."""
        omega_ax = math.sqrt(self.kax * self.b[0] ** 2 * self.q1_open ** 2 / self.M[0])
        return self.fp.loss_factor / omega_ax

    def _kelvin_voigt_time(self):
        """eta = loss_factor / omega2, omega2 the antisymmetric mode's frequency about the open state."""
        omega2 = math.sqrt((self.P[1] - self.P[0]) * self.b[1] / self.M[1])
        return self.fp.loss_factor / omega2

    # ---- geometry --------------------------------------------------------------------------------------------
    def gap(self, w):
        """Pad-to-pad gap between the mirrored fingers at their middles, m (unclipped: overlaps are negative). The
        kernel's Python function: one line of arithmetic, which the static reference calls three times, costs less
        than loading its compiled code (about a millisecond of a fresh process's first run)."""
        return float(lumped.gap.py_func(w, self._prm))

    def w_at_gap(self, g):
        """Middle deflection at which the gap is g, m."""
        r = self.r
        return ((g - r.L_f) / 2.0 + 0.5 * r.chord * self.sin_t) / self.cos_t

    @property
    def contact_gap(self):
        """Gap at which the pads touch each other or the payload, m."""
        return self.fp.payload_diameter

    # ---- forces (the plant's kernels, plant_models.lumped) -----------------------------------------------------
    def axial_force(self, q1, q2):
        """Compressive axial force N (N) and dN/dq1, dN/dq2."""
        b1, b2 = self.b
        N = self.kax * (self.r.D - 0.5 * (b1 * q1 * q1 + b2 * q2 * q2))
        return N, -self.kax * b1 * q1, -self.kax * b2 * q2

    def contact(self, q1, v1):
        """Pad contact force on one finger (N, >= 0, pushes toward +w) and its derivatives by q1, v1."""
        return lumped.contact(q1, v1, self._prm)

    def squeeze_capacity(self, squeeze):
        """Whether a squeeze force (N per finger) holds the payload by friction: 2 mu F >= m g."""
        return 2.0 * self.fp.friction * squeeze >= self.fp.payload_mass * GRAVITY

    def accelerations(self, q1, q2, v1, v2, F):
        """Modal accelerations for push force F on the middle (N, along +w), and their Jacobian.

        Returns ``(a1, a2, J)``, J[i][j] = d a_i / d (q1, q2, v1, v2, F)_j.
        """
        J = np.zeros((2, 5))
        a1, a2 = lumped.accelerations(q1, q2, v1, v2, F, self._prm, J)
        return a1, a2, (list(J[0]), list(J[1]))

    def elastic_energy(self, q1, q2):
        """Bending plus stretching energy of one ribbon relative to the straight, unstressed beam, J."""
        (P1, P2), (b1, b2) = self.P, self.b
        stretch = self.r.D - 0.5 * (b1 * q1 * q1 + b2 * q2 * q2)
        return 0.5 * (P1 * b1 * q1 * q1 + P2 * b2 * q2 * q2) + 0.5 * self.kax * stretch * stretch

    def kinetic_energy(self, v1, v2):
        return 0.5 * (self.M[0] * v1 * v1 + self.M[1] * v2 * v2)

    # ---- statics ---------------------------------------------------------------------------------------------
    def static_branch(self, N):
        """Static equilibrium of the pushed ribbon on its path out of the open well, parametrised by N.

        For a push F (along -w) at the load point, the modal equations give ``q2 = kappa(N) q1`` with
        ``kappa = (N - P1) b1 phi2F / ((N - P2) b2 phi1F)`` and the axial-force definition gives q1. N runs from P1
        (open state, F = 0) toward P2 (middle at 0). Returns (F, q1, q2) for an array of N.
        """
        (P1, P2), (b1, b2), (f1, f2) = self.P, self.b, self.phiF
        N = np.asarray(N, dtype=float)
        kappa = (N - P1) * b1 * f2 / ((N - P2) * b2 * f1)
        q1 = np.sqrt(np.maximum(2.0 * (self.r.D - N / self.kax), 0.0) / (b1 + b2 * kappa * kappa))
        F = (N - P1) * b1 * q1 / f1
        return F, q1, kappa * q1

    def fold(self):
        """Limit point of the open well under a push at the load point: (F_fold in N, q1 at the fold in m)."""
        P1, P2 = self.P
        N = P2 - (P2 - P1) * np.logspace(-14.0, 0.0, 4000)
        N = N[N < P2]      # with subnormal loads (P2 - P1) * 1e-14 rounds away: samples on P2, kappa unbounded
        F, q1, _ = self.static_branch(N)
        i = int(np.argmax(F))
        return float(F[i]), float(q1[i])

    def reference(self, params):
        """The static reference (plant_models.reference.StaticReference) of this finger in the plant ``params``."""
        F_fold, q1_fold = self.fold()
        return StaticReference.build(params, self.gap, self.q1_open, q1_fold, F_fold, self.contact_gap)


@functools.lru_cache(maxsize=32)
def rom_finger(fp: FingerParams) -> RomFinger:
    """The RomFinger of ``fp``, made once per process and shared (it holds no state): its modal quadratures take a
    millisecond or two, and one run builds the plant, its error twin and its summary from the same parameters."""
    return RomFinger(fp)


@functools.lru_cache(maxsize=32)
def static_reference(params):
    """The static reference (plant_models.reference.StaticReference, frozen) of the reduced-order finger in the plant
    ``params`` (a GripperParams), computed once per process and parameter set."""
    return rom_finger(params.finger).reference(params)
