"""Property: whatever value any scene key is given, loading the scene either succeeds with a value inside the key's
allowed range, or refuses it with one SceneError line that names the file and the key. Nothing else escapes.

Hypothesis picks a key of the schema (every key of every section, the valves and the commands), and a value of any
TOML type: integers and floats (NaN, infinities, the bounds and just beyond them), strings, booleans, arrays, dates.
An accepted rom scene is also stepped once, so that an accepted value cannot crash the plant (a
PlantNumericalError, which the CLI reports as exit 3, is a clean outcome too).

The draws are the same on every run (``derandomize``): a suite run, and so CI, can only fail on a change, not on a
draw no earlier run made. ``HCM_HYPOTHESIS_EXPLORE=1`` draws new examples (and keeps what fails in Hypothesis's
database), to look for new edge cases on purpose.
"""

import datetime
import json
import math
import os
import tomllib
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cosim import scene as schema
from cosim.errors import SceneError
from cosim.scene import load_scene
from plant_models.errors import ModelConfigError, PlantNumericalError

ROOT = Path(__file__).resolve().parents[1]
MAX_SUBSTEPS = 1000
"""An accepted scene is stepped once only if its macro step holds at most this many plant steps (a scene may
legitimately take a long time: the scene's own bound is cosim.scene.MAX_PLANT_STEPS per run)."""
BASES = {name: tomllib.loads((ROOT / "scenes" / f"{name}.toml").read_text())
         for name in ("pneumatic_snap", "pneumatic_pick_tape", "can_grasp_release", "motor_snap", "fabric_pick",
                      "rigid_hold_d40")}
# [motor]'s keys are tried on the motor scene with the constant push in place of its servo drive (one or the other)
BASES["motor_push"] = {k: v for k, v in BASES["motor_snap"].items() if k != "drive"}
BASES["motor_push"]["motor"] = {"push_over_snap_force": 1.5, "on_s": 0.0}
BASE_OF = {"chain": "pneumatic_pick_tape", "table": "pneumatic_pick_tape", "lift": "pneumatic_pick_tape",
           "payload": "pneumatic_pick_tape", "can": "can_grasp_release", "bench": "can_grasp_release",
           "motor": "motor_push", "drive": "motor_snap", "fabric": "fabric_pick", "descend": "fabric_pick",
           "pull": "rigid_hold_d40"}


def every_key():
    """(section path, key name, Key) for every key a scene may hold; section None is the top level."""
    keys = [(None, name, key) for name, key in schema.TOP_KEYS.items()]
    for section, table in schema.SECTIONS.items():
        if table is not None:
            keys += [((section,), name, key) for name, key in table.items()]
    keys += [(("valves", "inlet"), name, key) for name, key in schema.VALVE_KEYS.items()]
    keys += [(("commands", 0), name, key) for name, key in schema.COMMAND_KEYS.items()]
    return keys


KEYS = every_key()


def values_for(key):
    """Any TOML value, weighted toward the key's own type and its bounds."""
    anything = st.one_of(
        st.integers(-10**12, 10**12), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
        st.booleans(), st.lists(st.floats(-10, 10) | st.integers(-5, 5) | st.text(max_size=4), max_size=3),
        st.dates(), st.datetimes(), st.times())
    edges = [v for b in (key.lo, key.hi) if math.isfinite(b) for v in (b, b * (1 - 1e-9) - 1e-12, b * (1 + 1e-9) + 1e-12)]
    near = st.sampled_from(edges) if edges else st.nothing()
    if key.kind is int:
        near = near.map(round) | st.integers(-3, 10**6)
    if key.choices:
        near = st.sampled_from(key.choices) | st.sampled_from([c.upper() for c in key.choices])
    return st.one_of(anything, near)


def dump(data):
    """A scene dict as TOML text (the shapes scenes use: scalars, arrays, tables, [valves.x], [[commands]])."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):      # a TOML basic string: JSON's escapes, and DEL escaped too
            return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
        if isinstance(v, float):
            return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
        if isinstance(v, (datetime.date, datetime.time)):
            return v.isoformat()
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines = [f"{k} = {value(v)}" for k, v in data.items() if not isinstance(v, (dict, list)) or
             (isinstance(v, list) and not (v and isinstance(v[0], dict)))]
    for k, v in data.items():
        if isinstance(v, dict):
            plain = {a: b for a, b in v.items() if not isinstance(b, dict)}
            lines += [f"[{k}]", *(f"{a} = {value(b)}" for a, b in plain.items())]
            lines += [line for a, b in v.items() if isinstance(b, dict)
                      for line in [f"[{k}.{a}]", *(f"{x} = {value(y)}" for x, y in b.items())]]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            lines += [line for item in v for line in ["[[" + k + "]]", *(f"{a} = {value(b)}" for a, b in item.items())]]
    return "\n".join(lines) + "\n"


def with_value(section, name, value):
    base = BASE_OF.get(section[0] if section else None, "pneumatic_snap")
    data = json.loads(json.dumps(BASES[base], default=str))     # a deep copy (the bases hold no dates)
    table = data
    for part in section or ():
        table = table.setdefault(part, {}) if isinstance(part, str) else table[part]
    table[name] = value
    return data


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
          derandomize=not os.environ.get("HCM_HYPOTHESIS_EXPLORE"))
@given(st.sampled_from(KEYS).flatmap(lambda k: st.tuples(st.just(k), values_for(k[2]))))
def test_any_value_of_any_key_is_accepted_in_range_or_refused_naming_the_key(tmp_path_factory, case):
    (section, name, key), value = case
    path = tmp_path_factory.mktemp("scene") / "prop.toml"
    path.write_text(dump(with_value(section, name, value)))
    try:
        scene = load_scene(path)
    except SceneError as exc:
        message = str(exc)
        assert "\n" not in message and message.startswith(f"{path}: ")
        assert name in message, message
        return
    if key.kind in (int, float):
        assert isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        assert (value > key.lo if key.lo_open else value >= key.lo) and value <= key.hi
    if scene.finger == "rom" and scene.can is None and scene.macro_step / scene.numerics.step <= MAX_SUBSTEPS:
        _step_once(scene)


def _step_once(scene):
    """One macro step of the accepted scene's plant: a clean numerical refusal is allowed, a crash is not."""
    from plant_models.gripper import GripperPlant

    try:
        plant = GripperPlant(scene.params, scene.numerics)
        plant.do_step(0.0, scene.macro_step)
    except (PlantNumericalError, ModelConfigError) as exc:
        assert "\n" not in str(exc)
