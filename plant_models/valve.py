"""Solenoid valve: ISO 6358 restriction, actuator (dead time + first-order lag), drive modes and coil energy.

The command ``u`` (0..1) reaches the coil as a *drive* ``d``: on/off valves switch at ``u >= 0.5``, proportional
valves follow ``u``, PWM valves switch fully on for the fraction ``u`` of every carrier period. The drive passes a
dead time ``T_d``; the opening ``y`` then follows it through a first-order lag ``tau``. Because the drive is piecewise
constant between known breakpoints (command changes shifted by the dead time, PWM edges), the lag is advanced
exactly, and the coil energy ``integral(P_coil d dt)`` is integrated exactly.
"""

import bisect
import math
from dataclasses import dataclass

DRIVES = ("onoff", "proportional", "pwm")


@dataclass(frozen=True)
class ValveParams:
    """One valve (SI). Defaults: a small fast 2/2 solenoid valve of the Festo MHJ10 class."""

    sonic_conductance: float = 4.0e-9    # C, m^3/(s Pa) (MHJ10: 0.4 l/(s bar))
    critical_ratio: float = 0.38         # b (MHJ10)
    laminar_ratio: float = 0.995         # ratio above which the laminar branch is used (assumed, 0.995-0.999 usual)
    time_constant: float = 1.0e-3        # opening lag tau, s (assumed from MHJ10's ~2 ms switching time)
    dead_time: float = 1.0e-3            # s (assumed, as above)
    coil_power: float = 1.6              # W while energised (assumed, small 24 V valve coil)
    drive: str = "onoff"                 # "onoff", "proportional" or "pwm"
    pwm_frequency: float = 200.0         # carrier, Hz (used when drive == "pwm")


def drive_level(p: ValveParams, u, t):
    """Coil drive (0..1) for command u at time t (s)."""
    if p.drive == "onoff":
        return 1.0 if u >= 0.5 else 0.0
    if p.drive == "proportional":
        return u
    phase = (t * p.pwm_frequency) % 1.0
    return 1.0 if phase < u else 0.0


def command_index(inputs, name, value):
    """Index of plant input ``name`` in ``inputs`` and its value as a float in 0..1; KeyError / ValueError else."""
    try:
        i = inputs.index(name)
    except ValueError:
        raise KeyError(f"unknown plant input {name!r}; inputs are {', '.join(inputs)}") from None
    value = float(value)
    if not 0.0 <= value <= 1.0:        # also refuses NaN
        raise ValueError(f"{name} = {value} is outside 0..1")
    return i, value


class ValveActuator:
    """The stateful part of a valve: command history (for the dead time), opening y, coil energy (J)."""

    def __init__(self, params: ValveParams, t0=0.0, u0=0.0):
        self.p = params
        self.t = t0
        self.y = drive_level(params, u0, t0) if params.dead_time == 0.0 else 0.0
        self.energy = 0.0
        self._times = [-math.inf]
        self._values = [u0]

    def command(self, t, u):
        """Record command u (0..1) from time t (s) on."""
        if u == self._values[-1]:
            return
        if t < self._times[-1]:
            raise ValueError(f"valve command at t={t} s precedes the last one at {self._times[-1]} s")
        if t == self._times[-1]:
            self._values[-1] = u
        else:
            self._times.append(t)
            self._values.append(u)

    def _command_at(self, t):
        return self._values[bisect.bisect_right(self._times, t) - 1]

    def drive(self, t):
        """Coil drive (0..1) at time t: the command of one dead time earlier, through the drive mode."""
        tc = t - self.p.dead_time
        return drive_level(self.p, self._command_at(tc), tc)

    def _segments(self, t0, t1):
        """Breakpoints of the delayed drive in [t0, t1]: list of (start, end, drive)."""
        td = self.p.dead_time
        cuts = {t0, t1}
        i = bisect.bisect_right(self._times, t0 - td)
        while i < len(self._times) and self._times[i] + td < t1:
            cuts.add(self._times[i] + td)
            i += 1
        if self.p.drive == "pwm":
            period = 1.0 / self.p.pwm_frequency
            u_max = max(self._values[max(i - 1, 0):])
            if 0.0 < u_max:
                k = math.floor((t0 - td) / period)
                while (k * period) + td < t1:
                    for edge in (k * period, (k + self._command_at(k * period)) * period):
                        if t0 < edge + td < t1:
                            cuts.add(edge + td)
                    k += 1
        pts = sorted(cuts)
        segs = []
        for a, b in zip(pts[:-1], pts[1:]):
            mid = 0.5 * (a + b) - td
            segs.append((a, b, drive_level(self.p, self._command_at(mid), mid)))
        return segs

    def _propagate(self, t1):
        """Opening at t1 and coil energy gained over [self.t, t1], without changing the state."""
        y, energy = self.y, 0.0
        tau = self.p.time_constant
        for a, b, d in self._segments(self.t, t1):
            y = d + (y - d) * math.exp(-(b - a) / tau) if tau > 0.0 else d
            energy += self.p.coil_power * d * (b - a)
        return y, energy

    def opening(self, t):
        """Opening y (0..1) at time t >= self.t."""
        if t <= self.t:
            return self.y
        return self._propagate(t)[0]

    def advance(self, t1):
        """Move the actuator state to time t1 (s)."""
        if t1 <= self.t:
            return
        self.y, de = self._propagate(t1)
        self.energy += de
        self.t = t1
        self._forget(t1)

    def _forget(self, t):
        """Drop command history that can no longer reach the coil."""
        keep = bisect.bisect_right(self._times, t - self.p.dead_time - 1.0 / max(self.p.pwm_frequency, 1.0)) - 1
        if keep > 0:
            del self._times[:keep]
            del self._values[:keep]
            self._times[0] = -math.inf

    def get_state(self):
        return (self.t, self.y, self.energy, list(self._times), list(self._values))

    def set_state(self, s):
        self.t, self.y, self.energy = s[0], s[1], s[2]
        self._times, self._values = list(s[3]), list(s[4])
