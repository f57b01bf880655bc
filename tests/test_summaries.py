"""Summaries and plots say only what happened: every grasp and release, no pressures where there are no chambers,
no empty panels, legends that cover no trace."""

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cosim import analysis
from cosim.plot import figure, panels, plot_run
from cosim.run import run_scene
from cosim.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]


def gap_series():
    """A gap that closes, bounces open a little (not to the open band), settles, opens fully, closes again: 2 grasps,
    1 release, the bounce neither. Gaps in m on a 1 ms grid; open 100 mm, fold at 95 mm, open band from 95 mm."""
    t = np.arange(0.0, 1.0, 1e-3)
    gap = np.full_like(t, 0.100)
    gap[(t >= 0.1) & (t < 0.4)] = 0.002                    # closed (pads at 2 mm)
    gap[(t >= 0.2) & (t < 0.21)] = 0.040                   # a bounce: half open, back closed
    gap[(t >= 0.7)] = 0.002                                # closed again to the end
    gap[(t >= 0.095) & (t < 0.1)] = np.linspace(0.1, 0.01, 5)
    closed = gap < 0.05
    contact = gap <= 0.002
    return t, gap, closed, contact


def test_every_grasp_and_release_with_times_and_gaps_and_a_bounce_is_not_a_release():
    t, gap, closed, contact = gap_series()
    pressure = 1e3 * t        # Pa: 1 kPa per s, so pressure_kPa at a time is that time in s
    grasps, releases = analysis.grasps_and_releases(t, gap, closed, contact, gap_leave=0.095, gap_open=0.100,
                                                    band=0.005, pressure=pressure)
    assert len(grasps) == 2 and len(releases) == 1
    first, second = grasps
    assert first["t_start_s"] == pytest.approx(0.096, abs=1e-3)          # gap below the fold (interpolated)
    assert first["t_closed_s"] == pytest.approx(0.1) and first["closed_mm"] == pytest.approx(2.0)
    assert first["open_mm"] == pytest.approx(100.0) and first["pressure_kPa"] == pytest.approx(0.096, abs=1e-3)
    assert releases[0]["t_start_s"] == pytest.approx(0.4) and releases[0]["t_open_s"] == pytest.approx(0.4)
    assert releases[0]["duration_ms"] >= 0.0
    assert releases[0]["open_mm"] == pytest.approx(100.0)
    assert second["t_closed_s"] == pytest.approx(0.7) and second["duration_ms"] == pytest.approx(1.0, abs=1.0)


def test_a_release_not_finished_by_the_end_says_so():
    t, gap, closed, contact = gap_series()
    gap[t >= 0.95] = 0.06           # opening, below the open band at the end
    closed[t >= 0.95] = False
    contact[t >= 0.95] = False
    _, releases = analysis.grasps_and_releases(t, gap, closed, contact, 0.095, 0.100, 0.005)
    assert releases[-1]["t_start_s"] == pytest.approx(0.95) and releases[-1]["t_open_s"] is None
    assert releases[-1]["duration_ms"] is None


def short(name, **changes):
    return replace(load_scene(ROOT / "scenes" / f"{name}.toml"), error_estimate=False, **changes)


def test_a_motor_scene_reports_no_pressure_and_plots_no_pneumatics(tmp_path):
    result = run_scene(short("motor_snap", duration=0.1), progress=False)
    s = result.summary
    assert "pressure_kPa" not in s["snap"] and "t_snap_pressure_s" not in s["snap"]
    assert "energy" not in s and "snap_pressure_kPa" not in s["model"] and s["model"]["drive"]["stall_torque_Nm"] > 0
    assert all("pressure_kPa" not in g for g in s["grasps"])
    assert not {"chamber_pressure", "valve_energy", "inlet_valve_cmd", "payload_height"} & set(result.columns)
    assert panels(result.columns) == ["push", "gap"]
    plot_run(tmp_path / "plot.png", result)


def test_a_can_grasp_and_release_lists_both_with_their_gaps():
    scene = load_scene(ROOT / "scenes" / "can_grasp_release.toml")
    can = replace(scene.can, schedule=((0.1, "GRASP"), (0.8, "RELEASE")))
    s = run_scene(replace(scene, duration=1.2, can=can, error_estimate=False), progress=False).summary
    (grasp,), (release,) = s["grasps"], s["releases"]
    assert grasp["t_start_s"] == s["snap"]["t_start_s"] and grasp["duration_ms"] == s["snap"]["duration_ms"]
    band = s["gap"]["band_mm"]
    assert grasp["closed_mm"] == pytest.approx(s["gap"]["model_closed_mm"], abs=band)   # closed: within the band
    assert 0.8 < release["t_start_s"] < release["t_open_s"] < 1.2
    assert release["open_mm"] >= s["gap"]["model_open_mm"] - band                     # open again
    assert s["gap"]["closed_mm"] is None and s["gap"]["final_mm"] == pytest.approx(release["open_mm"], abs=band)


def test_plot_legends_and_labels_cover_no_trace():
    result = run_scene(short("pneumatic_snap", duration=0.3), progress=False)
    fig = figure(result)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = [ax.get_window_extent(renderer) for ax in fig.axes]
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    assert len(legends) == len(fig.axes)                        # every panel explains its lines, events included
    for legend in legends:
        box = legend.get_window_extent(renderer)
        assert not any(box.overlaps(axes) for axes in boxes)    # outside every panel: covers no trace
    assert all(not ax.texts for ax in fig.axes)                 # what happened is in the title, not on a trace
    assert "snap in" in fig._suptitle.get_text()
    labels = [t.get_text() for t in fig.axes[-1].get_legend().get_texts()]
    assert "grasp starts (leaves the open well)" in labels and "closed (pad contact)" in labels


class FakeRun:
    """A capacity trial without simulating: held when the mass is below ``limit`` kg."""

    def __init__(self, limit):
        self.limit = limit

    def __call__(self, scene):
        from types import SimpleNamespace
        m = scene.payload.mass
        return SimpleNamespace(summary={"payload": {"mass_g": m * 1e3, "held": m < self.limit, "slip_mm": 0.0}})


@pytest.mark.parametrize("limit, expect", [
    (0.1, "capacity 9"),                                       # between 44 g and 1000 g: a bracketed capacity
    (0.01, "none held: even the lightest mass tried (44 g) slips, so the capacity is below it"),
    (10.0, "held at the heaviest mass tried: the capacity is at least 1000 g"),
])
def test_the_capacity_search_says_what_it_found(limit, expect):
    from cosim.commands.capacity import bisect_capacity, verdict
    scene = load_scene(ROOT / "scenes" / "pneumatic_pick_tape.toml")
    capacity, trials, best = bisect_capacity(scene, 0.044, 1.0, 0.05, FakeRun(limit))
    assert verdict(capacity, 44, 1000).startswith(expect)
    held = [t["mass_g"] for t in trials if t["held"]]
    assert best.summary["payload"]["held"] == bool(held)
    if held:
        assert best.summary["payload"]["mass_g"] == max(held)


def test_a_figure_laid_out_and_drawn_ahead_then_filled_has_the_same_pixels(tmp_path):
    """What the plot worker does while a run goes (cosim.plot.RunFigure) changes nothing in plot.png."""
    from matplotlib.image import imread
    from cosim.plot import RunFigure, save

    result = run_scene(short("pneumatic_snap", duration=0.3), progress=False)
    plot_run(tmp_path / "at_once.png", result)
    laid_out = RunFigure(result.columns, (0.0, 0.3))
    laid_out.draw_ahead()
    save(laid_out.fill(result), tmp_path / "ahead.png")
    at_once, ahead = imread(tmp_path / "at_once.png"), imread(tmp_path / "ahead.png")
    assert at_once.shape == ahead.shape and (at_once == ahead).all()
    with pytest.raises(ValueError, match="recorded"):
        RunFigure(["finger_gap"], (0.0, 0.3)).fill(result)


CALLERS_PYPLOT = """
import sys
import matplotlib
matplotlib.use("svg")                           # the caller's own choice, as a notebook or a script makes it
import matplotlib.pyplot as plt
mine = plt.figure()
import numpy as np
from cosim import accuracy_report, campaign_report, sweep_report, tune_plots
t = np.linspace(0.0, 0.2, 50)
data = {"predicted": (t, 1e4 * (1 - np.exp(-t / 0.02))), "step": 1e4,
        "responses": [(t, 50e3 + 1e4 * (1 - np.exp(-t / 0.021)), 60e3)]}
report = {"operating_point_kPa": 50.0, "comparison": {
    k: {"cosim": 1.0, "predicted": 1.0} for k in ("overshoot_pct", "rise_time_ms")}}
tune_plots.step_plot(sys.argv[1], data, report)
print(matplotlib.get_backend(), plt.get_fignums() == [mine.number])
"""


def test_the_bench_plots_leave_a_callers_backend_and_pyplot_figures_alone(tmp_path):
    # the report modules draw on Agg canvases of their own (cosim.plot.new_figure): importing them and drawing must not
    # switch a caller's backend (they did, to Agg, on import) nor add to or close the caller's pyplot figures
    png = tmp_path / "step.png"
    done = subprocess.run([sys.executable, "-c", CALLERS_PYPLOT, str(png)], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["svg", "True"]
    assert png.read_bytes()[:4] == b"\x89PNG"
