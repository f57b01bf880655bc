"""The plant's signals in one table: every input, output and parameter with its unit, causality, limits and meaning.

The FMU's variables (``cosim.fmu``), the scene keys' limits (``cosim.scene``), the recorder's columns and units
(``cosim.run``), the firmware's simulated HAL, the plot and the summary all read this table, so that a name, a unit or
a limit is written once. Units are SI (``"1"``: dimensionless); pressures are gauge at the plant's ports.
"""

import math
from dataclasses import dataclass

FINGERS = ("rom", "pymunk")


@dataclass(frozen=True)
class Signal:
    """One port of the plant. ``kind``: "Real" or "Boolean"; ``fingers``: the finger models that have it;
    ``recorded``: part of every scene's time series (others on request, scene ``record = [...]``)."""

    name: str
    unit: str
    causality: str               # "input" or "output"
    description: str
    kind: str = "Real"
    low: float = -math.inf
    high: float = math.inf
    fingers: tuple = FINGERS
    recorded: bool = True
    start: float = 0.0           # an input's value until it is first set
    optional: bool = False       # an input that a diagram may leave unconnected: it then holds ``start``


def _in(name, description, start=0.0, optional=False):
    return Signal(name, "1", "input", description, low=0.0, high=1.0, start=start, optional=optional)


def _out(name, unit, description, kind="Real", fingers=FINGERS, recorded=True):
    return Signal(name, unit, "output", description, kind, fingers=fingers, recorded=recorded)


VALVE_NAMES = ("inlet", "exhaust", "release_inlet", "release_exhaust")
_VALVE_WHAT = {"inlet": "closing chamber inlet", "exhaust": "closing chamber exhaust",
               "release_inlet": "release chamber inlet", "release_exhaust": "release chamber exhaust"}

SIGNALS = (
    *(_in(f"{v}_valve_cmd", f"{_VALVE_WHAT[v]} valve command, 0 closed .. 1 open") for v in VALVE_NAMES),
    _in("supply_on", "supply line: 1 at its pressure, 0 lost (at atmosphere); between, that fraction of its gauge "
                     "pressure", start=1.0, optional=True),
    _out("chamber_pressure", "Pa", "closing chamber pressure, gauge"),
    _out("release_chamber_pressure", "Pa", "release chamber pressure, gauge"),
    _out("chamber_temperature", "K", "closing chamber air temperature"),
    _out("finger_gap", "m", "gap between the fingers' pads at their middles (never below the contact gap: 0, or the "
                            "payload's diameter)"),
    _out("finger_deflection", "m", "ribbon middle deflection from its chord, + toward open"),
    _out("finger_velocity", "m/s", "rate of finger_deflection"),
    _out("finger_closed", "1", "the ribbon's middle is past its chord, in the closed well", "Boolean"),
    _out("finger_open", "1", "finger within the open band", "Boolean"),
    _out("pad_contact", "1", "a pad touches the other finger or the payload", "Boolean"),
    _out("pad_penetration", "m", "how far the penalty contact lets a pad overlap what it touches"),
    _out("squeeze_force", "N", "pad contact force on one finger"),
    _out("push_force", "N", "bending units' and motor's net force on one ribbon's middle, + toward open"),
    _out("air_mass_used", "kg", "air mass drawn from the supply"),
    _out("air_mass_vented", "kg", "air mass vented to atmosphere (exhausts and leaks)", recorded=False),
    _out("valve_energy", "J", "electrical energy of all valve coils"),
    _out("valve_power", "W", "electrical power of all valve coils now"),
    _out("payload_held", "1", "payload present, gripper closed and holding it", "Boolean"),
    *(_out(f"{v}_valve_opening", "1", f"{_VALVE_WHAT[v]} valve opening") for v in VALVE_NAMES),
    _out("left_open_time", "s", "when the gap last fell below the open well's end (the snap's onset), "
                                "interpolated; -1 before it has"),
    _out("contact_time", "s", "when a pad first touched after the latest left_open_time, interpolated; -1 before"),
    _out("payload_slip", "m", "payload's drop relative to the gripper base since the lift began", fingers=("pymunk",)),
    _out("payload_height", "m", "payload centre above its start, relative to the world", fingers=("pymunk",)),
    # scenes with a [pull] test, a [fabric] or a [drive] (plant_models.payload, .fabric, .drive); others leave them out
    _out("payload_pull", "N", "pull test's force on the payload, downward (0 before it and after the pull-out)",
         fingers=("pymunk",)),
    _out("payload_pulled_out", "1", "the payload has slipped under the pull test", "Boolean", fingers=("pymunk",)),
    _out("payload_sheets_lifted", "1", "fabric sheets lifted off the stack", fingers=("pymunk",)),
    _out("payload_top_sheet_only", "1", "the top sheet, and only it, is lifted", "Boolean", fingers=("pymunk",)),
    _out("drive_angle", "rad", "the servo drive's crank angle from its dead centre", fingers=("pymunk",)),
    _out("drive_force", "N", "the servo drive's push on each ribbon's middle, toward closed", fingers=("pymunk",)),
)

BY_NAME = {s.name: s for s in SIGNALS}
INPUTS = tuple(s.name for s in SIGNALS if s.causality == "input")
VALVE_INPUTS = tuple(f"{v}_valve_cmd" for v in VALVE_NAMES)
INPUT_START = {s.name: s.start for s in SIGNALS if s.causality == "input"}
OPTIONAL_INPUTS = {s.name: s.start for s in SIGNALS if s.causality == "input" and s.optional}


def outputs(finger):
    """The output signals of the plant with ``finger`` ("rom" or "pymunk"), in table order."""
    return tuple(s for s in SIGNALS if s.causality == "output" and finger in s.fingers)


def units(finger):
    """{output name: unit} of the plant with ``finger``."""
    return {s.name: s.unit for s in outputs(finger)}


@dataclass(frozen=True)
class Parameter:
    """One parameter field (the leaf name of a plant dataclass field): SI unit, meaning and allowed values.

    Numbers: ``low <= value <= high`` (``low_open``: ``low < value``); strings: one of ``choices``.
    """

    unit: str
    description: str
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    choices: tuple = ()

    def allows(self, value):
        if self.choices:
            return value in self.choices
        return (self.low < value if self.low_open else self.low <= value) and value <= self.high

    def allowed(self, unit=None, factor=1.0):
        """'one of ...' or the range, in ``unit`` (SI divided by ``factor``)."""
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        u = f" {unit or self.unit}" if (unit or self.unit) != "1" else ""
        lo, hi = self.low / factor, self.high / factor
        parts = ([f"{'>' if self.low_open else '>='} {lo:g}{u}"] if lo > -math.inf else []) + \
                ([f"<= {hi:g}{u}"] if hi < math.inf else [])
        return " and ".join(parts) or "any number"


def _p(unit, description, low=-math.inf, high=math.inf, low_open=False):
    return Parameter(unit, description, low, high, low_open)


# Leaf field name -> Parameter; plant_models' dataclasses are the fields' owners (docs/parameters.md: sources).
PARAMETERS = {
    # valves (plant_models/valve.py ValveParams)
    "sonic_conductance": _p("m3/(s.Pa)", "sonic conductance C (ISO 6358)", 0.0, 1e-6),
    "critical_ratio": _p("1", "critical pressure ratio b (ISO 6358)", 0.0, 0.9),
    "laminar_ratio": _p("1", "pressure ratio above which the flow is laminar", 0.9, 0.9999),
    "time_constant": _p("s", "armature lag time constant", 0.0, 1.0),
    "dead_time": _p("s", "dead time from the coil to the armature", 0.0, 1.0),
    "coil_power": _p("W", "coil power while energised", 0.0, 100.0),
    "drive": Parameter("", "drive mode", choices=("onoff", "proportional", "pwm")),
    "pwm_frequency": _p("Hz", "PWM carrier frequency", 1.0, 1e5),
    "closing_time": _p("s", "from the delayed switch-off to seated, from fully open", 0.0, 1.0, True),
    # chambers (plant_models/chamber.py ChamberParams)
    "dead_volume": _p("m3", "dead volume (floor 0.001 mm^3: a smaller one overflows the balance)", 1e-12, 1e-2),
    "wall_compliance": _p("m3/Pa", "wall compliance, volume growth per gauge pressure", 0.0, 1e-7),
    "polytropic_exponent": _p("1", "polytropic exponent (1 isothermal .. 1.4 adiabatic)", 1.0, 1.4),
    "leak_conductance": _p("m3/(s.Pa)", "leak orifice sonic conductance (0: tight)", 0.0, 1e-6),
    "leak_critical_ratio": _p("1", "leak orifice critical pressure ratio", 0.0, 0.9),
    "unit_area": _p("m2", "bending unit effective area", 0.0, 1e-2, True),
    "unit_stiffness": _p("N/m", "bending unit tip stiffness", 0.0, 1e6, True),
    "units": _p("1", "bending units fed by the chamber", 0, 2),
    # supply and atmosphere (plant_models/chamber.py Environment); the supply is gauge at the edges
    "supply_pressure": _p("Pa", "supply pressure, gauge", 0.0, 2e6),
    "supply_temperature": _p("K", "supply air temperature", 200.0, 400.0),
    "atmosphere_pressure": _p("Pa", "atmosphere pressure, absolute", 5e4, 1.2e5),
    "atmosphere_temperature": _p("K", "atmosphere temperature", 200.0, 400.0),
    # ribbon (plant_models/ribbon.py RibbonParams)
    "E": _p("Pa", "Young's modulus", 0.0, 1e12, True),
    "rho": _p("kg/m3", "density (floor: lighter than any solid)", 1.0, 1e5),
    "h": _p("m", "width (floor 1 um)", 1e-6, 1.0),
    "t": _p("m", "thickness (floor 1 um)", 1e-6, 0.1),
    "l": _p("m", "effective half length", 0.0, 10.0, True),
    "D": _p("m", "prestressing distance (end shortening)", 0.0, 10.0, True),
    "tilt": _p("rad", "inward tilt of the finger", -math.pi / 4, math.pi / 4),
    "L_f": _p("m", "installation gap between the fingers", 0.0, 10.0),
    "rigidity_factor": _p("1", "multiplier on the flat ribbon's bending rigidity", 0.0, 100.0, True),
    "ends": Parameter("", "end conditions", choices=("clamped", "pinned")),
    # finger pair (plant_models/finger_rom.py FingerParams)
    "loss_factor": _p("1", "material loss factor tan(delta)", 0.0, 1.0),
    "load_offset": _p("1", "push point offset from the middle, fraction of 2 l", 0.0, 0.2),
    "pad_stiffness": _p("N/m", "silicone pad contact stiffness", 0.0, 1e8, True),
    "pad_damping": _p("N.s/m", "silicone pad contact damping", 0.0, 1e4),
    "payload_diameter": _p("m", "diameter of the payload between the fingers (0: none)", 0.0, 1.0),
    "payload_mass": _p("kg", "mass of the payload between the fingers", 0.0, 100.0),
    "friction": _p("1", "pad-payload friction coefficient", 0.0, 10.0),
    "air_density": _p("kg/m3", "air density for the ribbon's drag", 0.0, 100.0),
    "drag_coefficient": _p("1", "drag coefficient of the ribbon", 0.0, 10.0),
    "state_band": _p("1", "open/closed band, fraction of the open-to-closed gap stroke", 0.0, 0.5, True),
    # motor push (plant_models/gripper.py MotorPush)
    "force": _p("N", "constant force on the ribbon's middle, > 0 closes", -1e3, 1e3),
    "t_on": _p("s", "time the push starts", 0.0, math.inf),
    "t_off": _p("s", "time the push ends (inf: never)", 0.0, math.inf),
    # the pymunk chain (plant_models/pymunk_finger.py ChainParams)
    "N": _p("1", "segments per ribbon (even)", 4, 512),
    "imperfection": _p("rad", "peak of the stress-free angle imperfection", 0.0, 0.1),
    "seed": _p("1", "seed of the imperfection's shape", 0, 2 ** 31 - 1),
    "dt": _p("s", "forced pymunk step (0: the stable step)", 0.0, 1e-2),
    "step_safety": _p("1", "pymunk step as a fraction of 1/omega_max", 0.0, 1.0, True),
    "pad_thickness": _p("m", "silicone coating per side", 0.0, 0.01),
    "pad_friction": _p("1", "pad-payload friction coefficient", 0.0, 10.0),
    "pad_extent": _p("1", "coated part of the ribbon, fraction of 2 l", 0.0, 1.0, True),
    "gravity": _p("m/s2", "gravity along -y of the world", 0.0, 100.0),
    "collision_slop": _p("m", "allowed contact overlap", 0.0, 1e-2),
    "iterations": _p("1", "pymunk solver iterations", 1, 1000),
    "energy_limit": _p("1", "blow-up threshold, multiple of the energy budget", 1.0, 1e6),
    "check_interval": _p("s", "time between whole-chain checks", 0.0, 1.0, True),
    # the plant's integrator (plant_models/gripper.py Numerics)
    "method": Parameter("", "integration method", choices=("esdirk3", "sdirk2", "rk4", "scipy")),
    "step": _p("s", "internal step: the largest (esdirk3), the fixed one (sdirk2, rk4)", 0.0, 0.1, True),
    "on_unstable": Parameter("", "explicit step beyond its stability limit", choices=("refuse", "substep")),
    "rtol": _p("1", "relative error tolerance (esdirk3) or Newton tolerance (sdirk2)", 0.0, 0.1, True),
    "newton_kappa": _p("1", "esdirk3's Newton stops at an iterate this fraction of the error scale off", 0.0, 1.0,
                       True),
    "scipy_rtol": _p("1", "relative tolerance of the scipy reference path", 0.0, 0.1, True),
    "coupling_step": _p("s", "operator-splitting step between the pymunk fingers and the chambers", 0.0, 0.1, True),
}


# ---- the parameters as named leaves (the FMU's parameter variables) --------------------------------------------
# Dataclass path prefix -> name prefix and the description's owner; overrides for names fixed by an issue.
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
    from dataclasses import replace

    if len(path) == 1:
        return replace(obj, **{path[0]: value})
    return replace(obj, **{path[0]: _set(getattr(obj, path[0]), path[1:], value)})


def parameter_table(params, numerics, chain=None):
    """{name: (path, kind, unit, description, value, limits)} for every leaf of ``params``, ``numerics`` and
    (pymunk fingers) ``chain`` that PARAMETERS describes.

    ``path`` starts with "numerics" / "chain" for those; ``value`` is SI with the supply pressure gauge and a chain
    ``dt`` of None as 0; ``limits`` is (low, high, low excluded) for numbers, the tuple of choices for strings. A
    field missing from ``PARAMETERS`` is not named (and :func:`named_parameters` then refuses a plant that changes it).
    """
    table = {}
    leaves = list(_leaves(params)) + [(("numerics",) + p, v) for p, v in _leaves(numerics)]
    if chain is not None:
        leaves += [(("chain",) + p, 0.0 if p == ("dt",) and v is None else v) for p, v in _leaves(chain)]
    for path, value in leaves:
        info = PARAMETERS.get(path[-1])
        if info is None or not isinstance(value, (bool, int, float, str)):
            continue
        prefix, owner = PREFIXES[".".join(path[:-1])]
        name = NAME_OVERRIDES.get(".".join(path), prefix + path[-1])
        kind = {str: "String", bool: "Boolean", int: "Integer"}.get(type(value), "Real")
        if path == ("env", "supply_pressure"):
            value = value - params.env.atmosphere_pressure
        limits = info.choices if kind == "String" else (info.low, info.high, info.low_open)
        table[name] = (list(path), kind, info.unit or "1", owner + info.description, value, limits)
    return table


def named_parameters(params, numerics, chain=None):
    """The named parameter values (SI, supply gauge) that reproduce ``params``, ``numerics`` and ``chain``.

    Raises ValueError naming the fields that cannot be expressed by name, since a plant given the rest would silently
    be another plant.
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
    """(params, numerics, chain) with the named parameter ``values`` written in at the paths of ``table``."""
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
