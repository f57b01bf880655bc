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


def new_figure(**kwargs):
    """A Figure drawn by Agg, outside pyplot: the process's backend and a caller's own pyplot figures are left as
    they are, and nothing global keeps the figure. ``kwargs``: Figure's (``figsize`` in inches, ``dpi``)."""
    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def warm_up():
    """Draw a small figure into memory: the font, the text-layout caches and the PNG encoder are loaded on first
    use, which the plot worker pays for this way while the run goes, not after it."""
    import io

    fig = new_figure(figsize=(3, 2))
    ax = fig.subplots()
    ax.plot([0.0, 1.0], [0.0, 1.0], label="warm-up")
    ax.set_ylabel("gauge pressure [kPa]")
    ax.legend(**LEGEND)
    save(fig, io.BytesIO())


DPI = 110


def plot_run(path, result):
    """Write the run's plot to ``path`` (PNG)."""
    save(figure(result), path)


def save(fig, path, dpi=DPI):
    """``fig`` as PNG to ``path`` (a file name or a binary file object), ``dpi`` pixels per inch."""
    fig.savefig(path, format="png", dpi=dpi, pil_kwargs={"compress_level": 3})    # zlib 3: a third of level 6's time, ~10 % larger


def figure(result):
    """The run's figure (matplotlib, Agg): its panels, events and title."""
    t, col = _plotted(result)
    return RunFigure(col, (float(t[0]), float(t[-1]))).fill(result)


def _plotted(result):
    """(time in s, {signal: array}) of what a plot of ``result`` shows."""
    t, columns = result.plot if getattr(result, "plot", None) else (result.time, result.columns)
    return t, {k: v for k, (_, v) in columns.items()}


class RunFigure:
    """A run's figure in two parts. ``RunFigure(signals, span)`` lays out what the scene records: the panels,
    the traces (empty), their labels and legends, the time axis; ``fill(result)`` then puts in the data, the
    model's snap pressure, the events and the title, and returns the figure. The plot worker builds and draws the
    first part while the run still goes (``draw_ahead``): the ticks, the text layout and the renderer are then made,
    and the final draw reuses them."""

    def __init__(self, signals, span):
        """``signals``: the names the run records; ``span``: its (start, end) time, s."""
        self.signals = frozenset(signals)
        self.panels = panels(self.signals)
        self.height = 1.2 + 2.1 * len(self.panels)
        self.fig = new_figure(figsize=(10, self.height), dpi=DPI)
        self.axes = self.fig.subplots(len(self.panels), 1, sharex=True, squeeze=False)[:, 0]
        self.traces = []                         # (line, signal, SI to the plotted unit)
        self._span = tuple(span)
        for ax, name in zip(self.axes, self.panels):
            LAYOUT[name](self, ax)
        self.axes[-1].set_xlabel("time [s]")
        # fixed margins (inches): the legends outside on the right, the title on top. tight_layout measured every
        # tick label to arrive at about these, and took a third of the plot's time
        self.fig.subplots_adjust(left=0.075, right=0.75, bottom=0.55 / self.height, top=1 - 0.45 / self.height,
                                 hspace=0.12)

    def trace(self, ax, signal, *style, unit=None, steps=False, **kwargs):
        """An empty line of ``signal`` on ``ax``, shown in ``unit`` (a function of the SI array: ``_kPa``, ``_mm``);
        ``steps``: drawn as a step after each sample."""
        if steps:
            kwargs["drawstyle"] = "steps-post"
        line, = ax.plot(self._span, (0.0, 0.0), *style, **kwargs)
        self.traces.append((line, signal, unit))
        return line

    def draw_ahead(self, stop=None):
        """Draw the empty panels into memory, so that the final draw finds their ticks and text laid out; a panel at
        a time, and none more once ``stop()`` is true (the data have come: drawing ahead would only delay them)."""
        renderer = self.fig.canvas.get_renderer()
        for ax in self.axes:
            if stop is not None and stop():
                return
            ax.draw(renderer)

    def fill(self, result):
        """The figure of ``result`` (its signals must be the layout's)."""
        t, col = _plotted(result)
        if frozenset(col) != self.signals:
            raise ValueError(f"the run recorded {sorted(col)}, the layout was made for {sorted(self.signals)}")
        summary = result.summary
        for line, signal, unit in self.traces:
            line.set_data(t, col[signal] if unit is None else unit(col[signal]))
        if "pressure" in self.panels and "snap_pressure_kPa" in summary["model"]:
            ax = self.axes[self.panels.index("pressure")]
            ax.axhline(summary["model"]["snap_pressure_kPa"], color="gray", ls=":", label="static snap pressure")
            ax.legend(**LEGEND)
        _mark_events(self.axes, summary)
        for ax in self.axes:
            ax.relim()
            ax.autoscale_view()
        self.fig.suptitle(f"{summary['scene']['name']}: {headline(summary)}", fontsize=10)
        return self.fig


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


def _kPa(pa):
    return pa / 1e3


def _mm(m):
    return m * 1e3


def _pressure(rf, ax):
    for name, label in (("chamber_pressure", "closing chamber"), ("release_chamber_pressure", "release chamber")):
        if name in rf.signals:
            rf.trace(ax, name, unit=_kPa, label=label)
    ax.set_ylabel("gauge pressure [kPa]")
    ax.legend(**LEGEND)


def _valves(rf, ax):
    for name, style in VALVES:
        if f"{name}_valve_opening" not in rf.signals:
            continue
        line = rf.trace(ax, f"{name}_valve_opening", style, label=f"{name} opening")
        if f"{name}_valve_cmd" in rf.signals:
            rf.trace(ax, f"{name}_valve_cmd", style, steps=True, color=line.get_color(), alpha=0.35,
                     label=f"{name} command")
    ax.set_ylabel("valve [0..1]")
    ax.legend(**LEGEND)


def _push(rf, ax):
    rf.trace(ax, "push_force", color="tab:brown", label="motor push")
    ax.set_ylabel("push [N]")
    ax.legend(**LEGEND)


def _gap(rf, ax):
    rf.trace(ax, "finger_gap", color="k", unit=_mm, label="finger gap")
    ax.set_ylabel("finger gap [mm]")


def _payload(rf, ax):
    rf.trace(ax, "payload_height", unit=_mm, label="payload height")
    if "payload_slip" in rf.signals:
        rf.trace(ax, "payload_slip", unit=_mm, label="slip from the lift's start")
    ax.set_ylabel("payload [mm]")
    ax.legend(**LEGEND)


LAYOUT = {"pressure": _pressure, "valves": _valves, "push": _push, "gap": _gap, "payload": _payload}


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
