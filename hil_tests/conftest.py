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


def pytest_collection_modifyitems(items):
    """Everything under hil_tests/ is the `hil` suite (`pytest -m hil`)."""
    here = Path(__file__).resolve().parent
    for item in items:
        if here in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.hil)


@pytest.fixture(scope="session")
def campaign():
    """The campaign context of the session: GripperPlant.fmu of the current code (the bench's cached build), shared."""
    from cosim.campaign import Context

    ctx = Context()
    yield ctx
    ctx.close()
