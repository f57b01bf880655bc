"""GripperPlant.fmu: built with pythonfmu from plant_models, valid, in SI with units, rollback-able, readable errors,
and the same numbers as the in-process plant, here and in a fresh Python environment."""

import json
import logging
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description

from cosim.blocks import FmuBlock, PythonBlock
from cosim.errors import ConfigError, InterfaceError
from cosim.fmu import build_fmu, validate
from cosim.master import Diagram, Master, MasterSettings
from plant_models.gripper import GripperParams, GripperPlant, Numerics

H = 1e-3          # communication step of the snap scenario, s
T_OPEN = 0.1      # the inlet valve opens, s (scenes/pneumatic_snap.toml)
T_STOP = 0.16     # the finger is closed by about 0.15 s at 150 kPa


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    return build_fmu(tmp_path_factory.mktemp("fmu"), finger="rom")


class ValveSchedule:
    """The snap scenario's commands: the inlet valve opens at T_OPEN; a sampled block, so the command computed at
    t_n holds over [t_n, t_n+1), as in the direct loop below."""

    INPUTS = ()
    OUTPUTS = ("inlet", "closed")

    def __init__(self):
        self.t = 0.0

    def set_input(self, name, value):
        raise KeyError(name)

    def output(self, name):
        return (1.0 if self.t >= T_OPEN - 1e-12 else 0.0) if name == "inlet" else 0.0

    def do_step(self, t, h):
        self.t = t


def snap_in_master(plant_block):
    d = Diagram()
    d.add(PythonBlock("cmd", ValveSchedule(), sample_time=H))
    d.add(plant_block)
    d.connect("cmd.inlet", "plant.inlet_valve_cmd")
    for port in ("exhaust_valve_cmd", "release_inlet_valve_cmd", "release_exhaust_valve_cmd"):
        d.connect("cmd.closed", f"plant.{port}")
    if "supply_on" not in plant_block.input_defaults:      # a bare FmuBlock: every input must be driven
        d.fix("plant.supply_on", 1.0)
    record = ("plant.chamber_pressure", "plant.finger_gap", "plant.finger_closed")
    return Master(d, MasterSettings(step=H, stop_time=T_STOP, record=record)).run()


def snap_direct():
    """The plant stepped by hand at the same communication step: the reference for every FMU run."""
    plant = GripperPlant(GripperParams(), Numerics())
    pressure, gap = [plant.output("chamber_pressure")], [plant.output("finger_gap")]
    for n in range(round(T_STOP / H)):
        t = n * H
        plant.set_input("inlet_valve_cmd", 1.0 if t >= T_OPEN - 1e-12 else 0.0)
        plant.do_step(t, H)
        pressure.append(plant.output("chamber_pressure"))
        gap.append(plant.output("finger_gap"))
    return np.array(pressure), np.array(gap)


@pytest.fixture(scope="module")
def direct():
    return snap_direct()


def test_fmu_passes_fmpy_validate(fmu):
    assert validate(fmu) == []


def test_variables_are_si_with_units_and_descriptions(fmu):
    md = read_model_description(str(fmu))
    v = {x.name: x for x in md.modelVariables}
    required = {  # name: (causality, type, unit), from the issue
        "inlet_valve_cmd": ("input", "Real", "1"), "exhaust_valve_cmd": ("input", "Real", "1"),
        "supply_pressure": ("parameter", "Real", "Pa"), "chamber_dead_volume": ("parameter", "Real", "m3"),
        "inlet_sonic_conductance": ("parameter", "Real", "m3/(s.Pa)"),
        "inlet_critical_ratio": ("parameter", "Real", "1"), "payload_mass": ("parameter", "Real", "kg"),
        "chamber_pressure": ("output", "Real", "Pa"), "finger_gap": ("output", "Real", "m"),
        "finger_closed": ("output", "Boolean", None), "air_mass_used": ("output", "Real", "kg"),
        "valve_energy": ("output", "Real", "J"), "payload_held": ("output", "Boolean", None),
    }
    for name, (causality, kind, unit) in required.items():
        assert (v[name].causality, v[name].type, v[name].unit) == (causality, kind, unit), name
    for name in ("inlet_valve_cmd", "exhaust_valve_cmd"):
        assert (float(v[name].min), float(v[name].max)) == (0.0, 1.0)
    # every plant port is there; every variable is described; every unit is defined
    assert set(GripperPlant.INPUTS) <= {n for n, x in v.items() if x.causality == "input"}
    assert set(GripperPlant.OUTPUTS) == {n for n, x in v.items() if x.causality == "output"}
    defined = {u.name for u in md.unitDefinitions}
    for x in md.modelVariables:
        assert x.description, x.name
        if x.type == "Real":
            assert x.unit in defined, x.name
        if x.causality == "output":
            assert x.initial == "exact", x.name
    for name, (unit, _) in GripperPlant.OUTPUTS.items():
        assert v[name].unit == (unit if v[name].type == "Real" else None), name
    # start values are the plant's defaults; supply gauge in the FMU, absolute in the plant
    p = GripperParams()
    assert float(v["supply_pressure"].start) == pytest.approx(p.env.supply_pressure - p.env.atmosphere_pressure)
    assert float(v["chamber_dead_volume"].start) == p.close_chamber.dead_volume
    assert float(v["inlet_sonic_conductance"].start) == p.inlet.sonic_conductance
    assert md.coSimulation.canGetAndSetFMUstate
    assert all(u.dependencies == [] for u in md.outputs)     # no direct feedthrough: outputs change in doStep


def test_fmu_ships_the_plant_models_source_it_was_built_from(fmu):
    import plant_models.gripper as gripper

    with zipfile.ZipFile(fmu) as z:
        shipped = z.read("resources/plant_models/gripper.py").decode()
    with open(gripper.__file__) as f:
        assert shipped == f.read()


def test_fmu_in_master_matches_the_in_process_plant(fmu, direct):
    # Same code, same communication step, same inputs: the FMU adds only the FMI calls, so the results agree to
    # round-off; 1e-9 relative (of the 150 kPa supply and the open gap) is the bound.
    pressure, gap = direct
    r = snap_in_master(FmuBlock("plant", fmu))
    np.testing.assert_allclose(r["plant.chamber_pressure"], pressure, rtol=1e-9, atol=1e-9 * 150e3)
    np.testing.assert_allclose(r["plant.finger_gap"], gap, rtol=1e-9, atol=1e-9 * gap[0])
    # and the scenario is a real snap: pressure up from 0 to the supply, the gap closed by the end
    assert pressure[0] == 0.0 and pressure[-1] > 0.95 * 150e3
    assert not r["plant.finger_closed"][0] and r["plant.finger_closed"][-1]
    # the in-process block under the same master gives the same as well
    r_py = snap_in_master(PythonBlock("plant", GripperPlant()))
    np.testing.assert_allclose(r_py["plant.chamber_pressure"], pressure, rtol=1e-9, atol=1e-9 * 150e3)


def test_fmu_state_restores_the_whole_plant(fmu):
    # Mid-fill at 0.104 s the inlet command is in the valve's dead-time line, the finger is moving and the coil
    # energy grows: a state restored from there and stepped again must reproduce every output bit for bit, which
    # pythonfmu's own state (registered variables only) would not.
    block = FmuBlock("plant", fmu)
    block.initialize(0.0)
    try:
        names = list(block.outputs)
        block.set_inputs(["inlet_valve_cmd", "exhaust_valve_cmd", "release_inlet_valve_cmd",
                          "release_exhaust_valve_cmd"], [0.0, 0.0, 0.0, 0.0])
        t = 0.0
        for _ in range(100):
            block.do_step(t, H)
            t += H
        block.set_input("inlet_valve_cmd", 1.0)
        for _ in range(4):
            block.do_step(t, H)
            t += H
        state = block.get_state()
        runs = []
        for _ in range(2):
            block.set_state(state)
            for k in range(10):
                block.do_step(t + k * H, H)
            runs.append(block.get_outputs(names))
        block.release_state(state)
    finally:
        block.terminate()
    assert runs[0] == runs[1]
    assert runs[0][names.index("chamber_pressure")] > 10e3      # it was filling: the runs are not trivially equal


def test_instances_of_one_fmu_share_its_kept_folder_and_leave_it_for_the_next(fmu):
    # cosim.fmu_unzip: the second instance finds the folder the first unzipped; the FMU's resources/ (which
    # pythonfmu's binary puts on sys.path) stay there while an instance lives, and the folder stays for the next one
    first, second = FmuBlock("plant", fmu), FmuBlock("plant", fmu, instance_name="second")
    first.initialize(0.0)
    try:
        second.initialize(0.0)
        folder = first._unzipdir
        assert second._unzipdir == folder and not first._unzipped.temporary
        resources = os.path.join(folder, "resources")
        for block in (first, second):
            block.do_step(0.0, H)
        assert first.get_outputs(list(first.outputs)) == second.get_outputs(list(second.outputs))
        first.terminate()
        assert resources in sys.path
        second.do_step(H, H)                            # the instance left goes on (the chamber at rest, Pa)
        assert abs(second.get_outputs(["chamber_pressure"])[0]) < 1e-6
    finally:
        first.terminate()
        second.terminate()
    assert resources not in sys.path and os.path.isfile(os.path.join(resources, "slave.py"))
    third = FmuBlock("plant", fmu)
    third.initialize(0.0)
    try:
        assert third._unzipdir == folder
    finally:
        third.terminate()


def test_an_unpowered_hold_costs_exactly_nothing_through_the_fmu(fmu):
    # The valves seat through the FMU's own interface too: fill, vent, close; once the exhaust has seated (its dead
    # time and closing time after the switch-off) every opening and the coil power read exactly 0 and the air and
    # energy counters do not move by a bit, for as long as the hold lasts.
    closing = GripperParams().exhaust.dead_time + GripperParams().exhaust.closing_time
    schedule = {0.02: {"inlet_valve_cmd": 1.0}, 0.06: {"inlet_valve_cmd": 0.0, "exhaust_valve_cmd": 1.0},
                0.08: {"exhaust_valve_cmd": 0.0}}
    block = FmuBlock("plant", fmu)
    block.initialize(0.0)
    watched = ["inlet_valve_opening", "exhaust_valve_opening", "valve_power", "air_mass_used", "valve_energy"]
    held = []
    try:
        block.set_inputs(["inlet_valve_cmd", "exhaust_valve_cmd", "release_inlet_valve_cmd",
                          "release_exhaust_valve_cmd", "supply_on"], [0.0, 0.0, 0.0, 0.0, 1.0])
        for k in range(200):
            t = k * H
            for name, value in schedule.get(round(t, 9), {}).items():
                block.set_input(name, value)
            block.do_step(t, H)
            if t + H >= 0.08 + closing:
                held.append(block.get_outputs(watched))
    finally:
        block.terminate()
    assert len(held) > 100
    for row in held:
        assert row[:3] == [0.0, 0.0, 0.0]
        assert row[3:] == held[0][3:]
    assert held[0][3] > 0.0 and held[0][4] > 0.0          # the fill did draw air and spend energy


def test_bad_parameter_reaches_the_importer_as_a_logged_error(fmu, caplog):
    d = Diagram()
    d.add(FmuBlock("plant", fmu, parameters={"supply_pressure": -2e5}))
    for port in d.blocks["plant"].inputs:
        d.fix(f"plant.{port}", 0.0)
    with caplog.at_level(logging.INFO, logger="cosim.fmu.plant"):
        with pytest.raises(InterfaceError, match=r"\[error/logStatusError\] parameter supply_pressure = -200000.0 Pa "
                                                 r"is not allowed: must be in \[0.0, 2000000.0\] Pa"):
            Master(d, MasterSettings(step=H, stop_time=0.01)).run()
    assert any(r.levelno == logging.ERROR and "supply_pressure = -200000.0 Pa" in r.getMessage()
               for r in caplog.records if r.name == "cosim.fmu.plant")


def test_unknown_finger_and_parameter_are_refused(fmu, tmp_path):
    from cosim.fmu import FmuBuildError

    with pytest.raises(FmuBuildError, match=r"finger = 'beam' is not allowed: one of rom, pymunk"):
        build_fmu(tmp_path, finger="beam")
    with pytest.raises(ConfigError,
                       match=r"'suply_pressure' = 100000.0 is not a variable .*did you mean 'supply_pressure'"):
        FmuBlock("plant", fmu, parameters={"suply_pressure": 1e5})


# --- a fresh Python environment ---------------------------------------------------------------------------------
FRESH_SCRIPT = textwrap.dedent("""
    import json, shutil, sys, tempfile
    from ctypes import byref
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import calloc, free
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
    from fmpy.logging import addLoggerProxy

    fmu, T_OPEN, H, N = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
    md = read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    log = []
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda env, inst, status, cat, msg: log.append(
        [status, (cat or b"").decode(), msg.decode()]))
    cb.allocateMemory, cb.freeMemory = fmi2CallbackAllocateMemoryTYPE(calloc), fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(byref(cb))
    unzipdir = tempfile.mkdtemp()
    extract(fmu, unzipdir)
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier)
    out = {"log": log, "pressure": [], "gap": [], "error": None}
    try:
        s.instantiate(callbacks=cb, loggingOn=True)
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        p, g = vr["chamber_pressure"], vr["finger_gap"]
        out["pressure"].append(s.getReal([p])[0]); out["gap"].append(s.getReal([g])[0])
        for n in range(N):
            t = n * H
            s.setReal([vr["inlet_valve_cmd"]], [1.0 if t >= T_OPEN - 1e-12 else 0.0])
            s.doStep(t, H)
            out["pressure"].append(s.getReal([p])[0]); out["gap"].append(s.getReal([g])[0])
        s.terminate()
    except Exception as exc:
        out["error"] = str(exc)
        fatal = getattr(exc, "status", None) == 4
    else:
        fatal = False
    finally:
        # an importer frees what it instantiated (fmi2FreeInstance), but after fmi2Fatal it calls nothing more (FMI
        # 2.0, docs/fmu.md)
        if not fatal:
            s.freeInstance()
    print(json.dumps(out))
""")


def _fresh(python, fmu, script):
    # -X faulthandler: should the process abort, its stderr says where in Python it was
    done = subprocess.run([str(python), "-X", "faulthandler", str(script), str(fmu), str(T_OPEN), str(H),
                           str(round(T_STOP / H))], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def _pip(python, *packages):
    # pip of this environment installs into the fresh one (`pip --python`), which saves ensurepip's time; it does not
    # byte-compile every installed file (numpy's and numba's: 4-7 s of this test): the FMU's first import compiles
    # what it imports, as in any site-packages without .pyc files, and nothing the test checks depends on them
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-compile", *packages],
                   check=True, capture_output=True, timeout=600)


@pytest.mark.venv
def test_fmu_runs_in_a_fresh_environment_after_the_documented_install(fmu, direct, tmp_path):
    # A venv of the base interpreter with nothing of this project in it. The importer (fmpy) is installed with the
    # packages it needs to load an FMU (attrs, lxml, numpy; not its code-generation extras). numba is missing at
    # first: the FMU says so through the FMI logger (a warning) and runs the plant's plain-Python kernel, which must
    # give the in-process (compiled) run's numbers. Then the install step of docs/fmu.md, after which the FMU runs
    # compiled, with the same numbers. A pymunk FMU in the same Python names the missing pymunk and its install line.
    from cosim.fmu import REQUIREMENTS

    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(tmp_path / "env")], check=True)
    python = tmp_path / "env" / "bin" / "python"
    _pip(python, "--no-deps", "fmpy==0.3.32", "attrs", "lxml", "numpy>=1.26,<3")
    script = tmp_path / "run_fmu.py"
    script.write_text(FRESH_SCRIPT)
    pressure, gap = direct
    first = _fresh(python, fmu, script)
    assert first["error"] is None, first
    warnings = [m for status, cat, m in first["log"] if status == 1]
    assert any("numba is not available" in m and "plain-Python kernel" in m for m in warnings), first["log"]
    np.testing.assert_allclose(first["pressure"], pressure, rtol=1e-9, atol=1e-9 * 150e3)
    np.testing.assert_allclose(first["gap"], gap, rtol=1e-9, atol=1e-9 * gap[0])

    _pip(python, *REQUIREMENTS)                          # docs/fmu.md: pip install "numpy>=1.26,<3" "numba>=0.60,<0.70"
    second = _fresh(python, fmu, script)
    assert second["error"] is None, second
    assert not [m for status, _, m in second["log"] if status == 1 and "numba" in m]
    np.testing.assert_allclose(second["pressure"], pressure, rtol=1e-9, atol=1e-9 * 150e3)
    np.testing.assert_allclose(second["gap"], gap, rtol=1e-9, atol=1e-9 * gap[0])

    pymunk_fmu = build_fmu(tmp_path / "fmu_p", finger="pymunk")   # (a folder named pymunk would be importable)
    third = _fresh(python, pymunk_fmu, script)
    assert "fmi2EnterInitializationMode failed" in third["error"]
    errors = [m for status, cat, m in third["log"] if status == 3 and cat == "logStatusError"]
    assert errors and "No module named 'pymunk'" in errors[0] and "'pymunk>=6.6,<8'" in errors[0], third["log"]


def _fmpy_slave(fmu, unzipdir, instance_name):
    """An instantiated fmpy FMU2Slave of ``fmu``, unzipped into ``unzipdir`` (the default callbacks)."""
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu))
    s = FMU2Slave(guid=md.guid, unzipDirectory=str(unzipdir), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=instance_name)
    s.instantiate()
    return s


def test_instantiation_leaves_the_slave_module_dict_all_its_references(fmu, tmp_path):
    # pythonfmu's fmi2Instantiate releases a reference to the slave module's __dict__ that it only borrowed; each
    # instance takes it back (cosim/fmu/slave.py). Otherwise the importer frees the dict while it is still in use, at
    # exit or in a garbage collection. Counted here through fmpy: the references to the dict that the garbage collector
    # sees, against the dict's reference count. Three more instances must not change the difference; without the
    # slave's fix the count falls three short. (Should pythonfmu fix it, the count is three over, and the slave's
    # PYTHONFMU_RELEASES_MODULE_DICT must go.)
    import gc

    from fmpy import extract

    unzipdir = extract(str(fmu), str(tmp_path / "unzipped"))

    def instantiate(n):
        for k in range(n):
            _fmpy_slave(fmu, unzipdir, f"references{k}").freeInstance()

    def unseen_references():
        held = [sys.modules["slave"].__dict__]     # in a list, a reference the collector sees
        gc.collect()
        seen = sum(gc.get_referents(r).count(held[0]) for r in gc.get_referrers(held[0]))
        return sys.getrefcount(held[0]) - 1 - seen  # - 1: getrefcount's own argument

    instantiate(1)                                  # imports the module `slave` from the FMU's resources
    before = unseen_references()
    instantiate(3)
    assert unseen_references() == before


def test_the_exit_release_calls_only_a_binary_that_is_still_mapped(fmu, tmp_path):
    # The slave's exit handler calls pythonfmu's finalizePythonInterpreter only at an address that is still in an
    # executable mapping of a GripperPlant binary: a later copy of the binary is unloaded on dlclose (calling it then
    # crashed `hcm verify` at exit with SIGSEGV).
    import ctypes

    from fmpy import extract

    s = _fmpy_slave(fmu, extract(str(fmu), str(tmp_path / "unzipped")), "mapped")
    slave = sys.modules["slave"]
    address = slave._RELEASES_AT_EXIT[os.path.join(str(tmp_path / "unzipped"), "binaries", "linux64",
                                                   "GripperPlant.so")]
    assert slave._still_loaded(address)
    s.freeInstance()
    libc_function = ctypes.cast(ctypes.CDLL(None).printf, ctypes.c_void_p).value
    assert not slave._still_loaded(libc_function)     # mapped, but not the FMU's binary
    assert not slave._still_loaded(16)                # not mapped at all


VALGRIND_SCRIPT = textwrap.dedent("""
    import json, os, sys, tempfile
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    fmu = sys.argv[1]
    md = read_model_description(fmu)
    unzipdir = extract(fmu, tempfile.mkdtemp())
    sys.path.insert(0, str(unzipdir) + "/resources")  # where pythonfmu's binary imports the slave from
    import pythonfmu, plant_models.gripper    # what its slave imports: pythonfmu, and the FMU's own plant
    children = {}
    for variant in sys.argv[2:]:
        pid = os.fork()                         # the start-up so far (Python's, fmpy's, numpy's, the plant's) is
        if pid == 0:                            # shared; an importing process of its own from here to its exit
            assert plant_models.gripper.__file__.startswith(str(unzipdir))
            if variant == "without the slave's fixes":
                import slave                    # the module pythonfmu then imports: constructor messages are
                slave.GripperPlant._log = slave.GripperPlant.log   # queued at once, and nothing is released at exit
                slave._release_pythonfmu_state_at_exit = lambda resources: None
            s = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier)
            s.instantiate()                     # the constructor logs (HCM_KERNEL=python: the plain-Python kernel)
            s.freeInstance()
            sys.exit(0)                         # the interpreter's own exit: where the second error was
        children[variant] = pid
    print(json.dumps({v: [pid, os.waitpid(pid, 0)[1]] for v, pid in children.items()}), flush=True)
    # the children's exits are the ones checked; this process's own (2-3 s of CPU under valgrind) is skipped
    os._exit(0)
""")


def _errors_in_binary(log):
    """The valgrind errors of ``log`` (one per block of lines) with a frame in the FMU's binary."""
    blocks, block = [], []
    for line in log.splitlines():
        text = line.split("== ", 1)[-1] if line.startswith("==") else line
        if text.strip():
            block.append(text)
        elif block:
            blocks.append("\n".join(block))
            block = []
    return [b for b in blocks + ["\n".join(block)] if "GripperPlant.so" in b and not b.startswith("HEAP SUMMARY")]


@pytest.mark.valgrind
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_importing_process_makes_no_invalid_access_in_pythonfmus_binary(fmu, tmp_path):
    # pythonfmu 0.7's binary, at fmi2FreeInstance, sends still queued messages through the logger it has just deleted,
    # and at exit decrements a count in its own freed PyState (cosim/fmu/slave.py says how). The second aborted the
    # fresh-environment test in CI with "corrupted double-linked list"; valgrind reports both every time. The slave
    # holds the constructor's messages and releases the state at exit: valgrind then finds no error in the binary. The
    # same script with the slave's two fixes undone shows both (the check finds what it looks for). One process under
    # valgrind starts and imports once (fmpy, and the FMU's own plant from its resources/), then forks a child per
    # variant (its own instance, its own exit), and skips its own exit: about 6 s of CPU less than two processes
    # each starting under valgrind, and about 2.5 s less than importing the plant in each child and exiting the
    # parent (seven alternating pairs of the script: 12.1-15.2 against 9.4-13.2 s).
    script = tmp_path / "instantiate_and_free.py"
    script.write_text(VALGRIND_SCRIPT)
    env = {**os.environ, "HCM_KERNEL": "python"}
    variants = ("as built", "without the slave's fixes")
    quick = ["--undef-value-errors=no", "--leak-check=no", "--num-callers=16", "--read-inline-info=no"]  # 20 % less
    run = subprocess.run(["valgrind", *quick, "--error-limit=no", f"--log-file={tmp_path / 'valgrind%p.log'}",
                          sys.executable, str(script), str(fmu), *variants], env=env, capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    children = json.loads(run.stdout.splitlines()[-1])
    assert {v: status for v, (_pid, status) in children.items()} == {v: 0 for v in variants}, run.stderr[-2000:]
    logs = [(tmp_path / f"valgrind{children[v][0]}.log").read_text() for v in variants]    # valgrind: one per pid
    fixed, unfixed = (_errors_in_binary(log) for log in logs)
    assert fixed == []
    assert any("finalizePythonInterpreter" in e and "free'd" in e for e in unfixed), unfixed
    assert any("clearLogBuffer" in e and "fmi2FreeInstance" in e and "free'd" in e for e in unfixed), unfixed


def test_fmu_block_from_scene_parameters(fmu, monkeypatch):
    # A plant built from GripperParams (as a scene builds it) becomes FMU parameters: the motor-version ribbon, a
    # 120 kPa supply, a larger dead volume, a slower inlet valve and a PWM exhaust all reach the FMU and give the run
    # of the in-process plant with those params. A field the FMU cannot express is refused, not silently dropped.
    from dataclasses import replace

    from cosim.plant_fmu import plant_fmu_block
    from plant_models import signals
    from plant_models.ribbon import RIBBON_MOTOR

    p = GripperParams()
    p = replace(p, env=replace(p.env, supply_pressure=p.env.atmosphere_pressure + 120e3),
                close_chamber=replace(p.close_chamber, dead_volume=7e-6),
                inlet=replace(p.inlet, time_constant=3e-3), exhaust=replace(p.exhaust, drive="pwm"),
                finger=replace(p.finger, ribbon=RIBBON_MOTOR))
    assert p.finger.ribbon != GripperParams().finger.ribbon
    r_fmu = snap_in_master(plant_fmu_block(fmu, params=p))
    r_py = snap_in_master(PythonBlock("plant", GripperPlant(p)))
    for name in ("plant.chamber_pressure", "plant.finger_gap"):
        scale = np.max(np.abs(r_py[name]))
        np.testing.assert_allclose(r_fmu[name], r_py[name], rtol=1e-9, atol=1e-9 * scale)
    assert r_fmu["plant.chamber_pressure"][-1] == pytest.approx(120e3, rel=0.02)   # the new supply, not 150 kPa
    assert not np.allclose(r_fmu["plant.finger_gap"], snap_direct()[1])           # the motor ribbon, not the default
    monkeypatch.delitem(signals.PARAMETERS, "unit_stiffness")
    stiff = replace(p, close_chamber=replace(p.close_chamber, unit_stiffness=5.0))
    with pytest.raises(ConfigError, match=r"plant = 'fmu': plant parameters in close_chamber cannot all be "
                                          r"expressed as FMU parameters"):
        plant_fmu_block(fmu, params=stiff)


def test_every_plant_parameter_is_an_fmu_parameter(fmu):
    from plant_models.signals import _leaves

    md = read_model_description(str(fmu))
    parameters = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
    leaves = list(_leaves(GripperParams())) + list(_leaves(Numerics()))
    assert len(parameters) == len(leaves)
    assert parameters["ribbon_t"].unit == "m" and float(parameters["ribbon_t"].start) == 0.381e-3
    assert parameters["inlet_drive"].type == "String" and parameters["inlet_drive"].start == "onoff"
    assert parameters["chamber_units"].type == "Integer"
    assert float(parameters["internal_step"].start) == Numerics().step


def test_hcm_fmu_build_command(tmp_path, capsys):
    import argparse

    from cosim.commands import fmu as command

    parser = argparse.ArgumentParser(prog="hcm")
    command.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["fmu", "build", "--out", str(tmp_path / "out")])
    assert args.func(args) == 0
    assert (tmp_path / "out" / "GripperPlant.fmu").is_file()
    assert "no problems" in capsys.readouterr().out
    with pytest.raises(SystemExit):                     # argparse: exit 2 with the allowed choices
        parser.parse_args(["fmu", "build", "--finger", "beam"])


def test_a_scene_with_the_fmu_plant_builds_it_once_into_the_cache(tmp_path, monkeypatch):
    # plant = "fmu" takes GripperPlant.fmu from the bench's cache (cosim.fmu.cached_fmu), named for the digest of
    # what it is built from: built on first use, then reused; a damaged file is built again; another digest (an
    # edited plant) builds a new one, and the builds of the KEEP_VERSIONS most recently used digests stay; a cache
    # that cannot be written builds into the run's own folder, and the run is the same.
    from dataclasses import replace
    from pathlib import Path

    import importlib

    import cosim.plant_fmu
    from cosim.run import run_scene
    from cosim.scene import load_scene

    fmu_build = importlib.import_module("cosim.fmu.build")    # the module (cosim.fmu.build is also its function)
    monkeypatch.setattr(fmu_build, "cache_folder", lambda: tmp_path / "cache" / "fmu")
    builds = []
    real_build = fmu_build.build_fmu

    def counted(out, finger="rom"):
        builds.append(finger)
        return real_build(out, finger)
    monkeypatch.setattr(fmu_build, "build_fmu", counted)
    monkeypatch.setattr(cosim.plant_fmu, "build_fmu", counted)
    first = fmu_build.cached_fmu("rom")
    assert first == tmp_path / "cache" / "fmu" / f"GripperPlant-rom-{fmu_build.fmu_digest('rom')}.fmu"
    assert fmu_build.cached_fmu("rom") == first and builds == ["rom"]          # reused
    assert read_model_description(str(first)).modelName == "GripperPlant" and not validate(first)
    assert sorted(p.name for p in first.parent.iterdir()) == [first.name]      # no build folder left behind

    first.write_bytes(first.read_bytes()[:1000])                                # a truncated file
    assert fmu_build.cached_fmu("rom") == first and builds == ["rom", "rom"]   # built again
    os.utime(first, (1e9 - 1, 1e9 - 1))                                         # used long ago

    from plant_models.jit import KEEP_VERSIONS

    (first.parent / "GripperPlant-rom-mine.fmu").write_bytes(b"a user's copy")     # not a build: never removed
    os.utime(first.parent / "GripperPlant-rom-mine.fmu", (1e9 - 2, 1e9 - 2))
    versions = [f"{k:016x}" for k in range(KEEP_VERSIONS)]
    for k, digest in enumerate(versions):                   # edits: each a new build, used one after the other
        monkeypatch.setattr(fmu_build, "fmu_digest", lambda finger="rom", d=digest: d)
        edited = fmu_build.cached_fmu("rom")
        assert edited.name == f"GripperPlant-rom-{digest}.fmu"
        os.utime(edited, (1e9 + k, 1e9 + k))
    kept = sorted(p.name for p in first.parent.glob("*.fmu"))
    assert kept == sorted([f"GripperPlant-rom-{d}.fmu" for d in versions] + ["GripperPlant-rom-mine.fmu"])
    assert len(builds) == 2 + KEEP_VERSIONS
    monkeypatch.setattr(fmu_build, "fmu_digest", lambda finger="rom": versions[0])
    assert fmu_build.cached_fmu("rom").name == f"GripperPlant-rom-{versions[0]}.fmu"   # kept: not built again
    assert len(builds) == 2 + KEEP_VERSIONS

    scene = replace(load_scene(Path(__file__).parents[1] / "scenes" / "pneumatic_snap.toml", {"duration_s": 0.45}),
                    plant="fmu", error_estimate=False)
    cached_run = run_scene(scene, progress=False)
    assert len(builds) == 2 + KEEP_VERSIONS                                     # the run took the cached FMU
    (tmp_path / "cache").rename(tmp_path / "moved")
    (tmp_path / "cache").write_text("a file where the cache folder would go")  # nothing can be written there
    assert fmu_build.cached_fmu("rom") is None
    fallback_run = run_scene(scene, progress=False)
    assert len(builds) == 3 + KEEP_VERSIONS                                     # built into the run's folder
    np.testing.assert_array_equal(fallback_run.columns["chamber_pressure"][1],
                                  cached_run.columns["chamber_pressure"][1])


def test_pymunk_finger_fmu_matches_the_in_process_pymunk_plant(tmp_path):
    # `--finger pymunk`: the same chambers and valves with the pymunk chain fingers (PymunkGripperPlant). Pymunk is
    # deterministic for the same inputs, so the FMU under the master reproduces the in-process plant to 1e-9; the FMU
    # says honestly that it cannot roll back (the pymunk space cannot be restored bit-exactly), and a chain changed in
    # the scene reaches it as parameters.
    from dataclasses import replace

    from cosim.plant_fmu import plant_fmu_block
    from plant_models.gripper_pymunk import Lift, PymunkGripperPlant
    from plant_models.pymunk_finger import ChainParams

    fmu_path = build_fmu(tmp_path, finger="pymunk")
    assert validate(fmu_path) == []
    md = read_model_description(str(fmu_path))
    assert not md.coSimulation.canGetAndSetFMUstate
    assert {"payload_slip", "payload_height", "chain_N"} <= {v.name for v in md.modelVariables}
    chain = replace(ChainParams(), imperfection=2e-3)
    p, numerics = GripperParams(), Numerics()
    settings = MasterSettings(step=H, stop_time=0.15, record=("plant.chamber_pressure", "plant.finger_gap"))

    def run(plant_block):
        d = Diagram()
        d.add(PythonBlock("cmd", ValveScheduleAt(0.02), sample_time=H))
        d.add(plant_block)
        d.connect("cmd.inlet", "plant.inlet_valve_cmd")
        for port in ("exhaust_valve_cmd", "release_inlet_valve_cmd", "release_exhaust_valve_cmd"):
            d.connect("cmd.closed", f"plant.{port}")
        return Master(d, settings).run()

    r_fmu = run(plant_fmu_block(fmu_path, params=p, numerics=numerics, chain=chain, lift=Lift()))
    r_py = run(PythonBlock("plant", PymunkGripperPlant(p, numerics, chain)))
    for name in ("plant.chamber_pressure", "plant.finger_gap"):
        scale = np.max(np.abs(r_py[name]))
        np.testing.assert_allclose(r_fmu[name], r_py[name], rtol=1e-9, atol=1e-9 * scale)
    assert r_py["plant.finger_gap"][-1] < 0.1 * r_py["plant.finger_gap"][0]      # it snapped closed
    with pytest.raises(ConfigError, match=r"plant = 'fmu': payload is not allowed with the FMU plant"):
        plant_fmu_block(fmu_path, params=p, payload=object())


class ValveScheduleAt(ValveSchedule):
    def __init__(self, t_open):
        super().__init__()
        self.t_open = t_open

    def output(self, name):
        return (1.0 if self.t >= self.t_open - 1e-12 else 0.0) if name == "inlet" else 0.0


@pytest.mark.parametrize("path", ["set_input", "set_inputs"])
def test_input_out_of_range_is_logged_and_refused(fmu, caplog, path):
    # set_input goes through fmpy's setReal; set_inputs (the master's path) makes one fmi2SetReal on the binary for
    # every Real input: the same refusal. pythonfmu answers the plant's ValueError with fmi2Fatal, so each path gets
    # an instance of its own (after fmi2Fatal nothing more may be called).
    block = FmuBlock("plant", fmu)
    block.initialize(0.0)
    try:
        with caplog.at_level(logging.INFO, logger="cosim.fmu.plant"):
            with pytest.raises(InterfaceError, match=r"fmi2SetReal failed \(fatal\).*input inlet_valve_cmd = 1.5 "
                                                     r"is not allowed: must be in \[0, 1\]"):
                if path == "set_input":
                    block.set_input("inlet_valve_cmd", 1.5)
                else:
                    block.set_inputs(["exhaust_valve_cmd", "inlet_valve_cmd"], [0.0, 1.5])
    finally:
        block.terminate()


def test_a_step_the_fmu_discards_is_a_numerical_error_naming_the_call(fmu):
    # fmi2DoStep at a time that is not the plant's own is answered fmi2Discard: the block raises NumericalError (a
    # smaller step could help), names the call and quotes the FMU's log; a step from the right time then goes on
    from cosim.errors import NumericalError

    block = FmuBlock("plant", fmu)
    block.initialize(0.0)
    try:
        with pytest.raises(NumericalError, match=r"FMU plant: fmi2DoStep failed \(discard\); the FMU logged: "):
            block.do_step(0.5, H)
        block.do_step(0.0, H)
        assert block.get_output("chamber_pressure") == pytest.approx(0.0, abs=1e-6)
    finally:
        block.terminate()


def test_pneumatic_snap_scene_as_fmu_matches_the_direct_run():
    # The issue's check on the scene itself: scenes/pneumatic_snap.toml run by `hcm run`'s code with plant = "direct"
    # and with plant = "fmu" (the FMU built on the fly into the run's work dir) agree to 1e-9 relative in pressure and
    # gap over the whole scene (fill, snap, vent, hold), and so do their summaries.
    from dataclasses import replace
    from pathlib import Path

    from cosim.run import run_scene
    from cosim.scene import load_scene

    scene = load_scene(Path(__file__).parents[1] / "scenes" / "pneumatic_snap.toml")
    scene = replace(scene, error_estimate=False)
    direct_run = run_scene(replace(scene, plant="direct"), progress=False)
    fmu_run = run_scene(replace(scene, plant="fmu"), progress=False)
    np.testing.assert_array_equal(fmu_run.time, direct_run.time)
    for name, scale in (("chamber_pressure", 150e3), ("finger_gap", direct_run.columns["finger_gap"][1][0])):
        np.testing.assert_allclose(fmu_run.columns[name][1], direct_run.columns[name][1], rtol=1e-9,
                                   atol=1e-9 * scale)
    assert direct_run.summary["snap"]["triggered"]
    assert fmu_run.summary["snap"] == direct_run.summary["snap"]


def test_fmu_starts_at_the_experiment_start_time(fmu):
    # fmi2SetupExperiment's start time reaches the plant: stepping from t0 = 1 s is accepted (the plant refuses a
    # step that does not start at its own time, and the FMU would answer fmi2Discard -> NumericalError).
    settings = MasterSettings(step=H, start_time=1.0, stop_time=1.01, record=("plant.chamber_pressure",))
    d = Diagram()
    d.add(FmuBlock("plant", fmu))
    for port in d.blocks["plant"].inputs:
        d.fix(f"plant.{port}", 0.0)
    r = Master(d, settings).run()
    np.testing.assert_allclose(r.time, 1.0 + H * np.arange(11), rtol=0, atol=1e-15)
    # every valve closed: the chamber stays at atmosphere, to the round-off of its absolute pressure (a few ulp; the
    # resting ribbon's equilibrium residual touches the closing units by ~1e-16 m)
    assert np.all(np.abs(r["plant.chamber_pressure"]) <= 4 * np.spacing(101325.0))


def test_the_documented_variable_tables_are_the_builds():
    # docs/fmu.md's tables of ports and parameters are the rom FMU's own, row for row (regenerate them with
    # cosim.fmu.build.port_markdown / parameter_markdown after a change of the plant's signal table).
    from pathlib import Path

    from cosim.fmu.build import interface_spec, parameter_markdown, port_markdown

    doc = (Path(__file__).parents[1] / "docs" / "fmu.md").read_text().split("\n")
    spec = interface_spec("rom")
    for header, rows in (("| name | causality | type |", port_markdown(spec)),
                         ("| name | type | unit | start |", parameter_markdown(spec))):
        i = next(k for k, line in enumerate(doc) if line.startswith(header)) + 2
        documented = []
        while doc[i].startswith("| `"):
            documented.append(doc[i])
            i += 1
        assert documented == rows
