"""A sweep's results: ``results.csv`` and ``results.parquet`` (one row per sample: index, seed, status, error, the
parameters by their scene keys, the summary's key figures and error estimate, wall time, worker) and ``sweep.png``
(snap time and payload held, or snapped, across the parameter space)."""

import csv
import math

from cosim.sweep import FIGURES

HEAD = (("index", int), ("seed", int), ("status", str), ("error", str))
TAIL = (("wall_s", float), ("worker", str), ("finished_utc", str))


def columns(plan):
    """(name, type) of every result column, in order."""
    return list(HEAD) + [(p.key, int if p.integer else float) for p in plan.params] + \
        [(name, kind) for name, _, kind in FIGURES] + list(TAIL)


def rows_in_order(plan, done):
    return [done[i] for i in range(plan.samples) if i in done]


def write_csv(path, plan, rows):
    cols = columns(plan)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow([name for name, _ in cols])
        for row in rows:
            w.writerow(["" if row.get(name) is None else _text(row[name]) for name, _ in cols])


def write_parquet(path, plan, rows):
    """The same table as Parquet, typed (int64, float64, bool, string; null where a sample has no value)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    types = {int: pa.int64(), float: pa.float64(), bool: pa.bool_(), str: pa.string()}
    cols = columns(plan)
    schema = pa.schema([(name, types[kind]) for name, kind in cols])
    data = {name: [_cast(row.get(name), kind) for row in rows] for name, kind in cols}
    pq.write_table(pa.table(data, schema=schema), path)


def plot(path, scene, plan, rows):
    """sweep.png: the snap's onset (colour, or y with one parameter) over the parameters, samples whose payload
    was not held (or that did not snap) marked, failed samples crossed."""
    from cosim.plot import new_figure, save

    ok = [r for r in rows if r.get("status") == "ok"]
    bad = [r for r in rows if r.get("status") != "ok"]
    payload = any(r.get("payload_held") is not None for r in ok)
    flag, flag_label = ("payload_held", "payload held") if payload else ("snap_triggered", "snapped")
    keys = [p.key for p in plan.params]
    fig = new_figure(figsize=(11, 4.3))
    axes = fig.subplots(1, 2)
    onset = [(r["snap_t_start_s"] * 1e3) if r.get("snap_t_start_s") is not None else math.nan for r in ok]
    if len(keys) == 1:
        x = keys[0]
        axes[0].scatter([r[x] for r in ok], onset, s=18, c="tab:blue", label="snap onset")
        axes[0].set_xlabel(x)
        axes[0].set_ylabel("snap onset, ms")
        axes[1].scatter([r[x] for r in ok], [1.0 if r.get(flag) else 0.0 for r in ok], s=18, c="tab:green")
        axes[1].set_yticks([0, 1], ["no", "yes"])
        axes[1].set_xlabel(x)
        axes[1].set_ylabel(flag_label)
        for ax in axes:
            for r in bad:
                ax.axvline(r[x], color="tab:red", lw=0.8, ls=":")
    else:
        x, y = keys[0], keys[1]
        sc = axes[0].scatter([r[x] for r in ok], [r[y] for r in ok], c=onset, s=22, cmap="viridis")
        fig.colorbar(sc, ax=axes[0], label="snap onset, ms")
        yes = [r for r in ok if r.get(flag)]
        no = [r for r in ok if not r.get(flag)]
        axes[1].scatter([r[x] for r in yes], [r[y] for r in yes], s=22, c="tab:green", label=flag_label)
        axes[1].scatter([r[x] for r in no], [r[y] for r in no], s=22, facecolor="none", edgecolor="tab:orange",
                        label=f"not {flag_label}" if payload else "no snap")
        for ax in axes:
            ax.scatter([r[x] for r in bad], [r[y] for r in bad], marker="x", c="tab:red", s=30, label="failed")
            ax.set_xlabel(x)
            ax.set_ylabel(y)
        axes[1].legend(fontsize=8, loc="best")
        if len(keys) > 2:
            fig.text(0.5, 0.01, f"projected on the first two of {len(keys)} parameters: {', '.join(keys[2:])} "
                                "vary too", ha="center", fontsize=8)
    what = "Monte Carlo" if plan.monte_carlo else "grid"
    fig.suptitle(f"{scene.name}: {len(rows)} samples ({what}), {len(ok)} ran, {len(bad)} failed")
    fig.tight_layout(rect=(0, 0.04, 1, 0.95))
    save(fig, path)


def _cast(v, kind):
    if v is None:
        return None
    if kind is float:
        return float(v)
    if kind is int:
        return int(v)
    if kind is bool:
        return bool(v)
    return str(v)


def _text(v):
    return repr(v) if isinstance(v, float) else v
