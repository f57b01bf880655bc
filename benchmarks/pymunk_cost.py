"""CPU seconds per simulated second of one pymunk finger (mirrored) at N = 16 and N = 32, at their stable steps.

Measures, in one run, the finger pushed through a snap by a constant force (the stepping path that the pneumatic plant
uses: force_fn called every sub-step, checks on) and the bare ``space.step`` loop of the same chain, and prints both
with their ratio. Target (issue 3): at most 0.3 s per simulated second at N = 16 (the pneumatic ribbon). Also printed: the motor
ribbon and the pneumatic ribbon with the dome's 11x rigidity (which the tape-roll grasp uses; stiffer, so a 3.3x
smaller step; a grasp simulates two fingers, twice the cost).

    python benchmarks/pymunk_cost.py [--sim-time 0.2]
"""

import argparse
import time

from plant_models.grasp import RIBBON_PNEUMATIC_DOME
from plant_models.pymunk_finger import ChainParams, PymunkFingers
from plant_models.ribbon import RIBBON_MOTOR, RIBBON_PNEUMATIC

TARGET_N16 = 0.3


def cost(ribbon, N, sim_time, outer_step=1e-3):
    f = PymunkFingers(ribbon, ChainParams(N=N), mirror=True)
    F = -1.5 * f.geom.snap_point()[0]
    t0 = time.process_time()
    while f.time < sim_time - 1e-12:
        f.step(outer_step, lambda w, wd: F)
    full = (time.process_time() - t0) / f.time
    bare = PymunkFingers(ribbon, ChainParams(N=N), mirror=True)
    steps = round(sim_time / bare.dt)
    t0 = time.process_time()
    for _ in range(steps):
        bare.space.step(bare.dt)
    return f.dt, full, (time.process_time() - t0) / (steps * bare.dt)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-time", type=float, default=0.2, help="simulated seconds per case")
    args = ap.parse_args()
    print(f"{'ribbon':10s} {'N':>3s} {'dt [s]':>9s} {'CPU s / sim s':>14s} {'bare pymunk':>12s} {'ratio':>6s}")
    for name, ribbon in (("pneumatic", RIBBON_PNEUMATIC), ("motor", RIBBON_MOTOR), ("dome 11x", RIBBON_PNEUMATIC_DOME)):
        for N in (16, 32):
            dt, full, bare = cost(ribbon, N, args.sim_time)
            print(f"{name:10s} {N:3d} {dt:9.3g} {full:14.3f} {bare:12.3f} {full / bare:6.2f}")
            if name == "pneumatic" and N == 16:
                verdict = "meets" if full <= TARGET_N16 else "MISSES"
                print(f"{'':10s} target <= {TARGET_N16} s/s at N = 16: {verdict}")


if __name__ == "__main__":
    main()
