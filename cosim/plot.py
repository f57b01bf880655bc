"""The run plot (kPa, ms, mm): one panel per thing the scene has, every grasp and release marked.

Panels: chamber pressures (scenes with chambers, with the model's static snap pressure), valve commands and openings
(scenes with valves), the motor's push (motor scenes), the finger gap (always), the payload's height and slip
(payload scenes). Legends sit outside the axes, and what happened is said in the title, so nothing covers a trace.
A long run is plotted from its recorder's min/max envelope (``cosim.recorder``).
"""

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure        # not pyplot: no backend machinery to import, nothing global to close

MARKS = (("grasps", "t_start_s", "tab:red", "--", "grasp starts (leaves the open well)"),
         ("grasps", "t_closed_s", "tab:green", "-", "closed (pad contact)"),
         ("releases", "t_start_s", "tab:purple", "--", "release starts (pads let go)"),
         ("releases", "t_open_s", "tab:blue", "-", "open (gap in the open band)"))
VALVES = (("inlet", "-"), ("exhaust", "--"), ("release_inlet", "-"), ("release_exhaust", "--"))
LEGEND = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "borderaxespad": 0.0, "fontsize": 7}


def panels(col):
    """The panels a run's columns call for, in order: names of the ``_draw_*`` functions below."""
    names = []
    if "chamber_pressure" in col or "release_chamber_pressure" in col:
        names.append("pressure")
    if any(f"{v}_valve_opening" in col for v, _ in VALVES):
        names.append("valves")
    if "push_force" in col and "chamber_pressure" not in col:
        names.append("push")
    names.append("gap")
    if "payload_height" in col:
        names.append("payload")
    return names


def warm_up():
    """Draw a small figure into memory: the font, the text-layout caches and the PNG encoder are loaded on first
    use, which the plot worker pays for this way while the run goes, not after it."""
    import io

    fig = Figure(figsize=(3, 2))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.plot([0.0, 1.0], [0.0, 1.0], label="warm-up")
    ax.set_ylabel("gauge pressure [kPa]")
    ax.legend(**LEGEND)
    fig.savefig(io.BytesIO(), format="png", dpi=110, pil_kwargs={"compress_level": 3})


def plot_run(path, result):
    """Write the run's plot to ``path`` (PNG)."""
    fig = figure(result)
    fig.savefig(path, dpi=110, pil_kwargs={"compress_level": 3})    # zlib 3: a third of level 6's time, ~10 % larger


def figure(result):
    """The run's figure (matplotlib, Agg): its panels, events and title."""
    t, columns = result.plot if getattr(result, "plot", None) else (result.time, result.columns)
    col = {k: v for k, (_, v) in columns.items()}
    summary = result.summary
    names = panels(col)
    height = 1.2 + 2.1 * len(names)
    fig = Figure(figsize=(10, height))
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)
    axes = axes[:, 0]
    for ax, name in zip(axes, names):
        DRAW[name](ax, t, col, summary)
    _mark_events(axes, summary)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{summary['scene']['name']}: {headline(summary)}", fontsize=10)
    # fixed margins (inches): the legends outside on the right, the title on top. tight_layout measured every tick
    # label to arrive at about these, and took a third of the plot's time
    fig.subplots_adjust(left=0.075, right=0.75, bottom=0.55 / height, top=1 - 0.45 / height, hspace=0.12)
    return fig


def headline(summary):
    """What happened, for the title: the first snap (duration, pressure where there is one), or no snap."""
    snap = summary["snap"]
    if snap["t_start_s"] is None:
        return "no snap"
    if not snap["triggered"]:
        return "left the open well, did not close"
    text = f"snap in {snap['duration_ms']:.1f} ms"
    if snap.get("pressure_kPa") is not None:
        text += f" from {snap['pressure_kPa']:.0f} kPa"
    n_g, n_r = len(summary.get("grasps", ())), len(summary.get("releases", ()))
    if n_g > 1 or n_r:
        text += f"; {n_g} grasp{'s' if n_g != 1 else ''}, {n_r} release{'s' if n_r != 1 else ''}"
    return text


def _draw_pressure(ax, t, col, summary):
    for name, label in (("chamber_pressure", "closing chamber"), ("release_chamber_pressure", "release chamber")):
        if name in col:
            ax.plot(t, col[name] / 1e3, label=label)
    if "snap_pressure_kPa" in summary["model"]:
        ax.axhline(summary["model"]["snap_pressure_kPa"], color="gray", ls=":", label="static snap pressure")
    ax.set_ylabel("gauge pressure [kPa]")
    ax.legend(**LEGEND)


def _draw_valves(ax, t, col, summary):
    for name, style in VALVES:
        if f"{name}_valve_opening" not in col:
            continue
        line, = ax.plot(t, col[f"{name}_valve_opening"], style, label=f"{name} opening")
        if f"{name}_valve_cmd" in col:
            ax.step(t, col[f"{name}_valve_cmd"], style, where="post", color=line.get_color(), alpha=0.35,
                    label=f"{name} command")
    ax.set_ylabel("valve [0..1]")
    ax.legend(**LEGEND)


def _draw_push(ax, t, col, summary):
    ax.plot(t, col["push_force"], color="tab:brown", label="motor push")
    ax.set_ylabel("push [N]")
    ax.legend(**LEGEND)


def _draw_gap(ax, t, col, summary):
    ax.plot(t, col["finger_gap"] * 1e3, color="k", label="finger gap")
    ax.set_ylabel("finger gap [mm]")


def _draw_payload(ax, t, col, summary):
    ax.plot(t, col["payload_height"] * 1e3, label="payload height")
    if "payload_slip" in col:
        ax.plot(t, col["payload_slip"] * 1e3, label="slip from the lift's start")
    ax.set_ylabel("payload [mm]")
    ax.legend(**LEGEND)


DRAW = {"pressure": _draw_pressure, "valves": _draw_valves, "push": _draw_push, "gap": _draw_gap,
        "payload": _draw_payload}


def _mark_events(axes, summary):
    """A vertical line at every grasp's start and close and every release's start and open, in the gap panel's
    legend (one entry per kind)."""
    gap_ax = axes[[ax.get_ylabel() for ax in axes].index("finger gap [mm]")]
    for section, key, color, style, label in MARKS:
        times = [e[key] for e in summary.get(section, ()) if e.get(key) is not None]
        for k, x in enumerate(times):
            for ax in axes:
                ax.axvline(x, color=color, ls=style, lw=0.8, label=label if ax is gap_ax and k == 0 else None)
    gap_ax.legend(**LEGEND)
