"""Errors raised by the plant models (plant_models may not import cosim; the CLI maps these to exit status 3)."""


class PlantNumericalError(ArithmeticError):
    """The integration failed, blew up or tunnelled; nothing it computed may be written out."""


class UnstableStepError(PlantNumericalError):
    """A forced or explicit step exceeds the largest stable step."""

    def __init__(self, what, step, largest_stable):
        self.step, self.largest_stable = step, largest_stable
        super().__init__(f"{what}: step {step:.3g} s is unstable; the largest stable step is {largest_stable:.3g} s")


class ModelConfigError(ValueError):
    """A model parameter is outside what the model allows (the CLI reports it as bad input, exit status 2)."""
