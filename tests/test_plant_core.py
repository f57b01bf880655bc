"""The plant core's correctness on the demo scene: commands act on time, the valves' opening is the closed form,
the gap is never negative, and many steps in one kernel call are the same steps as one call each."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cosim.master import Master
from cosim.run import run_scene
from cosim.scene import load_scene
from plant_models.gripper import GripperParams, GripperPlant
from tests.plant_helpers import DEMO_COMMANDS, step_demo_schedule

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def demo():
    return load_scene(ROOT / "scenes" / "pneumatic_snap.toml")


def _run(scene, **changes):
    return run_scene(replace(scene, error_estimate=False, **changes), progress=False)


@pytest.fixture(scope="module")
def demo_run(demo):
    return _run(demo)


def test_the_snap_onset_does_not_move_with_the_communication_step(demo):
    # A command stamped t acts at t whatever the communication step (the master lands on command times), and the
    # onset is located inside the plant's steps: at 5 and 10 ms it agrees with 0.25 ms to the 0.5 ms (it
    # moved 0.5 ms at 0.5 ms and 11.6 ms at 10 ms when a command reached the plant one step early).
    fine = _run(demo, macro_step=0.00025).summary["snap"]
    for step in (0.005, 0.01):
        coarse = _run(demo, macro_step=step).summary["snap"]
        assert abs(coarse["t_start_s"] - fine["t_start_s"]) < 0.5e-3
        assert abs(coarse["t_closed_s"] - fine["t_closed_s"]) < 0.5e-3


def test_the_recorded_valve_opening_is_the_delayed_exponential(demo, demo_run):
    # The inlet command at 0.1 s: the opening is 0 through the dead time, then 1 - exp(-(t - t_cmd - dead)/tau)
    # exactly (the valve's closed form, round-off apart) until the switch-off at 0.3 s.
    valve = demo.params.inlet
    t = demo_run.time
    y = demo_run.columns["inlet_valve_opening"][1]
    t_cmd, = (tc for tc, cmds in DEMO_COMMANDS.items() if cmds.get("inlet_valve_cmd") == 1.0)
    start = t_cmd + valve.dead_time
    before = t <= start
    assert np.all(y[before] == 0.0)
    during = (t > start) & (t <= 0.3)
    expected = 1.0 - np.exp(-(t[during] - start) / valve.time_constant)
    np.testing.assert_allclose(y[during], expected, rtol=0, atol=1e-12)


def test_a_de_energised_valve_seats_and_the_hold_costs_exactly_nothing(demo, demo_run):
    # After the exhaust's switch-off at 0.4 s and its dead time plus closing time, every opening is exactly 0, and
    # neither air nor coil energy moves by a single bit.
    valve = demo.params.exhaust
    t = demo_run.time
    seated = t >= 0.4 + valve.dead_time + valve.closing_time
    assert seated.sum() > 100
    for name in ("inlet_valve_opening", "exhaust_valve_opening", "valve_power"):
        assert np.all(demo_run.columns[name][1][seated] == 0.0), name
    for name in ("air_mass_used", "valve_energy"):
        values = demo_run.columns[name][1][seated]
        assert np.all(values == values[0]) and values[0] > 0.0, name
    hold = demo_run.summary["hold"]
    assert hold["energy_J"] == 0.0 and hold["air_mass_mg"] == 0.0


def test_the_gap_is_never_negative_and_penetration_is_its_own_output(demo_run):
    # The penalty contact lets the pads overlap a little: that overlap is pad_penetration (> 0 while touching),
    # and the gap, like the summary's closed gap, stays >= 0 (it read -0.089 mm before).
    gap = demo_run.columns["finger_gap"][1]
    pen = demo_run.columns["pad_penetration"][1]
    touching = demo_run.columns["pad_contact"][1].astype(bool)
    assert np.all(gap >= 0.0) and np.all(pen >= 0.0)
    assert touching.any() and np.all(pen[touching] > 0.0) and np.all(pen[~touching] == 0.0)
    assert np.all(gap[touching] == 0.0)
    assert demo_run.summary["gap"]["closed_mm"] >= 0.0


def test_many_steps_in_one_kernel_call_are_the_same_steps(monkeypatch):
    # GripperPlant.do_steps (the master's spans) against do_step + get_outputs at every point: every output, every
    # event, bit for bit, with a payload so that payload_held and the boolean columns are exercised.
    from plant_models.finger_rom import FingerParams

    params = GripperParams(finger=replace(FingerParams(), payload_mass=0.01, payload_diameter=0.004))
    one, many = GripperPlant(params), GripperPlant(params)
    names = list(one.OUTPUTS)
    h, n = 5e-4, 1200
    t = np.arange(n) * h
    at = {round(tc / h): cmds for tc, cmds in DEMO_COMMANDS.items()}
    rows_one, tables = [], []
    for k in range(n):
        for name, value in at.get(k, {}).items():
            one.set_input(name, value)
        one.do_step(t[k], h)
        rows_one.append(one.get_outputs(names))
    marks = sorted(at)
    for lo, hi in zip([0] + marks, marks + [n]):
        for name, value in at.get(lo, {}).items():
            many.set_input(name, value)
        tables.append(many.do_steps(t[lo:hi], np.full(hi - lo, h), names))
    table = np.concatenate(tables)
    assert table.dtype == np.float64 and table.shape == (n, len(names))
    assert table.tolist() == [[float(v) for v in row] for row in rows_one]       # a boolean as 0.0 / 1.0
    assert many.events == one.events and len(one.events) >= 3
    held = [r[names.index("payload_held")] for r in rows_one]
    assert any(held) and not all(held) and all(isinstance(v, bool) for v in held)
    assert np.array_equal(many.x, one.x) and many.statistics() == one.statistics()


def test_the_scene_in_spans_records_what_point_by_point_stepping_records(demo, monkeypatch):
    # The master's span path (one do_steps call per stretch between command times) against the point-by-point
    # path on the same scene: the same record, bit for bit.
    spans = _run(demo, duration=0.35)
    monkeypatch.setattr(Master, "_batch_plan", lambda self, sources: None)
    points = _run(demo, duration=0.35)
    assert np.array_equal(spans.time, points.time)
    for name, (_, values) in points.columns.items():
        assert np.array_equal(spans.columns[name][1], values), name
    assert spans.summary["snap"] == points.summary["snap"]


def _stepped(h, rtol=1e-6, free=True, duration=0.6):
    """The demo's commands on a GripperPlant stepped at communication step h (s): (end times, rows of chamber
    pressure, gap and onset, kernel steps so far after each), and the plant. ``free=False``: every step ends at a
    communication point, as before free steps."""
    from plant_models import dirk
    from plant_models.gripper import Numerics

    plant = GripperPlant(GripperParams(), Numerics(rtol=rtol))
    if not free:
        plant._ctl[dirk.K_DENSE] = 0.0
    rows, steps = [], []

    def record(plant):
        rows.append(plant.get_outputs(["chamber_pressure", "finger_gap", "left_open_time"]))
        steps.append(plant.statistics()["steps"])
    step_demo_schedule(plant, duration, h, record)
    return (np.arange(1, len(rows) + 1) * h, np.array(rows), np.array(steps)), plant


def test_a_hold_steps_past_the_communication_points_at_no_cost_in_accuracy():
    # The integrator's steps go their own way across the communication points (dense output): in the hold after
    # 0.45 s, 300 points of 0.5 ms take a tenth as many steps (h_max 5 ms). Against a tight reference (rtol 1e-10,
    # steps ending at every point) the free steps' pressure and gap errors stay within the error estimator's
    # factor of 3 of those of steps that end at every point, at the same rtol; the three command times restart the
    # integration from the state at the clock.
    (t, free, steps), _ = _stepped(5e-4)
    (_, ended, steps_ended), _ = _stepped(5e-4, free=False)
    (_, ref, _), _ = _stepped(5e-4, rtol=1e-10, free=False)
    hold = t > 0.45
    assert steps[hold][-1] - steps[hold][0] <= hold.sum() / 5
    assert steps_ended[hold][-1] - steps_ended[hold][0] == hold.sum() - 1
    for i in (0, 1):                                   # chamber pressure, gap
        assert np.abs(free[:, i] - ref[:, i]).max() <= 3.0 * np.abs(ended[:, i] - ref[:, i]).max()


def test_the_onset_shows_from_the_first_point_after_it_and_does_not_move_with_the_grid():
    # At a 5 ms communication step the onset output stays -1 at every point before the onset and reads it at every
    # point after. The steps do not depend on the communication grid (only the command times restart them), so the
    # onset is the one at 0.5 ms to round-off, where steps ending at each point moved it with the grid. (Here the
    # onset falls in a step that ends before the clock; the next test stops the clock inside that step.)
    (t, rows, _), plant = _stepped(5e-3)
    onset = plant.left_open_time
    assert 0.1 < onset < 0.2
    assert np.all(rows[t < onset, 2] == -1.0) and np.all(rows[t >= onset, 2] == onset)
    _, fine = _stepped(5e-4)
    assert abs(fine.left_open_time - onset) < 1e-9



LEAD = 1e-9      # s: how far before the onset the clock stops


def _opened(demo):
    """The demo's plant stepped at 0.5 ms to 0.12 s, its inlet opened at 0.1 s: before the snap's onset."""
    plant = GripperPlant(demo.params, demo.numerics)
    step_demo_schedule(plant, 0.12, 5e-4, lambda plant: None)
    return plant


def _onset(demo):
    plant = _opened(demo)
    while plant.left_open_time < 0.0:
        plant.do_step(plant.time, 5e-4)
    return plant.left_open_time


def test_an_event_located_past_the_clock_waits_for_it_and_an_input_change_drops_it(demo):
    # The onset does not depend on the communication grid (free steps), so a point 1 ns before it falls inside the
    # integrator's step that holds it (steps there are tens of us): the onset is located then, but shown only once
    # the clock passes it, by do_step and do_steps alike. statistics()["events"] counts the events recorded
    # (plant.events); "events_located" also the one waiting. An input change while it waits drops the steps past
    # the clock with their events: the dropped one stays in "events_located" only (computed, like its steps).
    onset = _onset(demo)
    plant = _opened(demo)
    plant.do_step(plant.time, onset - LEAD - plant.time)
    stats = plant.statistics()
    assert plant.output("left_open_time") == -1.0
    assert stats["events_located"] == stats["events"] + 1 and stats["events"] == len(plant.events)
    plant.do_step(plant.time, 2 * LEAD)
    assert abs(plant.output("left_open_time") - onset) < 1e-9
    assert plant.statistics()["events_located"] == plant.statistics()["events"] == len(plant.events)

    spans = _opened(demo)
    rows = spans.do_steps([spans.time, onset - LEAD], [onset - LEAD - spans.time, 2 * LEAD], ["left_open_time"])
    assert rows[0, 0] == -1.0 and abs(rows[1, 0] - onset) < 1e-9

    dropped = _opened(demo)
    dropped.do_step(dropped.time, onset - LEAD - dropped.time)
    dropped.set_input("exhaust_valve_cmd", 1.0)
    for _ in range(20):
        dropped.do_step(dropped.time, 5e-4)
    stats = dropped.statistics()
    assert stats["events"] == len(dropped.events)
    assert stats["events_located"] - stats["events"] == 1


def test_a_step_whose_segments_outgrow_the_scratch_grows_it_and_steps_the_same(demo):
    # A plant step that finds its segment scratch too small (FAIL_CAPACITY: nothing changed) grows it and is taken
    # again, point by point and in spans alike: the same states as with room to spare.
    from plant_models import stepper

    def stepped(rows, spans):
        plant = GripperPlant(demo.params, demo.numerics)
        plant._scratch = stepper.scratch(rows)
        if spans:
            for t0, t1, cmd in ((0.0, 0.1, None), (0.1, 0.2, ("inlet_valve_cmd", 1.0))):
                if cmd:
                    plant.set_input(*cmd)
                n = round((t1 - t0) / 5e-4)
                plant.do_steps([t0 + k * 5e-4 for k in range(n)], [5e-4] * n, ["chamber_pressure"])
        else:
            step_demo_schedule(plant, 0.2, 5e-4, lambda plant: None)
        return plant

    for spans in (False, True):
        roomy, tight = stepped(256, spans), stepped(1, spans)
        assert tight._scratch[0].shape[0] > 1                       # it grew
        assert np.array_equal(tight.x, roomy.x) and tight.events == roomy.events
