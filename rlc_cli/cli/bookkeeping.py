"""The commands that read and annotate runs: `rlc show`, `rlc ls`, `rlc diff`, `rlc tag`, `rlc note` (from the run
directories' files only)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from ..core import layout
from .common import _check_tags, _fail, _open_run, _run_meta, _warn_damage, _where_conditions


RUN_STATUSES = ("COMPLETED", "FAILED", "REFUSED", "RUNNING", "KILLED", "INTERRUPTED", "DAMAGED")  # what `rlc ls` shows


def show(run_dir: Annotated[Path, typer.Argument(help="a run directory (runs/<date>/<time>_...)")]) -> None:
    """Summarise one run: status, provenance, headline metrics, per-iteration table, files. A damaged file is named
    in a warning and the rest is shown; a damaged meta.json exits 1 (docs/outputs.md, "Damaged run directories")."""
    from rich.console import Console
    from rich.table import Table

    from ..analysis.metrics import print_summary
    from ..analysis.runs import Damaged, markup
    run = _open_run(run_dir)
    con, meta = Console(), run.meta
    status = run.status if not run.damage else f"DAMAGED (meta.json says {meta.get('status')})"
    git = meta.get("git") if isinstance(meta.get("git"), dict) else {}
    ovr = meta.get("overrides") if isinstance(meta.get("overrides"), list) else []
    con.print(f"[bold]{markup(meta.get('run_id'))}[/bold]  status [bold]{markup(status)}[/bold]  " + markup(
        f"{meta.get('start')} -> {meta.get('end')}  iterations {meta.get('iterations_done')}/"
        f"{meta.get('iterations_planned')}"))
    con.print(markup(f"git {git.get('commit')}{' (dirty)' if git.get('dirty') else ''}  seed {meta.get('seed')}  "
                     f"host {meta.get('host')}  overrides {' '.join(str(o) for o in ovr) or '(none)'}"))
    if meta.get("error"):
        con.print(f"[red]error: {markup(meta['error'])}[/red]")
    for n in meta.get("notes") if isinstance(meta.get("notes"), list) else []:  # rlc note
        if isinstance(n, dict):
            con.print(f"note {markup(n.get('time'))}: {markup(n.get('text'))}")
    if run.summary is not None:
        try:
            print_summary(run_dir, run.summary)
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as e:  # valid JSON, foreign content
            run.damage.append(Damaged(run.path, layout.SUMMARY, f"unexpected content ({type(e).__name__}: {e})"))
    if (run.path / layout.ITERATIONS).is_file():
        try:
            rows = run.iterations().to_pylist()
        except Damaged:
            rows = None
        if rows is not None:
            t = Table(title="iterations")
            cols = ["iteration", "status", "cost", "violations", "infeasible", "consistency_losses", "tube_mean",
                    "solve_ms_median"]
            cols = [c for c in cols if c != "status" or any("status" in r for r in rows)]
            units = (run.summary or {}).get("units") or {}
            params = [k[len("theta_lo_"):] for k in (rows[0] if rows else {}) if k.startswith("theta_lo_")]
            for r in rows:  # the final width of Theta_k per parameter, each in its own unit
                r.update({f"width[{p}]": r[f"theta_hi_{p}"] - r[f"theta_lo_{p}"] for p in params})
            cols += [f"width[{p}]" for p in params]
            for c in cols:
                p = c[len("width["):-1] if c.startswith("width[") else None
                t.add_column(markup(c if p is None else f"{c} [{units.get(p, '-')}]"))
            for r in rows:
                t.add_row(*[markup(f"{r[c]:.5g}" if isinstance(r.get(c), float) else r.get(c)) for c in cols])
            con.print(t)
    files = []
    for p in sorted(run.path.rglob("*")):
        try:
            if p.is_file() and not any(part.startswith(".") for part in p.relative_to(run.path).parts):
                files.append(f"{p.relative_to(run.path)} ({p.stat().st_size / 1024:.1f} KiB)")
        except OSError:
            continue
    con.print(markup("files: " + ", ".join(files)))
    _warn_damage([run])


def ls(root: Annotated[Path, typer.Argument(help="a runs directory, a sweep or a run")] = Path("runs"),
       status: Annotated[Optional[str], typer.Option(help="COMPLETED, FAILED, RUNNING, KILLED, INTERRUPTED, "
                                                     "DAMAGED")] = None,
       where: Annotated[Optional[list[str]], typer.Option(metavar="KEY=VALUE", help="a value of meta, summary or "
                                                          "the resolved config (repeatable), e.g. "
                                                          "controller=lambda_tube")] = None,
       tag: Annotated[Optional[str], typer.Option(help="only runs with this tag")] = None,
       plain: Annotated[bool, typer.Option("--plain", help="tab-separated lines")] = False,
       sort: Annotated[Optional[str], typer.Option(help="sort by a column: run, status, plant, controller, "
                                                   "scenario, seed, start, duration, cost, viol, infeas, narrower, "
                                                   "tags (default: start)")] = None,
       desc: Annotated[bool, typer.Option("--desc", help="sort in descending order")] = False,
       as_json: Annotated[bool, typer.Option("--json", help="one JSON list of the runs' fields")] = False,
       wide: Annotated[bool, typer.Option("--wide", help="every column (overrides, metrics, notes, error), "
                                          "not the compact set")] = False) -> None:
    """Runs with their status, plant, controller, scenario, seed, start time, duration and cost (from the files
    only; --wide adds overrides, metrics, notes and the error). A run with a damaged file has status DAMAGED and the
    damage as its error. Folders whose name starts with a dot (e.g. .archive/) are skipped."""
    from ..analysis.runs import find_runs, matches
    if status is not None and status.upper() not in RUN_STATUSES:
        _fail(f"--status: expected one of {', '.join(RUN_STATUSES)} (got {status!r})")
    _where_conditions(where)
    if tag is not None:
        _check_tags([tag])
    if not root.exists():
        typer.echo(f"rlc: {root} does not exist", err=True)
        raise typer.Exit(code=2)
    found = find_runs(root)
    for r in found:
        r.check()
    runs = [r for r in found if (status is None or r.status.upper() == status.upper())
            and (tag is None or tag in r.tags) and matches(r, list(where or []))]
    from ..analysis.listing import COLUMNS, PLAIN, cell, param_column, record, sort_key
    if sort is not None and sort not in COLUMNS and param_column(sort) is None:
        _fail(f"--sort: expected one of {', '.join(COLUMNS)} or narrow[PARAMETER] (got {sort!r})")
    recs = [record(r, root) for r in runs]
    if sort is not None:
        recs.sort(key=lambda rec: sort_key(rec, sort))
        if desc:  # missing values stay last
            recs = [r for r in recs if sort_key(r, sort)[0] < 2][::-1] + [r for r in recs if sort_key(r, sort)[0] == 2]
    elif desc:
        recs.reverse()
    if as_json:
        typer.echo(json.dumps(recs, indent=1, default=str))  # ensure_ascii: no control character reaches a terminal
        return
    if plain:  # a header row, then one tab-separated line per run
        typer.echo("\t".join(PLAIN))
        for rec in recs:
            typer.echo("\t".join(cell(rec, c) for c in PLAIN))
        return
    _ls_table(recs, root, wide)


def _ls_table(recs: list[dict], root: Path, wide: bool) -> None:
    """`rlc ls`'s table: the compact columns that fit the terminal (or --wide: every one), run names shortened in
    the middle, the errors of the compact table below it."""
    from rich import box
    from rich.console import Console
    from rich.table import Table

    from ..analysis.listing import COMPACT, FOLD, WIDE, cell, fit, param_column, shorten
    from ..analysis.runs import markup
    con = Console()
    cols, const, dropped = fit(recs, WIDE if wide else COMPACT, con.width, wide)
    if wide:  # every column at its full width (up to 300 characters a line), as `ps ww` does
        con = Console(width=max(con.width, min(300, sum(2 + max([len(c), *(len(cell(r, c)) for r in recs)])
                                                        for c in cols))))
    title = f"{len(recs)} runs under {root}" + "".join(f", {k} {v}" for k, v in const.items())
    t = Table(title=markup(title), box=box.SIMPLE_HEAD, pad_edge=False, collapse_padding=True,
              caption=f"left out to fit: {', '.join(dropped)} (rlc ls --wide or --json)" if dropped else None)
    def text(rec, c):
        return shorten(cell(rec, c), run_w) if c == "run" else cell(rec, c)
    full_w = {c: max([len(c), *(len(cell(rec, c)) for rec in recs)]) for c in cols}
    others = sum(2 + (min(full_w[c], 12) if c in FOLD else full_w[c]) for c in cols if c != "run")
    run_w = full_w.get("run", 3) if wide else max(min(full_w.get("run", 3), con.width - others - 2), 32)
    for c in cols:
        full = full_w[c]
        if c == "run":  # one line per run: a long name loses its middle (rlc ls --json has every path)
            t.add_column(markup(c), no_wrap=True, overflow="ellipsis", min_width=min(full, run_w), max_width=run_w)
        elif c in FOLD:  # an error is cut with an ellipsis (rlc show RUN has all of it)
            t.add_column(markup(c), overflow="ellipsis" if c == "error" else "fold", no_wrap=c == "error",
                         min_width=min(full, 12))
        else:  # never wrapped, never cut: a status is one word on one line
            t.add_column(markup(c), no_wrap=True, min_width=full, justify="right" if c in (
                "seed", "duration", "cost", "viol", "infeas", "narrower") or param_column(c) else "left")
    for rec in recs:
        t.add_row(*(markup(text(rec, c)) for c in cols))
    con.print(t)
    if "error" not in cols:  # the compact table has no error column: the errors below it
        for rec in recs:
            if rec["error"]:
                con.print(f"[red]{markup(rec['status'])}[/red] {markup(rec['run'])}: {markup(cell(rec, 'error'))}")


def diff(run_a: Annotated[Path, typer.Argument(help="run directory A")],
         run_b: Annotated[Path, typer.Argument(help="run directory B")]) -> None:
    """The resolved-config keys that differ between two runs, and the headline-metric deltas (B - A). A damaged
    file is named in a warning (its part is left out); a damaged meta.json exits 1."""
    from rich.console import Console
    from rich.table import Table

    from ..analysis.runs import config_diff, markup, metric_deltas
    a, b = _open_run(run_a), _open_run(run_b)
    con = Console()
    t = Table(title="config: changed keys")
    for c in ("key", "A", "B"):
        t.add_column(c, overflow="fold")
    changes = config_diff(a, b)
    for k, va, vb in changes:
        t.add_row(markup(k), markup(va), markup(vb))
    con.print(t if changes else "config: identical")
    m = Table(title="metrics (B - A)")
    for c in ("metric", "A", "B", "delta"):
        m.add_column(c)
    for k, va, vb, d in metric_deltas(a, b):
        m.add_row(markup(k), markup(_short(va)), markup(_short(vb)), _short(d) if d is not None else "-")
    con.print(m)
    _warn_damage([a, b])


def _short(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "-" if v is None else str(v)


def tag(run_dir: Annotated[Path, typer.Argument(help="run directory")],
        tags: Annotated[list[str], typer.Argument(help="one or more tags")],
        remove: Annotated[bool, typer.Option("--remove", help="remove the tags instead")] = False) -> None:
    """Add (or remove) tags in a run's meta.json (written atomically)."""
    if not remove:
        _check_tags(tags)
    from ..analysis.runs import Damaged, read_json
    meta_p = run_dir / layout.META
    if not meta_p.is_file():
        typer.echo(f"rlc: {run_dir} is not a run directory (no meta.json)", err=True)
        raise typer.Exit(code=2)
    try:
        meta = read_json(run_dir, layout.META)
    except Damaged as d:
        typer.echo(f"rlc: {d}", err=True)
        raise typer.Exit(code=1) from None
    cur = {str(t) for t in (meta["tags"] if isinstance(meta.get("tags"), list) else [])}
    meta["tags"] = sorted(cur - set(tags)) if remove else sorted(cur | set(tags))
    _rewrite_meta(run_dir, meta)
    typer.echo(f"{run_dir}: tags {', '.join(meta['tags']) or '(none)'}")


def _rewrite_meta(run_dir: Path, meta: dict) -> None:
    """meta.json of a run that `rlc tag` or `rlc note` changed, written atomically. A run directory that cannot be
    written (read-only, full) is `rlc: cannot write RUN/meta.json: <reason>`, exit 1, and meta.json stays as it was
    (docs/outputs.md, "Output that cannot be written")."""
    from ..analysis.runs import plain
    from ..runner import write_json
    try:
        write_json(run_dir / layout.META, meta)
    except OSError as e:
        typer.echo(f"rlc: cannot write {plain(run_dir / layout.META)}: {e.strerror or e}", err=True)
        raise typer.Exit(code=1) from None


def note(run_dir: Annotated[Path, typer.Argument(help="run directory")],
         text: Annotated[str, typer.Argument(help="the note (one line)")]) -> None:
    """Append a timestamped note to a run (meta.json `notes`, written atomically; shown by rlc show and by
    rlc ls --wide)."""
    import unicodedata
    from datetime import datetime, timezone

    from ..analysis.runs import plain
    if not text.strip():
        _fail("note: the text must not be empty or blank")
    bad = next((c for c in text if unicodedata.category(c) in ("Cc", "Cf", "Zl", "Zp")), None)
    if bad is not None:
        _fail(f"note: the text must be one line without control characters (found {bad!r})")
    meta = _run_meta(run_dir)
    notes = meta["notes"] if isinstance(meta.get("notes"), list) else []
    notes.append({"time": datetime.now(timezone.utc).isoformat(timespec="seconds"), "text": text})
    meta["notes"] = notes
    _rewrite_meta(run_dir, meta)
    typer.echo(f"{plain(run_dir)}: {len(notes)} note(s)")
