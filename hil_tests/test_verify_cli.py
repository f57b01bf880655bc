"""`hcm verify` and `hcm tune --verify` as a user runs them, and the 2 Hz scene's summary.cycles via `hcm run`."""

import json
import xml.etree.ElementTree as ET

import pytest

from hil_tests.conftest import ROOT, hcm

PNG = b"\x89PNG\r\n\x1a\n"


def test_verify_writes_the_report_junit_and_a_plot_per_case(tmp_path):
    out = tmp_path / "v"
    r = hcm("verify", "--only", "snap.*", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "[1/2] snap.trigger ... PASS" in r.stderr and "[2/2] snap.below_threshold ... PASS" in r.stderr
    report = (out / "report.md").read_text()
    assert "2/2 cases passed" in report and "| `snap.trigger`" in report and "hcm verify --only" in report
    suite = ET.parse(out / "junit.xml").getroot()
    assert suite.get("tests") == "2" and suite.get("failures") == "0"
    assert [c.get("name") for c in suite.iter("testcase")] == ["trigger", "below_threshold"]
    for name in ("snap.trigger", "snap.below_threshold"):
        assert (out / name / "plot.png").read_bytes()[:8] == PNG
        assert "[bench]" in (out / name / "scene.toml").read_text()
        assert json.loads((out / name / "figures.json").read_text())["passed"] is True
    again = hcm("verify", "--only", "snap.trigger", "--out", str(out))      # an earlier result: replaced
    assert again.returncode == 0, again.stderr
    assert not (out / "snap.below_threshold").exists()


def test_a_scene_written_by_the_campaign_replays_with_hcm_run(tmp_path):
    """The report's scene file is a scene: `hcm run` reproduces the case's snap from it."""
    out = tmp_path / "v"
    assert hcm("verify", "--only", "snap.trigger", "--out", str(out)).returncode == 0
    # --no-plot: a CAN scene's plot is drawn by test_can_scene's can_grasp_release and by this case's own report
    r = hcm("run", str(out / "snap.trigger" / "scene.toml"), "--out", str(tmp_path / "run"), "--no-plot")
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    case = json.loads((out / "snap.trigger" / "figures.json").read_text())
    onset = next(f for f in case["figures"] if f["name"] == "chamber at the onset")["value"]
    # hcm run locates the onset as a plant event, the campaign on the 1 ms record: the chamber rises < 0.1 kPa in
    # the step there (it is within 2 kPa of its 150 kPa supply)
    assert s["snap"]["triggered"] and s["snap"]["pressure_kPa"] == pytest.approx(onset, abs=0.1)


def test_verify_refuses_bad_input_with_one_line(tmp_path):
    r = hcm("verify", "--only", "no-such-case", "--out", str(tmp_path / "v"))
    assert r.returncode == 2 and r.stderr.count("error:") == 1 and "snap.trigger" in r.stderr
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    r = hcm("verify", "--only", "snap.trigger", "--out", str(mine))
    assert r.returncode == 2 and "error:" in r.stderr and (mine / "notes.txt").read_text() == "keep"


def test_a_failing_case_fails_the_campaign_and_prints_its_replay(tmp_path, monkeypatch, capsys):
    """A case whose bound the physics cannot meet (a 1 ms snap, where the model takes ~17 ms): verdict FAIL, exit
    6, the replay command printed, the report and junit say so."""
    from dataclasses import replace

    import cosim.cases as cases
    from cosim.campaign import at_most, snap_of
    from cosim.cli import main

    def too_fast(ctx, run):
        return [at_most("snap duration", snap_of(run)["duration_ms"], 1.0, "ms", "deliberately impossible")]

    impossible = replace(cases.CASES[0], name="snap.impossible", check=too_fast)
    monkeypatch.setattr(cases, "CASES", (impossible,))
    status = main(["verify", "--out", str(tmp_path / "v")])
    err = capsys.readouterr().err
    assert status == 6 and "FAIL" in err and "replay: hcm verify --only 'snap.impossible'" in err
    suite = ET.parse(tmp_path / "v" / "junit.xml").getroot()
    assert suite.get("failures") == "1" and "snap duration" in next(suite.iter("failure")).get("message")
    assert "| FAIL |" in (tmp_path / "v" / "report.md").read_text()


def test_tune_verify_writes_tune_json_and_both_plots(tmp_path):
    out = tmp_path / "t"
    r = hcm("tune", "--verify", "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    report = json.loads((out / "tune.json").read_text())
    for section in ("predicted", "cosim"):
        assert set(report[section]) >= {"overshoot_pct", "rise_time_ms", "settling_time_ms"}
    assert all(c["within"] for c in report["comparison"].values())
    assert (out / "step.png").read_bytes()[:8] == PNG and (out / "bode.png").read_bytes()[:8] == PNG
    assert hcm("tune", "--out", str(tmp_path / "x")).returncode == 2      # --out without --verify


def test_cycle_scene_summary_lists_every_cycle(tmp_path):
    """scenes/can_cycle_2hz.toml cut to 3 cycles: summary.json's cycles, one entry each, all reopened."""
    text = (ROOT / "scenes" / "can_cycle_2hz.toml").read_text()
    lines = [("duration_s = 1.6" if line.startswith("duration_s") else
              "grasp_at_s = [0.1, 0.6, 1.1]" if line.startswith("grasp_at_s") else
              "release_at_s = [0.35, 0.85, 1.35]" if line.startswith("release_at_s") else line)
             for line in text.splitlines()]
    scene = tmp_path / "three.toml"
    scene.write_text("\n".join(lines) + "\n")
    r = hcm("run", str(scene), "--out", str(tmp_path / "o"), "--no-progress")
    assert r.returncode == 0, r.stderr
    cycles = json.loads((tmp_path / "o" / "summary.json").read_text())["cycles"]
    assert [c["t_grasp_s"] for c in cycles] == [0.1, 0.6, 1.1]
    assert (tmp_path / "o" / "plot.png").read_bytes()[:8] == PNG
    assert all(c["reopened"] and c["hold_energy_J"] == 0.0 and c["grasp_ms"] > 0 for c in cycles)
    assert set(cycles[0]) >= {"t_grasp_s", "grasp_ms", "snap_ms", "t_release_s", "release_ms", "open_mm",
                              "closed_mm", "hold_energy_J"}
