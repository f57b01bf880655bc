"""What Chipmunk's solver iterations (``ChainParams.iterations``, 10) buy, measured side by side in one run.

1. Every pymunk scene of ``scenes/`` run in this process at each count of ``--counts`` (default 5, 10 and 20): the
   figures its summary reports (snap duration, the payload's verdict, squeeze and slip, the pull-out force, the
   fabric's outcome), each count's row under the others, so that what a count changes reads at a glance.
2. CPU seconds of a run at the lowest count against the default's, alternating ``--pairs`` times in this process
   on the quick scenes (the fabric's 12-15 s per run left out): the medians and their ratio.

The question it answers: whether the pymunk scenes could run with fewer iterations (about 25 % less CPU at 5) and
report the same physics. A count is "enough" when going higher moves no reported figure by more than the run's
other numerical errors; these scenes set no error estimate of their own but for motor_snap, so the step from 10 to
20 is the yardstick.

    python benchmarks/pymunk_iterations.py [--counts 5 10 20] [--pairs 4] [--skip-fabric]
"""

import argparse
import statistics
import time
from dataclasses import replace
from pathlib import Path

from cosim.run import run_scene
from cosim.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]
QUICK = ("pneumatic_pick_tape", "can_pick_tape", "rigid_hold_coin")
DEFAULT = 10


def pymunk_scenes(skip_fabric):
    """(name, scene) of every scene file of ``scenes/`` whose fingers are pymunk's."""
    scenes = [(p.stem, load_scene(p)) for p in sorted((ROOT / "scenes").glob("*.toml"))]
    return [(n, s) for n, s in scenes if s.finger == "pymunk" and not (skip_fabric and n == "fabric_pick")]


def timed_run(scene, count):
    """(summary, CPU s) of ``scene`` run in this process with ``count`` solver iterations and no error estimate."""
    scene = replace(scene, chain=replace(scene.chain, iterations=count), error_estimate=False)
    cpu = time.process_time()
    summary = run_scene(scene, progress=False).summary
    return summary, time.process_time() - cpu


def figures(summary):
    """The reported figures a solver count could move, for one table row (None where the scene has none)."""
    snap, payload = summary.get("snap") or {}, summary.get("payload") or {}
    hold, fabric = summary.get("hold") or {}, summary.get("fabric") or {}
    return {"snap_ms": snap.get("duration_ms"), "held": payload.get("held"), "squeeze_N": payload.get("squeeze_N"),
            "slip_mm": payload.get("slip_mm"), "pull_out_N": hold.get("pull_out_N"),
            "top_sheet_only": fabric.get("top_sheet_only")}


def _cell(v):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{v:.4g}"


def print_table(counts, skip_fabric):
    print(f"{'scene':22s} {'iterations':>10s} {'CPU s':>7s} " + " ".join(f"{k:>14s}" for k in figures({})))
    for name, scene in pymunk_scenes(skip_fabric):
        for count in counts:
            summary, cpu = timed_run(scene, count)
            row = " ".join(f"{_cell(v):>14s}" for v in figures(summary).values())
            print(f"{name:22s} {count:>10d} {cpu:7.2f} {row}", flush=True)


def cpu_pairs(low, pairs):
    """(scene, median CPU s at ``low``, at the default, ratio) from ``pairs`` alternating runs of each."""
    rows = []
    for name in QUICK:
        scene = load_scene(ROOT / "scenes" / f"{name}.toml")
        runs = {low: [], DEFAULT: []}
        for k in range(pairs):
            for count in ((low, DEFAULT) if k % 2 else (DEFAULT, low)):
                runs[count].append(timed_run(scene, count)[1])
        a, b = statistics.median(runs[low]), statistics.median(runs[DEFAULT])
        rows.append((name, a, b, a / b))
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--counts", type=int, nargs="+", default=[5, DEFAULT, 20])
    ap.add_argument("--pairs", type=int, default=4, help="alternating CPU pairs per quick scene (0: none)")
    ap.add_argument("--skip-fabric", action="store_true", help="leave fabric_pick out of the table (12-25 s a run)")
    args = ap.parse_args()
    print("1. each pymunk scene's reported figures at each solver iteration count (this process, no error estimate)")
    print_table(args.counts, args.skip_fabric)
    low = min(args.counts)
    if args.pairs and low != DEFAULT:
        print(f"\n2. CPU of a run at {low} iterations against {DEFAULT}, {args.pairs} alternating pairs each")
        for name, a, b, ratio in cpu_pairs(low, args.pairs):
            print(f"{name:22s} {low} iterations {a:6.3f} s, {DEFAULT}: {b:6.3f} s (medians): {ratio:.2f}x")


if __name__ == "__main__":
    main()
