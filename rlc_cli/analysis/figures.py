"""Paper-style figures from the parquet files (`rlc plot`): matplotlib, Agg backend, PNG or PDF.

Kinds:
  trajectory   states (and inputs) against time with the constraint bounds, one line per run
  parameters   the learned interval [theta_lo, theta_hi] against time, theta_hat and the true theta
  cost         cost per iteration, one line per run
  solve_time   distribution of the per-step solve time, one box per controller
Each function returns the Figure so tests can check the artists' data.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from .runs import Run  # noqa: E402

UNITS = {"z": "m", "z_dot": "m/s", "thrust": "N", "inv_mass": "1/kg"}
plt.rcParams.update({"figure.dpi": 120, "axes.grid": True, "grid.alpha": 0.3, "axes.spines.top": False,
                     "axes.spines.right": False, "legend.frameon": False, "font.size": 9})


def steps_table(run: Run) -> dict:
    files = sorted((run.path / "steps").glob("iter-*.parquet"))
    if not files:
        raise FileNotFoundError(f"{run.path} has no finished iteration (steps/iter-*.parquet)")
    import pyarrow as pa
    return pa.concat_tables([pq.read_table(f) for f in files]).to_pydict()


def _label(run: Run, many: bool) -> str:
    m = run.meta
    return f"{m.get('controller')} s{m.get('seed')}" if many else str(m.get("controller"))


def _time(t: dict) -> np.ndarray:
    it = np.asarray(t["iteration"])
    tt = np.asarray(t["t"], float)
    if it.max() == 0:
        return tt
    dt = np.diff(tt[it == 0]).min() if np.sum(it == 0) > 1 else 1.0
    return np.asarray(t["step"]) * dt + it * (np.sum(it == 0) * dt)  # iterations one after the other


def _unit(name: str) -> str:
    return f" [{UNITS[name]}]" if name in UNITS else ""


def plot_trajectory(runs: list[Run]):
    tabs = [steps_table(r) for r in runs]
    states = [k[2:] for k in tabs[0] if k.startswith("x_")]
    inputs = [k[2:] for k in tabs[0] if k.startswith("u_") and not k.startswith("u_applied_")]
    names = [("x_", s) for s in states] + [("u_", u) for u in inputs]
    fig, axes = plt.subplots(len(names), 1, figsize=(6.5, 1.9 * len(names)), sharex=True, squeeze=False)
    design = _bounds(runs[0])
    for ax, (pre, name) in zip(axes[:, 0], names):
        for r, t in zip(runs, tabs):
            ax.plot(_time(t), t[pre + name], lw=1.1, label=_label(r, len(runs) > 1))
        lo, hi = design.get(name, (None, None))
        for b in (lo, hi):
            if b is not None and np.isfinite(b):
                ax.axhline(b, color="tab:red", lw=0.9, ls="--")
        ax.set_ylabel(name.replace("_", " ") + _unit(name))
    axes[-1, 0].set_xlabel("time [s]")
    axes[0, 0].legend(loc="best", ncol=min(3, len(runs)))
    fig.tight_layout()
    return fig


def _bounds(run: Run) -> dict:
    """Box bounds per state/input name from the resolved config (altitude and linear plants)."""
    cfg = run.config().get("plant", {})
    out = {}
    if cfg.get("name") == "quadrotor_altitude":
        out = {"z": (cfg.get("z_min"), cfg.get("z_max")), "z_dot": (-cfg.get("vz_max", np.inf), cfg.get("vz_max")),
               "thrust": (0.0, cfg.get("thrust_max"))}
    return out


def plot_parameters(runs: list[Run]):
    """One panel per parameter name found in any run (a sweep may mix parameterisations, e.g. 1/m and eps/m);
    each run is drawn in the panels of the parameters it has."""
    tabs = [steps_table(r) for r in runs]
    params: list[str] = []
    for t in tabs:
        params += [k[len("theta_true_"):] for k in t if k.startswith("theta_true_") and k[11:] not in params]
    if not params:
        raise ValueError("no parameters to plot: these runs learn none (e.g. SQP-ILC)")
    fig, axes = plt.subplots(len(params), 1, figsize=(6.5, 2.2 * len(params)), sharex=True, squeeze=False)
    for ax, p in zip(axes[:, 0], params):
        truth_drawn = False
        for i, (r, t) in enumerate(zip(runs, tabs)):
            if f"theta_true_{p}" not in t:
                continue
            tt = _time(t)
            col = f"C{i}"
            ax.fill_between(tt, t[f"theta_lo_{p}"], t[f"theta_hi_{p}"], color=col, alpha=0.2, lw=0,
                            label=f"Theta_k {_label(r, len(runs) > 1)}")
            ax.plot(tt, t[f"theta_hat_{p}"], color=col, lw=1.0, label=f"theta_hat {_label(r, len(runs) > 1)}")
            if not truth_drawn:
                ax.plot(tt, t[f"theta_true_{p}"], color="k", lw=1.2, ls=":", label="theta true")
                truth_drawn = True
        ax.set_ylabel(p.replace("_", " ") + _unit(p))
    axes[-1, 0].set_xlabel("time [s]")
    axes[0, 0].legend(loc="best", fontsize=7)
    fig.tight_layout()
    return fig


def plot_cost(runs: list[Run]):
    fig, ax = plt.subplots(figsize=(5.5, 3.0))
    for r in runs:
        it = pq.read_table(r.path / "iterations.parquet").to_pydict()
        ax.plot(it["iteration"], it["cost"], marker="o", ms=3, lw=1.1, label=_label(r, len(runs) > 1))
    ax.set_xlabel("iteration")
    ax.set_ylabel("cost per iteration")
    ax.legend(loc="best")
    fig.tight_layout()
    return fig


def plot_solve_time(runs: list[Run]):
    groups: dict[str, list[float]] = {}
    for r in runs:
        groups.setdefault(str(r.meta.get("controller")), []).extend(steps_table(r)["solve_ms"])
    fig, ax = plt.subplots(figsize=(1.2 + 1.3 * len(groups), 3.2))
    names = sorted(groups)
    ax.boxplot([groups[n] for n in names], showfliers=True, whis=(5, 95))
    ax.set_xticks(range(1, len(names) + 1), names, rotation=20)
    ax.set_ylabel("solve time per step [ms]")
    fig.tight_layout()
    return fig


KINDS = {"trajectory": plot_trajectory, "parameters": plot_parameters, "cost": plot_cost,
         "solve_time": plot_solve_time}


def save(fig, out: Path) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return out
