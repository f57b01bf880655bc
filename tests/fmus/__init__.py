"""Sources of the independent test FMU (a damped oscillator) and the analytic solutions it is checked against."""

import math
from pathlib import Path

OSCILLATOR_SOURCE = Path(__file__).with_name("oscillator.py")

OSCILLATOR_VARIABLES = {  # name: (unit, description), patched into its modelDescription.xml like the plant's
    "mass": ("kg", "oscillating mass"),
    "stiffness": ("N/m", "spring stiffness"),
    "damping": ("N.s/m", "viscous damping coefficient"),
    "x0": ("m", "initial position"),
    "v0": ("m/s", "initial velocity"),
    "force": ("N", "external force on the mass"),
    "position": ("m", "position of the mass"),
    "velocity": ("m/s", "velocity of the mass"),
    "moving": ("1", "|velocity| > 1e-6 m/s"),
}


def free_response(t, m, k, c, x0, v0):
    """x(t) of m x'' + c x' + k x = 0, underdamped, in the amplitude-phase form (independent of the FMU's form)."""
    sigma = c / (2.0 * m)
    wd = math.sqrt(k / m - sigma ** 2)
    amplitude = math.hypot(x0, (v0 + sigma * x0) / wd)
    phase = math.atan2((v0 + sigma * x0) / wd, x0)
    return amplitude * math.exp(-sigma * t) * math.cos(wd * t - phase)


def step_response(t, m, k, c, force):
    """x(t) for a constant force applied from t = 0 to a mass at rest at x = 0."""
    if t <= 0.0:
        return 0.0
    sigma = c / (2.0 * m)
    wd = math.sqrt(k / m - sigma ** 2)
    return force / k * (1.0 - math.exp(-sigma * t) * (math.cos(wd * t) + sigma / wd * math.sin(wd * t)))
