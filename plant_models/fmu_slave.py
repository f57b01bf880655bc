"""The pythonfmu slave that exports :class:`plant_models.gripper.GripperPlant` as an FMI 2.0 co-simulation FMU.

A thin adapter: FMI variables are the plant's ports under the same names, parameters map onto ``GripperParams``
fields (table ``PARAMETERS``), ``do_step`` is ``GripperPlant.do_step`` and the FMU state is the plant's whole state
(``GripperPlant.get_state`` / ``set_state``: continuous state, valve delay lines, time, counters), because
pythonfmu's built-in state only covers variables that have setters.

The interface (variable names, units, descriptions, start values, finger model) is written at build time into
``resources/gripper_fmu.json`` from the plant itself (``interface_spec``), so the slave can register its variables
and report what is wrong even where the plant's dependencies (numpy, scipy) are missing: it then logs an error
naming the missing module and the install command, and fails at ``fmi2EnterInitializationMode``.
A parameter out of range is logged (status error) and fails ``fmi2ExitInitializationMode``.

This module is the build script: ``cosim.fmu_build.build_fmu`` hands it to pythonfmu with the ``plant_models``
package as project files; in the FMU it is the top-level module ``fmu_slave`` beside ``resources/plant_models/``.
"""

import json
import os
import sys
from dataclasses import replace

from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

OPTIONS_FILE = "gripper_fmu.json"
# What the FMU's Python needs besides the standard library (pythonfmu itself ships inside the FMU).
REQUIREMENTS = ("numpy>=1.26,<3", "scipy>=1.11,<2")
FINGER_REQUIREMENTS = {"rom": (), "pymunk": ("pymunk>=6.6,<8",)}

# FMU parameter: (unit, description, path into (GripperParams, Numerics), low, high, low_open)
# supply_pressure is gauge in the FMU and absolute in the plant (docs/architecture.md conventions).
PARAMETERS = {
    "supply_pressure": ("Pa", "supply pressure, gauge", ("env", "supply_pressure"), 0.0, 1.0e6, False),
    "chamber_dead_volume": ("m3", "closing chamber dead volume", ("close_chamber", "dead_volume"), 0.0, 1e-3, True),
    "release_chamber_dead_volume": ("m3", "release chamber dead volume", ("release_chamber", "dead_volume"),
                                    0.0, 1e-3, True),
    "inlet_sonic_conductance": ("m3/(s.Pa)", "closing inlet valve sonic conductance C (ISO 6358)",
                                ("inlet", "sonic_conductance"), 0.0, 1e-6, True),
    "inlet_critical_ratio": ("1", "closing inlet valve critical pressure ratio b (ISO 6358)",
                             ("inlet", "critical_ratio"), 0.0, 1.0, True),
    "exhaust_sonic_conductance": ("m3/(s.Pa)", "closing exhaust valve sonic conductance C",
                                  ("exhaust", "sonic_conductance"), 0.0, 1e-6, True),
    "exhaust_critical_ratio": ("1", "closing exhaust valve critical pressure ratio b",
                               ("exhaust", "critical_ratio"), 0.0, 1.0, True),
    "release_inlet_sonic_conductance": ("m3/(s.Pa)", "release inlet valve sonic conductance C",
                                        ("release_inlet", "sonic_conductance"), 0.0, 1e-6, True),
    "release_exhaust_sonic_conductance": ("m3/(s.Pa)", "release exhaust valve sonic conductance C",
                                          ("release_exhaust", "sonic_conductance"), 0.0, 1e-6, True),
    "payload_mass": ("kg", "mass of the payload between the fingers", ("finger", "payload_mass"), 0.0, 10.0, False),
    "payload_diameter": ("m", "diameter of the payload (0: none)", ("finger", "payload_diameter"), 0.0, 0.1, False),
    "internal_step": ("s", "the plant's internal integration step", ("numerics", "step"), 0.0, 1e-2, True),
}

INPUT_DESCRIPTIONS = {
    "inlet_valve_cmd": "closing chamber inlet valve command, 0 closed .. 1 open",
    "exhaust_valve_cmd": "closing chamber exhaust valve command, 0 closed .. 1 open",
    "release_inlet_valve_cmd": "release chamber inlet valve command, 0 closed .. 1 open",
    "release_exhaust_valve_cmd": "release chamber exhaust valve command, 0 closed .. 1 open",
}


# --- build time: the interface from the plant itself --------------------------------------------------------------
def check_finger(finger):
    """Raise ValueError if this plant cannot be built with ``finger`` ("rom" or "pymunk")."""
    if finger != "rom":
        raise ValueError(f"finger = {finger!r}: GripperPlant offers only the reduced-order finger ('rom') so far")


def _get(roots, path):
    obj = roots[path[0]]
    for key in path[1:]:
        obj = getattr(obj, key)
    return obj


def _set(obj, path, value):
    """``obj`` (a frozen dataclass) with the field at ``path`` replaced."""
    if len(path) == 1:
        return replace(obj, **{path[0]: value})
    return replace(obj, **{path[0]: _set(getattr(obj, path[0]), path[1:], value)})


def fmu_parameters(params, numerics):
    """The FMU parameter values (SI, supply gauge) that reproduce ``params`` and ``numerics``.

    Raises ValueError naming the fields that differ from the defaults but are not FMU parameters, since an FMU built
    from them would silently run another plant.
    """
    roots = {"numerics": numerics, **{f: getattr(params, f) for f in params.__dataclass_fields__}}
    values = {name: float(_get(roots, p[2])) for name, p in PARAMETERS.items()}
    values["supply_pressure"] -= params.env.atmosphere_pressure
    rebuilt, rebuilt_numerics = apply_parameters(values, type(params)(), type(numerics)())
    differ = [f for f in params.__dataclass_fields__ if getattr(rebuilt, f) != getattr(params, f)]
    differ += ["numerics"] if rebuilt_numerics != numerics else []
    if differ:
        raise ValueError(f"plant parameters in {', '.join(differ)} differ from the defaults in fields that are not "
                         f"FMU parameters; the FMU exposes only {', '.join(PARAMETERS)}")
    return values


def apply_parameters(values, params, numerics):
    """(params, numerics) with the FMU parameter ``values`` (SI, supply gauge) written into them."""
    for name, value in values.items():
        path = PARAMETERS[name][2]
        if name == "supply_pressure":
            value = value + params.env.atmosphere_pressure
        if path[0] == "numerics":
            numerics = _set(numerics, path[1:], value)
        else:
            params = _set(params, path, value)
    return params, numerics


def interface_spec(finger="rom"):
    """The FMU's variables, taken from GripperPlant / GripperParams (runs where the plant imports)."""
    from plant_models.gripper import GripperParams, GripperPlant, Numerics

    check_finger(finger)
    params, numerics = GripperParams(), Numerics()
    defaults = fmu_parameters(params, numerics)
    plant = GripperPlant(params, numerics)
    initial = plant.outputs()
    outputs = {name: ["Boolean" if isinstance(initial[name], bool) else "Real", unit, description,
                      initial[name] if isinstance(initial[name], bool) else float(initial[name])]
               for name, (unit, description) in plant.OUTPUTS.items()}
    return {
        "finger": finger,
        "requirements": list(REQUIREMENTS + FINGER_REQUIREMENTS[finger]),
        "inputs": {name: ["1", INPUT_DESCRIPTIONS.get(name, name)] for name in plant.INPUTS},
        "parameters": {name: [p[0], p[1], defaults[name], p[3], p[4], p[5]] for name, p in PARAMETERS.items()},
        "outputs": outputs,
    }


def variable_table(spec):
    """{name: {"unit", "description", "min", "max"}} for cosim.fmu_build's modelDescription patch."""
    table = {n: {"unit": u, "description": d, "min": 0.0, "max": 1.0} for n, (u, d) in spec["inputs"].items()}
    for n, (u, d, _, lo, hi, _open) in spec["parameters"].items():
        table[n] = {"unit": u, "description": d, "min": lo, "max": hi}
    for n, (kind, u, d, _) in spec["outputs"].items():
        table[n] = {"unit": u if kind == "Real" else None, "description": d}
    return table


# --- run time: the slave ------------------------------------------------------------------------------------------
def _import_plant():
    from plant_models import gripper

    return gripper


class GripperPlant(Fmi2Slave):
    """The gripper plant (two pneumatic chambers, four valves, bistable finger pair); SI units, gauge pressures."""

    author = "hcm-gripper-bench"
    description = ("Bistable pneumatic hair-clip gripper: closing and release chambers with ISO 6358 valves "
                   "driving a reduced-order buckled-ribbon finger pair (plant_models.gripper.GripperPlant)")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        with open(os.path.join(self.resources, OPTIONS_FILE)) as f:
            self.spec = json.load(f)
        self.plant = None
        self.start_time = 0.0
        self.pending = {}
        self._failure = None
        for name, (unit, description, default, *_limits) in self.spec["parameters"].items():
            setattr(self, name, default)
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                        initial=Fmi2Initial.exact))
        for name in self.spec["inputs"]:
            self.pending[name] = 0.0
            self.register_variable(Real(name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                                        getter=lambda n=name: self._input_value(n),
                                        setter=lambda v, n=name: self._set_input(n, v)))
        for name, (kind, _unit, _description, initial) in self.spec["outputs"].items():
            getter = (lambda n=name, i=initial: self.plant.output(n) if self.plant is not None else i)
            if kind == "Boolean":
                self.register_variable(Boolean(name, causality=Fmi2Causality.output,
                                               variability=Fmi2Variability.discrete, initial=Fmi2Initial.exact,
                                               getter=getter))
            else:
                self.register_variable(Real(name, causality=Fmi2Causality.output,
                                            variability=Fmi2Variability.continuous, initial=Fmi2Initial.exact,
                                            getter=getter))
        try:
            self.gripper = _import_plant()
        except ImportError as exc:
            self._fail(f"GripperPlant FMU: the plant model cannot be imported in this Python ({sys.executable}, "
                       f"{sys.version.split()[0]}): {exc}. Install the FMU's dependencies into it: "
                       f"pip install {' '.join(repr(r) for r in self.spec['requirements'])}")

    def _fail(self, message):
        self._failure = message
        self.log(message, Fmi2Status.error)

    def _input_value(self, name):
        return self.pending[name]

    def _set_input(self, name, value):
        value = float(value)
        if not 0.0 <= value <= 1.0:
            self.log(f"input {name} = {value!r} is not allowed: must be in [0, 1]", Fmi2Status.error)
            raise ValueError(f"input {name} = {value!r} outside [0, 1]")
        self.pending[name] = value
        if self.plant is not None:
            self.plant.set_input(name, value)

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.start_time = float(start_time)

    def enter_initialization_mode(self):
        if self._failure:
            raise RuntimeError(self._failure)

    def exit_initialization_mode(self):
        if self._failure:
            raise RuntimeError(self._failure)
        values = {name: getattr(self, name) for name in self.spec["parameters"]}
        for name, value in values.items():
            unit, _description, _default, lo, hi, lo_open = self.spec["parameters"][name]
            if not ((lo < value if lo_open else lo <= value) and value <= hi):
                self._fail(f"parameter {name} = {value!r} {unit} is not allowed: must be in "
                           f"{'(' if lo_open else '['}{lo!r}, {hi!r}] {unit}")
                raise ValueError(self._failure)
        self.plant = self.make_plant(values)
        for name, value in self.pending.items():
            self.plant.set_input(name, value)

    def make_plant(self, values):
        """A GripperPlant from the FMU parameter values (SI; supply pressure gauge)."""
        g = self.gripper
        params, numerics = apply_parameters(values, g.GripperParams(), g.Numerics())
        return g.GripperPlant(params, numerics, t0=self.start_time)

    def do_step(self, current_time, step_size):
        try:
            self.plant.do_step(current_time, step_size)
        except (ArithmeticError, ValueError) as exc:   # PlantNumericalError is an ArithmeticError
            self.log(f"GripperPlant step from t = {current_time!r} s by {step_size!r} s failed: {exc}",
                     Fmi2Status.error)
            return False
        return True

    def _get_fmu_state(self):
        return self.plant.get_state(), dict(self.pending)

    def _set_fmu_state(self, state):
        plant_state, pending = state
        self.plant.set_state(plant_state)
        self.pending = dict(pending)
