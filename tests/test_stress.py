"""hcm stress: a subset of the catalogue, the mends it forced (rk4 refused up front with its cost, PWM valves'
carrier kept over a whole replay), and the catalogue's own failure paths (a case past its timeout)."""

import csv
import subprocess
import sys
from dataclasses import replace

import pytest

from cosim import budget, stress
from cosim.scene import load_scene
from numerics_helpers import ROOT
from plant_models.valve import ValveActuator, ValveParams


def _hcm(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def test_hcm_stress_subset(tmp_path):
    """The stiffest chamber under rk4 is refused both ways (sub-stepped: up front with its cost; not: with the largest
    stable step), rk4 at a stable step sees the snap within a microsecond of the reference (its 0.1 ms step's
    Hermite event location), and 10 kHz valve chatter is stable with an estimate within a third to three times its measured
    error (it read 8 ms and 59 kPa for a 1 us and 2 Pa error before the PWM fix)."""
    out = tmp_path / "st"
    r = _hcm("stress", "--out", str(out), "--only", "rk4", "--only", "chatter")
    assert r.returncode == 0, r.stderr
    rows = {row["case"]: row for row in csv.DictReader(open(out / "stress.csv"))}
    sub = rows["stiff chamber, rk4 substep"]
    assert sub["status"] == "refused" and "would need up to" in sub["message"] and "steps" in sub["message"]
    assert float(sub["wall_s"]) < 60                     # refused up front, not after minutes of sub-steps
    plain = rows["stiff chamber, rk4"]
    assert plain["status"] == "refused" and float(plain["largest_stable_step_ms"]) < 0.5
    stable_rk4 = rows["rk4 at a stable step"]         # its summary said "no snap" before rk4 located events
    assert stable_rk4["status"] == "stable" and stable_rk4["snap_triggered"] == "True"
    assert float(stable_rk4["snap_onset_error_ms"]) < 1e-3
    chatter = rows["valve chatter 10 kHz"]
    assert chatter["status"] == "stable"
    for key, unit in (("pressure_max", "kPa"), ("gap_max", "mm")):
        true, est = float(chatter[f"{key}_error_{unit}"]), float(chatter[f"{key}_estimate_{unit}"])
        assert true / 3 <= est <= 3 * max(true, stress.RESOLUTION[key])
    md = (out / "stress.md").read_text()
    assert "0 unstable: the catalogue passes" in md


def test_a_case_past_its_timeout_is_unstable_and_fails_the_catalogue(tmp_path):
    # 1 ms: no case can finish in it (the child's fork and the scene's build alone take longer). A timeout near a
    # case's run time (0.2 s, once) made this test depend on the machine's speed: free steps brought the case to 0.1 s.
    out = tmp_path / "st"
    r = _hcm("stress", "--out", str(out), "--only", "supply 1 MPa", "--timeout", "0.001")
    assert r.returncode == 1
    row = next(csv.DictReader(open(out / "stress.csv")))
    assert row["status"] == "unstable" and "did not finish within 0.001 s" in row["message"]
    assert "the catalogue FAILS" in (out / "stress.md").read_text()


def test_bad_stress_options_are_one_line_errors(tmp_path):
    for args, field in ((("--only", "no such case"), "--only"), (("--timeout", "-1"), "--timeout")):
        r = _hcm("stress", "--out", str(tmp_path / "x"), *args, timeout=60)
        assert r.returncode == 2 and r.stderr.startswith(f"error: {field}") and r.stderr.count("\n") == 1
        assert not (tmp_path / "x").exists()


def test_budget_refuses_only_what_would_take_too_long():
    """The stiff chamber needs ~2e7 rk4 steps (its stable step ~3e-8 s over 0.6 s): refused, its cost named; the
    demo's chamber needs ~3e3: it runs."""
    scene = stress.load_case(next(c for c in stress.CATALOGUE if c.name == "stiff chamber, rk4 substep"))
    with pytest.raises(budget.TooCostly) as exc:
        budget.check(scene)
    assert exc.value.steps > budget.RK4_STEP_BUDGET and exc.value.seconds > 0
    demo = load_scene(ROOT / "scenes" / "pneumatic_snap.toml")
    budget.check(replace(demo, numerics=replace(demo.numerics, method="rk4", step=5e-4, on_unstable="substep")))


def test_pwm_valve_keeps_its_carrier_over_a_span_ending_off():
    """Opened at 50 % duty at 0.1 s and switched off at 0.4 s: over [0, 0.5] the armature's pieces follow every
    carrier edge in between (2 per period at 1 kHz: ~600), not one coil level for the whole 0.3 s."""
    valve = ValveActuator(ValveParams(drive="pwm", pwm_frequency=1000.0))
    valve.command(0.1, 0.5)
    valve.command(0.4, 0.0)
    pieces = valve.segments(0.0, 0.5)
    inside = [p for p in pieces if 0.101 < p[0] < 0.401]
    assert 590 <= len(inside) <= 610
