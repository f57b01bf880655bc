"""Payloads held between the pymunk fingers, and the table they start on (SI).

A payload is one pymunk body in the fingers' plane: the tape roll (an annulus of outer and inner diameter), a solid
cylinder (a disc) or a box. Its shape's friction is 1, so a contact's friction coefficient (pymunk multiplies the two
shapes' values) is the other surface's own: ``ChainParams.pad_friction`` on the fingers, ``TableParams.friction``
on the table. pymunk is passed in by the caller (only the pymunk fingers import it).
"""

from dataclasses import dataclass

from plant_models.errors import ModelConfigError

KINDS = ("tape_roll", "cylinder", "box")
FINGER_CATEGORY, PAYLOAD_CATEGORY, TABLE_CATEGORY = 0b1, 0b10, 0b100   # pymunk collision categories


@dataclass(frozen=True)
class PayloadParams:
    """A payload (SI). Defaults: the paper's 44 g roll of tape (IV.B, Fig. 5F)."""

    kind: str = "tape_roll"
    mass: float = 0.044              # kg (paper IV.B)
    outer_diameter: float = 0.030    # m (assumed: the planar pair holds rolls up to ~33 mm across, docs)
    inner_diameter: float = 0.016    # m (assumed: its core)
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


@dataclass(frozen=True)
class TableParams:
    """The table the payload starts on."""

    friction: float = 0.5            # payload-table friction coefficient (assumed: plastic on wood)
    clearance: float = 0.0           # table top below the payload's bottom at the start, m


@dataclass
class PayloadBody:
    body: object
    shape: object
    bottom: float                    # y of the payload's lowest point at the start (world), m
    min_feature: float               # smallest radius-like size, for the tunnelling check, m


def add_payload(pymunk, space, p: PayloadParams, position, guide_body=None):
    """Add the payload's body and shape to ``space`` with its centre at ``position`` (world, m).

    A centred payload slides on a vertical guide line through ``position`` fixed to ``guide_body`` (the gripper
    base; the static body if None): it moves freely up and down and turns, but not sideways.
    """
    p.validate()
    x, y = position
    if p.kind == "box":
        moment = pymunk.moment_for_box(p.mass, (p.width, p.height))
        body = pymunk.Body(p.mass, moment)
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
    return PayloadBody(body, shape, y - half, feature)


def add_table(pymunk, space, t: TableParams, payload_bottom):
    """A static table top under the payload (a thick segment whose surface is ``clearance`` below it).

    It collides with the payload only: the fingers' lower clamps hang below the payload's centre, so a table under
    a payload smaller than half the finger would cut through them (the real gripper's frame is not modelled).
    """
    thick = 0.005
    y = payload_bottom - t.clearance - thick
    shape = pymunk.Segment(space.static_body, (-0.5, y), (0.5, y), thick)
    shape.friction = t.friction
    shape.filter = pymunk.ShapeFilter(categories=TABLE_CATEGORY, mask=PAYLOAD_CATEGORY)
    space.add(shape)
    return shape


def payload_weight(p: PayloadParams, gravity=9.81):
    """Weight of the payload, N."""
    return p.mass * gravity


def friction_hold_mass(squeeze, mu, gravity=9.81):
    """Largest mass two fingers hold by friction alone with ``squeeze`` N each: 2 mu F / g, kg."""
    return 2.0 * mu * squeeze / gravity

