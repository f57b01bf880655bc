"""How long `hcm sweep` takes to start its local cluster, side by side: the workers started by forkserver (the
bench's default, cosim/sweep_cluster.py) against dask's own default, spawn; or, with ``--baseline REV``, this
checkout against the commit REV, each with its default start.

Each run is the user's command in a fresh interpreter: a 2x2 sweep of the 0.2 s snap on two workers (the sweep of
tests/test_sweep.py), alternating between the two variants. The CPU is that of every process the command ran, the
forkserver's workers included: they are the server's children, not the command's, and the server outlives the
command by a moment, so this script adopts and reaps the orphans (benchmarks/orphans.py) before it reads
``getrusage(RUSAGE_CHILDREN)``. Each pair's results.csv is compared, but for each sample's wall_s, worker and
finished_utc.

    python benchmarks/sweep_start.py [--repeat 5] [--baseline REV]
"""

import argparse
import csv
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from numerics_helpers import short_snap_scene  # noqa: E402
from orphans import adopt_orphans, children_cpu, reap_orphans  # noqa: E402
from scene_speed import unpack, user_env  # noqa: E402

METHOD = "DASK_DISTRIBUTED__WORKER__MULTIPROCESSING_METHOD"
TIMING = ("wall_s", "worker", "finished_utc")


def timed_sweep(scene, out, tree, env):
    """(wall s, CPU s of every process it ran) of one `hcm sweep` of ``tree``'s code in ``env``."""
    cpu, wall = children_cpu(), time.perf_counter()
    subprocess.run([sys.executable, "-m", "cosim.cli", "sweep", str(scene), "--param", "numerics.step_ms=0.1:0.5:2",
                    "--param", "supply.pressure_kPa=40:150:2", "--workers", "2", "--no-progress", "--out", str(out)],
                   cwd=tree, env=env, check=True, capture_output=True)
    wall = time.perf_counter() - wall
    reap_orphans()
    return wall, children_cpu() - cpu


def rows(out):
    """results.csv of the sweep in ``out``, without what differs from run to run (TIMING)."""
    with open(Path(out) / "results.csv", newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


def variants(args, tmp):
    """{name: (tree, environment)}: the two things compared, the reference first."""
    if args.baseline is None:
        return {method: (ROOT, {**user_env(ROOT), METHOD: method}) for method in ("spawn", "forkserver")}
    base = unpack(args.baseline, Path(tmp) / "baseline")
    clean = lambda tree: {k: v for k, v in user_env(tree).items() if k != METHOD}  # noqa: E731
    return {f"baseline {args.baseline}": (base, clean(base)), "this checkout": (ROOT, clean(ROOT))}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs of each variant, alternating (default 5)")
    ap.add_argument("--baseline", metavar="REV", help="compare this checkout against commit REV (default: compare "
                                                      "spawn against forkserver in this checkout)")
    args = ap.parse_args()
    if not adopt_orphans():
        sys.exit("sweep_start.py: needs Linux's PR_SET_CHILD_SUBREAPER to count the forkserver's workers")
    with tempfile.TemporaryDirectory(prefix="hcm-sweep-start-") as tmp:
        compared = variants(args, tmp)
        runs = {name: [] for name in compared}
        scene = short_snap_scene(Path(tmp))
        for k, (tree, env) in enumerate(compared.values()):     # the kernels' cache and each tree's __pycache__
            timed_sweep(scene, Path(tmp) / f"warm{k}", tree, env)
        same = True
        for k in range(args.repeat):
            names = list(compared) if k % 2 == 0 else list(compared)[::-1]
            outs = {}
            for name in names:
                outs[name] = Path(tmp) / f"run{k}-{names.index(name)}"
                runs[name].append(timed_sweep(scene, outs[name], *compared[name]))
            same &= rows(outs[names[0]]) == rows(outs[names[1]])
    print(f"hcm sweep, 4 samples on 2 workers, {args.repeat} alternating runs each, load average "
          f"{os.getloadavg()[0]:.2f} at the end")
    medians = {n: (statistics.median(r[0] for r in rs), statistics.median(r[1] for r in rs)) for n, rs in runs.items()}
    for name, (wall, cpu) in medians.items():
        print(f"  {name:24s} wall {wall:5.2f} s, CPU {cpu:5.2f} s (medians)")
    (name_a, (wa, ca)), (name_b, (wb, cb)) = medians.items()
    print(f"  {name_b} against {name_a}: {wa / wb:.2f}x wall, {ca / cb:.2f}x CPU")
    print(f"  results.csv the same in every pair, but {', '.join(TIMING)}: {'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
