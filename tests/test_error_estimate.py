"""The error estimate every run reports, against the true error (a tight reference run) on pneumatic_snap."""

from dataclasses import replace
from pathlib import Path

import pytest

from cosim import accuracy
from cosim.run import run_scene
from cosim.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def demo():
    return load_scene(ROOT / "scenes" / "pneumatic_snap.toml")


@pytest.fixture(scope="module")
def reference(demo):
    """The scene at the accuracy study's reference tolerance, and its own error bound (the check one notch looser)."""
    tight, check = accuracy.reference_scenes(demo)
    tight = replace(tight, macro_step=demo.macro_step)
    check = replace(check, macro_step=demo.macro_step)
    ref, chk = (run_scene(s, progress=False) for s in (tight, check))
    return ref, accuracy.errors(chk, ref)


def _coarser(demo, what):
    if what == "default":
        return demo
    if what.startswith("rtol x"):
        return replace(demo, numerics=replace(demo.numerics, rtol=int(what[6:]) * demo.numerics.rtol))
    return replace(demo, macro_step=10 * demo.macro_step)           # "macro step x10": 5 ms


@pytest.mark.parametrize("what", ["default", "rtol x10", "rtol x100", "rtol x1000", "macro step x10"])
def test_the_estimate_is_within_a_factor_three_of_the_true_error(demo, reference, what):
    # The bound: never less than a third of the true error, nor more than three times it, for every quantity
    # the summary estimates (onset, contact, pressure, gap), at the default and at a 10x coarser setting. The true
    # error is the run against the reference; the reference's own error (the check) is far below it, so the
    # comparison measures the run's. At rtol 1e-4 and 1e-3 (x100, x1000) free steps share errors with a twin that
    # is only tightened in tolerance: it read the onset's and contact time's errors 0.20 and 0.13 of their size
    # until its largest step and Newton stopping fraction were tightened too (cosim/error_estimate.py).
    ref, floor = reference
    run = run_scene(_coarser(demo, what), progress=False)
    true = accuracy.errors(run, ref)
    est = run.summary["numerics"]["error_estimate"]
    checked = 0
    for m in accuracy.METRICS:
        if not m.estimate or m.key not in true:
            continue
        assert floor[m.key] < 0.05 * true[m.key], f"{m.key}: the reference is not tight enough to judge"
        ratio = est[m.estimate] / true[m.key]
        assert 1 / 3 <= ratio <= 3, f"{what}: {m.key} estimated {est[m.estimate]:.3g}, true {true[m.key]:.3g}"
        checked += 1
    assert checked == 4



@pytest.mark.parametrize("step, stop", [(5e-4, 0.6), (1e-3, 3.6), (2.5e-4, 2.9), (3e-3, 1.0), (7e-4, 1.3), (5e-4, 3600)])
def test_the_twins_grid_is_the_masters_exact_times_rounded_once(step, stop):
    from cosim.blocks import exact
    from cosim.error_estimate import macro_grid

    a, b = exact(step), exact(stop)
    grid = macro_grid(a, b)
    n = int(b / a)
    assert len(grid) == n + 1
    for k in {0, 1, 2, 3, n // 3, n // 2, n - 1, n}:               # all of them in the short cases below
        assert grid[k] == float(a * k)
    if n < 20000:
        assert grid.tolist() == [float(a * k) for k in range(n + 1)]


def test_the_twin_started_beside_the_run_is_the_one_used(demo, monkeypatch):
    # schedule_twin starts the replay before the run, on the grid the master will step; it is used only when its
    # communication points are the run's, bit for bit. If the two grids differed by an ulp the twin would be run a
    # second time after the run, serially, and the estimate would cost the run a whole replay.
    from cosim import error_estimate as ee

    runs = []                                   # every replay is prepared once, started beside the run or not
    prepare = ee.ReplayTwin.prepare
    monkeypatch.setattr(ee.ReplayTwin, "prepare", lambda self: runs.append(self) or prepare(self))
    result = run_scene(demo, progress=False)
    assert len(runs) == 1
    assert runs[0].times.tolist() == result.time.tolist()


HCM_RUN = """
import sys
from cosim import error_estimate
from cosim.cli import main
from plant_models.errors import PlantNumericalError

def fails(*args, **kwargs):
    raise PlantNumericalError("the twin's step failed at t = 0.12 s (as a stiff case might)")

if sys.argv[3] == "failing":
    error_estimate.replay_estimate = fails
sys.exit(main(["run", sys.argv[1], "--out", sys.argv[2], "--no-progress"]))
"""


def _hcm_run(scene_path, out, how="as it is"):
    """``hcm run SCENE --out OUT --no-progress`` (with the estimate failing if ``how`` is "failing")."""
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-c", HCM_RUN, str(scene_path), str(out), how], capture_output=True,
                          text=True, cwd=str(ROOT), timeout=600)


def _estimate(summary):
    est = dict(summary["numerics"]["error_estimate"])
    del est["check_cpu_time_s"], est["check_wall_time_s"]
    return est


def test_hcm_run_makes_the_estimate_while_the_plot_is_drawn_and_writes_it(demo, tmp_path):
    # hcm run makes a reduced-order scene's estimate while the plot worker draws (run_scene(estimate_later=True)),
    # before summary.json: the same estimate as the run that makes it at once, and the whole run's times still add
    # up (the estimate counted once, as error_estimate_s)
    import json

    done = _hcm_run(demo.path, tmp_path / "out")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "out" / "plot.png").is_file()
    written = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert _estimate(written) == _estimate(run_scene(demo, progress=False).summary)
    run = written["run"]
    parts = run["startup_s"] + run["simulate_s"] + run["error_estimate_s"] + run["output_s"]
    assert min(run["error_estimate_s"], run["output_s"]) >= 0.0 and parts <= run["wall_time_s"] * (1 + 1e-9)


def test_an_estimate_that_fails_while_the_plot_is_drawn_leaves_no_results(demo, tmp_path):
    # the plot worker is drawing when the estimate fails: it is stopped, and the run's folder never appears
    done = _hcm_run(demo.path, tmp_path / "out", "failing")
    assert done.returncode == 3, done.stderr
    assert "the error estimate's twin run failed" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "out").exists() and list(tmp_path.iterdir()) == []


def test_a_pymunk_twin_stays_within_a_run_that_ended_at_its_pull_out():
    """A run that ended at its pull-out ([pull] end_at_pull_out) before the twin's window would have ended: the twin
    runs to the run's end, and right through its own pull-out (the two are compared point by point)."""
    import numpy as np

    from cosim.error_estimate import pymunk_estimate

    scene = load_scene(ROOT / "scenes" / "rigid_hold_coin.toml", overrides={"duration_s": 9.0})
    assert scene.pull.end_run
    t = np.round(np.arange(0.0, 1.2015, scene.macro_step), 12)       # ended at 1.201 s, before the 1.35 s window
    columns = {"finger_gap": ("m", np.zeros_like(t))}
    twins = []

    def simulate(twin, numerics):
        twins.append(twin)
        n = round(twin.duration / twin.macro_step) + 1
        return t[:n], {"finger_gap": ("m", np.zeros(n))}, {"snap": {}}
    pymunk_estimate(scene, t, columns, {"snap": {"t_closed_s": None}}, simulate)
    assert twins[0].duration == pytest.approx(1.201) and twins[0].pull.end_run is False
