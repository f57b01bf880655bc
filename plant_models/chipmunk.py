"""The pymunk fingers' sub-step loop as a kernel: Chipmunk's bodies read and pushed, and its space stepped, from
compiled code.

Why. A pymunk scene's coupling step runs 5-10 Chipmunk steps, and before each one the bending units push on each
finger's middle body. In Python, even on Chipmunk's C functions, that push cost about 8 us per sub-step beside
Chipmunk's own 14 us (pneumatic_pick_tape: 0.3 s of a 1.65 s run). Here the whole loop is one kernel call.

How. A kernel cannot call cffi's functions, and Chipmunk's getters return structs by value, so the kernel reads the
body struct itself: ``load(address, slot)`` and ``store(address, slot, value)`` read and write the float64 at
``address + 8 slot``, ``call_space_step(function, space, dt)`` calls ``cpSpaceStep`` by its address. In Python they
use ctypes (the kernel's Python function is the reference and runs as it is); numba lowers them to plain loads, stores
and an indirect call (``_lowering``). Addresses are arguments, never constants, so the compiled code is the same in
every process.

The slots are ``struct cpBody`` of ``chipmunk_structs.h``, the same in Chipmunk 7.0 (pymunk 6) and Munk2D 2.x
(pymunk 7). :func:`layout_holds` checks them against Chipmunk's own getters and setters on a test body; where they do
not hold, the fingers keep their Python loop. Writing ``f`` and ``t`` directly skips ``cpBodyActivate``, which only
wakes sleeping bodies: the fingers' spaces never sleep (``sleep_time_threshold`` is infinite; checked).
"""

import ctypes
import math

from plant_models import jit
from plant_models.jit import kernel

# struct cpBody, as float64 slots: 0-1 the two integration function pointers, 2-5 m, m_inv, i, i_inv, 6-7 cog,
# 8-9 p (the centre of gravity), 10-11 v, 12-13 f, 14 a, 15 w, 16 t, 17-22 the transform (a, b, c, d, tx, ty).
VELOCITY, FORCE, ANGULAR_VELOCITY, TORQUE = 10, 12, 15, 16
ROTATION, POSITION = 17, 21          # (transform.a, .b) = cpBodyGetRotation; (tx, ty) = cpBodyGetPosition

_SPACE_STEP = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_double)


def load(address, slot):
    """The float64 at ``address + 8 slot`` (a field of a C struct; the address an int or an element of an int64
    array)."""
    return ctypes.c_double.from_address(int(address) + 8 * slot).value


def store(address, slot, value):
    """Write the float64 ``value`` at ``address + 8 slot``."""
    ctypes.c_double.from_address(int(address) + 8 * slot).value = value


def call_space_step(function, space, dt):
    """``cpSpaceStep(space, dt)`` through its address ``function`` (dt in s)."""
    _SPACE_STEP(function)(space, dt)


@jit.numba_extension
def _lowering(numba):
    """numba's versions of load, store and call_space_step: an int64 address cast to a pointer."""
    from llvmlite import ir
    from numba.core import types
    from numba.extending import intrinsic, overload

    f64_ptr, byte_ptr = ir.DoubleType().as_pointer(), ir.IntType(8).as_pointer()
    step_type = ir.FunctionType(ir.VoidType(), [byte_ptr, ir.DoubleType()])

    def _at(builder, address, slot):
        return builder.gep(builder.inttoptr(address, f64_ptr), [slot])

    @intrinsic
    def _load(typingctx, address, slot):
        def codegen(context, builder, sig, args):
            return builder.load(_at(builder, args[0], args[1]))
        return types.float64(types.int64, types.int64), codegen

    @intrinsic
    def _store(typingctx, address, slot, value):
        def codegen(context, builder, sig, args):
            builder.store(args[2], _at(builder, args[0], args[1]))
            return context.get_dummy_value()
        return types.void(types.int64, types.int64, types.float64), codegen

    @intrinsic
    def _call(typingctx, function, space, dt):
        def codegen(context, builder, sig, args):
            fn = builder.inttoptr(args[0], step_type.as_pointer())
            builder.call(fn, [builder.inttoptr(args[1], byte_ptr), args[2]])
            return context.get_dummy_value()
        return types.void(types.int64, types.int64, types.float64), codegen

    overload(load)(lambda address, slot: lambda address, slot: _load(address, slot))
    overload(store)(lambda address, slot, value: lambda address, slot, value: _store(address, slot, float(value)))
    overload(call_space_step)(lambda function, space, dt: lambda function, space, dt: _call(function, space, dt))


def layout_holds(lib, ffi, pymunk):
    """Whether the slots above are this Chipmunk's ``struct cpBody``: read and written on a test body and compared
    with Chipmunk's getters and setters (exact equality)."""
    body = pymunk.Body(2.0, 3.0)
    body.position, body.angle = (0.125, -0.25), 0.5
    body.velocity, body.angular_velocity = (1.5, -2.5), 0.75
    ptr = body._body
    a = int(ffi.cast("uintptr_t", ptr))
    p, q, v = lib.cpBodyGetPosition(ptr), lib.cpBodyGetRotation(ptr), lib.cpBodyGetVelocity(ptr)
    read = (load(a, POSITION), load(a, POSITION + 1), load(a, ROTATION), load(a, ROTATION + 1),
            load(a, VELOCITY), load(a, VELOCITY + 1), load(a, ANGULAR_VELOCITY))
    if read != (p.x, p.y, q.x, q.y, v.x, v.y, lib.cpBodyGetAngularVelocity(ptr)):
        return False
    store(a, FORCE, 0.375)
    store(a, FORCE + 1, -0.625)
    store(a, TORQUE, 1.25)
    f = lib.cpBodyGetForce(ptr)
    return (f.x, f.y, lib.cpBodyGetTorque(ptr)) == (0.375, -0.625, 1.25)


@kernel(inline=True)
def middle(b, hot, i, bx, by, bvx, bvy):
    """(w, w_dot) of finger ``i``'s middle node relative to the base at (bx, by) moving at (bvx, bvy), m and m/s:
    the arithmetic of ``_Finger.middle`` on body address ``b``; also the lever's components (rx, ry) in m."""
    ha, nx, ny, px, py = hot[i, 0], hot[i, 1], hot[i, 2], hot[i, 3], hot[i, 4]
    rx, ry = ha * load(b, ROTATION), ha * load(b, ROTATION + 1)
    om = load(b, ANGULAR_VELOCITY)
    w = (load(b, POSITION) + rx - bx - px) * nx + (load(b, POSITION + 1) + ry - by - py) * ny
    wd = (load(b, VELOCITY) - om * ry - bvx) * nx + (load(b, VELOCITY + 1) + om * rx - bvy) * ny
    return w, wd, rx, ry


@kernel
def substeps(k_begin, k_end, dt, bodies, hot, pulled, pull_force, units, dsc, limit, work, raw_step, space_step,
             space, base, middles):
    """Sub-steps ``k_begin .. k_end - 1`` of one coupling step of ``PymunkFingers.step_units``.

    Each sub-step pushes every pulled body down by ``pull_force`` (N) and every finger's middle body by the units'
    law (``PymunkFingers.step_units``), then steps the space by ``dt`` (s) when ``raw_step`` (else the caller steps
    it with pymunk's own ``Space.step``). ``bodies``/``pulled``: cpBody addresses (int64); ``hot``: per finger the
    lever of the middle node on its body (m), the open-side normal and the base node (``_Finger.hot``); ``units``:
    (k_c, s_c, w_c, k_r, s_r, w_r, motor) as ``step_units`` takes them; ``dsc``: the closing unit's free-deflection
    change per sub-step (m); ``limit``: the tunnelling speed (m/s); ``work``: the units' work so far (N m/s, summed
    |F w_dot|); ``base``: the kinematic base body's address (it moves by v dt per sub-step, as Chipmunk moves it).
    After the last sub-step ``middles`` (fingers x 4) receives each finger's (w, w_dot) relative to the base (what
    ``PymunkFingers.ws`` reads) and the world position of its middle node (what ``PymunkFingers.gap`` reads).

    Returns (work, k, speed, base x in m): ``k`` = -1, or the sub-step at which a middle moved at ``speed`` >=
    ``limit`` (m/s; nothing is pushed or stepped from there on, ``middles`` is not written).
    """
    kc, sc, wc, kr, sr, wr, motor = units[0], units[1], units[2], units[3], units[4], units[5], units[6]
    bx, by = load(base, POSITION), load(base, POSITION + 1)
    bvx, bvy = load(base, VELOCITY), load(base, VELOCITY + 1)
    for k in range(k_begin, k_end):
        for j in range(pulled.shape[0]):
            store(pulled[j], FORCE, 0.0)
            store(pulled[j], FORCE + 1, -pull_force)
        for i in range(bodies.shape[0]):
            b = bodies[i]
            w, wd, rx, ry = middle(b, hot, i, bx, by, bvx, bvy)
            if not abs(wd) < limit:
                return work, k, abs(wd), bx
            F = kr * max(sr - (w - wr), 0.0) - kc * max(sc + k * dsc - (wc - w), 0.0) - motor
            fx, fy = F * hot[i, 1], F * hot[i, 2]
            store(b, FORCE, fx)
            store(b, FORCE + 1, fy)
            store(b, TORQUE, rx * fy - ry * fx)
            work += abs(F * wd)
        if raw_step:
            call_space_step(space_step, space, dt)
        bx, by = bx + bvx * dt, by + bvy * dt
    bx, by = load(base, POSITION), load(base, POSITION + 1)
    bvx, bvy = load(base, VELOCITY), load(base, VELOCITY + 1)
    for i in range(bodies.shape[0]):
        b = bodies[i]
        w, wd, rx, ry = middle(b, hot, i, bx, by, bvx, bvy)
        middles[i, 0], middles[i, 1] = w, wd
        # cpBodyLocalToWorld(body, (lever, 0)): cpTransformPoint's arithmetic, term by term (rx, ry = a, b x lever)
        middles[i, 2] = rx + load(b, ROTATION + 2) * 0.0 + load(b, POSITION)
        middles[i, 3] = ry + load(b, ROTATION + 3) * 0.0 + load(b, POSITION + 1)
    return work, -1, 0.0, bx


@kernel
def motion(bodies, m, J, lever):
    """(kinetic energy in J, an upper bound of any point's speed in m/s) of the segments at ``bodies`` (cpBody
    addresses), each of mass ``m`` (kg) and moment ``J`` (kg m^2) about its centre, points at most ``lever`` (m)
    from it: ``_Finger.motion``."""
    sq_sum, w_sum, fastest = 0.0, 0.0, 0.0
    for i in range(bodies.shape[0]):
        b = bodies[i]
        vx, vy, w = load(b, VELOCITY), load(b, VELOCITY + 1), load(b, ANGULAR_VELOCITY)
        sq = vx * vx + vy * vy
        sq_sum += sq
        w_sum += w * w
        fastest = max(fastest, math.sqrt(sq) + abs(w) * lever)
    return 0.5 * m * sq_sum + 0.5 * J * w_sum, fastest


@kernel
def lowest(bodies, ends):
    """The lowest point of the segments on ``bodies`` (cpBody addresses) in the world, m: per segment, row i of
    ``ends`` holds its local ends (ax, ay, bx, by) and its radius (m); the lower end's world height (the arithmetic of
    ``cpBodyLocalToWorld``) less the radius. ``fabric.FabricStack._lowest_of``."""
    low = math.inf
    for i in range(bodies.shape[0]):
        b = bodies[i]
        sin_, cos_, y0 = load(b, ROTATION + 1), load(b, ROTATION + 3), load(b, POSITION + 1)
        ya = sin_ * ends[i, 0] + cos_ * ends[i, 1] + y0
        yb = sin_ * ends[i, 2] + cos_ * ends[i, 3] + y0
        low = min(low, min(ya, yb) - ends[i, 4])
    return low
