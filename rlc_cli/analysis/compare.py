"""`rlc compare DIR`: the comparison table of a sweep, computed from the runs' parquet files (docs/metrics.md).

One row per (plant, scenario, controller) group, aggregated over the group's runs (seeds):

    runs          number of runs in the group (COMPLETED ones; others are listed and skipped)
    cost          mean over runs of the total cost (sum of the step table's stage_cost), with the std over runs
    cost ratio    mean cost / mean cost of the nominal MPC with perfect model knowledge (controller=nominal_mpc with
                  controller.oracle=true) of the same plant and scenario over the same seeds; "-" without one
    violations    sum over runs of the steps with `violated`
    infeasible    sum over runs of the steps with `solved == false`
    solve ms      median and 95th percentile of solve_ms over all steps of the group that solved something (> 0)
    QP size       variables x rows, from summary.json (a property of the problem, not of the data)
    set width     mean over runs of theta_width at the last step (the final parameter-set width)
    tube size     mean over runs of the mean over steps of tube_s_mean (the planned tube along the horizon; the
                  measure of conservatism); "-" for methods without a tube

Rows: one per plant and scenario (costs of different plants or scenarios are never pooled) and per value of the
`group_by` keys (default: the controller; any key `rlc ls --where` accepts, e.g. controller.horizon). `where` selects
the runs first (the semantics of `rlc ls --where`: analysis.runs.matches). Two runs of one group with the same seed
(a date folder that holds several sweeps) are refused (`Duplicates`) unless `allow_duplicates`: then the `dup`
column counts the extra runs and a footnote names them.

Formats: terminal (rich), markdown, latex (analysis.latex: booktabs, caption, label), csv.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..core import layout
from . import latex
from .runs import Damaged, Run, find_runs, flatten, lookup, markup, matches, plain

COLUMNS = ("plant", "scenario", "controller", "runs", "dup", "cost", "cost_std", "cost_ratio", "violations",
           "infeasible", "solve_ms_median", "solve_ms_p95", "qp_size", "set_width", "tube_size")


def _steps(run: Run) -> pd.DataFrame:
    """The run's step table (runs.Run.steps: a damaged file raises runs.Damaged)."""
    return run.steps().to_pandas()


def _label(run: Run) -> str:
    cfg = flatten(run.config())
    name = cfg.get("controller.name") or run.meta.get("controller", "?")
    if name == "nominal_mpc" and cfg.get("controller.oracle"):
        return "nominal_mpc (oracle)"
    return str(name)


def run_metrics(run: Run) -> dict:
    """The per-run metrics, from the step table only (plus the QP size from summary.json)."""
    df = _steps(run)
    ms = df["solve_ms"].to_numpy(float)
    tube = df["tube_s_mean"].to_numpy(float)
    qp = (run.summary or {}).get("qp_size")
    return {"path": str(run.path), "plant": str(run.meta.get("plant")), "scenario": str(run.meta.get("scenario")),
            "controller": _label(run), "seed": run.meta.get("seed"), "cost": float(df["stage_cost"].sum()),
            "violations": int(df["violated"].sum()), "infeasible": int((~df["solved"]).sum()),
            "solve_ms": ms[ms > 0], "set_width": float(df["theta_width"].iloc[-1]),
            "tube_size": float(np.nanmean(tube)) if np.any(np.isfinite(tube)) else float("nan"),
            "qp_size": f"{qp[0]} x {qp[1]}" if qp else "-"}


class Duplicates(ValueError):
    """Runs of one group with the same seed: pooling them would count a seed twice."""


def _key(m: dict, group_by: tuple[str, ...]) -> tuple:
    return (m["plant"], m["scenario"], *(m["group"][k] for k in group_by))


def group_columns(group_by: tuple[str, ...]) -> list[str]:
    return ["plant", "scenario", *(k for k in group_by if k not in ("plant", "scenario"))]


def _differing(paths: list[str]) -> list[str]:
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
        diff = _differing(paths)
        why = f"differ in {', '.join(diff[:6])}" if diff else "identical configs (copies or reruns)"
        out.append(f"{what}: {len(paths)} runs ({why}): " + ", ".join(plain(p) for p in paths))
    return out


def compare(root: Path, damaged: list | None = None, where: list[str] | None = None,
            group_by: tuple[str, ...] = ("controller",), allow_duplicates: bool = False,
            sort: str | None = None, descending: bool = False) -> tuple[pd.DataFrame, list[str]]:
    """The comparison table (one row per group) and notes (skipped runs). Runs with a damaged file are skipped and
    their `runs.Damaged` appended to `damaged` (the CLI prints them as warnings). `Duplicates` if a (group, seed)
    has several runs and not `allow_duplicates`; ValueError for an unknown `sort` column."""
    notes, per = [], []
    refused: dict[tuple, list] = {}  # (controller, plant, scenario) -> [jobs, reason]: a sweep's REFUSED jobs
    damaged = [] if damaged is None else damaged
    group_by = tuple(k for k in group_by if k not in ("plant", "scenario"))
    for r in find_runs(Path(root)):
        r.check()
        if r.status == "COMPLETED" and not r.damage and not any((r.path / layout.STEPS).glob(layout.ITER_GLOB)):
            notes.append(f"skipped {r.path} (no step files)")
            continue
        if r.status == "REFUSED" and not r.damage and (not where or matches(r, list(where))):
            key = (r.meta.get("controller"), r.meta.get("plant"), r.meta.get("scenario"))
            refused.setdefault(key, [0, str(r.meta.get("refused", "")).splitlines()[0][:300]])[0] += 1
            continue
        if r.status != "COMPLETED":
            damaged.extend(r.damage)
            notes.append(f"skipped {r.path} ({r.status})")
            continue
        if where and not matches(r, list(where)):
            continue
        try:
            m = run_metrics(r)
        except Damaged as d:
            damaged.append(d)
            notes.append(f"skipped {r.path} (DAMAGED)")
            continue
        except (KeyError, IndexError, TypeError, ValueError) as e:  # a readable table without the step columns
            damaged.append(Damaged(r.path, "steps/", f"{type(e).__name__}: {e}"))
            notes.append(f"skipped {r.path} (DAMAGED)")
            continue
        m["group"] = {k: m["controller"] if k == "controller" else _show(lookup(r, k)) for k in group_by}
        per.append(m)
    notes += [f"refused: {c} on {pl}/{sc} ({n} job{'s' if n > 1 else ''}, no run): {why}"
              for (c, pl, sc), (n, why) in sorted(refused.items(), key=lambda kv: tuple(map(str, kv[0])))]
    if not per:
        raise FileNotFoundError(f"no completed runs under {root}" + (f" with {' '.join(where)}" if where else ""))
    dups = duplicates(per, group_by) if "seed" not in group_by else {}  # grouped by seed: one seed per group
    if dups and not allow_duplicates:
        raise Duplicates("runs of the same group and seed would be pooled (several sweeps in one folder?):\n  "
                         + "\n  ".join(describe_duplicates(dups, group_by))
                         + "\nselect one sweep with --where, split the groups with --group-by, or pass "
                           "--allow-duplicates to pool them (marked in the dup column)")
    rows = []
    for key in sorted({_key(m, group_by) for m in per}, key=lambda k: tuple(str(x) for x in k)):
        g = [m for m in per if _key(m, group_by) == key]
        plant, scen = key[:2]
        base = [m for m in per if (m["plant"], m["scenario"], m["controller"]) == (plant, scen, ORACLE)]
        seeds = {m["seed"] for m in g}
        base = [m for m in base if m["seed"] in seeds]
        ratio = (np.mean([m["cost"] for m in g]) / np.mean([m["cost"] for m in base])
                 if base and {m["seed"] for m in base} == seeds else float("nan"))
        ms = np.concatenate([m["solve_ms"] for m in g]) if g else np.zeros(0)
        row = dict(zip(group_columns(group_by), key))
        row.update({"runs": len(g), "dup": len(g) - len(seeds),
                    "cost": float(np.mean([m["cost"] for m in g])),
                    "cost_std": float(np.std([m["cost"] for m in g])), "cost_ratio": float(ratio),
                    "violations": int(sum(m["violations"] for m in g)),
                    "infeasible": int(sum(m["infeasible"] for m in g)),
                    "solve_ms_median": float(np.median(ms)) if ms.size else float("nan"),
                    "solve_ms_p95": float(np.percentile(ms, 95)) if ms.size else float("nan"),
                    "qp_size": g[0]["qp_size"], "set_width": float(np.mean([m["set_width"] for m in g])),
                    "tube_size": float(np.mean([m["tube_size"] for m in g]))})
        rows.append(row)
    cols = [*group_columns(group_by), *(c for c in COLUMNS[3:] if c != "dup" or dups)]
    table = pd.DataFrame(rows, columns=cols)
    if sort is not None:
        if sort not in table.columns:
            raise ValueError(f"--sort: expected one of {', '.join(table.columns)} (got {sort!r})")
        table = table.sort_values(sort, ascending=not descending, na_position="last", kind="stable")
        table = table.reset_index(drop=True)
    if dups:
        notes.extend(f"duplicate {d}" for d in describe_duplicates(dups, group_by))
    return table, notes


ORACLE = "nominal_mpc (oracle)"


def _show(v) -> str:
    return "-" if v is None else str(v)


HEAD = {"plant": "plant", "scenario": "scenario", "controller": "controller", "runs": "runs", "dup": "dup",
        "cost": "cost", "cost_ratio": "cost / oracle", "violations": "violations", "infeasible": "infeasible",
        "solve_ms_median": "solve ms (median)", "solve_ms_p95": "solve ms (p95)", "qp_size": "QP size",
        "set_width": "set width", "tube_size": "tube size"}
# why a cell reads "-" (the footnote under the table names the first row of each)
UNDEFINED = {"cost_ratio": "no oracle run (controller=nominal_mpc controller.oracle=true) of the same plant, scenario "
                           "and seeds",
             "tube_size": "the method plans no tube", "set_width": "the method learns no parameter set",
             "solve_ms_median": "no step solved an optimisation problem",
             "solve_ms_p95": "no step solved an optimisation problem", "qp_size": "the method reports no QP size",
             "cost": "no finite cost"}


def _fmt(v, d=4) -> str:
    if isinstance(v, float):
        return f"{v:.{d}g}" if np.isfinite(v) else "-"
    return str(v)


def _display_columns(table: pd.DataFrame) -> list[str]:
    return [c for c in table.columns if c != "cost_std"]


def _cell(row, c: str) -> str:
    if c == "cost":
        txt = f"{_fmt(row['cost'])} ± {_fmt(row['cost_std'], 2)}" if np.isfinite(row["cost"]) else "-"
    else:
        d = 3 if c.startswith("solve_ms") else 4
        txt = _fmt(row[c], d) if c in HEAD else _fmt(row[c])
    return plain(txt, keep_newlines=False)


def _name(row, table: pd.DataFrame) -> str:
    groups = [c for c in table.columns if c not in COLUMNS]
    return " ".join(str(row[c]) for c in ("controller", *groups) if c in table.columns) or str(row["scenario"])


def footnotes(table: pd.DataFrame) -> list[str]:
    """One line per column with a "-" cell: why it is undefined, with the first such row as the example; and the
    meaning of the dup column."""
    parts = []
    for c in _display_columns(table):
        for _, row in table.iterrows():
            if _cell(row, c) == "-":
                parts.append(f"{HEAD.get(c, c)} of {_name(row, table)}: {UNDEFINED.get(c, 'no value')}")
                break
    out = ["-: not defined for this method or these runs, e.g. " + "; ".join(parts)] if parts else []
    if "dup" in table.columns and (table["dup"] > 0).any():
        out.append("dup: runs of the group that repeat a seed of another run of the group (pooled by "
                   "--allow-duplicates; listed in the notes)")
    return out


def render(table: pd.DataFrame, fmt: str = "terminal", caption: str | None = None, label: str = "tab:compare",
           footnote: bool = True) -> str:
    """The table in `fmt`; terminal, markdown and latex carry the footnotes (`footnotes`), csv only the values."""
    if fmt == "csv":
        return table.to_csv(index=False)
    cols = _display_columns(table)
    heads = [HEAD.get(c, c) for c in cols]
    lines = [[_cell(r, c) for c in cols] for _, r in table.iterrows()]
    notes = footnotes(table) if footnote else []
    if fmt == "markdown":
        out = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
        out += ["| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |" for cells in lines]
        return "\n".join(out + ([""] + notes if notes else []))
    if fmt == "latex":
        n = int(table["runs"].sum()) if len(table) else 0
        cap = caption if caption is not None else (
            f"Comparison of {n} runs: mean cost ± std over seeds, cost relative to the perfect-knowledge nominal "
            "MPC, constraint violations and infeasible solves (steps, summed), solve time, QP size, final "
            "parameter-set width and mean tube size (docs/metrics.md).")
        align = "".join("r" if c not in ("plant", "scenario", "controller", "qp_size") and c in HEAD else "l"
                        for c in cols)
        return latex.table(heads, lines, align, cap, label, notes)
    from io import StringIO

    from rich.console import Console
    from rich.table import Table
    t = Table(title="rlc compare", caption="\n".join(markup(n) for n in notes) or None, caption_justify="left")
    for h in heads:
        t.add_column(h)
    for cells in lines:
        t.add_row(*[markup(c) for c in cells])
    buf = StringIO()
    Console(file=buf, width=200, force_terminal=False).print(t)
    return buf.getvalue()
