"""pneumatic_snap end to end: the summary against the model's own snap pressure; below threshold no snap."""

import csv
import math

import pytest

from hil_tests.conftest import ROOT

SCENES = ROOT / "scenes"


def test_demo_scene_snaps_and_holds_without_energy(run_scene):
    s, out = run_scene(SCENES / "pneumatic_snap.toml")
    snap, model = s["snap"], s["model"]
    assert snap["triggered"] is True
    # it cannot leave the open well before the chamber exceeds the static fold pressure, nor above the supply
    assert model["snap_pressure_kPa"] <= snap["pressure_kPa"] <= model["supply_pressure_kPa"] * (1 + 1e-6)
    # the inlet opens at 0.1 s; the valve's 1 ms dead time precedes any motion, and the finger leaves its well
    # only after the chamber has passed the static snap pressure
    assert 0.101 < snap["t_snap_pressure_s"] < snap["t_start_s"]
    assert 1.0 < snap["duration_ms"] < 100.0           # "snaps in tens of milliseconds"
    gap = s["gap"]
    assert gap["open_mm"] == pytest.approx(gap["model_open_mm"], rel=1e-9)
    assert abs(gap["closed_mm"] - gap["model_closed_mm"]) < gap["band_mm"]
    hold = s["hold"]
    assert hold["closed_throughout"] is True and hold["duration_s"] > 0.1
    assert hold["energy_J"] == 0.0 and hold["air_mass_mg"] == 0.0   # bistable: no energy while holding
    assert s["energy"]["valve_energy_J"] > 0.0                        # but the mode change did cost energy
    assert s["payload"] is None
    run = s["run"]
    assert run["sim_time_s"] == pytest.approx(0.6) and run["real_time_factor"] > 0


def test_demo_outputs_are_complete_and_finite(run_scene):
    s, out = run_scene(SCENES / "pneumatic_snap.toml")
    with open(out / "timeseries.csv", newline="") as f:
        rows = list(csv.reader(f))
    header = rows[0]
    assert header[0] == "time_s" and "chamber_pressure_Pa" in header and "finger_gap_m" in header
    assert len(rows) - 1 == round(0.6 / 0.5e-3) + 1
    assert all(math.isfinite(float(v)) for row in rows[1:] for v in row)
    assert (out / "plot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_below_threshold_does_not_snap(run_scene):
    s, out = run_scene(SCENES / "pneumatic_below_threshold.toml")
    assert s["snap"] == {"triggered": False, "t_start_s": None, "duration_ms": None, "pressure_kPa": None,
                         "t_snap_pressure_s": None}
    assert s["model"]["supply_pressure_kPa"] < s["model"]["snap_pressure_kPa"]
    assert s["hold"] is None
    assert (out / "plot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"     # the plot of a run that does not snap


@pytest.mark.parametrize("factor, snaps", [(0.92, False), (1.08, True)])
def test_supply_brackets_the_models_snap_pressure(run_scene, tmp_path_factory, factor, snaps):
    """A supply 8 % below the model's static snap pressure holds the finger open, 8 % above snaps it: the dynamic
    threshold lies where the static analysis puts it (the chamber fills in ~10 ms, slowly for the ribbon)."""
    demo, _ = run_scene(SCENES / "pneumatic_snap.toml")
    p_snap = demo["model"]["snap_pressure_kPa"]
    text = (SCENES / "pneumatic_snap.toml").read_text()
    text = text.replace("pressure_kPa = 150.0", f"pressure_kPa = {factor * p_snap:.3f}")
    text = text.replace("duration_s = 0.6", "duration_s = 0.42")
    scene = tmp_path_factory.mktemp("scene") / f"bracket_{factor}.toml"
    scene.write_text(text)
    s, _ = run_scene(scene, "--no-plot")     # the plots of a run that snaps and one that does not: the two above
    assert s["snap"]["triggered"] is snaps
