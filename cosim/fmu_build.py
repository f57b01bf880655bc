"""Build FMI 2.0 co-simulation FMUs from pythonfmu slaves, and finish their modelDescription.xml.

pythonfmu 0.7.0 writes no units and no descriptions, and leaves the outputs' dependencies out, which per FMI 2.0
means "depends on every input" (a direct feedthrough). :func:`patch_model_description` adds a ``UnitDefinitions``
element (SI base-unit exponents), ``unit`` and ``description`` attributes, and, for a slave whose outputs only change
in doStep, empty output dependencies; then the FMU is re-zipped.

:func:`build_fmu` builds ``GripperPlant.fmu`` from ``plant_models/fmu_slave.py`` with the ``plant_models`` package
source shipped in the FMU's resources (the same code ``hcm run`` imports; nothing is copied into the repository), and
:func:`plant_fmu_block` wraps it as a master block with parameters.
"""

import json
import math
import shutil
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

from cosim.errors import ConfigError, InterfaceError

FINGERS = ("rom", "pymunk")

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
        raise ConfigError(f"unit {unknown[0]!r} is not in cosim.fmu_build.SI_UNITS; add its base-unit exponents")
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
def build_fmu(out_dir, finger="rom"):
    """Build ``out_dir/GripperPlant.fmu`` from plant_models (finger model "rom" or "pymunk"); return its path."""
    import plant_models
    from plant_models import fmu_slave

    if finger not in FINGERS:
        raise ConfigError(f"finger = {finger!r} is not allowed: one of {', '.join(FINGERS)}")
    try:
        spec = fmu_slave.interface_spec(finger)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    package = Path(plant_models.__file__).parent
    fmu = build(Path(fmu_slave.__file__), out_dir, project_files=[package], variables=fmu_slave.variable_table(spec),
                outputs_feed_through=False, resources={fmu_slave.OPTIONS_FILE: json.dumps(spec, indent=1)},
                can_get_and_set_state=spec["can_get_and_set_state"])
    target = Path(out_dir) / "GripperPlant.fmu"
    if fmu.resolve() != target.resolve():
        shutil.move(fmu, target)
    return target


def fmu_spec(path):
    """The interface spec a GripperPlant.fmu was built with (resources/gripper_fmu.json)."""
    from plant_models import fmu_slave

    with zipfile.ZipFile(path) as z:
        return json.loads(z.read(f"resources/{fmu_slave.OPTIONS_FILE}"))


def plant_fmu_block(path, name="plant", params=None, numerics=None, chain=None, parameters=None, **unsupported):
    """A master block over a built GripperPlant.fmu.

    ``params`` / ``numerics`` / ``chain`` (a ``GripperParams`` / ``Numerics`` / ``ChainParams``, e.g. from a scene;
    ``chain`` for an FMU built with the pymunk fingers) become FMU parameter values; a plant that differs in a field
    the FMU does not expose is refused. ``parameters`` (FMU names, SI values, supply gauge) are applied on top. Other
    keyword arguments name plant parts the FMU cannot take (``payload=``, ``table=``, ``lift=``): any that is not
    None is refused.
    """
    from cosim.blocks import FmuBlock
    from plant_models import fmu_slave
    from plant_models.gripper import GripperParams, Numerics

    if not Path(path).is_file():
        raise InterfaceError(f"FMU {str(path)!r} does not exist; build it with `hcm fmu build --out DIR`")
    never = {"lift": lambda lift: lift.t_start == math.inf}    # a lift that never starts is no lift
    given = [key for key, value in unsupported.items()
             if value is not None and not never.get(key, lambda _: False)(value)]
    if given:
        raise ConfigError(f"plant = 'fmu': {given[0]} is not allowed with the FMU plant (GripperPlant.fmu takes "
                          f"no {given[0]}); use plant = 'direct'")
    finger = fmu_spec(path)["finger"]
    if finger == "pymunk" and chain is None and (params is not None or numerics is not None):
        raise ConfigError(f"plant = 'fmu': {Path(path).name} has the pymunk fingers: give chain= (the scene's "
                          f"ChainParams) with params, or the chain's defaults would silently replace the scene's")
    if finger != "pymunk" and chain is not None:
        raise ConfigError(f"plant = 'fmu': chain is given but {Path(path).name} was built with finger = {finger!r}")
    values = {}
    if params is not None or numerics is not None or chain is not None:
        try:
            values = fmu_slave.fmu_parameters(params or GripperParams(), numerics or Numerics(), chain)
        except ValueError as exc:
            raise ConfigError(f"plant = 'fmu': {exc}") from exc
    values.update(parameters or {})
    return FmuBlock(name, path, parameters=values)
