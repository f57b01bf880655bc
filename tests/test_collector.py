"""The `hcm` process's garbage collector (cosim/collector.py): off while it starts, on for the run with start-up's
objects frozen, off in the plot worker; untouched for a caller that imports the bench."""

import gc
import json
import subprocess
import sys
from pathlib import Path

import pytest

from cosim import cli

ROOT = Path(__file__).resolve().parents[1]
SNAP = ROOT / "scenes" / "pneumatic_snap.toml"

# As the program (cli.main() reads sys.argv): what the collector was as the master's run began, and in the plot
# worker as it imported the plotting code.
PROGRAM = """
import gc, json, sys
from cosim import cli, master, plot_worker
scene, child, out = sys.argv[1:4]
seen = {"before": {"enabled": gc.isenabled(), "frozen": gc.get_freeze_count()}}
run = master.Master.run
def probed(self, *a, **k):
    seen["run"] = {"enabled": gc.isenabled(), "frozen": gc.get_freeze_count()}
    return run(self, *a, **k)
master.Master.run = probed
import_plot = plot_worker._import_plot
def child_import():
    with open(child, "w") as f:
        json.dump({"enabled": gc.isenabled()}, f)
    return import_plot()
plot_worker._import_plot = child_import
sys.argv = ["hcm", "run", scene, "--out", out]
status = cli.main()
seen["status"] = status
print(json.dumps(seen))
"""


def test_the_program_runs_with_the_collector_on_and_start_up_frozen_and_the_plot_worker_without_it(tmp_path):
    child, out = tmp_path / "child.json", tmp_path / "out"
    done = subprocess.run([sys.executable, "-c", PROGRAM, str(SNAP), str(child), str(out)], capture_output=True,
                          text=True, timeout=300, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout.splitlines()[-1])
    assert seen["status"] == 0 and (out / "plot.png").is_file() and (out / "summary.json").is_file()
    assert seen["before"] == {"enabled": True, "frozen": 0}
    # the run collects its own cycles (an hour-long run must), and no collection traverses start-up's objects:
    # the modules, the scene and the plant, tens of thousands of them
    assert seen["run"]["enabled"] and seen["run"]["frozen"] > 20_000
    assert json.loads(child.read_text()) == {"enabled": False}


SET_UP = """
import gc, json, sys
from cosim import collector

class Node:
    def __init__(self):
        self.me = self                                  # a reference cycle: only the collector frees it

collector.program_starts()
seen = {"off": not gc.isenabled()}
collector.verb_starts(sys.argv[1])
seen["verb"] = gc.isenabled()
keep = [Node() for _ in range(100)]
frozen = gc.get_freeze_count()
collector.simulation_starts()
seen["simulation"], seen["frozen_first"] = gc.isenabled(), gc.get_freeze_count() - frozen
garbage = [Node() for _ in range(100)]
del garbage
frozen = gc.get_freeze_count()
collector.simulation_starts()                           # a sweep's second run: nothing more is frozen
seen["frozen_second"] = gc.get_freeze_count() - frozen
seen["collected"] = gc.collect()
print(json.dumps(seen))
"""


@pytest.mark.parametrize("verb, on_in_set_up", [("run", False), ("bench", True), ("rig", True)])
def test_the_collector_is_back_for_the_verb_or_its_first_simulation_which_freezes_its_set_up_once(verb,
                                                                                                on_in_set_up):
    done = subprocess.run([sys.executable, "-c", SET_UP, verb], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout)
    assert seen["off"] and seen["verb"] is on_in_set_up and seen["simulation"]
    assert seen["frozen_first"] >= 100                  # the 100 nodes kept (and their list)
    assert seen["frozen_second"] == 0 and seen["collected"] >= 100   # later garbage is the collector's, not frozen


def test_a_caller_that_imports_the_bench_keeps_its_collector_as_it_was(tmp_path):
    enabled, frozen = gc.isenabled(), gc.get_freeze_count()
    assert cli.main(["run", str(SNAP), "--out", str(tmp_path / "out"), "--no-plot"]) == 0
    # nothing more is frozen (the count can fall: a frozen object that dies leaves the permanent generation)
    assert gc.isenabled() == enabled and gc.get_freeze_count() <= frozen, (gc.isenabled(), gc.get_freeze_count(),
                                                                            enabled, frozen)
