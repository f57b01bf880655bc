"""The hardware abstraction the firmware runs against: clock, two ADC pressure channels, four valves, CAN.

In co-simulation `cosim.simhal` implements it over the plant's signals and the simulated bus; on a board a
MicroPython HAL implements it over `machine`/`pyb` peripherals; the tests use a small double.

Channels and valves (the valve-driver board's wiring):
    ADC 0  closing-chamber pressure sensor      valve 0  closing-chamber inlet (PWM capable)
    ADC 1  release-chamber pressure sensor      valve 1  closing-chamber exhaust
                                                valve 2  release-chamber inlet (PWM capable)
                                                valve 3  release-chamber exhaust
A sensor reads gauge pressure p = gain * counts + offset (config `*_sensor_gain` Pa/count, `*_sensor_offset` Pa) on
an ADC of `adc_bits` bits; a simulated HAL inverts that with `firmware_py.config.counts_for_pressure`.
"""

try:
    from micropython import const
except ImportError:
    def const(value):
        return value

ADC_CLOSING = const(0)
ADC_RELEASE = const(1)

VALVE_CLOSING_INLET = const(0)
VALVE_CLOSING_EXHAUST = const(1)
VALVE_RELEASE_INLET = const(2)
VALVE_RELEASE_EXHAUST = const(3)
VALVE_COUNT = const(4)

# MicroPython's ticks wrap at 2**30 on every port; differences below half of that are exact.
TICKS_PERIOD = const(1 << 30)
_TICKS_MASK = const((1 << 30) - 1)
_TICKS_HALF = const(1 << 29)


def ticks_diff(end, start):
    """Signed difference end - start of two tick values, as MicroPython's time.ticks_diff computes it."""
    return ((end - start + _TICKS_HALF) & _TICKS_MASK) - _TICKS_HALF


def ticks_add(ticks, delta):
    return (ticks + delta) & _TICKS_MASK


class Hal:
    """Interface of the firmware's hardware. A HAL subclasses this and implements every method."""

    def ticks_us(self):
        """Monotonic microsecond counter (int); it may wrap at TICKS_PERIOD, the firmware uses `ticks_diff`."""
        raise NotImplementedError

    def read_adc(self, channel):
        """Latest conversion of ADC `channel` (ADC_CLOSING or ADC_RELEASE) as an int in 0 .. 2**adc_bits - 1."""
        raise NotImplementedError

    def set_valve(self, index, value):
        """Drive valve `index` (0..3): value 0 (off) or 1 (on), or a float PWM duty in [0, 1] on an inlet.

        The firmware calls it only when the value changes (and once for every valve at start)."""
        raise NotImplementedError

    def can_send(self, can_id, data):
        """Queue one standard (11-bit) data frame; `data` is a bytes-like of 0..8 bytes. Returns True if queued.
        The firmware does not retry a frame the HAL could not queue (the next cycle's frame supersedes it)."""
        raise NotImplementedError

    def can_recv(self):
        """Next received frame as (can_id, data) or None when none is waiting. Never blocks.
        Only standard 11-bit data frames are returned: the HAL drops extended, remote and error frames."""
        raise NotImplementedError
