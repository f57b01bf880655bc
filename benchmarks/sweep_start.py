"""`hcm sweep` on its local cluster: workers started by forkserver (the bench's default, cosim/sweep_cluster.py)
against dask's own default, spawn, side by side.

Each run is the user's command in a fresh interpreter: a 2x2 sweep of the 0.2 s snap on two workers (the sweep of
tests/test_sweep.py), alternating between the two start methods (``DASK_DISTRIBUTED__WORKER__MULTIPROCESSING_METHOD``).
The CPU is that of every process the command ran, the forkserver's workers included: they are the server's
children, not the command's, and the server outlives the command by a moment, so this script adopts and reaps
the orphans (benchmarks/orphans.py) before it reads ``getrusage(RUSAGE_CHILDREN)``.

    python benchmarks/sweep_start.py [--repeat 5]
"""

import argparse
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

METHODS = ("spawn", "forkserver")


def timed_sweep(scene, out, method):
    """(wall s, CPU s of every process it ran) of one `hcm sweep` whose workers start by ``method``."""
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__MULTIPROCESSING_METHOD": method}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    cpu, wall = children_cpu(), time.perf_counter()
    subprocess.run([sys.executable, "-m", "cosim.cli", "sweep", str(scene), "--param", "numerics.step_ms=0.1:0.5:2",
                    "--param", "supply.pressure_kPa=40:150:2", "--workers", "2", "--no-progress", "--out", str(out)],
                   cwd=ROOT, env=env, check=True, capture_output=True)
    wall = time.perf_counter() - wall
    reap_orphans()
    return wall, children_cpu() - cpu


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs of each method, alternating (default 5)")
    args = ap.parse_args()
    if not adopt_orphans():
        sys.exit("sweep_start.py: needs Linux's PR_SET_CHILD_SUBREAPER to count the forkserver's workers")
    runs = {m: [] for m in METHODS}
    with tempfile.TemporaryDirectory(prefix="hcm-sweep-start-") as tmp:
        scene = short_snap_scene(Path(tmp))
        timed_sweep(scene, Path(tmp) / "warm", "forkserver")          # the kernels' cache and __pycache__
        for k in range(args.repeat):
            for method in (METHODS if k % 2 == 0 else METHODS[::-1]):
                runs[method].append(timed_sweep(scene, Path(tmp) / f"{method}{k}", method))
    print(f"hcm sweep, 4 samples on 2 workers, {args.repeat} alternating runs each, load average "
          f"{os.getloadavg()[0]:.2f} at the end")
    medians = {m: (statistics.median(r[0] for r in rs), statistics.median(r[1] for r in rs)) for m, rs in runs.items()}
    for method, (wall, cpu) in medians.items():
        print(f"  {method:10s} wall {wall:5.2f} s, CPU {cpu:5.2f} s (medians)")
    (ws, cs), (wf, cf) = medians["spawn"], medians["forkserver"]
    print(f"  forkserver against spawn: {ws / wf:.2f}x wall, {cs / cf:.2f}x CPU")


if __name__ == "__main__":
    main()
