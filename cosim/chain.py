"""The whole bench chain of a CAN scene, with the hooks a test campaign needs: bench -> CAN -> firmware -> plant.

    fmus = FmuCache(workdir)                       # GripperPlant.fmu of the current code, per finger
    run = run_chain(scene, fmus, bench=..., firmware_config=..., faults=(StuckValve(...),))
    run.signals["chamber_pressure"], run.firmware.fault_name(), run.bus["dropped"], run.bench_states

The diagram is the one a CAN scene builds (``cosim.can_scene.CanBlocks`` around the plant block, stepped by
``cosim.master.Master`` in the order bench, firmware, plant, bus); ``faults`` are ``cosim.faults`` injections that
splice blocks into it. A scene with ``plant = "fmu"`` runs its plant as the FMU from ``fmus`` (the same file for every
run that shares the cache); ``plant = "direct"`` runs it in process (the pymunk fingers with a payload: the FMU takes
no payload).
"""

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.errors import InterfaceError, NumericalError
from plant_models.errors import PlantNumericalError

RECORDED = ("chamber_pressure", "release_chamber_pressure", "finger_gap", "finger_deflection", "finger_closed",
            "pad_contact", "squeeze_force", "air_mass_used", "valve_energy", "valve_power", "payload_held",
            "payload_slip", "payload_height", "inlet_valve_opening", "exhaust_valve_opening",
            "release_inlet_valve_opening", "release_exhaust_valve_opening")
"""Plant outputs recorded when the plant has them (SI, as the plant names them)."""


class ChainBench:
    """The bench of a chain run: ``controller.bench.BenchScript`` sending ``schedule`` ((t, request), ...) with
    ``params`` (``controller.bench.BenchParams``); ``changes`` ((t, {field: value}), ...) replace parameters from t
    on (a new ClosingTarget for a setpoint step). A send the bus refuses (bus-off) is retried at the next step, as a
    bench on a real controller does; from ``silent_from`` (s) the bench sends nothing at all."""

    INPUTS = OUTPUTS = ()

    def __init__(self, network, channel, schedule, params=None, changes=()):
        import can

        from controller.bench import BenchController, BenchParams, BenchScript

        self.bus = can.Bus(interface="hcmsim", channel=channel, network=network, ignore_config=True)
        controller = BenchController(self.bus, params=params or BenchParams())     # the bus's own clock
        self.script = BenchScript(controller, list(schedule))
        self.changes = sorted(changes, key=lambda item: item[0])
        self.silent_from = None
        self.send_failures = 0
        self.faults = []                # (t, FaultCode name) at each change the telemetry showed

    def set_input(self, name, value):
        raise KeyError(name)

    def output(self, name):
        raise KeyError(name)

    def do_step(self, t, h):
        controller = self.script.controller
        if self.silent_from is not None and t >= self.silent_from - 1e-12:
            # listen only (a transmit path that died): telemetry is still read, nothing is sent. BenchController
            # has no public listen-only call; its frame handler is what service() calls after the heartbeat.
            while (msg := self.bus.recv(timeout=0)) is not None:
                controller._handle(msg)
            self._note_fault(t)
            return
        while self.changes and self.changes[0][0] <= t + 1e-12:
            controller.params = controller.params.replace(**self.changes.pop(0)[1])
        try:
            self.script.do_step(t, h)
        except InterfaceError:          # the controller could not send (bus-off): try again next step
            self.send_failures += 1
        self._note_fault(t)

    def _note_fault(self, t):
        fault = self.script.controller.snapshot().fault
        if not self.faults or self.faults[-1][1] != fault:
            self.faults.append((t, fault))


class FmuCache:
    """GripperPlant.fmu per finger model: the bench's cached build of the current code (``cosim.fmu.cached_fmu``),
    or, where that cache cannot be written, one built on first use into ``workdir`` (a temporary folder by
    default)."""

    def __init__(self, workdir=None):
        self._tmp = None if workdir is not None else tempfile.TemporaryDirectory(prefix="hcm-campaign-fmu-")
        self.workdir = Path(workdir if workdir is not None else self._tmp.name)
        self.paths = {}

    def path(self, finger):
        if finger not in self.paths:
            from cosim.plant_fmu import build_fmu, cached_fmu
            self.paths[finger] = cached_fmu(finger) or build_fmu(self.workdir / finger, finger=finger)
        return self.paths[finger]

    def cleanup(self):
        if self._tmp is not None:
            self._tmp.cleanup()


@dataclass
class ChainRun:
    """What one run of the chain recorded (SI) and how its parts ended."""

    time: np.ndarray
    signals: dict                  # name -> array: plant outputs, "<valve>_cmd" (firmware), "firmware_state"
    scene: object
    firmware: object               # firmware_py.app.Firmware at the end
    bench: object                  # the bench block object (its .script.states: [(t, state)] as telemetry showed)
    bus: dict                      # cosim.simbus network statistics
    hal: dict                      # SimHal counters
    faults: tuple = ()
    extra: dict = field(default_factory=dict)

    @property
    def bench_states(self):
        return list(self.bench.script.states)

    def entered(self, state, after=0.0):
        """First time (s) the bench saw the firmware enter ``state`` at or after ``after``; None if never."""
        return next((t for t, s in self.bench_states if s == state and t >= after - 1e-12), None)

    def window(self, t0, t1):
        """Index mask of the recorded points with t0 <= t <= t1."""
        return (self.time >= t0 - 1e-12) & (self.time <= t1 + 1e-12)


def plant_block(scene, fmus):
    """The scene's plant as a master block: its FMU from ``fmus``, or in process."""
    if scene.plant == "fmu":
        from cosim.plant_fmu import plant_fmu_block
        return plant_fmu_block(fmus.path(scene.finger), params=scene.params, numerics=scene.numerics,
                               chain=scene.chain if scene.finger == "pymunk" else None,
                               payload=scene.payload, table=scene.table, lift=scene.lift)
    from cosim.run import build_plant_block
    return build_plant_block(scene, scene.numerics, None)


def run_chain(scene, fmus, bench=None, firmware_config=None, faults=(), log_path=None):
    """Run a CAN scene's chain to ``scene.duration`` (or to its pull-out, ``[pull] end_at_pull_out``); raises
    NumericalError if the plant's integration fails."""
    from cosim.can_scene import FIRMWARE_STATE, CanBlocks
    from cosim.master import Diagram, Master, MasterSettings
    from cosim.run import pull_out_ends
    from cosim.simhal import VALVE_INPUTS

    diagram = Diagram()
    plant = diagram.add(plant_block(scene, fmus))
    blocks = CanBlocks(scene.can, diagram, log_path, bench=bench, firmware_config=firmware_config)
    order = list(CanBlocks.ORDER)
    for fault in faults:
        fault.install(diagram, blocks, order)
    recorded = [n for n in RECORDED if n in plant.outputs]
    record = [f"plant.{n}" for n in recorded] + [f"firmware.{n}" for n in VALVE_INPUTS]
    record += ["firmware.firmware_state"]
    settings = MasterSettings(step=scene.macro_step, stop_time=scene.duration, record=record,
                              gauss_seidel_order=tuple(order))
    try:
        result = Master(diagram, settings).run(until=pull_out_ends(scene, plant))
    except PlantNumericalError as exc:
        raise NumericalError(f"{scene.path}: {exc}") from exc
    finally:
        blocks.close()
        for node in getattr(blocks, "extra_nodes", ()):
            node.bus.shutdown()
    signals = {n: np.asarray(result[f"plant.{n}"], dtype=float) for n in recorded}
    signals.update({n: np.asarray(result[f"firmware.{n}"], dtype=float) for n in VALVE_INPUTS})
    signals["firmware_state"] = np.asarray(result["firmware.firmware_state"], dtype=float)
    signals["state_names"] = np.array([FIRMWARE_STATE[int(round(v))] for v in signals["firmware_state"]])
    return ChainRun(np.asarray(result.time), signals, scene, blocks.firmware.firmware, blocks.bench,
                    blocks.network.statistics(), dict(blocks.firmware.hal.counts), tuple(faults))
