"""The hair-clip fingers as planar pymunk chains: geometry, static equilibrium, stable sub-stepped stepping.

Each finger's ribbon (natural length ``L = 2 l``) is a chain of ``N`` rigid segments of length ``a = L / N`` joined
by pivots; the bending joints are ``DampedRotarySpring`` s of stiffness ``k = EI / a`` (``2 EI / a`` between a
clamped end and its mount: the half segment next to the wall) with Kelvin-Voigt damping ``c = tau k``. Both ends are
pinned to the gripper's base, the chord ``c = L - D`` apart (the prestress), the chord tilted inward by ``tilt``.

Angle coordinates: segment ``i`` makes the angle ``theta_i`` with the chord, positive toward the finger's open side
(``+w``). The stress-free ribbon carries a small seeded imperfection ``psi0(s)`` (a smooth angle profile), so the
chain leaves its symmetric path as a real ribbon does. The chain math in angle coordinates (stiffness matrix, end
constraint, static equilibrium, linear modes) lives here; ``chain_reference`` integrates the same chain in these
coordinates as an independent check of the pymunk model.

pymunk is imported only when a :class:`PymunkFingers` is built.
"""

import math
from dataclasses import dataclass

import numpy as np

from plant_models import chain_statics, chipmunk, jit
from plant_models.errors import ModelConfigError, PlantNumericalError
from plant_models.payload import FINGER_CATEGORY, TABLE_CATEGORY
from plant_models.ribbon import RIBBON_PNEUMATIC, RibbonParams, open_deflection


@dataclass(frozen=True)
class ChainParams:
    """Discretisation and numerics of the pymunk chain (SI)."""

    N: int = 16                     # segments per ribbon (even: a node sits at the middle)
    imperfection: float = 1e-3      # peak of the stress-free angle imperfection psi0, rad (assumed: laser-cut sheet)
    seed: int = 0                   # seed of the imperfection's shape
    loss_factor: float = 0.02       # PETG tan(delta); Kelvin-Voigt time tau = loss_factor / omega_1 (assumed, DMA)
    dt: float | None = None         # forced pymunk step, s (None: stable_step())
    step_safety: float = 0.5        # dt <= step_safety / omega_max (facts.md: pymunk chain stable below ~1/omega)
    pad_thickness: float = 1.0e-3   # silicone coating per side, m (assumed: 1 mm Ecoflex 10 sheet, paper III)
    pad_friction: float = 1.0       # pad-payload friction: silicone (Ecoflex, paper III) on a smooth rigid object,
                                    # about 1 (NuSil on silicone surfaces' tack; silicone on polymers > 1,
                                    # Tribology Transactions 53 (2010) 1-6); docs/parameters.md
    pad_extent: float = 0.5         # coated (colliding) part of the ribbon, centred on the middle, fraction of 2l
                                    # (assumed: the gripping face; the uncoated ends carry no collision shape)
    gravity: float = 9.81           # m/s^2, along -y of the world (the fingers hang down from the base)
    collision_slop: float = 2e-5    # allowed contact overlap, m (pymunk's default 0.1 is 10 cm in SI)
    iterations: int = 10            # pymunk solver iterations
    energy_limit: float = 10.0      # blow-up when energy > energy_limit * (initial energy + work done + 1 mJ)
    check_interval: float = 5e-3    # s between whole-chain checks (energy, every segment's speed); the middle's
                                    # speed and finiteness are checked every sub-step

    def validate(self):
        if self.N < 4 or self.N % 2:
            raise ModelConfigError(f"chain.N = {self.N}: must be an even integer >= 4")
        if not 0.0 <= self.imperfection < 0.1:
            raise ModelConfigError(f"chain.imperfection = {self.imperfection} rad: allowed 0 <= value < 0.1")
        if self.dt is not None and not self.dt > 0.0:
            raise ModelConfigError(f"chain.dt = {self.dt} s: must be > 0 (or None for the stable step)")
        if not 0.0 < self.step_safety <= 1.0:
            raise ModelConfigError(f"chain.step_safety = {self.step_safety}: allowed 0 < value <= 1")
        if not 0.0 < self.pad_extent <= 1.0:
            raise ModelConfigError(f"chain.pad_extent = {self.pad_extent}: allowed 0 < value <= 1")
        if self.pad_thickness < 0.0 or self.pad_friction < 0.0 or self.collision_slop < 0.0:
            raise ModelConfigError("chain.pad_thickness, pad_friction and collision_slop must be >= 0")
        return self


# ---- the discrete chain in angle coordinates -----------------------------------------------------------------------

class ChainGeometry:
    """Stiffness, rest angles and end constraint of one discrete ribbon in angle coordinates (SI).

    ``compiled_statics``: whether ``equilibrium`` runs its compiled Newton (``plant_models.chain_statics``) where
    the kernels are compiled; False runs the numpy form below, the reference.
    """

    compiled_statics = True

    def __init__(self, ribbon: RibbonParams, chain: ChainParams):
        chain.validate()
        if ribbon.ends not in ("clamped", "pinned"):
            raise ModelConfigError(f"ribbon.ends = {ribbon.ends!r}: allowed 'clamped' or 'pinned'")
        self.ribbon, self.chain = ribbon, chain
        N = chain.N
        self.N, self.mid = N, N // 2
        self.a = ribbon.length / N
        self.c = ribbon.chord
        self.m = ribbon.rho * ribbon.area * self.a            # segment mass, kg
        self.J = self.m * self.a ** 2 / 12.0                   # segment moment about its centre (a rod), kg m^2
        k = ribbon.EI / self.a
        clamped = ribbon.ends == "clamped"
        # Difference operator: rows are joints (clamp, interior..., clamp); U = 1/2 sum k_j ((Dtheta)_j - phi_j)^2.
        rows, kj = [], []
        if clamped:
            rows.append(np.eye(N)[0]); kj.append(2.0 * k)
        for j in range(N - 1):
            r = np.zeros(N); r[j], r[j + 1] = -1.0, 1.0
            rows.append(r); kj.append(k)
        if clamped:
            rows.append(np.eye(N)[N - 1]); kj.append(2.0 * k)
        self.Dop = np.array(rows)
        self.kj = np.array(kj)
        self.K = self.Dop.T @ (self.kj[:, None] * self.Dop)
        self.psi0 = self._imperfection()
        self.phi = self.Dop @ self.psi0                        # rest angles of the joints, rad
        self.b_phi = self.Dop.T @ (self.kj * self.phi)         # generalized force of the rest angles
        self.mid_mask = (np.arange(N) < self.mid).astype(float)
        self._newton_work = {}                                 # n -> the compiled Newton's work arrays

    def _imperfection(self):
        """Stress-free segment angles: chain.imperfection * a seeded mix of sin(n pi s / L), n = 1..3, peak 1."""
        s = (np.arange(self.N) + 0.5) / self.N
        fine = np.linspace(0.0, 1.0, 2001)
        coef = np.random.default_rng(self.chain.seed).standard_normal(3)
        shape = lambda x: sum(cn * np.sin((n + 1) * np.pi * x) for n, cn in enumerate(coef))
        peak = np.max(np.abs(shape(fine)))
        return self.chain.imperfection * shape(s) / peak

    # generalized quantities --------------------------------------------------------------------------------------
    def elastic_energy(self, theta):
        e = self.Dop @ theta - self.phi
        return 0.5 * float(np.sum(self.kj * e * e))

    def constraint(self, theta):
        """End-node position minus (c, 0), m."""
        return self.a * np.array([np.sum(np.cos(theta)) - self.c / self.a, np.sum(np.sin(theta))])

    def constraint_jacobian(self, theta):
        return self.a * np.vstack([-np.sin(theta), np.cos(theta)])

    def middle(self, theta, omega=None):
        """Middle deflection w (m) and, given omega, its rate (m/s)."""
        w = self.a * float(np.sum(np.sin(theta[:self.mid])))
        if omega is None:
            return w
        return w, self.a * float(np.sum(np.cos(theta[:self.mid]) * omega[:self.mid]))

    def nodes(self, theta):
        """Node positions (N + 1, 2) in the chord frame, m."""
        steps = self.a * np.column_stack([np.cos(theta), np.sin(theta)])
        return np.vstack([np.zeros(2), np.cumsum(steps, axis=0)])

    def initial_shape(self, side=+1.0):
        """First-buckling-mode angles of the continuous ribbon (a starting guess), rad."""
        r, L = self.ribbon, self.ribbon.length
        s = (np.arange(self.N) + 0.5) * self.a
        w0 = open_deflection(r)
        if r.ends == "clamped":
            slope = w0 * math.pi / L * np.sin(2.0 * math.pi * s / L)
        else:
            slope = w0 * math.pi / L * np.cos(math.pi * s / L)
        return side * np.arctan(slope)

    # statics -----------------------------------------------------------------------------------------------------
    def equilibrium(self, theta_guess, force=0.0, w_target=None, lam=(0.0, 0.0), tol=1e-11, max_iter=60):
        """Static equilibrium by Newton on the KKT system.

        With ``w_target`` the middle is held at that deflection and the returned force is the push that holds it
        (N along +w); else the push ``force`` is given. Returns (theta, force, lam) with lam the end reaction (N).
        """
        N, a = self.N, self.a
        th = np.array(theta_guess, dtype=float)
        lam = np.array(lam, dtype=float)
        F = float(force)
        held = w_target is not None
        n = N + 2 + (1 if held else 0)
        if jit.KERNEL == "compiled" and self.compiled_statics:
            work = self._newton_work
            if n not in work:                                 # the kernel's work arrays, kept (one entry lookup)
                work[n] = (np.empty((n, n)), np.empty(n), np.empty(n, dtype=np.int64))
            A, r, piv = work[n]
            target = 0.0 if w_target is None else float(w_target)
            done, F = chain_statics.newton(th, lam, F, held, target, self.K, self.b_phi, self.mid_mask, float(a),
                                           float(self.c), float(tol), int(max_iter), A, r, piv)
            if done < 0:
                raise PlantNumericalError(f"chain equilibrium did not converge (N = {N}, w_target = {w_target}, "
                                          f"force = {F})")
            return th, F, lam
        for _ in range(max_iter):
            cos, sin = np.cos(th), np.sin(th)
            G = a * np.vstack([-sin, cos])
            dw = a * cos * self.mid_mask
            R = self.K @ th - self.b_phi - G.T @ lam - F * dw
            res = [R, self.constraint(th)]
            A = np.zeros((n, n))
            A[:N, :N] = self.K + np.diag(a * (lam[0] * cos + lam[1] * sin) + F * a * sin * self.mid_mask)
            A[:N, N:N + 2] = -G.T
            A[N:N + 2, :N] = G
            if held:
                A[:N, N + 2] = -dw
                A[N + 2, :N] = dw
                res.append([self.middle(th) - w_target])
            r = np.concatenate(res)
            step = np.linalg.solve(A, -r)
            th += step[:N]
            lam += step[N:N + 2]
            if held:
                F += step[N + 2]
            if np.max(np.abs(step[:N])) < tol and np.max(np.abs(r[N:])) < 1e-9:
                return th, F, lam
        raise PlantNumericalError(f"chain equilibrium did not converge (N = {N}, w_target = {w_target}, force = {F})")

    def open_state(self, side=+1.0):
        """The stable state on ``side`` (+1 open, -1 closed) with no push: (theta, lam)."""
        guess = self.initial_shape(side)
        th, _, lam = self.equilibrium(guess, lam=(self.ribbon.buckling_load(0), 0.0))
        return th, lam

    def stiffness_at(self, theta, lam, force=0.0):
        """Tangent stiffness in angle coordinates at an equilibrium (elastic plus geometric), N m/rad."""
        a = self.a
        return self.K + np.diag(a * (lam[0] * np.cos(theta) + lam[1] * np.sin(theta))
                                + force * a * np.sin(theta) * self.mid_mask)

    def mass_matrix(self, theta):
        """Mass matrix in angle coordinates, kg m^2: M_ik = m a^2 B_ik cos(theta_i - theta_k) (+ J on the diagonal)."""
        return self.m * self.a ** 2 * self.B * np.cos(theta[:, None] - theta[None, :])

    @property
    def B(self):
        """Inertia weights: centre of segment s moves by a (sum_{k<s} dtheta_k) + a/2 dtheta_s; plus 1/12 (rod)."""
        if not hasattr(self, "_B"):
            W = np.tril(np.ones((self.N, self.N)), -1) + 0.5 * np.eye(self.N)
            self._B = W.T @ W + np.eye(self.N) / 12.0
        return self._B

    def modes(self, theta, lam, force=0.0):
        """Angular frequencies (rad/s, ascending) of the constrained chain linearised at an equilibrium."""
        G = self.constraint_jacobian(theta)
        Z = np.linalg.svd(G)[2][2:].T                          # null space of the end constraint
        Kz = Z.T @ self.stiffness_at(theta, lam, force) @ Z
        Mz = Z.T @ self.mass_matrix(theta) @ Z
        Lc = np.linalg.cholesky(Mz)
        Li = np.linalg.inv(Lc)
        ev = np.linalg.eigvalsh(Li @ Kz @ Li.T)
        return np.sqrt(np.maximum(ev, 0.0))

    def damping_time(self, theta, lam):
        """Kelvin-Voigt time tau = loss_factor / omega_1 at the open state, s."""
        return self.chain.loss_factor / self.modes(theta, lam)[0]

    def force_path(self, w_values, theta_start):
        """Push force (N along +w) that holds the middle at each w (displacement control), with the shapes."""
        th, F, lam = theta_start, 0.0, np.zeros(2)
        forces, shapes = [], []
        for w in w_values:
            th, F, lam = self.equilibrium(th, force=F, w_target=float(w), lam=lam)
            v = self._unstable_direction(th, F, lam)
            for amp in (0.01, 0.03, 0.1):        # a nearly symmetric chain can stay on the unstable symmetric
                if v is None:                    # branch: step off it along the unstable mode until Newton lands
                    break                        # on a stable equilibrium
                try:
                    trial = self.equilibrium(th + amp * v, force=F, w_target=float(w), lam=lam)
                except PlantNumericalError:
                    continue
                if self._unstable_direction(*trial) is None:
                    (th, F, lam), v = trial, None
            forces.append(F)
            shapes.append(th.copy())
        return np.array(forces), shapes

    def _unstable_direction(self, theta, force, lam):
        """Direction (in theta) in which an equilibrium with the middle held is unstable, or None if stable."""
        C = np.vstack([self.constraint_jacobian(theta), self.a * np.cos(theta) * self.mid_mask])
        Z = np.linalg.svd(C)[2][3:].T
        ev, vec = np.linalg.eigh(Z.T @ self.stiffness_at(theta, lam, force) @ Z)
        return Z @ vec[:, 0] if ev[0] < 0.0 else None

    def snap_point(self, samples=200):
        """Limit point of the open well under a closing push: (snap force > 0 in N, w at the limit in m).

        The force-controlled snap force is the largest closing push along the displacement-controlled path from the
        open state toward the middle; refined by a parabola through the three samples around the peak.
        """
        th0, _ = self.open_state(+1.0)
        w0 = self.middle(th0)
        ws = np.linspace(w0, 0.0, samples)
        F, _ = self.force_path(ws, th0)
        i = int(np.argmin(F))                                  # closing push is negative
        if 0 < i < samples - 1:
            f0, f1, f2 = F[i - 1], F[i], F[i + 1]
            den = f0 - 2.0 * f1 + f2
            x = 0.5 * (f0 - f2) / den if den != 0.0 else 0.0
            h = ws[1] - ws[0]
            return float(-(f1 - 0.25 * (f0 - f2) * x)), float(ws[i] + x * h)
        return float(-F[i]), float(ws[i])


# ---- the pymunk fingers --------------------------------------------------------------------------------------------

def _chipmunk_lib():
    """pymunk's binding of Chipmunk's C functions (a private module of pymunk 6.6-7.x) as (ffi, lib), or None."""
    try:
        from pymunk._chipmunk_cffi import ffi, lib
        for name in ("cpBodyGetPosition", "cpBodyGetRotation", "cpBodySetForce", "cpSpaceStep"):
            getattr(lib, name)
    except (ImportError, AttributeError):
        return None
    return ffi, lib


_COMPILED_LOOP = []

_PYMUNK_PENDING = ("_bodies_to_check", "_add_later", "_remove_later", "_post_step_callbacks")
"""What pymunk's ``Space.step`` does besides Chipmunk's step: pymunk 7 checks the masses of bodies added since the last
step, both add and remove objects a callback asked for and run post-step callbacks (a name a version lacks: none)."""


def _compiled_loop(ffi, lib):
    """Whether the sub-step loop may run compiled (``plant_models.chipmunk``): a compiled kernel route and this
    Chipmunk's body layout as the kernel reads it (checked once per process)."""
    if not _COMPILED_LOOP:
        import pymunk
        _COMPILED_LOOP.append(jit.KERNEL == "compiled" and chipmunk.layout_holds(lib, ffi, pymunk))
    return _COMPILED_LOOP[0]


class _Access:
    """How the sub-step loop reads, pushes and steps the bodies.

    Chipmunk's C functions on the raw pointers when pymunk exposes them (its properties build a Vec2d per read and
    cost about 4x more), else pymunk's public properties. ``handle(body)`` is what the readers take; every reader
    returns an object with ``.x``/``.y`` (vectors) or a float. ``space_step`` = (function, argument): ``function(
    argument, dt)`` advances the space without pymunk's Python bookkeeping (bodies added or removed during a step,
    post-step callbacks: this model has none); a step then starts with one ``space.step`` that does it.
    ``compiled``: the units' loop runs as one ``chipmunk.substeps`` call, on ``address(handle)`` (a body's address,
    an int) and ``step_addresses`` (cpSpaceStep's and the space's).
    """

    def __init__(self, space):
        found = _chipmunk_lib()
        self.fast = found is not None
        self.compiled = self.fast and _compiled_loop(*found) and math.isinf(space.sleep_time_threshold)
        if self.fast:
            ffi, lib = found
            self.address = lambda handle: int(ffi.cast("uintptr_t", handle))
            self.step_addresses = (self.address(ffi.addressof(lib, "cpSpaceStep")), self.address(space._space))
            self.handle = lambda body: body._body
            self.position, self.rotation = lib.cpBodyGetPosition, lib.cpBodyGetRotation
            self.velocity, self.angular_velocity = lib.cpBodyGetVelocity, lib.cpBodyGetAngularVelocity
            self.angle, self.set_force, self.set_torque = lib.cpBodyGetAngle, lib.cpBodySetForce, lib.cpBodySetTorque
            self.local_to_world = lib.cpBodyLocalToWorld
            self.space_step = (lib.cpSpaceStep, space._space)
            return
        self.handle = lambda body: body
        self.position, self.rotation = (lambda b: b.position), (lambda b: b.rotation_vector)
        self.velocity, self.angular_velocity = (lambda b: b.velocity), (lambda b: b.angular_velocity)
        self.angle = lambda b: b.angle
        self.set_force = lambda b, f: setattr(b, "force", f)
        self.set_torque = lambda b, t: setattr(b, "torque", t)
        self.local_to_world = lambda b, v: b.local_to_world(v)
        self.space_step = (type(space).step, space)


class _Finger:
    """One ribbon in the pymunk space: its bodies and the map between them and the angle coordinates."""

    def __init__(self, pymunk, space, base, geom, theta, side, tau, group, access):
        r, chain = geom.ribbon, geom.chain
        self.geom, self.side, self.access = geom, side, access
        ct, st = math.cos(r.tilt), math.sin(r.tilt)
        self.p0 = np.array([side * 0.5 * r.L_f, 0.0])          # base node, in the base body's frame
        self.d = np.array([-side * st, -ct])                   # chord direction (the finger hangs down)
        self.n = np.array([side * ct, -st])                    # open side (+w), away from the other finger
        self.angle_d = math.atan2(self.d[1], self.d[0])
        a = geom.a
        self.half = (0.5 * a, 0.0)
        self.radius = 0.5 * r.t + chain.pad_thickness
        self.bodies, self.shapes = [], []
        nodes = geom.nodes(theta)
        for i in range(geom.N):
            b = pymunk.Body(geom.m, geom.J)
            b.position = tuple(self.world(0.5 * (nodes[i] + nodes[i + 1])))
            b.angle = self.world_angle(theta[i])
            self.bodies.append(b)
            if abs((i + 0.5) / geom.N - 0.5) < 0.5 * chain.pad_extent:
                s = pymunk.Segment(b, (-0.5 * a, 0.0), (0.5 * a, 0.0), self.radius)
                s.friction = chain.pad_friction
                s.filter = pymunk.ShapeFilter(group=group, categories=FINGER_CATEGORY,
                                              mask=pymunk.ShapeFilter.ALL_MASKS() ^ TABLE_CATEGORY)
                self.shapes.append(s)
        space.add(*self.bodies, *self.shapes)
        joints = [pymunk.PivotJoint(base, self.bodies[0], tuple(self.p0), (-0.5 * a, 0.0)),
                  pymunk.PivotJoint(base, self.bodies[-1], tuple(self.p0 + geom.c * self.d), (0.5 * a, 0.0))]
        joints += [pymunk.PivotJoint(self.bodies[i], self.bodies[i + 1], self.half, (-0.5 * a, 0.0))
                   for i in range(geom.N - 1)]
        # Bending joints in the order of geom.Dop's rows; pymunk's relative angle is a.angle - b.angle, so the rest
        # angle is that difference in the stress-free shape psi0.
        pairs = [(self.bodies[i], self.bodies[i + 1]) for i in range(geom.N - 1)]
        if r.ends == "clamped":
            pairs = [(base, self.bodies[0])] + pairs + [(base, self.bodies[-1])]
        psi_angle = {id(b): self.world_angle(p) for b, p in zip(self.bodies, geom.psi0)}
        psi_angle[id(base)] = 0.0
        for (ba, bb), k in zip(pairs, geom.kj):
            rest = psi_angle[id(ba)] - psi_angle[id(bb)]
            joints.append(pymunk.DampedRotarySpring(ba, bb, rest, float(k), float(tau * k)))
        space.add(*joints)
        self.base = base
        self.mid_body = self.bodies[geom.mid - 1]
        self.handles = [access.handle(b) for b in self.bodies]
        self.addresses = np.array([access.address(h) for h in self.handles] if access.fast else [], dtype=np.int64)
        self.mid_handle = access.handle(self.mid_body)
        # the sub-step loop's constants, as plain floats (numpy scalars cost 5x there): lever of the middle node on
        # its body, the open-side normal and the base node
        self.hot = (0.5 * a, float(self.n[0]), float(self.n[1]), float(self.p0[0]), float(self.p0[1]))

    def world(self, p):
        """Chord-frame point (x along the chord, y along +w) to the base body's frame, m."""
        return self.p0 + p[0] * self.d + p[1] * self.n

    def world_angle(self, theta):
        return self.angle_d + self.side * theta

    def middle(self, base_state):
        """(w, w_dot) of the middle node relative to the base, m and m/s; base_state = (x, y, vx, vy) of the base.

        The same arithmetic as the sub-step loop of :meth:`PymunkFingers.step` (which inlines it).
        """
        ha, nx, ny, px, py = self.hot
        acc, h = self.access, self.mid_handle
        p, q, v, om = acc.position(h), acc.rotation(h), acc.velocity(h), acc.angular_velocity(h)
        rx, ry = ha * q.x, ha * q.y
        bx, by, bvx, bvy = base_state
        return ((p.x + rx - bx - px) * nx + (p.y + ry - by - py) * ny,
                (v.x - om * ry - bvx) * nx + (v.y + om * rx - bvy) * ny)

    def theta(self):
        angle = self.access.angle
        return self.side * (np.array([angle(h) for h in self.handles]) - self.angle_d)

    def motion(self):
        """(kinetic energy in J, upper bound of any ribbon point's speed in m/s), in one pass over the bodies."""
        g, acc = self.geom, self.access
        ha = 0.5 * g.a
        if acc.compiled:
            return chipmunk.motion(self.addresses, float(g.m), float(g.J), ha)
        rows = []
        for h in self.handles:
            v = acc.velocity(h)
            rows.append((v.x, v.y, acc.angular_velocity(h)))
        v2 = np.array(rows)
        sq = v2[:, 0] ** 2 + v2[:, 1] ** 2
        ke = 0.5 * g.m * float(np.sum(sq)) + 0.5 * g.J * float(np.sum(v2[:, 2] ** 2))
        return ke, float(np.max(np.sqrt(sq) + np.abs(v2[:, 2]) * ha))

    def kinetic_energy(self):
        return self.motion()[0]

    def max_point_speed(self):
        """Upper bound of the speed of any point of the ribbon, m/s."""
        return self.motion()[1]


class PymunkFingers:
    """Two hair-clip fingers (or one, mirrored) as pymunk chains, for operator splitting with the pneumatic plant.

    ``w``/``w_dot``: middle deflection from the chord and its rate (m, m/s, + toward open; the mean over the fingers);
    ``gap``: centre-line gap between the ribbons' middles (m; the pads' surfaces are ``2 * pad_radius`` closer);
    ``squeeze``: normal force of the fingers on the payload (N, mean per finger); ``payload_position`` (m, from the
    base); ``slip`` (m, drop relative to the base since ``mark_slip_reference()``); ``payload_held``.
    ``mirrored``: True when one finger is simulated against its mirror plane (no payload; a payload is always held
    between two simulated fingers). ``solo``: one finger with nothing to touch (tests, the reference comparison).
    ``step(h, force_fn)`` calls ``force_fn(w, w_dot)`` once per finger and sub-step with that finger's own middle
    deflection; ``step_units`` takes the bending units' (or a drive's) law as numbers instead (the fast path).
    ``payload``: a ``PayloadParams`` (a rigid body) or a ``fabric.FabricParams`` (a stack of sheets); ``pull``: a
    ``payload.PullTest`` on it (``pull_force``, ``pull_out``); ``descend``: a ``payload.Descend`` of the base.
    """

    def __init__(self, ribbon: RibbonParams = RIBBON_PNEUMATIC, chain: ChainParams = ChainParams(),
                 payload=None, table=None, mirror=None, closed=False, solo=False, pull=None, descend=None):
        import pymunk
        self.ribbon, self.chain = ribbon, chain
        self.geom = geom = ChainGeometry(ribbon, chain)
        theta_open, lam = geom.open_state(+1.0)
        self.w_open = geom.middle(theta_open)
        self.omega_max = geom.modes(theta_open, lam)[-1]
        self.dt_stable = chain.step_safety / self.omega_max
        payload_step = getattr(payload, "stable_step", None)        # a fabric's own chain may need a finer step
        if payload_step is not None:
            self.dt_stable = min(self.dt_stable, payload_step(chain.step_safety))
        if chain.dt is not None and chain.dt > self.dt_stable:
            raise PlantNumericalError(
                f"chain.dt = {chain.dt:.3g} s is unstable for N = {chain.N} (omega_max = {self.omega_max:.4g} rad/s):"
                f" the largest stable step is {self.dt_stable:.3g} s")
        self.dt = chain.dt if chain.dt is not None else self.dt_stable
        self.tau = geom.damping_time(theta_open, lam)
        if (mirror or solo) and payload is not None:
            raise ModelConfigError("mirror/solo = True with a payload: a payload is simulated between two fingers")
        if closed and not solo:
            raise ModelConfigError("closed = True needs solo = True: the free closed ribbon overlaps the other finger")
        self.solo = bool(solo)
        self.mirrored = False if solo else (payload is None if mirror is None else bool(mirror))
        theta0 = geom.open_state(-1.0)[0] if closed else theta_open

        space = pymunk.Space()
        space.gravity = (0.0, -chain.gravity)
        space.iterations = chain.iterations
        space.collision_slop = chain.collision_slop
        self.space = space
        self.base = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        space.add(self.base)
        self.access = _Access(space)
        sides = (-1,) if self.mirrored or self.solo else (-1, +1)
        self.fingers = [_Finger(pymunk, space, self.base, geom, theta0, s, self.tau, k + 1, self.access)
                        for k, s in enumerate(sides)]
        self.pad_radius = self.fingers[0].radius
        self._min_radius = self.pad_radius
        if self.mirrored:
            wall = pymunk.Segment(self.base, (0.0, 0.01), (0.0, -ribbon.length), 0.0)
            wall.friction = 0.0       # the mirror plane: the two middles move together, no sliding between them
            space.add(wall)
            self.mirror_wall = wall
        self.payload = None if payload is None else payload.build(pymunk, space, self, table)
        self.table = None if payload is None else self.payload.table
        if payload is not None:
            self._min_radius = min(self._min_radius, self.payload.min_feature)
        if pull is not None and payload is None:
            raise ModelConfigError("pull: a pull test needs a payload to pull")
        self.descend, self._descending = None if descend is None else descend.validate(), False
        self.pull = None
        if pull is not None:
            from plant_models.payload import Pull
            self.pull = Pull(pull, [self.access.handle(b) for b in self.payload.pull_bodies])
        self.time = 0.0
        self._last_dt = self.dt
        self._next_check = 0.0
        self._work = 0.0
        self._stamp = 0                 # counts changes of the bodies' state; the per-step caches below key on it
        self._cache = {}
        self._kernel_args = None         # the compiled sub-step loop's arrays (made on its first call)
        self._energy0 = self.energy()
        self._slip_ref = None

    # ---- outputs (cached until the next step, set_state or lift) ---------------------------------------------------
    def per_step(self, key, compute):
        """``compute()``, kept under ``key`` until the bodies next change (a step, set_state, the lift): the outputs,
        the pull test and a payload's own checks ask for the same things within one step."""
        hit = self._cache.get(key)
        if hit is not None and hit[0] == self._stamp:
            return hit[1]
        value = compute()
        self._cache[key] = (self._stamp, value)
        return value

    def _changed(self):
        self._stamp += 1

    @property
    def ws(self):
        """(w, w_dot) of each simulated finger."""
        def compute():
            (bx, by), (bvx, bvy) = self.base.position, self.base.velocity
            return [f.middle((bx, by, bvx, bvy)) for f in self.fingers]
        return self.per_step("ws", compute)

    @property
    def w(self):
        ws = self.ws
        return sum(m[0] for m in ws) / len(ws)

    @property
    def w_dot(self):
        ws = self.ws
        return sum(m[1] for m in ws) / len(ws)

    @property
    def gap(self):
        """Centre-line gap between the middles of the two ribbons, m (to the mirror image for one finger)."""
        return self.per_step("gap", lambda: self._gap_of([f.mid_body.local_to_world(f.half) for f in self.fingers],
                                                         self.base.position[0]))

    def _gap_of(self, nodes, base_x):
        """The gap from the middle nodes' world positions (m) and the base's x (m)."""
        if len(nodes) == 1:
            return float(-2.0 * (nodes[0][0] - base_x))
        return float(math.hypot(nodes[1][0] - nodes[0][0], nodes[1][1] - nodes[0][1]))

    def _payload_contacts(self):
        """(normal impulse of the pads on the payload in the last pymunk step in N s, whether a pad touches it,
        whether it touches its table), from the payload's own one-pass contact walk."""
        if self.payload is None:
            return 0.0, False, False
        return self.per_step("payload", lambda: self.payload.contacts(self._finger_shapes()))

    def _finger_shapes(self):
        if not hasattr(self, "_finger_shape_ids"):
            self._finger_shape_ids = frozenset(id(s) for f in self.fingers for s in f.shapes)
        return self._finger_shape_ids

    @property
    def squeeze(self):
        """Mean normal force of a finger on the payload in the last pymunk step, N (0 without payload)."""
        if self.payload is None or not self.time > 0.0:
            return 0.0
        return self._payload_contacts()[0] / (self._last_dt * len(self.fingers))

    @property
    def payload_position(self):
        """Payload centre relative to the gripper base, m (None without payload)."""
        if self.payload is None:
            return None
        p, b = self.payload.reference.position, self.base.position
        return (p[0] - b[0], p[1] - b[1])

    def mark_slip_reference(self):
        """Remember the payload's position relative to the base; slip is measured from here."""
        self._slip_ref = self.payload_position

    @property
    def slip(self):
        """Drop of the payload relative to the base since mark_slip_reference(), m (0 before)."""
        if self._slip_ref is None or self.payload is None:
            return 0.0
        return float(self._slip_ref[1] - self.payload_position[1])

    def touching_mirror(self):
        """Whether the ribbon touches the other finger (its mirror plane when mirrored)."""
        def compute():
            touching = [False]
            if self.mirrored:          # the mirror plane is the base's only shape: its contacts are the pads'
                self.base.each_arbiter(lambda arb: touching.__setitem__(0, True))
                return touching[0]
            if len(self.fingers) == 1:
                return False
            other = {id(s) for s in self.fingers[1].shapes}

            def check(arb):
                a, b = arb.shapes
                touching[0] = touching[0] or id(a) in other or id(b) in other
            for f in self.fingers[0].shapes:
                f.body.each_arbiter(check)
                if touching[0]:
                    break
            return touching[0]
        return self.per_step("fingers", compute)

    def pads_touch(self):
        """Whether a finger's pad touches the other finger (or its mirror plane) or the payload now."""
        return self._payload_contacts()[1] or self.touching_mirror()

    @property
    def payload_held(self):
        """Whether the payload is off the table and touched by a finger's pad (the payload's own rule if it has one)."""
        if self.payload is None:
            return False
        _, touched, on_table = self._payload_contacts()
        rule = getattr(self.payload, "held", None)
        return rule(self) if rule is not None else touched and not on_table

    def payload_on_table(self):
        """Whether the payload touches the table."""
        return self._payload_contacts()[2]

    # ---- energy --------------------------------------------------------------------------------------------------
    def elastic_energy(self):
        return sum(self.geom.elastic_energy(f.theta()) for f in self.fingers)

    def kinetic_energy(self):
        return sum(f.kinetic_energy() for f in self.fingers) + self._payload_ke()

    def _payload_ke(self):
        if self.payload is None:
            return 0.0
        return sum(0.5 * b.mass * (b.velocity[0] ** 2 + b.velocity[1] ** 2) + 0.5 * b.moment * b.angular_velocity ** 2
                   for b in self.payload.bodies)

    def energy(self):
        """Elastic plus kinetic energy of everything simulated, J."""
        return self.elastic_energy() + self.kinetic_energy()

    # ---- stepping ------------------------------------------------------------------------------------------------
    def stable_step(self):
        """The largest stable pymunk step: step_safety / omega_max, s."""
        return self.dt_stable

    def lift(self, speed):
        """Move the gripper base up at ``speed`` (m/s; 0 stops it)."""
        self.base.velocity = (0.0, float(speed))
        self._changed()

    def step(self, h, force_fn):
        """Advance by h (s) in sub-steps no longer than the chain's step; force_fn(w, w_dot) -> push (N, along +w),
        called once per finger and sub-step with that finger's own middle deflection and rate."""
        self._advance(h, force_fn, (0.0,) * 7, 0.0)

    def step_units(self, h, close_k, close_s_free, close_rest, release_k, release_s_free, release_rest, motor_force,
                   close_s_rate=0.0):
        """Advance by h (s) with each finger's middle pushed by the bending units and the motor (the fast path).

        The push on a finger whose middle is at w (m) is the unilateral law of ``plant_models.chamber``,

            F(w) = k_r max(s_r - (w - w_r), 0) - k_c max(s_c - (w_c - w), 0) - motor_force     (N, along +w)

        with each unit's tip stiffness k (N/m; 0 for no unit), free deflection s = A p_gauge / k (m) and rest
        point w_c, w_r (m, in w): the closing unit (``close_*``) pushes toward -w, the release unit toward +w;
        ``motor_force`` (N, > 0 closes). The numbers hold for the whole step, but for the closing unit's free
        deflection, which moves at ``close_s_rate`` (m/s: a drive's tip, ``plant_models.drive``). The law is
        evaluated inline every sub-step, with no Python call per sub-step: the same physics as ``step(h, law)``
        with that law.
        """
        self._advance(h, None, (close_k, close_s_free, close_rest, release_k, release_s_free, release_rest,
                                motor_force), close_s_rate)

    def _advance(self, h, force_fn, units, close_s_rate):
        """The sub-step loop of step() and step_units(): force_fn(w, w_dot), or the unit law's numbers if None."""
        n = max(1, math.ceil(h / self.dt - 1e-9))
        dt = h / n
        self._last_dt = dt
        # Tunnelling: shapes approaching each other by more than the sum of their radii in one step can pass through
        # each other; for two pads (or a pad and its mirror plane) that is a point moving more than one pad radius
        # per step. Every sub-step checks the middle (the fastest point of a snapping ribbon); the end of the outer
        # step checks every segment's fastest point.
        limit = self._min_radius / dt
        self._descend_step()
        pulled, pull_force = self._pull_step()
        self._changed()
        if force_fn is None and self.access.compiled:
            work = self._substeps_compiled(n, dt, limit, units, close_s_rate * dt, pulled, pull_force)
        else:
            work = self._substeps_python(n, dt, limit, force_fn, units, close_s_rate * dt, pulled, pull_force)
        self.time += h
        self._work += work * dt
        if pulled:
            self._work += pull_force * len(pulled) * abs(self._pull_height()[1]) * h
        if self.time < self._next_check - 1e-12:
            return
        self._next_check = self.time + self.chain.check_interval
        ke = 0.0
        for f in self.fingers:
            ke_f, v = f.motion()
            ke += ke_f
            if not v < limit:
                self._tunnel(v, dt)
        self._check_energy(ke + self._payload_ke())

    def _substeps_python(self, n, dt, limit, force_fn, units, dsc, pulled, pull_force):
        """The sub-step loop in Python: force_fn(w, w_dot), or the units' law if None; returns the summed |F w_dot|
        (N m/s). ``chipmunk.substeps`` is the same loop compiled."""
        (bx, by), (bvx, bvy) = self.base.position, self.base.velocity
        kc, sc, wc, kr, sr, wr, motor = units
        acc = self.access
        get_p, get_q, get_v, get_om = acc.position, acc.rotation, acc.velocity, acc.angular_velocity
        set_f, set_t = acc.set_force, acc.set_torque
        raw_step, raw_space = acc.space_step
        hot = [(f.mid_handle,) + f.hot for f in self.fingers]
        work = 0.0
        for k in range(n):
            for ph in pulled:                               # the pull test's share on each pulled body, downward
                set_f(ph, (0.0, -pull_force))
            for ptr, ha, nx, ny, px, py in hot:
                # Finger.middle(), inlined
                p, q, v, om = get_p(ptr), get_q(ptr), get_v(ptr), get_om(ptr)
                rx, ry = ha * q.x, ha * q.y
                w = (p.x + rx - bx - px) * nx + (p.y + ry - by - py) * ny
                wd = (v.x - om * ry - bvx) * nx + (v.y + om * rx - bvy) * ny
                if not abs(wd) < limit:
                    self.time += k * dt
                    self._tunnel(abs(wd), dt)
                if force_fn is None:
                    F = kr * max(sr - (w - wr), 0.0) - kc * max(sc + k * dsc - (wc - w), 0.0) - motor
                else:
                    F = force_fn(w, wd)
                fx, fy = F * nx, F * ny                     # at the middle node: force and its torque on the body
                set_f(ptr, (fx, fy))
                set_t(ptr, rx * fy - ry * fx)
                work += abs(F * wd)
            if k == 0:
                self.space.step(dt)                         # pymunk's bookkeeping of changes made between steps
            else:
                raw_step(raw_space, dt)
            bx, by = bx + bvx * dt, by + bvy * dt           # a kinematic body moves by v dt per step
        return work

    def _substeps_compiled(self, n, dt, limit, units, dsc, pulled, pull_force):
        """The units' sub-step loop as one call of ``chipmunk.substeps``. Where pymunk has bookkeeping to do (a body
        added since the last step: it checks masses; objects added or removed in a callback), its ``Space.step``
        takes the first sub-step."""
        substeps = chipmunk.substeps          # an attribute read: tests swap in its Python function
        k = self._kernel_args
        if k is None:
            acc = self.access
            k = self._kernel_args = {
                "bodies": np.array([acc.address(f.mid_handle) for f in self.fingers], dtype=np.int64),
                "hot": np.array([f.hot for f in self.fingers], dtype=float),
                "pulled": np.array([] if self.pull is None else [acc.address(h) for h in self.pull.bodies],
                                   dtype=np.int64),
                "none": np.zeros(0, dtype=np.int64), "units": np.zeros(7),
                "base": acc.address(acc.handle(self.base)), "middles": np.zeros((len(self.fingers), 4))}
        k["units"][:] = units
        args = (dt, k["bodies"], k["hot"], k["pulled"] if pulled else k["none"], pull_force, k["units"], dsc, limit)
        tail = self.access.step_addresses + (k["base"], k["middles"])
        sp, work, k_first, tunnel = self.space, 0.0, 0, -1
        if any(getattr(sp, name, None) for name in _PYMUNK_PENDING):
            work, tunnel, speed, _ = substeps(0, 1, *args, work, False, *tail)
            if tunnel < 0:
                sp.step(dt)
            k_first = 1
        if tunnel < 0:
            work, tunnel, speed, base_x = substeps(k_first, n, *args, work, True, *tail)
        if tunnel >= 0:
            self.time += tunnel * dt
            self._tunnel(speed, dt)
        rows = k["middles"].tolist()
        self._cache["ws"] = (self._stamp, [(w, wd) for w, wd, _, _ in rows])
        self._cache["gap"] = (self._stamp, self._gap_of([(x, y) for _, _, x, y in rows], base_x))
        return work

    def _descend_step(self):
        """The base's descent (``descend``): moving down during it, stopped at its end."""
        if self.descend is None:
            return
        v = self.descend.velocity(self.time)
        if v is not None and not self._descending:
            self.base.velocity, self._descending = (0.0, v), True
        elif v is None and self._descending:
            self.base.velocity, self._descending = (0.0, 0.0), False

    def _pull_step(self):
        """The pull test for the step that starts now: (handles of the pulled bodies, force on each in N)."""
        if self.pull is None:
            return (), 0.0
        self.pull.advance(self.time, self._pull_height()[0], lambda: self.payload_held)
        if not self.pull.force:
            return (), 0.0
        return self.pull.bodies, self.pull.force / len(self.pull.bodies)

    def _pull_height(self):
        """(mean height of the pulled bodies above the base in m, their mean vertical speed relative to it in m/s)."""
        acc, by, bvy = self.access, self.base.position.y, self.base.velocity.y
        ys = [(acc.position(h).y - by, acc.velocity(h).y - bvy) for h in self.pull.bodies]
        return sum(y for y, _ in ys) / len(ys), sum(v for _, v in ys) / len(ys)

    @property
    def pull_force(self):
        """The pull test's force now, N (0 without a pull test, before it starts and after the pull-out)."""
        return 0.0 if self.pull is None else self.pull.force

    @property
    def pull_out(self):
        """The pull-out force, N, once the payload has slipped under the pull test (None before or without one)."""
        return None if self.pull is None else self.pull.pull_out

    def _tunnel(self, v, dt):
        raise PlantNumericalError(
            f"pymunk fingers tunnel at t = {self.time:.6f} s: a point moves {v:.3g} m/s, {v * dt * 1e3:.3g} mm per"
            f" step against a {self._min_radius * 1e3:.3g} mm contact radius; use a step below {dt:.3g} s")

    def _check_energy(self, kinetic):
        E = self.elastic_energy() + kinetic
        bound = self.chain.energy_limit * (self._energy0 + self._work + self._lift_work() + 1e-3)
        if not (math.isfinite(E) and E < bound):
            raise PlantNumericalError(f"pymunk fingers blew up at t = {self.time:.6f} s: energy {E:.4g} J > "
                                      f"{bound:.4g} J (step {self._last_dt:.3g} s, stable up to "
                                      f"{self.dt_stable:.3g} s)")

    def _lift_work(self):
        if self.payload is None:
            return 0.0
        return self.payload.mass * self.chain.gravity * max(0.0, self.base.position[1])

    # ---- state ---------------------------------------------------------------------------------------------------
    def _all_bodies(self):
        bodies = [self.base] + [b for f in self.fingers for b in f.bodies]
        if self.payload is not None:
            bodies.extend(self.payload.bodies)
        return bodies

    def get_state(self):
        """Whole state: every body's position, angle and velocities, plus time and counters (a numpy array copy)."""
        rows = [(b.position[0], b.position[1], b.angle, b.velocity[0], b.velocity[1], b.angular_velocity)
                for b in self._all_bodies()]
        extra = [self.time, self._work, np.nan if self._slip_ref is None else self._slip_ref[1],
                 np.nan if self._slip_ref is None else self._slip_ref[0]]
        return np.concatenate([np.array(rows, dtype=float).ravel(), extra])

    def set_state(self, state):
        bodies = self._all_bodies()
        rows = np.asarray(state[:6 * len(bodies)], dtype=float).reshape(len(bodies), 6)
        for b, (x, y, ang, vx, vy, om) in zip(bodies, rows):
            b.position = (x, y)
            b.angle = ang
            b.velocity = (vx, vy)
            b.angular_velocity = om
        self.time, self._work, sy, sx = (float(v) for v in state[6 * len(bodies):])
        self._next_check = self.time
        self._slip_ref = None if math.isnan(sy) else (sx, sy)
        for b in bodies:
            self.space.reindex_shapes_for_body(b)
        self._changed()


# ---- push protocols ------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PusherProtocol:
    """A position-controlled pusher (the motor version's servo) driving the middle toward closed at constant speed.

    Contact is one-sided: the pusher only pushes (stiff spring-damper while it overlaps the ribbon). Defaults:
    AX-12A servo at its no-load 59 rev/min (paper III.B) on a 15 mm horn (assumed) -> 0.093 m/s.
    """

    speed: float = 59.0 / 60.0 * 2.0 * math.pi * 0.015     # m/s
    stiffness: float = 5000.0      # N/m (assumed: horn + ribbon pad, >> the ribbon's ~30 N/m at the middle)
    damping: float = 2.0           # N s/m (assumed: about critical for the middle's effective mass on the contact)
    start_gap: float = 0.0         # pusher starts this far from the open middle, m
    t_max: float = 1.0             # give up after this long, s

    def force(self, t, w, w_dot, w_start):
        """Push on the ribbon (N along +w, <= 0) for pusher position w_start - start_gap - speed t."""
        pen = w - (w_start - self.start_gap - self.speed * t)
        if pen <= 0.0:
            return 0.0
        return min(0.0, -self.stiffness * pen - self.damping * (w_dot + self.speed))


@dataclass(frozen=True)
class SnapResult:
    """A pushed snap of one mirrored finger. Times in s from the start of the push: ``t_onset`` the finger leaves the
    open well (a force above the snap force: at once, t = 0; a pusher: when the ribbon runs ahead of it);
    ``t_closed`` its pad first touches the other finger (the mirror plane)."""

    t_onset: float
    t_closed: float
    push_force_max: float           # largest push, N (magnitude)
    gap_open: float                 # m
    t: np.ndarray
    w: np.ndarray
    gap: np.ndarray

    @property
    def duration(self):
        return self.t_closed - self.t_onset


def _snap_run(ribbon, chain, advance, t_max, record_every, onset):
    """Step a mirrored finger by advance(fingers, h) -> push (N) until its pad touches the mirror plane."""
    fingers = PymunkFingers(ribbon, chain, mirror=True)
    ts, ws, gaps = [0.0], [fingers.w], [fingers.gap]
    gap_open, f_max = fingers.gap, 0.0
    t_onset = None
    while fingers.time < t_max:
        F = advance(fingers, record_every)
        ts.append(fingers.time); ws.append(fingers.w); gaps.append(fingers.gap)
        f_max = max(f_max, abs(F))
        t_onset = onset(t_onset, fingers, F)
        if fingers.touching_mirror():
            return SnapResult(fingers.time if t_onset is None else t_onset, fingers.time, f_max, gap_open,
                              np.array(ts), np.array(ws), np.array(gaps))
    raise PlantNumericalError(f"snap: the finger did not close within t_max = {t_max} s")


def _law_advance(law):
    """advance(fingers, h) for a push law(fingers, w, w_dot) called every sub-step; returns the last push."""
    def advance(fingers, h):
        last = [0.0]

        def force(w, wd):
            last[0] = law(fingers, w, wd)
            return last[0]
        fingers.step(h, force)
        return last[0]
    return advance


def force_snap(ribbon: RibbonParams, chain: ChainParams = ChainParams(), push=None, push_factor=1.5, t_max=0.5,
               record_every=1e-4):
    """Push the open, resting finger's middle with a constant force from t = 0 until it touches the other finger.

    ``push``: force magnitude (N); default ``push_factor`` x the planar-theory snap force (ribbon.snap_force).
    """
    from plant_models.ribbon import snap_force
    F = -(push if push is not None else push_factor * snap_force(ribbon))

    if -F <= ChainGeometry(ribbon, chain).snap_point()[0]:
        raise ModelConfigError(f"force_snap push = {-F:.4g} N: must exceed the chain's snap force")
    return _snap_run(ribbon, chain, _law_advance(lambda f, w, wd: F), t_max, record_every,
                     lambda t_on, fingers, F: 0.0)


def pusher_snap(ribbon: RibbonParams, chain: ChainParams = ChainParams(), pusher: PusherProtocol = PusherProtocol(),
                record_every=1e-4):
    """Drive the middle with a position-controlled ``pusher``; onset is when the ribbon leaves it."""
    w_start = ChainGeometry(ribbon, chain).open_state()[0]
    w_start = ChainGeometry(ribbon, chain).middle(w_start)
    state = {"touching": False}

    def onset(t_on, fingers, F):
        if F < 0.0:
            state["touching"] = True
            return None
        return fingers.time if t_on is None and state["touching"] else t_on
    return _snap_run(ribbon, chain, _law_advance(lambda f, w, wd: pusher.force(f.time, w, wd, w_start)),
                     pusher.t_max, record_every, onset)


def drive_snap(ribbon: RibbonParams, chain: ChainParams = ChainParams(), drive=None, t_max=1.0,
               record_every=2.5e-4):
    """Close the resting open finger with the servo's crank (``plant_models.drive.CrankDrive``; default: the
    AX-12A on its 50 mm crank from t = 0), the way ``scenes/motor_snap.toml`` does: onset when the middle passes
    the chain's fold (the summary's leaving the open well), closed when its pad first touches the other finger."""
    from plant_models.drive import CrankDrive, DriveState
    state = DriveState(drive or CrankDrive())
    w_fold = ChainGeometry(ribbon, chain).snap_point()[1]

    def advance(f, h):
        k, s_free, rate = state.unit(f.time, h, f.w, f.w_open)
        f.step_units(h, k, s_free, f.w_open, 0.0, 0.0, 0.0, 0.0, close_s_rate=rate)
        return state.force
    return _snap_run(ribbon, chain, advance, t_max, record_every,
                     lambda t_on, f, F: f.time if t_on is None and f.w < w_fold else t_on)
