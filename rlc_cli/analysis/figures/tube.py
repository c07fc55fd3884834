"""`--kind tube`: the planned nominal trajectory with its tube cross-sections, the constraints and the flown path,
for one state over time or for one state pair in the plane; one panel per method (its first seed).

Where the data come from (docs/outputs.md):
  - the homothetic / lambda tube controllers: the planned cross-sections x_bar_{l|k} + s_{l|k} X0, projected on
    the pair of `logging.tube_states` (by default the plant's declared pair or a 2-state model's states), are in
    the Rerun recording (`/tube/sections`, every `logging.rerun_tube_every`-th step; the pair and X0's projected
    polygon in the static `/tube/plane`); the step files hold only the sizes s_{l|k} (`tube_s`). The nominal centres
    x_bar_{l|k} are recovered as the polygon's vertex mean minus s_{l|k} times the mean of the projected X0.
  - raempc / rempc: the nominal state and its tube are step columns (`c_x_nominal`, `c_tube_lo`, `c_tube_hi`).
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from ...core import layout
from . import style
from .data import RunData, groups, pick_iteration, reference_of
from .timeseries import limits, reference_steps

RECORD_HINT = ("the default logging records them (logging.rerun=true with logging.tube_states=auto: the plant's "
               "declared pair, or both states of a 2-state model); fly the run again without logging=minimal or "
               "logging.tube_states=null, or name the pair: logging.tube_states=[a,b] (two state names of the "
               "controller's model, e.g. [z,z_dot])")


def plane_hull(d: RunData, pair: list[str]) -> np.ndarray:
    """A recording without `/tube/plane` (made before it was written): the X0 vertices of design.json projected on
    the pair, their convex hull in order (as the recorder drew it)."""
    from scipy.spatial import ConvexHull
    names = d.model_states
    P = np.asarray(d.design["vertices"], float)[:, [names.index(n) for n in pair]]
    return P[ConvexHull(P).vertices]


def _plane(df, d: RunData) -> tuple[list[str], np.ndarray] | None:
    """(the pair, X0's projected polygon) the sections were drawn in: the recording's static `/tube/plane`, else
    (older recordings) `logging.tube_states` of the config and the design's vertices; None if neither is there."""
    states, strips = df.get("/tube/plane:states"), df.get("/tube/plane:LineStrips2D:strips")
    if states is not None and strips is not None:
        s = next((v for v in states if v is not None and len(v)), None)
        h = next((v for v in strips if v is not None and len(v)), None)
        if s is not None and h is not None:
            hull = np.asarray([np.asarray(p, float) for p in h[0]])
            return [str(x) for x in s], hull[:-1]  # the recorded strip is closed
    pair = (d.config.get("logging") or {}).get("tube_states")
    if isinstance(pair, (list, tuple)) and len(pair) == 2 and d.design and len(d.design.get("vertices") or []):
        return list(pair), plane_hull(d, list(pair))
    return None


def read_sections(d: RunData) -> list[dict]:
    """The recorded plans: per logged step {row, t, polys (N+1, V+1, 2), centres (N+1, 2), s (N+1,)}; the pair they
    are drawn in as d.cache["tube_pair"]; cached."""
    if "sections" in d.cache:
        return d.cache["sections"]
    rec = d.path / layout.RECORDING
    out: list[dict] = []
    if rec.is_file() and "tube_s" in d.steps.columns:
        import rerun as rr
        store = rr.chunk.RrdReader(str(rec)).stream().collect()
        df = store.reader(index="step", contents=["/tube/sections", "/tube/plane"]).to_pandas()
        col = "/tube/sections:LineStrips2D:strips"
        plane = _plane(df, d) if col in df.columns else None
        if plane is not None:
            d.cache["tube_pair"] = plane[0]
            hull_mean = plane[1].mean(axis=0)
            tube = d.steps["tube_s"]
            for gstep, strips in zip(df["step"], df[col]):
                if strips is None or len(strips) == 0 or gstep >= len(d.steps):
                    continue
                polys = [np.asarray([np.asarray(v, float) for v in s]) for s in strips]
                s = np.asarray(tube.iloc[int(gstep)], float)
                centres = np.array([p[:-1].mean(axis=0) for p in polys]) - s[:len(polys), None] * hull_mean
                out.append({"row": int(gstep), "t": float(d.steps["t"].iloc[int(gstep)]), "polys": polys,
                            "centres": centres, "s": s})
    d.cache["sections"] = out
    return out


def _source(d: RunData) -> str | None:
    if {"c_x_nominal", "c_tube_lo", "c_tube_hi"} <= set(d.steps.columns):
        return "columns"
    if read_sections(d):
        return "sections"
    return None


def _tube_states(d: RunData, src: str) -> list[str]:
    """The states the run's tube is recorded in: the model's (one) state for raempc's columns, the recorded pair
    of the cross-sections (`read_sections`)."""
    if src == "columns":
        return d.model_states[:1]
    read_sections(d)
    return list(d.cache["tube_pair"])


def _stamps(secs: list[dict]) -> str:
    return ", ".join(f"{s['t']:g}" for s in secs)


def _plans(secs: list[dict], n: int) -> list[dict]:
    idx = np.unique(np.linspace(0, len(secs) - 1, min(n, len(secs))).round().astype(int))
    return [secs[i] for i in idx]


def tube(data: list[RunData], states: list[str] | None = None, iteration: int | None = None,
         plans: int | None = None):
    """The tube figure; `states`: one state (over time) or two (the plane; default: the recorded pair). `plans`:
    how many recorded plans to draw, spread over the iteration (default 3 over time, 1 in the plane: its
    cross-sections l = 1..N along the nominal)."""
    firsts = [members[0] for members in groups(data).values()]
    usable = [(d, _source(d)) for d in firsts]
    usable = [(d, s) for d, s in usable if s]
    if not usable:
        raise ValueError("no tube to draw: these runs record no planned tube cross-sections; " + RECORD_HINT)
    if states:  # a folder of several plants: the runs whose recorded tube has these states
        chosen = [(d, s) for d, s in usable if set(states) <= set(_tube_states(d, s)) and len(states) <= 2]
        if not chosen:
            have = sorted({",".join(_tube_states(d, s)) for d, s in usable})
            raise ValueError(f"--states: {','.join(states)}: no run records its tube in these states (recorded: "
                             f"{'; '.join(have)}); give one state or a pair of them")
        usable = chosen
    n = len(usable)
    with style.styled():
        fig, axes = plt.subplots(1, n, figsize=(3.3 * n + 0.8, 3.3), squeeze=False, layout="constrained")
        used: dict = {}
        handles: dict = {}
        for ax, (d, src) in zip(axes[0], usable):
            pair = _tube_states(d, src)
            names = list(states or pair)
            if src == "columns":
                line = _columns_over_time(ax, d, names[0], used)
            else:
                secs = _plans(_in_iteration(d, read_sections(d), iteration),
                              plans or (3 if len(names) == 1 else 1))
                if len(names) == 1:
                    line = _sections_over_time(ax, d, secs, pair.index(names[0]), names[0], used)
                else:
                    line = _sections_in_plane(ax, d, secs, [pair.index(x) for x in names], names, used)
            seed = "" if d.seed is None else f", seed {d.seed}"
            ax.set_title(f"{d.label}{seed}", loc="left")
            handles.setdefault(line.get_label(), line)
        lims = np.array([ax.get_ylim() for ax in axes[0]])  # shared y: the union of the panels' limits
        for ax in axes[0]:
            ax.set_ylim(lims[:, 0].min(), lims[:, 1].max())
        for ax in axes[0][1:]:
            ax.tick_params(labelleft=True)
        style.method_legend(fig, handles)
        style.key_legend(fig, used)
    return fig


def _in_iteration(d: RunData, secs: list[dict], iteration: int | None) -> list[dict]:
    rows = np.flatnonzero(d.steps["iteration"].to_numpy() == pick_iteration(d.steps, iteration))
    return [s for s in secs if s["row"] in set(rows.tolist())]


def _flown(d: RunData, row0: int, row1: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    rows = d.steps.iloc[row0:row1]
    return rows["t"].to_numpy(float), rows[d.column(name)].to_numpy(float)


def _columns_over_time(ax, d: RunData, name: str, used: dict):
    color = style.method_color(d.method)
    t = d.steps["t"].to_numpy(float)
    t = t if np.all(np.diff(t) >= 0) else np.arange(len(t)) * d.dt
    lo, hi, nom = (d.steps[c].to_numpy(float) for c in ("c_tube_lo", "c_tube_hi", "c_x_nominal"))
    ax.fill_between(t, lo, hi, color=color, alpha=0.2, lw=0, step="post")
    ax.plot(t, nom, color=color, ls="--", lw=1.0, drawstyle="steps-post")
    x = d.steps[d.column(name)].to_numpy(float)
    (line,) = ax.plot(t, x, color=color, lw=1.3, marker=".", ms=3, label=d.label)
    used["nominal"] = "nominal x̄ (dashed) and its tube (band)"
    b = d.bounds.get(name, (np.nan, np.nan))
    limits(ax, np.concatenate([lo, hi, x]), [("constraint", b[0]), ("constraint", b[1])], used,
           {"constraint": "constraint"})
    used.pop("nominal")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(style.axis_label(d.plant, name, units=d.units))
    return line


def _sections_over_time(ax, d: RunData, secs: list[dict], i: int, name: str, used: dict):
    color = style.method_color(d.method)
    vals = []
    for j, s in enumerate(secs):
        tl = s["t"] + d.dt * np.arange(len(s["polys"]))
        lo = np.array([p[:, i].min() for p in s["polys"]])
        hi = np.array([p[:, i].max() for p in s["polys"]])
        a = 0.12 + 0.2 * (j + 1) / len(secs)
        ax.fill_between(tl, lo, hi, color=color, alpha=a, lw=0)
        ax.plot(tl, s["centres"][:, i], color=color, ls="--", lw=0.9)
        vals += [lo, hi]
    first, last = (secs[0]["row"], secs[-1]["row"] + len(secs[-1]["polys"])) if secs else (0, len(d.steps))
    its = d.steps["iteration"].to_numpy()
    last = min(last, int(np.flatnonzero(its == its[first])[-1]) + 1)
    t, x = _flown(d, first, last, name)
    (line,) = ax.plot(t, x, color=color, lw=1.3, marker=".", ms=3, label=d.label)
    b = d.bounds.get(name, (np.nan, np.nan))
    extra = [("constraint", b[0]), ("constraint", b[1])]
    ref, varies = reference_of(d, d.steps.iloc[first:last], name)
    if varies:  # the set-point flown (ref_<name>) as a step line
        vals.append(reference_steps(ax, [(d, t, ref)], used))
    elif ref is not None:
        extra.append(("reference", d.reference[name]))
    limits(ax, np.concatenate([*vals, x]), extra, used, {"constraint": "constraint", "reference": "reference"})
    ax.set_xlabel("time [s]")
    ax.set_ylabel(style.axis_label(d.plant, name, units=d.units))
    ax.text(0.99, 0.02, f"plans at t = {_stamps(secs)} s: nominal (dashed), cross-sections",
            transform=ax.transAxes, ha="right", va="bottom", fontsize=6.5, color="#444444")
    return line


def _sections_in_plane(ax, d: RunData, secs: list[dict], idx: list[int], names: list[str], used: dict):
    from matplotlib.patches import Polygon
    color = style.method_color(d.method)
    pts = []
    for j, s in enumerate(secs):
        a = 0.5 + 0.5 * (j + 1) / len(secs)
        for p in s["polys"][1:]:
            ax.add_patch(Polygon(p[:, idx], closed=True, fc=color, ec=color, alpha=0.06, lw=0))
            ax.add_patch(Polygon(p[:, idx], closed=True, fill=False, ec=color, alpha=a, lw=0.5))
            pts.append(p[:, idx])
        ax.plot(s["centres"][:, idx[0]], s["centres"][:, idx[1]], color=color, ls="--", lw=0.8)
    its = d.steps["iteration"].to_numpy()
    first = secs[0]["row"] if secs else 0
    rows = d.steps.iloc[np.flatnonzero(its == its[first])]
    x, y = (rows[d.column(n)].to_numpy(float) for n in names)
    (line,) = ax.plot(x, y, color=color, lw=1.3, marker=".", ms=3, label=d.label)
    pts.append(np.column_stack([x, y]))
    P = np.vstack(pts)
    span = np.ptp(P, axis=0) + 1e-9
    for k, (n, setter, axline) in enumerate(zip(names, (ax.set_xlim, ax.set_ylim), (ax.axvline, ax.axhline))):
        lo, hi = float(P[:, k].min()), float(P[:, k].max())
        for bnd in d.bounds.get(n, (np.nan, np.nan)):
            if np.isfinite(bnd) and lo - span[k] <= bnd <= hi + span[k]:
                axline(bnd, **style.KEY["constraint"])
                used["constraint"] = "constraint"
                lo, hi = min(lo, bnd), max(hi, bnd)
        pad = 0.06 * (hi - lo + 1e-9)
        setter(lo - pad, hi + pad)
    refs = [reference_of(d, rows, n) for n in names]
    if all(r is not None for r, _ in refs):  # every set-point of the iteration (the steps flown), else x_ref
        pts = np.unique(np.column_stack([r for r, _ in refs]), axis=0)
        ax.plot(pts[:, 0], pts[:, 1], gid="reference", **style.KEY["reference point"])
        used["reference point"] = "reference" if len(pts) == 1 else "set-points flown"
    ax.set_xlabel(style.axis_label(d.plant, names[0], units=d.units))
    ax.set_ylabel(style.axis_label(d.plant, names[1], units=d.units))
    ax.text(0.99, 0.02, f"plan at t = {_stamps(secs)} s: nominal (dashed), cross-sections", transform=ax.transAxes,
            ha="right", va="bottom", fontsize=6.5, color="#444444")
    return line
