"""Scene files: TOML with unit-suffixed keys, validated against one schema, converted to SI plant parameters.

Every key names its unit (``pressure_kPa``, ``dead_volume_cm3``); this module is the edge where those become SI.
A bad scene raises :class:`SceneError` with one line: the file, the key, the value and what is allowed (with a "did
you mean" for a misspelt key). Nothing is built or imported here beyond the plant's parameter dataclasses.
"""

import datetime
import difflib
import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

from cosim.blocks import exact
from cosim.errors import SceneError
from cosim.scene_text import read_toml, shown, toml_text
from plant_models.chamber import ChamberParams, Environment
from plant_models.constants import P_ATM
from plant_models.finger_rom import FingerParams
from plant_models.gripper import INPUTS, GripperParams, Numerics
from plant_models.ribbon import RIBBON_MOTOR, RIBBON_PNEUMATIC
from plant_models.signals import PARAMETERS
from plant_models.valve import ValveParams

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
    nonempty: bool = False

    def allowed(self):
        if self.kind is tuple:
            return "an array of output names such as 'finger_open' or 'firmware.firmware_state'"
        if self.kind is list:
            return "an array of times in s, each >= 0"
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.kind is bool:
            return "true or false"
        parts = []
        if self.lo > -math.inf:
            parts.append(f"{'>' if self.lo_open else '>='} {self.lo:g}")
        if self.hi < math.inf:
            parts.append(f"<= {self.hi:g}")
        text = "a non-empty string" if self.nonempty else "a string"
        what = {float: "a number", int: "an integer", str: text}[self.kind]
        return what + (" " + " and ".join(parts) if parts else "")


def _num(target, factor=1.0, lo=-math.inf, hi=math.inf, lo_open=False, kind=float):
    return Key(target, kind, factor, lo, hi, lo_open)


def _choice(target, choices):
    return Key(target, str, choices=tuple(choices))


def _param(target, factor=1.0, kind=float, field=None):
    """A key for a plant parameter: its allowed range (or choices) is the plant's own (plant_models.signals
    PARAMETERS, which the FMU also reads), converted to the key's unit (SI divided by ``factor``)."""
    p = PARAMETERS[field or target]
    if p.choices:
        return _choice(target, p.choices)
    return Key(target, kind, factor, p.low / factor, p.high / factor, p.low_open)


VALVE_KEYS = {
    "sonic_conductance_l_per_s_bar": _param("sonic_conductance", L_PER_S_BAR),
    "critical_ratio": _param("critical_ratio"),
    "laminar_ratio": _param("laminar_ratio"),
    "time_constant_ms": _param("time_constant", 1e-3),
    "dead_time_ms": _param("dead_time", 1e-3),
    "coil_power_W": _param("coil_power"),
    "drive": _param("drive"),
    "pwm_frequency_Hz": _param("pwm_frequency"),
    "closing_time_ms": _param("closing_time", 1e-3),
}
CHAMBER_KEYS = {
    "dead_volume_cm3": _param("dead_volume", 1e-6),
    "wall_compliance_cm3_per_kPa": _param("wall_compliance", 1e-6 / 1e3),
    "polytropic_exponent": _param("polytropic_exponent"),
    "leak_conductance_l_per_s_bar": _param("leak_conductance", L_PER_S_BAR),
    "unit_area_mm2": _param("unit_area", 1e-6),
    "unit_stiffness_N_per_m": _param("unit_stiffness"),
    "units": _param("units", kind=int),
}
RIBBON_KEYS = {
    "preset": _choice("preset", ("pneumatic", "motor")),
    "youngs_modulus_MPa": _param("E", 1e6),
    "density_kg_per_m3": _param("rho"),
    "width_mm": _param("h", 1e-3),
    "thickness_mm": _param("t", 1e-3),
    "half_length_mm": _param("l", 1e-3),
    "prestress_mm": _param("D", 1e-3),
    "tilt_deg": _param("tilt", math.pi / 180.0),
    "installation_gap_mm": _param("L_f", 1e-3),
    "rigidity_factor": _param("rigidity_factor"),
    "ends": _param("ends"),
    "loss_factor": _param("loss_factor"),
    "load_offset": _param("load_offset"),
}
RIBBON_MODEL_FIELDS = ("loss_factor", "load_offset")   # reduced-order finger fields set from [ribbon]
PAD_KEYS = {
    "stiffness_N_per_m": _param("pad_stiffness"),
    "damping_Ns_per_m": _param("pad_damping"),
    "friction": _param("friction"),
}
PAYLOAD_KEYS = {
    "diameter_mm": _param("payload_diameter", 1e-3),
    "mass_g": _param("payload_mass", 1e-3),
    # pymunk fingers only (plant_models.payload.PayloadParams)
    "kind": _choice("kind", ("tape_roll", "cylinder", "box")),
    "inner_diameter_mm": _num("inner_diameter", 1e-3, 0.0, 1e3),
    "width_mm": _num("width", 1e-3, 0.0, 1e3, lo_open=True),
    "height_mm": _num("height", 1e-3, 0.0, 1e3, lo_open=True),
    "centred": Key("centred", bool),
}
PAYLOAD_ROM_FIELDS = ("payload_diameter", "payload_mass")
MODEL_FIELDS = {"payload.mass": "[payload].mass_g", "payload.outer_diameter": "[payload].diameter_mm",
                "payload.inner_diameter": "[payload].inner_diameter_mm", "payload.kind": "[payload].kind",
                "payload.width": "[payload].width_mm", "payload.height": "[payload].height_mm"}
"""plant_models' field names (in its error messages) -> the scene keys that set them; [chain] is added below."""
CHAIN_KEYS = {
    "segments": _param("N", kind=int),
    "imperfection_rad": _param("imperfection"),
    "seed": _param("seed", kind=int),
    "loss_factor": _param("loss_factor"),
    "step_ms": _num("dt", 1e-3, 0.0, 10.0, lo_open=True),
    "pad_thickness_mm": _param("pad_thickness", 1e-3),
    "pad_extent": _param("pad_extent"),
}
MODEL_FIELDS.update({f"chain.{key.target}": f"[chain].{name}" for name, key in CHAIN_KEYS.items()})
TABLE_KEYS = {
    "friction": _num("friction", 1.0, 0.0, 10.0),
    "clearance_mm": _num("clearance", 1e-3, 0.0, 100.0),
}
LIFT_KEYS = {
    "t_start_s": _num("t_start", 1.0, 0.0, 3600.0),
    "speed_mm_per_s": _num("speed", 1e-3, 0.0, 1e4, lo_open=True),
    "distance_mm": _num("distance", 1e-3, 0.0, 1e4),
    "slip_limit_mm": _num("slip_limit", 1e-3, 0.0, 1e3, lo_open=True),
}
CAN_KEYS = {
    "bitrate": _num("bitrate", 1.0, 10_000, 1_000_000, kind=int),
    "seed": _num("seed", 1.0, 0, 2 ** 31, kind=int),
    "log": _choice("log", ("can.asc", "can.blf", "can.log")),
    "drop_probability": _num("drop_probability", 1.0, 0.0, 1.0),
    "latency_ms": _num("latency_s", 1e-3, 0.0, 1000.0),
    "jitter_ms": _num("jitter_s", 1e-3, 0.0, 1000.0),
    "corrupt_probability": _num("corrupt_probability", 1.0, 0.0, 1.0),
    "corrupt_mode": _choice("corrupt_mode", ("undetected", "crc_error")),
}
BENCH_KEYS = {
    "grasp_at_s": Key("GRASP", list),
    "release_at_s": Key("RELEASE", list),
    "abort_at_s": Key("ABORT", list),
    "reset_fault_at_s": Key("RESET_FAULT", list),
}
MOTOR_KEYS = {
    "push_N": _num("force", 1.0, 0.0, 100.0),
    "push_over_snap_force": _num("push_over_snap_force", 1.0, 0.0, 100.0),
    "on_s": _num("t_on", 1.0, 0.0, 3600.0),
    "off_s": _num("t_off", 1.0, 0.0, 3600.0),
}
PULL_KEYS = {   # pymunk fingers only (plant_models.payload.PullTest): the paper's holding-force test
    "t_start_s": _num("t_start", 1.0, 0.0, 3600.0),
    "rate_N_per_s": _num("rate", 1.0, 0.0, 1000.0, lo_open=True),
    "slip_mm": _num("slip", 1e-3, 0.0, 1000.0, lo_open=True),
    "end_at_pull_out": Key("end_run", bool),
}
DESCEND_KEYS = {  # pymunk fingers only (plant_models.payload.Descend)
    "t_start_s": _num("t_start", 1.0, 0.0, 3600.0),
    "speed_mm_per_s": _num("speed", 1e-3, 0.0, 1e4, lo_open=True),
    "distance_mm": _num("distance", 1e-3, 0.0, 1e3),
}
DRIVE_KEYS = {  # pymunk fingers only (plant_models.drive.CrankDrive): the motor-driven gripper's servo and crank
    "on_s": _num("t_on", 1.0, 0.0, 3600.0),
    "crank_radius_mm": _num("crank_radius", 1e-3, 0.0, 1e3, lo_open=True),
    "rod_length_mm": _num("rod_length", 1e-3, 0.0, 1e4, lo_open=True),
    "stroke_deg": _num("stroke", math.pi / 180.0, 0.0, 180.0, lo_open=True),
    "dwell_s": _num("dwell", 1.0, 0.0, 3600.0),
    "speed_factor": _num("speed_factor", 1.0, 0.0, 10.0, lo_open=True),
    "no_load_speed_rpm": _num("no_load_speed", 2.0 * math.pi / 60.0, 0.0, 1e5, lo_open=True),
    "stall_torque_N_m": _num("stall_torque", 1.0, 0.0, 1e3, lo_open=True),
    "compliance_deg": _num("compliance_angle", math.pi / 180.0, 0.0, 90.0, lo_open=True),
}
FABRIC_KEYS = {  # pymunk fingers only (plant_models.fabric.FabricParams): a stack of limp sheets
    "name": Key("name", str),
    "areal_mass_g_per_m2": _num("areal_mass", 1e-3, 0.0, 1e4, lo_open=True),
    "bending_rigidity_uN_m": _num("bending_rigidity", 1e-6, 0.0, 1e6, lo_open=True),
    "thickness_mm": _num("thickness", 1e-3, 0.0, 20.0, lo_open=True),
    "friction_fabric": _num("friction_fabric", 1.0, 0.0, 10.0, lo_open=True),
    "friction_pad": _num("friction_pad", 1.0, 0.0, 10.0, lo_open=True),
    "friction_table": _num("friction_table", 1.0, 0.0, 10.0, lo_open=True),
    "loss_factor": _num("loss_factor", 1.0, 0.0, 1.0),
    "sheets": _num("sheets", 1.0, 1, 20, kind=int),
    "sheet_length_mm": _num("sheet_length", 1e-3, 0.0, 2e3, lo_open=True),
    "sheet_width_mm": _num("sheet_width", 1e-3, 0.0, 2e3, lo_open=True),
    "segment_mm": _num("segment_length", 1e-3, 0.0, 100.0, lo_open=True),
    "offset_mm": _num("offset", 1e-3, -500.0, 500.0),
    "clearance_mm": _num("clearance", 1e-3, 0.0, 100.0),
    "lifted_margin_mm": _num("lifted_margin", 1e-3, 0.0, 1e3, lo_open=True),
}
NUMERICS_KEYS = {
    "method": _param("method"),
    "step_ms": _param("step", 1e-3),
    "on_unstable": _param("on_unstable"),
    "rtol": _param("rtol"),
    "coupling_step_ms": _param("coupling_step", 1e-3),
    "macro_step_ms": _num("macro_step", 1e-3, 0.0, 1000.0, lo_open=True),
    "error_estimate": Key("error_estimate", bool),
}
SUPPLY_KEYS = {
    "pressure_kPa": _param("supply_pressure", 1e3),         # gauge
    "temperature_K": _param("supply_temperature"),
}
ATMOSPHERE_KEYS = {
    "pressure_kPa": _param("atmosphere_pressure", 1e3),      # absolute
    "temperature_K": _param("atmosphere_temperature"),
}
TOP_KEYS = {
    "name": Key("name", str, nonempty=True),
    "description": Key("description", str),
    "duration_s": _num("duration", 1.0, 0.0, 3600.0, lo_open=True),
    "plant": _choice("plant", ("direct", "fmu")),
    "finger": _choice("finger", ("rom", "pymunk")),
    "record": Key("record", tuple),
}
COMMAND_KEYS = {"t_s": _num("t", 1.0, 0.0, 3600.0), **{name: _num(name, 1.0, 0.0, 1.0) for name in INPUTS}}

SECTIONS = {
    "supply": SUPPLY_KEYS, "atmosphere": ATMOSPHERE_KEYS, "chamber": CHAMBER_KEYS,
    "release_chamber": CHAMBER_KEYS, "ribbon": RIBBON_KEYS, "pads": PAD_KEYS, "payload": PAYLOAD_KEYS,
    "numerics": NUMERICS_KEYS, "chain": CHAIN_KEYS, "table": TABLE_KEYS, "lift": LIFT_KEYS, "motor": MOTOR_KEYS,
    "pull": PULL_KEYS, "descend": DESCEND_KEYS, "drive": DRIVE_KEYS, "fabric": FABRIC_KEYS, "can": CAN_KEYS,
    "bench": BENCH_KEYS, "valves": None, "commands": None,
}
VALVES = ("inlet", "exhaust", "release_inlet", "release_exhaust")
MAX_PLANT_STEPS = 1e8
"""Most internal plant (or pymunk chain) steps a scene may take in one pass: about 3.5 h at today's ~125 us per
implicit step; a scene beyond it is refused up front instead of running for days."""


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
    error_estimate: bool = True      # report the run's numerical error (cosim/error_estimate.py, docs/numerics.md)
    chain: object = None             # pymunk fingers: plant_models.pymunk_finger.ChainParams
    payload: object = None           # pymunk fingers: plant_models.payload.PayloadParams, or None
    table: object = None             # pymunk fingers: plant_models.payload.TableParams, or None (no table)
    lift: object = None              # pymunk fingers: plant_models.gripper_pymunk.Lift
    slip_limit: float = 5e-3         # m: a payload that drops more than this relative to the base is not held
    pull: object = None              # pymunk fingers: plant_models.payload.PullTest, or None
    descend: object = None           # pymunk fingers: plant_models.payload.Descend, or None
    drive: object = None             # pymunk fingers: plant_models.drive.CrankDrive, or None
    can: object = None               # cosim.can_scene.CanScene when the scene has a [can] table
    record: tuple = ()               # extra "block.port" outputs to record beside the standard ones
    description: str = ""
    sections: frozenset = field(default_factory=frozenset)


class _Reader:
    """Checks one table against its keys, collecting SI values for the dataclass fields they set.

    ``overridden``: the keys (as ``where`` strings, ``[supply].pressure_kPa``) whose values came from overrides, not
    from the file: their values are shown as given, marked "(override)"."""

    def __init__(self, path, text=None, overridden=frozenset()):
        self.path, self.text, self.overridden = path, text, overridden

    def fail(self, where, msg):
        raise SceneError(f"{self.path}: {where}: {msg}")

    def show(self, where, value):
        """``value`` as the user wrote it at ``where`` (in the file, or as an override)."""
        if where in self.overridden:
            return f"{toml_text(value)} (override)"
        return shown(self.text, where, value)

    def bad(self, where, value, why):
        """Refuse ``value`` at ``where``, shown as the user wrote it: ``file: key = value: why``."""
        raise SceneError(f"{self.path}: {where} = {self.show(where, value)}: {why}")

    def table(self, where, data, keys):
        if not isinstance(data, dict):
            self.bad(where.strip("[]") or where, data, f"must be a table ({where}), not {_kind(data)}")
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
        must = f"must be {key.allowed()}"
        if key.kind is tuple:
            if not (isinstance(value, list) and all(isinstance(v, str) and v for v in value)):
                self.bad(where, value, must)
            return tuple(v if "." in v else f"plant.{v}" for v in value)
        if key.kind is list:
            ok = isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                 and math.isfinite(v) and v >= 0 for v in value)
            if not ok:
                self.bad(where, value, must)
            return [float(v) for v in value]
        if key.kind is bool:
            if not isinstance(value, bool):
                self.bad(where, value, must)
            return value
        if key.kind is str:
            if not isinstance(value, str):
                self.bad(where, value, must)
            if key.choices and value not in key.choices:
                close = difflib.get_close_matches(value, key.choices, n=1)
                self.bad(where, value, must + (f" (did you mean {close[0]!r}?)" if close else ""))
            if key.nonempty and not value.strip():
                self.bad(where, value, "must not be empty: it names the scene in summaries and plots")
            if key.nonempty and any(ord(c) < 32 for c in value):
                self.bad(where, value, "must be one line without control characters")
            return value
        ok_type = isinstance(value, int) if key.kind is int else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok_type or (isinstance(value, float) and not math.isfinite(value)):
            self.bad(where, value, must)
        below = value <= key.lo if key.lo_open else value < key.lo
        if below or value > key.hi:
            self.bad(where, value, f"out of range: {must}")
        return key.kind(value * key.factor) if key.kind is int else value * key.factor


def _kind(value):
    """What a TOML value is, in TOML's words."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, (datetime.date, datetime.time)):
        return "a date or time"
    return type(value).__name__


def load_scene(path, overrides=None) -> Scene:
    """Read and validate a scene file; raises SceneError (nothing is written) on any problem.

    ``overrides``: {dotted key: value} set in the file's tables before validation, each checked like the file's own
    keys (:func:`apply_overrides`): ``{"supply.pressure_kPa": 120.0, "valves.inlet.dead_time_ms": 2.0}``.
    """
    if str(path) == "":
        raise SceneError('SCENE "": is empty; give a scene file, e.g. scenes/pneumatic_snap.toml')
    path = Path(path)
    data, text = read_toml(path)
    data, overridden = apply_overrides(data, overrides or {})
    rd = _Reader(path, text, overridden)
    top = {k: v for k, v in data.items() if k not in SECTIONS}
    for name in data:
        if name not in SECTIONS and name not in TOP_KEYS:
            rd.unknown("", name, {**TOP_KEYS, **SECTIONS})
    top = rd.table("", top, TOP_KEYS)
    if "duration" not in top:
        rd.fail("duration_s", "is required (simulated time, s)")
    sections = {name: rd.table(f"[{name}]", data.get(name, {}), keys)
                for name, keys in SECTIONS.items() if keys is not None}
    env = _environment(sections["supply"], sections["atmosphere"])
    valves = _valves(rd, data.get("valves", {}))
    ribbon_values = dict(sections["ribbon"])
    model_values = {k: ribbon_values.pop(k) for k in RIBBON_MODEL_FIELDS if k in ribbon_values}
    ribbon = _ribbon(rd, ribbon_values)
    payload_values = dict(sections["payload"])
    rom_payload = {k: payload_values.pop(k) for k in PAYLOAD_ROM_FIELDS if k in payload_values}
    finger = FingerParams(ribbon=ribbon, **model_values, **sections["pads"], **rom_payload)
    motor = _motor(rd, sections["motor"], ribbon)
    params = GripperParams(
        env=env, close_chamber=ChamberParams(**sections["chamber"]),
        release_chamber=ChamberParams(**sections["release_chamber"]), finger=finger, motor=motor, **valves)
    num = dict(sections["numerics"])
    macro = num.pop("macro_step", 0.5e-3)
    error_estimate = num.pop("error_estimate", True)
    numerics = Numerics(**num)
    _check_steps(rd, top["duration"], macro, numerics)
    commands = _commands(rd, data.get("commands", []), top["duration"])
    finger_kind = top.get("finger", "rom")
    pymunk_only = [n for n in ("chain", "table", "lift", "pull", "descend", "drive", "fabric") if n in data]
    pymunk_only += ["payload." + k for k in payload_values]
    if finger_kind == "rom" and pymunk_only:
        rd.fail(pymunk_only[0], "is for the pymunk fingers: set finger = 'pymunk' or remove it")
    _check_payload(rd, data, finger_kind, top.get("plant", "direct"), finger)
    extra = {}
    if finger_kind == "pymunk":
        extra = _pymunk_parts(rd, data, sections, finger, payload_values, top["duration"])
        if top["duration"] / numerics.coupling_step > MAX_PLANT_STEPS:
            rd.bad("[numerics].coupling_step_ms", numerics.coupling_step * 1e3,
                   f"would take {top['duration'] / numerics.coupling_step:.3g} splitting steps, more than "
                   f"{MAX_PLANT_STEPS:.0e}; use at least {top['duration'] / MAX_PLANT_STEPS * 1e3:.3g} ms")
        _check_lift(rd, extra["lift"], top["duration"])
    in_process = [n for n in ("pull", "descend", "drive", "fabric") if n in data]
    if top.get("plant") == "fmu" and in_process:
        rd.fail(f"[{in_process[0]}]", "is not part of the FMU: set plant = 'direct'")
    if params.motor.force > 0.0 and params.motor.t_on >= top["duration"]:
        rd.bad("[motor].on_s", params.motor.t_on, f"is not before the scene's end (duration_s = "
               f"{rd.show('duration_s', top['duration'])}): the motor would never push")
    if "can" in data:
        extra["can"] = _can(rd, sections, commands, top["duration"])
    elif "bench" in data:
        rd.fail("[bench]", "needs a [can] table: the bench talks to the firmware over CAN")
    return Scene(**extra,name=top.get("name", path.stem), path=path, duration=top["duration"],
                 plant=top.get("plant", "direct"), finger=top.get("finger", "rom"), params=params,
                 numerics=numerics, macro_step=macro, commands=commands, error_estimate=error_estimate,
                 description=top.get("description", ""), sections=frozenset(data), record=top.get("record", ()))


def override_key(dotted):
    """The :class:`Key` a dotted scene key names, and where it sits: (Key, section or None, valve or None, name).

    ``duration_s`` (top level), ``supply.pressure_kPa`` (``[supply]``), ``valves.inlet.dead_time_ms``
    (``[valves.inlet]``): the scene file's own names. Raises SceneError naming the key and, for a misspelt one, the
    closest allowed key. ``[[commands]]`` entries cannot be overridden (they are an array, not keys)."""
    parts = dotted.split(".")
    valve = None
    if len(parts) == 1:
        section, name, keys = None, parts[0], TOP_KEYS
    elif parts[0] == "valves" and len(parts) == 3 and parts[1] in VALVES:
        section, valve, name, keys = "valves", parts[1], parts[2], VALVE_KEYS
    elif len(parts) == 2 and SECTIONS.get(parts[0]) is not None:
        section, name, keys = parts[0], parts[1], SECTIONS[parts[0]]
    else:
        section, name, keys = None, None, {}
    if name not in keys:
        close = difflib.get_close_matches(dotted, override_keys(), n=1, cutoff=0.6)
        hint = f"; did you mean {close[0]!r}?" if close else " (scene keys are written as section.key, e.g. " \
                                                             "supply.pressure_kPa or valves.inlet.dead_time_ms)"
        raise SceneError(f"{dotted}: not a scene key{hint}")
    return keys[name], section, valve, name


def override_keys():
    """Every dotted scene key :func:`override_key` accepts."""
    out = list(TOP_KEYS)
    out += [f"{section}.{name}" for section, keys in SECTIONS.items() if keys is not None for name in keys]
    out += [f"valves.{valve}.{name}" for valve in VALVES for name in VALVE_KEYS]
    return out


def apply_overrides(data, overrides):
    """The scene's TOML ``data`` with ``overrides`` ({dotted key: value}) set, and the set of overridden keys as
    the reader names them (``[supply].pressure_kPa``). ``data`` itself is not changed."""
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    where = set()
    for dotted, value in overrides.items():
        _, section, valve, name = override_key(dotted)
        if section is None:
            data[name] = value
            where.add(name)
            continue
        table = data.setdefault(section, {})
        if not isinstance(table, dict):
            raise SceneError(f"{dotted}: the scene's {section} is not a table")
        if valve is not None:
            table = table.setdefault(valve, {})
            if not isinstance(table, dict):
                raise SceneError(f"{dotted}: the scene's [valves.{valve}] is not a table")
            table = data[section][valve] = dict(table)
        table[name] = value
        where.add(f"[{section}.{valve}].{name}" if valve else f"[{section}].{name}")
    return data, frozenset(where)


def _check_steps(rd, duration, macro, numerics):
    """A fixed plant step within the macro step, and the scene a whole number of macro steps (the master's grid).
    (The adaptive method's step is only its largest: a macro step cuts it anyway.)"""
    if numerics.method in ("sdirk2", "rk4") and numerics.step > macro:
        rd.bad("[numerics].step_ms", numerics.step * 1e3,
               f"must not exceed macro_step_ms ({macro * 1e3:g} ms) with the fixed-step method {numerics.method!r}")
    if macro > duration:
        rd.bad("[numerics].macro_step_ms", macro * 1e3,
               f"must not exceed the scene's duration (duration_s = {rd.show('duration_s', duration)})")
    step = numerics.step       # the fixed step, or the adaptive method's largest: at least this many steps
    if duration / step > MAX_PLANT_STEPS:
        rd.bad("[numerics].step_ms", step * 1e3, f"would take {duration / step:.3g} plant steps for duration_s = "
               f"{rd.show('duration_s', duration)}, more than {MAX_PLANT_STEPS:.0e} (hours of run time); "
               f"use a step of at least {duration / MAX_PLANT_STEPS * 1e3:.3g} ms")
    steps = exact(duration) / exact(macro)
    if steps.denominator != 1:
        rd.bad("[numerics].macro_step_ms", macro * 1e3,
               f"must divide duration_s = {rd.show('duration_s', duration)} into whole steps "
               f"({float(steps):.6g} steps now)")


def _check_payload(rd, data, finger_kind, plant, finger):
    """A [payload] must be a payload: a mass (and, for the reduced-order finger, a diameter); the FMU plant takes
    none of the pymunk fingers' payload, table or lift."""
    if "payload" in data and finger.payload_mass <= 0.0:
        rd.fail("[payload].mass_g", "is required (> 0): without a mass there is no payload to hold")
    if "payload" in data and finger_kind == "rom" and finger.payload_diameter <= 0.0:
        rd.fail("[payload].diameter_mm", "is required (> 0) for the reduced-order finger's payload")
    if plant == "fmu" and finger_kind == "pymunk":
        parts = [name for name in ("payload", "table", "lift") if name in data]
        if parts:
            rd.fail(f"[{parts[0]}]", "is not allowed with plant = 'fmu' (GripperPlant.fmu has no payload, table "
                                     "or lift); use plant = 'direct'")


def _check_lift(rd, lift, duration):
    """A lift that starts after the scene ends lifts nothing, so its summary could not say 'held'."""
    if lift.t_start != math.inf and lift.t_start >= duration:
        rd.bad("[lift].t_start_s", lift.t_start, f"is not before the scene's end (duration_s = "
               f"{rd.show('duration_s', duration)}): nothing would be lifted")


def _environment(supply, atmosphere):
    """Absolute SI pressures: the scene gives the supply as gauge."""
    p_atm = atmosphere.get("atmosphere_pressure", P_ATM)
    return Environment(atmosphere_pressure=p_atm,
                       atmosphere_temperature=atmosphere.get("atmosphere_temperature", 293.15),
                       supply_pressure=p_atm + supply.get("supply_pressure", 150e3),
                       supply_temperature=supply.get("supply_temperature", 293.15))


def _valves(rd, data):
    if not isinstance(data, dict):
        rd.fail("[valves]", "must be a table of [valves.<name>] tables")
    out = {}
    for name, table in data.items():
        if name not in VALVES:
            rd.unknown("[valves]", name, dict.fromkeys(VALVES))
        valve = ValveParams(**rd.table(f"[valves.{name}]", table, VALVE_KEYS))
        if valve.laminar_ratio <= valve.critical_ratio:
            rd.bad(f"[valves.{name}].laminar_ratio", valve.laminar_ratio,
                   f"must exceed critical_ratio ({valve.critical_ratio:g})")
        out[name] = valve
    return out


def _motor(rd, values, ribbon):
    """The motor push: push_N, or push_over_snap_force times the planar snap force of the ribbon."""
    from plant_models.gripper import MotorPush
    from plant_models.ribbon import snap_force
    if not values:
        return MotorPush()
    if ("force" in values) == ("push_over_snap_force" in values):
        rd.fail("[motor]", "needs exactly one of push_N and push_over_snap_force")
    force = values.get("force", values.get("push_over_snap_force", 0.0) * snap_force(ribbon))
    motor = MotorPush(force=force, t_on=values.get("t_on", 0.0), t_off=values.get("t_off", math.inf))
    if motor.t_off <= motor.t_on:
        rd.bad("[motor].off_s", motor.t_off, f"must be after on_s ({rd.show('[motor].on_s', motor.t_on)})")
    return motor


def _pymunk_parts(rd, data, sections, finger, payload_values, duration):
    """ChainParams, PayloadParams, TableParams and Lift of a pymunk scene."""
    from plant_models.errors import ModelConfigError
    from plant_models.gripper_pymunk import Lift
    from plant_models.payload import PayloadParams, TableParams
    from plant_models.pymunk_finger import ChainParams

    dt = sections["chain"].get("dt")
    if dt is not None and duration / dt > MAX_PLANT_STEPS:
        rd.bad("[chain].step_ms", dt * 1e3, f"would take {duration / dt:.3g} chain steps, more than "
               f"{MAX_PLANT_STEPS:.0e}; use a step of at least {duration / MAX_PLANT_STEPS * 1e3:.3g} ms")
    segments = sections["chain"].get("N")
    if segments is not None and segments % 2:
        rd.bad("[chain].segments", segments, "must be even (each ribbon's middle is a joint between two segments)")
    chain = ChainParams(pad_friction=finger.friction, **sections["chain"])
    payload = None
    if finger.payload_mass > 0.0:
        size = {"outer_diameter": finger.payload_diameter} if finger.payload_diameter else {}
        payload = PayloadParams(mass=finger.payload_mass, **size, **payload_values)
        if payload.kind == "tape_roll" and not payload.inner_diameter < payload.outer_diameter:
            rd.bad("[payload].inner_diameter_mm", payload.inner_diameter * 1e3,
                   f"must be below the roll's diameter_mm ({payload.outer_diameter * 1e3:g} mm)")
    extra = _test_parts(rd, data, sections, payload)
    payload = extra.pop("fabric", payload)
    try:
        chain.validate()
        if payload is not None:
            payload.validate()
    except ModelConfigError as exc:      # a model limit the keys' ranges do not already give: name the scene key
        field, _, rest = str(exc).partition(" = ")
        rd.fail(MODEL_FIELDS.get(field, "[chain]/[payload]"), f"{field} = {rest}")
    table = TableParams(**sections["table"]) if "table" in data else None
    lift_values = dict(sections["lift"])
    slip_limit = lift_values.pop("slip_limit", 5e-3)
    return {"chain": chain, "payload": payload, "table": table, "lift": Lift(**lift_values),
            "slip_limit": slip_limit, **extra}


def _test_parts(rd, data, sections, payload):
    """The pymunk scene's [fabric], [pull], [descend] and [drive] (checked against each other)."""
    from plant_models.drive import CrankDrive
    from plant_models.errors import ModelConfigError
    from plant_models.fabric import FabricParams
    from plant_models.payload import Descend, PullTest

    out = {}
    if "fabric" in data:
        if payload is not None:
            rd.fail("[fabric]", "a scene has one payload: remove [payload] or [fabric]")
        out["fabric"] = FabricParams(**sections["fabric"])
    if "pull" in data and payload is None and "fabric" not in data:
        rd.fail("[pull]", "pulls on a payload: the scene needs [payload] (with mass_g) or [fabric]")
    if "drive" in data:
        if "motor" in data:
            rd.fail("[drive]", "the scene has [motor] too: one motor actuation, the drive or the fitted push")
        if sections["chamber"].get("units", ChamberParams().units) > 0:
            rd.fail("[drive]", "the drive takes the closing units' place: set [chamber] units = 0")
    for name, cls in (("pull", PullTest), ("descend", Descend), ("drive", CrankDrive), ("fabric", None)):
        if name not in data:
            continue
        try:
            out[name] = out[name].validate() if cls is None else cls(**sections[name]).validate()
        except ModelConfigError as exc:
            rd.fail(_keys_named(name, str(exc)), str(exc))
    return out


def _keys_named(section, message):
    """``[section].key`` for the scene keys whose fields a model's refusal names (the user's spelling, not the
    dataclass's), or ``[section]`` when it names none."""
    keys = SECTIONS[section]
    named = [k for k, key in keys.items() if re.search(rf"\b{re.escape(key.target)}\b", message)]
    return f"[{section}]" + (f".{'/'.join(named)}" if named else "")


def _can(rd, sections, commands, duration):
    """The CAN scene: network settings and the bench's schedule (the firmware drives the valves, not [[commands]])."""
    from cosim.can_scene import CanScene
    if commands:
        rd.fail("[[commands]]", "a scene with [can] has its valves driven by the firmware; use [bench] times")
    values = dict(sections["can"])
    net = {k: values.pop(k) for k in ("bitrate", "seed", "log") if k in values}
    for name, key in BENCH_KEYS.items():
        late = [t for t in sections["bench"].get(key.target, ()) if t > duration]
        if late:
            rd.bad(f"[bench].{name}", sections["bench"][key.target],
                   f"{late[0]:g} s is after the scene's end (duration_s = {rd.show('duration_s', duration)})")
    schedule = sorted((t, request) for request, times in sections["bench"].items() for t in times)
    return CanScene(faults=values, schedule=tuple(schedule), **net)


def _ribbon(rd, values):
    base = RIBBON_MOTOR if values.pop("preset", "pneumatic") == "motor" else RIBBON_PNEUMATIC
    ribbon = replace(base, **values)
    if ribbon.D >= ribbon.length:
        rd.bad("[ribbon].prestress_mm", ribbon.D * 1e3, f"must be below the ribbon's length, "
               f"2 x half_length_mm = {ribbon.length * 1e3:g} mm")
    d_min = ribbon.buckling_load(0) * ribbon.length / ribbon.EA     # the shortening the axial strain takes up
    if ribbon.D <= d_min:
        rd.bad("[ribbon].prestress_mm", ribbon.D * 1e3, f"does not buckle the ribbon: it must exceed P1 L / EA = "
               f"{d_min * 1e3:.3g} mm for this thickness_mm, rigidity_factor and half_length_mm")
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
            rd.bad(f"{where}.t_s", t, f"must not precede the previous command at {last:g} s")
        if t > duration:
            rd.bad(f"{where}.t_s", t, f"is after the scene's end (duration_s = {rd.show('duration_s', duration)})")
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
    lines.extend(["## Rules across keys", "", *(f"- {rule}" for rule in RULES), ""])
    return "\n".join(lines)


RULES = (
    "The file is UTF-8 TOML text, at most 1 MB; a folder, a device, a binary file or one nested too deeply is "
    "refused.",
    "With a fixed-step method (`sdirk2`, `rk4`) `[numerics].step_ms` <= `macro_step_ms` (esdirk3's `step_ms` is only "
    "its largest step); `macro_step_ms` <= `duration_s`, and `duration_s` is a whole number of macro steps (the "
    "master's grid).",
    f"At most {MAX_PLANT_STEPS:.0e} plant steps (`duration_s / step_ms`) or pymunk chain steps (`[chain].step_ms`) "
    "per run: beyond that the scene is refused with the step that would fit, instead of running for days.",
    "`[[commands]]` times never decrease and are not after `duration_s`; `[bench]` times are not after it; "
    "`[lift].t_start_s` and `[motor].on_s` are before it (a lift or a push after the end would do nothing).",
    "`[ribbon].prestress_mm` is below the ribbon's length `2 half_length_mm` and above `P1 L / EA`, the end "
    "shortening the ribbon takes up axially before it buckles.",
    "A `[payload]` has `mass_g` > 0 (and, with the reduced-order finger, `diameter_mm` > 0); a tape roll's "
    "`inner_diameter_mm` is below its `diameter_mm`; `[chain].segments` is even.",
    "`[chain]`, `[table]`, `[lift]` and `[payload].kind` etc. need `finger = 'pymunk'`; `plant = 'fmu'` takes no "
    "pymunk payload, table or lift; `[bench]` needs `[can]`, which drives the valves instead of `[[commands]]`.",
    "`[pull].end_at_pull_out = true` ends the run at the pull-out, as a bench test ends once the gauge has read "
    "(`summary.hold.run_ended_at_pull_out`; the time series and `run.sim_time_s` stop there); by default the run "
    "goes on to `duration_s`.",
    "Every error is one line: `FILE: KEY = VALUE: what is allowed`, with VALUE as written in the file.",
)


if __name__ == "__main__":
    print(schema_markdown())
