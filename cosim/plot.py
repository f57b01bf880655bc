"""The run plot: chamber pressures, valve commands and openings, finger gap, with the snap marked (kPa, ms, mm)."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_run(path, result):
    t = result.time
    col = {k: v for k, (_, v) in result.columns.items()}
    snap = result.summary["snap"]
    payload = "payload_height" in col
    fig, axes = plt.subplots(4 if payload else 3, 1, sharex=True, figsize=(8, 9.5 if payload else 7.5))
    ax_p, ax_v, ax_g = axes[:3]
    ax_p.plot(t, col["chamber_pressure"] / 1e3, label="closing chamber")
    ax_p.plot(t, col["release_chamber_pressure"] / 1e3, label="release chamber")
    ax_p.axhline(result.summary["model"]["snap_pressure_kPa"], color="gray", ls=":", label="static snap pressure")
    ax_p.set_ylabel("gauge pressure [kPa]")
    ax_p.legend(loc="best", fontsize=8)
    for name, style in (("inlet", "-"), ("exhaust", "--"), ("release_inlet", "-"), ("release_exhaust", "--")):
        line, = ax_v.plot(t, col[f"{name}_valve_opening"], style, label=f"{name} opening")
        ax_v.step(t, col[f"{name}_valve_cmd"], style, where="post", color=line.get_color(), alpha=0.35,
                  label=f"{name} command")
    ax_v.set_ylabel("valve [0..1]")
    ax_v.legend(loc="best", fontsize=7, ncol=2)
    ax_g.plot(t, col["finger_gap"] * 1e3, color="k")
    ax_g.set_ylabel("finger gap [mm]")
    axes[-1].set_xlabel("time [s]")
    if payload:
        ax_l = axes[3]
        ax_l.plot(t, col["payload_height"] * 1e3, label="payload height")
        ax_l.plot(t, col["payload_slip"] * 1e3, label="slip from the lift's start")
        ax_l.set_ylabel("payload [mm]")
        ax_l.legend(loc="best", fontsize=8)
    if snap["t_start_s"] is not None:
        for ax in axes:
            ax.axvline(snap["t_start_s"], color="tab:red", lw=0.8)
            if snap.get("t_closed_s") is not None:
                ax.axvline(snap["t_closed_s"], color="tab:green", lw=0.8)
        text = (f"snap: {snap['duration_ms']:.1f} ms from {snap['pressure_kPa']:.0f} kPa" if snap["triggered"]
                else "left the open well, did not close")
        ax_g.annotate(text, (snap["t_start_s"], ax_g.get_ylim()[1]), va="top", fontsize=8, color="tab:red")
    else:
        ax_g.annotate("no snap", (t[0], ax_g.get_ylim()[1]), va="top", fontsize=8)
    fig.suptitle(result.summary["scene"]["name"])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
