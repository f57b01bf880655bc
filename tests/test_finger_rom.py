"""Reduced-order finger: two equilibria, snap force against planar buckled-beam theory, energy conservation."""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_models import jit, lumped
from plant_models.finger_rom import FingerParams, RomFinger
from plant_models.gripper import GripperParams
from plant_models.ribbon import RIBBON_MOTOR, RIBBON_PNEUMATIC, energy_barrier, open_deflection, snap_force


def finger_ode(f, F=0.0):
    def rhs(t, y):
        a1, a2, _ = f.accelerations(y[0], y[1], y[2], y[3], F)
        return [y[2], y[3], a1, a2]
    return rhs


@pytest.mark.parametrize("ribbon", [RIBBON_PNEUMATIC, RIBBON_MOTOR])
def test_two_stable_equilibria(ribbon):
    f = RomFinger(FingerParams(ribbon=replace(ribbon, L_f=1.0)))   # fingers far apart: no pad contact
    for w in (f.q1_open, -f.q1_open):
        a1, a2, (J1, J2) = f.accelerations(w, 0.0, 0.0, 0.0, 0.0)
        assert abs(a1) < 1e-9 and abs(a2) < 1e-9
        K = -np.array([[J1[0], J1[1]], [J2[0], J2[1]]])     # stiffness / mass
        assert np.all(np.linalg.eigvals(K).real > 0)          # stable: both modes have positive stiffness
    # the extensible buckled amplitude sits just inside the inextensible one, by the axial strain P1 / EA
    assert f.q1_open == pytest.approx(open_deflection(ribbon), rel=2 * f.P[0] / ribbon.EA * ribbon.length / ribbon.D)


@pytest.mark.parametrize("ribbon", [RIBBON_PNEUMATIC, RIBBON_MOTOR, replace(RIBBON_PNEUMATIC, D=0.04)])
def test_fold_force_tends_to_planar_theory_as_the_imperfection_vanishes(ribbon):
    """F_snap = pi (P2 - P1) sqrt(D / L) (inextensible); the imperfect fold lies below, converging as e -> 0."""
    theory = snap_force(ribbon)
    folds = [RomFinger(FingerParams(ribbon=ribbon, load_offset=e)).fold()[0] for e in (1e-2, 1e-3, 1e-4, 1e-5)]
    assert all(a < b for a, b in zip(folds, folds[1:]))          # less imperfection, higher fold
    assert folds[-1] == pytest.approx(theory, rel=3e-3)
    assert all(F < theory * (1 + 1e-4) for F in folds)


def test_the_fold_scales_with_the_modulus_down_to_subnormal_buckling_loads():
    # Every force of the linear-elastic ribbon is proportional to E and the fold's deflection is independent of it.
    # At E = 1e-304 Pa (a scene's youngs_modulus_MPa = 1e-310, which the scene accepts) P1 and P2 are subnormal:
    # (P2 - P1) * 1e-14 rounds away and the fold's first samples fell onto P2, where q2/q1 is unbounded (numpy warned
    # of a division by zero). The fold is the same there, with no warning.
    import warnings

    E = RIBBON_PNEUMATIC.E
    F, q1 = RomFinger(FingerParams()).fold()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        F_tiny, q1_tiny = RomFinger(FingerParams(ribbon=replace(RIBBON_PNEUMATIC, E=1e-304))).fold()
    assert q1_tiny == pytest.approx(q1, rel=1e-9)
    assert F_tiny / 1e-304 == pytest.approx(F / E, rel=1e-6)


def test_barrier_is_planar_theory():
    """Energy of the saddle (N = P2, middle at 0) above the open well: (P2 - P1) D minus the stretch correction."""
    f = RomFinger(FingerParams())
    q2_saddle = math.sqrt(2 * (f.r.D - f.P[1] / f.kax) / f.b[1])
    barrier = f.elastic_energy(0.0, q2_saddle) - f.elastic_energy(f.q1_open, 0.0)
    assert barrier == pytest.approx(energy_barrier(f.r), rel=1e-3)


def test_push_above_the_fold_snaps_and_below_does_not():
    f = RomFinger(FingerParams(ribbon=replace(RIBBON_PNEUMATIC, L_f=1.0)))
    F_fold = f.fold()[0]
    y0 = [f.q1_open, 0.0, 0.0, 0.0]
    for factor, snaps in ((1.05, True), (0.95, False)):
        sol = solve_ivp(finger_ode(f, -factor * F_fold), (0, 0.15), y0, method="LSODA", rtol=1e-8, atol=1e-11)
        assert bool(sol.y[0].min() < 0.0) is snaps


def test_energy_is_conserved_without_damping():
    """No internal damping, no air drag, no contact: elastic + kinetic energy is constant through snap-throughs."""
    f = RomFinger(FingerParams(ribbon=replace(RIBBON_PNEUMATIC, L_f=1.0), loss_factor=0.0, drag_coefficient=0.0))
    q2_saddle = math.sqrt(2 * (f.r.D - f.P[1] / f.kax) / f.b[1])
    y0 = [0.0, q2_saddle, 3.0, 0.0]              # at the saddle, moving: above the barrier, it crosses again and again
    E0 = f.elastic_energy(*y0[:2]) + f.kinetic_energy(*y0[2:])
    assert E0 - f.elastic_energy(f.q1_open, 0.0) > energy_barrier(f.r)
    ts = np.linspace(0, 0.1, 400)
    sol = solve_ivp(finger_ode(f), (0, ts[-1]), y0, method="DOP853", rtol=1e-11, atol=1e-14, dense_output=True)
    E = [f.elastic_energy(*sol.sol(t)[:2]) + f.kinetic_energy(*sol.sol(t)[2:]) for t in ts]
    assert np.ptp(sol.sol(ts)[0]) > 1.5 * f.q1_open   # it really went through
    assert max(abs(e - E0) for e in E) < 1e-7 * E0


def test_modal_constants_match_closed_forms():
    f = RomFinger(FingerParams())
    L, r = f.r.length, f.r
    assert f.b[0] == pytest.approx(math.pi ** 2 / (2 * L), rel=1e-6)
    assert f.M[0] == pytest.approx(3 / 8 * r.rho * r.area * L, rel=1e-6)
    assert f.phiF[0] == pytest.approx(1.0, abs=1e-3)


@pytest.mark.skipif(jit.KERNEL != "compiled", reason="the plain-Python path has no compiled kernels")
def test_the_static_reference_runs_no_compiled_kernel(monkeypatch):
    # Its three gaps are one line of arithmetic each: loading the gap kernel's compiled code for them took about a
    # millisecond of every fresh process's first run (docs/numerics.md, "Speed"). The values are the kernel's.
    called = []
    original = jit.Kernel.__call__

    def recording(kernel, *args, **kwargs):
        called.append(kernel.qualified_name)
        return original(kernel, *args, **kwargs)
    finger = RomFinger(FingerParams())
    monkeypatch.setattr(jit.Kernel, "__call__", recording)
    ref = finger.reference(GripperParams())
    monkeypatch.undo()
    assert called == []
    assert ref.gap_open == lumped.gap(finger.q1_open, finger._prm)
    assert ref.gap_leave == pytest.approx(lumped.gap(ref.w_leave, finger._prm), rel=1e-15)
