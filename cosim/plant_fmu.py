"""A built GripperPlant.fmu as a master block, with the plant's parameters as FMU parameter values."""

import math
from pathlib import Path

from cosim.errors import ConfigError, InterfaceError
from cosim.fmu import FmuBuildError, build_fmu, cached_fmu, fmu_spec  # noqa: F401  (build_fmu, cached_fmu: for callers)


def plant_fmu_block(path, name="plant", params=None, numerics=None, chain=None, parameters=None, **unsupported):
    """A master block over a built GripperPlant.fmu.

    ``params`` / ``numerics`` / ``chain`` (a ``GripperParams`` / ``Numerics`` / ``ChainParams``, e.g. from a scene;
    ``chain`` for an FMU built with the pymunk fingers) become FMU parameter values; a plant that differs in a field
    the FMU does not expose is refused. ``parameters`` (FMU names, SI values, supply gauge) are applied on top. Other
    keyword arguments name plant parts the FMU cannot take (``payload=``, ``table=``, ``lift=``): any that is not
    None is refused.
    """
    from cosim.blocks import FmuBlock
    from plant_models.gripper import GripperParams, Numerics
    from plant_models.signals import named_parameters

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
            values = named_parameters(params or GripperParams(), numerics or Numerics(), chain)
        except ValueError as exc:
            raise ConfigError(f"plant = 'fmu': {exc}") from exc
    values.update(parameters or {})
    from plant_models.signals import OPTIONAL_INPUTS

    return FmuBlock(name, path, parameters=values, input_defaults=OPTIONAL_INPUTS)
