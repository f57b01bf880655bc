"""`hcm run SCENE --out DIR`: simulate a scene and write timeseries.csv, summary.json and plot.png."""

import contextlib
import sys

VERB = "hcm run"


def add_parser(sub):
    p = sub.add_parser("run", help="simulate a scene file and write its results",
                       description="Simulate SCENE and write DIR/timeseries.csv, DIR/summary.json, DIR/plot.png. "
                                   "DIR must be new, empty, or an earlier result of hcm run (its hcm-manifest.json "
                                   "names each file); it is replaced atomically.")
    p.add_argument("scene", metavar="SCENE", help="scene file (TOML), e.g. scenes/pneumatic_snap.toml")
    p.add_argument("--out", metavar="DIR", required=True,
                   help="output folder: new, empty, or an earlier hcm run result (replaced atomically)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress (a bar on a terminal, a line every few seconds off one)")
    p.add_argument("--no-plot", action="store_true", help="write no plot.png (and never import matplotlib)")
    p.set_defaults(func=main)
    return p


def main(args):
    import time

    from cosim import timing

    started = timing.process_start()
    plotter = None
    if not args.no_plot:
        from cosim import plot_worker
        plotter = plot_worker.take()     # before any thread: it imports matplotlib while the run goes
    try:
        from controller.outdir import claim
        from cosim.output import write_results
        from cosim.recorder import StreamingRecorder
        from cosim.run import load_code, run_scene, twin_beside
        from cosim.scene import load_scene
        from cosim.summary import KEEP

        scene = load_scene(args.scene)
        progress = False if args.no_progress else None
        load_code(scene, progress)       # the compiled kernels, loaded in the start-up as modules are imported
        target = claim(args.out, VERB, "--out", inputs=[scene.path])
        with target.writing() as folder:
            announce = None if plotter is None else lambda names: plotter.prepare(names, (0.0, scene.duration))
            recorder = StreamingRecorder(folder / "timeseries.csv", keep=KEEP, label=f"--out {args.out}",
                                         on_columns=announce, hold_short=True)   # written while the plot draws
            simulate_from = time.perf_counter()
            # the run and its error estimate's twin have the two cores while they both compute (plot_worker)
            pause = plotter is not None and twin_beside(scene)
            with plotter.paused() if pause else contextlib.nullcontext():
                result = run_scene(scene, progress=progress, recorder=recorder, estimate_later=True)
            output_from = time.perf_counter()
            write_results(folder, result, plot=plotter if plotter is not None else False,
                          before_summary=lambda s: timing.finish(s, started, simulate_from, output_from,
                                                                 waited=result.estimate_waited_s))
            plotter = None
    finally:
        if plotter is not None:
            plotter.cancel()
    print(f"{scene.name}: {describe(result.summary)}; {result.summary['run']['sim_time_s']:.3f} s simulated in "
          f"{result.summary['run']['wall_time_s']:.2f} s; results in {args.out}", file=sys.stdout)
    return 0


def describe(summary):
    """One line of what happened: each grasp and release, or that nothing snapped."""
    parts = []
    for g in summary["grasps"]:
        text = f"grasp at {g['t_start_s']:.4f} s"
        if "pressure_kPa" in g:
            text += f" from {g['pressure_kPa']:.1f} kPa"
        text += f", closed in {g['duration_ms']:.1f} ms" if g["duration_ms"] is not None else ", no pad contact"
        parts.append(text)
    for r in summary["releases"]:
        text = f"release at {r['t_start_s']:.4f} s"
        text += f", open in {r['duration_ms']:.1f} ms" if r["duration_ms"] is not None else ", not open by the end"
        parts.append(text)
    if not parts:
        parts.append(_no_grasp(summary["snap"]))
    payload = summary.get("payload")
    if payload and payload.get("held") is not None:
        parts.append(f"{payload['mass_g']:g} g payload {'held' if payload['held'] else 'not held'}"
                     + (f" (slip {payload['slip_mm']:.2f} mm)" if payload.get("slip_mm") is not None else ""))
    hold = summary.get("hold") or {}
    if hold.get("run_ended_at_pull_out"):
        parts.append(f"pulled out at {hold['pull_out_N']:.2f} N, where the run ends")
    return "; ".join(parts)


def _no_grasp(snap):
    """What the finger did when no grasp reached the closed band: nothing, a start that fell back, or a snap whose
    pads met something (a payload wider than the closed gap) and did not close onto the band."""
    if snap["t_start_s"] is None:
        return "no snap"
    text = f"left the open well at {snap['t_start_s']:.4f} s"
    if not snap["triggered"]:
        return text + ", did not close"
    if snap.get("t_closed_s") is not None:
        text += f", pads touched at {snap['t_closed_s']:.4f} s"
    return text + ", never closed into the closed band"
