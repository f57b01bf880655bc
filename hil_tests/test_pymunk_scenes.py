"""The pymunk scenes end to end, run the way a user runs them (`hcm run`).

Every check says what it is (docs/parameters.md, "calibrated" column):
- a **prediction**: the model's output set against the paper with nothing fitted to that number;
- a **known gap**: a prediction that misses the paper, asserted as the model gives it, with the reason and the missing
  mechanism in docs/pymunk_finger.md (if the model changes, the test says so);
- a **fit**: a number chosen to reproduce the paper (a fit is not a validation);
- **machinery**: the bench's own behaviour (bisection, error estimate), on a what-if scene where needed.
"""

import json

import pytest

from hil_tests.conftest import ROOT, hcm

SCENES = ROOT / "scenes"


def test_motor_finger_closes_drive_limited_under_the_sourced_drive(run_scene):
    """Known gap. scenes/motor_snap.toml's drive (AX-12A 59 rev/min, 50 mm crank, nothing fitted) carries the planar
    ribbon all the way to contact, so it closes in the drive's time, not the paper's 45.8 +- 6.7 ms (Fig. 3C); the
    3D ribbon snaps ahead of its pusher, the planar one cannot before its chord (docs/pymunk_finger.md)."""
    from plant_models.pymunk_finger import ChainParams, drive_snap
    from plant_models.ribbon import RIBBON_MOTOR

    s, out = run_scene(SCENES / "motor_snap.toml")
    assert s["snap"]["triggered"] is True
    assert s["model"]["mirrored"] is True and s["model"]["fingers_simulated"] == 1   # symmetric: one, mirrored
    duration = s["snap"]["duration_ms"]
    assert duration > 45.8 + 6.7                                  # outside the paper's band, on the slow side
    # the scene (the pneumatic plant's 0.25 ms steps, macro step 0.5 ms) and the protocol alone agree: the
    # closing is resolved to its recording interval (0.5 ms) plus the onset's interpolation
    alone = drive_snap(RIBBON_MOTOR, ChainParams(N=16))
    assert duration == pytest.approx(alone.duration * 1e3, abs=1.0)
    est = s["numerics"]["error_estimate"]
    assert est["triggered_agrees"] and est["snap_duration_ms"] < 1.0    # the number is resolved, not noise
    assert (out / "plot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_real_tape_roll_is_not_held(run_scene):
    """Known gap. A real 44 g roll (51.9 mm, paper IV.B/Fig. 5F) is wider than the pads' gap at the chord
    (45.6 mm): the pads meet it on the open side of the saddle and the flat-EI fingers spring back open."""
    s, out = run_scene(SCENES / "pneumatic_pick_tape.toml")
    p = s["payload"]
    assert s["model"]["mirrored"] is False and s["model"]["fingers_simulated"] == 2
    assert p["mass_g"] == 44.0 and p["held"] is False
    assert s["gap"]["closed_mm"] is None                          # the fingers ended open
    assert p["slip_mm"] == pytest.approx(20.0, abs=1.0)           # the roll stayed on the table: the lift's 20 mm
    assert (out / "plot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _holdable_tape_scene(tmp_path, mass_g=None, duration_s=1.2):
    """A what-if the planar pair can hold (machinery only, not a comparison with the paper): the former fitted
    configuration, a 30 mm roll on dome-stiffened (11x) ribbons with 10x stronger bending units."""
    text = (SCENES / "pneumatic_pick_tape.toml").read_text()
    text = text.replace("duration_s = 2.9", f"duration_s = {duration_s}")
    text = text.replace('preset = "pneumatic"', 'preset = "pneumatic"\nrigidity_factor = 11.0')
    text = text.replace("diameter_mm = 51.9\ninner_diameter_mm = 25.4", "diameter_mm = 30.0\ninner_diameter_mm = 16.0")
    text = text.replace("[pads]", "[chamber]\nunit_area_mm2 = 20.0\nunit_stiffness_N_per_m = 20.0\n\n"
                                  "[release_chamber]\nunit_area_mm2 = 20.0\nunit_stiffness_N_per_m = 20.0\n\n[pads]")
    if mass_g is not None:
        text = text.replace("mass_g = 44.0", f"mass_g = {mass_g}")
    path = tmp_path / f"tape_whatif_{mass_g}.toml"
    path.write_text(text)
    return path


def test_what_if_roll_is_held_and_a_heavy_one_slips(run_scene, tmp_path):
    """Machinery: on the what-if scene the 44 g roll is held without energy and a 3 kg one slips."""
    s, out = run_scene(_holdable_tape_scene(tmp_path))
    assert s["payload"]["held"] is True and abs(s["payload"]["slip_mm"]) < 1.0
    assert (out / "plot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert s["hold"]["energy_J"] == 0.0 and s["hold"]["air_mass_mg"] == 0.0
    heavy, _ = run_scene(_holdable_tape_scene(tmp_path, mass_g=3000.0))
    assert heavy["payload"]["held"] is False and abs(heavy["payload"]["slip_mm"]) > 1.0


def test_capacity_brackets_held_and_not_held(tmp_path):
    """Machinery: hcm capacity's bisection on the what-if scene."""
    scene = _holdable_tape_scene(tmp_path)
    r = hcm("capacity", str(scene), "--out", str(tmp_path / "cap"), "--tol", "0.5", "--max-g", "2000")
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "cap" / "summary.json").read_text())
    cap = s["payload"]["capacity_g"]
    trials = s["capacity"]["trials"]
    held = [t["mass_g"] for t in trials if t["held"]]
    dropped = [t["mass_g"] for t in trials if not t["held"]]
    assert cap == pytest.approx(max(held)) and cap >= 44.0
    above = min(m for m in dropped if m > cap)
    assert above / cap <= 1.5 + 1e-9                      # bracketed to the requested tolerance
    assert s["payload"]["held"] is True and s["payload"]["mass_g"] == pytest.approx(cap)


@pytest.mark.parametrize("scene, paper_N, extra", [("rigid_hold_d40", (2.0, 4.5), ()),
                                                   ("rigid_hold_coin", (0.41, 0.41), ("--no-plot",)),
                                                   ("rigid_hold_disc", (0.87, 0.87), ("--no-plot",))])
def test_rigid_holding_force_at_d40_is_a_known_gap(run_scene, scene, paper_N, extra):
    """Known gap (paper III.A, Fig. 1F: 2.0-4.5 N at D = 40 mm; coin 0.41 N, disc 0.87 N). At D = 40 mm the planar
    pair, closed by the servo's crank, springs back open or squeezes the object out before the pull begins: the
    pull-out force is 0 (docs/pymunk_finger.md gives the numbers: with the 10 deg tilt the pads meet these objects
    3.5-10 mm on the open side of the chord; the missing mechanism is the 3D lateral-torsional closed state)."""
    # coin and disc draw the same panels and events as d40, whose run draws the plot: they run --no-plot
    s, out = run_scene(SCENES / f"{scene}.toml", *extra)
    hold = s["hold"]
    assert hold["pull_start_s"] == 1.2 and hold["pulled_out"] is True
    assert hold["pull_out_N"] == 0.0 and hold["pull_max_N"] == 0.0
    assert hold["pull_out_N"] < 0.7 * paper_N[0]                  # far outside the paper's value (and its 30 %)
    assert s["payload"]["held"] is False
    assert (out / "plot.png").is_file() == (not extra)            # --no-plot draws none


def test_fabric_pick_lifts_the_top_sheet_only(run_scene):
    """Prediction (paper IV.A: the top sheet only, about 80 % of trials; fabrics hold 0.5-1.3 N, Fig. 3A): the
    crank-closed fingers pinch a fold of the top cotton sheet, lift it off the stack of three and hold it against
    the pull. Nothing in the fabric or the drive was fitted to these numbers (docs/parameters.md)."""
    s, out = run_scene(SCENES / "fabric_pick.toml")
    f = s["fabric"]
    assert f["sheets"] == 3 and f["sheets_lifted"] == 1 and f["top_sheet_only"] is True
    assert 0.5 <= f["pull_out_N"] <= 1.3
    assert f["pull_out_N"] == s["hold"]["pull_out_N"]
    assert s["hold"]["run_ended_at_pull_out"] is True and s["run"]["sim_time_s"] == s["hold"]["t_pull_out_s"]
    assert s["payload"] is None                                   # the fabric reports in summary.fabric only
    assert (out / "plot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
