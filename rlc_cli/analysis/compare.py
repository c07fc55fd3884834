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

Formats: terminal (rich), markdown, latex, csv.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .runs import Damaged, Run, find_runs, flatten, markup, plain

COLUMNS = ("plant", "scenario", "controller", "runs", "cost", "cost_std", "cost_ratio", "violations", "infeasible",
           "solve_ms_median", "solve_ms_p95", "qp_size", "set_width", "tube_size")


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


def compare(root: Path, damaged: list | None = None) -> tuple[pd.DataFrame, list[str]]:
    """The comparison table (one row per group) and notes (skipped runs). Runs with a damaged file are skipped and
    their `runs.Damaged` appended to `damaged` (the CLI prints them as warnings)."""
    notes, per = [], []
    damaged = [] if damaged is None else damaged
    for r in find_runs(Path(root)):
        r.check()
        if r.status == "COMPLETED" and not r.damage and not any((r.path / "steps").glob("iter-*.parquet")):
            notes.append(f"skipped {r.path} (no step files)")
            continue
        if r.status != "COMPLETED":
            damaged.extend(r.damage)
            notes.append(f"skipped {r.path} ({r.status})")
            continue
        try:
            per.append(run_metrics(r))
        except Damaged as d:
            damaged.append(d)
            notes.append(f"skipped {r.path} (DAMAGED)")
        except (KeyError, IndexError, TypeError, ValueError) as e:  # a readable table without the step columns
            damaged.append(Damaged(r.path, "steps/", f"{type(e).__name__}: {e}"))
            notes.append(f"skipped {r.path} (DAMAGED)")
    if not per:
        raise FileNotFoundError(f"no completed runs under {root}")
    rows = []
    keys = sorted({(m["plant"], m["scenario"], m["controller"]) for m in per})
    for plant, scen, ctl in keys:
        g = [m for m in per if (m["plant"], m["scenario"], m["controller"]) == (plant, scen, ctl)]
        base = [m for m in per if (m["plant"], m["scenario"], m["controller"]) == (plant, scen, "nominal_mpc (oracle)")]
        seeds = {m["seed"] for m in g}
        base = [m for m in base if m["seed"] in seeds]
        ratio = (np.mean([m["cost"] for m in g]) / np.mean([m["cost"] for m in base])
                 if base and {m["seed"] for m in base} == seeds else float("nan"))
        ms = np.concatenate([m["solve_ms"] for m in g]) if g else np.zeros(0)
        rows.append({"plant": plant, "scenario": scen, "controller": ctl, "runs": len(g),
                     "cost": float(np.mean([m["cost"] for m in g])),
                     "cost_std": float(np.std([m["cost"] for m in g])), "cost_ratio": float(ratio),
                     "violations": int(sum(m["violations"] for m in g)),
                     "infeasible": int(sum(m["infeasible"] for m in g)),
                     "solve_ms_median": float(np.median(ms)) if ms.size else float("nan"),
                     "solve_ms_p95": float(np.percentile(ms, 95)) if ms.size else float("nan"),
                     "qp_size": g[0]["qp_size"], "set_width": float(np.mean([m["set_width"] for m in g])),
                     "tube_size": float(np.mean([m["tube_size"] for m in g]))})
    return pd.DataFrame(rows, columns=list(COLUMNS)), notes


HEAD = {"plant": "plant", "scenario": "scenario", "controller": "controller", "runs": "runs", "cost": "cost",
        "cost_ratio": "cost / oracle", "violations": "violations", "infeasible": "infeasible",
        "solve_ms_median": "solve ms (median)", "solve_ms_p95": "solve ms (p95)", "qp_size": "QP size",
        "set_width": "set width", "tube_size": "tube size"}


def _cells(row) -> list[str]:
    def f(v, d=4):
        if isinstance(v, float):
            return f"{v:.{d}g}" if np.isfinite(v) else "-"
        return str(v)
    return [plain(c, keep_newlines=False) for c in _raw_cells(row, f)]


def _raw_cells(row, f) -> list:
    return [row["plant"], row["scenario"], row["controller"], str(row["runs"]),
            f"{f(row['cost'])} ± {f(row['cost_std'], 2)}", f(row["cost_ratio"]), str(row["violations"]),
            str(row["infeasible"]), f(row["solve_ms_median"], 3), f(row["solve_ms_p95"], 3), row["qp_size"],
            f(row["set_width"]), f(row["tube_size"])]


def render(table: pd.DataFrame, fmt: str = "terminal") -> str:
    heads = list(HEAD.values())
    if fmt == "csv":
        return table.to_csv(index=False)
    lines = [_cells(r) for _, r in table.iterrows()]
    if fmt == "markdown":
        out = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
        out += ["| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |" for cells in lines]
        return "\n".join(out)
    if fmt == "latex":
        esc = lambda c: c.replace("_", r"\_").replace("±", r"$\pm$").replace("%", r"\%")  # noqa: E731
        out = [r"\begin{tabular}{lll" + "r" * (len(heads) - 3) + "}", r"\hline",
               " & ".join(esc(h) for h in heads) + r" \\", r"\hline"]
        out += [" & ".join(esc(c) for c in cells) + r" \\" for cells in lines]
        out += [r"\hline", r"\end{tabular}"]
        return "\n".join(out)
    from io import StringIO

    from rich.console import Console
    from rich.table import Table
    t = Table(title="rlc compare")
    for h in heads:
        t.add_column(h)
    for cells in lines:
        t.add_row(*[markup(c) for c in cells])
    buf = StringIO()
    Console(file=buf, width=200, force_terminal=False).print(t)
    return buf.getvalue()
