"""The motor-driven finger's snap time (paper Fig. 3C: 45.8 +- 6.7 ms) under the stated protocol, and its sensitivity.

Stated protocol: the paper's motor finger (t = 0.762 mm, D = 20 mm, 10 deg inward tilt, clamped), mirrored, gravity
on, resting in its open state; a constant push of 1.5 x the planar-theory snap force on the middle from t = 0; the
duration runs from t = 0 (a push above the snap force leaves no open well) until its pad first touches the other
finger. The table then varies one thing at a time. Prints markdown (docs/pymunk_finger.md holds its output).

    python benchmarks/motor_snap.py
"""

from dataclasses import replace

from plant_models.pymunk_finger import ChainParams, PusherProtocol, force_snap, pusher_snap
from plant_models.ribbon import RIBBON_MOTOR

MEASURED, SPREAD = 45.8e-3, 6.7e-3


def row(label, result):
    d = result.duration
    inside = "yes" if abs(d - MEASURED) <= SPREAD else "no"
    print(f"| {label} | {result.t_onset * 1e3:.1f} | {result.t_closed * 1e3:.1f} | {d * 1e3:.1f} | {inside} |")


def main():
    base = ChainParams(N=16)
    print("| case | onset [ms] | pads touch [ms] | duration [ms] | within 45.8 +- 6.7 ms |")
    print("|---|---|---|---|---|")
    row("**stated protocol** (push 1.5 x F_snap, N = 16, imperfection 1e-3 rad)", force_snap(RIBBON_MOTOR, base))
    row("N = 32", force_snap(RIBBON_MOTOR, replace(base, N=32)))
    for k in (1.2, 2.0, 3.0):
        row(f"push {k} x F_snap", force_snap(RIBBON_MOTOR, base, push_factor=k))
    for imp in (3e-4, 3e-3, 1e-2):
        row(f"imperfection {imp:g} rad", force_snap(RIBBON_MOTOR, replace(base, imperfection=imp)))
    row("imperfection seed 1", force_snap(RIBBON_MOTOR, replace(base, seed=1)))
    row("pinned ends", force_snap(RIBBON_MOTOR.with_(ends="pinned"), base))
    row("servo pusher at 0.093 m/s (position-controlled, one-sided)", pusher_snap(RIBBON_MOTOR, base,
                                                                                   PusherProtocol()))


if __name__ == "__main__":
    main()
