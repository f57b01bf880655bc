"""Scene files: TOML with unit-suffixed keys, validated against one schema, converted to SI plant parameters.

Every key names its unit (``pressure_kPa``, ``dead_volume_cm3``); this module is the edge where those become SI.
A bad scene raises :class:`SceneError` with one line: the file, the key, the value and what is allowed (with a "did
you mean" for a misspelt key). Nothing is built or imported here beyond the plant's parameter dataclasses.
"""

import difflib
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from cosim.errors import SceneError
from plant_models.chamber import ChamberParams, Environment
from plant_models.constants import P_ATM
from plant_models.finger_rom import FingerParams
from plant_models.gripper import INPUTS, GripperParams, Numerics
from plant_models.integrators import METHODS
from plant_models.ribbon import RIBBON_MOTOR, RIBBON_PNEUMATIC
from plant_models.valve import DRIVES, ValveParams

L_PER_S_BAR = 1e-3 / 1e5    # l/(s bar) -> m^3/(s Pa)


@dataclass(frozen=True)
class Key:
    """One scene key: its type, the factor to SI, the SI field it sets and its allowed range (in scene units)."""

    target: str
    kind: type = float
    factor: float = 1.0
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    choices: tuple = ()

    def allowed(self):
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.kind is bool:
            return "true or false"
        parts = []
        if self.lo > -math.inf:
            parts.append(f"{'>' if self.lo_open else '>='} {self.lo:g}")
        if self.hi < math.inf:
            parts.append(f"<= {self.hi:g}")
        what = {float: "a number", int: "an integer", str: "a string"}[self.kind]
        return what + (" " + " and ".join(parts) if parts else "")


def _num(target, factor=1.0, lo=-math.inf, hi=math.inf, lo_open=False, kind=float):
    return Key(target, kind, factor, lo, hi, lo_open)


def _choice(target, choices):
    return Key(target, str, choices=tuple(choices))


VALVE_KEYS = {
    "sonic_conductance_l_per_s_bar": _num("sonic_conductance", L_PER_S_BAR, 0.0, 100.0),
    "critical_ratio": _num("critical_ratio", 1.0, 0.0, 0.9),
    "laminar_ratio": _num("laminar_ratio", 1.0, 0.9, 0.9999),
    "time_constant_ms": _num("time_constant", 1e-3, 0.0, 1000.0),
    "dead_time_ms": _num("dead_time", 1e-3, 0.0, 1000.0),
    "coil_power_W": _num("coil_power", 1.0, 0.0, 100.0),
    "drive": _choice("drive", DRIVES),
    "pwm_frequency_Hz": _num("pwm_frequency", 1.0, 1.0, 1e5),
}
CHAMBER_KEYS = {
    "dead_volume_cm3": _num("dead_volume", 1e-6, 0.0, 1e4, lo_open=True),
    "wall_compliance_cm3_per_kPa": _num("wall_compliance", 1e-6 / 1e3, 0.0, 100.0),
    "polytropic_exponent": _num("polytropic_exponent", 1.0, 1.0, 1.4),
    "leak_conductance_l_per_s_bar": _num("leak_conductance", L_PER_S_BAR, 0.0, 100.0),
    "unit_area_mm2": _num("unit_area", 1e-6, 0.0, 1e4, lo_open=True),
    "unit_stiffness_N_per_m": _num("unit_stiffness", 1.0, 0.0, 1e6, lo_open=True),
    "units": _num("units", 1.0, 0, 2, kind=int),
}
RIBBON_KEYS = {
    "preset": _choice("preset", ("pneumatic", "motor")),
    "youngs_modulus_MPa": _num("E", 1e6, 0.0, 1e6, lo_open=True),
    "density_kg_per_m3": _num("rho", 1.0, 0.0, 1e5, lo_open=True),
    "width_mm": _num("h", 1e-3, 0.0, 1e3, lo_open=True),
    "thickness_mm": _num("t", 1e-3, 0.0, 100.0, lo_open=True),
    "half_length_mm": _num("l", 1e-3, 0.0, 1e4, lo_open=True),
    "prestress_mm": _num("D", 1e-3, 0.0, 1e4, lo_open=True),
    "tilt_deg": _num("tilt", math.pi / 180.0, -45.0, 45.0),
    "installation_gap_mm": _num("L_f", 1e-3, 0.0, 1e4),
    "rigidity_factor": _num("rigidity_factor", 1.0, 0.0, 100.0, lo_open=True),
    "ends": _choice("ends", ("clamped", "pinned")),
    "loss_factor": _num("loss_factor", 1.0, 0.0, 1.0),
    "load_offset": _num("load_offset", 1.0, 0.0, 0.2),
}
RIBBON_MODEL_FIELDS = ("loss_factor", "load_offset")   # reduced-order finger fields set from [ribbon]
PAD_KEYS = {
    "stiffness_N_per_m": _num("pad_stiffness", 1.0, 0.0, 1e8, lo_open=True),
    "damping_Ns_per_m": _num("pad_damping", 1.0, 0.0, 1e4),
    "friction": _num("friction", 1.0, 0.0, 10.0),
}
PAYLOAD_KEYS = {
    "diameter_mm": _num("payload_diameter", 1e-3, 0.0, 1e3),
    "mass_g": _num("payload_mass", 1e-3, 0.0, 1e5),
}
NUMERICS_KEYS = {
    "method": _choice("method", METHODS),
    "step_ms": _num("step", 1e-3, 0.0, 100.0, lo_open=True),
    "on_unstable": _choice("on_unstable", ("refuse", "substep")),
    "rtol": _num("rtol", 1.0, 0.0, 0.1, lo_open=True),
    "macro_step_ms": _num("macro_step", 1e-3, 0.0, 1000.0, lo_open=True),
    "error_estimate": Key("error_estimate", bool),
}
SUPPLY_KEYS = {
    "pressure_kPa": _num("supply_pressure", 1e3, 0.0, 2000.0),         # gauge
    "temperature_K": _num("supply_temperature", 1.0, 200.0, 400.0),
}
ATMOSPHERE_KEYS = {
    "pressure_kPa": _num("atmosphere_pressure", 1e3, 50.0, 120.0),      # absolute
    "temperature_K": _num("atmosphere_temperature", 1.0, 200.0, 400.0),
}
TOP_KEYS = {
    "name": Key("name", str),
    "description": Key("description", str),
    "duration_s": _num("duration", 1.0, 0.0, 3600.0, lo_open=True),
    "plant": _choice("plant", ("direct", "fmu")),
    "finger": _choice("finger", ("rom", "pymunk")),
}
COMMAND_KEYS = {"t_s": _num("t", 1.0, 0.0, 3600.0), **{name: _num(name, 1.0, 0.0, 1.0) for name in INPUTS}}

SECTIONS = {
    "supply": SUPPLY_KEYS, "atmosphere": ATMOSPHERE_KEYS, "chamber": CHAMBER_KEYS,
    "release_chamber": CHAMBER_KEYS, "ribbon": RIBBON_KEYS, "pads": PAD_KEYS, "payload": PAYLOAD_KEYS,
    "numerics": NUMERICS_KEYS, "valves": None, "commands": None,
}
VALVES = ("inlet", "exhaust", "release_inlet", "release_exhaust")


@dataclass(frozen=True)
class Command:
    """Plant inputs set at time t (s)."""

    t: float
    values: dict


@dataclass(frozen=True)
class Scene:
    """A validated scene: SI plant parameters, numerics, the command schedule and what to build."""

    name: str
    path: Path
    duration: float
    plant: str
    finger: str
    params: GripperParams
    numerics: Numerics
    macro_step: float
    commands: tuple = ()
    error_estimate: bool = True      # re-run at half the step and report the difference (docs/numerics.md)
    description: str = ""
    sections: frozenset = field(default_factory=frozenset)


class _Reader:
    """Checks one table against its keys, collecting SI values for the dataclass fields they set."""

    def __init__(self, path):
        self.path = path

    def fail(self, where, msg):
        raise SceneError(f"{self.path}: {where}: {msg}")

    def table(self, where, data, keys):
        if not isinstance(data, dict):
            self.fail(where, f"must be a table, got {type(data).__name__}")
        out = {}
        for name, value in data.items():
            if name not in keys:
                self.unknown(where, name, keys)
            out[keys[name].target] = self.value(f"{where}.{name}" if where else name, value, keys[name])
        return out

    def unknown(self, where, name, keys):
        close = difflib.get_close_matches(name, list(keys), n=1, cutoff=0.6)
        hint = f"; did you mean {close[0]!r}?" if close else f"; allowed keys: {', '.join(sorted(keys))}"
        self.fail(f"{where}.{name}" if where else name, f"unknown key{hint}")

    def value(self, where, value, key: Key):
        if key.kind is bool:
            if not isinstance(value, bool):
                self.fail(where, f"= {value!r} must be {key.allowed()}")
            return value
        if key.kind is str:
            if not isinstance(value, str):
                self.fail(where, f"= {value!r} must be {key.allowed()}")
            if key.choices and value not in key.choices:
                close = difflib.get_close_matches(value, key.choices, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                self.fail(where, f"= {value!r} must be {key.allowed()}{hint}")
            return value
        ok_type = isinstance(value, int) if key.kind is int else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok_type or (isinstance(value, float) and not math.isfinite(value)):
            self.fail(where, f"= {value!r} must be {key.allowed()}")
        below = value <= key.lo if key.lo_open else value < key.lo
        if below or value > key.hi:
            self.fail(where, f"= {value!r} is out of range: must be {key.allowed()}")
        return key.kind(value * key.factor) if key.kind is int else value * key.factor


def load_scene(path) -> Scene:
    """Read and validate a scene file; raises SceneError (nothing is written) on any problem."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SceneError(f"{path}: no such scene file") from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{path}: not valid TOML: {exc}") from None
    rd = _Reader(path)
    top = {k: v for k, v in data.items() if k not in SECTIONS}
    for name in data:
        if name not in SECTIONS and name not in TOP_KEYS:
            rd.unknown("", name, {**TOP_KEYS, **SECTIONS})
    top = rd.table("", top, TOP_KEYS)
    if "duration" not in top:
        rd.fail("duration_s", "is required (simulated time, s)")
    sections = {name: rd.table(f"[{name}]", data.get(name, {}), keys)
                for name, keys in SECTIONS.items() if keys is not None}
    env = _environment(rd, sections["supply"], sections["atmosphere"])
    valves = _valves(rd, data.get("valves", {}))
    ribbon_values = dict(sections["ribbon"])
    model_values = {k: ribbon_values.pop(k) for k in RIBBON_MODEL_FIELDS if k in ribbon_values}
    ribbon = _ribbon(rd, ribbon_values)
    finger = FingerParams(ribbon=ribbon, **model_values, **sections["pads"], **sections["payload"])
    params = GripperParams(
        env=env, close_chamber=ChamberParams(**sections["chamber"]),
        release_chamber=ChamberParams(**sections["release_chamber"]), finger=finger, **valves)
    num = dict(sections["numerics"])
    macro = num.pop("macro_step", 0.5e-3)
    error_estimate = num.pop("error_estimate", True)
    numerics = Numerics(**num)
    if numerics.step > macro:
        rd.fail("[numerics].step_ms", f"= {numerics.step * 1e3:g} must not exceed macro_step_ms ({macro * 1e3:g})")
    commands = _commands(rd, data.get("commands", []), top["duration"])
    return Scene(name=top.get("name", path.stem), path=path, duration=top["duration"],
                 plant=top.get("plant", "direct"), finger=top.get("finger", "rom"), params=params,
                 numerics=numerics, macro_step=macro, commands=commands, error_estimate=error_estimate,
                 description=top.get("description", ""), sections=frozenset(data))


def _environment(rd, supply, atmosphere):
    p_atm = atmosphere.get("atmosphere_pressure", P_ATM)
    env = Environment(atmosphere_pressure=p_atm,
                      atmosphere_temperature=atmosphere.get("atmosphere_temperature", 293.15),
                      supply_pressure=p_atm + supply.get("supply_pressure", 150e3),
                      supply_temperature=supply.get("supply_temperature", 293.15))
    return env


def _valves(rd, data):
    if not isinstance(data, dict):
        rd.fail("[valves]", "must be a table of [valves.<name>] tables")
    out = {}
    for name, table in data.items():
        if name not in VALVES:
            rd.unknown("[valves]", name, dict.fromkeys(VALVES))
        valve = ValveParams(**rd.table(f"[valves.{name}]", table, VALVE_KEYS))
        if valve.laminar_ratio <= valve.critical_ratio:
            rd.fail(f"[valves.{name}].laminar_ratio", f"= {valve.laminar_ratio:g} must exceed critical_ratio "
                    f"({valve.critical_ratio:g})")
        out[name] = valve
    return out


def _ribbon(rd, values):
    base = RIBBON_MOTOR if values.pop("preset", "pneumatic") == "motor" else RIBBON_PNEUMATIC
    ribbon = replace(base, **values)
    if ribbon.D >= ribbon.length:
        rd.fail("[ribbon].prestress_mm", f"= {ribbon.D * 1e3:g} must be below the ribbon's length "
                f"2 l = {ribbon.length * 1e3:g} mm")
    return ribbon


def _commands(rd, data, duration):
    if not isinstance(data, list):
        rd.fail("commands", "must be an array of tables [[commands]] with t_s and plant inputs")
    out, last = [], -1.0
    for i, table in enumerate(data):
        where = f"[[commands]] #{i + 1}"
        values = rd.table(where, table, COMMAND_KEYS)
        if "t" not in values:
            rd.fail(where, "needs t_s (s)")
        t = values.pop("t")
        if t < last:
            rd.fail(f"{where}.t_s", f"= {t!r} must not precede the previous command at {last!r} s")
        if t > duration:
            rd.fail(f"{where}.t_s", f"= {t!r} is after the scene's end (duration_s = {duration!r})")
        if not values:
            rd.fail(where, f"sets no input; inputs are {', '.join(INPUTS)}")
        out.append(Command(t, values))
        last = t
    return tuple(out)


def schema_markdown():
    """The scene reference (docs/scenes.md), generated from the schema so that it cannot drift."""
    lines = ["# Scene files", "",
             "Generated by `python -m cosim.scene > docs/scenes.md` from `cosim/scene.py`; a test checks it is current.",
             "", "A scene is a TOML file. Every key carries its unit; values are converted to SI on loading. "
             "Top-level keys, then one table per section; `[valves.<name>]` for each of "
             + ", ".join(f"`{v}`" for v in VALVES) + "; `[[commands]]` entries set plant inputs at `t_s`.", ""]

    def table(title, keys):
        lines.extend([f"## {title}", "", "| key | allowed |", "|---|---|"])
        lines.extend(f"| `{name}` | {key.allowed()} |" for name, key in keys.items())
        lines.append("")

    table("top level", TOP_KEYS)
    for name, keys in SECTIONS.items():
        if keys is not None:
            table(f"[{name}]", keys)
    table("[valves.<name>]", VALVE_KEYS)
    table("[[commands]]", COMMAND_KEYS)
    return "\n".join(lines)


if __name__ == "__main__":
    print(schema_markdown())
