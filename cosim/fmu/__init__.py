"""The plant as an FMI 2.0 co-simulation FMU: the pythonfmu slave (``slave``), its build and validation (``build``).

This package imports only the plant (``plant_models``), pythonfmu and fmpy (tests/test_layering.py): the FMU it
builds carries the plant and nothing of the co-simulation.
"""

from cosim.fmu.build import (FINGERS, REQUIREMENTS, FmuBuildError, build, build_fmu, cached_fmu,  # noqa: F401
                             fmu_spec, validate)
