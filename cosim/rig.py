"""An in-process simulated rig: the firmware over the simulated HAL, the gripper plant, and a simulated CAN network.

    rig = SimulatedRig()                                   # firmware + plant on channel "rig0" of rig.network
    bus = can.Bus(interface="hcmsim", channel="rig0", network=rig.network)
    controller = BenchController(bus, clock=rig)           # waiting on the controller steps the rig
    controller.grasp()

Everything runs on one simulated clock, in fixed firmware loop periods ``dt`` (the firmware config's
``loop_period``, 1 ms by default). :meth:`step` is one period, from ``t_k = k dt`` to ``t_k+1``:

1. the firmware runs its ``step()`` at ``t_k``: it samples the ADC (the plant's pressures at ``t_k``), takes the
   frames that completed by ``t_k``, sets its valves (the plant's inputs from ``t_k`` on) and queues its frames;
2. the plant advances from ``t_k`` to ``t_k+1`` with those valve commands held;
3. the network advances to ``t_k+1``: frames queued in the period (by the firmware or a bench on the network)
   arbitrate, take their wire time and are delivered at their end of frame.

The rig is also the *clock* of :class:`controller.bench.BenchController` (``now``, ``timestamp``, ``recv``): a bench
that waits for a frame steps the rig until one arrives or its deadline passes, so ``hcm bench --interface hcmsim``
drives the simulated gripper in simulated time (faster or slower than real time, as the plant's numerics allow).
The rig owns its network (``driven=True``: only the rig moves time); nothing here runs on the wall clock.
"""

import dataclasses

import can

from cosim.errors import ConfigError
from cosim.simbus import SimNetwork
from cosim.simhal import SimHal, SimHalParams
from firmware_py import config as fw_config
from firmware_py.app import Firmware
from plant_models.gripper import GripperPlant, Numerics


class SimulatedRig:
    """Firmware + simulated HAL + plant on channel ``channel`` of a driven :class:`SimNetwork`.

    Parameters
    ----------
    plant : GripperPlant or None
        Default: ``GripperPlant()`` with its default parameters and numerics.
    firmware_config : firmware_py.config.Config or None
        Default: ``firmware_py/config.json``.
    hal_params : SimHalParams
    channel : str
        CAN channel of the firmware's node on the network.
    bitrate : int
        bit/s of the network it creates (ignored when ``network`` is given).
    seed : int
        Seeds the network's faults (the HAL's noise has its own seed in ``hal_params``).
    faults : cosim.simbus.FaultConfig or None
    network : SimNetwork or None
        Join an existing network (it must be ``driven``: the rig moves its clock) instead of making one.
    plant_step : float or None
        Internal step of the default plant's integrator, s (None: the plant's own default). Ignored with ``plant``.
    """

    def __init__(self, plant=None, firmware_config=None, hal_params=SimHalParams(), channel="rig0",
                 bitrate=500_000, seed=0, faults=None, network=None, plant_step=None):
        if plant is None:
            plant = GripperPlant() if plant_step is None else GripperPlant(numerics=Numerics(step=plant_step))
        self.plant = plant
        try:
            self.config = firmware_config or fw_config.load_config()
        except ValueError as exc:  # the firmware's own config check (it cannot raise cosim errors)
            raise ConfigError(str(exc)) from None
        if hal_params.adc_bits != self.config.adc_bits:
            raise ConfigError(f"SimHalParams.adc_bits = {hal_params.adc_bits}: the firmware config says "
                              f"adc_bits = {self.config.adc_bits}")
        if network is None:
            network = SimNetwork(bitrate=bitrate, seed=seed, faults=faults, driven=True)
        elif not network.driven:
            raise ConfigError("SimulatedRig network: must be created with driven=True (the rig moves its clock)")
        self.network = network
        self.dt = self.config.loop_period
        self._k = 0
        self._t0 = network.time
        if abs(self.plant.time - 0.0) > 1e-12:
            raise ConfigError(f"SimulatedRig plant: starts at t = {self.plant.time} s, must start at 0")
        self.bus = can.Bus(interface="hcmsim", channel=channel, network=network)
        self.hal = SimHal(self.plant, self.bus, lambda: self.time, hal_params)
        self.firmware = Firmware(self.hal, self.config)

    # -- time ----------------------------------------------------------------------------------------------------
    @property
    def time(self):
        """Simulated seconds since the rig started (k dt, exact: no accumulated rounding)."""
        return self._t0 + self._k * self.dt

    def step(self):
        """One firmware loop period (see the module docstring for the order)."""
        t = self._k * self.dt
        self.firmware.step()
        self.plant.do_step(t, self.dt)
        self._k += 1
        self.network.advance_to(self.time)

    def advance_to(self, t):
        """Step whole periods until the rig's time reaches ``t`` (s) or passes it by less than one period."""
        while self.time < t - 1e-12:
            self.step()

    # -- the clock protocol of controller.bench.BenchController ----------------------------------------------------
    def now(self):
        """Simulated seconds since the start."""
        return self.time

    def timestamp(self):
        """Unix timestamp of the simulated present (the network's epoch + time), as frames are stamped."""
        return self.network.now()

    def recv(self, bus, until):
        """The next frame for ``bus``, stepping the rig while none is there; None once ``until`` (s) is reached."""
        # strict comparison: a deadline an ulp above k dt steps once more, so the caller's own `now >= until` holds
        while (msg := bus.recv(timeout=0)) is None and self.time < until:
            self.step()
        return msg

    # -- a scheduled bench on this rig (the CAN scene) -----------------------------------------------------------
    def run_script(self, schedule, duration, can_log=None, on_step=None):
        """Run a :class:`controller.bench.BenchScript` with ``schedule`` (``[(t, request), ...]``) on this rig's
        network until ``duration`` s, as a scene does: each period the bench is served, then the rig steps.

        can_log: path of a CAN log of every frame on the network (``.asc`` is byte-identical for the same seed;
            any python-can writer by suffix). on_step: called with the rig after each step (a recorder).
        Returns a dict: ``states`` [(t, state)] as the bench saw them, ``bus`` (the network's statistics),
        ``telemetry`` (the bench's last snapshot as a dict) and ``outputs`` (the plant's and firmware's at the end).
        """
        from controller.bench import BenchController, BenchScript, NetworkClock

        bus = can.Bus(interface="hcmsim", channel=self.bus.channel_id, network=self.network)
        if can_log is not None:
            self.network.open_log(can_log)
        try:
            script = BenchScript(BenchController(bus, clock=NetworkClock(self.network)), schedule)
            while self.time < duration - 1e-12:
                script.do_step(self.time, self.dt)
                self.step()
                if on_step is not None:
                    on_step(self)
        finally:
            if can_log is not None:
                self.network.close_logs()
            bus.shutdown()
        return {"states": script.states, "bus": self.network.statistics(),
                "telemetry": dataclasses.asdict(script.controller.snapshot()), "outputs": self.outputs()}

    # -- what a test or a summary reads ------------------------------------------------------------------------------
    def outputs(self):
        """The plant's outputs (SI) with the firmware's state and fault names."""
        out = dict(self.plant.outputs())
        out["firmware_state"] = self.firmware.state_name()
        out["firmware_fault"] = self.firmware.fault_name()
        return out

    def close(self):
        """Leave the network (idempotent)."""
        self.bus.shutdown()
