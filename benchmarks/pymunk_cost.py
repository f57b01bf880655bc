"""What the pymunk fingers cost, measured side by side in one run.

1. ``hcm run scenes/pneumatic_pick_tape.toml`` as of the baseline (the user's whole command, the same scene file for
   both) from a baseline revision and from this tree, alternating, ``--repeat`` times each: median wall and CPU time
   of the command and the summary's own ``run.wall_time_s`` / ``cpu_time_s`` (the simulation), their ratios, and
   how far the physics moved (largest difference of every recorded column and of every summary number but the
   timings). The baseline is exported with ``git archive``
   into a temporary directory and run from there (default: the commit before the step_units fast path).
2. One finger (mirrored), pushed through a snap: CPU seconds per simulated second through ``step(h, force_fn)``
   (a Python law called every sub-step), through ``step_units`` (the bending units' law inlined), and the bare
   ``space.step`` loop of the same chain, with their ratios. Target (issue 3): at most 0.3 s per simulated second at
   N = 16 (the pneumatic ribbon). Also: the motor ribbon and the pneumatic ribbon with the dome's 11x rigidity
   (the former tape-roll what-if: stiffer, so a 3.3x smaller step; a grasp simulates two fingers).

    python benchmarks/pymunk_cost.py [--repeat 3] [--baseline REV] [--profile] [--sim-time 0.2] [--skip-scene]

``--profile`` runs each command once more under cProfile and prints its ten largest self times.
"""

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from orphans import children_cpu
from plant_models.grasp import RIBBON_PNEUMATIC_DOME
from plant_models.pymunk_finger import ChainParams, PymunkFingers
from plant_models.ribbon import RIBBON_MOTOR, RIBBON_PNEUMATIC

ROOT = Path(__file__).resolve().parents[1]
SCENE = "scenes/pneumatic_pick_tape.toml"
BASELINE = "5b14623"            # main with the plant core (issue 8), before the step_units fast path and the one-pass
                                # contact outputs (414fb2b: the same before the plant core)
TARGET_N16 = 0.3


# ---- 1. the scene, baseline against this tree -------------------------------------------------------------------

def export(rev, into):
    """The tree of ``rev`` (git archive) in directory ``into``."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return Path(into)


def run_scene(tree, scene, out, profile=None):
    """`hcm run scene` from ``tree`` (its own code first on the path): ((wall s, CPU s) of the command, summary,
    columns). CPU seconds are the fairer figure on a loaded machine: wall time there is mostly waiting."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable] + (["-m", "cProfile", "-o", str(profile)] if profile else []) + [
        "-m", "cosim.cli", "run", str(scene), "--out", str(out), "--no-progress"]
    t0, c0 = time.perf_counter(), children_cpu()
    subprocess.run(cmd, cwd=tree, env=env, check=True, capture_output=True)
    wall = (time.perf_counter() - t0, children_cpu() - c0)
    summary = json.loads((out / "summary.json").read_text())
    with open(out / "timeseries.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    columns = {name: [float(r[i]) for r in rows[1:]] for i, name in enumerate(rows[0])}
    return wall, summary, columns


def numbers(d, prefix=""):
    """Flatten a summary into {path: number}, leaving out the run's timings."""
    out = {}
    for k, v in d.items():
        path = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(numbers(v, path))
        elif isinstance(v, (int, float)) and not isinstance(v, bool) and not path.startswith("run."):
            out[path] = float(v)
    return out


def physics_change(base, new):
    """(largest |difference| over the recorded columns and its column, the summary numbers that differ)."""
    (_, s0, c0), (_, s1, c1) = base, new
    worst, where = 0.0, None
    for name in c0.keys() & c1.keys():
        if len(c0[name]) != len(c1[name]):
            return float("inf"), name, {}
        d = max((abs(a - b) for a, b in zip(c0[name], c1[name])), default=0.0)
        if d > worst:
            worst, where = d, name
    n0, n1 = numbers(s0), numbers(s1)
    differ = {k: (n0[k], n1.get(k)) for k in n0 if n1.get(k) != n0[k]}
    return worst, where, differ


def top_self_times(profile, n=10):
    import pstats
    stats = pstats.Stats(str(profile))
    total = sum(v[2] for v in stats.stats.values())
    rows = sorted(stats.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:n]
    return total, [(f"{Path(f).name}:{line}({fn})", tt, 100.0 * tt / total) for (f, line, fn), (_, _, tt, _, _)
                   in rows]


def scene_side_by_side(rev, repeat, profile):
    with tempfile.TemporaryDirectory(prefix="hcm-bench-") as tmp:
        tmp = Path(tmp)
        (tmp / "base").mkdir()
        trees = {"baseline " + rev: export(rev, tmp / "base"), "this tree": ROOT}
        scene = tmp / "base" / SCENE                    # the baseline's scene file, run by both: the same physics
        runs = {name: [] for name in trees}
        for i in range(repeat):                         # alternate, so that machine load hits both alike
            for name, tree in trees.items():
                runs[name].append(run_scene(tree, scene, tmp / f"out-{i}-{name.split()[0]}"))
        print(f"`hcm run {SCENE}` (the file as of {rev}), median of {repeat} alternating runs each:\n")
        print("| code | whole command, wall [s] | its CPU [s] | simulation, wall (run.wall_time_s) [s] | "
              "its CPU (run.cpu_time_s) [s] |")
        print("|---|---|---|---|---|")
        med = {}
        for name, rs in runs.items():
            row = (statistics.median(r[0][0] for r in rs), statistics.median(r[0][1] for r in rs),
                   statistics.median(r[1]["run"]["wall_time_s"] for r in rs),
                   statistics.median(r[1]["run"]["cpu_time_s"] for r in rs))
            med[name] = row
            print(f"| {name} | " + " | ".join(f"{v:.2f}" for v in row) + " |")
        b, n = med.values()
        print(f"\nratio this tree / baseline: whole command {n[0] / b[0]:.2f} wall, {n[1] / b[1]:.2f} CPU; "
              f"simulation {n[2] / b[2]:.2f} wall, {n[3] / b[3]:.2f} CPU; load average now {os.getloadavg()[0]:.1f} "
              f"on {os.cpu_count()} cores")
        worst, where, differ = physics_change(*(rs[0] for rs in runs.values()))
        print(f"physics: largest difference over the recorded columns {worst:.3g} (in {where}); "
              f"summary numbers that differ (timings aside): {differ or 'none'}")
        if profile:
            for name, tree in trees.items():
                prof = tmp / f"{name.split()[0]}.prof"
                run_scene(tree, scene, tmp / f"prof-{name.split()[0]}", profile=prof)
                total, rows = top_self_times(prof)
                print(f"\ncProfile, {name} ({total:.2f} s of self time under the profiler):")
                for label, tt, pct in rows:
                    print(f"  {pct:5.1f} %  {tt:6.2f} s  {label}")


# ---- 2. one finger through a snap ---------------------------------------------------------------------------------

def cpu_per_sim_s(fingers, advance, sim_time, outer_step=1e-3):
    t0 = time.process_time()
    while fingers.time < sim_time - 1e-12:
        advance(fingers, outer_step)
    return (time.process_time() - t0) / fingers.time


def finger_costs(ribbon, N, sim_time):
    """(dt, CPU s/s through step(h, law), through step_units, bare space.step) for a constant push of 1.5 F_snap."""
    make = lambda: PymunkFingers(ribbon, ChainParams(N=N), mirror=True)
    F = -1.5 * make().geom.snap_point()[0]
    law = cpu_per_sim_s(make(), lambda f, h: f.step(h, lambda w, wd: F), sim_time)
    units = cpu_per_sim_s(make(), lambda f, h: f.step_units(h, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -F), sim_time)
    bare = make()
    steps = round(sim_time / bare.dt)
    t0 = time.process_time()
    for _ in range(steps):
        bare.space.step(bare.dt)
    return bare.dt, law, units, (time.process_time() - t0) / (steps * bare.dt)


def finger_table(sim_time):
    print("\n| ribbon | N | dt [s] | step(h, law) CPU s / sim s | step_units | bare pymunk `space.step` | "
          "law / bare | units / bare |")
    print("|---|---|---|---|---|---|---|---|")
    for name, ribbon in (("pneumatic", RIBBON_PNEUMATIC), ("motor", RIBBON_MOTOR), ("dome 11x", RIBBON_PNEUMATIC_DOME)):
        for N in (16, 32):
            dt, law, units, bare = finger_costs(ribbon, N, sim_time)
            print(f"| {name} | {N} | {dt:.3g} | {law:.3f} | {units:.3f} | {bare:.3f} | {law / bare:.2f} | "
                  f"{units / bare:.2f} |")
            if name == "pneumatic" and N == 16:
                verdict = "meets" if units <= TARGET_N16 else "MISSES"
                print(f"| target <= {TARGET_N16} s/s at N = 16 | | | | {verdict} | | | |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs of the scene per code version")
    ap.add_argument("--baseline", default=BASELINE, help="git revision to compare against")
    ap.add_argument("--profile", action="store_true", help="also profile one run of each with cProfile")
    ap.add_argument("--sim-time", type=float, default=0.2, help="simulated seconds per finger case")
    ap.add_argument("--skip-scene", action="store_true", help="only the one-finger table")
    args = ap.parse_args()
    if not args.skip_scene:
        scene_side_by_side(args.baseline, args.repeat, args.profile)
    finger_table(args.sim_time)


if __name__ == "__main__":
    main()
