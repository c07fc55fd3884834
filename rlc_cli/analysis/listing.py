"""`rlc ls`: one record per run (the fields of `--json`), its sort keys and the cells of the table.

Every field comes from the run's files (analysis.runs): meta.json (status, plant, start, end, duration_s, tags,
notes), summary.json (the headline metrics) and .hydra/overrides.yaml. The table shows a compact column set that
fits 80 columns (`COMPACT`); `--wide` shows every column (`WIDE`).
"""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

from .runs import Run, plain

# column -> the record field it shows
COLUMNS = {"run": "run", "status": "status", "plant": "plant", "controller": "controller", "scenario": "scenario",
           "seed": "seed", "start": "start", "duration": "duration_s", "overrides": "overrides", "cost": "cost",
           "viol": "violations", "infeas": "infeasible", "narrower": "narrower", "tags": "tags",
           "notes": "notes", "error": "error", "sweep": "sweep"}
COMPACT = ("run", "status", "plant", "controller", "scenario", "sweep", "seed", "start", "duration", "cost", "tags")
WIDE = ("run", "status", "plant", "controller", "scenario", "sweep", "seed", "start", "duration", "overrides", "cost",
        "viol", "infeas", "narrower", "tags", "notes", "error")  # --wide: narrower as one column per parameter
PLAIN = ("run", "status", "controller", "scenario", "seed", "overrides", "cost", "viol", "infeas", "narrower",
         "tags", "error", "sweep")  # the tab-separated `--plain` lines, after a header row of these names (the
#                                    order of issue 19's columns is kept: scripts split on it; sweep came last)


def _time(s) -> datetime | None:
    try:
        t = datetime.fromisoformat(str(s))
    except ValueError:
        return None
    return t if t.tzinfo else t.replace(tzinfo=timezone.utc)


def duration(meta: dict) -> float | None:
    """The run's wall time [s]: meta's duration_s, else end - start; None while unknown."""
    d = meta.get("duration_s")
    if isinstance(d, (int, float)) and not isinstance(d, bool):
        return float(d)
    a, b = _time(meta.get("start")), _time(meta.get("end"))
    return (b - a).total_seconds() if a and b else None


def record(run: Run, root: Path) -> dict:
    """The run's fields, as `rlc ls --json` writes them."""
    s, m = run.summary or {}, run.meta
    try:
        rel = str(run.path.relative_to(root))
    except ValueError:
        rel = str(run.path)
    notes = m.get("notes") if isinstance(m.get("notes"), list) else []
    return {"run": rel if rel != "." else run.path.name, "path": str(run.path.resolve()), "status": run.status,
            "plant": m.get("plant", s.get("plant")), "controller": m.get("controller", s.get("controller")),
            "scenario": m.get("scenario", s.get("scenario")), "seed": m.get("seed", s.get("seed")),
            "start": m.get("start"), "end": m.get("end"), "duration_s": duration(m), "overrides": run.overrides,
            "cost": s.get("total_cost"), "violations": s.get("violations"), "infeasible": s.get("infeasible"),
            "narrower": narrower(s), "tags": run.tags, "sweep": m.get("sweep_id"), "sweep_dir": m.get("sweep_dir"),
            "notes": [n for n in notes if isinstance(n, dict)], "error": run.error_line()}


def narrower(summary: dict) -> dict:
    """{parameter: prior width / final width of Theta_k along it} (summary.json `learning`: each parameter in its
    own unit; a run made before it had one number over all parameters, kept for its one parameter only)."""
    learned = summary.get("learning")
    if isinstance(learned, dict):
        return {str(p): v.get("width_ratio") for p, v in learned.items() if isinstance(v, dict)}
    final = summary.get("final_interval")
    if isinstance(final, dict) and len(final) == 1 and "width_ratio" in summary:
        return {str(p): summary["width_ratio"] for p in final}
    return {}


def param_column(column: str) -> str | None:
    """The parameter of a `narrow[p]` column (`ls --wide`, `--sort narrow[p]`); None for another column."""
    if column.startswith("narrow[") and column.endswith("]"):
        return column[len("narrow["):-1]
    return None


def param_columns(recs: list[dict]) -> list[str]:
    """`narrow[p]` for every parameter of the runs, in order of appearance."""
    return [f"narrow[{p}]" for p in dict.fromkeys(p for r in recs for p in r["narrower"])]


def value(rec: dict, column: str):
    p = param_column(column)
    return rec["narrower"].get(p) if p is not None else rec[COLUMNS[column]]


def shorten(text: str, width: int) -> str:
    """`text` cut to `width` characters with an ellipsis in the middle (a run's date folder and its job name
    both stay readable)."""
    if len(text) <= width or width < 5:
        return text
    head = (width - 1) // 2
    return text[:head] + "…" + text[len(text) - (width - 1 - head):]


def sort_key(rec: dict, column: str):
    """A key that orders any column's values, missing values last (ascending)."""
    v = value(rec, column)
    if column == "start":
        v = _time(v)
        v = v.timestamp() if v else None
    if isinstance(v, list):
        v = " ".join(str(x) for x in v)
    if v is None:
        return (2, 0, "")
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return (0, v, "")
    return (1, 0, str(v))


def _dur(s: float | None) -> str:
    if s is None:
        return "-"
    if s < 60:
        return f"{s:.1f}s"
    m, sec = divmod(int(round(s)), 60)
    return f"{m}m{sec:02d}s" if m < 60 else f"{m // 60}h{m % 60:02d}m"


def _short(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "-" if v is None else str(v)


def cell(rec: dict, column: str) -> str:
    """The column's text for the table and `--plain` (control characters removed: analysis.runs.plain)."""
    v = value(rec, column)
    if column == "start":
        t = _time(v)
        txt = t.strftime("%m-%d %H:%M") if t else _short(v)
    elif column == "duration":
        txt = _dur(v)
    elif column == "overrides":
        txt = " ".join(str(o) for o in v)
    elif column == "tags":
        txt = ",".join(v)
    elif column == "notes":
        txt = " | ".join(str(n.get("text", "")) for n in v)
    elif column == "narrower":
        txt = ",".join(f"{p}:{_short(r)}" for p, r in v.items()) or "-"
    elif param_column(column) is not None and isinstance(v, (int, float)):
        txt = f"{v:.3g}x"
    else:
        txt = _short(v)
    return plain(txt, keep_newlines=False)


DROP_FIRST = ("scenario", "plant", "duration", "start", "sweep", "tags", "viol", "infeas", "narrower", "seed", "cost",
              "notes", "overrides", "controller")  # what a narrow terminal leaves out first (the run and status stay)
FOLD = ("run", "overrides", "notes", "error")  # columns that may wrap (or, error, be cut with an ellipsis)


def fit(recs: list[dict], columns: tuple[str, ...], width: int, wide: bool = False) -> tuple[list[str], dict, list]:
    """The table's columns for a terminal `width`: (columns shown, {column: value} of the columns that hold one
    value for every run (shown in the title instead; plant and scenario only), columns left out to fit). Empty
    tags/notes/error columns are left out. Unless `wide`, columns are dropped (`DROP_FIRST`) until every column
    that never wraps has its full width and the run column at least 32 characters (or its full width)."""
    if wide and "narrower" in columns:  # one column per parameter, each ratio in its own unit
        i = columns.index("narrower")
        columns = (*columns[:i], *param_columns(recs), *columns[i + 1:])
    cols = [c for c in columns if c not in ("tags", "notes", "error", "sweep") or any(cell(r, c) not in ("", "-")
                                                                               for r in recs)]
    const = {}
    if len(recs) > 1:
        for c in ("plant", "scenario", "sweep"):
            vals = {cell(r, c) for r in recs}
            if c in cols and len(vals) == 1:
                const[c] = vals.pop()
                cols.remove(c)
    dropped: list[str] = []
    if wide:
        return cols, const, dropped

    def need(c):
        w = max([len(c), *(len(cell(r, c)) for r in recs)])
        return min(w, 32 if c == "run" else 12 if c in FOLD else w) + 2  # a column and its gap
    for c in DROP_FIRST:
        if sum(need(x) for x in cols) <= width:
            break
        if c in cols:
            cols.remove(c)
            dropped.append(c)
    return cols, const, dropped
