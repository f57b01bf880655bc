"""Payloads between the pymunk fingers: the 44 g tape roll held, heavier payloads slip, capacity by bisection."""

from dataclasses import replace

import pytest

from plant_models.errors import ModelConfigError
from plant_models.grasp import RIBBON_PNEUMATIC_DOME, GraspProtocol, capacity, grasp_and_lift
from plant_models.payload import PayloadParams
from plant_models.pymunk_finger import ChainParams, PymunkFingers
from plant_models.ribbon import RIBBON_PNEUMATIC

SHORT = GraspProtocol(hold_time=0.3)


def test_tape_roll_held_for_two_seconds():
    r = grasp_and_lift(RIBBON_PNEUMATIC_DOME, ChainParams(), PayloadParams(), GraspProtocol(hold_time=2.0))
    assert r.mass_g == pytest.approx(44.0)
    assert r.held
    assert abs(r.slip_mm) < 1.0                               # issue: slip under 1 mm over lift + 2 s hold
    assert r.squeeze_N > 0.05                                 # it is the fingers that hold it (measured 0.24 N)
    assert not r.mirrored


def test_payload_well_above_capacity_slips():
    r = grasp_and_lift(RIBBON_PNEUMATIC_DOME, ChainParams(), PayloadParams(mass=3.0), SHORT)
    assert not r.held
    assert r.slip_mm > SHORT.slip_limit * 1e3


def test_flat_ribbon_cannot_hold_the_roll():
    # facts.md: with the flat ribbon's EI the planar 0.381 mm finger squeezes too little for 44 g
    r = grasp_and_lift(RIBBON_PNEUMATIC, ChainParams(), PayloadParams(), SHORT)
    assert not r.held


def test_capacity_bisection_brackets_held_and_dropped():
    tol = 0.5
    cap, trials = capacity(RIBBON_PNEUMATIC_DOME, ChainParams(), PayloadParams(), SHORT, m_low=0.03, m_high=3.0,
                           tol=tol)
    held = {round(r.mass_g, 6): r.held for r in trials}
    assert held[round(cap * 1e3, 6)]                          # the capacity was itself held
    dropped = [m for m, h in held.items() if not h]
    assert min(dropped) <= cap * 1e3 * (1.0 + tol) + 1e-9     # and a mass within tol above it was not
    assert cap > 0.044                                        # the paper's 44 g is within capacity


def test_tape_roll_is_an_annulus():
    p = PayloadParams(mass=0.044, outer_diameter=0.03, inner_diameter=0.016)
    f = PymunkFingers(RIBBON_PNEUMATIC, ChainParams(), payload=p)
    b = f.payload.body
    assert b.mass == pytest.approx(0.044)
    assert b.moment == pytest.approx(0.5 * 0.044 * (0.015 ** 2 + 0.008 ** 2))
    assert not f.mirrored                                    # a payload is held between two simulated fingers


@pytest.mark.parametrize("change, field", [(dict(kind="sphere"), "payload.kind"), (dict(mass=0.0), "payload.mass"),
                                           (dict(inner_diameter=0.05), "payload.inner_diameter"),
                                           (dict(kind="box", width=-1.0), "payload.width")])
def test_bad_payload_is_refused_naming_the_field(change, field):
    with pytest.raises(ModelConfigError, match=field.replace(".", r"\.")):
        replace(PayloadParams(), **change).validate()


def test_payload_held_output_follows_the_grasp():
    f = PymunkFingers(RIBBON_PNEUMATIC_DOME, ChainParams(), payload=PayloadParams(), table=GraspProtocol().table)
    assert not f.payload_held                                 # on the table, untouched
    F = -2.0 * f.geom.snap_point()[0]
    for _ in range(150):
        f.step(1e-3, lambda w, wd: F)
    assert f.payload_held and f.squeeze > 0.05                # pinched (and lifted off the table by the squeeze)


def test_payload_summary_block_has_the_issue_keys():
    from plant_models.grasp import GraspResult, payload_summary
    r = GraspResult(44.0, True, 0.1, 0.2, 30.0, False)
    assert payload_summary(r) == {"mass_g": 44.0, "held": True, "slip_mm": 0.1, "capacity_g": None}
    assert payload_summary(r, 0.4)["capacity_g"] == pytest.approx(400.0)


def test_without_the_guide_the_planar_pair_throws_the_roll_sideways():
    """Why PayloadParams.centred exists: squeezing in their negative-stiffness range, one finger wins (docs)."""
    free = PayloadParams(centred=False)
    f = PymunkFingers(RIBBON_PNEUMATIC_DOME, ChainParams(), payload=free, table=GraspProtocol().table)
    F = -2.0 * f.geom.snap_point()[0]
    for k in range(300):                                      # 0.15 s push, 0.05 s ramp down, 0.1 s settle
        f.step(1e-3, lambda w, wd: F * min(1.0, max(0.0, (0.2 - f.time) / 0.05)))
    assert abs(f.payload_position[0]) > 0.005                 # pushed > 5 mm off the centre line
    assert not grasp_and_lift(RIBBON_PNEUMATIC_DOME, ChainParams(), free, SHORT).held
