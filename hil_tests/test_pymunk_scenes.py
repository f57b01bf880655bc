"""The pymunk scenes end to end: the motor finger's snap time against the paper, the 44 g tape roll, capacity."""

import json

import pytest

from hil_tests.conftest import ROOT, hcm

SCENES = ROOT / "scenes"


def test_motor_finger_snaps_within_the_papers_measured_time(run_scene):
    """Paper Fig. 3C: 45.8 +- 6.7 ms (t = 0.762 mm, D = 20 mm, 10 deg tilt), under the scene's stated push."""
    s, _ = run_scene(SCENES / "motor_snap.toml")
    assert s["snap"]["triggered"] is True
    assert 45.8 - 6.7 <= s["snap"]["duration_ms"] <= 45.8 + 6.7
    assert s["model"]["mirrored"] is True and s["model"]["fingers_simulated"] == 1   # symmetric: one, mirrored
    est = s["numerics"]["error_estimate"]
    assert est["triggered_agrees"] and est["snap_duration_ms"] < 1.0     # the number is resolved, not noise


def test_pneumatic_gripper_picks_and_holds_the_44_g_tape_roll(run_scene):
    s, _ = run_scene(SCENES / "pneumatic_pick_tape.toml")
    p = s["payload"]
    assert s["model"]["mirrored"] is False and s["model"]["fingers_simulated"] == 2
    assert p["mass_g"] == 44.0 and p["held"] is True
    assert abs(p["slip_mm"]) < 1.0 and p["capacity_g"] is None
    hold = s["hold"]
    assert hold["duration_s"] >= 2.0 and hold["closed_throughout"]
    assert hold["energy_J"] == 0.0 and hold["air_mass_mg"] == 0.0


def _short_tape_scene(tmp_path, mass_g=None):
    text = (SCENES / "pneumatic_pick_tape.toml").read_text().replace("duration_s = 2.9", "duration_s = 1.2")
    if mass_g is not None:
        text = text.replace("mass_g = 44.0", f"mass_g = {mass_g}")
    path = tmp_path / f"tape_{mass_g}.toml"
    path.write_text(text)
    return path


def test_a_payload_well_above_capacity_slips(run_scene, tmp_path):
    s, _ = run_scene(_short_tape_scene(tmp_path, mass_g=3000.0))
    assert s["payload"]["held"] is False and abs(s["payload"]["slip_mm"]) > 1.0


def test_capacity_brackets_held_and_not_held(tmp_path):
    scene = _short_tape_scene(tmp_path)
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
