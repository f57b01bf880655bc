"""pymunk chain against the angle-coordinate reference (scipy Radau, analytic Jacobian), same discrete chain, N = 16.

Two protocols on the pneumatic ribbon (gravity off): a step push of 3 x the chain's static snap force (times at
which the middle passes w = 0 and -w0/2), and a ramp at F_snap / 0.1 s (the push at which the middle passes w = 0).
Run at the default step (0.5 / omega_max) and at 0.25 / omega_max; prints the relative differences as markdown.

    python benchmarks/reference_check.py
"""

import time

import numpy as np

from plant_models.chain_reference import ChainReference
from plant_models.pymunk_finger import ChainParams, PymunkFingers
from plant_models.ribbon import RIBBON_PNEUMATIC


def crossing(t, w, level):
    i = int(np.argmax(np.asarray(w) < level))
    return t[i - 1] + (level - w[i - 1]) * (t[i] - t[i - 1]) / (w[i] - w[i - 1])


def run_pymunk(chain, law, t_end, stop_below):
    f = PymunkFingers(RIBBON_PNEUMATIC, chain)
    t, w = [0.0], [f.w]
    while f.time < t_end and w[-1] >= stop_below:
        f.step(1e-4, lambda w_, wd: law(f.time))
        t.append(f.time)
        w.append(f.w)
    return np.array(t), np.array(w)


def main():
    chain = ChainParams(N=16, gravity=0.0)
    ref = ChainReference(RIBBON_PNEUMATIC, chain)
    Fs = ref.geom.snap_point()[0]
    w0 = ref.geom.middle(ref.theta_open)
    t0 = time.process_time()
    res, sol = ref.simulate(0.05, lambda t, w, wd: (-3 * Fs, 0.0, 0.0), rtol=1e-8, atol=1e-10,
                            stop_below=-0.5 * w0, t_eval=np.arange(0.0, 0.05, 1e-5))
    step_ref = [crossing(res.t, res.w, 0.0), sol.t_events[0][0]]
    rate = Fs / 0.1
    _, sol = ref.simulate(0.2, lambda t, w, wd: (-rate * t, 0.0, 0.0), rtol=1e-8, atol=1e-10, stop_below=0.0,
                          max_step=2e-4)
    ramp_ref = rate * sol.t_events[0][0]
    print(f"reference: {time.process_time() - t0:.1f} s CPU; step push {3 * Fs:.4f} N, ramp {rate:.4f} N/s")
    print("| pymunk step | t(w=0) ref / pymunk [ms] | t(w=-w0/2) ref / pymunk [ms] | ramp push at w=0 ref / pymunk [N] |"
          " max rel. diff |")
    print("|---|---|---|---|---|")
    for safety in (0.5, 0.25):
        c = ChainParams(N=16, gravity=0.0, step_safety=safety)
        t, w = run_pymunk(c, lambda t_: -3 * Fs, 0.05, -0.5 * w0)
        step_p = [crossing(t, w, 0.0), crossing(t, w, -0.5 * w0)]
        t, w = run_pymunk(c, lambda t_: -rate * t_, 0.2, 0.0)
        ramp_p = rate * crossing(t, w, 0.0)
        rel = max(abs(p / r - 1) for p, r in zip(step_p + [ramp_p], step_ref + [ramp_ref]))
        print(f"| {safety} / omega_max | {step_ref[0] * 1e3:.3f} / {step_p[0] * 1e3:.3f} | "
              f"{step_ref[1] * 1e3:.3f} / {step_p[1] * 1e3:.3f} | {ramp_ref:.5f} / {ramp_p:.5f} | {rel * 100:.2f} % |")


if __name__ == "__main__":
    main()
