"""Plots of `hcm tune --verify`: the setpoint steps against the prediction, and the open loop's Bode plot."""

import math

import numpy as np

from cosim.plot import new_figure, save


def step_plot(path, data, report):
    """Each co-simulated step (chamber pressure, kPa, against ms from the step) over the predicted response."""
    fig = new_figure(figsize=(8, 4.5))
    ax = fig.subplots()
    tp, yp = data["predicted"]
    step = data["step"]
    for k, (t, p, goal) in enumerate(data["responses"]):
        start = p[0]
        sign = 1.0 if goal > start else -1.0
        ax.plot(t * 1e3, sign * (p - start) / 1e3, lw=1.0,
                label=f"co-simulated step {k + 1} ({start / 1e3:.0f} -> {goal / 1e3:.0f} kPa)")
    ax.plot(tp * 1e3, yp / 1e3, "k--", lw=1.5, label="python-control prediction")
    ax.axhline(step / 1e3, color="gray", lw=0.6)
    f = report["comparison"]
    ax.set_title(f"{step / 1e3:.0f} kPa setpoint steps around {report['operating_point_kPa']:.0f} kPa: overshoot "
                 f"{f['overshoot_pct']['cosim']:.1f} vs {f['overshoot_pct']['predicted']:.1f} %, rise "
                 f"{f['rise_time_ms']['cosim']:.1f} vs {f['rise_time_ms']['predicted']:.1f} ms", fontsize=9)
    ax.set_xlabel("time from the step [ms]")
    ax.set_ylabel("pressure change, in the step's direction [kPa]")
    ax.set_xlim(0, min(200.0, tp[-1] * 1e3))
    ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    save(fig, path)


def bode_plot(path, result):
    """|L| and arg L of the designed open loop, with the crossover, phase margin and gain margin marked, and the same
    loop sampled as the firmware runs it (``controller.tuning.sampled_loop``, up to the Nyquist frequency) with its
    margins."""
    import control

    w = np.logspace(0, 4.5, 2000)
    mag, phase, _ = control.frequency_response(result.loop, w)
    mag, phase = np.asarray(mag).ravel(), np.degrees(np.unwrap(np.asarray(phase).ravel()))
    gm, pm, w_pc, w_gc = control.margin(result.loop)
    fig = new_figure(figsize=(8, 6))
    a1, a2 = fig.subplots(2, 1, sharex=True)
    a1.semilogx(w, 20 * np.log10(mag))
    a1.axhline(0, color="gray", lw=0.6)
    a1.axvline(w_gc, color="tab:green", ls=":", label=f"crossover {w_gc:.0f} rad/s")
    if math.isfinite(w_pc):
        a1.axvline(w_pc, color="tab:red", ls=":", label=f"gain margin {20 * math.log10(gm):.1f} dB at {w_pc:.0f} rad/s")
        a1.annotate("", xy=(w_pc, 0), xytext=(w_pc, -20 * math.log10(gm)),
                    arrowprops={"arrowstyle": "<->", "color": "tab:red"})
    a1.set_ylabel("|L| [dB]")
    a1.legend(fontsize=8)
    a2.semilogx(w, phase)
    a2.axhline(-180, color="gray", lw=0.6)
    a2.annotate("", xy=(w_gc, -180), xytext=(w_gc, -180 + pm), arrowprops={"arrowstyle": "<->", "color": "tab:green"})
    a2.text(w_gc * 1.1, -180 + pm / 2, f"phase margin {pm:.1f} deg", fontsize=8, color="tab:green")
    a2.set_ylabel("arg L [deg]")
    a2.set_xlabel("frequency [rad/s]")
    from controller.tuning import sampled_loop

    sampled = sampled_loop(result)[0]
    nyquist = math.pi / result.spec.loop_period
    ws = w[w < 0.98 * nyquist]
    smag, sphase, _ = control.frequency_response(sampled, ws)
    sgm, spm, _, s_gc = control.margin(sampled)
    label = (f"sampled at {result.spec.loop_period * 1e3:g} ms, as the firmware runs it (the prediction's): "
             f"phase margin {spm:.1f} deg, gain margin {20 * math.log10(sgm):.1f} dB")
    a1.semilogx(ws, 20 * np.log10(np.asarray(smag).ravel()), "k--", lw=0.9, label=label)
    a2.semilogx(ws, np.degrees(np.unwrap(np.asarray(sphase).ravel())), "k--", lw=0.9)
    a2.plot([s_gc], [-180 + spm], "ko", ms=3)
    a1.legend(fontsize=7)
    fig.suptitle(f"open loop of the firmware's PI pressure loop: kp = {result.kp:.3g} 1/Pa, ki = {result.ki:.3g} "
                 f"1/(Pa s)", fontsize=9)
    fig.tight_layout()
    save(fig, path)
