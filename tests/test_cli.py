"""CLI behaviour a user sees: the progress bar only on a terminal, --help lists every verb."""

import os
import pty
import subprocess
import sys
from pathlib import Path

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
