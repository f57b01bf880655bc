"""Payloads between the pymunk fingers: the real tape roll, a roll the planar pair can hold, the pull-out test."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from plant_models.errors import ModelConfigError
from plant_models.grasp import RIBBON_PNEUMATIC_DOME, GraspProtocol, capacity, grasp_and_lift
from plant_models.payload import Pull, PullTest, PayloadParams, TableParams, TAPE_ROLL
from plant_models.pymunk_finger import ChainParams, PymunkFingers
from plant_models.ribbon import RIBBON_PNEUMATIC

SHORT = GraspProtocol(hold_time=0.3)
# A roll the planar pair can hold: narrower than the pads' gap at the chord (45.6 mm) and on the dome-stiffened
# ribbon (11x EI). Not the paper's roll and not the bench's calibration (docs/parameters.md): it exercises the grasp,
# slip, capacity and pull-out machinery on a payload that is held.
HOLDABLE = PayloadParams(outer_diameter=0.030, inner_diameter=0.016)


@pytest.mark.parametrize("ribbon", [RIBBON_PNEUMATIC, RIBBON_PNEUMATIC_DOME], ids=["flat", "dome 11x"])
def test_real_tape_roll_is_not_held_by_the_planar_pair(ribbon):
    """Prediction (a known gap, docs/pymunk_finger.md): a real 44 g roll (51.9 mm) is wider than the pads' gap at the
    chord (45.6 mm), so the pads stop on the open side of the saddle and the fingers spring back open, whatever EI."""
    assert TAPE_ROLL.outer_diameter == pytest.approx(0.0519, abs=1e-4)
    r = grasp_and_lift(ribbon, ChainParams(), TAPE_ROLL, SHORT)
    assert not r.held
    assert r.gap_mm > 110.0                                   # back open (open gap 121 mm)


def test_a_holdable_roll_is_held_for_two_seconds():
    r = grasp_and_lift(RIBBON_PNEUMATIC_DOME, ChainParams(), HOLDABLE, GraspProtocol(hold_time=2.0))
    assert r.mass_g == pytest.approx(44.0)
    assert r.held
    assert abs(r.slip_mm) < 1.0                               # issue 3: slip under 1 mm over lift + 2 s hold
    assert r.squeeze_N > 0.05                                 # it is the fingers that hold it (measured 0.26 N)
    assert not r.mirrored


def test_payload_well_above_capacity_slips():
    r = grasp_and_lift(RIBBON_PNEUMATIC_DOME, ChainParams(), replace(HOLDABLE, mass=3.0), SHORT)
    assert not r.held
    assert r.slip_mm > SHORT.slip_limit * 1e3


def test_flat_ribbon_cannot_hold_even_the_holdable_roll():
    # facts.md: with the flat ribbon's EI the planar 0.381 mm finger squeezes too little for 44 g
    r = grasp_and_lift(RIBBON_PNEUMATIC, ChainParams(), HOLDABLE, SHORT)
    assert not r.held


def test_the_protocols_push_through_the_compiled_loop_is_the_python_laws_run_bit_for_bit(monkeypatch):
    # grasp_and_lift holds each phase's push over an outer step and passes it as step_units' motor force (the
    # compiled sub-step loop); a Python law called every sub-step with the same push gives the same grasp, bit for bit
    protocol = GraspProtocol(close_time=0.1, settle_time=0.05, lift_distance=0.005, hold_time=0.05)
    compiled = grasp_and_lift(RIBBON_PNEUMATIC_DOME, ChainParams(), HOLDABLE, protocol)
    pushes = []

    def through_a_law(self, h, *units, motor_force):
        assert not any(units)                                 # no bending unit: the push alone
        pushes.append(-motor_force)
        self.step(h, lambda w, wd: -motor_force)
    monkeypatch.setattr(PymunkFingers, "step_units", through_a_law)
    assert grasp_and_lift(RIBBON_PNEUMATIC_DOME, ChainParams(), HOLDABLE, protocol) == compiled
    assert compiled.held and min(pushes) < 0.0 and 0.0 in pushes      # it closed, released, lifted and held
    assert any(min(pushes) < p < 0.0 for p in pushes)                  # through the release ramp


def test_capacity_bisection_brackets_held_and_dropped():
    tol = 0.5
    cap, trials = capacity(RIBBON_PNEUMATIC_DOME, ChainParams(), HOLDABLE, SHORT, m_low=0.03, m_high=3.0,
                           tol=tol)
    held = {round(r.mass_g, 6): r.held for r in trials}
    assert held[round(cap * 1e3, 6)]                          # the capacity was itself held
    dropped = [m for m, h in held.items() if not h]
    assert min(dropped) <= cap * 1e3 * (1.0 + tol) + 1e-9     # and a mass within tol above it was not
    assert cap > 0.044                                        # the paper's 44 g is within capacity


def test_tape_roll_is_an_annulus():
    f = PymunkFingers(RIBBON_PNEUMATIC, ChainParams(), payload=TAPE_ROLL)
    b = f.payload.body
    R, r = 0.5 * TAPE_ROLL.outer_diameter, 0.5 * TAPE_ROLL.inner_diameter
    assert b.mass == pytest.approx(0.044)
    assert b.moment == pytest.approx(0.5 * 0.044 * (R ** 2 + r ** 2))
    assert not f.mirrored                                    # a payload is held between two simulated fingers


@pytest.mark.parametrize("change, field", [(dict(kind="sphere"), "payload.kind"), (dict(mass=0.0), "payload.mass"),
                                           (dict(inner_diameter=0.06), "payload.inner_diameter"),
                                           (dict(kind="box", width=-1.0), "payload.width")])
def test_bad_payload_is_refused_naming_the_field(change, field):
    with pytest.raises(ModelConfigError, match=field.replace(".", r"\.")):
        replace(PayloadParams(), **change).validate()


def test_payload_held_output_follows_the_grasp():
    f = PymunkFingers(RIBBON_PNEUMATIC_DOME, ChainParams(), payload=HOLDABLE, table=GraspProtocol().table)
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
    free = replace(HOLDABLE, centred=False)
    f = PymunkFingers(RIBBON_PNEUMATIC_DOME, ChainParams(), payload=free, table=GraspProtocol().table)
    F = -2.0 * f.geom.snap_point()[0]
    for k in range(300):                                      # 0.15 s push, 0.05 s ramp down, 0.1 s settle
        f.step(1e-3, lambda w, wd: F * min(1.0, max(0.0, (0.2 - f.time) / 0.05)))
    assert abs(f.payload_position[0]) > 0.005                 # pushed > 5 mm off the centre line
    assert not grasp_and_lift(RIBBON_PNEUMATIC_DOME, ChainParams(), free, SHORT).held


# ---- the pull-out test ---------------------------------------------------------------------------------------------

def test_pull_state_ramps_and_stops_at_the_slip():
    """The pull is 0 before t_start, rate (t - t_start) after, and once the payload has moved ``slip`` down relative
    to the base the pull-out force is the pull of the step that moved it and the pull stops."""
    p = Pull(PullTest(t_start=1.0, rate=2.0, slip=2e-3), bodies=[None])
    asked = []

    def held():
        asked.append(1)
        return True

    p.advance(0.5, 0.0, held=held)
    assert p.force == 0.0 and not p.started
    p.advance(1.0, -0.010, held=held)                          # reference height at the start
    assert p.force == 0.0 and p.started
    p.advance(1.25, -0.0105, held=held)
    assert p.force == pytest.approx(0.5)
    p.advance(1.5, -0.0119, held=held)                         # 1.9 mm: still held
    assert p.force == pytest.approx(1.0) and p.pull_out is None
    p.advance(1.6, -0.0121, held=held)                         # 2.1 mm: pulled out at the last step's pull
    assert p.pull_out == pytest.approx(1.0) and p.force == 0.0
    p.advance(2.0, -0.05, held=held)
    assert p.force == 0.0 and p.pull_out == pytest.approx(1.0)
    assert len(asked) == 1                                      # held: asked at the start only


def test_a_pull_that_ends_the_run_ends_it_at_the_pull_out_and_changes_nothing_before():
    """[pull] end_at_pull_out (the rigid-hold scenes set it): the run stops at the first point where the payload
    counts as pulled out. Up to there it is the run that goes on to duration_s, bit for bit, with the same pull
    figures; the summary says the run ended there, and the CLI's line says so."""
    from cosim.commands.run import describe
    from cosim.run import run_scene
    from cosim.scene import load_scene

    path = Path(__file__).resolve().parents[1] / "scenes" / "rigid_hold_coin.toml"
    ended = run_scene(load_scene(path, overrides={"duration_s": 1.5}), progress=False)
    full = run_scene(load_scene(path, overrides={"duration_s": 1.5, "pull.end_at_pull_out": False}), progress=False)
    hold, whole = ended.summary["hold"], full.summary["hold"]
    assert hold["run_ended_at_pull_out"] is True and "run_ended_at_pull_out" not in whole
    assert ended.time[-1] == hold["t_pull_out_s"] == whole["t_pull_out_s"] < full.time[-1] == 1.5
    assert ended.summary["run"]["sim_time_s"] == hold["t_pull_out_s"]
    n = len(ended.time)
    np.testing.assert_array_equal(ended.time, full.time[:n])
    for name, (_, values) in ended.columns.items():
        np.testing.assert_array_equal(values, full.columns[name][1][:n], err_msg=name)
    assert {k: hold[k] for k in whole if k.startswith("pull")} == {k: whole[k] for k in whole if k.startswith("pull")}
    assert "where the run ends" in describe(ended.summary) and "where the run ends" not in describe(full.summary)


def test_a_payload_not_held_when_the_pull_starts_pulls_out_at_zero():
    """The real roll stays on the table (the fingers spring back open): the gauge reads nothing."""
    f = PymunkFingers(RIBBON_PNEUMATIC, ChainParams(), payload=TAPE_ROLL, table=TableParams(),
                      pull=PullTest(t_start=0.01))
    for _ in range(20):
        f.step(1e-3, lambda w, wd: 0.0)
    assert f.pull_out == 0.0 and f.pull_force == 0.0


def _pull_out(mu):
    """Close on the holdable roll, lift it off the table, ramp the pull at 2 N/s: the pull-out force, N."""
    f = PymunkFingers(RIBBON_PNEUMATIC_DOME, ChainParams(pad_friction=mu), payload=HOLDABLE, table=TableParams(),
                      pull=PullTest(t_start=0.5, rate=2.0))
    F = -2.0 * f.geom.snap_point()[0]

    def step(push):          # held over the 1 ms step: the compiled sub-step loop (plant_models/grasp.py says why)
        f.step_units(1e-3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, motor_force=-push)
    while f.time < 0.2 - 1e-9:
        step(F * min(1.0, (0.2 - f.time) / 0.05))
    f.lift(0.05)
    while f.time < 0.4 - 1e-9:
        step(0.0)
    f.lift(0.0)
    while f.pull_out is None and f.time < 3.0:
        step(0.0)
    return f.pull_out


def test_pull_out_grows_with_the_pads_friction():
    """Behaviour: a held roll gives a positive pull-out force that rises with the pads' friction (measured 0.30 N at
    mu = 0.6, 2.6 N at 1.0: above 2 mu N - m g, the wedged roll also bears on the ribbons' slope)."""
    low, high = _pull_out(0.6), _pull_out(1.0)
    assert 0.0 < low < high


@pytest.mark.parametrize("scene, named", [("rigid_hold_coin", "COIN"), ("rigid_hold_disc", "DISC"),
                                          ("pneumatic_pick_tape", "TAPE_ROLL")])
def test_scenes_hold_the_named_objects(scene, named):
    """The scene files spell out the sourced objects of plant_models/payload.py (to the file's 0.1 mm / 0.1 g)."""
    import plant_models.payload as pl
    from cosim.scene import load_scene
    from hil_tests.conftest import ROOT
    p, ref = load_scene(ROOT / "scenes" / f"{scene}.toml").payload, getattr(pl, named)
    assert p.kind == ref.kind
    assert p.mass == pytest.approx(ref.mass, abs=1e-4)
    for name in (("width", "height") if ref.kind == "box" else ("outer_diameter", "inner_diameter")):
        assert getattr(p, name) == pytest.approx(getattr(ref, name), abs=1e-4)
