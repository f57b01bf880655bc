"""Convergence of the pymunk finger chain in N, beside planar buckled-beam theory (the reduced-order relations).

For N = 8, 16, 32, 64 (pneumatic ribbon, t = 0.381 mm, D = 20 mm, clamped): the open middle deflection w0, the
static snap force (limit point of the open well under a middle push, from the chain's statics), the energy barrier
(work of that push from the open state to the saddle at w = 0), the highest mode and the stable step, and the
pymunk snap time under one fixed push: a constant 1.5 x the planar-theory snap force from t = 0, mirrored finger,
gravity on; time from t = 0 until the middle passes w = 0 and until the pads first touch their mirror image.
Prints a markdown table (docs/pymunk_finger.md holds its output).

    python benchmarks/finger_convergence.py [--ribbon pneumatic|motor]
"""

import argparse

import numpy as np

from plant_models.pymunk_finger import ChainGeometry, ChainParams, PymunkFingers
from plant_models.ribbon import RIBBON_MOTOR, RIBBON_PNEUMATIC, energy_barrier, open_deflection, snap_force


def chain_statics(ribbon, N):
    g = ChainGeometry(ribbon, ChainParams(N=N))
    th0, lam = g.open_state()
    w0 = g.middle(th0)
    Fs, _ = g.snap_point(samples=200 if N <= 32 else 400)
    ws = np.linspace(w0, 0.0, 400)
    F, _ = g.force_path(ws, th0)
    barrier = float(np.trapezoid(F, ws))               # push (negative) times travel (negative): work done, J
    om = g.modes(th0, lam)
    return w0, Fs, barrier, om[-1], 0.5 / om[-1]


def snap_times(ribbon, N, force, t_max=0.3):
    f = PymunkFingers(ribbon, ChainParams(N=N), mirror=True)
    t_zero = None
    while f.time < t_max:
        f.step(1e-4, lambda w, wd: force)
        if t_zero is None and f.w < 0.0:
            t_zero = f.time
        if f.touching_mirror():
            return t_zero, f.time
    return t_zero, None


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ribbon", choices=("pneumatic", "motor"), default="pneumatic")
    args = ap.parse_args()
    ribbon = RIBBON_PNEUMATIC if args.ribbon == "pneumatic" else RIBBON_MOTOR
    push = -1.5 * snap_force(ribbon)
    print(f"ribbon {args.ribbon}: t = {ribbon.t * 1e3:.3f} mm, D = {ribbon.D * 1e3:.0f} mm, "
          f"tilt = {np.degrees(ribbon.tilt):.0f} deg, push {push:.4f} N")
    print("| N | w0 [mm] | snap force [N] | barrier [mJ] | omega_max [rad/s] | stable dt [s] | "
          "t(w = 0) [ms] | t(pads touch) [ms] |")
    print("|---|---|---|---|---|---|---|---|")
    for N in (8, 16, 32, 64):
        w0, Fs, U, om, dt = chain_statics(ribbon, N)
        t0, tc = snap_times(ribbon, N, push)
        fmt = lambda t: "-" if t is None else f"{t * 1e3:.1f}"
        print(f"| {N} | {w0 * 1e3:.2f} | {Fs:.4f} | {U * 1e3:.3f} | {om:.4g} | {dt:.3g} | {fmt(t0)} | {fmt(tc)} |")
    print(f"| planar theory | {open_deflection(ribbon) * 1e3:.2f} | {snap_force(ribbon):.4f} | "
          f"{energy_barrier(ribbon) * 1e3:.3f} | - | - | - | - |")


if __name__ == "__main__":
    main()
