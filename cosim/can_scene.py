"""The firmware, the bus and the bench as master blocks around the plant block (in process or FMU): one wiring for
a CAN scene (``hcm run``) and for the simulated rig (``cosim.rig``, behind ``hcm bench --interface hcmsim``).

:class:`RigBlocks` adds the valve-controller firmware over the simulated HAL and the simulated bus, and wires them to
the diagram's ``plant``; :class:`CanBlocks` adds a scene's bench script to that. Per communication step
``t -> t + h`` (h = the firmware's loop period), in this order: bench (a scene's only: sends what is due at t, serves
the bus) -> firmware (samples the plant's pressures at t, takes the frames that completed by t, sets its valves) ->
plant (steps to t + h with those valves) -> bus (frames queued in the step arbitrate and are delivered at their end
of frame, up to t + h).

Only a scene with a ``[can]`` table builds these, and only then are python-can, cantools and the firmware imported.
"""

from dataclasses import dataclass, field

from cosim.blocks import Portless, PythonBlock
from cosim.errors import ConfigError, InterfaceError
from cosim.simhal import ADC_OUTPUTS, VALVE_INPUTS, SimHal, SimHalParams

FIRMWARE_STATE = ("OPEN", "INFLATING", "SNAPPED", "HOLDING", "RELEASING", "FAULT")


@dataclass(frozen=True)
class CanScene:
    """What a scene's [can] and [bench] tables ask for (SI)."""

    bitrate: int = 500_000
    seed: int = 0
    log: str = "can.asc"
    channel: str = "rig0"
    faults: dict = field(default_factory=dict)      # cosim.simbus.FaultConfig fields
    schedule: tuple = ()                            # ((t, request), ...) for the bench


class _PlantPorts:
    """What SimHal sees as 'the plant': the pressures the master connects in, the valve commands it hands out."""

    def __init__(self):
        self.values = {name: 0.0 for name in ADC_OUTPUTS}
        self.commands = {name: 0.0 for name in VALVE_INPUTS}

    def output(self, name):
        return self.values[name]

    def set_input(self, name, value):
        self.commands[name] = value


class FirmwareNode:
    """firmware_py.app.Firmware on a SimHal: pressures in (Pa gauge), valve commands and its state out.

    ``config``: a firmware_py.config.Config (default: the shipped config.json); its ``adc_bits`` must be the
    board's (``hal_params.adc_bits``).
    """

    INPUTS = ADC_OUTPUTS
    OUTPUTS = VALVE_INPUTS + ("firmware_state",)

    def __init__(self, network, channel, config=None, hal_params=SimHalParams()):
        import can

        from firmware_py import config as fw_config
        from firmware_py.app import Firmware

        try:
            self.config = config or fw_config.load_config()
        except ValueError as exc:  # the firmware's own config check (it cannot raise cosim errors)
            raise ConfigError(str(exc)) from None
        if hal_params.adc_bits != self.config.adc_bits:
            raise ConfigError(f"SimHalParams.adc_bits = {hal_params.adc_bits}: the firmware config says "
                              f"adc_bits = {self.config.adc_bits}")
        self.ports = _PlantPorts()
        self.time = 0.0
        # ignore_config: a node inside the simulation; the user's CAN_* and can.conf layers are for the user's bus
        self.bus = can.Bus(interface="hcmsim", channel=channel, network=network, ignore_config=True)
        self.hal = SimHal(self.ports, self.bus, lambda: self.time, hal_params)
        self.firmware = Firmware(self.hal, self.config)

    def set_input(self, name, value):
        self.ports.values[name] = float(value)

    def output(self, name):
        if name == "firmware_state":
            return float(FIRMWARE_STATE.index(self.firmware.state_name()))
        return self.ports.commands[name]

    def get_outputs(self, names):
        """:meth:`output` of each of ``names`` (the master reads and records them every step)."""
        commands = self.ports.commands
        return [commands[n] if n in commands else self.output(n) for n in names]

    def do_step(self, t, h):
        self.time = t
        self.firmware.step()


class BusNode(Portless):
    """Advances the simulated network to the end of each communication step."""

    def __init__(self, network):
        self.network = network

    def do_step(self, t, h):
        self.network.advance_to(t + h)


class BenchNode(Portless):
    """controller.bench.BenchScript as a block: sends the scheduled requests, keeps the heartbeat, reads telemetry."""

    def __init__(self, network, channel, schedule):
        import can

        from controller.bench import BenchController, BenchScript

        self.bus = can.Bus(interface="hcmsim", channel=channel, network=network, ignore_config=True)
        self.script = BenchScript(BenchController(self.bus), list(schedule))

    def do_step(self, t, h):
        self.script.do_step(t, h)


class RigBlocks:
    """The firmware (sampled at its loop period) and the bus on ``network``, wired to the ``plant`` in ``diagram``.

    ``plant.chamber_pressure`` and ``plant.release_chamber_pressure`` feed the firmware's ADC; the firmware's four
    valve commands drive the plant's valve inputs. ``ORDER`` is the Gauss-Seidel order of these and the plant.
    """

    ORDER = ("firmware", "plant", "bus")

    def __init__(self, diagram, network, channel, firmware_config=None, hal_params=SimHalParams()):
        self.network = network
        self.firmware = FirmwareNode(network, channel, firmware_config, hal_params)
        self.period = self.firmware.config.loop_period
        diagram.add(PythonBlock("firmware", self.firmware, sample_time=self.period))
        diagram.add(PythonBlock("bus", BusNode(network)))
        for name in ADC_OUTPUTS:
            diagram.connect(f"plant.{name}", f"firmware.{name}")
        for name in VALVE_INPUTS:
            diagram.connect(f"firmware.{name}", f"plant.{name}")

    def close(self):
        """Take the firmware's node off the bus (idempotent)."""
        self.firmware.bus.shutdown()


def _refuse_wait(t, ready):
    """The waiter of a scene's network: its master moves the clock only between steps, so nothing can wait."""
    raise InterfaceError("a blocking bench command cannot wait on a network stepped by a scene's master; "
                         "a scene's bench sends its requests at the [bench] times (BenchScript)")


class CanBlocks:
    """Builds the network, the rig's blocks (:class:`RigBlocks`) and the bench, wired to the plant in ``diagram``."""

    ORDER = ("bench",) + RigBlocks.ORDER

    def __init__(self, spec: CanScene, diagram, log_path=None, bench=None, firmware_config=None):
        from cosim.simbus import FaultConfig, SimNetwork

        self.spec = spec
        self.network = SimNetwork(bitrate=spec.bitrate, seed=spec.seed, faults=FaultConfig(**spec.faults),
                                  driven=True)
        self.network.waiter = _refuse_wait
        if log_path is not None:
            self.network.open_log(log_path)
        self.rig = RigBlocks(diagram, self.network, spec.channel, firmware_config)
        self.firmware = self.rig.firmware
        # bench(network, channel) -> a block object: another bench in place of the schedule's (cosim.campaign)
        self.bench = (bench or (lambda net, ch: BenchNode(net, ch, spec.schedule)))(self.network, spec.channel)
        diagram.add(PythonBlock("bench", self.bench, sample_time=self.rig.period))
        self.period = self.rig.period

    def close(self):
        self.network.close_logs()
        self.rig.close()
        self.bench.bus.shutdown()

    def summary(self, log_name):
        return {"log": log_name, "bus": self.network.statistics(),
                "bench_states": [[t, s] for t, s in self.bench.script.states],
                "firmware_state": self.firmware.firmware.state_name(),
                "firmware_fault": self.firmware.firmware.fault_name()}
