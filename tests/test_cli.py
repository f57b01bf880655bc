"""CLI behaviour a user sees: progress (a bar on a terminal, lines off it), long runs, --help, what hcm run prints."""

import json
import os
import pty
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from plant_models.jit import cache_root
from tests import hcm_with

ROOT = Path(__file__).resolve().parents[1]


def _short_scene(tmp_path):
    text = (ROOT / "scenes" / "pneumatic_below_threshold.toml").read_text()
    text = text.replace("duration_s = 0.4", "duration_s = 0.05").replace("[numerics]", "[numerics]\nerror_estimate = false")
    text = text.split("[[commands]]")[0]
    path = tmp_path / "short.toml"
    path.write_text(text)
    return path


def test_progress_bar_on_a_terminal_only(tmp_path):
    scene = _short_scene(tmp_path)
    cmd = [sys.executable, "-m", "cosim.cli", "run", str(scene), "--out", str(tmp_path / "o")]
    master, slave = pty.openpty()
    proc = subprocess.run(cmd, stdin=slave, stdout=subprocess.PIPE, stderr=slave, timeout=300)
    os.close(slave)
    seen = b""
    try:
        while chunk := os.read(master, 4096):
            seen += chunk
    except OSError:     # the pty is drained
        pass
    os.close(master)
    assert proc.returncode == 0
    assert b"sim s" in seen                     # tqdm's bar, with our unit
    piped = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert piped.returncode == 0 and piped.stderr == ""


def test_help_lists_every_verb():
    r = subprocess.run([sys.executable, "-m", "cosim.cli", "--help"], capture_output=True, text=True, timeout=60)
    for verb in ("run", "fmu", "bench"):
        assert verb in r.stdout


def _hour_scene(tmp_path):
    """pneumatic_snap stretched to an hour, the longest a scene may be (its 0.5 ms macro steps: 7,200,001 points,
    ~1.7 GB of time series). Long enough that its first pass, at a few hundred times real time, takes minutes on
    any machine (Progress gives a time estimate only for a pass beyond LONG_RUN_S)."""
    text = (ROOT / "scenes" / "pneumatic_snap.toml").read_text()
    assert "macro_step_ms = 0.5" in text
    text = text.replace("duration_s = 0.6", "duration_s = 3600")
    path = tmp_path / "hour.toml"
    path.write_text(text)
    return path


def _start_hour_run(tmp_path, *constants):
    """An hour-long run started off a terminal beside a file of the user's; ``constants``: MODULE.NAME=VALUE set
    before hcm starts (tests/hcm_with.py)."""
    (tmp_path / "notes.txt").write_bytes(b"mine")
    scene = _hour_scene(tmp_path)
    hcm = hcm_with.command(*constants) if constants else [sys.executable, "-m", "cosim.cli"]
    proc = subprocess.Popen([*hcm, "run", str(scene), "--out", "out/hour"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc


def _read_until(proc, done, timeout=240):
    """``proc``'s stderr lines read until ``done(lines)`` or ``timeout`` s."""
    seen = []
    deadline = time.monotonic() + timeout
    while not done(seen) and time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        seen.append(line.rstrip("\n"))
    return seen


def _stop_leaves_nothing(proc, stop, tmp_path):
    """``stop`` (a signal) ends the run with 130 and one line, and removes everything it wrote but the user's file."""
    proc.send_signal(stop)
    rest = proc.communicate(timeout=60)[1]
    assert proc.returncode == 130, rest
    assert rest.strip().splitlines()[-1] == "error: interrupted" and "Traceback" not in rest
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hour.toml", "notes.txt"]   # no out/, no temporary folder


def _lines_in(path, head=1 << 16):
    """Complete lines in the first ``head`` bytes of ``path``."""
    with open(path, "rb") as f:
        return f.read(head).count(b"\n")


SIZE_LINE = "run: 3600 s simulated, 7,200,001 points; timeseries.csv about "


def test_an_hour_long_run_says_its_cost_shows_progress_and_leaves_nothing_when_stopped(tmp_path):
    """Off a terminal: the size up front, the time estimate after the first seconds, a progress line every few
    seconds; then Ctrl-C removes the half-written folder: nothing is left but the user's file. The estimate after
    0.5 s and the lines every 1 s, not 2 s and 5 s: the test need not wait out the defaults with a run and its twin
    on both cores (the count of lines at the default interval: tests/test_recorder.py)."""
    proc = _start_hour_run(tmp_path, "cosim.progress.CALIBRATION_S=0.5", "cosim.progress.LINE_INTERVAL_S=1.0")
    try:
        seen = _read_until(proc, lambda seen: any(" sim s (" in line for line in seen))
        assert any(line.startswith(SIZE_LINE) for line in seen), seen
        assert any(line.startswith("run: about ") and "for 3600 s simulated" in line for line in seen), seen
        assert any(" sim s (" in line and " elapsed, about " in line for line in seen), seen
        assert list((tmp_path / "out").glob(".hour.hcm-*/timeseries.csv"))      # streaming into the temporary folder
        _stop_leaves_nothing(proc, signal.SIGINT, tmp_path)
    finally:
        proc.kill()


def test_sigterm_while_a_long_run_streams_its_results_leaves_nothing(tmp_path):
    """SIGTERM (a service manager's stop) as soon as rows of the time series are streaming into its temporary folder:
    the same clean end as Ctrl-C. (Its progress lines are the test above's: this one need not wait for them.)"""
    proc = _start_hour_run(tmp_path)
    try:
        seen = _read_until(proc, lambda seen: any(line.startswith(SIZE_LINE) for line in seen))
        assert any(line.startswith(SIZE_LINE) for line in seen), seen
        deadline = time.monotonic() + 240
        while not any(_lines_in(f) > 1 for f in (tmp_path / "out").glob(".hour.hcm-*/timeseries.csv")):
            assert time.monotonic() < deadline and proc.poll() is None, seen      # rows beyond the header
            time.sleep(0.05)
        _stop_leaves_nothing(proc, signal.SIGTERM, tmp_path)
    finally:
        proc.kill()


def bench(*argv, cwd):
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env["HCM_CACHE_DIR"] = cache_root()         # the compiled kernels' cache stays where it is
    env["HOME"] = str(cwd)                       # no ~/can.conf of the user
    return subprocess.run([sys.executable, "-m", "cosim.cli", "bench", "--interface", "hcmsim", *argv],
                          capture_output=True, text=True, timeout=120, cwd=cwd, env=env)


def test_bench_status_prints_its_snapshot_once(tmp_path):
    r = bench("--no-log", "status", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    snapshots = [line for line in r.stdout.splitlines() if line.startswith("t=")]
    assert len(snapshots) == 1 and "state=OPEN" in snapshots[0]


def test_bench_counts_the_snap_that_holding_shows(tmp_path):
    r = bench("--log-dir", "log", "grasp", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    final = [line for line in r.stdout.splitlines() if line.startswith("t=")][-1]
    assert "state=HOLDING" in final and final.endswith("snaps=1")
    session = json.loads((tmp_path / "log" / "session.json").read_text())
    assert session["final"]["snap_count"] == 1 and session["final"]["state"] == "HOLDING"
    manifest = json.loads((tmp_path / "log" / "hcm-manifest.json").read_text())
    assert manifest["verb"] == "hcm bench" and set(manifest["files"]) == {"can.asc", "telemetry.csv", "session.json"}


def test_bench_help_is_plain_text():
    r = subprocess.run([sys.executable, "-m", "cosim.cli", "bench", "--help"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0
    assert "``" not in r.stdout and ":class:" not in r.stdout and "grasp, release, cycle N F" in r.stdout


def test_a_bench_session_that_fails_keeps_its_complete_log(tmp_path):
    """A timeout (exit 5) is a result a bench engineer needs: the log is moved into place, session.json says why."""
    r = bench("--log-dir", "log", "--timeout", "0.01", "grasp", cwd=tmp_path)
    assert r.returncode == 5, r.stderr
    assert r.stderr.count("error:") == 1 and "Traceback" not in r.stderr
    session = json.loads((tmp_path / "log" / "session.json").read_text())
    assert session["error"].startswith("GRASP: state INFLATING, not HOLDING")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log"]                 # no temporary folder left


def test_hcm_run_replaces_its_own_earlier_result_and_prints_every_grasp(tmp_path):
    scene = _short_scene(tmp_path)
    for _ in range(2):
        r = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(scene), "--out", "o"], cwd=tmp_path,
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
    assert "no snap" in r.stdout
    manifest = json.loads((tmp_path / "o" / "hcm-manifest.json").read_text())
    assert set(manifest["files"]) == {"timeseries.csv", "summary.json", "plot.png"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o", "short.toml"]


def test_the_one_line_says_what_happened_without_a_grasp():
    """A snap whose pads meet a payload wider than the closed gap is not "no snap"; the payload's fate is said."""
    from cosim.commands.run import describe

    snap = {"t_start_s": 0.0598, "triggered": True, "t_closed_s": 0.09}
    payload = {"mass_g": 44.0, "held": False, "slip_mm": 20.0}
    line = describe({"grasps": [], "releases": [], "snap": snap, "payload": payload})
    assert line == ("left the open well at 0.0598 s, pads touched at 0.0900 s, never closed into the closed band; "
                    "44 g payload not held (slip 20.00 mm)")
    assert describe({"grasps": [], "releases": [], "snap": {"t_start_s": None}}) == "no snap"
    fell_back = {"t_start_s": 0.2, "triggered": False, "t_closed_s": None}
    assert describe({"grasps": [], "releases": [], "snap": fell_back}) == "left the open well at 0.2000 s, did not close"
