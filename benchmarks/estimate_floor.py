"""What the demo's simulation plus error estimate cannot go below: its two kernels, alone and side by side.

A reduced-order scene's run integrates the plant once at its tolerance; its error estimate integrates it again, the
replay twin (``cosim.error_estimate``), at a tolerance TIGHTENING times tighter, in a thread beside the run. Both are
compiled kernels that release the GIL. This times, in one process, warm (kernels loaded, plants built), best of
``--repeat``, interleaved:

  run             the run's plant over the scene's commands (``GripperPlant.replay`` at the run's numerics)
  run + outputs   the same steps as the master takes them (``do_steps`` over the macro grid's spans: the outputs
                  at every communication point written too)
  twin            the replay twin (``ReplayTwin.run``)
  run || twin     ``run + outputs`` and the twin in two threads at once (their wall time)

and prints each as a factor of real time and the parallel run's slowdown of each kernel against running alone.
A CPU with two free cores runs ``run || twin`` in max(run, twin); a host whose two vCPUs share a core, or are
contended, does not. ``sim_time / (run || twin)`` bounds the simulation plus error estimate from above: the
plant's building, the kernels' loading and the master's own work come on top.

    python benchmarks/estimate_floor.py [--scene scenes/pneumatic_snap.toml] [--repeat 15]
"""

import argparse
import threading
import time

import numpy as np

from cosim.blocks import exact
from cosim.error_estimate import macro_grid, schedule_twin
from cosim.scene import load_scene
from plant_models.gripper import GripperPlant


def run_with_outputs(scene, twin):
    """The run's plant stepped over the communication grid in spans between command times, as the master does."""
    plant = GripperPlant(scene.params, scene.numerics)
    grid = macro_grid(exact(scene.macro_step), exact(scene.duration))
    names = list(plant.OUTPUTS)
    marks = sorted({t for t, _, _ in twin.commands})
    cuts = [int(np.searchsorted(grid, t - 1e-12)) for t in marks] + [len(grid) - 1]
    lo = 0
    commands = iter(twin.commands)
    pending = next(commands, None)
    for hi in cuts:
        while pending is not None and pending[0] <= grid[lo] + 1e-12:
            plant.set_input(pending[1], pending[2])
            pending = next(commands, None)
        if hi > lo:
            plant.do_steps(grid[lo:hi], np.diff(grid[lo:hi + 1]), names)
        lo = hi
    return plant


def timed(fn):
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def parallel(a, b):
    threads = [threading.Thread(target=a), threading.Thread(target=b)]
    start = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return time.perf_counter() - start


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="scenes/pneumatic_snap.toml")
    ap.add_argument("--repeat", type=int, default=15)
    args = ap.parse_args()
    scene = load_scene(args.scene)
    twin = schedule_twin(scene)
    cases = {
        "run": lambda: GripperPlant(scene.params, scene.numerics).replay(twin.commands, twin.times),
        "run + outputs": lambda: run_with_outputs(scene, twin),
        "twin": lambda: twin.run(),
    }
    for fn in cases.values():                     # load the kernels, build the static references
        fn()
    best = {name: np.inf for name in (*cases, "run || twin")}
    for _ in range(args.repeat):
        for name, fn in cases.items():
            best[name] = min(best[name], timed(fn))
        best["run || twin"] = min(best["run || twin"], parallel(cases["run + outputs"], cases["twin"]))
    print(f"{scene.name}: {scene.duration:g} s simulated; warm, best of {args.repeat}, interleaved")
    for name, wall in best.items():
        print(f"  {name:14s} {1e3 * wall:7.2f} ms  {scene.duration / wall:6.1f}x real time")
    alone = max(best["run + outputs"], best["twin"])
    print(f"  run || twin against the longer alone: {best['run || twin'] / alone:.2f}x; against both one after the "
          f"other: {best['run || twin'] / (best['run + outputs'] + best['twin']):.2f}x")


if __name__ == "__main__":
    main()
