"""`rlc report FOLDER... -o report.html`: one self-contained static page for a sweep (docs/outputs.md).

The page is built from the run directories only, and holds:
  - the comparison table of `rlc compare` over the same folders (`compare.compare`, the same cells as its markdown
    output: `compare._grid`), with its footnotes, its notes (skipped and refused jobs) and, with `baseline`, the
    paired statistics;
  - the figures of `rlc plot` (trajectory, parameters, tube, cost, solve_time) per plant, inlined as SVG; a kind
    that does not apply to the runs (no parameter set, no tube) is named with the reason instead;
  - every run found, COMPLETED or not: status, seed, controller, scenario, duration, the resolved-config keys that
    tell it apart from the others (`figures.data.variants`, what the figures' legends name), the reason of a
    refused, failed, interrupted or damaged run, and the command that opens it in the viewer.
It needs no server and no network: the CSS is in the page, the figures are inline SVG, there is no script. The
HTML comes from a Jinja2 template (templates/report.html.j2) with autoescaping, so a run's text (a note, an error,
a tag) is shown as text, never as markup.

`collect` reads the runs (the imperative part); `render` turns what it returns into the page (pure).
"""

from __future__ import annotations

import shlex
from datetime import datetime, timezone
from io import StringIO
from pathlib import Path

from . import compare as cmp
from .listing import duration
from .runs import Damaged, Run, find_runs, matches, plain

KINDS = ("trajectory", "parameters", "tube", "cost", "solve_time")
TEMPLATE = "report.html.j2"


def _runs(roots: list[Path], where: list[str]) -> list[Run]:
    """Every run below the folders, once each (a run under two of them counts once), selected by `where`."""
    seen: set = set()
    out = []
    for root in roots:
        for r in find_runs(root):
            key = r.path.resolve()
            if key in seen or (where and not matches(r, where)):
                continue
            seen.add(key)
            r.check()
            out.append(r)
    return out


def _reason(r: Run) -> str:
    """Why a run did not complete: the refusal, the error's last line, or the damaged file."""
    if r.status == "REFUSED":
        return (str(r.meta.get("refused") or "").strip().splitlines() or ["refused"])[0][:300]
    if r.status == "COMPLETED":
        return ""
    return r.error_line() or {"INTERRUPTED": "interrupted (rlc resume continues it)",
                              "KILLED": "the process is gone (rlc resume continues it)",
                              "RUNNING": "still running"}.get(r.status, "")


def _duration(r: Run) -> str:
    d = duration(r.meta)
    if d is None:
        return "-"
    return f"{d:.1f} s" if d < 120 else f"{d / 60:.1f} min"


def _name(path: Path, roots: list[Path]) -> str:
    """The run as the user named its folder: `<root>/<path below it>` (the first root that holds it)."""
    for root in roots:
        try:
            rel = path.resolve().relative_to(root.resolve())
        except ValueError:
            continue
        return str(root / rel) if str(rel) != "." else str(root)
    return str(path)


def _run_rows(runs: list[Run], roots: list[Path]) -> list[dict]:
    """One row per run: its identity, status, reason and the resolved-config keys that set it apart from the
    others (all of them; the scenario and seed have their own columns)."""
    from .figures.data import method_of, variants
    keys = [[k for k in ks if not k.startswith("scenario=")] for ks in variants(runs, limit=None)]
    rows = []
    for r, k in zip(runs, keys):
        rows.append({"name": plain(_name(r.path, roots), keep_newlines=False), "path": str(r.path), "status": r.status,
                     "seed": plain(r.meta.get("seed", "-"), keep_newlines=False),
                     "controller": plain(method_of(r.config(), r.meta), keep_newlines=False),
                     "plant": plain(r.meta.get("plant", "-"), keep_newlines=False),
                     "scenario": plain(r.meta.get("scenario", "-"), keep_newlines=False),
                     "duration": _duration(r), "differs": [plain(x, keep_newlines=False) for x in k],
                     "reason": plain(_reason(r), keep_newlines=False), "tags": r.tags,
                     "view": f"rlc view {shlex.quote(str(r.path))} --web"})
    return rows


def _table(roots: list[Path], where: list[str], options: dict) -> dict:
    """The comparison table as headings and cells (the cells of `rlc compare --format markdown`; a plant or
    scenario shared by every row is named above the table instead of a column), its footnotes, notes and damaged
    runs; or the reason there is none."""
    damaged: list = []
    try:
        table, notes = cmp.compare(roots, damaged, where=where, **options)
    except (FileNotFoundError, cmp.Duplicates, ValueError) as e:
        return {"error": plain(e), "damaged": [plain(d) for d in damaged]}
    const = [c for c in ("plant", "scenario") if len(table) and table[c].nunique() == 1]  # said above the table
    cols = [c for c in cmp.display_columns(table) if c not in const]
    heads, lines, _ = cmp._grid(table, cols, False)
    right = [cmp._align(c) == "r" for c in cols]
    return {"error": "", "heads": heads, "rows": lines, "right": right, "footnotes": cmp.footnotes(table, cols),
            "shared": [f"{c} {plain(table[c].iloc[0])}" for c in const],
            "notes": [plain(n) for n in notes], "damaged": [plain(d) for d in damaged],
            "csv": table.to_csv(index=False)}


def _svg(fig) -> str:
    """The figure as an inline <svg> element (the XML prolog and DOCTYPE dropped)."""
    import matplotlib.pyplot as plt

    from .figures import style
    buf = StringIO()
    with style.styled():
        fig.savefig(buf, format="svg", bbox_inches="tight")
    plt.close(fig)
    text = buf.getvalue()
    return text[text.index("<svg"):]


def _figures(runs: list[Run], allow_duplicates: bool) -> list[dict]:
    """Per plant, each figure kind over its COMPLETED runs as SVG, or the reason it is not drawn (the message
    `rlc plot` would print)."""
    from .figures import duplicate_seeds, load, render
    usable = []
    for r in runs:  # the runs that `rlc compare` counts: a failed run's partial steps are no result to pool
        if r.status != "COMPLETED" or r.damage:
            continue
        try:
            r.steps()
        except (Damaged, FileNotFoundError):
            continue
        if not r.damage:
            usable.append(r)
    out = []
    for plant in sorted({str(r.meta.get("plant")) for r in usable}):
        mine = [r for r in usable if str(r.meta.get("plant")) == plant]
        data = load(mine)
        dups = duplicate_seeds(data)
        figs = []
        for kind in KINDS:
            if dups and not allow_duplicates:
                figs.append({"kind": kind, "svg": None, "reason": "runs of the same configuration and seed would "
                             "be pooled: " + "; ".join(dups) + " (select one sweep with --where sweep=ID, or pass "
                             "--allow-duplicates)"})
                continue
            try:
                figs.append({"kind": kind, "svg": _svg(render(kind, data)), "reason": ""})
            except Exception as e:  # noqa: BLE001 - a figure that cannot be drawn is named on the page, which is kept
                figs.append({"kind": kind, "svg": None,
                             "reason": plain(f"{e}" if isinstance(e, (ValueError, KeyError, FileNotFoundError))
                                             else f"{type(e).__name__}: {e}", keep_newlines=False)})
        out.append({"plant": plain(plant), "runs": len(mine), "figures": figs})
    return out


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("rlc-cli")
    except PackageNotFoundError:  # a source tree on sys.path, not installed
        return "unknown"


def collect(roots: list[Path], where: list[str] | None = None, group_by: tuple[str, ...] = ("controller",),
            oracle=(), baseline: list[str] | None = None, allow_duplicates: bool = False,
            command: str = "") -> dict:
    """Everything the page shows, read from the run directories below `roots` (FileNotFoundError if none)."""
    roots = [Path(r) for r in roots]
    where = list(where or [])
    runs = _runs(roots, where)
    if not runs:
        raise FileNotFoundError(f"no runs under {', '.join(plain(r) for r in roots)}"
                                + (f" with {' '.join(where)}" if where else ""))
    statuses: dict[str, int] = {}
    for r in runs:
        statuses[r.status] = statuses.get(r.status, 0) + 1
    options = {"group_by": group_by, "allow_duplicates": allow_duplicates, "oracle": tuple(oracle),
               "baseline": list(baseline or [])}
    return {"title": "rlc report: " + ", ".join(plain(r) for r in roots), "roots": [plain(r) for r in roots],
            "command": command, "version": _version(),
            "created": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "statuses": sorted(statuses.items()), "table": _table(roots, where, options),
            "plants": _figures(runs, allow_duplicates), "runs": _run_rows(runs, roots),
            "baseline": " ".join(baseline or [])}


def render(context: dict) -> str:
    """The page (HTML5, self-contained) from `collect`'s dict."""
    import jinja2
    env = jinja2.Environment(loader=jinja2.PackageLoader("rlc_cli.analysis", "templates"),
                             autoescape=jinja2.select_autoescape(["html", "j2"]), undefined=jinja2.StrictUndefined,
                             trim_blocks=True, lstrip_blocks=True)
    return env.get_template(TEMPLATE).render(**context)
