"""`hcm accuracy`'s outputs: accuracy.csv (one row per setting), accuracy.md (the fronts, the cost ratios against
the scipy baseline, where the default settings stand) and accuracy.png (log-log work-precision, fronts marked).

Errors below the reference's own resolution (its *floor*, ``cosim.accuracy``) are indistinguishable from it: the
fronts and ratios use ``max(error, floor)``; the tables show the errors as measured.
"""

import csv
import math

from cosim import pareto

FIELDS = ("family", "setting", "baseline", "default", "status", "wall_s", "wall_spread", "cpu_s", "error_estimate_s")


def points(study, metric, baseline):
    """[(error clipped at the floor, wall s)] of the ok outcomes of the plant (baseline False) or the baseline,
    and the outcomes they come from."""
    floor = study.floor.get(metric.key) or 0.0
    chosen = [o for o in study.outcomes if o.status == "ok" and o.setting.baseline == baseline
              and _finite(o.errors.get(metric.key)) and comparable(study, metric, o)]
    return [(max(o.errors[metric.key], floor), o.wall_s) for o in chosen], chosen


def comparable(study, metric, outcome):
    """Whether an outcome competes on a metric's front: an error measured at communication points counts only for
    settings that report at least as often as the scene does (a coarser step shows fewer points, and hides the
    transients between them, rather than being more accurate)."""
    return not metric.sampled or outcome.setting.scene.macro_step <= study.scene.macro_step


def fronts(study):
    """{metric key: {"plant": [outcomes on its front], "baseline": [...], "ratios": [(theirs, ours, ratio)],
    "dominates": bool or None}}."""
    out = {}
    for m in study.metrics:
        ours, our_o = points(study, m, False)
        theirs, their_o = points(study, m, True)
        ratios = [(their_o[j], None if i is None else our_o[i], r) for j, i, r in pareto.cost_ratios(ours, theirs)]
        out[m.key] = {"plant": [our_o[i] for i in pareto.front(ours)],
                      "baseline": [their_o[i] for i in pareto.front(theirs)],
                      "ratios": ratios, "dominates": pareto.dominates(ours, theirs)}
    return out


def write_csv(path, study, fr):
    """accuracy.csv: each setting's cost, errors (measured, the metric's unit in the header), its own estimate of
    them, and the fronts it is on."""
    names = list(FIELDS) + [m.column for m in study.metrics]
    names += [f"{m.key}_estimate_{m.unit}" for m in study.metrics if m.estimate]
    names += ["on_front", "message"]
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(names)
        for o in study.outcomes:
            row = [o.setting.family, o.setting.label, o.setting.baseline, o.setting.default, o.status,
                   _num(o.wall_s), _num(o.spread), _num(o.cpu_s), _num(o.estimate_s)]
            row += [_num(o.errors.get(m.key)) for m in study.metrics]
            row += [_num(o.estimated.get(m.key)) for m in study.metrics if m.estimate]
            row += [" ".join(k for k, v in fr.items() if o in v["plant"] or o in v["baseline"]), o.message]
            w.writerow(row)


def write_markdown(path, study, fr, command):
    """accuracy.md: what was run, where the defaults stand, the baseline side by side, every run."""
    lines = [f"# hcm accuracy: {study.scene.name}", "",
             f"`{command}`: {len(study.outcomes)} settings of `{study.scene.path}`, each against a tight reference "
             f"run of the same scene; the whole study took {study.wall_s:.1f} s of wall time. Cost: the wall time "
             "of the simulation, the error estimate apart. Errors are those of the run's own results (the onset "
             "and contact as its summary gives them; pressures and gaps at its communication points). A "
             "communication step coarser than the scene's shows fewer points, so it competes on the fronts of the "
             "event times only.", ""]
    lines += _reference(study)
    lines += _defaults(study, fr)
    lines += _baseline(study, fr)
    lines += _estimates(study)
    lines += _table(study, fr)
    with open(path, "w", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")


def _reference(study):
    ref = study.reference.summary["numerics"]
    floor = ", ".join(f"{m.label} {_fmt(study.floor.get(m.key))} {m.unit}" for m in study.metrics)
    return ["## Reference", "",
            f"{_describe(study.reference.scene)} (communication step {ref['macro_step_s'] * 1e3:g} ms), "
            f"{study.reference_wall_s:.2f} s. Its own error, bounded by its difference from a run one notch looser "
            f"(the floor: smaller errors are not resolved): {floor}.", ""]


def _defaults(study, fr):
    default = next((o for o in study.outcomes if o.setting.default), None)
    lines = ["## Where the scene's default settings stand", ""]
    if default is None or default.status != "ok":
        return lines + [f"The default settings did not run: {default.message if default else 'not swept'}", ""]
    est = f" + {default.estimate_s:.3f} s for its error estimate" if default.estimate_s else ""
    spreads = [o.spread for o in study.outcomes if o.spread is not None]
    noise = (f" Timing noise: the slowest of a setting's repeats took up to {100 * max(spreads):.0f} % (median "
             f"{100 * sorted(spreads)[len(spreads) // 2]:.0f} %) longer than its fastest, so costs closer than that "
             "do not rank settings." if spreads else " Each setting ran once (--repeat 1): costs are single, noisy "
             "timings.")
    lines.append(f"Default ({_describe(default.setting.scene)}, communication step "
                 f"{default.setting.scene.macro_step * 1e3:g} ms): {default.wall_s:.3f} s{est}.{noise}")
    lines += ["", "| error | measured | its own estimate | on the plant's front | cheapest plant setting with at "
                  "most that error |", "|---|---|---|---|---|"]
    for m in study.metrics:
        e = default.errors.get(m.key)
        on = default in fr[m.key]["plant"]
        ours, our_o = points(study, m, False)
        i = pareto.cheapest_within(ours, max(e, study.floor.get(m.key) or 0.0)) if _finite(e) else None
        best = "-" if i is None else f"{_name(our_o[i])}: {our_o[i].wall_s:.3f} s"
        lines.append(f"| {m.label} ({m.unit}) | {_fmt(e)} | {_fmt(default.estimated.get(m.key))} | "
                     f"{'yes' if on else 'no'} | {best} |")
    return lines + [""]


def _baseline(study, fr):
    if not any(o.setting.baseline for o in study.outcomes):
        return ["## The naive scipy baseline", "",
                "Not run: the baseline integrates the reduced-order plant's chambers and finger in process (this "
                "scene has the pymunk fingers, no closing chamber, or the plant as an FMU).", ""]
    lines = ["## The naive scipy baseline, side by side", "",
             "`solve_ivp` (RK45, LSODA) called once per communication step on the same model (`cosim/baseline.py`:"
             " no Jacobian, no events, the onset and contact read off the communication points). At each point of "
             "the baseline's front, the cheapest plant setting with at most its error, and the cost ratio "
             "(baseline / plant; > 1: the plant is cheaper at equal or better error).", ""]
    for m in study.metrics:
        info = fr[m.key]
        verdict = {True: "the plant's front dominates the baseline at every error level the baseline reaches",
                   False: "the plant's front does **not** dominate the baseline everywhere",
                   None: "no baseline point"}[info["dominates"]]
        lines += [f"### {m.label} ({m.unit}): {verdict}", "",
                  "| baseline | error | wall s | plant | error | wall s | ratio |", "|---|---|---|---|---|---|---|"]
        for theirs, ours, ratio in info["ratios"]:
            plant = ("none reaches it", "-", "-") if ours is None else (
                _name(ours), _fmt(ours.errors[m.key]), f"{ours.wall_s:.3f}")
            lines.append(f"| {_name(theirs)} | {_fmt(theirs.errors[m.key])} | {theirs.wall_s:.3f} | {plant[0]} | "
                         f"{plant[1]} | {plant[2]} | {'-' if ratio is None else f'{ratio:.2f}'} |")
        lines.append("")
    return lines


def _estimates(study):
    """How each plant run's own error estimate compares with its measured error (ratio estimate / measured)."""
    head = ["## The runs' own error estimates against their measured errors", ""]
    if not any(o.estimated.get(m.key) is not None for o in study.outcomes for m in study.metrics):
        return head + ["Not compared: these settings ran without their error estimate (the pymunk fingers' "
                       "windowed half-step twin would double each run's cost).", ""]
    lines = head + ["Ratio estimate / measured over the plant's runs, where the measured error is above three "
                    "times the reference's floor (an estimate that never claims less than a third nor more than "
                    "three times the true error lies in [0.33, 3]).", "",
                    "| error | runs | smallest ratio | largest ratio |", "|---|---|---|---|"]
    for m in study.metrics:
        if not m.estimate:
            continue
        floor = study.floor.get(m.key) or 0.0
        ratios = [o.estimated[m.key] / o.errors[m.key] for o in study.outcomes
                  if o.status == "ok" and not o.setting.baseline and _finite(o.errors.get(m.key))
                  and o.errors[m.key] > 3 * floor and o.errors[m.key] > 0 and _finite(o.estimated.get(m.key))]
        if ratios:
            lines.append(f"| {m.label} | {len(ratios)} | {min(ratios):.2f} | {max(ratios):.2f} |")
    return lines + [""]


def _table(study, fr):
    head = "| family | setting | status | wall s | estimate s | " + " | ".join(
        f"{m.label} {m.unit}" for m in study.metrics) + " | on front |"
    lines = ["## Every run", "", head, "|" + "---|" * (6 + len(study.metrics))]
    for o in study.outcomes:
        mark = " (default)" if o.setting.default else ""
        on = ", ".join(k for k, v in fr.items() if o in v["plant"] or o in v["baseline"]) or "-"
        if o.status != "ok":
            lines.append(f"| {o.setting.family} | {o.setting.label}{mark} | {o.status}: {o.message} | - | - | "
                         + " | ".join("-" for _ in study.metrics) + " | - |")
            continue
        lines.append(f"| {o.setting.family} | {o.setting.label}{mark} | ok | {o.wall_s:.3f} | "
                     f"{_fmt(o.estimate_s) if o.estimate_s else '-'} | "
                     + " | ".join(_fmt(o.errors.get(m.key)) for m in study.metrics) + f" | {on} |")
    return lines


def plot(path, study, fr):
    """accuracy.png: one log-log panel per error (error against wall time), fronts drawn, the default starred."""
    from cosim.plot import new_figure, save

    n = len(study.metrics)
    cols = 3 if n > 4 else 2
    rows = math.ceil(n / cols)
    fig = new_figure(figsize=(5.2 * cols, 4.2 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    families = sorted({o.setting.family for o in study.outcomes})
    marker = dict(zip(families, "osD^v<>ph*"))
    for ax, m in zip(axes.flat, study.metrics):
        floor = study.floor.get(m.key) or 0.0
        hollow = False
        for k, fam in enumerate(families):
            runs = [o for o in study.outcomes
                    if o.setting.family == fam and o.status == "ok" and _finite(o.errors.get(m.key))]
            colour, label = f"C{k}", fam
            for filled in (True, False):
                pts = [(max(o.errors[m.key], floor), o.wall_s) for o in runs
                       if comparable(study, m, o) == filled]
                if pts:
                    hollow |= not filled
                    ax.scatter(*zip(*pts), marker=marker[fam], s=22, alpha=0.8, label=label,
                               facecolor=colour if filled else "none", edgecolor=colour)
                    label = None
        if hollow:
            ax.set_title("hollow: a coarser communication step (fewer points: not on the front)", fontsize=7)
        for side, style, colour in (("plant", "-", "black"), ("baseline", "--", "tab:red")):
            front = sorted(fr[m.key][side], key=lambda o: o.errors[m.key])
            if front:
                xs = [max(o.errors[m.key], floor) for o in front]
                ax.step(xs, [o.wall_s for o in front], style, where="post", color=colour, lw=1.2,
                        label=f"{side} Pareto front")
        d = next((o for o in study.outcomes if o.setting.default and o.status == "ok"), None)
        if d is not None and _finite(d.errors.get(m.key)):
            ax.scatter([max(d.errors[m.key], floor)], [d.wall_s], marker="*", s=200, facecolor="none",
                       edgecolor="black", label="scene default", zorder=5)
        if floor > 0:
            ax.axvline(floor, color="grey", ls=":", lw=1, label="reference floor")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(f"{m.label} error, {m.unit}")
        ax.set_ylabel("wall time, s")
        ax.grid(True, which="both", alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 5), fontsize=8, frameon=False)
    fig.suptitle(f"{study.scene.name}: error against wall time (work-precision), fronts marked")
    fig.tight_layout(rect=(0, 0.08 if rows > 1 else 0.14, 1, 0.96))
    save(fig, path)


def _describe(scene):
    num = scene.numerics
    text = {"esdirk3": f"esdirk3 rtol {num.rtol:g}", "sdirk2": f"sdirk2 step {num.step * 1e3:g} ms",
            "rk4": f"rk4 step {num.step * 1e3:g} ms"}.get(num.method, f"scipy {num.method} rtol {num.rtol:g}")
    if scene.finger == "pymunk":
        chain = scene.chain
        step = f"step_safety {chain.step_safety:g}" if chain.dt is None else f"pymunk step {chain.dt * 1e3:g} ms"
        text += f", coupling step {num.coupling_step * 1e3:g} ms, {chain.N} segments, {step}"
    return text


def _name(o):
    return f"{o.setting.family} {o.setting.label}"


def _fmt(v):
    if v is None:
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "differs"
    return f"{v:.3g}"


def _num(v):
    if v is None:
        return ""
    return repr(float(v)) if isinstance(v, float) else v


def _finite(v):
    return isinstance(v, (int, float)) and math.isfinite(v)
