"""summary.run's whole-run clock (cosim/timing.py) against a clock outside the process."""

import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

from tests import hcm_with

ROOT = Path(__file__).resolve().parents[1]
SNAP = ROOT / "scenes" / "pneumatic_snap.toml"


def _timed(cmd, out):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=str(ROOT))
    outer = time.perf_counter() - t0
    assert done.returncode == 0, done.stderr
    return outer, json.loads((out / "summary.json").read_text())["run"]


def test_the_parts_add_up_and_the_whole_fits_inside_the_outer_clock(tmp_path):
    out = tmp_path / "r"
    outer, run = _timed([sys.executable, "-m", "cosim.cli", "run", str(SNAP), "--out", str(out), "--no-plot"], out)
    parts = run["startup_s"] + run["simulate_s"] + run["error_estimate_s"] + run["output_s"]
    assert all(run[k] >= 0.0 for k in ("startup_s", "simulate_s", "error_estimate_s", "output_s"))
    assert parts <= run["wall_time_s"] * (1 + 1e-9) <= outer          # the process cannot outlast its launcher
    assert run["real_time_factor"] == run["sim_time_s"] / run["wall_time_s"]


def test_a_shell_that_execs_hcm_does_not_lend_it_its_own_start(tmp_path):
    # `bash -c '... && hcm run'` execs hcm in the shell's process: /proc's start time is the shell's, 2 s earlier.
    # hcm's own code with INTERPRETER_START_MAX_S at 1 s: the shell need not wait out the constant's 5 s
    out = tmp_path / "r"
    run_hcm = shlex.join(hcm_with.command("cosim.timing.INTERPRETER_START_MAX_S=1.0") +
                         ["run", str(SNAP), "--out", str(out), "--no-plot"])
    outer, run = _timed(["bash", "-c", f"sleep 2; exec {run_hcm}"], out)
    assert outer > 2.0 and run["wall_time_s"] < outer - 1.5 and run["startup_s"] < 1.5


LOADS = """
import sys
from plant_models import elf
from cosim.run import load_code, run_scene
from cosim.scene import load_scene

loads = []
place = elf.load
elf.load = lambda *a, **k: loads.append(1) or place(*a, **k)
import tomllib
overrides = {k: tomllib.loads(f"v = {v}")["v"] for k, v in (a.split("=", 1) for a in sys.argv[3:])}
scene = load_scene(sys.argv[1], overrides=overrides or None)
load_code(scene)
before = len(loads)
if sys.argv[2] == "run":
    run_scene(scene, progress=False)
print(before, len(loads) - before)
"""


def test_hcm_runs_start_up_loads_the_compiled_kernels_the_simulation_then_calls(tmp_path):
    # `hcm run` loads the kernels of the scene's plant and its estimate's twin in its start-up (cosim.run.load_code),
    # so simulate_s times no loading: the run and the twin load none after it (the native route; a fresh interpreter),
    # whether the plant is in process or an FMU
    def loads(scene, *overrides, run=True):
        env = {k: v for k, v in os.environ.items() if k != "HCM_KERNEL"}
        r = subprocess.run([sys.executable, "-c", LOADS, str(scene), "run" if run else "load", *overrides],
                           capture_output=True, text=True, timeout=300, cwd=str(ROOT), env=env)
        assert r.returncode == 0, r.stderr
        return [int(n) for n in r.stdout.split()]
    assert loads(SNAP) == [3, 0]        # write_outputs, plant_steps (many steps a call) and the replay: an object each
    can = ROOT / "scenes" / "can_grasp_release.toml"
    assert loads(can, 'plant="direct"') == [3, 0]    # the master steps a CAN scene one point a call: plant_step
    fmu = ROOT / "scenes" / "pneumatic_snap_fmu.toml"
    assert loads(fmu) == [3, 0]         # the FMU's slave runs this process's plant_models: plant_step, one a point
    rk4 = ('numerics.method="rk4"', "numerics.step_ms=0.01")
    assert loads(SNAP, *rk4, run=False) == [2, 0]    # rk4 steps in Python; its twin still replays with esdirk3
    assert loads(ROOT / "scenes" / "pneumatic_pick_tape.toml", run=False) == [0, 0]      # the pymunk fingers
