"""The pythonfmu slave that exports :class:`plant_models.gripper.GripperPlant` as an FMI 2.0 co-simulation FMU.

A thin adapter: FMI variables are the plant's ports under the same names (``plant_models.signals``), parameters are
the named leaves of ``GripperParams`` and ``Numerics`` (and ``ChainParams`` for the pymunk fingers), ``do_step`` is
``GripperPlant.do_step`` and the FMU state is the plant's whole state (``GripperPlant.get_state`` / ``set_state``),
because pythonfmu's built-in state only covers variables that have setters.

The interface (variable names, units, descriptions, start values, finger model) is written at build time into
``resources/gripper_fmu.json`` (``cosim.fmu.build.interface_spec``), so the slave registers its variables and reports
what is wrong even where the plant's dependencies are missing: it then logs an error naming the missing module and
the install command, and fails at ``fmi2EnterInitializationMode``. Without numba the plant runs its plain-Python
kernel (correct, much slower): a warning says so. A parameter out of range is logged (status error) and fails
``fmi2ExitInitializationMode``.

In the FMU this file is the top-level module ``slave`` beside ``resources/plant_models/``; it imports nothing of
``cosim`` (the FMU carries only the plant).
"""

import atexit
import ctypes
import json
import os
import re
import sys

import pythonfmu
from pythonfmu import (Boolean, DefaultExperiment, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer,
                       Real, String)
from pythonfmu.enums import Fmi2Status

OPTIONS_FILE = "gripper_fmu.json"

_PYTHONFMU = re.match(r"(\d+)\.(\d+)\.(\d+)", pythonfmu.__version__)   # also 0.7.1rc1; int() of "1rc1" would fail
PYTHONFMU_RELEASES_MODULE_DICT = bool(_PYTHONFMU) and (0, 6, 4) <= tuple(map(int, _PYTHONFMU.groups())) < (0, 8)
"""pythonfmu 0.6.4 to 0.7.x (still so in its source in July 2025) release, at every fmi2Instantiate, a reference to
this module's ``__dict__`` that they only borrowed: ``findClass`` in ``PySlaveInstance.cpp`` calls
``Py_DECREF(PyModule_GetDict(module))``. Each instance would leave the dict one reference short, and with enough of
them the importer would free it while it is still in use (counted in tests/test_fmu.py, not seen to crash). Each
instance takes that reference back (:func:`_take_back_module_dict`)."""


def _take_back_module_dict():
    """The reference to this module's globals that pythonfmu's fmi2Instantiate released (see
    PYTHONFMU_RELEASES_MODULE_DICT). Taken also when the class is instantiated from Python (pythonfmu's builder): a
    module's dict lives as long as the process anyway."""
    if PYTHONFMU_RELEASES_MODULE_DICT:
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(globals()))


def _import_plant(finger):
    """plant_models.gripper, after importing everything the finger model needs (so a missing one shows here)."""
    from plant_models import gripper

    if finger == "pymunk":
        import pymunk  # noqa: F401  (imported lazily by the plant; a missing pymunk must be reported now)

        from plant_models import gripper_pymunk  # noqa: F401
    return gripper


_RELEASES_AT_EXIT = {}
"""The address of pythonfmu's ``finalizePythonInterpreter`` in each binary that instantiated this slave, by path."""


def _release_pythonfmu_state_at_exit(resources):
    """Have pythonfmu's state released before the process exits, as the library's own destructor means to.

    pythonfmu 0.7's Linux binary keeps its ``PyState`` in a static ``std::shared_ptr`` that two exit handlers destroy:
    the C++ static destructor first, then ``onLibraryUnload`` (``__attribute__((destructor))``), which assigns
    ``nullptr`` to the already destroyed pointer and so decrements a count in freed memory. The first copy of the
    binary in a process holds ``STB_GNU_UNIQUE`` symbols, so glibc does not unload it on the importer's ``dlclose``,
    and the process does this at exit: valgrind reports the invalid access every time, and now and then it corrupts
    glibc's free lists ("corrupted double-linked list", exit status -6). An ``atexit`` handler calls the binary's
    exported ``finalizePythonInterpreter`` while the state is alive; both exit handlers then find a null pointer.

    Only where the host is a Python program (``sys.orig_argv``: started from a command line, so pythonfmu did not
    initialise Python itself and its worker thread has already ended) and on Linux. The binary is the importer's copy
    beside ``resources``; its function's address is taken now, while the file is certain to exist, without holding
    the library (a later copy is unloaded on ``dlclose``: then its own destructors ran in the right order)."""
    if not (sys.platform.startswith("linux") and sys.orig_argv):
        return
    path = os.path.join(os.path.dirname(os.path.abspath(resources)), "binaries", "linux64",
                        GripperPlant.__name__ + ".so")
    if path in _RELEASES_AT_EXIT:
        return
    try:
        binary = ctypes.CDLL(path, mode=os.RTLD_NOLOAD | os.RTLD_LAZY)
    except OSError:                     # not loaded from there: nothing to release
        return
    try:
        address = ctypes.cast(binary.finalizePythonInterpreter, ctypes.c_void_p).value
    except AttributeError:              # not pythonfmu's binary
        address = None
    import _ctypes
    _ctypes.dlclose(binary._handle)     # the reference CDLL took: the importer alone decides when it is unloaded
    if address is None:
        return
    if not _RELEASES_AT_EXIT:
        atexit.register(_release_pythonfmu_states)
    _RELEASES_AT_EXIT[path] = address


def _release_pythonfmu_states():
    for address in _RELEASES_AT_EXIT.values():
        if _still_loaded(address):
            ctypes.CFUNCTYPE(None)(address)()


def _still_loaded(address):
    """Whether ``address`` is in an executable mapping of a GripperPlant binary now (/proc/self/maps; False where
    that cannot be read: then nothing is called)."""
    try:
        with open("/proc/self/maps") as f:
            maps = f.read().splitlines()
    except OSError:
        return False
    for line in maps:
        fields = line.split(maxsplit=5)
        low, high = (int(a, 16) for a in fields[0].split("-"))
        if low <= address < high:
            return "x" in fields[1] and len(fields) == 6 and GripperPlant.__name__ + ".so" in fields[5]
    return False


class GripperPlant(Fmi2Slave):
    """The gripper plant (two pneumatic chambers, four valves, bistable finger pair); SI units, gauge pressures."""

    author = "hcm-gripper-bench"
    description = ("Bistable pneumatic hair-clip gripper: closing and release chambers with ISO 6358 valves "
                   "driving a buckled-ribbon finger pair (plant_models.gripper.GripperPlant)")
    # what an importer runs by default: 0.5 s (a fill and a snap) at the scenes' 0.5 ms communication step
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=0.5, step_size=5e-4)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        _take_back_module_dict()
        if self.resources is not None:
            _release_pythonfmu_state_at_exit(self.resources)
        with open(os.path.join(self.resources, OPTIONS_FILE)) as f:
            self.spec = json.load(f)
        self.plant = None
        self.start_time = 0.0
        self.pending = {}
        self._output_plans = {}          # (kind, value references) -> output names, or None (see _read_outputs)
        self._failure = None
        for name, (_path, kind, _unit, _description, value, _limits) in self.spec["parameters"].items():
            setattr(self, name, value)
            variable = {"Real": Real, "Integer": Integer, "String": String, "Boolean": Boolean}[kind]
            self.register_variable(variable(name, causality=Fmi2Causality.parameter,
                                            variability=Fmi2Variability.fixed, initial=Fmi2Initial.exact))
        for name, (_unit, _description, *start) in self.spec["inputs"].items():
            self.pending[name] = start[0] if start else 0.0
            self.register_variable(Real(name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                                        getter=lambda n=name: self._input_value(n),
                                        setter=lambda v, n=name: self._set_input(n, v)))
        for name, (kind, _unit, _description, initial) in self.spec["outputs"].items():
            getter = (lambda n=name, i=initial: self.plant.output(n) if self.plant is not None else i)
            if kind == "Boolean":
                self.register_variable(Boolean(name, causality=Fmi2Causality.output,
                                               variability=Fmi2Variability.discrete, initial=Fmi2Initial.exact,
                                               getter=getter))
            else:
                self.register_variable(Real(name, causality=Fmi2Causality.output,
                                            variability=Fmi2Variability.continuous, initial=Fmi2Initial.exact,
                                            getter=getter))
        self._held_log = []
        try:
            self.gripper = _import_plant(self.spec["finger"])
        except ImportError as exc:
            self._fail(f"GripperPlant FMU: the plant model cannot be imported in this Python ({sys.executable}, "
                       f"{sys.version.split()[0]}): {exc}. Install the FMU's dependencies into it: "
                       f"pip install {' '.join(repr(r) for r in self.spec['requirements'])}")
            return
        from plant_models import jit
        if jit.KERNEL != "compiled":
            self._log(f"GripperPlant FMU: numba is not available ({jit.WHY_PYTHON}): the plant runs its plain-Python "
                      f"kernel, correct but one to two orders slower; pip install "
                      f"{' '.join(repr(r) for r in self.spec['requirements'] if r.startswith('numba'))}",
                      Fmi2Status.warning)

    def _log(self, message, status):
        """Log ``message``; from the constructor, at the instance's first fmi2SetupExperiment or
        fmi2EnterInitializationMode instead (:meth:`_release_held_log`).

        Why: pythonfmu 0.7's fmi2FreeInstance deletes the instance's logger before the instance, whose destructor
        then sends the messages still queued through the deleted logger (a use after free that valgrind reports).
        pythonfmu sends the queue after every FMI call but fmi2Instantiate, so only the constructor's messages can
        still be queued then. The importer gets them at the same call as it would without the hold: the first one
        after fmi2Instantiate (setting a parameter before fmi2SetupExperiment aside)."""
        if self._held_log is not None:
            self._held_log.append((message, status))
        else:
            self.log(message, status)

    def _release_held_log(self):
        if self._held_log:
            for message, status in self._held_log:
                self.log(message, status)
        self._held_log = None

    def _fail(self, message):
        self._failure = message
        self._log(message, Fmi2Status.error)

    def _input_value(self, name):
        return self.pending[name]

    def _set_input(self, name, value):
        value = float(value)
        if not 0.0 <= value <= 1.0:
            self.log(f"input {name} = {value!r} is not allowed: must be in [0, 1]", Fmi2Status.error)
            raise ValueError(f"input {name} = {value!r} outside [0, 1]")
        self.pending[name] = value
        if self.plant is not None:
            self.plant.set_input(name, value)

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._release_held_log()
        self.start_time = float(start_time)

    def enter_initialization_mode(self):
        self._release_held_log()
        if self._failure:
            raise RuntimeError(self._failure)

    def exit_initialization_mode(self):
        if self._failure:
            raise RuntimeError(self._failure)
        values = {name: getattr(self, name) for name in self.spec["parameters"]}
        for name, value in values.items():
            problem = self._check(name, value)
            if problem:
                self._fail(problem)
                raise ValueError(problem)
        try:
            self.plant = self.make_plant(values)
        except Exception as exc:   # whatever the plant refuses, the importer must read why
            self._fail(f"GripperPlant FMU: the plant cannot be built from these parameters: {exc}")
            raise
        for name, value in self.pending.items():
            self.plant.set_input(name, value)

    def _check(self, name, value):
        """A one-line complaint about parameter ``name`` = ``value``, or None if it is allowed."""
        _path, kind, unit, _description, _default, limits = self.spec["parameters"][name]
        if kind == "String":
            if value not in limits:
                return f"parameter {name} = {value!r} is not allowed: one of {', '.join(limits)}"
            return None
        lo, hi, lo_open = limits
        if not ((lo < value if lo_open else lo <= value) and value <= hi):
            return (f"parameter {name} = {value!r} {unit} is not allowed: must be in "
                    f"{'(' if lo_open else '['}{lo!r}, {hi!r}] {unit}")
        return None

    def make_plant(self, values):
        """A GripperPlant from the FMU parameter values (SI; supply pressure gauge)."""
        from plant_models.signals import apply_parameters

        g, table = self.gripper, self.spec["parameters"]
        if self.spec["finger"] == "pymunk":
            from plant_models.gripper_pymunk import PymunkGripperPlant
            from plant_models.pymunk_finger import ChainParams

            params, numerics, chain = apply_parameters(values, table, g.GripperParams(), g.Numerics(), ChainParams())
            return PymunkGripperPlant(params, numerics, chain, t0=self.start_time)
        params, numerics, _ = apply_parameters(values, table, g.GripperParams(), g.Numerics())
        return g.GripperPlant(params, numerics, t0=self.start_time)

    def do_step(self, current_time, step_size):
        try:
            self.plant.do_step(current_time, step_size)
        except (ArithmeticError, ValueError) as exc:   # PlantNumericalError is an ArithmeticError
            self.log(f"GripperPlant step from t = {current_time!r} s by {step_size!r} s failed: {exc}",
                     Fmi2Status.error)
            return False
        return True

    def get_real(self, vrs):
        values = self._read_outputs(vrs, Real, float)
        return super().get_real(vrs) if values is None else values

    def get_boolean(self, vrs):
        values = self._read_outputs(vrs, Boolean, bool)
        return super().get_boolean(vrs) if values is None else values

    def _read_outputs(self, vrs, kind, convert):
        """The values of ``vrs`` when all are plant outputs of ``kind``: in one pass over the plant's outputs
        (pythonfmu calls one getter per variable, a tenth of a co-simulation step's time); else None, and pythonfmu
        answers (inputs, parameters, a wrong type)."""
        if self.plant is None:
            return None
        key = (kind, tuple(vrs))
        names = self._output_plans.get(key, False)
        if names is False:
            variables = [self.vars.get(vr) for vr in vrs]
            fits = all(isinstance(v, kind) and v.causality == Fmi2Causality.output for v in variables)
            names = self._output_plans[key] = [v.name for v in variables] if fits else None
        return None if names is None else [convert(v) for v in self.plant.get_outputs(names)]

    def _get_fmu_state(self):
        return self.plant.get_state(), dict(self.pending)

    def _set_fmu_state(self, state):
        plant_state, pending = state
        self.plant.set_state(plant_state)
        self.pending = dict(pending)
