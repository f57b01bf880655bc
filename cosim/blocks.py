"""Blocks of a co-simulation: units with named input and output ports that a master steps on its clock.

A block advances from ``t`` to ``t + h`` in :meth:`Block.do_step` with its inputs held constant over the step
(zero-order hold); :meth:`Block.get_output` gives the value at the block's current time. ``feedthrough`` names the
(input, output) pairs whose output follows the input at the same instant (a direct, algebraic dependency): the master
uses it to order Gauss-Seidel steps and to refuse algebraic loops. A block that can save and restore its whole state
(``can_rollback``) lets the master reject a step and redo it smaller.

Two kinds: :class:`PythonBlock` wraps any Python object with the stepped-plant interface (the in-process
``GripperPlant``, the firmware, the bench controller, the bus); :class:`FmuBlock` runs an FMI 2.0 co-simulation FMU
through fmpy's ``FMU2Slave``.
"""

import collections
import difflib
import logging
import os
import sys
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

from cosim.errors import ConfigError, InterfaceError, NumericalError


@dataclass(frozen=True)
class SampleTime:
    """A sampled block runs at ``t0 + offset + k * period`` (s); between its samples its outputs hold."""

    period: float
    offset: float = 0.0

    def __post_init__(self):
        if not self.period > 0.0:
            raise ConfigError(f"sample_time.period = {self.period!r} s is not allowed: must be > 0")
        if not 0.0 <= self.offset < self.period:
            raise ConfigError(f"sample_time.offset = {self.offset!r} s is not allowed: must be in [0, period)")

    def fractions(self):
        """(period, offset) as exact decimal fractions, so that sample instants land exactly on the master's grid."""
        return exact(self.period), exact(self.offset)


def exact(seconds):
    """A time in seconds as the exact decimal fraction it was written as (1e-3 -> 1/1000, not the nearest double)."""
    return Fraction(repr(float(seconds)))


class Block:
    """Base of every block: a name, input and output port names, an optional sample time, the outputs' units.

    Subclasses implement :meth:`set_input`, :meth:`get_output` and :meth:`do_step`, and :meth:`get_state` /
    :meth:`set_state` if they can roll back. ``breakpoints``: times (s) at which the block's outputs change
    discontinuously (a command schedule's instants): the master lands a communication point on each, so that what
    changes at ``t`` acts from ``t`` on. ``units``: {output: SI unit} ("1" dimensionless; missing: unknown).
    ``input_defaults``: {input: start value} for inputs that may be left unconnected (they then hold it).
    """

    can_rollback = False
    can_step_many = False      # do_steps(t_starts, hs, ports) advances it over several steps in one call
    piecewise_constant = False  # its outputs change only at its breakpoints (a schedule), whatever its inputs

    def __init__(self, name, inputs, outputs, sample_time=None, feedthrough=(), breakpoints=(), units=None,
                 input_defaults=None):
        if not name or "." in name:
            raise ConfigError(f"block name = {name!r} is not allowed: a non-empty name without '.'")
        self.name = name
        self.inputs = tuple(inputs)
        self.outputs = tuple(outputs)
        if isinstance(sample_time, (int, float)):
            sample_time = SampleTime(float(sample_time))
        self.sample_time = sample_time
        self.feedthrough = frozenset(feedthrough)
        self.breakpoints = tuple(sorted(float(t) for t in breakpoints))
        self.units = dict(units or {})
        self.input_defaults = dict(input_defaults or {})
        for i, o in self.feedthrough:
            if i not in self.inputs or o not in self.outputs:
                raise ConfigError(f"block {name}: feedthrough ({i!r}, {o!r}) names a port the block does not have")

    def initialize(self, t0):
        """Prepare to run from ``t0`` (s): instantiate, apply parameters, compute initial outputs."""

    def set_input(self, name, value):
        raise NotImplementedError

    def get_output(self, name):
        raise NotImplementedError

    def set_inputs(self, names, values):
        """Set several inputs at once; blocks with a costly call per port (FMUs) batch them."""
        for name, value in zip(names, values):
            self.set_input(name, value)

    def get_outputs(self, names):
        """Several outputs at once, in the order of ``names``."""
        return [self.get_output(name) for name in names]

    def do_step(self, t, h):
        """Advance from ``t`` to ``t + h`` (s) with the inputs held."""
        raise NotImplementedError

    def get_state(self):
        """An opaque snapshot of the whole state, for :meth:`set_state`."""
        raise InterfaceError(f"block {self.name} cannot save its state (can_rollback is False)")

    def set_state(self, state):
        raise InterfaceError(f"block {self.name} cannot restore a state (can_rollback is False)")

    def release_state(self, state):
        """Free a snapshot that the master no longer needs (FMU states live in the FMU's memory)."""

    def terminate(self):
        """Release what the block holds; the block is not stepped afterwards."""

    def statistics(self):
        """How the block's own computation went ({name: number}), for the run's summary; {} if it keeps none."""
        return {}

    def check_port(self, port, kind):
        """Raise a ConfigError naming the block, the port and the ports it has, with a "did you mean"."""
        ports = self.inputs if kind == "input" else self.outputs
        if port not in ports:
            raise ConfigError(f"{self.name}.{port}: block {self.name} has no {kind} {port!r}"
                              f"{did_you_mean(port, ports)}; its {kind}s: {', '.join(ports) or 'none'}")


def did_you_mean(word, choices):
    close = difflib.get_close_matches(word, list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


class Portless:
    """Base of Python objects stepped as blocks that have no ports (observers, clocks, a bus advancing itself)."""

    INPUTS = OUTPUTS = ()

    def set_input(self, name, value):
        raise KeyError(f"{type(self).__name__} has no input {name!r}")

    def output(self, name):
        raise KeyError(f"{type(self).__name__} has no output {name!r}")


class PythonBlock(Block):
    """A block over a Python object with the stepped interface.

    The object provides ``set_input(name, value)``, ``do_step(t, h)`` and ``output(name)`` (or ``get_output``); it may
    provide ``INPUTS`` / ``OUTPUTS`` (port names, taken when ``inputs`` / ``outputs`` are not given; an ``OUTPUTS``
    dict of ``{name: (unit, description)}`` gives the units too), ``BREAKPOINTS`` (times its outputs jump),
    ``INPUT_DEFAULTS`` ({input: start value} of inputs that may stay unconnected), ``PIECEWISE_CONSTANT`` (its
    outputs change only at its breakpoints), ``do_steps(t_starts, hs, ports)`` with ``can_step_many`` (several steps
    in one call, returning each step's outputs),
    ``get_outputs(names)`` (a faster bulk read), ``statistics()``, ``initialize(t0)``, and ``get_state()`` /
    ``set_state(state)``, which make the block able to roll back. The state that ``get_state`` returns must not change
    when the object steps on (a copy, not a view).
    """

    def __init__(self, name, obj, inputs=None, outputs=None, sample_time=None, feedthrough=(), breakpoints=None):
        inputs = getattr(obj, "INPUTS", ()) if inputs is None else inputs
        declared = getattr(obj, "OUTPUTS", ())
        outputs = declared if outputs is None else outputs
        units = {n: v[0] for n, v in declared.items()} if isinstance(declared, dict) else {}
        breakpoints = getattr(obj, "BREAKPOINTS", ()) if breakpoints is None else breakpoints
        super().__init__(name, inputs, outputs, sample_time, feedthrough, breakpoints, units,
                         getattr(obj, "INPUT_DEFAULTS", None))
        self.obj = obj
        self.set_input = obj.set_input
        self.get_output = getattr(obj, "get_output", None) or obj.output
        if hasattr(obj, "get_outputs"):
            self.get_outputs = obj.get_outputs
        if hasattr(obj, "set_inputs"):
            self.set_inputs = obj.set_inputs
        self.do_step = obj.do_step
        if hasattr(obj, "do_steps"):
            self.do_steps = obj.do_steps
            self.can_step_many = bool(getattr(obj, "can_step_many", True))
        self.piecewise_constant = bool(getattr(obj, "PIECEWISE_CONSTANT", False))
        self.can_rollback = hasattr(obj, "get_state") and hasattr(obj, "set_state")

    def statistics(self):
        stats = getattr(self.obj, "statistics", None)
        return dict(stats()) if callable(stats) else {}

    def initialize(self, t0):
        init = getattr(self.obj, "initialize", None)
        if init is not None:
            init(t0)

    def get_state(self):
        if not self.can_rollback:
            return super().get_state()
        return self.obj.get_state()

    def set_state(self, state):
        if not self.can_rollback:
            return super().set_state(state)
        self.obj.set_state(state)


# FMI 2.0 status -> Python logging level for the FMU's own log messages.
_FMI_LOG_LEVELS = (logging.INFO, logging.WARNING, logging.WARNING, logging.ERROR, logging.CRITICAL, logging.INFO)
_FMI_STATUS_NAMES = ("ok", "warning", "discard", "error", "fatal", "pending")

# The FMU folders instantiated now, each with its count of instances (several blocks share a kept folder).
_LIVE_UNZIPPED = collections.Counter()


class FmuBlock(Block):
    """An FMI 2.0 co-simulation FMU as a block, through fmpy's ``FMU2Slave``.

    Ports are the FMU's input and output variables by name; ``parameters`` maps variable names (parameters or
    inputs) to start values applied in initialization mode. The FMU's log goes to the Python logger
    ``cosim.fmu.<name>`` (FMI status ok -> INFO, warning/discard -> WARNING, error -> ERROR, fatal -> CRITICAL) and
    the last messages are quoted in the error raised when an FMI call fails. ``feedthrough=None`` takes the output
    dependencies of the model description (an output without a ``dependencies`` attribute depends on every input,
    as FMI 2.0 section 2.2.8 says); ``True``/``False`` overrides it. ``input_defaults``: {input: value} of inputs
    that may stay unconnected (every other input must be driven, though FMI gives each a start value).
    """

    def __init__(self, name, path, parameters=None, sample_time=None, feedthrough=None, instance_name=None,
                 input_defaults=None):
        from fmpy import read_model_description

        self.path = Path(path)
        if not self.path.is_file():
            raise InterfaceError(f"FMU {name}: file {str(self.path)!r} does not exist")
        try:
            md = read_model_description(str(self.path), validate=False)
        except Exception as exc:  # fmpy raises bare Exception / zipfile / lxml errors
            raise InterfaceError(f"FMU {name}: {self.path.name} is not a readable FMU ({exc})") from exc
        if not md.fmiVersion.startswith("2.") or md.coSimulation is None:
            raise InterfaceError(f"FMU {name}: {self.path.name} is FMI {md.fmiVersion} "
                                 f"{'without' if md.coSimulation is None else 'with'} co-simulation; "
                                 f"an FMI 2.0 co-simulation FMU is required")
        self.model_description = md
        self.variables = {v.name: v for v in md.modelVariables}
        inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        outputs = [v.name for v in md.modelVariables if v.causality == "output"]
        super().__init__(name, inputs, outputs, sample_time, self._feedthrough(md, inputs, feedthrough),
                         input_defaults=input_defaults)
        self.can_rollback = bool(md.coSimulation.canGetAndSetFMUstate)
        self.parameters = dict(parameters or {})
        for key, value in self.parameters.items():
            self._check_settable(key, value)
        self.instance_name = instance_name or name
        self.log = logging.getLogger(f"cosim.fmu.{name}")
        self.messages = collections.deque(maxlen=20)
        self._fmu = None
        self._unzipdir = None
        self._unzipped = None             # cosim.fmu_unzip.Unzipped: the folder, leased while initialized
        group = {"Enumeration": "Integer"}       # enumerations are read with fmi2GetInteger
        self._by_type = {kind: [v for v in md.modelVariables
                                if v.causality == "output" and group.get(v.type, v.type) == kind]
                         for kind in ("Real", "Integer", "Boolean", "String")}
        self._out = {}
        self._readers = None
        self._input_writers = {}
        self._stale = False
        self._worst = 0      # worst FMI status returned so far (3 error, 4 fatal)

    @staticmethod
    def _feedthrough(md, inputs, override):
        outputs = [u for u in md.outputs]
        if override is not None:
            return {(i, u.variable.name) for u in outputs for i in inputs} if override else ()
        pairs = set()
        for u in outputs:
            deps = inputs if u.dependencies is None else [d.name for d in u.dependencies if d.name in inputs]
            pairs.update((i, u.variable.name) for i in deps)
        return pairs

    def _check_settable(self, key, value):
        var = self.variables.get(key)
        if var is None:
            raise ConfigError(f"FMU {self.name}: parameter {key!r} = {value!r} is not a variable of "
                              f"{self.path.name}{did_you_mean(key, self.variables)}")
        if var.causality not in ("parameter", "input") or var.variability == "constant":
            raise ConfigError(f"FMU {self.name}: {key!r} = {value!r} cannot be set: it is a {var.variability} "
                              f"{var.causality}; only parameters and inputs take start values")

    # --- lifecycle -------------------------------------------------------------------------------------------------
    def initialize(self, t0):
        from fmpy.fmi2 import FMU2Slave

        from cosim.fmu_unzip import unzipped

        self._worst = 0
        self._unzipped = unzipped(self.path)
        self._unzipdir = str(self._unzipped.folder)
        _LIVE_UNZIPPED[self._unzipdir] += 1
        md = self.model_description
        self._fmu = FMU2Slave(guid=md.guid, unzipDirectory=self._unzipdir,
                              modelIdentifier=md.coSimulation.modelIdentifier, instanceName=self.instance_name)
        self._callbacks = self._make_callbacks()
        try:
            self._fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        except Exception as exc:
            self._fmu.freeLibrary()
            self._fmu = None
            raise InterfaceError(f"FMU {self.name}: could not instantiate {self.path.name}{self._logged()}") from exc
        self._call("setupExperiment", startTime=t0)
        self._call("enterInitializationMode")
        for key, value in self.parameters.items():
            self._write(self.variables[key], value)
        self._call("exitInitializationMode")
        self._component = self._fmu.component
        self._c_functions = {name: getattr(self._fmu.dll, name)
                             for name in ("fmi2DoStep", "fmi2SetReal", "fmi2GetReal", "fmi2GetInteger",
                                          "fmi2GetBoolean")}
        self._refresh()

    def _make_callbacks(self):
        from fmpy.fmi1 import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE)

        # Not fmpy.logging.addLoggerProxy: its C proxy keeps one global pointer to the last logger registered, so
        # with two FMUs one block's messages reach the other's logger, and a freed block leaves a dangling pointer.
        # The message arrives unformatted: an FMU that passes printf arguments shows its format string.
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(self._on_log)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        return callbacks

    def _on_log(self, env, instance, status, category, message):
        status = status if 0 <= status < len(_FMI_STATUS_NAMES) else 3
        text = message.decode("utf-8", "replace") if message else ""
        cat = category.decode("utf-8", "replace") if category else "-"
        self.messages.append((_FMI_STATUS_NAMES[status], cat, text))
        self.log.log(_FMI_LOG_LEVELS[status], "[%s] %s", cat, text)

    def _logged(self):
        bad = [f"[{s}/{c}] {m}" for s, c, m in self.messages if s in ("warning", "discard", "error", "fatal")]
        return "; the FMU logged: " + " | ".join(bad[-3:]) if bad else " (the FMU logged nothing)"

    def _call(self, method, *args, **kwargs):
        from fmpy.fmi1 import FMICallException

        try:
            return getattr(self._fmu, method)(*args, **kwargs)
        except FMICallException as exc:
            self._failed(exc.function, exc.status, exc)

    def _fmi2(self, function, *args):
        """``function`` of the FMI 2.0 C API (``fmi2DoStep``, ``fmi2GetReal`` ...) called on the binary with this
        instance, its status checked as :meth:`_call` checks it. For the calls of every step: fmpy's method around
        each (its argument arrays, a logging wrapper that looks the function up) cost more than the call itself.
        The C functions are the ones fmpy loaded, with the argument types it set."""
        status = self._c_functions[function](self._component, *args)
        if status > 1:                                   # worse than fmi2Warning
            self._failed(function, status)
        return status

    def _failed(self, function, status, cause=None):
        self._worst = max(self._worst, status)
        text = f"FMU {self.name}: {function} failed ({_FMI_STATUS_NAMES[status]}){self._logged()}"
        raise (NumericalError if status == 2 else InterfaceError)(text) from cause

    def terminate(self):
        """Terminate and free the instance, as far as FMI 2.0 allows after the worst status seen.

        After fmi2Error only fmi2FreeInstance may be called; after fmi2Fatal nothing (pythonfmu has then already
        released its Python objects, and a further call would use them after they were freed), so the instance and
        its library are left as they are.
        """
        if self._fmu is not None:
            if self._worst < 3:
                try:
                    self._call("terminate")
                except (InterfaceError, NumericalError):   # _call noted the status; free as far as it allows
                    pass
            if self._worst < 4:
                # fmi2FreeInstance alone, then the library released once: fmpy's freeInstance() unloads the library
                # itself (0.3.x), and a second dlclose took another instance's reference with it, so that instance's
                # next call ran in unmapped memory (two instances of one FMU whose binary can be unloaded)
                self._fmu.fmi2FreeInstance(self._fmu.component)
                self._fmu.freeLibrary()
            self._fmu = None
        if self._unzipdir:
            # pythonfmu's binary put the FMU's resources/ on sys.path: off again once no instance of this folder is
            # left (a kept folder is the cache's, cosim.fmu_unzip; a temporary one goes with its files)
            _LIVE_UNZIPPED[self._unzipdir] -= 1
            if _LIVE_UNZIPPED[self._unzipdir] <= 0:
                del _LIVE_UNZIPPED[self._unzipdir]
                inside = self._unzipdir + os.sep
                sys.path[:] = [p for p in sys.path if p != self._unzipdir and not p.startswith(inside)]
            self._unzipped.release()
            self._unzipdir = self._unzipped = None

    # --- ports -----------------------------------------------------------------------------------------------------
    def _write(self, var, value):
        kind = var.type
        if kind == "Real":
            self._call("setReal", [var.valueReference], [float(value)])
        elif kind in ("Integer", "Enumeration"):
            self._call("setInteger", [var.valueReference], [int(value)])
        elif kind == "Boolean":
            self._call("setBoolean", [var.valueReference], [bool(value)])
        else:
            self._call("setString", [var.valueReference], [str(value)])

    def set_input(self, name, value):
        self._write(self.variables[name], value)
        self._stale = self._stale or bool(self.feedthrough)

    def set_inputs(self, names, values):
        key = tuple(names)
        writer = self._input_writers.get(key)
        if writer is None:
            writer = self._input_writers[key] = self._make_input_writer(names)
        reals, vr, n, buffer, others = writer
        if n:
            buffer[:] = [float(values[k]) for k in reals]
            self._fmi2("fmi2SetReal", vr, n, buffer)
        for k in others:
            self._write(self.variables[names[k]], values[k])
        self._stale = self._stale or bool(self.feedthrough)

    def _make_input_writer(self, names):
        """For inputs ``names``: (positions of the Real ones, their value references as a C array, how many, a C
        array for their values, positions of the others): one fmi2SetReal for every Real input."""
        from fmpy.fmi2 import fmi2Real, fmi2ValueReference

        reals = [k for k, name in enumerate(names) if self.variables[name].type == "Real"]
        n = len(reals)
        vr = (fmi2ValueReference * n)(*[self.variables[names[k]].valueReference for k in reals])
        return reals, vr, n, (fmi2Real * n)(), [k for k in range(len(names)) if k not in reals]

    def _refresh(self):
        """Read every output with one FMI call per type: fmi2GetReal and its kin on arrays made once per instance
        (fmpy's getReal builds both arrays at every call); strings through fmpy's getString."""
        if self._readers is None:
            self._readers = self._make_readers()
        for function, names, vr, n, values in self._readers:
            self._fmi2(function, vr, n, values)
            self._out.update(zip(names, values[:]))       # what fmpy's getReal/getInteger/getBoolean return
        strings = self._by_type["String"]
        if strings:
            self._out.update(zip((v.name for v in strings), self._call("getString", [v.valueReference
                                                                                     for v in strings])))
        self._stale = False

    def _make_readers(self):
        from fmpy.fmi2 import fmi2Boolean, fmi2Integer, fmi2Real, fmi2ValueReference

        readers = []
        for kind, function, ctype in (("Real", "fmi2GetReal", fmi2Real), ("Integer", "fmi2GetInteger", fmi2Integer),
                                      ("Boolean", "fmi2GetBoolean", fmi2Boolean)):
            variables = self._by_type[kind]
            if variables:
                n = len(variables)
                readers.append((function, [v.name for v in variables],
                                (fmi2ValueReference * n)(*[v.valueReference for v in variables]), n,
                                (ctype * n)()))
        return readers

    def get_output(self, name):
        if self._stale:
            self._refresh()
        return self._out[name]

    def get_outputs(self, names):
        if self._stale:
            self._refresh()
        out = self._out
        return [out[n] for n in names]

    def do_step(self, t, h):
        self._fmi2("fmi2DoStep", t, h, 1)          # noSetFMUStatePriorToCurrentPoint = fmi2True, as fmpy's doStep
        self._refresh()

    # --- rollback --------------------------------------------------------------------------------------------------
    def get_state(self):
        if not self.can_rollback:
            return super().get_state()
        return self._call("getFMUstate"), dict(self._out)

    def set_state(self, state):
        if not self.can_rollback:
            return super().set_state(state)
        fmu_state, outputs = state
        self._call("setFMUstate", fmu_state)
        self._out = dict(outputs)
        self._stale = bool(self.feedthrough)

    def release_state(self, state):
        if self._fmu is not None and state is not None:
            self._call("freeFMUstate", state[0])
