"""`hcm run SCENE --out DIR`: simulate a scene and write timeseries.csv, summary.json and plot.png."""

import sys


def add_parser(sub):
    p = sub.add_parser("run", help="simulate a scene file and write its results",
                       description="Simulate SCENE and write DIR/timeseries.csv, DIR/summary.json, DIR/plot.png.")
    p.add_argument("scene", metavar="SCENE", help="scene file (TOML), e.g. scenes/pneumatic_snap.toml")
    p.add_argument("--out", metavar="DIR", required=True, help="output directory (replaced atomically)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar even on a terminal")
    p.set_defaults(func=main)
    return p


def main(args):
    from cosim.output import write_results
    from cosim.run import run_scene
    from cosim.scene import load_scene

    scene = load_scene(args.scene)
    result = run_scene(scene, progress=False if args.no_progress else None)
    write_results(args.out, result)
    s = result.summary
    snap = s["snap"]
    if snap["triggered"]:
        line = (f"snap at t = {snap['t_start_s']:.4f} s from {snap['pressure_kPa']:.1f} kPa, "
                f"closed in {snap['duration_ms']:.1f} ms")
    else:
        line = "no snap"
    print(f"{s['scene']['name']}: {line}; {s['run']['sim_time_s']:.3f} s simulated in "
          f"{s['run']['wall_time_s']:.2f} s; results in {args.out}", file=sys.stdout)
    return 0
