"""The bench's exception tree: user-facing errors carry one line that the CLI prints without a traceback.

``plant_models`` may not import cosim: it raises ``plant_models.errors.PlantNumericalError`` and
``ModelConfigError``, which the CLI reports like :class:`NumericalError` (exit 3) and bad input (exit 2).
"""

from plant_models.errors import PlantNumericalError


class BenchError(Exception):
    """Base of every error the bench reports to a user as one line (CLI exit status 2 unless said otherwise)."""

    exit_status = 2


class SceneError(BenchError):
    """A scene file names an unknown key, a wrong type or a value outside what is allowed."""


class ConfigError(BenchError):
    """A parameter or option given on the command line or in a config file is not allowed."""


class NumericalError(BenchError, PlantNumericalError):
    """The integration blew up, tunnelled, or a forced step is unstable; nothing is written out."""

    exit_status = 3


class InterfaceError(BenchError):
    """A CAN interface or an FMU could not be opened or used."""

    exit_status = 4
