"""Limp fabric for the pymunk fingers: a stack of sheets, each a chain of short pymunk segments (SI).

The paper's fabric test (IV.A, Fig. 5A/B): the gripper comes down on a stack of 20 x 20 cm cotton squares, snaps,
lifts, and is successful when it holds the top sheet only (about 80 % in ten trials); holding forces of fabrics
0.5-1.3 N (Fig. 3A). In the fingers' plane a sheet is a strip of ``sheet_length`` across the gripper that carries the
whole sheet's width out of the plane: ``M`` segments of length ``a``, each a pymunk body of mass
``areal_mass * sheet_width * a`` (moment ``m a^2 / 12``), joined by pivots, with bending springs
``k = bending_rigidity * sheet_width / a`` (``bending_rigidity`` per unit width, N m) and Kelvin-Voigt damping
``tau k``, ``tau = loss_factor / omega_c`` (``omega_c``: the first mode of a strip one bending length long). Each
segment's collision shape is a capsule of the fabric's half thickness. The sheets lie on a table, the top one just
below the pads' lowest coated point, centred ``offset`` off the gripper's centre line.

Friction: pymunk multiplies the two shapes' values, so the fabric's shapes carry ``sqrt(friction_fabric)`` (cotton
on cotton), the pads ``friction_pad / sqrt(friction_fabric)`` (silicone on cotton) and the table
``friction_table / sqrt(friction_fabric)``: every pair gets its own coefficient. (The pads' contact with each other
then has ``(friction_pad / sqrt(friction_fabric))^2``; in the fabric scene the pads meet through the fabric.)

pymunk is passed in by the caller (only the pymunk fingers import it).
"""

import math
from dataclasses import dataclass

import numpy as np

from plant_models import chipmunk
from plant_models.errors import ModelConfigError
from plant_models.payload import TableParams, add_table

FABRIC_CATEGORY = 0b1000          # pymunk collision category of the sheets


@dataclass(frozen=True)
class FabricParams:
    """A named fabric and its stack (SI). Defaults: cotton print cloth (plain-woven cotton, the paper's cotton
    squares' class; the paper names no fabric). Sources in docs/parameters.md."""

    name: str = "cotton print cloth"
    areal_mass: float = 0.12            # kg/m^2: plain-woven cotton print cloth / muslin, 100-150 g/m^2
    bending_rigidity: float = 1.0e-5    # N m per unit width: Peirce G = W c^3 with W = 120 g/m^2 and a bending
                                        # length c = 2 cm (cotton print cloths 1.5-2.5 cm, ASTM D1388 cantilever)
    thickness: float = 0.3e-3           # m (cotton print cloth 0.2-0.4 mm)
    friction_fabric: float = 0.5        # cotton on cotton, static (woven cotton 0.3-0.6)
    friction_pad: float = 1.0           # silicone (Ecoflex 10 coating) on cotton, static
    friction_table: float = 0.4         # cotton on a laminate table top, static
    loss_factor: float = 0.1            # bending loss (assumed: woven fabric's large bending hysteresis)
    sheets: int = 3                     # sheets in the stack
    sheet_length: float = 0.20          # m across the gripper (paper IV.A: 20 x 20 cm squares)
    sheet_width: float = 0.20           # m out of the plane, carried by the strip's mass and stiffness
    segment_length: float = 5e-3        # m
    offset: float = 0.0                 # m, sheet centre from the gripper's centre line (placement error)
    clearance: float = 0.5e-3           # m, top sheet below the pads' lowest coated point at the start
    lifted_margin: float = 5e-3         # m: a sheet whose lowest point is this far above the stack's top is lifted
    kind: str = "fabric"

    def validate(self):
        positive = ("areal_mass", "bending_rigidity", "thickness", "sheet_length", "sheet_width", "segment_length")
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ModelConfigError(f"fabric.{name} = {getattr(self, name)}: must be > 0")
        for name in ("friction_fabric", "friction_pad", "friction_table"):
            if not 0.0 < getattr(self, name) <= 10.0:
                raise ModelConfigError(f"fabric.{name} = {getattr(self, name)}: allowed 0 < value <= 10")
        if not (isinstance(self.sheets, int) and 1 <= self.sheets <= 20):
            raise ModelConfigError(f"fabric.sheets = {self.sheets!r}: allowed an integer 1..20")
        if not 4 <= self.segments <= 400:
            raise ModelConfigError(f"fabric.sheet_length = {self.sheet_length} m in segment_length = "
                                   f"{self.segment_length} m pieces gives {self.segments} segments per sheet: "
                                   f"allowed 4..400")
        if not (0.0 <= self.loss_factor <= 1.0 and self.clearance >= 0.0 and self.lifted_margin > 0.0):
            raise ModelConfigError("fabric.loss_factor must be in [0, 1], clearance >= 0, lifted_margin > 0")
        return self

    def bending_length(self, gravity=9.81):
        """Peirce's bending length c = (G / W)^(1/3), m: the fabric's own length scale under its weight."""
        return (self.bending_rigidity / (self.areal_mass * gravity)) ** (1.0 / 3.0)

    def bending_frequency(self, gravity=9.81):
        """First mode of a strip one bending length long, clamped at one end: 3.516 sqrt(g / c), rad/s."""
        return 3.516 * math.sqrt(gravity / self.bending_length(gravity))

    def stable_step(self, safety=0.5):
        """The sheet chain's stable pymunk step: safety / omega_max, omega_max = 6.8 (M/L)^2 sqrt(B / rho_A) (the
        chain formula of facts.md with the fabric's bending rigidity and areal mass), s."""
        omega_max = 6.8 * (self.segments / self.sheet_length) ** 2 * math.sqrt(self.bending_rigidity / self.areal_mass)
        return safety / omega_max

    @property
    def segments(self):
        return max(1, round(self.sheet_length / self.segment_length))

    @property
    def contact_width(self):
        """What the closed pads meet when they pinch a fold of the top sheet: two layers, m."""
        return 2.0 * self.thickness

    @property
    def sheet_mass(self):
        return self.areal_mass * self.sheet_width * self.sheet_length

    def build(self, pymunk, space, fingers, table=None):
        """The stack under ``fingers`` (a PymunkFingers), on its own table (``table``'s clearance is ignored)."""
        return FabricStack(pymunk, space, self.validate(), fingers, table or TableParams())


class FabricStack:
    """The sheets in the pymunk space, and what the fingers read of them (the payload protocol of
    ``payload.RigidPayload``: bodies, reference, pull_bodies, table, min_feature, mass, contacts; plus held)."""

    def __init__(self, pymunk, space, p: FabricParams, fingers, table: TableParams):
        self.params = p
        self.pad_shapes = [s for f in fingers.fingers for s in f.shapes]
        self.pad_finger = {id(s): k for k, f in enumerate(fingers.fingers) for s in f.shapes}
        self.pinch_distance = 2.0 * fingers.pad_radius + 2.0 * p.thickness + 1e-3
        acc = fingers.access                                 # Chipmunk's own transform on the raw body pointers
        self._to_world, self._fingers = acc.local_to_world, fingers
        top = self._lowest_of(_ends(acc, self.pad_shapes)) - p.clearance     # top surface of the stack
        self.stack_top = top
        root = math.sqrt(p.friction_fabric)
        for s in self.pad_shapes:
            s.friction = p.friction_pad / root
        x0 = p.offset - 0.5 * p.sheet_length
        self.sheets = [add_sheet(pymunk, space, p, x0, top - (p.sheets - 1 - i + 0.5) * p.thickness, 100 + i)
                       for i in range(p.sheets)]
        self.table = add_table(pymunk, space, TableParams(friction=p.friction_table / root),
                               top - p.sheets * p.thickness, categories=FABRIC_CATEGORY)
        top_sheet = self.sheets[-1]
        self.bodies = [b for sheet in self.sheets for b, _ in sheet]
        self.reference = self.body = top_sheet[len(top_sheet) // 2][0]     # the top sheet's middle
        self.pull_bodies = [top_sheet[-1][0]]               # a hook on one edge of the top sheet (paper III.A)
        self.top_shapes = {id(s) for _, s in top_sheet}
        self.fabric_shapes = {id(s) for sheet in self.sheets for _, s in sheet}
        self.min_feature = fingers.pad_radius + 0.5 * p.thickness
        self.mass = p.sheets * p.sheet_mass
        self._ends = [_ends(acc, [s for _, s in sheet]) for sheet in self.sheets]

    # ---- what the fingers read -----------------------------------------------------------------------------------
    def contacts(self, pads):
        """(normal impulse of the pads on the fabric in the last pymunk step in N s, whether the pads pinch the top
        sheet, False: the stack always rests on its table); one walk over the pads' contacts.

        Pinched: pads of both fingers touch the top sheet at points closer than two pad radii, two layers and 1 mm
        (a fold of it between them). A pad resting on the sheet is not a pinch.
        """
        impulse, points = 0.0, ([], [])
        fabric, top, finger_of = self.fabric_shapes, self.top_shapes, self.pad_finger

        def visit(arb):
            nonlocal impulse
            a, b = arb.shapes
            if id(a) not in fabric and id(b) not in fabric:
                return
            imp, n = arb.total_impulse, arb.normal
            impulse += abs(imp[0] * n[0] + imp[1] * n[1])
            if id(a) in top or id(b) in top:
                pad = a if id(a) in finger_of else b
                points[finger_of[id(pad)]].extend(c.point_a for c in arb.contact_point_set.points)
        for s in self.pad_shapes:
            s.body.each_arbiter(visit)
        d2 = self.pinch_distance ** 2
        pinched = any((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 < d2 for p in points[0] for q in points[1])
        return impulse, pinched, False

    def lifted(self):
        """Indices (0 = bottom) of the sheets whose lowest point is ``lifted_margin`` above the stack's first top
        (cached until the fingers' next step: the pull test and the outputs both ask)."""
        level = self.stack_top + self.params.lifted_margin
        return self._fingers.per_step("lifted", lambda: [i for i, ends in enumerate(self._ends)
                                                         if self._lowest_of(ends) > level])

    def _lowest_of(self, ends):
        """Lowest point of segments in the world, m, from their ``_ends``: the lower end less the radius. With the
        compiled sub-step loop, ``chipmunk.lowest`` reads the bodies' transforms itself (the same arithmetic as
        Chipmunk's ``cpBodyLocalToWorld``, two cffi calls per segment fewer)."""
        if isinstance(ends, tuple):
            return chipmunk.lowest(*ends)
        to_world = self._to_world
        return min(min(to_world(h, a).y, to_world(h, b).y) - r for h, a, b, r in ends)

    def held(self, fingers):
        """The top sheet is held: the pads pinch it and it is lifted."""
        return fingers._payload_contacts()[1] and (len(self.sheets) - 1) in self.lifted()


def add_sheet(pymunk, space, p: FabricParams, x0, y, group):
    """One sheet lying flat from x0 along +x at height y (world, m): [(body, shape)] per segment.

    ``group``: its pymunk shape group (a sheet's own segments do not collide with each other)."""
    M = p.segments
    a = p.sheet_length / M
    m = p.areal_mass * p.sheet_width * a
    k = p.bending_rigidity * p.sheet_width / a
    c = p.loss_factor / p.bending_frequency() * k
    parts = []
    for j in range(M):
        body = pymunk.Body(m, m * a * a / 12.0)
        body.position = (x0 + (j + 0.5) * a, y)
        shape = pymunk.Segment(body, (-0.5 * a, 0.0), (0.5 * a, 0.0), 0.5 * p.thickness)
        shape.friction = math.sqrt(p.friction_fabric)
        shape.filter = pymunk.ShapeFilter(group=group, categories=FABRIC_CATEGORY,
                                          mask=pymunk.ShapeFilter.ALL_MASKS())
        space.add(body, shape)
        parts.append((body, shape))
    for (b0, _), (b1, _) in zip(parts, parts[1:]):
        space.add(pymunk.PivotJoint(b0, b1, (0.5 * a, 0.0), (-0.5 * a, 0.0)),
                  pymunk.DampedRotarySpring(b0, b1, 0.0, k, c))
    return parts


def _ends(access, shapes):
    """What ``_lowest_of`` reads of segment shapes, once: a list of (body handle, local end a, local end b, radius),
    or with the compiled sub-step loop ``chipmunk.lowest``'s arrays (body addresses; rows ax, ay, bx, by, radius)."""
    if access.compiled:
        return (np.array([access.address(access.handle(s.body)) for s in shapes], dtype=np.int64),
                np.array([(*s.a, *s.b, s.radius) for s in shapes], dtype=float).reshape(len(shapes), 5))
    return [(access.handle(s.body), tuple(s.a), tuple(s.b), s.radius) for s in shapes]
