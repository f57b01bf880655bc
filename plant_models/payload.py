"""Payloads held between the pymunk fingers, and the table they start on (SI).

A payload is one pymunk body in the fingers' plane: the tape roll (an annulus of outer and inner diameter), a solid
cylinder (a disc) or a box. Its shape's friction is 1, so a contact's friction coefficient (pymunk multiplies the two
shapes' values) is the other surface's own: ``ChainParams.pad_friction`` on the fingers, ``TableParams.friction``
on the table. Also here: the paper's holding-force test (``PullTest``, ``Pull``), the base's descent (``Descend``)
and the paper's named objects (``TAPE_ROLL``, ``COIN``, ``DISC``) with their sources. pymunk is passed in
by the caller (only the pymunk fingers import it).
"""

import math
from dataclasses import dataclass

from plant_models.errors import ModelConfigError

KINDS = ("tape_roll", "cylinder", "box")

# A real 44 g roll of office tape: 3/4 in x 1000 in (19 mm x 25.4 m) of 0.058 mm (2.3 mil) film wound on a 1 in
# core with a 1/16 in wall (3M Scotch 810 format; 28.6 mm over the core): the roll is sqrt(d_core^2 + 4 L t / pi)
# = 51.9 mm across, with a 25.4 mm hole (a 44 g roll is 50-60 mm across, issue 13).
TAPE_OUTER_DIAMETER = math.sqrt(0.0286 ** 2 + 4.0 * 25.4 * 0.058e-3 / math.pi)
TAPE_INNER_DIAMETER = 0.0254
FINGER_CATEGORY, PAYLOAD_CATEGORY, TABLE_CATEGORY = 0b1, 0b10, 0b100   # pymunk collision categories


@dataclass(frozen=True)
class PayloadParams:
    """A payload (SI). Defaults: the paper's 44 g roll of tape (IV.B, Fig. 5F) with a real roll's size (TAPE_ROLL)."""

    kind: str = "tape_roll"
    mass: float = 0.044              # kg (paper IV.B)
    outer_diameter: float = TAPE_OUTER_DIAMETER   # m: a 3/4 in x 1000 in tape on a 1 in core (above)
    inner_diameter: float = TAPE_INNER_DIAMETER   # m: its 1 in core's hole
    width: float = 0.030             # box: horizontal size, m
    height: float = 0.030            # box: vertical size, m
    height_offset: float = 0.0       # payload centre above the fingers' middles at the grasp, m
    elasticity: float = 0.0          # restitution (assumed: soft silicone contact)
    centred: bool = True             # held on the symmetry line by a frictionless vertical guide (assumed: the
                                     # planar pair is laterally unstable in its negative-stiffness range, docs)

    def validate(self):
        if self.kind not in KINDS:
            raise ModelConfigError(f"payload.kind = {self.kind!r}: allowed {', '.join(KINDS)}")
        if not self.mass > 0.0:
            raise ModelConfigError(f"payload.mass = {self.mass} kg: must be > 0")
        if self.kind == "tape_roll" and not 0.0 <= self.inner_diameter < self.outer_diameter:
            raise ModelConfigError(f"payload.inner_diameter = {self.inner_diameter} m: allowed 0 <= value < "
                              f"outer_diameter ({self.outer_diameter} m)")
        for name in ("outer_diameter", "width", "height"):
            if not getattr(self, name) > 0.0:
                raise ModelConfigError(f"payload.{name} = {getattr(self, name)} m: must be > 0")
        return self

    @property
    def contact_width(self):
        """The payload's width where the closed pads meet it, m (a box's width, else its outer diameter)."""
        return self.width if self.kind == "box" else self.outer_diameter

    def build(self, pymunk, space, fingers, table=None):
        """The payload between ``fingers`` (a PymunkFingers): centred at the height of their middles
        (+ ``height_offset``), on its guide if ``centred``, on ``table`` if given."""
        r = fingers.ribbon
        y_mid = -0.5 * r.chord * math.cos(r.tilt)
        return RigidPayload(pymunk, space, self, (0.0, y_mid + self.height_offset), fingers.base, table)


@dataclass(frozen=True)
class TableParams:
    """The table the payload starts on."""

    friction: float = 0.5            # payload-table friction coefficient (assumed: plastic on wood)
    clearance: float = 0.0           # table top below the payload's bottom at the start, m


class RigidPayload:
    """A rigid payload in the pymunk space, and what the fingers read of it.

    The protocol every payload object offers :class:`plant_models.pymunk_finger.PymunkFingers` (``fabric.FabricStack``
    is the other): ``bodies`` (for state and energy), ``reference`` (the body whose height is the payload's position),
    ``pull_bodies`` (where a :class:`PullTest` pulls), ``table`` (its table's shape or None), ``min_feature`` (m,
    the smallest radius-like size, for the tunnelling check), ``mass`` (kg) and ``contacts(pads)``.
    """

    def __init__(self, pymunk, space, p: "PayloadParams", position, guide_body=None, table=None):
        p.validate()
        x, y = position
        if p.kind == "box":
            body = pymunk.Body(p.mass, pymunk.moment_for_box(p.mass, (p.width, p.height)))
            shape = pymunk.Poly.create_box(body, (p.width, p.height))
            half, feature = 0.5 * p.height, 0.5 * min(p.width, p.height)
        else:
            inner = p.inner_diameter if p.kind == "tape_roll" else 0.0
            R = 0.5 * p.outer_diameter
            body = pymunk.Body(p.mass, pymunk.moment_for_circle(p.mass, 0.5 * inner, R))
            shape = pymunk.Circle(body, R)
            half, feature = R, R
        body.position = (x, y)
        if p.centred:
            space.add(pymunk.GrooveJoint(space.static_body if guide_body is None else guide_body, body,
                                         (x, y + 1.0), (x, y - 1.0), (0.0, 0.0)))
        shape.friction = 1.0
        shape.elasticity = p.elasticity
        shape.filter = pymunk.ShapeFilter(categories=PAYLOAD_CATEGORY)
        space.add(body, shape)
        self.body, self.shape, self.bottom, self.min_feature, self.mass = body, shape, y - half, feature, p.mass
        self.bodies = self.pull_bodies = [body]
        self.reference = body
        self.table = None if table is None else add_table(pymunk, space, table, self.bottom)

    def contacts(self, pads):
        """One pass over the payload's contacts: (normal impulse of the pads in the last pymunk step in N s, whether a
        pad touches it, whether it touches the table). ``pads``: ids of the pads' shapes."""
        acc = [0.0, False, False]
        table = id(self.table)

        def visit(arb):
            a, b = arb.shapes
            if id(a) in pads or id(b) in pads:
                imp, n = arb.total_impulse, arb.normal
                acc[0] += abs(imp[0] * n[0] + imp[1] * n[1])
                acc[1] = True
            elif id(a) == table or id(b) == table:
                acc[2] = True
        self.body.each_arbiter(visit)
        return tuple(acc)


def add_payload(pymunk, space, p: PayloadParams, position, guide_body=None, table=None):
    """The payload's body and shape in ``space`` with its centre at ``position`` (world, m), and its table.

    A centred payload slides on a vertical guide line through ``position`` fixed to ``guide_body`` (the gripper
    base; the static body if None): it moves freely up and down and turns, but not sideways.
    """
    return RigidPayload(pymunk, space, p, position, guide_body, table)


def add_table(pymunk, space, t: TableParams, top, categories=PAYLOAD_CATEGORY):
    """A static table top whose surface is ``clearance`` below ``top`` (m, world): a thick segment.

    It collides with the payload only (``categories``): the fingers' lower clamps hang below the payload's centre, so
    a table under a payload smaller than half the finger would cut through them (the real gripper's frame is not
    modelled). Its shape's friction is ``t.friction`` (payload shapes carry 1: pymunk multiplies the two).
    """
    thick = 0.005
    y = top - t.clearance - thick
    shape = pymunk.Segment(space.static_body, (-0.5, y), (0.5, y), thick)
    shape.friction = t.friction
    shape.filter = pymunk.ShapeFilter(categories=TABLE_CATEGORY, mask=categories)
    space.add(shape)
    return shape


def payload_weight(p: PayloadParams, gravity=9.81):
    """Weight of the payload, N."""
    return p.mass * gravity


def friction_hold_mass(squeeze, mu, gravity=9.81):
    """Largest mass two fingers hold by friction alone with ``squeeze`` N each: 2 mu F / g, kg."""
    return 2.0 * mu * squeeze / gravity



# ---- the holding-force test ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PullTest:
    """The paper's holding-force test (III.A, Fig. 1F): a vertical pull on the held object ramps until it slips.

    From ``t_start`` (s) a force pulling the object down, away from the gripper, grows at ``rate`` (N/s). The object
    is pulled out once it has moved ``slip`` (m) down relative to the gripper base since the pull began; the pull
    then is the pull-out force and the pull stops (a force gauge's peak reading). The object's weight is not part
    of the pull (the paper subtracts the self-weight). An object that is not held when the pull begins (off the pads
    or still on the table) has a pull-out force of 0.
    """

    t_start: float = 0.0
    rate: float = 2.0                # N/s (assumed: a hand-pulled gauge; quasi-static, 1-2 s to the paper's forces)
    slip: float = 2e-3               # m (assumed: beyond the elastic give of the grasp, a distinct slide)
    end_run: bool = False            # the run ends at the pull-out, as a bench test does once the gauge has read

    def validate(self):
        if not (self.t_start >= 0.0 and self.rate > 0.0 and self.slip > 0.0):
            raise ModelConfigError(f"pull: t_start = {self.t_start} s, rate = {self.rate} N/s, slip = {self.slip} m:"
                                   f" need t_start >= 0, rate > 0 and slip > 0")
        if not isinstance(self.end_run, bool):
            raise ModelConfigError(f"pull: end_run = {self.end_run!r}: must be true or false")
        return self


@dataclass(frozen=True)
class Descend:
    """The gripper base comes down at ``speed`` (m/s) from ``t_start`` (s) by ``distance`` (m), onto a fabric stack
    or a payload (the paper's fabric test: the gripper moves down to the stack, IV.A)."""

    t_start: float = 0.0
    speed: float = 0.02
    distance: float = 0.004

    def validate(self):
        if not (self.t_start >= 0.0 and self.speed > 0.0 and self.distance >= 0.0):
            raise ModelConfigError(f"descend: t_start = {self.t_start} s, speed = {self.speed} m/s, distance = "
                                   f"{self.distance} m: need t_start >= 0, speed > 0, distance >= 0")
        return self

    def velocity(self, t):
        """The base's vertical velocity from the descent at time t, m/s (None outside it)."""
        return -self.speed if self.t_start - 1e-12 <= t < self.t_start + self.distance / self.speed - 1e-12 else None


class Pull:
    """The state of a :class:`PullTest` on a list of bodies (the force is shared equally among them).

    ``force`` is the pull now (N, downward, 0 before the start and after the pull-out); ``pull_out`` the pull-out
    force (N) once the object has slipped, else None. ``begin``/``update`` are called by the stepper with the
    bodies' mean height relative to the base (m).
    """

    def __init__(self, test: PullTest, bodies):
        self.test, self.bodies = test.validate(), list(bodies)
        self.force, self.pull_out, self._y0 = 0.0, None, None

    def advance(self, t, y_rel, held):
        """Set the force for the step that starts at t (s) given the bodies' height y_rel (m); ``held()``: whether
        the object is held, asked once, at the start (a fabric's answer walks every contact of the pads)."""
        if self.pull_out is not None or t < self.test.t_start - 1e-12:
            self.force = 0.0
            return
        if self._y0 is None:
            self._y0 = y_rel
            if not held():
                self.pull_out, self.force = 0.0, 0.0
                return
        if self._y0 - y_rel > self.test.slip:
            self.pull_out, self.force = self.force, 0.0
            return
        self.force = self.test.rate * (t - self.test.t_start)

    @property
    def started(self):
        return self._y0 is not None


# ---- named objects: the paper's rigid test objects and the tape roll ------------------------------------------------

# The paper's coin: a US dollar coin, 26.5 mm across (Fig. 1F caption); 2.00 mm thick, 8.1 g (US Mint
# specifications of the Sacagawea/Presidential dollar). Held flat, its 2 mm thickness is the height the pads meet.
COIN = PayloadParams(kind="box", mass=8.1e-3, width=26.5e-3, height=2.0e-3)

# The "coin-like disc" (paper III.A; size not given): assumed a 40 mm x 3 mm PLA disc (a 3D-printed test piece,
# PLA 1240 kg/m^3: 4.7 g), held flat like the coin.
DISC = PayloadParams(kind="box", mass=1240.0 * math.pi * 0.020 ** 2 * 3.0e-3, width=40.0e-3, height=3.0e-3)

# A real 44 g roll of office tape (the defaults of PayloadParams): TAPE_OUTER_DIAMETER above.
TAPE_ROLL = PayloadParams()
