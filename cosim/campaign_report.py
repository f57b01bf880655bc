"""The campaign's report, as test benches give one: DIR/report.md, DIR/junit.xml, and per case DIR/<case>/ with
its scene.toml (what to replay), figures.json and plot.png."""

import json
import xml.etree.ElementTree as ET

from cosim.plot import new_figure, save


def replay_command(name, out="out/replay"):
    return f"hcm verify --only '{name}' --out {out}"


def _value(f):
    v = f.value
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def write_report(folder, results, ctx, wall_s):
    """Everything into ``folder`` (an empty temporary folder that becomes DIR)."""
    for r in results:
        case_dir = folder / r.case.name
        case_dir.mkdir()
        scene_file = ctx.workdir / r.case.name / "scene.toml"
        if scene_file.is_file():
            (case_dir / "scene.toml").write_text(scene_file.read_text())
        (case_dir / "figures.json").write_text(json.dumps(
            {"case": r.case.name, "title": r.case.title, "passed": r.passed, "error": r.error,
             "figures": [{"name": f.name, "value": f.value, "unit": f.unit, "bound": f.bound, "ok": f.ok,
                          "source": f.source} for f in r.figures]}, indent=1, default=str) + "\n")
        if r.run is not None:
            case_plot(case_dir / "plot.png", r)
    (folder / "report.md").write_text(markdown(results, wall_s, {p.parent.name for p in folder.glob("*/scene.toml")}))
    ET.ElementTree(junit(results, wall_s)).write(folder / "junit.xml", encoding="utf-8", xml_declaration=True)


def _seed(r):
    scene = getattr(r.run, "scene", None)
    can = getattr(scene, "can", None)
    return "-" if can is None else str(can.seed)


def markdown(results, wall_s, with_scene=()):
    passed = sum(r.passed for r in results)
    lines = [f"# HIL campaign: {passed}/{len(results)} cases passed ({wall_s:.0f} s)", "",
             "Each case runs the bench's commands over the simulated CAN bus to firmware_py, which drives "
             "GripperPlant.fmu (the payload cases: the pymunk fingers in process). Bounds and their sources: "
             "`cosim/cases.py`; each case's folder holds its scene file, figures.json and plot.png.", "",
             "| case | verdict | key figures (value, bound) | scene | seed | replay |", "|---|---|---|---|---|---|"]
    for r in results:
        verdict = "PASS" if r.passed else ("ERROR" if r.error else "FAIL")
        figures = "<br>".join(f"{'' if f.ok else '**'}{f.name}: {_value(f)} {f.unit} ({f.bound})"
                              f"{'' if f.ok else '**'}" for f in r.figures) or (r.error or "")
        scene = (f"`{r.case.name}/scene.toml` (from `{r.case.scene}`)" if r.case.name in with_scene
                 else "none: `hcm tune --verify`'s own chain")
        lines.append(f"| `{r.case.name}`: {r.case.title} | {verdict} | {figures.replace('|', '/')} | {scene} | "
                     f"{_seed(r)} | `{replay_command(r.case.name)}` |")
    lines += ["", "## Sources of the bounds", ""]
    for r in results:
        lines.append(f"- `{r.case.name}`: " + "; ".join(f"{f.name}: {f.source}" for f in r.figures))
    return "\n".join(lines) + "\n"


def junit(results, wall_s):
    suite = ET.Element("testsuite", name="hcm-hil", tests=str(len(results)),
                       failures=str(sum(1 for r in results if not r.passed and not r.error)),
                       errors=str(sum(1 for r in results if r.error)), time=f"{wall_s:.3f}")
    for r in results:
        group, _, name = r.case.name.partition(".")
        case = ET.SubElement(suite, "testcase", classname=f"hil.{group}", name=name or group, time=f"{r.wall_s:.3f}")
        if r.error:
            ET.SubElement(case, "error", message=r.error).text = replay_command(r.case.name)
        elif not r.passed:
            ET.SubElement(case, "failure", message=r.explain()).text = replay_command(r.case.name)
        ET.SubElement(case, "system-out").text = "\n".join(f.line() for f in r.figures)
    return suite


def case_plot(path, result):
    """Pressures, gap and the firmware's state against time, the case's marks as vertical lines (kPa, mm)."""
    run = result.run
    if isinstance(run, dict):               # the tuned-gains case: its step plot
        from cosim.tune_plots import step_plot
        step_plot(path, run["data"], run["report"])
        return
    t, s = run.time, run.signals
    payload = "payload_slip" in s
    fig = new_figure(figsize=(8, 8.5 if payload else 7))
    axes = fig.subplots(4 if payload else 3, 1, sharex=True)
    axes[0].plot(t, s["chamber_pressure"] / 1e3, label="closing chamber")
    axes[0].plot(t, s["release_chamber_pressure"] / 1e3, label="release chamber")
    axes[0].set_ylabel("gauge pressure [kPa]")
    axes[0].legend(loc="upper right", fontsize=7)
    axes[1].plot(t, s["finger_gap"] * 1e3, color="k")
    axes[1].set_ylabel("finger gap [mm]")
    from cosim.can_scene import FIRMWARE_STATE
    axes[2].step(t, s["firmware_state"], where="post", color="tab:purple")
    axes[2].set_yticks(range(len(FIRMWARE_STATE)), FIRMWARE_STATE, fontsize=7)
    axes[2].set_ylabel("firmware")
    if payload:
        axes[3].plot(t, s["payload_slip"] * 1e3)
        axes[3].set_ylabel("payload slip [mm]")
    for when, label in result.case.marks:
        for ax in axes:
            ax.axvline(when, color="tab:red", lw=0.8, ls="--")
        axes[0].annotate(label, (when, axes[0].get_ylim()[1]), va="top", fontsize=7, color="tab:red")
    axes[-1].set_xlabel("time [s]")
    verdict = "PASS" if result.passed else "FAIL"
    fig.suptitle(f"{result.case.name}: {verdict} - {result.case.title}", fontsize=9)
    fig.tight_layout()
    save(fig, path, dpi=100)
