"""Span W against the prestressing distance D: the pymunk chain's open state beside Eq. 2 and the paper's point.

W is the centre-line gap between the ribbons' middles in the open state, gap = L_f + 2 (w0 cos(tilt) - c/2 sin(tilt))
(docs/architecture.md). Eq. 2's first equality, W = L_f + 2 u(l), with u(l) the planar (shallow, inextensible)
buckled-beam deflection w0 = (2/pi) sqrt(D 2l); its second equality needs the integration constant A_1 of Eq. 4,
which the paper does not give, so it cannot be evaluated. Prints a markdown table and writes docs/img/span_vs_D.png.

    python docs/make_span_plot.py
"""

import math
from pathlib import Path

import numpy as np

from plant_models.pymunk_finger import ChainGeometry, ChainParams
from plant_models.ribbon import RIBBON_MOTOR, gap, open_deflection

PAPER_POINT = (20.0, 86.0)          # D mm, W mm at a 10 deg tilt (paper Fig. 3B/3C)
TILTS_DEG = (0.0, 10.0)


def chain_span(D, tilt_deg, N=32):
    r = RIBBON_MOTOR.with_(D=D, tilt=math.radians(tilt_deg))
    g = ChainGeometry(r, ChainParams(N=N))
    return gap(r, g.middle(g.open_state()[0]))


def theory_span(D, tilt_deg):
    r = RIBBON_MOTOR.with_(D=D, tilt=math.radians(tilt_deg))
    return gap(r, open_deflection(r))


def main():
    Ds = np.arange(10.0, 41.0, 5.0)
    rows = {t: ([chain_span(D * 1e-3, t) * 1e3 for D in Ds], [theory_span(D * 1e-3, t) * 1e3 for D in Ds])
            for t in TILTS_DEG}
    print("| D [mm] | chain N=32, 0 deg [mm] | Eq. 2, 0 deg [mm] | chain N=32, 10 deg [mm] | Eq. 2, 10 deg [mm] |"
          " paper [mm] |")
    print("|---|---|---|---|---|---|")
    for i, D in enumerate(Ds):
        paper = f"{PAPER_POINT[1]:.0f}" if D == PAPER_POINT[0] else ""
        print(f"| {D:.0f} | {rows[0.0][0][i]:.1f} | {rows[0.0][1][i]:.1f} | {rows[10.0][0][i]:.1f} |"
              f" {rows[10.0][1][i]:.1f} | {paper} |")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4))
    for t, style in zip(TILTS_DEG, ("-", "--")):
        ax.plot(Ds, rows[t][0], "o" + style, label=f"pymunk chain N = 32, tilt {t:.0f} deg")
        ax.plot(Ds, rows[t][1], style, color="gray", label=f"Eq. 2, L_f + 2 u(l) planar, tilt {t:.0f} deg")
    ax.plot(*PAPER_POINT, "r*", markersize=14, label="paper: 86 mm at D = 20 mm, 10 deg")
    ax.set_xlabel("prestressing distance D [mm]")
    ax.set_ylabel("span W (centre-line gap at the middles) [mm]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = Path(__file__).parent / "img" / "span_vs_D.png"
    out.parent.mkdir(exist_ok=True)
    fig.savefig(out, dpi=120)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
