"""Build FMI 2.0 co-simulation FMUs from pythonfmu slaves, finish their modelDescription.xml, and validate them.

pythonfmu 0.7.0 writes no units and no descriptions, and leaves the outputs' dependencies out, which per FMI 2.0
means "depends on every input" (a direct feedthrough). :func:`patch_model_description` adds a ``UnitDefinitions``
element (SI base-unit exponents), ``unit`` and ``description`` attributes, and, for a slave whose outputs only change
in doStep, empty output dependencies; then the FMU is re-zipped.

:func:`build_fmu` builds ``GripperPlant.fmu`` from ``cosim/fmu/slave.py`` with the ``plant_models`` package
source shipped in the FMU's resources (the same code ``hcm run`` imports; nothing is copied into the repository);
:func:`interface_spec` reads its interface from the plant itself. This package imports only the plant
(``plant_models``), pythonfmu and fmpy; ``cosim.plant_fmu.plant_fmu_block`` wraps a built FMU as a master block.
"""

import json
import math
import os
import re
import shutil
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

FINGERS = ("rom", "pymunk")
# What the FMU's Python needs besides the standard library (pythonfmu itself ships inside the FMU); numba compiles
# the plant's kernels (without it the plain-Python kernel runs, correct but much slower).
REQUIREMENTS = ("numpy>=1.26,<3", "numba>=0.60,<0.70")
FINGER_REQUIREMENTS = {"rom": (), "pymunk": ("pymunk>=6.6,<8",)}


class FmuBuildError(ValueError):
    """The FMU cannot be built as asked (a bad finger, a unit without SI exponents)."""

# unit name -> SI base-unit exponents, as FMI 2.0 BaseUnit attributes
SI_UNITS = {
    "1": {},
    "s": {"s": 1},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m3": {"m": 3},
    "kg": {"kg": 1},
    "K": {"K": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "Pa": {"kg": 1, "m": -1, "s": -2},
    "J": {"kg": 1, "m": 2, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3},
    "Hz": {"s": -1},
    "m3/(s.Pa)": {"kg": -1, "m": 4, "s": 1},
    "m3/Pa": {"kg": -1, "m": 4, "s": 2},
    "m2": {"m": 2},
    "kg/m3": {"kg": 1, "m": -3},
    "rad": {"rad": 1},
    "m/s2": {"m": 1, "s": -2},
}


def build(script, out_dir, project_files=(), variables=None, outputs_feed_through=True, resources=None,
          can_get_and_set_state=True):
    """Build an FMU from a pythonfmu slave script and patch its model description; return the FMU's path.

    ``variables`` maps variable names to ``(unit, description)``; ``outputs_feed_through=False`` declares that no
    output depends directly on an input; ``resources`` maps extra file names to text shipped in resources/.
    With ``can_get_and_set_state`` the FMU declares fmi2GetFMUstate/SetFMUstate (the slave must then save and
    restore its whole state itself).
    """
    from pythonfmu import FmuBuilder

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    script = Path(script).resolve()
    saved_path, module = list(sys.path), script.stem
    with tempfile.TemporaryDirectory(prefix="hcm_fmu_") as tmp:
        extra = []
        for name, text in (resources or {}).items():
            (Path(tmp) / name).write_text(text)
            extra.append(Path(tmp) / name)
        try:
            fmu = FmuBuilder.build_FMU(script, dest=out_dir, project_files=[*map(Path, project_files), *extra],
                                       canGetAndSetFMUstate=can_get_and_set_state)
        finally:  # pythonfmu puts the script's folder on sys.path and imports it as a top-level module
            sys.path[:] = saved_path
            sys.modules.pop(module, None)
    patch_model_description(fmu, variables or {}, outputs_feed_through)
    return Path(fmu)


def patch_model_description(fmu, variables, outputs_feed_through=True):
    """Add units, descriptions, min/max and (optionally) empty output dependencies to ``fmu``'s modelDescription.xml.

    ``variables`` maps names to ``(unit, description)`` or to a dict with keys unit, description, min, max.
    """
    fmu = Path(fmu)
    variables = {name: v if isinstance(v, dict) else {"unit": v[0], "description": v[1]}
                 for name, v in variables.items()}
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    units = sorted({v["unit"] for v in variables.values() if v.get("unit")})
    unknown = [u for u in units if u not in SI_UNITS]
    if unknown:
        raise FmuBuildError(f"unit {unknown[0]!r} is not in cosim.fmu.build.SI_UNITS; add its base-unit exponents")
    if units:
        definitions = ET.Element("UnitDefinitions")
        for unit in units:
            ET.SubElement(ET.SubElement(definitions, "Unit", name=unit), "BaseUnit",
                          {k: str(v) for k, v in SI_UNITS[unit].items()})
        after = root.find("CoSimulation")
        root.insert(list(root).index(after) + 1, definitions)
    for var in root.iter("ScalarVariable"):
        info = variables.get(var.get("name"), {})
        if info.get("description"):
            var.set("description", info["description"])
        typed = var[0]
        for key, value in typed.attrib.items():     # XML Schema spells the IEEE specials INF, -INF, NaN
            typed.set(key, {"inf": "INF", "-inf": "-INF", "nan": "NaN"}.get(value, value))
        if typed.tag == "Real":
            if info.get("unit"):
                typed.set("unit", info["unit"])
            for key in ("min", "max"):
                if info.get(key) is not None and math.isfinite(info[key]):
                    typed.set(key, repr(float(info[key])))
    if not outputs_feed_through:
        for unknown_ in root.findall("ModelStructure/Outputs/Unknown"):
            unknown_.set("dependencies", "")
    ET.indent(root, "  ")
    text = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    _replace_member(fmu, "modelDescription.xml", text)


def _replace_member(zip_path, member, data):
    tmp = zip_path.with_suffix(".tmp")
    with zipfile.ZipFile(zip_path) as zin, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            zout.writestr(item.filename, data if item.filename == member else zin.read(item.filename))
    shutil.move(tmp, zip_path)


def validate(fmu):
    """Problems ``fmpy validate`` finds in ``fmu`` (an empty list when there are none)."""
    from fmpy.validation import validate_fmu

    return list(validate_fmu(str(fmu)))


# --- the gripper plant ------------------------------------------------------------------------------------------
def interface_spec(finger="rom"):
    """The FMU's variables, taken from the plant itself (runs where the plant imports)."""
    from plant_models import signals
    from plant_models.gripper import GripperParams, GripperPlant, Numerics

    if finger not in FINGERS:
        raise FmuBuildError(f"finger = {finger!r} is not allowed: one of {', '.join(FINGERS)}")
    params, numerics, chain = GripperParams(), Numerics(), None
    if finger == "pymunk":
        from plant_models.gripper_pymunk import PymunkGripperPlant
        from plant_models.pymunk_finger import ChainParams

        chain = ChainParams()
        plant = PymunkGripperPlant(params, numerics, chain)
    else:
        plant = GripperPlant(params, numerics)
    initial = plant.outputs()
    outputs = {s.name: [s.kind, s.unit, s.description,
                        bool(initial[s.name]) if s.kind == "Boolean" else float(initial[s.name])]
               for s in signals.outputs(finger)}
    return {
        "finger": finger,
        "can_get_and_set_state": finger == "rom",   # the pymunk space cannot be restored bit-exactly
        "requirements": list(REQUIREMENTS + FINGER_REQUIREMENTS[finger]),
        "inputs": {name: [signals.BY_NAME[name].unit, signals.BY_NAME[name].description, signals.BY_NAME[name].start]
                   for name in plant.INPUTS},
        "parameters": {name: list(row) for name, row in signals.parameter_table(params, numerics, chain).items()},
        "outputs": outputs,
    }


def port_markdown(spec):
    """The FMU's inputs and outputs as the rows of docs/fmu.md's table (name, causality, type, unit, start, allowed,
    description)."""
    rows = [f"| `{n}` | input | Real | {u} | {start:g} | [0, 1] | {d} |" for n, (u, d, start) in spec["inputs"].items()]
    for n, (kind, unit, description, start) in spec["outputs"].items():
        value = str(start).lower() if kind == "Boolean" else f"{start:.6g}"
        rows.append(f"| `{n}` | output | {kind} | {unit if kind == 'Real' else ''} | {value} | | {description} |")
    return rows


def parameter_markdown(spec):
    """The FMU parameters as the rows of docs/fmu.md's table (name, type, unit, start, allowed, description, field)."""
    rows = []
    for name, (path, kind, unit, description, start, limits) in spec["parameters"].items():
        if kind == "Real":
            allowed = f"{'(' if limits[2] else '['}{limits[0]:g}, {limits[1]:g}]"
        elif kind == "Integer":
            allowed = f"[{limits[0]}, {limits[1]}]"
        else:
            allowed = ", ".join(limits)
        value = f"{start:g}" if isinstance(start, float) else str(start)
        rows.append(f"| `{name}` | {kind} | {unit if kind != 'String' else ''} | {value} | {allowed} | {description} | "
                    f"`{'.'.join(path)}` |")
    return rows


def variable_table(spec):
    """{name: {"unit", "description", "min", "max"}} for the modelDescription patch."""
    table = {n: {"unit": u, "description": d, "min": 0.0, "max": 1.0} for n, (u, d, *_) in spec["inputs"].items()}
    for n, (_path, kind, unit, description, _value, limits) in spec["parameters"].items():
        table[n] = {"unit": unit if kind == "Real" else None, "description": description}
        if kind in ("Real", "Integer"):
            table[n].update(min=limits[0], max=limits[1])
    for n, (kind, u, d, _) in spec["outputs"].items():
        table[n] = {"unit": u if kind == "Real" else None, "description": d}
    return table


def build_fmu(out_dir, finger="rom"):
    """Build ``out_dir/GripperPlant.fmu`` from plant_models (finger model "rom" or "pymunk"); return its path."""
    import plant_models

    from cosim.fmu import slave

    spec = interface_spec(finger)
    package = Path(plant_models.__file__).parent
    fmu = build(Path(slave.__file__), out_dir, project_files=[package], variables=variable_table(spec),
                outputs_feed_through=False, resources={slave.OPTIONS_FILE: json.dumps(spec, indent=1)},
                can_get_and_set_state=spec["can_get_and_set_state"])
    target = Path(out_dir) / "GripperPlant.fmu"
    if fmu.resolve() != target.resolve():
        shutil.move(fmu, target)
    return target


def cache_folder():
    """Where :func:`cached_fmu` keeps its builds: ``fmu/`` in the bench's cache (``plant_models.jit.cache_root()``)."""
    from plant_models.jit import cache_root

    return Path(cache_root()) / "fmu"


def cached_fmu(finger="rom"):
    """``GripperPlant.fmu`` for ``finger`` from the bench's cache, built there on first use; None when the cache
    folder cannot be written (the caller then builds one with :func:`build_fmu`).

    A build takes about 0.25 s, a fifth of a 3.6 s CAN scene's whole run, and ``plant = "fmu"`` would build one per
    run. The file is named for the content of everything that goes into it (:func:`fmu_digest`), so any edit of the
    plant, the slave or this builder builds a new one; as for the kernels, the builds of the most recently used
    ``plant_models.jit.KEEP_VERSIONS`` code versions are kept (two commits compared side by side build nothing
    again). A build is written beside its final name and renamed into place, so a process never reads a
    half-written FMU; a file that is not a readable FMU is built again."""
    from plant_models.jit import beyond_most_recent

    folder = cache_folder()
    path = folder / f"GripperPlant-{finger}-{fmu_digest(finger)}.fmu"
    if _readable(path):
        try:
            os.utime(path)                               # used now: the pruning below keeps what was used last
        except OSError:
            pass
        return path
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix=".build-", dir=folder) as tmp:
            os.replace(build_fmu(tmp, finger), path)
    except OSError:
        return None
    own = re.compile(rf"GripperPlant-{finger}-[0-9a-f]{{16}}\.fmu")           # only this function's own builds
    builds = {b: [b] for b in folder.iterdir() if own.fullmatch(b.name) and b.is_file()}
    for old in beyond_most_recent(builds, path):
        old.unlink(missing_ok=True)
    return path


def _readable(path):
    try:
        with zipfile.ZipFile(path) as z:
            return z.getinfo("modelDescription.xml").file_size > 0 and z.testzip() is None
    except (OSError, KeyError, zipfile.BadZipFile):
        return False


def fmu_digest(finger="rom"):
    """A digest of what a ``GripperPlant.fmu`` for ``finger`` is built from: every file of ``plant_models`` (the FMU
    ships them, and its interface spec is computed from them), the slave, this builder, and the versions of Python,
    pythonfmu and numpy (the spec's start values are numpy's arithmetic)."""
    import hashlib

    import numpy
    import plant_models
    import pythonfmu

    from cosim.fmu import slave

    package = Path(plant_models.__file__).parent
    files = [f for f in sorted(package.rglob("*")) if f.is_file() and "__pycache__" not in f.parts]
    digest = hashlib.sha256()
    for f in [*files, Path(slave.__file__), Path(__file__)]:
        digest.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    digest.update(f"{finger} {sys.version_info[0]}.{sys.version_info[1]} {pythonfmu.__version__} "
                  f"{numpy.__version__}".encode())
    return digest.hexdigest()[:16]


def fmu_spec(path):
    """The interface spec a GripperPlant.fmu was built with (resources/gripper_fmu.json)."""
    from cosim.fmu import slave

    with zipfile.ZipFile(path) as z:
        return json.loads(z.read(f"resources/{slave.OPTIONS_FILE}"))
