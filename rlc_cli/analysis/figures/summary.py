"""`--kind cost` (per iteration, or per run as a point with its seed range for one-iteration runs) and
`--kind solve_time` (the per-step solve time per method, a box on a log axis)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from . import style
from .data import RunData, groups, legend_label


def iteration_costs(d: RunData) -> np.ndarray:
    """iterations.parquet `cost` (stage costs plus a terminal cost); the step table's sums if that file is
    unreadable (then without a terminal cost)."""
    if d.iterations is not None and "cost" in d.iterations.columns:
        return d.iterations["cost"].to_numpy(float)
    return d.steps.groupby("iteration")["stage_cost"].sum().to_numpy(float)


def _style(m: RunData) -> tuple[str, object]:
    return style.method_color(m.method), style.VARIANT_STYLES[m.variant % len(style.VARIANT_STYLES)]


def cost(data: list[RunData], states=None, iteration=None):
    gs = groups(data)
    one = all(len(iteration_costs(d)) <= 1 for d in data)
    with style.styled():
        fig, ax = plt.subplots(figsize=(max(3.6, 1.0 + 0.9 * len(gs)) if one else 5.2, 3.0), layout="constrained")
        handles = {}
        if one:  # one value per run: the mean and the min-max over seeds per method, each seed a dot
            rng = np.random.default_rng(0)
            for i, (label, members) in enumerate(gs.items()):
                color, _ = _style(members[0])
                v = np.array([iteration_costs(m).sum() for m in members])
                ax.scatter(i + rng.uniform(-0.12, 0.12, v.size), v, s=9, color=color, alpha=0.45, lw=0)
                h = ax.errorbar([i], [v.mean()], yerr=[[v.mean() - v.min()], [v.max() - v.mean()]], fmt="o",
                                color=color, ms=5, capsize=4, lw=1.2, label=legend_label(label, members))
                handles[legend_label(label, members)] = h
            ax.set_xticks(range(len(gs)), [legend_label(k, v) for k, v in gs.items()], rotation=20, ha="right")
            ax.set_xlim(-0.6, len(gs) - 0.4)
            ax.set_ylabel(f"total cost per run [{style.DIMENSIONLESS}]")
            ax.grid(axis="x", visible=False)
        else:
            for label, members in gs.items():
                color, ls = _style(members[0])
                cs = [iteration_costs(m) for m in members]
                n = min(len(c) for c in cs)
                Y = np.vstack([c[:n] for c in cs])
                it = np.arange(n)
                (line,) = ax.plot(it, Y.mean(axis=0), color=color, ls=ls, marker="o", ms=3,
                                  label=legend_label(label, members))
                if len(members) > 1:
                    ax.fill_between(it, Y.min(axis=0), Y.max(axis=0), color=color, alpha=0.18, lw=0)
                handles[line.get_label()] = line
            ax.set_xlabel(f"iteration [{style.DIMENSIONLESS}]")
            ax.set_ylabel(f"cost per iteration [{style.DIMENSIONLESS}]")
            allc = np.concatenate([iteration_costs(d) for d in data])
            if np.all(allc > 0) and allc.max() / allc.min() > 100:
                ax.set_yscale("log")
        style.method_legend(fig, handles)
    return fig


def solve_time(data: list[RunData], states=None, iteration=None):
    """Solve time of the steps that solved something (solve_ms > 0: controllers that solve every P steps or once
    per trial log 0 in between, docs/outputs.md), pooled over the seeds, on a log axis."""
    gs = groups(data)
    with style.styled():
        fig, ax = plt.subplots(figsize=(max(3.6, 1.0 + 0.9 * len(gs)), 3.0), layout="constrained")
        vals, labels, handles = [], [], {}
        for label, members in gs.items():
            v = np.concatenate([m.steps["solve_ms"].to_numpy(float) for m in members])
            vals.append(v[v > 0] if np.any(v > 0) else np.array([np.nan]))
            labels.append(legend_label(label, members))
        bp = ax.boxplot(vals, whis=(5, 95), widths=0.55, patch_artist=True, showfliers=True,
                        flierprops=dict(ms=2, alpha=0.4), medianprops=dict(color="black", lw=1.0))
        for box, members, lab in zip(bp["boxes"], gs.values(), labels):
            color, _ = _style(members[0])
            box.set(facecolor=color, alpha=0.55, edgecolor=color)
            handles[lab] = box
        ax.set_yscale("log")
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=20, ha="right")
        ax.set_ylabel("solve time per step [ms]")
        ax.grid(axis="x", visible=False)
        style.method_legend(fig, handles)
    return fig
