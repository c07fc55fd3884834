"""What the figures draw, loaded once per run: the step table (pandas), the iteration table, the method label, the
constraint box and reference of the plant (in the controller's coordinates), the tube design; and the pure helpers
the figures share: the time axis of a run, the groups of runs (one per method and variant, seeds pooled) and the
mean / min-max aggregation of a group's series (docs/outputs.md lists the columns)."""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ...core import layout
from ..runs import Damaged, Run, flatten, read_json, step_files

# overrides that never distinguish two methods in a legend (the seed is pooled, the controller and its oracle flag
# are the method; the rest is bookkeeping)
IGNORED_KEYS = ("seed", "controller", "controller.oracle", "runner.cache_dir", "runner.progress", "runner.overwrite")
IGNORED_GROUPS = ("hydra", "logging")  # the groups themselves, their keys (logging.rerun) and options (hydra/launcher)


def _ignored(override: str) -> bool:
    key = override.lstrip("+~").split("=", 1)[0]
    return key in IGNORED_KEYS or key.replace("/", ".").split(".")[0] in IGNORED_GROUPS


@dataclass
class RunData:
    path: Path
    method: str  # the controller, "nominal_mpc (oracle)" for the perfect-knowledge reference
    seed: object
    plant: str
    steps: pd.DataFrame
    iterations: pd.DataFrame | None
    config: dict
    design: dict | None = None
    bounds: dict = field(default_factory=dict)  # name -> (lo, hi), states and inputs of the controller's model
    reference: dict = field(default_factory=dict)  # state name -> constant reference
    units: dict = field(default_factory=dict)  # name -> SI unit, summary.json "units" ({} for runs made before it)
    label: str = ""  # method and its variant (the overrides that differ between the runs); set by `load`
    variant: int = 0  # index of the variant within its method (its line style)
    cache: dict = field(default_factory=dict, repr=False)  # what a figure read from other files (the recording)

    @property
    def params(self) -> list[str]:
        return [c[len("theta_lo_"):] for c in self.steps.columns if c.startswith("theta_lo_")]

    @property
    def model_states(self) -> list[str]:
        """The controller's state names: the y_ columns for a plant that projects its truth, else the x_ columns."""
        ys = [c[2:] for c in self.steps.columns if c.startswith("y_")]
        return ys or [c[2:] for c in self.steps.columns if c.startswith("x_")]

    @property
    def inputs(self) -> list[str]:
        return [c[2:] for c in self.steps.columns if c.startswith("u_") and not c.startswith("u_applied_")]

    def column(self, name: str) -> str:
        """The step column of a state or input name: y_<name> (what the controller saw), x_<name>, u_<name>."""
        for pre in ("y_", "x_", "u_"):
            if pre + name in self.steps.columns:
                return pre + name
        raise KeyError(name)

    @property
    def dt(self) -> float:
        """The sample period: the plant's `dt`, else the median step of t within an iteration."""
        dt = (self.config.get("plant") or {}).get("dt")
        if isinstance(dt, (int, float)) and dt > 0:
            return float(dt)
        d = np.diff(self.steps["t"].to_numpy(float))
        d = d[d > 0]
        return float(np.median(d)) if d.size else 1.0


def method_of(cfg: dict, meta: dict) -> str:
    flat = flatten(cfg)
    name = str(flat.get("controller.name") or meta.get("controller") or "?")
    return f"{name} (oracle)" if flat.get("controller.oracle") else name


def _problem(cfg: dict, cache: dict) -> tuple[dict, dict]:
    """(bounds, reference) by name from the plant's `problem()` (built from the run's config, cached per plant and
    scenario); empty for a plugin plant or a config this version cannot build."""
    key = json.dumps([cfg.get("plant"), cfg.get("scenario")], sort_keys=True, default=str)
    if key in cache:
        return cache[key]
    out: tuple[dict, dict] = ({}, {})
    try:
        from ... import registry
        from ...config import validate
        rc = validate(cfg)
        scenario = registry.entry("scenario", rc.scenario.name).cls(rc.scenario)
        pr = registry.entry("plant", rc.plant.name).cls.build(rc.plant, scenario, rc).problem()
        m = pr.model
        bounds = {s: (float(lo), float(hi)) for s, lo, hi in zip(m.state_names, *pr.x_bounds)}
        bounds.update({u: (float(lo), float(hi)) for u, lo, hi in zip(m.input_names, *pr.u_bounds)})
        ref = {s: float(v) for s, v in zip(m.state_names, np.ravel(pr.x_ref))}
        x0 = np.ravel(getattr(rc.plant, "x0", None) or [])
        if x0.size == len(ref) and np.allclose(x0, list(ref.values())):  # the start is no target (SQP-ILC's msd)
            ref = {}
        econ = pr.economic or {}
        if np.unique(np.ravel(econ.get("x_ref", [0.0]))).size > 1:  # a periodic reference (brake): no line
            ref = {}
        out = (bounds, ref)
    except Exception:  # noqa: BLE001 - a figure without constraint lines rather than no figure
        pass
    cache[key] = out
    return out


def _units(summary: dict | None) -> dict:
    """The run's {name: unit} (summary.json "units": every state, input and parameter of the controller's model);
    {} where the run has none (made before the plants declared them: style.unit then falls back to its table)."""
    u = (summary or {}).get("units")
    return {str(k): str(v) for k, v in u.items()} if isinstance(u, dict) else {}


_GROUPS = ("plant", "scenario", "controller")  # a differing name stands for its whole group: `scenario=wind`
MAX_VARIANT_KEYS = 3  # a label names at most this many keys, then "..."


def _kept(key: str) -> bool:
    return key != "out_dir" and key not in IGNORED_KEYS and key.split(".")[0] not in IGNORED_GROUPS


def _differ(flats: list[dict], keys) -> list[str]:
    return [k for k in keys if len({repr(f.get(k)) for f in flats}) > 1]


def variants(runs: list[Run], limit: int | None = MAX_VARIANT_KEYS) -> list[list[str]]:
    """Per run, the resolved-config keys (not ignored) that tell it apart, as `key=value` (what `rlc compare`
    groups by, not the override text: `scenario=mass_drop` typed or taken by default is one configuration). A
    plant, scenario or controller whose name differs reads `scenario=wind`; otherwise its differing keys are
    named. Controller keys count within a method only (another method differs in them anyway). At most `limit`
    keys per run, then "..." (None: all)."""
    if not runs:
        return []
    flats = [{k: v for k, v in flatten(r.config()).items() if _kept(k)} for r in runs]
    methods = [method_of(r.config(), r.meta) for r in runs]
    keys = sorted(set().union(*flats))
    shown: dict[str, list[str]] = {}  # method -> keys

    def pick(fl: list[dict], groups) -> list[str]:
        out = []
        for g in groups:
            mine = [k for k in keys if k.split(".")[0] == g]
            if f"{g}.name" in mine and _differ(fl, [f"{g}.name"]):
                out.append(f"{g}.name")
            else:
                out += _differ(fl, mine)
        return out + _differ(fl, [k for k in keys if k.split(".")[0] not in _GROUPS])
    common = pick(flats, ("plant", "scenario"))
    for m in dict.fromkeys(methods):
        own = [f for f, mm in zip(flats, methods) if mm == m]
        shown[m] = common + pick(own, ("controller",))
    out = []
    for f, m in zip(flats, methods):
        cells = [f"{k.removesuffix('.name')}={_short(f.get(k))}" for k in shown[m]]
        out.append(cells if limit is None or len(cells) <= limit else [*cells[:limit], "..."])
    return out


def _short(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_short(x) for x in v) + "]"
    return str(v)


def duplicate_seeds(data: list["RunData"]) -> list[str]:
    """`label seed S: path, path` for every (configuration, seed) that several runs hold: a figure would pool them
    (count that seed twice), as `rlc compare` refuses to (compare.Duplicates)."""
    seen: dict[tuple, list[Path]] = {}
    for d in data:
        seen.setdefault((d.label, str(d.seed)), []).append(d.path)
    return [f"{lab} seed {seed}: " + ", ".join(str(p) for p in paths)
            for (lab, seed), paths in seen.items() if len(paths) > 1]


def load(runs: list[Run]) -> list[RunData]:
    """The runs with step files, as RunData, ordered by method, variant and seed (a damaged file raises
    runs.Damaged from `Run.steps`)."""
    runs = [r for r in runs if step_files(r.path)]
    cache: dict = {}
    out = []
    for r, var in zip(runs, variants(runs)):
        cfg = r.config()
        try:
            it = r.iterations().to_pandas()
        except Exception:  # noqa: BLE001 - runs.Damaged: the cost figure then says so
            it = None
        try:  # bounded, regular files only (runs.read_json); a damaged design.json draws no design
            design = read_json(r.path, layout.DESIGN)
        except Damaged:
            design = None
        bounds, ref = _problem(cfg, cache)
        d = RunData(path=r.path, method=method_of(cfg, r.meta), seed=r.meta.get("seed"),
                    plant=str(r.meta.get("plant") or (cfg.get("plant") or {}).get("name")),
                    steps=r.steps().to_pandas(), iterations=it, config=cfg, design=design, bounds=bounds,
                    reference=ref, units=_units(r.summary))
        d.label = d.method + (f" [{', '.join(var)}]" if var else "")
        out.append(d)
    plants = {d.plant for d in out}
    if len(plants) > 1:
        for d in out:
            d.label = f"{d.label} / {d.plant}"
    order = {m: i for i, m in enumerate(dict.fromkeys(sorted(d.method for d in out)))}
    out.sort(key=lambda d: (order[d.method], d.label, str(d.seed)))
    per_method: dict[str, list[str]] = {}
    for d in out:
        labels = per_method.setdefault(d.method, [])
        if d.label not in labels:
            labels.append(d.label)
        d.variant = labels.index(d.label)
    return out


def reference_of(d: RunData, rows: pd.DataFrame, name: str) -> tuple[np.ndarray | None, bool]:
    """(the set-point of state `name` over `rows`, whether it varies): the logged `ref_<name>` column where the run
    flew a time-varying set-point (docs/outputs.md: the wind's identification steps, `plant.reference`), else the
    problem's constant x_ref, else (no reference: a periodic one, the start as the target) None."""
    col = f"ref_{name}"
    if col in rows.columns:
        return rows[col].to_numpy(float), True
    if name in d.reference:
        return np.full(len(rows), d.reference[name]), False
    return None, False


def one_plant(data: list[RunData], kind: str) -> None:
    """A figure over the states or parameters of one plant: refuse a folder that mixes plants."""
    plants = sorted({d.plant for d in data})
    if len(plants) > 1:
        raise ValueError(f"--kind {kind}: these runs are of {len(plants)} plants ({', '.join(plants)}); plot the "
                         "runs of one plant (its sweep or run directory)")


def groups(data: list[RunData]) -> dict[str, list[RunData]]:
    """label -> its runs (the seeds of one method and variant), in legend order."""
    out: dict[str, list[RunData]] = {}
    for d in data:
        out.setdefault(d.label, []).append(d)
    return out


def legend_label(label: str, members: list) -> str:
    return f"{label} (n={len(members)})" if len(members) > 1 else label


# ---------------------------------------------------------------------------------------------- time
def segments(df: pd.DataFrame) -> np.ndarray:
    """A segment id per row: a new segment where the iteration or the trial changes (t restarts there)."""
    keys = df["iteration"].to_numpy(np.int64) * 1_000_003
    if "trial" in df.columns:
        keys = keys + df["trial"].to_numpy(np.int64)
    return np.concatenate([[0], np.cumsum(keys[1:] != keys[:-1])]) if len(keys) else keys


def run_time(df: pd.DataFrame, dt: float) -> np.ndarray:
    """Time over the whole run: the recorded t where it never decreases (one iteration, runner.reset=continuous),
    else the segments (iterations, SQP-ILC trials: t restarts at 0) laid end to end, each one sample period after
    the previous one's last step. Never negative when t is not."""
    t = df["t"].to_numpy(float)
    if t.size == 0 or np.all(np.diff(t) >= 0):
        return t
    seg = segments(df)
    out = np.empty_like(t)
    offset = 0.0
    for s in np.unique(seg):
        m = seg == s
        ts = t[m]
        out[m] = ts - ts[0] + offset
        offset = out[m][-1] + dt
    return out


def pick_iteration(df: pd.DataFrame, iteration: int | None) -> int:
    """The iteration `iteration` names (None: the last; negative: counted from the end)."""
    its = np.unique(df["iteration"].to_numpy())
    if iteration is not None and not (-len(its) <= iteration < 0 or iteration in its):
        raise ValueError(f"--iteration {iteration}: the run has iterations {int(its[0])}..{int(its[-1])}")
    return int(its[-1] if iteration is None else (its[iteration] if iteration < 0 else iteration))


def select(df: pd.DataFrame, dt: float, iteration: int | None) -> tuple[pd.DataFrame, np.ndarray, str]:
    """(rows, their time, a note for the axis) of what a time-series figure draws: `iteration` (negative counts
    from the end) or, by default, the whole run on `run_time`, except for multi-trial controllers (SQP-ILC), where
    the default is the last iteration's last trial on the experiment's own time axis."""
    if iteration is None and "trial" not in df.columns:
        return df, run_time(df, dt), ""
    it = pick_iteration(df, iteration)
    rows = df[df["iteration"] == it]
    note = f"iteration {it}"
    if "trial" in rows.columns:
        last = rows["trial"].max()
        rows = rows[rows["trial"] == last]
        note += f", trial {int(last)}"
    return rows, rows["t"].to_numpy(float), note


def aggregate(series: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, mean, min, max) over the seeds of a group: on the first run's time grid, the others interpolated onto
    it where their times differ (variable sample periods), over the time all of them cover."""
    t0 = series[0][0]
    if all(len(t) == len(t0) and np.allclose(t, t0) for t, _ in series):
        Y = np.vstack([y for _, y in series])
        t = t0
    else:
        end = min(t[-1] for t, _ in series)
        t = t0[t0 <= end]
        Y = np.vstack([np.interp(t, ts, ys) for ts, ys in series])
    with warnings.catch_warnings():  # an all-NaN column (an unsolved step of every seed) stays NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        return t, np.nanmean(Y, axis=0), np.nanmin(Y, axis=0), np.nanmax(Y, axis=0)
