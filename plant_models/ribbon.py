"""The PETG ribbon of one hair-clip finger: material, section, prestress and mounting, plus planar buckled-beam theory.

All quantities SI. The ribbon is a clamped-clamped (or pinned) beam of natural length ``2 l`` whose ends are brought
``D`` closer (the prestressing distance), so it buckles into its first mode. Planar theory (inextensible limit,
Vangbo 1998; Qiu, Lang & Slocum 2004) gives the two stable states ``w = +-w0`` of the middle, the snap-through force at
the middle and the energy barrier; these are the references that the finger models are checked against.
"""

import math
from dataclasses import dataclass, replace

# Buckling loads of a clamped-clamped beam in units of pi^2 EI / L^2: first symmetric (4), first antisymmetric
# (8.183, from tan(x) = x with x = 4.4934: (2 x / pi)^2), second symmetric (16).
CLAMPED_MODE_FACTORS = (4.0, (2 * 4.493409457909064 / math.pi) ** 2, 16.0)
# Pinned-pinned: n^2 for n = 1, 2, 3.
PINNED_MODE_FACTORS = (1.0, 4.0, 9.0)


@dataclass(frozen=True)
class RibbonParams:
    """One finger's ribbon (SI). Defaults: the paper's pneumatic gripper (t = 0.381 mm, D = 20 mm, no tilt)."""

    E: float = 1.73e9               # Young's modulus, Pa (paper III)
    rho: float = 1270.0             # density, kg/m^3 (PETG datasheet; not in the paper)
    h: float = 0.015                # width, m (paper III)
    t: float = 0.381e-3             # thickness, m (paper Fig. 5: pneumatic version)
    l: float = 0.0937               # effective half length, m (paper III)
    D: float = 0.020                # prestressing distance (end shortening), m (paper Fig. 3C, 5)
    tilt: float = 0.0               # inward tilt of the finger, rad (paper Fig. 3C: 10 deg for the motor version)
    L_f: float = 0.048              # installation gap between the fingers, m (paper Eq. 2)
    rigidity_factor: float = 1.0    # multiplier on the flat ribbon's EI (dome stiffening, paper II.A ref [22]: ~11)
    ends: str = "clamped"           # "clamped" or "pinned"

    def with_(self, **changes):
        return replace(self, **changes)

    @property
    def length(self):
        """Natural length 2 l, m."""
        return 2.0 * self.l

    @property
    def chord(self):
        """Distance between the ends after prestressing, 2 l - D, m."""
        return 2.0 * self.l - self.D

    @property
    def area(self):
        """Cross-section h t, m^2."""
        return self.h * self.t

    @property
    def EI(self):
        """Bending rigidity about the thin axis, N m^2 (flat ribbon E h t^3 / 12 times rigidity_factor)."""
        return self.rigidity_factor * self.E * self.h * self.t ** 3 / 12.0

    @property
    def EA(self):
        """Axial rigidity, N."""
        return self.E * self.area

    @property
    def mass(self):
        """Ribbon mass, kg."""
        return self.rho * self.area * self.length

    def buckling_load(self, mode):
        """Euler load of mode 0 (first symmetric), 1 (first antisymmetric) or 2 (second symmetric), N."""
        factors = CLAMPED_MODE_FACTORS if self.ends == "clamped" else PINNED_MODE_FACTORS
        return factors[mode] * math.pi ** 2 * self.EI / self.length ** 2


def open_deflection(r: RibbonParams):
    """Middle deflection w0 of the buckled ribbon (inextensible first mode), m: D = w0^2 pi^2 / (4 L)."""
    return 2.0 / math.pi * math.sqrt(r.D * r.length)


def snap_force(r: RibbonParams):
    """Force at the middle that snaps the ribbon through its antisymmetric mode (inextensible planar theory), N.

    F = pi (P2 - P1) sqrt(D / L); the extensible correction is of order P2 L / (E A D), below 1e-4 here.
    """
    return math.pi * (r.buckling_load(1) - r.buckling_load(0)) * math.sqrt(r.D / r.length)


def energy_barrier(r: RibbonParams):
    """Elastic energy barrier between a stable state and the antisymmetric saddle, (P2 - P1) D, J."""
    return (r.buckling_load(1) - r.buckling_load(0)) * r.D


def gap(r: RibbonParams, w):
    """Gap between the two mirrored fingers at their middles for middle deflection w (+ toward open), m."""
    return r.L_f + 2.0 * (w * math.cos(r.tilt) - 0.5 * r.chord * math.sin(r.tilt))


RIBBON_PNEUMATIC = RibbonParams()
RIBBON_MOTOR = RibbonParams(t=0.762e-3, D=0.020, tilt=math.radians(10.0))
