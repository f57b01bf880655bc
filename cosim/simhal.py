"""The firmware's HAL in co-simulation: clock, ADC, valves and CAN over the plant's signals and the simulated bus.

:class:`SimHal` implements :class:`firmware_py.hal.Hal` the way the valve-driver board does, with the board's
imperfections as named parameters (:class:`SimHalParams`):

* ``ticks_us()``: the simulated clock in whole microseconds, wrapping at 2**30 as MicroPython's ticks do.
* ``read_adc(ch)``: a ratiometric pressure sensor (output ``ratio_min .. ratio_max`` of its supply over
  ``pressure_min .. pressure_max`` gauge, clipped at the rails) read by an ADC of ``adc_bits`` bits full scale
  ``2**adc_bits - 1``; the pressure seen is the plant's gauge pressure plus the channel's ``offset`` and seeded
  Gaussian noise of ``noise`` Pa rms; the result is rounded to a count.
* ``set_valve(i, v)``: sets the plant's valve input ``i`` (0 closing inlet, 1 closing exhaust, 2 release inlet,
  3 release exhaust) to ``v`` in 0..1 (a PWM duty on an inlet; the plant's valve drive models the switching).
* ``can_send`` / ``can_recv``: a python-can bus (``hcmsim`` on the rig's network); never blocking.

The firmware reaches the plant's valves and sensors as direct HAL signals, not as CAN frames of an I/O node: on the
bench the valve drivers and the sensors sit on the controller board itself, so the CAN bus carries only what crosses
the cable (bench commands, telemetry). docs/bench.md gives the parameter table and the sources.
"""

import dataclasses
import math
import random

import can

from cosim.errors import ConfigError
from firmware_py import hal as fw_hal

VALVE_INPUTS = ("inlet_valve_cmd", "exhaust_valve_cmd", "release_inlet_valve_cmd", "release_exhaust_valve_cmd")
"""Plant input of each HAL valve index (firmware_py.hal's wiring)."""

ADC_OUTPUTS = ("chamber_pressure", "release_chamber_pressure")
"""Plant output (Pa gauge) that each HAL ADC channel senses."""


@dataclasses.dataclass(frozen=True)
class SimHalParams:
    """The simulated board (SI units; pressures gauge)."""

    adc_bits: int = 12
    """ADC resolution, bit (a typical MCU SAR ADC; must equal the firmware config's ``adc_bits``)."""
    pressure_min: float = 0.0
    """Sensor range start, Pa gauge (assumed 0-300 kPa gauge part: covers the firmware's 240 kPa overpressure)."""
    pressure_max: float = 300e3
    """Sensor range end, Pa gauge."""
    ratio_min: float = 0.1
    """Sensor output at ``pressure_min`` as a fraction of its supply (10 %-90 % transfer function, as on
    Honeywell ABP / TruStability sensors)."""
    ratio_max: float = 0.9
    """Sensor output at ``pressure_max`` as a fraction of its supply."""
    offsets: tuple = (0.0, 0.0)
    """Offset error of the closing and release sensors, Pa (0: a calibrated board)."""
    noise: float = 100.0
    """Gaussian noise on each reading, Pa rms (assumed: about one 12-bit count, 91.6 Pa, of the range above)."""
    seed: int = 0
    """Seeds the noise; the same seed gives the same readings."""
    ticks_start_us: int = 0
    """``ticks_us()`` at simulated t = 0 (set near 2**30 to exercise the wrap)."""

    def __post_init__(self):
        if isinstance(self.adc_bits, bool) or not isinstance(self.adc_bits, int) or not 8 <= self.adc_bits <= 16:
            raise ConfigError(f"SimHalParams.adc_bits = {self.adc_bits!r}: must be an integer in 8..16")
        if not self.pressure_min < self.pressure_max:
            raise ConfigError(f"SimHalParams.pressure_max = {self.pressure_max!r} Pa: must exceed pressure_min = "
                              f"{self.pressure_min!r} Pa")
        if not 0.0 <= self.ratio_min < self.ratio_max <= 1.0:
            raise ConfigError(f"SimHalParams.ratio_min, ratio_max = {self.ratio_min!r}, {self.ratio_max!r}: must "
                              f"satisfy 0 <= ratio_min < ratio_max <= 1")
        if len(self.offsets) != len(ADC_OUTPUTS) or not all(math.isfinite(o) for o in self.offsets):
            raise ConfigError(f"SimHalParams.offsets = {self.offsets!r}: must be {len(ADC_OUTPUTS)} finite Pa values")
        if not (math.isfinite(self.noise) and self.noise >= 0.0):
            raise ConfigError(f"SimHalParams.noise = {self.noise!r} Pa: must be a finite number >= 0")

    @property
    def full_scale(self):
        """Top ADC count."""
        return (1 << self.adc_bits) - 1

    def counts_per_pa(self):
        """Sensor and ADC gain, count/Pa."""
        return (self.ratio_max - self.ratio_min) * self.full_scale / (self.pressure_max - self.pressure_min)

    def ideal_counts(self, pressure):
        """The noise-free, unrounded ADC reading of gauge ``pressure`` (Pa), clipped at the sensor's rails."""
        ratio = self.ratio_min + (pressure - self.pressure_min) * (self.ratio_max - self.ratio_min) \
            / (self.pressure_max - self.pressure_min)
        return min(max(ratio, 0.0), 1.0) * self.full_scale


class SimHal(fw_hal.Hal):
    """The HAL over a plant (``set_input`` / ``output``) and a python-can bus, on the clock ``clock()`` (s).

    Parameters
    ----------
    plant : object with ``set_input(name, value)`` and ``output(name)``
        Usually :class:`plant_models.gripper.GripperPlant`.
    bus : can.BusABC
        The firmware's CAN node (``hcmsim`` on the rig's network).
    clock : callable () -> float
        Simulated seconds since the start.
    params : SimHalParams
    """

    def __init__(self, plant, bus, clock, params=SimHalParams()):
        self.plant, self.bus, self.clock, self.params = plant, bus, clock, params
        self._rng = random.Random(f"simhal/{params.seed}")
        self.valves = [0.0] * fw_hal.VALVE_COUNT
        """Last value set on each valve (0..1)."""
        self.counts = {"adc_reads": 0, "valve_writes": 0, "can_sent": 0, "can_send_failed": 0, "can_received": 0,
                       "can_dropped": 0}

    def ticks_us(self):
        """The simulated clock in microseconds, wrapping at 2**30."""
        return (int(round(self.clock() * 1e6)) + self.params.ticks_start_us) % fw_hal.TICKS_PERIOD

    def read_adc(self, channel):
        """The sensor on ``channel`` (0 closing, 1 release) read now: an int in 0 .. 2**adc_bits - 1."""
        if channel not in (fw_hal.ADC_CLOSING, fw_hal.ADC_RELEASE):
            raise ValueError(f"read_adc: channel {channel!r} is not 0 (closing) or 1 (release)")
        p = self.params
        pressure = float(self.plant.output(ADC_OUTPUTS[channel])) + p.offsets[channel]
        if p.noise:
            pressure += self._rng.gauss(0.0, p.noise)
        self.counts["adc_reads"] += 1
        return int(round(p.ideal_counts(pressure)))

    def set_valve(self, index, value):
        """Drive valve ``index`` (0..3) with ``value`` 0/1 or a duty in [0, 1]."""
        if not 0 <= index < fw_hal.VALVE_COUNT:
            raise ValueError(f"set_valve: index {index!r} is not a valve 0..{fw_hal.VALVE_COUNT - 1}")
        duty = float(value)
        if not 0.0 <= duty <= 1.0:
            raise ValueError(f"set_valve: valve {index} value {value!r} is outside 0..1")
        self.valves[index] = duty
        self.counts["valve_writes"] += 1
        self.plant.set_input(VALVE_INPUTS[index], duty)

    def can_send(self, can_id, data):
        """Queue a standard data frame; False if the controller cannot take it (bus-off, shut down)."""
        frame = can.Message(arbitration_id=can_id, data=bytes(data), is_extended_id=False)
        try:
            self.bus.send(frame)
        except can.CanOperationError:
            self.counts["can_send_failed"] += 1
            return False
        self.counts["can_sent"] += 1
        return True

    def can_recv(self):
        """Next standard data frame as ``(can_id, bytes)`` or None; extended, remote and error frames are dropped."""
        while True:
            try:
                msg = self.bus.recv(timeout=0)
            except can.CanOperationError:
                return None
            if msg is None:
                return None
            if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
                self.counts["can_dropped"] += 1
                continue
            self.counts["can_received"] += 1
            return msg.arbitration_id, bytes(msg.data)
