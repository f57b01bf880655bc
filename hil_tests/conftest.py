"""System tests run scenes the way a user does: `hcm run SCENE --out DIR` in a subprocess."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def hcm(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="session")
def run_scene(tmp_path_factory):
    """Run a scene file (once per session and path) and return (summary dict, output directory)."""
    cache = {}

    def run(path, *extra):
        key = (str(path), extra)
        if key not in cache:
            out = tmp_path_factory.mktemp("run")
            r = hcm("run", str(path), "--out", str(out / "o"), *extra)
            assert r.returncode == 0, r.stderr
            cache[key] = (json.loads((out / "o" / "summary.json").read_text()), out / "o")
        return cache[key]

    return run
