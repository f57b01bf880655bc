"""An independent test FMU: a damped mass-spring oscillator driven by a force input (pythonfmu slave).

m x'' + c x' + k x = force. Each do_step advances the exact solution for the force held constant over the step
(zero-order hold), so the FMU itself adds no integration error: a master's result differs from the analytic solution
only by its coupling. Pure ``math``: the FMU needs nothing beyond pythonfmu's own files.
"""

import math

from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status


class Oscillator(Fmi2Slave):
    """Damped mass-spring oscillator, SI units."""

    description = "Damped mass-spring oscillator m x'' + c x' + k x = force, exact step under zero-order hold"
    author = "hcm bench tests"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.mass = 1.0            # kg
        self.stiffness = 40.0      # N/m
        self.damping = 0.4         # N s/m
        self.x0 = 0.01             # m
        self.v0 = 0.0              # m/s
        self.force = 0.0           # N
        self.position = self.x0
        self.velocity = self.v0
        self.moving = False
        for name in ("mass", "stiffness", "damping", "x0", "v0"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed, initial=Fmi2Initial.exact))
        self.register_variable(Real("force", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous))
        for name in ("position", "velocity"):
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                        initial=Fmi2Initial.exact))
        self.register_variable(Boolean("moving", causality=Fmi2Causality.output,
                                       variability=Fmi2Variability.discrete, initial=Fmi2Initial.exact))

    def exit_initialization_mode(self):
        for name in ("mass", "stiffness"):
            value = getattr(self, name)
            if not value > 0.0:
                self.log(f"parameter {name} = {value!r} is not allowed: must be > 0", Fmi2Status.error)
                raise ValueError(f"parameter {name} = {value!r} must be > 0")
        self.position, self.velocity = self.x0, self.v0

    def do_step(self, current_time, step_size):
        self.position, self.velocity = self._advance(self.position, self.velocity, step_size)
        self.moving = abs(self.velocity) > 1e-6
        return True

    def _advance(self, x, v, h):
        """Exact (x, v) after h s with the force held: underdamped closed form about the static deflection."""
        m, k, c = self.mass, self.stiffness, self.damping
        sigma = c / (2.0 * m)
        wn2 = k / m
        wd = math.sqrt(wn2 - sigma * sigma)
        y = x - self.force / k
        decay = math.exp(-sigma * h)
        cos, sin = math.cos(wd * h), math.sin(wd * h)
        y_new = decay * (y * cos + (v + sigma * y) / wd * sin)
        v_new = decay * (v * cos - (wn2 * y + sigma * v) / wd * sin)
        return y_new + self.force / k, v_new

    def _get_fmu_state(self):
        return {"position": self.position, "velocity": self.velocity, "moving": self.moving, "force": self.force}

    def _set_fmu_state(self, state):
        self.position, self.velocity = state["position"], state["velocity"]
        self.moving, self.force = state["moving"], state["force"]
