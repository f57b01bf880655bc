"""The pythonfmu slave that exports :class:`plant_models.gripper.GripperPlant` as an FMI 2.0 co-simulation FMU.

A thin adapter: FMI variables are the plant's ports under the same names, parameters map onto ``GripperParams``
and ``Numerics`` fields (every leaf of the parameter tree, units in ``FIELDS``), ``do_step`` is
``GripperPlant.do_step`` and the FMU state is the plant's whole state (``GripperPlant.get_state`` / ``set_state``:
continuous state, valve delay lines, time, counters), because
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
import math
import os
import sys
from dataclasses import replace

from pythonfmu import (Boolean, DefaultExperiment, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer,
                       Real, String)
from pythonfmu.enums import Fmi2Status

OPTIONS_FILE = "gripper_fmu.json"
# What the FMU's Python needs besides the standard library (pythonfmu itself ships inside the FMU).
REQUIREMENTS = ("numpy>=1.26,<3", "scipy>=1.11,<2")
FINGER_REQUIREMENTS = {"rom": (), "pymunk": ("pymunk>=6.6,<8",)}

# Every leaf field of GripperParams and Numerics is an FMU parameter. Field name -> (unit, description, low, high,
# low excluded) for numbers, (None, description, choices) for strings. Units SI; "1" dimensionless.
FIELDS = {
    # valves (plant_models/valve.py)
    "sonic_conductance": ("m3/(s.Pa)", "sonic conductance C (ISO 6358)", 0.0, 1e-6, True),
    "critical_ratio": ("1", "critical pressure ratio b (ISO 6358)", 0.0, 0.999, True),
    "laminar_ratio": ("1", "pressure ratio above which the flow is laminar", 0.9, 0.9999, False),
    "time_constant": ("s", "opening lag time constant", 0.0, 1.0, False),
    "dead_time": ("s", "dead time from command to coil", 0.0, 1.0, False),
    "coil_power": ("W", "coil power while energised", 0.0, 100.0, False),
    "drive": (None, "drive mode", ("onoff", "proportional", "pwm")),
    "pwm_frequency": ("Hz", "PWM carrier frequency", 1.0, 1e5, False),
    # chambers (plant_models/chamber.py)
    "dead_volume": ("m3", "dead volume", 0.0, 1e-2, True),
    "wall_compliance": ("m3/Pa", "wall compliance, volume growth per gauge pressure", 0.0, 1e-7, False),
    "polytropic_exponent": ("1", "polytropic exponent (1 isothermal .. 1.4 adiabatic)", 1.0, 1.4, False),
    "leak_conductance": ("m3/(s.Pa)", "leak orifice sonic conductance (0: tight)", 0.0, 1e-6, False),
    "leak_critical_ratio": ("1", "leak orifice critical pressure ratio", 0.0, 0.999, True),
    "unit_area": ("m2", "bending unit effective area", 0.0, 1e-2, True),
    "unit_stiffness": ("N/m", "bending unit tip stiffness", 0.0, 1e6, True),
    "units": ("1", "bending units fed by the chamber", 0, 2, False),
    # supply and atmosphere (plant_models/chamber.py Environment); the supply is gauge in the FMU
    "supply_pressure": ("Pa", "supply pressure, gauge", 0.0, 2e6, False),
    "supply_temperature": ("K", "supply air temperature", 200.0, 400.0, False),
    "atmosphere_pressure": ("Pa", "atmosphere pressure, absolute", 5e4, 1.2e5, False),
    "atmosphere_temperature": ("K", "atmosphere temperature", 200.0, 400.0, False),
    # ribbon (plant_models/ribbon.py)
    "E": ("Pa", "Young's modulus", 0.0, 1e12, True),
    "rho": ("kg/m3", "density", 0.0, 1e5, True),
    "h": ("m", "width", 0.0, 1.0, True),
    "t": ("m", "thickness", 0.0, 0.1, True),
    "l": ("m", "effective half length", 0.0, 10.0, True),
    "D": ("m", "prestressing distance (end shortening)", 0.0, 10.0, True),
    "tilt": ("rad", "inward tilt of the finger", -0.8, 0.8, False),
    "L_f": ("m", "installation gap between the fingers", 0.0, 10.0, False),
    "rigidity_factor": ("1", "multiplier on the flat ribbon's bending rigidity", 0.0, 100.0, True),
    "ends": (None, "end conditions", ("clamped", "pinned")),
    # finger pair (plant_models/finger_rom.py)
    "loss_factor": ("1", "material loss factor tan(delta)", 0.0, 1.0, False),
    "load_offset": ("1", "push point offset from the middle, fraction of 2 l", 0.0, 0.2, False),
    "pad_stiffness": ("N/m", "silicone pad contact stiffness", 0.0, 1e8, True),
    "pad_damping": ("N.s/m", "silicone pad contact damping", 0.0, 1e4, False),
    "payload_diameter": ("m", "diameter of the payload between the fingers (0: none)", 0.0, 1.0, False),
    "payload_mass": ("kg", "mass of the payload between the fingers", 0.0, 100.0, False),
    "friction": ("1", "pad-payload friction coefficient", 0.0, 10.0, False),
    "air_density": ("kg/m3", "air density for the ribbon's drag", 0.0, 100.0, False),
    "drag_coefficient": ("1", "drag coefficient of the ribbon", 0.0, 10.0, False),
    "state_band": ("1", "open/closed band, fraction of the open-to-closed gap stroke", 0.0, 0.5, True),
    # motor push (plant_models/gripper.py MotorPush), the motor-driven gripper's actuator
    "force": ("N", "constant force on the ribbon's middle, > 0 closes", -1e3, 1e3, False),
    "t_on": ("s", "time the push starts", 0.0, math.inf, False),
    "t_off": ("s", "time the push ends (inf: never)", 0.0, math.inf, False),
    # the pymunk chain (plant_models/pymunk_finger.py ChainParams), FMUs built with --finger pymunk
    "N": ("1", "segments per ribbon (even)", 4, 1024, False),
    "imperfection": ("rad", "peak of the stress-free angle imperfection", 0.0, 0.1, False),
    "seed": ("1", "seed of the imperfection's shape", 0, 2 ** 31 - 1, False),
    "dt": ("s", "forced pymunk step (0: the stable step)", 0.0, 1e-2, False),
    "step_safety": ("1", "pymunk step as a fraction of 1/omega_max", 0.0, 1.0, True),
    "pad_thickness": ("m", "silicone coating per side", 0.0, 0.1, False),
    "pad_friction": ("1", "pad-payload friction coefficient", 0.0, 10.0, False),
    "pad_extent": ("1", "coated part of the ribbon, fraction of 2 l", 0.0, 1.0, True),
    "gravity": ("m/s2", "gravity along -y of the world", 0.0, 100.0, False),
    "collision_slop": ("m", "allowed contact overlap", 0.0, 1e-2, False),
    "iterations": ("1", "pymunk solver iterations", 1, 1000, False),
    "energy_limit": ("1", "blow-up threshold, multiple of the energy budget", 1.0, 1e6, False),
    "check_interval": ("s", "time between whole-chain checks", 0.0, 1.0, True),
    # the plant's integrator (plant_models/gripper.py Numerics)
    "method": (None, "integration method", ("sdirk2", "rk4", "scipy")),
    "step": ("s", "internal integration step", 0.0, 0.1, True),
    "on_unstable": (None, "explicit step beyond its stability limit", ("refuse", "substep")),
    "rtol": ("1", "Newton relative tolerance", 0.0, 0.1, True),
    "scipy_rtol": ("1", "relative tolerance of the scipy reference path", 0.0, 0.1, True),
}
# Dataclass path prefix -> FMU name prefix and the description's owner; overrides for the names.
PREFIXES = {
    "": ("", ""), "env": ("", ""), "close_chamber": ("chamber_", "closing chamber "),
    "release_chamber": ("release_chamber_", "release chamber "), "inlet": ("inlet_", "closing chamber inlet valve "),
    "exhaust": ("exhaust_", "closing chamber exhaust valve "),
    "release_inlet": ("release_inlet_", "release chamber inlet valve "),
    "release_exhaust": ("release_exhaust_", "release chamber exhaust valve "),
    "finger": ("finger_", "finger pair: "), "finger.ribbon": ("ribbon_", "ribbon: "),
    "numerics": ("integrator_", "plant "), "motor": ("motor_", "motor push: "), "chain": ("chain_", "pymunk chain: "),
}
NAME_OVERRIDES = {"finger.payload_mass": "payload_mass", "finger.payload_diameter": "payload_diameter",
                  "numerics.step": "internal_step"}

INPUT_DESCRIPTIONS = {
    "inlet_valve_cmd": "closing chamber inlet valve command, 0 closed .. 1 open",
    "exhaust_valve_cmd": "closing chamber exhaust valve command, 0 closed .. 1 open",
    "release_inlet_valve_cmd": "release chamber inlet valve command, 0 closed .. 1 open",
    "release_exhaust_valve_cmd": "release chamber exhaust valve command, 0 closed .. 1 open",
}


# --- build time: the interface from the plant itself --------------------------------------------------------------
def check_finger(finger):
    """Raise ValueError unless ``finger`` is "rom" (GripperPlant) or "pymunk" (PymunkGripperPlant)."""
    if finger not in FINGER_REQUIREMENTS:
        raise ValueError(f"finger = {finger!r} is not allowed: one of {', '.join(FINGER_REQUIREMENTS)}")


def _leaves(obj, path=()):
    """(path, value) of every non-dataclass field under the dataclass ``obj``."""
    for name in obj.__dataclass_fields__:
        value = getattr(obj, name)
        if hasattr(value, "__dataclass_fields__"):
            yield from _leaves(value, path + (name,))
        else:
            yield path + (name,), value


def _set(obj, path, value):
    """``obj`` (a frozen dataclass) with the field at ``path`` replaced."""
    if len(path) == 1:
        return replace(obj, **{path[0]: value})
    return replace(obj, **{path[0]: _set(getattr(obj, path[0]), path[1:], value)})


def parameter_table(params, numerics, chain=None):
    """{FMU name: (path, kind, unit, description, value, limits)} for every leaf of ``params``, ``numerics`` and
    (pymunk fingers) ``chain``.

    ``path`` starts with "numerics" / "chain" for those; ``value`` is SI with the supply pressure gauge and a chain
    ``dt`` of None as 0; ``limits`` is (low, high, low excluded) for numbers, the tuple of choices for strings. A field
    missing from ``FIELDS`` is not exposed (and :func:`fmu_parameters` then refuses a plant that changes it).
    """
    table = {}
    leaves = list(_leaves(params)) + [(("numerics",) + p, v) for p, v in _leaves(numerics)]
    if chain is not None:
        leaves += [(("chain",) + p, 0.0 if p == ("dt",) and v is None else v) for p, v in _leaves(chain)]
    for path, value in leaves:
        info = FIELDS.get(path[-1])
        if info is None or not isinstance(value, (bool, int, float, str)):
            continue
        prefix, owner = PREFIXES[".".join(path[:-1])]
        name = NAME_OVERRIDES.get(".".join(path), prefix + path[-1])
        kind = {str: "String", bool: "Boolean", int: "Integer"}.get(type(value), "Real")
        if path == ("env", "supply_pressure"):
            value = value - params.env.atmosphere_pressure
        limits = info[2] if kind == "String" else info[2:]
        table[name] = (list(path), kind, info[0], owner + info[1], value, limits)
    return table


def fmu_parameters(params, numerics, chain=None):
    """The FMU parameter values (SI, supply gauge) that reproduce ``params``, ``numerics`` and ``chain``.

    Raises ValueError naming the fields that cannot be expressed as FMU parameters, since an FMU given the rest would
    silently run another plant.
    """
    table = parameter_table(params, numerics, chain)
    values = {name: row[4] for name, row in table.items()}
    blank_chain = None if chain is None else type(chain)()
    rebuilt, rebuilt_numerics, rebuilt_chain = apply_parameters(values, table, type(params)(), type(numerics)(),
                                                                blank_chain)
    differ = [f for f in params.__dataclass_fields__ if getattr(rebuilt, f) != getattr(params, f)]
    differ += ["numerics"] if rebuilt_numerics != numerics else []
    differ += ["chain"] if rebuilt_chain != chain else []
    if differ:
        raise ValueError(f"plant parameters in {', '.join(differ)} cannot all be expressed as FMU parameters")
    return values


def apply_parameters(values, table, params, numerics, chain=None):
    """(params, numerics, chain) with the FMU parameter ``values`` written in at the paths of ``table``."""
    roots = {"numerics": numerics, "chain": chain}
    for name, value in values.items():
        path = list(table[name][0])
        if path == ["env", "supply_pressure"]:
            value = value + params.env.atmosphere_pressure
        if path == ["chain", "dt"] and value == 0.0:
            value = None
        if path[0] in roots:
            roots[path[0]] = _set(roots[path[0]], path[1:], value)
        else:
            params = _set(params, path, value)
    return params, roots["numerics"], roots["chain"]


def interface_spec(finger="rom"):
    """The FMU's variables, taken from the plant itself (runs where the plant imports)."""
    from plant_models.gripper import GripperParams, GripperPlant, Numerics

    check_finger(finger)
    params, numerics, chain = GripperParams(), Numerics(), None
    if finger == "pymunk":
        from plant_models.gripper_pymunk import PymunkGripperPlant
        from plant_models.pymunk_finger import ChainParams

        chain = ChainParams()
        plant = PymunkGripperPlant(params, numerics, chain)
    else:
        plant = GripperPlant(params, numerics)
    initial = plant.outputs()
    outputs = {name: ["Boolean" if isinstance(initial[name], bool) else "Real", unit, description,
                      initial[name] if isinstance(initial[name], bool) else float(initial[name])]
               for name, (unit, description) in plant.OUTPUTS.items()}
    return {
        "finger": finger,
        "can_get_and_set_state": finger == "rom",   # the pymunk space cannot be restored bit-exactly
        "requirements": list(REQUIREMENTS + FINGER_REQUIREMENTS[finger]),
        "inputs": {name: ["1", INPUT_DESCRIPTIONS.get(name, name)] for name in plant.INPUTS},
        "parameters": {name: list(row) for name, row in parameter_table(params, numerics, chain).items()},
        "outputs": outputs,
    }


def variable_table(spec):
    """{name: {"unit", "description", "min", "max"}} for cosim.fmu_build's modelDescription patch."""
    table = {n: {"unit": u, "description": d, "min": 0.0, "max": 1.0} for n, (u, d) in spec["inputs"].items()}
    for n, (_path, kind, unit, description, _value, limits) in spec["parameters"].items():
        table[n] = {"unit": unit if kind == "Real" else None, "description": description}
        if kind in ("Real", "Integer"):
            table[n].update(min=limits[0], max=limits[1])
    for n, (kind, u, d, _) in spec["outputs"].items():
        table[n] = {"unit": u if kind == "Real" else None, "description": d}
    return table


def _import_plant(finger):
    """plant_models.gripper, after importing everything the finger model needs (so a missing one shows here)."""
    from plant_models import gripper

    if finger == "pymunk":
        import pymunk  # noqa: F401  (imported lazily by the plant; a missing pymunk must be reported now)

        from plant_models import gripper_pymunk  # noqa: F401
    return gripper


class GripperPlant(Fmi2Slave):
    """The gripper plant (two pneumatic chambers, four valves, bistable finger pair); SI units, gauge pressures."""

    author = "hcm-gripper-bench"
    description = ("Bistable pneumatic hair-clip gripper: closing and release chambers with ISO 6358 valves "
                   "driving a reduced-order buckled-ribbon finger pair (plant_models.gripper.GripperPlant)")
    # what an importer runs by default: 0.5 s (a fill and a snap) at the scenes' 0.5 ms communication step
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=0.5, step_size=5e-4)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        with open(os.path.join(self.resources, OPTIONS_FILE)) as f:
            self.spec = json.load(f)
        self.plant = None
        self.start_time = 0.0
        self.pending = {}
        self._failure = None
        for name, (_path, kind, _unit, _description, value, _limits) in self.spec["parameters"].items():
            setattr(self, name, value)
            variable = {"Real": Real, "Integer": Integer, "String": String, "Boolean": Boolean}[kind]
            self.register_variable(variable(name, causality=Fmi2Causality.parameter,
                                            variability=Fmi2Variability.fixed, initial=Fmi2Initial.exact))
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
            self.gripper = _import_plant(self.spec["finger"])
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
            problem = self._check(name, value)
            if problem:
                self._fail(problem)
                raise ValueError(problem)
        try:
            self.plant = self.make_plant(values)
        except Exception as exc:   # whatever the plant refuses, the importer must read why
            self._fail(f"GripperPlant FMU: the plant cannot be built from these parameters: {exc}")
            raise
        for name, value in self.pending.items():
            self.plant.set_input(name, value)

    def _check(self, name, value):
        """A one-line complaint about parameter ``name`` = ``value``, or None if it is allowed."""
        _path, kind, unit, _description, _default, limits = self.spec["parameters"][name]
        if kind == "String":
            if value not in limits:
                return f"parameter {name} = {value!r} is not allowed: one of {', '.join(limits)}"
            return None
        lo, hi, lo_open = limits
        if not ((lo < value if lo_open else lo <= value) and value <= hi):
            return (f"parameter {name} = {value!r} {unit} is not allowed: must be in "
                    f"{'(' if lo_open else '['}{lo!r}, {hi!r}] {unit}")
        return None

    def make_plant(self, values):
        """A GripperPlant from the FMU parameter values (SI; supply pressure gauge)."""
        g = self.gripper
        if self.spec["finger"] == "pymunk":
            from plant_models.gripper_pymunk import PymunkGripperPlant
            from plant_models.pymunk_finger import ChainParams

            params, numerics, chain = apply_parameters(values, self.spec["parameters"], g.GripperParams(),
                                                       g.Numerics(), ChainParams())
            return PymunkGripperPlant(params, numerics, chain, t0=self.start_time)
        params, numerics, _ = apply_parameters(values, self.spec["parameters"], g.GripperParams(), g.Numerics())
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
