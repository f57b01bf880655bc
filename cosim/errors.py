"""The bench's exception tree: user-facing errors carry one line that the CLI prints without a traceback."""


class BenchError(Exception):
    """Base of every error the bench reports to a user as one line (CLI exit status 2 unless said otherwise)."""

    exit_status = 2


class SceneError(BenchError):
    """A scene file names an unknown key, a wrong type or a value outside what is allowed."""


class ConfigError(BenchError):
    """A parameter or option given on the command line or in a config file is not allowed."""


class NumericalError(BenchError):
    """The integration blew up, tunnelled, or a forced step is unstable; nothing is written out."""

    exit_status = 3


class InterfaceError(BenchError):
    """A CAN interface or an FMU could not be opened or used."""

    exit_status = 4
