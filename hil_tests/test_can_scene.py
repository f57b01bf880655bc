"""can_grasp_release end to end: bench -> CAN -> firmware -> valves -> plant FMU, and back as telemetry."""

import can

from hil_tests.conftest import ROOT

SCENE = ROOT / "scenes" / "can_grasp_release.toml"


def test_bench_grasps_holds_without_energy_and_releases(run_scene):
    s, out = run_scene(SCENE)
    states = [state for _, state in s["can"]["bench_states"]]
    assert states[states.index("OPEN"):] == ["OPEN", "INFLATING", "SNAPPED", "HOLDING", "RELEASING", "OPEN"]
    times = dict((state, t) for t, state in reversed(s["can"]["bench_states"]))
    assert 0.1 < times["INFLATING"] < 0.12            # the GRASP at 0.1 s, after frame and loop latency
    assert s["snap"]["triggered"] and s["snap"]["t_start_s"] > 0.1
    hold = s["hold"]
    assert hold["closed_throughout"] and hold["duration_s"] > 2.0
    assert hold["energy_J"] == 0.0
    # the valves' lag leaves them ~e^-100 open long after closing: the vented chamber's residual flow is round-off
    assert abs(hold["air_mass_mg"]) < 1e-9 * s["energy"]["air_mass_used_mg"]
    assert s["gap"]["closed_mm"] is None              # released: open at the end
    assert s["can"]["firmware_state"] == "OPEN" and s["can"]["firmware_fault"] == "NONE"
    assert (out / "plot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_can_log_reads_back_frame_for_frame_and_matches_the_statistics(run_scene):
    s, out = run_scene(SCENE)
    bus = s["can"]["bus"]
    frames = list(can.ASCReader(str(out / "can.asc")))
    assert len(frames) == bus["frames"] > 0
    ids = {f.arbitration_id for f in frames}
    assert {0x100, 0x110, 0x200} <= ids               # command, heartbeat, telemetry (firmware_py/hcm_gripper.dbc)
    # bus load: wire time over elapsed, each 8-byte frame at most ~270 us at 500 kbit/s
    assert 0.0 < bus["bus_load"] < len(frames) * 270e-6 / bus["elapsed_s"]
    assert all(b.timestamp >= a.timestamp for a, b in zip(frames, frames[1:]))


def test_same_seed_gives_a_byte_identical_can_log(run_scene):
    _, first = run_scene(SCENE)
    _, second = run_scene(SCENE, "--no-plot")          # a second run (its plot is the first's), the same log
    assert (first / "can.asc").read_bytes() == (second / "can.asc").read_bytes()


def test_the_rig_and_the_can_scene_are_one_wiring_bit_for_bit():
    """The simulated rig (cosim.rig, behind `hcm bench --interface hcmsim`) and a CAN scene's diagram are the same
    blocks stepped by the same master: the same bench schedule on both gives the same plant, firmware and bus
    trajectory to the last bit. The scene's bench is a block stepped first in each step; on the rig a bench on the
    rig's bus does the same from outside, before each step."""
    import numpy as np

    from controller.bench import BenchController, BenchScript
    from cosim.blocks import PythonBlock
    from cosim.can_scene import CanBlocks, CanScene
    from cosim.master import Diagram, Master, MasterSettings
    from cosim.rig import PLANT_STEP, SimulatedRig
    from plant_models.gripper import GripperPlant, Numerics

    schedule, stop = ((0.05, "GRASP"), (0.3, "RELEASE")), 0.5
    record = ("plant.chamber_pressure", "plant.finger_gap", "plant.valve_energy", "firmware.inlet_valve_cmd",
              "firmware.firmware_state")
    diagram = Diagram()
    diagram.add(PythonBlock("plant", GripperPlant(numerics=Numerics(step=PLANT_STEP))))
    scene = CanBlocks(CanScene(schedule=schedule), diagram)
    try:
        settings = MasterSettings(step=scene.period, stop_time=stop, record=record,
                                  gauss_seidel_order=CanBlocks.ORDER)
        in_scene = Master(diagram, settings).run()
        scene_bus = scene.network.statistics()
    finally:
        scene.close()

    rig = SimulatedRig(record=record)
    bus = can.Bus(interface="hcmsim", channel="rig0", network=rig.network)
    try:
        script = BenchScript(BenchController(bus), schedule)
        while rig.time < stop - 1e-12:
            script.do_step(rig.time, rig.dt)
            rig.step()
        on_rig = rig.recorded()
        rig_bus = rig.network.statistics()
    finally:
        bus.shutdown()
        rig.close()
    states = [s for _, s in script.states]
    assert states[states.index("OPEN"):] == ["OPEN", "INFLATING", "SNAPPED", "HOLDING", "RELEASING", "OPEN"]
    np.testing.assert_array_equal(on_rig.time, in_scene.time)
    for name in record:
        np.testing.assert_array_equal(on_rig[name], in_scene[name])
    assert rig_bus == scene_bus
