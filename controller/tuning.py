"""PI gains of the firmware's pressure loop from the plant's linearisation, with python-control.

The loop the firmware closes while INFLATING in PI mode (firmware_py/chamber.py), per unit of PWM duty:

    plant      G(s) = K / s * 1 / (tau_v s + 1) * exp(-T s)
    measure    F(s) = 1 / (tau_f s + 1)                         (the firmware's first-order pressure filter)
    controller C(s) = (kp + ki / s) (1 + T_lead s)              (PI on the pressure predicted T_lead ahead)

``K`` (Pa/s per unit duty) is the closing chamber's pressure rate with the inlet fully open at the target pressure,
from the plant model itself (``plant_models.chamber.ChamberRates``); the chamber has no outflow, so it integrates
(its self-regulation ``d(duty q)/dp`` vanishes at the zero duty that holds a pressure). ``T`` collects the delays:
the valve's dead time, half a PWM period, and a firmware sample and a half (zero-order hold plus one period of
computation). The design puts the PI zero at ``integral_ratio`` times the crossover and picks the crossover where
the open loop's phase leaves the asked phase margin; ``kp`` makes it unity gain there. python-control then checks
the margins of the loop actually built (Pade approximation of the delay).
"""

import math
from dataclasses import dataclass

import numpy as np

from plant_models.chamber import ChamberRates
from plant_models.constants import R_AIR
from plant_models.gripper import GripperParams


@dataclass(frozen=True)
class TuningSpec:
    target: float = 120e3            # closing-chamber gauge pressure of the operating point, Pa
    phase_margin_deg: float = 60.0   # asked phase margin, deg
    integral_ratio: float = 0.25     # PI zero at this fraction of the crossover (assumed: costs ~14 deg of phase)
    loop_period: float = 1e-3        # firmware loop period, s (firmware_py/config.json)
    filter_tau: float = 1e-3         # firmware pressure filter, s (config.json)
    lead: float = 5e-3               # firmware prediction lead valve_delay + filter_tau, s (config.json)
    pade_order: int = 3


@dataclass(frozen=True)
class TuningResult:
    kp: float                        # duty per Pa
    ki: float                        # duty per (Pa s)
    crossover: float                 # rad/s
    phase_margin_deg: float          # measured on the built loop
    gain_margin: float               # measured on the built loop (ratio)
    plant_gain: float                # K, Pa/s per unit duty
    delay: float                     # T, s
    loop: object                     # control.TransferFunction of the open loop L = C G F

    def config_values(self):
        """The firmware config keys this sets."""
        return {"pi_kp": self.kp, "pi_ki": self.ki}


def plant_gain(params: GripperParams, target):
    """K: the closing chamber's dp/dt with the inlet fully open at gauge pressure ``target`` (Pa/s per duty).

    The ribbon blocks the bending units before the snap (s_r = 0: they sweep no volume), the air is at the
    atmosphere's temperature.
    """
    env, cp = params.env, params.close_chamber
    p = env.atmosphere_pressure + target
    V = cp.dead_volume + cp.wall_compliance * target
    m = p * V / (R_AIR * env.atmosphere_temperature)
    rates = ChamberRates(cp, params.inlet, params.exhaust, env).evaluate(p, m, 0.0, 0.0, 1.0, 0.0)
    return rates.pdot


def loop_delay(params: GripperParams, spec: TuningSpec):
    """T: valve dead time + half a PWM period + 1.5 firmware periods, s."""
    return params.inlet.dead_time + 0.5 / params.inlet.pwm_frequency + 1.5 * spec.loop_period


def _shape(params, spec, K, T, s):
    """L(s) / kp at complex frequency s (exact delay)."""
    tau_v = params.inlet.time_constant
    return (K / s / (tau_v * s + 1.0) * np.exp(-T * s) / (spec.filter_tau * s + 1.0)
            * (1.0 + spec.lead * s))


def tune(params: GripperParams = GripperParams(), spec: TuningSpec = TuningSpec()):
    """Design kp, ki for ``spec`` and check the margins with python-control; returns a :class:`TuningResult`."""
    import control

    K, T = plant_gain(params, spec.target), loop_delay(params, spec)
    wanted = math.radians(spec.phase_margin_deg) - math.pi
    w = np.logspace(-1, 5, 20000)
    pi_phase = np.angle(1.0 + spec.integral_ratio / 1j)          # the PI zero's phase at the crossover
    phase = np.unwrap(np.angle(_shape(params, spec, K, T, 1j * w))) + pi_phase
    below = np.flatnonzero(phase <= wanted)
    if below.size == 0:
        raise ValueError(f"phase margin {spec.phase_margin_deg} deg is reachable at every frequency: no crossover")
    wc = float(w[below[0]])
    kp = 1.0 / abs(_shape(params, spec, K, T, 1j * wc) * (1.0 + spec.integral_ratio / 1j))
    ki = kp * spec.integral_ratio * wc

    s = control.tf("s")
    num, den = control.pade(T, spec.pade_order)
    L = ((kp + ki / s) * (1 + spec.lead * s) * K / s / (params.inlet.time_constant * s + 1)
         * control.tf(num, den) / (spec.filter_tau * s + 1))
    gm, pm, _, _ = control.margin(L)
    return TuningResult(kp, ki, wc, float(pm), float(gm), K, T, L)


def report(result: TuningResult, spec: TuningSpec):
    return (f"operating point {spec.target / 1e3:g} kPa: K = {result.plant_gain / 1e6:.3g} MPa/s per duty, "
            f"delay {result.delay * 1e3:.2f} ms\n"
            f"pi_kp = {result.kp:.4g} 1/Pa, pi_ki = {result.ki:.4g} 1/(Pa s); crossover {result.crossover:.4g} rad/s, "
            f"phase margin {result.phase_margin_deg:.1f} deg, gain margin {20 * math.log10(result.gain_margin):.1f} dB")
