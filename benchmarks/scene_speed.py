"""What a user waits for: `hcm run SCENE --out DIR` as a whole, this checkout against a baseline commit, side by side.

Each run is the user's own command in a fresh interpreter (start-up, the error estimate, the CSV and the plot
included), alternating between the baseline (a commit of this repository, unpacked with ``git archive`` into a
temporary directory and run from there) and this checkout, so that a load change on the shared machine hits both
alike. Per scene it prints the best and median whole-command wall time of each, their ratio, the simulated-to-wall
factor of the whole run (``sim_time_s / wall``), and this checkout's own breakdown from ``summary.run``
(``startup_s``, ``simulate_s``, ``error_estimate_s``, ``output_s``) with the simulation plus error estimate as a
factor of real time, best and median of the runs. For the demo, the same figure with ``--no-plot`` too: the plot
worker imports matplotlib on the same two cores while the run and its twin simulate. Each absolute target is read
on the median (the whole run's and the simulation's), the suite on the median of its ``--suite-pairs`` pairs of
whole suites (baseline and this checkout, the order alternating from pair to pair), each with its wall time and
the CPU time of every process it ran (the machine's other tenants move the first more than the second); each
suite writes its tests' files to a folder of its own and its time includes deleting them (``suite_time``).

The simulation plus error estimate is also timed side by side, in process: ``run_scene(scene)`` in a fresh
interpreter of each tree (what a script or a tuning loop waits for on its first run: the plant's building, the
compiled kernels' loading, the run and its error estimate; no CLI, no output), alternating, best of ``--repeat``.

Issue 8's targets are absolute times "on a quiet 2-core machine", beside the times it measured there ("today":
the demo 2.6 s, its simulation 0.54 s and error twin 1.0 s, can_grasp_release 8.3 s, pick_tape 5.0 s, the suite
112 s). This host may be slower or faster than that one, so each target is also printed as the speed-up over the
baseline it asks for (today / target: the demo's whole run 2.6x, its simulation + estimate 77x, can_grasp_release
6.9x, pick_tape 2.6x, the suite 1.24x) beside the speed-up measured here against the same baseline, side by side.
That reading assumes the host scales both trees alike; the absolute figures are printed too.

Then the plant's compiled kernel against its plain-Python reference (``HCM_KERNEL=python``): the same plant run,
the demo's commands at its 0.5 ms communication step, in two fresh interpreters, best of ``--repeat``, and their
ratio. The kernels' first compilation is not timed: every tree is warmed once first (the on-disk cache).

    python benchmarks/scene_speed.py [--baseline 414fb2b] [--repeat 3] [--scenes pneumatic_snap ...]
"""

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from orphans import adopt_orphans, children_cpu, reap_orphans

ROOT = Path(__file__).resolve().parents[1]
SCENES = ("pneumatic_snap", "can_grasp_release", "pneumatic_pick_tape")
TARGETS = {"pneumatic_snap": "whole run <= 1.0 s; simulation + error estimate >= 30x real time",
           "can_grasp_release": "whole run >= 3x real time", "pneumatic_pick_tape": "whole run >= 1.5x real time"}

# issue 8's figures on its machine: what the baseline took there ("today"), s, and what each target allows there, s
TODAY_WHOLE = {"pneumatic_snap": 2.6, "can_grasp_release": 8.3, "pneumatic_pick_tape": 5.0}
TARGET_WHOLE = {"pneumatic_snap": 1.0, "can_grasp_release": 3.6 / 3.0, "pneumatic_pick_tape": 2.9 / 1.5}
TODAY_SIM_ESTIMATE = {"pneumatic_snap": 0.54 + 1.0}         # its simulation and its half-step error twin
TARGET_SIM_ESTIMATE = {"pneumatic_snap": 0.6 / 30.0}
TODAY_SUITE, TARGET_SUITE = 112.0, 90.0


def needed(today, target):
    """The speed-up over the baseline a target asks for, read off the issue's own figures."""
    return today / target


def verdict(measured, need, detail=""):
    return f"{measured:.2f}x against {need:.2f}x needed{detail}: {'met' if measured >= need else 'not met'}"


def unpack(rev, into):
    """The tree of commit ``rev`` of this repository in directory ``into`` (nothing in the repository is written)."""
    Path(into).mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return Path(into)


def user_env(tree, **extra):
    """The environment of a user's shell running the code of ``tree``. PYTHONDONTWRITEBYTECODE is dropped: a
    user's Python keeps its bytecode, so the warm-up run writes ``__pycache__`` and the timed runs read it (with it
    set, every run would compile every module of a freshly unpacked baseline again)."""
    env = dict(os.environ, PYTHONPATH=str(tree), **extra)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def hcm_run(tree, scene, out, extra=()):
    """(wall s, summary) of ``hcm run tree/scenes/SCENE.toml --out OUT`` with the code of ``tree``."""
    env = user_env(tree)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(tree / "scenes" / f"{scene}.toml"),
                           "--out", str(out), "--no-progress", *extra], capture_output=True, text=True,
                          cwd=str(out.parent), env=env, timeout=1200)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"{tree} {scene}: exit {done.returncode}: {done.stderr.strip()}")
    return wall, json.loads((out / "summary.json").read_text())


KERNEL = """
import sys, time
from plant_models.gripper import GripperPlant, Numerics
best = float("inf")
for _ in range(int(sys.argv[1])):
    plant = GripperPlant(numerics=Numerics(method="esdirk3", rtol=1e-6))
    h = 5e-4
    start = time.process_time()
    for i in range(1200):
        t = i * h
        if i == 200: plant.set_input("inlet_valve_cmd", 1.0)
        if i == 600: plant.set_input("inlet_valve_cmd", 0.0); plant.set_input("exhaust_valve_cmd", 1.0)
        if i == 800: plant.set_input("exhaust_valve_cmd", 0.0)
        plant.do_step(t, h)
        plant.outputs()
    best = min(best, time.process_time() - start)
print(best, plant.statistics()["steps"])
"""


def kernel_time(kernel, repeat):
    """(best CPU s, internal steps) of 0.6 s of the demo's plant with HCM_KERNEL=kernel, in a fresh interpreter."""
    env = user_env(ROOT, HCM_KERNEL=kernel)
    done = subprocess.run([sys.executable, "-c", KERNEL, str(repeat)], capture_output=True, text=True, env=env,
                          timeout=3600, check=True)
    cpu, steps = done.stdout.split()
    return float(cpu), int(steps)


IN_PROCESS = """
import sys, time
from cosim.scene import load_scene
from cosim.run import run_scene
scene = load_scene(sys.argv[1])
start = time.perf_counter()
run_scene(scene, progress=False)
print(time.perf_counter() - start)
"""


def in_process_time(tree, scene):
    """Wall s of ``run_scene`` (the simulation and its error estimate) on its first call in a fresh interpreter."""
    done = subprocess.run([sys.executable, "-c", IN_PROCESS, str(tree / "scenes" / f"{scene}.toml")],
                          capture_output=True, text=True, cwd=str(tree), env=user_env(tree), timeout=1200)
    if done.returncode != 0:
        raise SystemExit(f"{tree} {scene} in process: exit {done.returncode}: {done.stderr.strip()}")
    return float(done.stdout.split()[-1])


def measure_scene(trees, scene, tmp, repeat):
    """One scene's figures: whole-command wall times per tree (alternating), and this checkout's breakdown."""
    for name, tree in trees.items():                     # warm each tree's caches (numba, files)
        hcm_run(tree, scene, tmp / f"warm-{name}")
    walls = {name: [] for name in trees}
    summaries = []
    for k in range(repeat):
        for name, tree in trees.items():
            wall, summary = hcm_run(tree, scene, tmp / f"{scene}-{name}-{k}")
            walls[name].append(wall)
            if name == "this":
                summaries.append(summary)
    runs = [s["run"] for s in summaries]
    in_process = {name: [] for name in trees}
    no_plot = []
    if scene in TODAY_SIM_ESTIMATE:
        for k in range(repeat):
            for name, tree in trees.items():
                in_process[name].append(in_process_time(tree, scene))
            no_plot.append(inner_time(hcm_run(ROOT, scene, tmp / f"{scene}-no-plot-{k}", ["--no-plot"])[1]["run"]))
    inner = [inner_time(r) for r in runs]
    return dict(scene=scene, sim=runs[0]["sim_time_s"], best={n: min(w) for n, w in walls.items()},
                median={n: statistics.median(w) for n, w in walls.items()},
                fastest=min(runs, key=lambda r: r["wall_time_s"]),
                inner=min(inner), inner_median=statistics.median(inner),
                no_plot=(min(no_plot), statistics.median(no_plot)) if no_plot else None,
                in_process={n: min(w) for n, w in in_process.items() if w},
                estimate="error_estimate" in summaries[0]["numerics"])


def inner_time(run):
    """The simulation plus the error estimate of one run, s, from its ``summary.run``."""
    return run["simulate_s"] + run["error_estimate_s"]


def absolute(m):
    """Issue 8's absolute targets for scene ``m`` (TARGET_WHOLE, TARGET_SIM_ESTIMATE), each with the figure measured
    here, read on the median: a list of texts."""
    scene, sim, best, med = m["scene"], m["sim"], m["best"]["this"], m["median"]["this"]
    allowed = TARGET_WHOLE[scene]                         # s, the whole run
    if scene == "pneumatic_snap":                         # the issue gives the demo's target in seconds
        texts = [f"whole run {best:.3f} s best, {med:.3f} s median against <= {allowed:g} s: {met(med <= allowed)}"]
    else:
        texts = [f"whole run {sim / best:.2f}x best, {sim / med:.2f}x median against >= {sim / allowed:g}x real "
                 f"time: {met(med <= allowed)}"]
    if scene in TARGET_SIM_ESTIMATE:
        allowed = TARGET_SIM_ESTIMATE[scene]
        texts.append(f"simulation + error estimate {sim / m['inner']:.1f}x best, {sim / m['inner_median']:.1f}x "
                     f"median against >= {sim / allowed:g}x: {met(m['inner_median'] <= allowed)}")
    return texts


def met(ok):
    return "met" if ok else "not met"


def report_scene(m, baseline):
    sim, best, med, fastest, inner = m["sim"], m["best"], m["median"], m["fastest"], m["inner"]
    lines = [f"{m['scene']} ({sim:.2f} s simulated; target: {TARGETS.get(m['scene'], '-')})"]
    for n, label in (("baseline", f"baseline {baseline}"), ("this", "this")):
        lines.append(f"  {label:16s} whole command: best {best[n]:.3f} s, median {med[n]:.3f} s, "
                     f"{sim / best[n]:.2f}x real time")
    lines.append(f"  ratio this / baseline: best {best['this'] / best['baseline']:.3f}, median "
                 f"{med['this'] / med['baseline']:.3f} ({best['baseline'] / best['this']:.1f}x faster)")
    share = fastest["error_estimate_s"] / fastest["simulate_s"] if fastest["simulate_s"] > 0 else float("nan")
    if m["estimate"]:
        estimate, share_cell = (f"error estimate {fastest['error_estimate_s']:.3f} s ({100 * share:.0f} % of the "
                                f"simulation)"), f"{100 * share:.0f} %"
    else:
        estimate, share_cell = "no error estimate (the scene sets error_estimate = false)", "off in the scene"
    lines.append(f"  this run's breakdown (fastest): startup {fastest['startup_s']:.3f} s, simulate "
                 f"{fastest['simulate_s']:.3f} s, {estimate}, output {fastest['output_s']:.3f} s; simulation + "
                 f"error estimate, best of the runs, {inner:.3f} s = {sim / inner:.1f}x real time, median "
                 f"{m['inner_median']:.3f} s = {sim / m['inner_median']:.1f}x")
    if m["no_plot"]:
        lines.append(f"  the same with --no-plot (no plot worker importing matplotlib on the two cores meanwhile): "
                     f"simulation + error estimate best {m['no_plot'][0]:.3f} s = {sim / m['no_plot'][0]:.1f}x, "
                     f"median {m['no_plot'][1]:.3f} s = {sim / m['no_plot'][1]:.1f}x real time")
    lines.append(f"  issue 8's target, absolute (on this host): {'; '.join(absolute(m))}")
    scene = m["scene"]
    need = needed(TODAY_WHOLE[scene], TARGET_WHOLE[scene])
    checks = [f"whole run {verdict(best['baseline'] / best['this'], need)}"]
    inp = m["in_process"]
    if inp:
        lines.append(f"  simulation + error estimate in process (run_scene, first call in a fresh interpreter, best): "
                     f"baseline {inp['baseline']:.3f} s, this {inp['this']:.3f} s = {sim / inp['this']:.1f}x real "
                     f"time")
        need = needed(TODAY_SIM_ESTIMATE[scene], TARGET_SIM_ESTIMATE[scene])
        checks.append(f"simulation + error estimate {verdict(inp['baseline'] / inp['this'], need)}")
    lines.append(f"  the target as a speed-up over the baseline (issue 8's today / target): {'; '.join(checks)}")
    row = (f"| {scene} | {sim:.2f} | {best['baseline']:.2f} / {med['baseline']:.2f} | {best['this']:.2f} / "
           f"{med['this']:.2f} | {best['baseline'] / best['this']:.1f}x | {sim / best['this']:.2f}x | "
           f"{sim / inner:.1f}x / {sim / m['inner_median']:.1f}x | {share_cell} | {TARGETS.get(scene, '-')} | "
           f"{'; '.join(absolute(m))} | {'; '.join(checks)} |")
    return lines, row


def suite_time(tree):
    """(wall s, CPU s, pytest's last line) of the tree's whole test suite, as README runs it; the CPU time is that
    of every process it ran (``RUSAGE_CHILDREN``: pytest, its workers, what the tests started, and the processes
    orphaned on the way, adopted and reaped here: benchmarks/orphans.py).

    Each run writes its tests' files to a folder of its own (``--basetemp``), and its time includes deleting that
    folder. Run as README runs it, pytest keeps the folders of its last three sessions and deletes an older one at
    the end of each session, alone (a session that made a fresh environment: about 1.4 s of wall time). Alternating
    on the shared folders, a tree would pay to delete the other tree's files; here each pays for its own."""
    env = user_env(tree)
    adopt_orphans()
    cpu0 = children_cpu()
    with tempfile.TemporaryDirectory(prefix=f"scene_speed_suite_{tree.name}_") as tmp:
        start = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                               f"--basetemp={Path(tmp) / 'basetemp'}"], cwd=str(tree), env=env,
                              capture_output=True, text=True, timeout=7200)
        shutil.rmtree(Path(tmp) / "basetemp", ignore_errors=True)
        wall = time.perf_counter() - start
        reap_orphans()
    cpu = children_cpu() - cpu0
    lines = done.stdout.strip().splitlines()
    for line in lines:
        if line.startswith("FAILED "):
            print(f"  {tree.name}: {line}", flush=True)
    if done.returncode != 0:                        # keep what pytest said: a flake seen once must be readable
        fd, path = tempfile.mkstemp(prefix=f"scene_speed_suite_{tree.name}_", suffix=".txt")
        with os.fdopen(fd, "w") as f:
            f.write(done.stdout + "\n--- stderr ---\n" + done.stderr)
        print(f"  {tree.name}: the suite's whole output is in {path}", flush=True)
    return wall, cpu, lines[-1].strip("= ") if lines else f"exit {done.returncode}"


def suite_pairs(trees, pairs, say):
    """Both trees' suites ``pairs`` times, the order alternating; prints each pair; returns the medians
    {name: (wall s, CPU s)}, the pairs' wall speed-ups (each pair ran in one spell of the host) and the last run's
    pytest line of each."""
    runs = {name: [] for name in trees}
    for k in range(pairs):
        order = list(trees) if k % 2 == 0 else list(trees)[::-1]
        for name in order:
            runs[name].append(suite_time(trees[name]))
        (bw, bc, _), (tw, tc, _) = runs["baseline"][-1], runs["this"][-1]
        say(f"  suite pair {k + 1} ({' then '.join(order)}): baseline {bw:.0f} s (CPU {bc:.0f} s), this {tw:.0f} s "
            f"(CPU {tc:.0f} s); speed-up {bw / tw:.2f}x wall, {bc / tc:.2f}x CPU")
    medians = {name: (statistics.median(r[0] for r in rs), statistics.median(r[1] for r in rs))
               for name, rs in runs.items()}
    speed_ups = [b[0] / t[0] for b, t in zip(runs["baseline"], runs["this"])]
    return medians, speed_ups, {name: rs[-1][2] for name, rs in runs.items()}


def pairs_verdict(speed_ups, need):
    """The verdict on the median of the pairs' speed-ups, with their range and how many pairs reached ``need``: a
    median just above the line with pairs on both sides of it is not a margin, and the reader should see that."""
    reached = sum(s >= need for s in speed_ups)
    spread = f" (pairs {min(speed_ups):.2f}-{max(speed_ups):.2f}x, {reached} of {len(speed_ups)} at or above it)"
    return verdict(statistics.median(speed_ups), need, spread)


def write_docs(block):
    """Replace the generated speed block of docs/numerics.md."""
    path = ROOT / "docs" / "numerics.md"
    text = path.read_text()
    begin, end = "<!-- BEGIN scene_speed", "<!-- END scene_speed -->"
    head, rest = text.split(begin, 1)
    tail = rest.split(end, 1)[1]
    path.write_text(head + begin + ": generated by benchmarks/scene_speed.py --write-docs; edits here are "
                    "overwritten -->\n" + block + "\n" + end + tail)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", default="414fb2b", help="commit to compare with (default 414fb2b)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--scenes", nargs="+", default=list(SCENES))
    ap.add_argument("--no-kernel", action="store_true", help="skip the compiled-against-Python kernel ratio")
    ap.add_argument("--suite", action="store_true", help="also time both trees' whole test suites (long)")
    ap.add_argument("--suite-pairs", type=int, default=1, metavar="N",
                    help="with --suite: N pairs of suites, the order alternating; the median is read (default 1)")
    ap.add_argument("--write-docs", action="store_true", help="write the table into docs/numerics.md")
    args = ap.parse_args()
    out, rows = [], []

    def say(line=""):
        print(line, flush=True)
        out.append(line)

    with tempfile.TemporaryDirectory(prefix="hcm-speed-") as tmp:
        tmp = Path(tmp)
        base = unpack(args.baseline, tmp / "baseline")
        trees = {"baseline": base, "this": ROOT}
        head = (f"baseline {args.baseline} against this checkout ({git_head()}); {args.repeat} alternating runs "
                f"each, on {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the start")
        say(head)
        for scene in args.scenes:
            lines, row = report_scene(measure_scene(trees, scene, tmp, args.repeat), args.baseline)
            say()
            for line in lines:
                say(line)
            rows.append(row)
        if not args.no_kernel:
            compiled, steps = kernel_time("compiled", args.repeat)
            python, steps_py = kernel_time("python", 1)
            say()
            say(f"plant kernel, 0.6 s of the demo's plant (1200 steps of 0.5 ms, {steps} internal steps): compiled "
                f"{compiled:.3f} s CPU, plain Python {python:.3f} s CPU ({steps_py} internal steps): "
                f"{python / compiled:.1f}x (target >= 20x)")
        suite_row = f"| test suite | - | - | - | - | - | - | - | <= {TARGET_SUITE:g} s | not measured (--suite) | - |"
        if args.suite:
            say()
            medians, pair_speed_ups, last = suite_pairs(trees, args.suite_pairs, say)
            pair_speed_up = statistics.median(pair_speed_ups)
            walls = {name: wall for name, (wall, _) in medians.items()}
            cpus = {name: cpu for name, (_, cpu) in medians.items()}
            mine = walls["this"]
            speed_up = pairs_verdict(pair_speed_ups, needed(TODAY_SUITE, TARGET_SUITE))
            say(f"test suite, medians of {args.suite_pairs} pair(s): baseline {walls['baseline']:.0f} s "
                f"(CPU {cpus['baseline']:.0f} s; {last['baseline']}), this {mine:.0f} s (CPU {cpus['this']:.0f} s; "
                f"{last['this']}); the pairs' median speed-up {pair_speed_up:.2f}x wall (target <= "
                f"{TARGET_SUITE:g} s on a quiet machine: {met(mine <= TARGET_SUITE)}; as a speed-up over the "
                f"baseline: {speed_up})")
            suite_row = (f"| test suite | - | {walls['baseline']:.0f} | {mine:.0f} | {pair_speed_up:.2f}x "
                         f"| - | - | - | <= {TARGET_SUITE:g} s | {mine:.0f} s: {met(mine <= TARGET_SUITE)} | "
                         f"{speed_up} |")
        say(f"load average {os.getloadavg()[0]:.2f} at the end")
    if args.write_docs:
        table = ["| scene | simulated s | baseline whole command s (best / median) | this (best / median) | "
                 "speed-up (best) | whole run x real time | simulation + error estimate x real time (best / median) "
                 "| error estimate / simulation | target | the target, absolute, on this host | the target as a "
                 "speed-up over the baseline |",
                 "|---|---|---|---|---|---|---|---|---|---|---|", *rows, suite_row]
        write_docs("\n".join([head, "", *table, "", "```", *out, "```"]))


def git_head():
    done = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip()
    return done.stdout.strip() + (" with uncommitted changes" if dirty else "")


if __name__ == "__main__":
    main()
