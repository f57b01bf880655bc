"""`hcm sweep SCENE --param KEY=LO:HI:N ... [--samples N --seed S] [--scheduler ADDRESS] --out DIR`.

A grid or a Monte Carlo over the scene's own keys (``cosim.sweep``) on dask.distributed (``cosim.sweep_cluster``):
worker processes on this machine by default, a running cluster with ``--scheduler``. Writes DIR/results.csv,
DIR/results.parquet, DIR/sweep.png and DIR/sweep.json. Rerun with the same arguments, an interrupted sweep resumes
from its journal (``cosim.sweep_journal``) without redoing finished samples.
"""

import shlex
import sys

from controller.cli_values import number

VERB = "hcm sweep"


def add_parser(sub):
    p = sub.add_parser("sweep", help="run a scene over a grid or a Monte Carlo of its keys (dask.distributed)",
                       description="Run SCENE for every sample of its swept keys and write DIR/results.csv, "
                                   "results.parquet (one row per sample: parameters, key figures, error estimate), "
                                   "sweep.png and sweep.json. KEY is the scene's dotted key (supply.pressure_kPa, "
                                   "valves.inlet.dead_time_ms). An interrupted sweep, rerun with the same arguments, "
                                   "resumes.")
    p.add_argument("scene", metavar="SCENE", help="scene file, e.g. scenes/pneumatic_snap.toml")
    p.add_argument("--param", metavar="KEY=SPEC", action="append", required=True,
                   help="KEY=LO:HI:N (a grid of N points), KEY=uniform:LO:HI or KEY=normal:MEAN:SD (Monte Carlo, "
                        "with --samples); repeatable")
    p.add_argument("--samples", type=number, default=None, help="Monte Carlo samples (with uniform:/normal:)")
    p.add_argument("--seed", type=number, default=0,
                   help="the sweep's seed; sample i draws from its own generator seeded with (seed, i) (default 0)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="a running dask scheduler, e.g. tcp://10.0.0.5:8786 (default: worker processes here)")
    p.add_argument("--workers", type=number, default=None,
                   help="worker processes of the local cluster (default: one per core; not with --scheduler)")
    p.add_argument("--out", metavar="DIR", required=True,
                   help="output folder: new, empty, or an earlier hcm sweep result (replaced atomically)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=main)
    return p


def main(args):
    from controller.outdir import claim
    from cosim import sweep, sweep_cluster, sweep_report
    from cosim.errors import ConfigError
    from cosim.output import write_json
    from cosim.scene import load_scene
    from cosim.sweep_journal import Journal

    scene = load_scene(args.scene)
    plan = sweep.make_plan([sweep.parse_param(t) for t in args.param], args.samples, args.seed)
    if args.workers is not None:
        if args.scheduler is not None:
            raise ConfigError("--workers: the cluster of --scheduler has its own workers")
        if not (float(args.workers).is_integer() and 1 <= args.workers <= 256):
            raise ConfigError(f"--workers {args.workers}: must be a whole number from 1 to 256")
    sweep.check_ranges(scene.path, plan)
    target = claim(args.out, VERB, "--out", inputs=[scene.path])
    command = _command(args)
    journal = Journal(args.out, sweep.sweep_key(scene.path, plan), command, plan.samples).open()
    if journal.done:
        print(f"resuming: {len(journal.done)} of {plan.samples} samples were done (journal {journal.path})",
              file=sys.stderr)
    bar = None if args.no_progress else sweep_cluster.Bar(plan.samples, len(journal.done))
    client = cluster = None
    try:
        if len(journal.done) < plan.samples:
            client, cluster = sweep_cluster.client_for(args.scheduler,
                                                       None if args.workers is None else int(args.workers))
            wall = sweep_cluster.run(client, scene.path, plan, journal, bar)
        else:
            wall = 0.0
    except BaseException as exc:
        if bar is not None:
            bar.close()
        _stopped(journal, plan, exc)
        raise
    finally:
        journal.close()
        _shut(client, cluster)
    if bar is not None:
        bar.close()
    rows = sweep_report.rows_in_order(plan, journal.done)
    failed = sum(r["status"] != "ok" for r in rows)
    try:
        with target.writing() as folder:
            sweep_report.write_csv(folder / "results.csv", plan, rows)
            sweep_report.write_parquet(folder / "results.parquet", plan, rows)
            sweep_report.plot(folder / "sweep.png", scene, plan, rows)
            write_json(folder / "sweep.json", {
                "scene": str(scene.path), "command": command, "samples": plan.samples, "failed": failed,
                "seed": plan.seed, "kind": "monte carlo" if plan.monte_carlo else "grid",
                "params": [{"key": p.key, "spec": p.text} for p in plan.params],
                "scheduler": args.scheduler or "local", "wall_time_s": wall})
    except BaseException as exc:        # the half-written folder is gone (target.writing); the samples are kept
        _stopped(journal, plan, exc)
        raise
    journal.remove()
    print(f"{scene.name}: {plan.samples} samples, {failed} failed; results in {args.out}")
    return 0


def _stopped(journal, plan, exc):
    """The sweep stops on ``exc``: a journal with nothing in it is removed (nothing to resume, nothing left behind);
    one with samples is kept, and on Ctrl-C (or SIGTERM) the user is told how to resume, whether the samples were
    still running or the results being written."""
    if not journal.done:
        journal.remove()
    elif isinstance(exc, KeyboardInterrupt):
        print(f"interrupted: {len(journal.done)} of {plan.samples} samples are kept in {journal.path}; rerun "
              f"the same command to resume", file=sys.stderr)


def _shut(client, cluster):
    """Close the client and the local cluster (its worker processes end with it)."""
    for thing in (client, cluster):
        if thing is not None:
            try:
                thing.close()
            except Exception:           # already gone (an interrupted connection): nothing left to close
                pass


def _command(args):
    parts = ["hcm sweep", shlex.quote(args.scene)] + [f"--param {shlex.quote(t)}" for t in args.param]
    if args.samples is not None:
        parts.append(f"--samples {args.samples:g}")
    parts += [f"--seed {args.seed:g}", "--out", shlex.quote(args.out)]
    return " ".join(parts)
