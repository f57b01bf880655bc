"""The pymunk fingers' compiled sub-step loop (plant_models.chipmunk) does what their Python loop does, bit for bit."""

import numpy as np
import pytest

import plant_models.pymunk_finger as pf
from cosim.run import run_scene
from cosim.scene import load_scene
from plant_models import chipmunk, jit
from plant_models.errors import PlantNumericalError
from plant_models.pymunk_finger import ChainParams, PymunkFingers
from plant_models.ribbon import RIBBON_PNEUMATIC

pytestmark = pytest.mark.skipif(jit.KERNEL != "compiled", reason=f"no compiled kernels ({jit.WHY_PYTHON})")

COMPILED = chipmunk.substeps


@pytest.fixture
def loop(monkeypatch):
    """``loop(kind)``: the fingers made after it run the sub-steps 'compiled', in 'python' (the fingers' own loop),
    or as the kernel's Python function ('reference': ctypes loads and stores)."""
    def use(kind):
        monkeypatch.setattr(pf, "_COMPILED_LOOP", [kind != "python"])
        monkeypatch.setattr(chipmunk, "substeps", COMPILED.py_func if kind == "reference" else COMPILED)
    return use


# Short cuts of the scenes that take each branch: two fingers on a payload and a lift (pick_tape); a drive whose tip
# moves within a step, a lift and a pull on the payload (rigid_hold_coin); one finger against its mirror (motor_snap).
CASES = {
    "pneumatic_pick_tape": {"duration_s": 0.5, "lift.t_start_s": 0.2},
    "rigid_hold_coin": {"duration_s": 0.5, "lift.t_start_s": 0.2, "pull.t_start_s": 0.3},
    "motor_snap": {"duration_s": 0.2},
}


def _run(name):
    result = run_scene(load_scene(f"scenes/{name}.toml", CASES[name]))
    return result.time, {k: v for k, (_, v) in result.columns.items()}


@pytest.mark.parametrize("name", CASES)
def test_the_compiled_loop_gives_the_python_loops_run_bit_for_bit(loop, name):
    loop("python")
    t_py, py = _run(name)
    loop("compiled")
    t_c, compiled = _run(name)
    assert np.array_equal(t_py, t_c)
    assert py.keys() == compiled.keys()
    for key in py:
        assert np.array_equal(py[key], compiled[key]), key
    if name == "rigid_hold_coin":
        assert np.max(py["payload_pull"]) > 0.0              # the pull branch did run
    assert np.ptp(py["finger_gap"]) > 0.01                   # and the fingers moved (m)


def test_the_kernels_python_function_is_the_same_loop(loop):
    """The kernel's own Python function (ctypes on the same struct slots) is a reference too."""
    loop("reference")
    _, reference = _run("motor_snap")
    loop("compiled")
    _, compiled = _run("motor_snap")
    for key in reference:
        assert np.array_equal(reference[key], compiled[key]), key


def test_the_compiled_loop_reports_tunnelling_as_the_python_loop_does(loop):
    def shot(kind):
        loop(kind)
        f = PymunkFingers(RIBBON_PNEUMATIC, ChainParams(N=16))
        f.step_units(1e-3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        f.fingers[0].mid_body.velocity = (50.0, 0.0)            # far above a pad radius per sub-step
        with pytest.raises(PlantNumericalError, match="tunnel") as err:
            f.step_units(1e-3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        return str(err.value), f.time
    assert shot("compiled") == shot("python")


def test_a_chipmunk_whose_body_layout_differs_keeps_the_python_loop(monkeypatch):
    from pymunk._chipmunk_cffi import ffi, lib
    import pymunk

    assert chipmunk.layout_holds(lib, ffi, pymunk)
    monkeypatch.setattr(chipmunk, "POSITION", chipmunk.POSITION - 1)    # as if a field were added before it
    assert not chipmunk.layout_holds(lib, ffi, pymunk)
    monkeypatch.setattr(pf, "_COMPILED_LOOP", [])
    assert not PymunkFingers(RIBBON_PNEUMATIC, ChainParams(N=16)).access.compiled


def test_a_space_that_sleeps_keeps_the_python_loop(monkeypatch):
    """Writing a force straight into the body skips cpBodyActivate, which only matters where bodies sleep."""
    import pymunk

    made = pymunk.Space

    def sleepy():
        space = made()
        space.sleep_time_threshold = 0.5
        return space
    monkeypatch.setattr(pymunk, "Space", sleepy)
    assert not PymunkFingers(RIBBON_PNEUMATIC, ChainParams(N=16)).access.compiled


def test_numpy_scalars_take_the_same_compiled_entry_as_pythons(loop):
    """np.bool_, np.int64 and np.float64 arguments are typed as bool, int and float (one entry, same results)."""
    loop("compiled")
    f = PymunkFingers(RIBBON_PNEUMATIC, ChainParams(N=16))
    f.step_units(1e-3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    k = f._kernel_args
    fixed = (k["bodies"], k["hot"], k["none"], 0.0, k["units"], 0.0, 10.0)
    tail = f.access.step_addresses + (k["base"], k["middles"])
    python = chipmunk.substeps(0, 0, 1e-4, *fixed, 0.5, True, *tail)
    numpy = chipmunk.substeps(np.int64(0), np.int64(0), np.float64(1e-4), *fixed, np.float64(0.5), np.bool_(True),
                              *tail)
    assert python == numpy == (0.5, -1, 0.0, f.base.position[0])
    if jit.ROUTE == "native":
        assert len(chipmunk.substeps._entries) == 1


def test_the_compiled_motion_check_reads_what_pymunk_reads(loop):
    """The kinetic energy and fastest point of a snapping ribbon, from the struct and from pymunk's getters."""
    loop("compiled")
    f = PymunkFingers(RIBBON_PNEUMATIC, ChainParams(N=16))
    for _ in range(30):                                          # into the snap: every segment moving
        f.step_units(1e-3, 20.0, 0.02, f.w_open, 0.0, 0.0, 0.0, 0.0)    # about three snap forces
    finger = f.fingers[0]
    compiled = finger.motion()
    finger.access.compiled = False
    python = finger.motion()
    assert compiled[1] == python[1] > 0.1                       # a max: the same number (m/s)
    assert compiled[0] == pytest.approx(python[0], rel=1e-14)    # a sum: numpy adds in another order (J)


def test_the_compiled_lowest_point_of_a_sheet_is_chipmunks(loop):
    """fabric's lifted-sheet test reads each sheet's lowest point from the body structs (chipmunk.lowest): the same
    heights as Chipmunk's cpBodyLocalToWorld on sheets disturbed by a closing, lifting gripper, bit for bit."""
    from plant_models.fabric import FabricParams, _ends
    from plant_models.ribbon import RIBBON_MOTOR

    loop("compiled")
    f = PymunkFingers(RIBBON_MOTOR, ChainParams(N=16), payload=FabricParams())
    stack = f.payload
    f.lift(0.1)
    for _ in range(60):                                          # closing and lifting: sheets bent and rotated
        f.step_units(1e-3, 20.0, 0.02, f.w_open, 0.0, 0.0, 0.0, 0.0)
    compiled = [stack._lowest_of(ends) for ends in stack._ends]
    assert all(isinstance(ends, tuple) for ends in stack._ends)    # the kernel's arrays were used
    f.access.compiled = False
    python = [stack._lowest_of(_ends(f.access, [s for _, s in sheet])) for sheet in stack.sheets]
    assert compiled == python
    assert max(abs(b.angle) for b in stack.bodies) > 1e-5         # segments turned: the rotation's terms count
