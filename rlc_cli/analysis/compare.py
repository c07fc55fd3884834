"""`rlc compare DIR [DIR ...]`: the comparison table of sweeps, computed from the runs' parquet files
(docs/metrics.md).

One row per (plant, scenario, controller) group, aggregated over the group's runs (seeds):

    runs          number of runs in the group (COMPLETED ones; others are listed and skipped): "n"
    cost          mean over runs of the total cost (sum of the step table's stage_cost), with the std over runs
    cost ratio    mean cost / mean cost of the nominal MPC with perfect model knowledge (controller=nominal_mpc with
                  controller.oracle=true) flown on the same problem (the resolved plant, scenario and runner
                  length: `problem_key`) and the same seeds, found in any folder given (and `oracle`); "-" without
    violations    sum over runs of the steps with `violated`
    infeasible    sum over runs of the steps with `solved == false`
    solve ms      median and 95th percentile of solve_ms over all steps of the group that solved something (> 0)
    QP size       variables x rows, from summary.json (a property of the problem, not of the data)
    tube size     mean over runs of the mean over steps of tube_s_mean (the planned tube along the horizon; the
                  measure of conservatism); "-" for methods without a tube
    per parameter p, in p's own unit (never a width over parameters of different units):
      narrow[p]   mean over runs of (prior width / final width) of Theta_k along p: how many times narrower
      width[p]    mean over runs of the final width of Theta_k along p [unit of p]
      inside[p]   runs in which theta*_p stayed in [theta_lo_p, theta_hi_p] at every step, "k/n"
    with `baseline` (e.g. controller=lambda_tube), the paired per-seed difference to the baseline group of the same
    plant and scenario (`paired`):
      d_cost      mean over the shared seeds of cost - cost of the baseline, with its 95 % bootstrap interval
                  (d_cost_lo, d_cost_hi) and `d_cost_sig` (the interval excludes 0)
      d_tube      the same for the tube size

Rows: one per plant and scenario (costs of different plants or scenarios are never pooled) and per value of the
`group_by` keys (default: the controller; any key `rlc ls --where` accepts, e.g. controller.horizon). `where` selects
the rows' runs first (the semantics of `rlc ls --where`: analysis.runs.matches); the oracle is looked up among every
run of the folders, selected or not. Two runs of one group with the same seed (a date folder that holds several
sweeps) are refused (`Duplicates`) unless `allow_duplicates`: then the `dup` column counts the extra runs and a
footnote names them.

Formats: terminal (rich), markdown, latex (analysis.latex: booktabs, caption, label; a main table of `PAPER`
columns that fits a one-column page and a second table of the rest), csv. `columns` picks the columns.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..core import layout
from . import latex
from .runs import Damaged, Run, find_runs, flatten, lookup, markup, matches, plain

BASE = ("plant", "scenario", "controller", "runs", "dup", "cost", "cost_std", "cost_ratio", "violations",
        "infeasible", "solve_ms_median", "solve_ms_p95", "qp_size", "tube_size")
PARAM_STATS = ("narrow", "width", "inside")  # per parameter: narrow[p], width[p], inside[p]
PAIRED = ("d_cost", "d_cost_lo", "d_cost_hi", "d_cost_sig", "d_cost_tie", "d_tube", "d_tube_lo", "d_tube_hi",
          "d_tube_sig", "d_tube_tie",
          "pairs")
COLUMNS = BASE  # the fixed columns (the per-parameter and paired ones follow the runs)
# the main table for a paper (one-column width): method, n, violations, tube, cost, cost ratio, step ms
PAPER = ("controller", "runs", "violations", "tube_size", "cost", "cost_ratio", "solve_ms_median")
ALIASES = {"method": "controller", "n": "runs", "tube": "tube_size", "step_ms": "solve_ms_median",
           "ratio": "cost_ratio", "viol": "violations"}
ORACLE = "nominal_mpc (oracle)"
CONFIDENCE = 0.95
RESAMPLES = 9999
MIN_PAIRS = 3  # the fewest paired seeds that get a bootstrap interval (`paired`)
# a per-seed difference within this fraction of the baseline's value is the QP solver's round-off (its relative
# tolerance is 1e-8 .. 1e-6), not a difference between the methods: such a pair set is a tie, never marked `*`
TIE_RTOL = 1e-6


def _steps(run: Run) -> pd.DataFrame:
    """The run's step table (runs.Run.steps: a damaged file raises runs.Damaged)."""
    return run.steps().to_pandas()


def _label(run: Run) -> str:
    cfg = flatten(run.config())
    name = cfg.get("controller.name") or run.meta.get("controller", "?")
    if name == "nominal_mpc" and cfg.get("controller.oracle"):
        return ORACLE
    return str(name)


# the resolved keys that define the problem a run flew (what its oracle must share): the plant (its model, bounds,
# set-point, noise, weights), the scenario, and the length of the flight
PROBLEM_PREFIXES = ("plant.", "scenario.")
PROBLEM_KEYS = ("runner.steps", "runner.iterations", "runner.reset")


def problem_key(run: Run) -> str:
    """The flown problem as text: the resolved plant.*, scenario.* and runner length keys (not the seed)."""
    flat = flatten(run.config())
    keep = {k: v for k, v in flat.items() if k.startswith(PROBLEM_PREFIXES) or k in PROBLEM_KEYS}
    return repr(sorted(keep.items()))


def _learning(run: Run, df: pd.DataFrame) -> dict:
    """{parameter: (prior width / final width, final width, theta* inside at every step)} from the step table and
    the prior in summary.json (`learning`, or `prior_interval` of runs made before it)."""
    s = run.summary or {}
    prior = {p: v.get("prior") for p, v in (s.get("learning") or {}).items()} or s.get("prior_interval") or {}
    out = {}
    for c in df.columns:
        if not c.startswith("theta_lo_"):
            continue
        p = c[len("theta_lo_"):]
        lo, hi, th = (df[f"{k}_{p}"].to_numpy(float) for k in ("theta_lo", "theta_hi", "theta_true"))
        w = float(hi[-1] - lo[-1])
        pr = prior.get(p)
        w0 = float(pr[1] - pr[0]) if isinstance(pr, (list, tuple)) and len(pr) == 2 and None not in pr else np.nan
        ratio = w0 / w if w > 0 else (np.inf if w0 > 0 else np.nan)
        out[p] = (float(ratio), w, bool(np.all((th >= lo - 1e-9) & (th <= hi + 1e-9))))
    return out


def run_metrics(run: Run) -> dict:
    """The per-run metrics, from the step table only (plus the QP size, the prior and the units from
    summary.json)."""
    df = _steps(run)
    ms = df["solve_ms"].to_numpy(float)
    tube = df["tube_s_mean"].to_numpy(float)
    s = run.summary or {}
    qp = s.get("qp_size")
    return {"path": str(run.path), "plant": str(run.meta.get("plant")), "scenario": str(run.meta.get("scenario")),
            "controller": _label(run), "seed": run.meta.get("seed"), "cost": float(df["stage_cost"].sum()),
            "violations": int(df["violated"].sum()), "infeasible": int((~df["solved"]).sum()),
            "solve_ms": ms[ms > 0], "learning": _learning(run, df), "units": dict(s.get("units") or {}),
            "tube_size": float(np.nanmean(tube)) if np.any(np.isfinite(tube)) else float("nan"),
            "qp_size": f"{qp[0]} x {qp[1]}" if qp else "-", "problem": problem_key(run),
            "start": str(run.meta.get("start") or "")}


class Duplicates(ValueError):
    """Runs of one group with the same seed: pooling them would count a seed twice."""


def _key(m: dict, group_by: tuple[str, ...]) -> tuple:
    return (m["plant"], m["scenario"], *(m["group"][k] for k in group_by))


def group_columns(group_by: tuple[str, ...]) -> list[str]:
    return ["plant", "scenario", *(k for k in group_by if k not in ("plant", "scenario"))]


def differing(paths: list[str]) -> list[str]:
    """The resolved-config keys whose values differ between the runs at `paths` (what tells the sweeps apart)."""
    from .runs import load_run
    flats = [flatten(load_run(Path(p)).config()) for p in paths]
    keys = sorted(set().union(*flats))
    return [k for k in keys if k != "out_dir" and not k.startswith("hydra.")
            and len({repr(f.get(k)) for f in flats}) > 1]


def duplicates(per: list[dict], group_by: tuple[str, ...]) -> dict[tuple, list[str]]:
    """{(plant, scenario, *group, seed): [run paths]} for every (group, seed) held by more than one run."""
    seen: dict[tuple, list[str]] = {}
    for m in per:
        seen.setdefault((*_key(m, group_by), m["seed"]), []).append(m["path"])
    return {k: v for k, v in seen.items() if len(v) > 1}


def describe_duplicates(dups: dict[tuple, list[str]], group_by: tuple[str, ...]) -> list[str]:
    cols = ["plant", "scenario", *group_by, "seed"]
    out = []
    for k, paths in sorted(dups.items(), key=lambda kv: tuple(str(x) for x in kv[0])):
        what = " ".join(f"{c}={v}" for c, v in zip(cols, k))
        diff = differing(paths)
        why = f"differ in {', '.join(diff[:6])}" if diff else "identical configs (copies or reruns)"
        out.append(f"{what}: {len(paths)} runs ({why}): " + ", ".join(plain(p) for p in paths))
    return out


def refuse_duplicates(dups: dict[tuple, list[str]], group_by: tuple[str, ...], how: str) -> None:
    """`Duplicates` naming every (group, seed) that several runs hold; `how`: what the command offers instead."""
    if dups:
        raise Duplicates("runs of the same group and seed would be pooled (several sweeps in one folder?):\n  "
                         + "\n  ".join(describe_duplicates(dups, group_by)) + "\n" + how)


def _roots(root) -> list[Path]:
    return [Path(r) for r in ([root] if isinstance(root, (str, Path)) else root)]


def _collect(roots: list[Path]) -> list[Run]:
    """Every run below the folders, each once (a folder inside another, or given twice, adds nothing)."""
    seen, out = set(), []
    for root in roots:
        for r in find_runs(root):
            k = r.path.resolve()
            if k not in seen:
                seen.add(k)
                out.append(r)
    return out


def _read(r: Run, damaged: list, notes: list) -> dict | None:
    """The run's metrics, or None with the damage noted (a readable table without the step columns included)."""
    try:
        return run_metrics(r)
    except Damaged as d:
        damaged.append(d)
    except (KeyError, IndexError, TypeError, ValueError) as e:
        damaged.append(Damaged(r.path, "steps/", f"{type(e).__name__}: {e}"))
    notes.append(f"skipped {r.path} (DAMAGED)")
    return None


def _usable(r: Run, notes: list, damaged: list) -> bool:
    if r.status == "COMPLETED" and not r.damage and not any((r.path / layout.STEPS).glob(layout.ITER_GLOB)):
        notes.append(f"skipped {r.path} (no step files)")
        return False
    if r.status != "COMPLETED":
        damaged.extend(r.damage)
        notes.append(f"skipped {r.path} ({r.status})")
        return False
    return True


def _oracles(runs: list[Run], picked: dict[str, dict], damaged: list, notes: list) -> dict[tuple, dict]:
    """{(problem key, seed): metrics} of the oracle runs among `runs` (the rows' own oracle runs reused from
    `picked`); of several oracle runs of one problem and seed, the newest, with a note."""
    found: dict[tuple, list[dict]] = {}
    for r in runs:
        if r.status != "COMPLETED" or r.damage or _label(r) != ORACLE:
            continue
        m = picked.get(str(r.path)) or _read(r, damaged, notes)
        if m is not None:
            found.setdefault((m["problem"], m["seed"]), []).append(m)
    out = {}
    for k, ms in found.items():
        ms = sorted(ms, key=lambda m: (m["start"], m["path"]))
        out[k] = ms[-1]
        if len(ms) > 1:
            notes.append(f"oracle of seed {k[1]}: {len(ms)} runs of the same problem, the newest is used "
                         f"({plain(ms[-1]['path'])})")
    return out


def paired(diffs: np.ndarray, confidence: float = CONFIDENCE, seed: int = 0) -> tuple[float, float, float]:
    """(mean, low, high): the mean of the per-seed paired differences and its `confidence` bootstrap interval
    (scipy.stats.bootstrap, BCa, resampling the seeds; docs/metrics.md). Identical differences (a method against
    itself: all 0) have the degenerate interval [d, d]; fewer than MIN_PAIRS pairs have no interval (NaN): a
    bootstrap over two seeds resamples three distinct means and its "95 %" interval covers far less."""
    d = np.asarray(diffs, float)
    if d.size == 0:
        return float("nan"), float("nan"), float("nan")
    mean = float(d.mean())
    if np.all(d == d[0]):
        return mean, float(d[0]), float(d[0])
    if d.size < MIN_PAIRS:
        return mean, float("nan"), float("nan")
    import warnings

    from scipy.stats import bootstrap
    with warnings.catch_warnings():  # few seeds: BCa's jackknife may warn; the interval is still returned
        warnings.simplefilter("ignore")
        res = bootstrap((d,), np.mean, confidence_level=confidence, n_resamples=RESAMPLES, method="BCa",
                        vectorized=True, random_state=np.random.default_rng(seed))
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    if not (np.isfinite(lo) and np.isfinite(hi)):  # BCa undefined (e.g. two values): the percentile interval
        res = bootstrap((d,), np.mean, confidence_level=confidence, n_resamples=RESAMPLES, method="percentile",
                        vectorized=True, random_state=np.random.default_rng(seed))
        lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return mean, lo, hi


def _baseline_rows(rows: list[dict], members: dict[int, list[dict]], runs: dict[str, Run],
                   baseline: list[str], group_by: tuple[str, ...]) -> dict[int, int]:
    """{row index: index of its baseline row}: within the same plant and scenario, the row whose every run matches
    `baseline` (key=value conditions); of several, the one that shares the row's other group keys."""
    base = [i for i, g in members.items() if all(matches(runs[m["path"]], baseline) for m in g)]
    out = {}
    for i, row in enumerate(rows):
        cand = [j for j in base if (rows[j]["plant"], rows[j]["scenario"]) == (row["plant"], row["scenario"])]
        if len(cand) > 1:
            keys = {c.partition("=")[0] for c in baseline}
            cand = [j for j in cand if all(rows[j][k] == row[k] for k in group_by if k not in keys)] or cand
        if len(cand) > 1:
            raise ValueError(f"--baseline {' '.join(baseline)}: {len(cand)} groups of {row['plant']}/"
                             f"{row['scenario']} match it; add a condition (e.g. controller.horizon=20)")
        if cand:
            out[i] = cand[0]
    if not base:
        raise ValueError(f"--baseline {' '.join(baseline)}: no group whose runs all match it")
    return out


def _add_paired(rows: list[dict], members: dict[int, list[dict]], links: dict[int, int]) -> None:
    for i, row in enumerate(rows):
        j = links.get(i)
        mine = {m["seed"]: m for m in members[i]}
        theirs = {m["seed"]: m for m in members[j]} if j is not None else {}
        seeds = sorted(set(mine) & set(theirs), key=str)
        row["pairs"] = len(seeds)
        for what, key in (("d_cost", "cost"), ("d_tube", "tube_size")):
            pairs = np.array([(mine[s][key], theirs[s][key]) for s in seeds], float).reshape(-1, 2)
            pairs = pairs[np.all(np.isfinite(pairs), axis=1)]
            d = pairs[:, 0] - pairs[:, 1]
            mean, lo, hi = paired(d) if d.size else (float("nan"),) * 3
            tie = bool(d.size) and bool(np.all(np.abs(d) <= TIE_RTOL * np.maximum(np.abs(pairs[:, 1]), 1e-12)))
            row.update({what: mean, f"{what}_lo": lo, f"{what}_hi": hi, f"{what}_tie": tie,
                        f"{what}_sig": bool(not tie and np.isfinite(lo) and np.isfinite(hi) and (lo > 0 or hi < 0))})


def _row(key: tuple, g: list[dict], group_by: tuple[str, ...], oracles: dict, params: list[str]) -> dict:
    seeds = {m["seed"] for m in g}
    base = [oracles.get((m["problem"], m["seed"])) for m in g]
    ratio = (np.mean([m["cost"] for m in g]) / np.mean([b["cost"] for b in base])
             if all(b is not None for b in base) else float("nan"))
    ms = np.concatenate([m["solve_ms"] for m in g]) if g else np.zeros(0)
    row = dict(zip(group_columns(group_by), key))
    row.update({"runs": len(g), "dup": len(g) - len(seeds),
                "cost": float(np.mean([m["cost"] for m in g])),
                "cost_std": float(np.std([m["cost"] for m in g])), "cost_ratio": float(ratio),
                "violations": int(sum(m["violations"] for m in g)),
                "infeasible": int(sum(m["infeasible"] for m in g)),
                "solve_ms_median": float(np.median(ms)) if ms.size else float("nan"),
                "solve_ms_p95": float(np.percentile(ms, 95)) if ms.size else float("nan"),
                "qp_size": g[0]["qp_size"], "tube_size": float(np.mean([m["tube_size"] for m in g]))})
    for p in params:
        have = [m["learning"][p] for m in g if p in m["learning"]]
        row[f"narrow[{p}]"] = float(np.mean([h[0] for h in have])) if have else float("nan")
        row[f"width[{p}]"] = float(np.mean([h[1] for h in have])) if have else float("nan")
        row[f"inside[{p}]"] = f"{sum(h[2] for h in have)}/{len(have)}" if have else "-"
    return row


def compare(root, damaged: list | None = None, where: list[str] | None = None,
            group_by: tuple[str, ...] = ("controller",), allow_duplicates: bool = False,
            sort: str | None = None, descending: bool = False, oracle=(), baseline: list[str] | None = None
            ) -> tuple[pd.DataFrame, list[str]]:
    """The comparison table (one row per group) and notes (skipped runs) of the runs below `root` (a folder or a
    list of folders). The oracle runs are looked up below `root` and `oracle` (folders) whatever `where` selects.
    Runs with a damaged file are skipped and their `runs.Damaged` appended to `damaged` (the CLI prints them as
    warnings). `Duplicates` if a (group, seed) has several runs and not `allow_duplicates`; ValueError for an
    unknown `sort` column or an unmatched `baseline`."""
    notes, per = [], []
    refused: dict[tuple, list] = {}  # (controller, plant, scenario) -> [jobs, reason]: a sweep's REFUSED jobs
    damaged = [] if damaged is None else damaged
    group_by = tuple(k for k in group_by if k not in ("plant", "scenario"))
    roots = _roots(root)
    runs = _collect(roots)
    by_path = {str(r.path): r for r in runs}
    for r in runs:
        r.check()
        if r.status == "REFUSED" and not r.damage and (not where or matches(r, list(where))):
            key = (r.meta.get("controller"), r.meta.get("plant"), r.meta.get("scenario"))
            why = str(r.meta.get("refused") or "").splitlines() or [""]  # a meta.json without a reason
            refused.setdefault(key, [0, why[0][:300]])[0] += 1
            continue
        if not _usable(r, notes, damaged) or (where and not matches(r, list(where))):
            continue
        m = _read(r, damaged, notes)
        if m is None:
            continue
        m["group"] = {k: m["controller"] if k == "controller" else _show(lookup(r, k)) for k in group_by}
        per.append(m)
    notes += [f"refused: {c} on {pl}/{sc} ({n} job{'s' if n > 1 else ''}, no run): {why}"
              for (c, pl, sc), (n, why) in sorted(refused.items(), key=lambda kv: tuple(map(str, kv[0])))]
    if not per:
        where_txt = f" with {' '.join(where)}" if where else ""
        raise FileNotFoundError(f"no completed runs under {', '.join(map(str, roots))}{where_txt}")
    dups = duplicates(per, group_by) if "seed" not in group_by else {}  # grouped by seed: one seed per group
    if not allow_duplicates:
        refuse_duplicates(dups, group_by, "select one sweep with --where sweep=ID (rlc ls shows the sweep column), "
                                          "split the groups with --group-by, or pass --allow-duplicates to pool "
                                          "them (marked in the dup column)")
    extra = _collect([Path(o) for o in oracle])
    for r in extra:
        r.check()
        by_path.setdefault(str(r.path), r)
    oracles = _oracles([*runs, *extra], {m["path"]: m for m in per}, damaged, notes)
    params = list(dict.fromkeys(p for m in per for p in m["learning"]))
    keys = sorted({_key(m, group_by) for m in per}, key=lambda k: tuple(str(x) for x in k))
    members = {i: [m for m in per if _key(m, group_by) == key] for i, key in enumerate(keys)}
    rows = [_row(key, members[i], group_by, oracles, params) for i, key in enumerate(keys)]
    if baseline:
        _add_paired(rows, members, _baseline_rows(rows, members, by_path, list(baseline), group_by))
    cols = [*group_columns(group_by), *(c for c in BASE[3:] if c != "dup" or dups),
            *(f"{s}[{p}]" for p in params for s in PARAM_STATS), *(PAIRED if baseline else ())]
    table = pd.DataFrame(rows, columns=cols)
    table.attrs["units"] = {p: next((m["units"][p] for m in per if p in m["units"]), "-") for p in params}
    if baseline:
        table.attrs["baseline"] = " ".join(baseline)
    if sort is not None:
        if sort not in table.columns:
            raise ValueError(f"--sort: expected one of {', '.join(table.columns)} (got {sort!r})")
        table = table.sort_values(sort, ascending=not descending, na_position="last", kind="stable")
        table = table.reset_index(drop=True)
    if dups:
        notes.extend(f"duplicate {d}" for d in describe_duplicates(dups, group_by))
    return table, notes


def _show(v) -> str:
    return "-" if v is None else str(v)


HEAD = {"plant": "plant", "scenario": "scenario", "controller": "method", "runs": "n", "dup": "dup",
        "cost": "cost", "cost_ratio": "cost / oracle", "violations": "violations", "infeasible": "infeasible",
        "solve_ms_median": "step ms", "solve_ms_p95": "step ms (p95)", "qp_size": "QP size",
        "tube_size": "tube size", "pairs": "pairs"}
# why a cell reads "-" (the footnote under the table names the first row of each)
UNDEFINED = {"cost_ratio": "no oracle run (controller=nominal_mpc controller.oracle=true) of the same problem "
                           "(plant, scenario, steps) and seeds in these folders (or --oracle DIR)",
             "tube_size": "the method plans no tube", "narrow": "the method learns no parameter set, or not this "
                                                                "parameter",
             "width": "the runs do not learn this parameter", "inside": "the runs do not learn this parameter",
             "solve_ms_median": "no step solved an optimisation problem",
             "solve_ms_p95": "no step solved an optimisation problem", "qp_size": "the method reports no QP size",
             "cost": "no finite cost", "d_cost": "no baseline run with a shared seed (or one seed: no interval)",
             "d_tube": "no tube in the method or its baseline, or no shared seed"}


def _param(c: str) -> tuple[str, str] | None:
    """('narrow', p) for the column narrow[p]; None for another column."""
    if c.endswith("]") and "[" in c:
        stat, p = c[:-1].split("[", 1)
        if stat in PARAM_STATS:
            return stat, p
    return None


def head(c: str, table: pd.DataFrame) -> str:
    """A column's heading: narrow[wind_az] reads `wind_az narrower`, width[wind_az] `wind_az width [m/s^2]`."""
    par = _param(c)
    if par:
        stat, p = par
        unit = table.attrs.get("units", {}).get(p, "-")
        return {"narrow": f"{p} narrower", "width": f"{p} width [{unit}]", "inside": f"θ* in Θ ({p})"}[stat]
    if c in ("d_cost", "d_tube"):
        return f"Δ {'cost' if c == 'd_cost' else 'tube'} vs {table.attrs.get('baseline', 'baseline')}"
    return HEAD.get(c, c)


def _fmt(v, d=4) -> str:
    if isinstance(v, (float, np.floating)):
        return f"{v:.{d}g}" if np.isfinite(v) else "-"
    return str(v)


HIDDEN = ("cost_std", "d_cost_lo", "d_cost_hi", "d_cost_sig", "d_cost_tie", "d_tube_lo", "d_tube_hi", "d_tube_sig",
          "d_tube_tie")


def display_columns(table: pd.DataFrame) -> list[str]:
    """Every column that a table shows (the std and the interval bounds are part of their column's cell)."""
    return [c for c in table.columns if c not in HIDDEN]


def resolve_columns(table: pd.DataFrame, names: list[str]) -> list[str]:
    """`--columns`: csv names or their aliases (method, n, tube, step_ms, ratio, viol), `all`, `paper` (the LaTeX
    main table) or `screen` (the terminal's default: paper, infeasible, narrow[p], inside[p], the paired columns); every
    unknown name is a ValueError listing the known ones."""
    out: list[str] = []
    for n in names:
        if n == "all":
            out += display_columns(table)
        elif n == "paper":
            out += [c for c in (*_groups(table), *PAPER[:2], "dup", *PAPER[2:]) if c in table.columns]
        elif n == "screen":  # the terminal's default: the paper's columns, the learning, the paired differences
            out += [c for c in (*_groups(table), *PAPER[:2], "dup", *PAPER[2:], "infeasible") if c in table.columns]
            out += [c for c in display_columns(table) if (_param(c) or ("", ""))[0] in ("narrow", "inside")
                    or c in PAIRED]
        else:
            c = ALIASES.get(n, n)
            if c not in table.columns or c in HIDDEN:
                known = [*display_columns(table), *ALIASES, "all", "paper"]
                raise ValueError(f"--columns: {n!r} is not a column of this table (expected some of "
                                 f"{', '.join(known)})")
            out.append(c)
    return list(dict.fromkeys(out))


def _groups(table: pd.DataFrame) -> list[str]:
    """The group columns that tell the rows apart (a plant or scenario shared by every row goes to the caption)."""
    fixed = set(BASE) | set(PAIRED) | {c for c in table.columns if _param(c)}
    cols = [c for c in table.columns if c not in fixed]
    return [c for c in ("plant", "scenario") if table[c].nunique() > 1] + cols


def _cell(row, c: str) -> str:
    if c == "cost":
        if not np.isfinite(row["cost"]):
            txt = "-"
        else:  # one run has no spread: no "± 0" (the n column says 1)
            txt = _fmt(row["cost"]) + (f" ± {_fmt(row['cost_std'], 2)}" if row["runs"] > 1 else "")
    elif c in ("d_cost", "d_tube"):
        v, lo, hi = row[c], row[f"{c}_lo"], row[f"{c}_hi"]
        if not np.isfinite(v):
            txt = "-"
        elif row.get(f"{c}_tie") and v != 0:  # within the solver's round-off of the baseline at every seed
            txt = f"{_fmt(v, 2)} (tie)"
        elif not (np.isfinite(lo) and np.isfinite(hi)):
            txt = f"{_fmt(v, 3)} (n = {row['pairs']})"
        else:
            txt = f"{_fmt(v, 3)} [{_fmt(lo, 3)}, {_fmt(hi, 3)}]" + (" *" if row[f"{c}_sig"] else "")
    else:
        d = 3 if c.startswith("solve_ms") or _param(c) else 4
        txt = _fmt(row[c], d)
    return plain(txt, keep_newlines=False)


def _name(row, table: pd.DataFrame) -> str:
    groups = [c for c in table.columns if c not in BASE and c not in PAIRED and not _param(c)]
    return " ".join(str(row[c]) for c in ("controller", *groups) if c in table.columns) or str(row["scenario"])


def footnotes(table: pd.DataFrame, cols: list[str] | None = None) -> list[str]:
    """One line per shown column with a "-" cell: why it is undefined, with the first such row as the example; the
    meaning of the dup column and of the paired columns."""
    parts = []
    for c in cols or display_columns(table):
        for _, row in table.iterrows():
            if _cell(row, c) == "-":
                why = UNDEFINED.get((_param(c) or (c,))[0], "no value")
                parts.append(f"{head(c, table)} of {_name(row, table)}: {why}")
                break
    out = ["-: not defined for this method or these runs, e.g. " + "; ".join(parts)] if parts else []
    shown = cols or display_columns(table)
    if "dup" in shown and (table["dup"] > 0).any():
        out.append("dup: runs of the group that repeat a seed of another run of the group (pooled by "
                   "--allow-duplicates; listed in the notes)")
    if "cost" in shown and (table["runs"] == 1).any():
        out.append("cost: mean ± std over seeds; n = 1: one run, no spread")
    if any(c in shown for c in ("d_cost", "d_tube")):
        out.append(f"Δ: mean over the shared seeds of the paired difference to {table.attrs.get('baseline')} "
                   f"[{CONFIDENCE:.0%} bootstrap interval over seeds]; *: the interval excludes 0; tie: every "
                   f"per-seed difference within {TIE_RTOL:g} of the baseline (solver round-off) (docs/metrics.md)")
    return out


def _align(c: str) -> str:
    return "l" if c in ("plant", "scenario", "controller", "qp_size") or c not in BASE and not _param(c) and \
        c not in PAIRED else "r"


def _label_columns(table: pd.DataFrame, cols: list[str]) -> list[str]:
    """The columns among `cols` that name a row (plant, scenario, method, the --group-by keys), not a metric."""
    return [c for c in cols if c not in BASE[3:] and c not in PAIRED and not _param(c)]


def _grid(table: pd.DataFrame, cols: list[str], transpose: bool) -> tuple[list[str], list[list[str]], str]:
    """(headings, rows of cells, LaTeX alignment); transposed: one column per group (its label cells joined),
    one row per metric."""
    heads = [head(c, table) for c in cols]
    lines = [[_cell(r, c) for c in cols] for _, r in table.iterrows()]
    if not transpose:
        return heads, lines, "".join(_align(c) for c in cols)
    labels = _label_columns(table, cols)
    names = [" ".join(ln[cols.index(c)] for c in labels) for ln in lines]
    body = [[h, *(ln[i] for ln in lines)] for i, (c, h) in enumerate(zip(cols, heads)) if c not in labels]
    return ["", *names], body, "l" + "r" * len(names)


# the headings of the paper's columns in the LaTeX table (the caption defines them): a one-column page is about
# 345 pt wide (article, 10 pt), and the full headings alone take more
SHORT = {"violations": "viol.", "tube_size": "tube", "cost_ratio": "ratio", "solve_ms_median": "ms",
         "controller": "method"}
COLSEP_PT = 4  # \tabcolsep of the compact table (LaTeX's 6 pt would add 28 pt to the 7 columns)


def _latex(table: pd.DataFrame, cols: list[str], caption: str | None, label: str, footnote: bool,
           transpose: bool, short: bool = False) -> str:
    n = int(table["runs"].sum()) if len(table) else 0
    const = [f"{c} {table[c].iloc[0]}" for c in ("plant", "scenario") if c not in cols and len(table)
             and table[c].nunique() == 1]
    what = ("n: seeds per method; viol.: constraint violations (steps, summed); tube: mean tube size; cost: mean "
            "± std over seeds; ratio: cost / the perfect-knowledge nominal MPC's over the same seeds; ms: median "
            "step time" if short else "n seeds per method, constraint violations (steps, summed), mean tube size, "
            "mean cost ± std over seeds, cost relative to the perfect-knowledge nominal MPC, median step time in ms")
    cap = caption if caption is not None else (
        f"Comparison of {n} runs" + (f" ({', '.join(const)})" if const else "") + f": {what} (docs/metrics.md).")
    heads, lines, align = _grid(table, cols, transpose)
    if short and not transpose:
        heads = [SHORT.get(c, h) for c, h in zip(cols, heads)]
    return latex.table(heads, lines, align, cap, label, footnotes(table, cols) if footnote else [],
                       colsep_pt=COLSEP_PT if short else None)


def render(table: pd.DataFrame, fmt: str = "terminal", caption: str | None = None, label: str = "tab:compare",
           footnote: bool = True, columns: list[str] | None = None, transpose: bool = False) -> str:
    """The table in `fmt`; terminal, markdown and latex carry the footnotes (`footnotes`), csv only the values.
    `columns` (resolve_columns names) picks the columns; `transpose` puts the groups in the columns. LaTeX without
    `columns` is a main table of the PAPER columns (one-column width) and, when there are more, a second table of
    the rest (transposed where that is narrower)."""
    cols = resolve_columns(table, columns) if columns else None
    if fmt == "csv":
        keep = set(cols or table.columns) | ({"cost_std"} if cols and "cost" in cols else set())
        return table[[c for c in table.columns if c in keep]].to_csv(index=False)
    if fmt == "latex":
        if cols:
            return _latex(table, cols, caption, label, footnote, transpose)
        main = resolve_columns(table, ["paper"])
        out = _latex(table, main, caption, label, footnote, transpose, short=True)
        rest = [c for c in display_columns(table) if c not in main and c not in _label_columns(table, [c])]
        if rest:
            more = [*_label_columns(table, main), *rest]
            cap = f"{caption or 'Comparison'} (continued): the other columns (docs/metrics.md)."
            out += "\n\n" + _latex(table, more, cap, f"{label}-more", footnote,
                                    transpose or len(rest) > len(table))
        return out
    cols = cols or (display_columns(table) if fmt == "markdown" else resolve_columns(table, ["screen"]))
    heads, lines, _ = _grid(table, cols, transpose)
    notes = footnotes(table, cols) if footnote else []
    if fmt == "markdown":
        out = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
        out += ["| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |" for cells in lines]
        return "\n".join(out + ([""] + notes if notes else []))
    from io import StringIO

    from rich.console import Console
    from rich.table import Table
    const = [f"{c} {table[c].iloc[0]}" for c in ("plant", "scenario") if c not in cols and len(table)
             and table[c].nunique() == 1]
    t = Table(title="rlc compare" + (f": {', '.join(const)}" if const else ""),
              caption="\n".join(markup(n) for n in notes) or None, caption_justify="left")
    for h in heads:
        t.add_column(markup(h), overflow="fold")
    for cells in lines:
        t.add_row(*[markup(c) for c in cells])
    width = sum(3 + max([len(h), *(len(ln[i]) for ln in lines)]) for i, h in enumerate(heads)) + 1
    buf = StringIO()  # as wide as the table needs (a log file or a pipe is never cut to 80 columns)
    Console(file=buf, width=max(100, min(width, 400)), force_terminal=False).print(t)
    return buf.getvalue()
