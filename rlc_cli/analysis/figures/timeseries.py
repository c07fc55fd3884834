"""`--kind trajectory` (states and inputs over time, a grid) and `--kind parameters` (the parameter set Theta_k over
time; for two parameters also as boxes in the parameter plane at a few times). One colour per method, the seeds of
a method as the mean and a min-max band; limits from the data, the constraints and the reference as lines."""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.gridspec import GridSpec
from matplotlib.patches import Rectangle

from . import style
from .data import RunData, aggregate, groups, legend_label, one_plant, reference_of, select


def _layout(n_states: int, n_inputs: int) -> tuple[int, int, int, int]:
    """(columns of the state rows, columns of the input rows, state rows, input rows): the 12 quadrotor states as
    position / velocity / attitude / rates rows of 3, 4 states as 2 x 2, fewer stacked; the inputs below."""
    cs = 3 if n_states >= 6 and n_states % 3 == 0 else (2 if n_states >= 4 else 1)
    cu = 1 if cs == 1 else min(max(n_inputs, 1), 4)
    return cs, cu, math.ceil(n_states / cs), math.ceil(n_inputs / cu) if n_inputs else 0


def _grid(fig, n_states: int, n_inputs: int) -> list:
    """(axes, whether it is the last row of its block) for the states and the inputs, in one GridSpec (its width
    the lcm of the two column counts)."""
    cs, cu, rows_s, rows_u = _layout(n_states, n_inputs)
    ncol = math.lcm(cs, cu)
    gs = GridSpec(rows_s + rows_u, ncol, figure=fig)
    axes = []
    for i in range(n_states):
        r, c = divmod(i, cs)
        axes.append((fig.add_subplot(gs[r, c * ncol // cs:(c + 1) * ncol // cs]), i + cs >= n_states))
    for i in range(n_inputs):
        r, c = divmod(i, cu)
        axes.append((fig.add_subplot(gs[rows_s + r, c * ncol // cu:(c + 1) * ncol // cu]), i + cu >= n_inputs))
    return axes


def draw_group(ax, label: str, members: list[RunData], series) -> tuple[object, np.ndarray]:
    """The mean over the members' (t, y) series and their min-max band; (the line, the values drawn)."""
    m0 = members[0]
    color, ls = style.method_color(m0.method), style.VARIANT_STYLES[m0.variant % len(style.VARIANT_STYLES)]
    t, mean, lo, hi = aggregate([series(m) for m in members])
    (line,) = ax.plot(t, mean, color=color, ls=ls, label=legend_label(label, members))
    if len(members) > 1:
        ax.fill_between(t, lo, hi, color=color, alpha=0.18, lw=0)
    return line, np.concatenate([lo, hi])


def limits(ax, values: np.ndarray, lines: list[tuple[str, float]], used: dict, names: dict) -> None:
    """y limits from the data (8 % margin); a constraint or reference line is drawn where it lies within one data
    span of the data, so a far bound (+-10 m/s) does not flatten the traces."""
    v = values[np.isfinite(values)]
    if v.size == 0:
        return
    lo, hi = float(v.min()), float(v.max())
    span = max(hi - lo, 1e-6 * max(1.0, abs(hi)), 1e-9)
    for kind, y in lines:
        if np.isfinite(y) and lo - span <= y <= hi + span:
            ax.axhline(y, **style.KEY[kind])
            used[kind] = names[kind]
            lo, hi = min(lo, y), max(hi, y)
    pad = 0.08 * max(hi - lo, span)
    ax.set_ylim(lo - pad, hi + pad)


def reference_steps(ax, refs: list[tuple[RunData, np.ndarray, np.ndarray]], used: dict) -> np.ndarray:
    """The flown set-point as a step line over time, one per distinct (t, x_ref) series of the groups (`refs`: the
    group's first run, its time, its set-point), in the key's reference style, in the method's colour where the
    groups flew different ones; the values drawn (for the limits). Gid "reference" (the tests read it back)."""
    distinct: list[tuple[RunData, np.ndarray, np.ndarray]] = []
    for d, t, y in refs:
        if not any(len(t) == len(t2) and np.allclose(t, t2) and np.allclose(y, y2, equal_nan=True)
                   for _, t2, y2 in distinct):
            distinct.append((d, t, y))
    for d, t, y in distinct:
        kw = dict(style.KEY["reference"])
        if len(distinct) > 1:
            kw["color"] = style.method_color(d.method)
        ax.plot(t, y, drawstyle="steps-post", gid="reference", **kw)
    if distinct:
        used["reference"] = "reference"
    return np.concatenate([y for _, _, y in distinct]) if distinct else np.zeros(0)


def trajectory(data: list[RunData], states: list[str] | None = None, iteration: int | None = None):
    """States (then inputs) over time; `states` picks names (states or inputs) from the step table."""
    one_plant(data, "trajectory")
    d0 = data[0]
    names = list(states) if states else d0.model_states + d0.inputs
    for n in names:
        try:
            d0.column(n)
        except KeyError:
            have = sorted({c[2:] for c in d0.steps.columns if c[:2] in ("x_", "y_", "u_")
                           and not c.startswith("u_applied_")})
            raise ValueError(f"--states: {n!r} is not a state or input of {d0.path.name} "
                             f"(has: {', '.join(have)})") from None
    st = [n for n in names if not d0.column(n).startswith("u_")]
    inp = [n for n in names if d0.column(n).startswith("u_")]
    names = st + inp
    cs, cu, rows_s, rows_u = _layout(len(st), len(inp))
    with style.styled():
        fig = plt.figure(figsize=(max(4.0, 2.6 * max(cs, cu)) + 0.8, 1.5 * (rows_s + rows_u) + 0.5),
                         layout="constrained")
        axes = _grid(fig, len(st), len(inp))
        handles, used, note = {}, {}, ""
        keynames = {"constraint": "constraint", "reference": "reference"}
        for (ax, bottom), name in zip(axes, names):
            col = d0.column(name)
            drawn = []
            for label, members in groups(data).items():
                def series(m, col=col):
                    rows_, t, _ = select(m.steps, m.dt, iteration)
                    return t, rows_[col].to_numpy(float)
                line, vals = draw_group(ax, label, members, series)
                handles.setdefault(line.get_label(), line)
                drawn.append(vals)
            note = select(d0.steps, d0.dt, iteration)[2]
            lo, hi = d0.bounds.get(name, (np.nan, np.nan))
            extra = [("constraint", lo), ("constraint", hi)]
            if not col.startswith("u_"):
                refs, varies = [], False
                for members in groups(data).values():  # what each group flew: ref_<name>, else the constant
                    rows_, t, _ = select(members[0].steps, members[0].dt, iteration)
                    y, v = reference_of(members[0], rows_, name)
                    if y is not None:
                        refs.append((members[0], t, y))
                        varies |= v
                if varies:
                    drawn.append(reference_steps(ax, refs, used))
                elif name in d0.reference:
                    extra.append(("reference", d0.reference[name]))
            limits(ax, np.concatenate(drawn), extra, used, keynames)
            ax.set_ylabel(style.axis_label(d0.plant, name, units=d0.units))
            if bottom:
                ax.set_xlabel("time [s]" + (f" ({note})" if note else ""))
        style.method_legend(fig, handles)
        style.key_legend(fig, used)
    return fig


def _param_band(ax, label, members, p, iteration):
    m0 = members[0]
    color, ls = style.method_color(m0.method), style.VARIANT_STYLES[m0.variant % len(style.VARIANT_STYLES)]
    def ser(col):
        out = []
        for m in members:
            rows, t, _ = select(m.steps, m.dt, iteration)
            out.append((t, rows[col].to_numpy(float)))
        return aggregate(out)
    t, lo, _, _ = ser(f"theta_lo_{p}")
    _, hi, _, _ = ser(f"theta_hi_{p}")
    _, hat, _, _ = ser(f"theta_hat_{p}")
    if np.ptp(lo) > 0 or np.ptp(hi) > 0:  # a learned set as a band; a fixed one (the prior) as its two bounds
        ax.fill_between(t, lo, hi, color=color, alpha=0.15, lw=0)
    ax.plot(t, lo, color=color, ls=ls, lw=0.8)
    ax.plot(t, hi, color=color, ls=ls, lw=0.8)
    (line,) = ax.plot(t, hat, color=color, ls=ls, lw=1.2, label=legend_label(label, members))
    return line


def _truth(ax, d: RunData, p: str, iteration):
    rows, t, _ = select(d.steps, d.dt, iteration)
    ax.plot(t, rows[f"theta_true_{p}"].to_numpy(float), **style.KEY["truth"])


def parameters(data: list[RunData], states: list[str] | None = None, iteration: int | None = None,
               times: int = 4):
    """Theta_k = [theta_lo, theta_hi] per parameter over time (band), theta_hat (line), the true theta (dotted);
    with two parameters also the boxes Theta_k in the parameter plane at `times` instants."""
    one_plant(data, "parameters")
    params = list(dict.fromkeys(p for d in data for p in d.params))
    if states:
        bad = [p for p in states if p not in params]
        if bad:
            raise ValueError(f"--states: {', '.join(bad)} is not a parameter of these runs (has: {', '.join(params)})")
        params = list(states)
    if not params:
        raise ValueError("no parameters to plot: these runs learn none (e.g. SQP-ILC)")
    plane = len(params) == 2 and all(set(params) <= set(d.params) for d in data)
    with style.styled():
        fig = plt.figure(figsize=(7.2 if plane else 5.2, max(2.2 * len(params), 3.2) + 0.4), layout="constrained")
        if plane:
            gs = GridSpec(2, 2, figure=fig, width_ratios=(1.1, 1.0))
            axes = [fig.add_subplot(gs[i, 1]) for i in range(2)]
            _boxes(fig.add_subplot(gs[:, 0]), data, params, iteration, times)
        else:
            gs = GridSpec(len(params), 1, figure=fig)
            axes = [fig.add_subplot(gs[i, 0]) for i in range(len(params))]
        handles = {}
        for ax, p in zip(axes, params):
            for label, members in groups(data).items():
                members = [m for m in members if p in m.params]
                if members:
                    line = _param_band(ax, label, members, p, iteration)
                    handles.setdefault(line.get_label(), line)
            truth_run = next(d for d in data if p in d.params)
            _truth(ax, truth_run, p, iteration)
            ax.set_ylabel(style.axis_label(truth_run.plant, p, "θ", truth_run.units))
            note = select(truth_run.steps, truth_run.dt, iteration)[2]
            ax.set_xlabel("time [s]" + (f" ({note})" if note else ""))
        axes[0].set_title("band: Θ_k (mean bounds over seeds), line: θ̂_k", loc="left")
        style.method_legend(fig, handles)
        style.key_legend(fig, {"truth": "true θ"})
    return fig


def _boxes(ax, data: list[RunData], params: list[str], iteration, times: int) -> None:
    """Theta_k as boxes in the (p1, p2) plane at `times` instants spread over the run (lighter: earlier)."""
    a, b = params
    plant = data[0].plant
    stamps = []
    for members in groups(data).values():
        m0 = members[0]
        color, ls = style.method_color(m0.method), style.VARIANT_STYLES[m0.variant % len(style.VARIANT_STYLES)]
        sel = [select(m.steps, m.dt, iteration) for m in members]
        n = min(len(s[0]) for s in sel)
        idx = np.unique(np.linspace(0, n - 1, times).round().astype(int))
        stamps = [float(sel[0][1][i]) for i in idx]
        for j, i in enumerate(idx):
            lo = [np.mean([s[0][f"theta_lo_{p}"].to_numpy(float)[i] for s in sel]) for p in (a, b)]
            hi = [np.mean([s[0][f"theta_hi_{p}"].to_numpy(float)[i] for s in sel]) for p in (a, b)]
            alpha = 0.25 + 0.75 * (j + 1) / len(idx)
            ax.add_patch(Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=False, ec=color, ls=ls,
                                   lw=0.6 + 0.8 * (j + 1) / len(idx), alpha=alpha))
            ax.update_datalim([(lo[0], lo[1]), (hi[0], hi[1])])
    d = data[0]
    rows, _, _ = select(d.steps, d.dt, iteration)
    ax.plot(rows[f"theta_true_{a}"], rows[f"theta_true_{b}"], marker="*", ms=6, **style.KEY["truth"])
    ax.autoscale_view()
    ax.margins(0.05)
    ax.set_xlabel(style.axis_label(plant, a, "θ", data[0].units))
    ax.set_ylabel(style.axis_label(plant, b, "θ", data[0].units))
    ax.set_title("Θ_k at t = " + ", ".join(f"{s:g}" for s in stamps) + " s (darker: later)", loc="left")
