"""`rlc compare` (the comparison table of sweeps, docs/metrics.md) and `rlc report` (that table, the figures and
every run on one HTML page), with the options they share."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import _check_output_file, _fail, _where_conditions


def compare(roots: Annotated[list[Path], typer.Argument(
                help="sweeps (runs/multirun/<date>/<time>) or any runs directories; the oracle runs are found in "
                "any of them", show_default=False)],
            fmt: Annotated[Optional[str], typer.Option(
                "--format", help="terminal | markdown | latex | csv (default: terminal; with -o FILE.tex, .md or "
                ".csv the file gets that format)", show_default=False)] = None,
            out: Annotated[Optional[Path], typer.Option("-o", "--out", help="also write the table to this file")]
            = None,
            where: Annotated[Optional[list[str]], typer.Option(
                metavar="KEY=VALUE", help="only runs that match (repeatable), as in rlc ls --where, e.g. "
                "sweep=ID")] = None,
            group_by: Annotated[str, typer.Option(
                help="comma-separated keys, one row per value (within each plant and scenario), e.g. "
                "controller,controller.horizon")] = "controller",
            sort: Annotated[Optional[str], typer.Option(
                help="sort the rows by this column (a csv column name, e.g. cost, cost_ratio, solve_ms_median)")]
            = None,
            desc: Annotated[bool, typer.Option("--desc", help="sort in descending order")] = False,
            allow_duplicates: Annotated[bool, typer.Option(
                "--allow-duplicates", help="pool runs of one group that share a seed (several sweeps in one "
                "folder) and count them in a dup column, instead of refusing")] = False,
            oracle: Annotated[Optional[list[Path]], typer.Option(
                "--oracle", metavar="DIR", help="also look for the oracle runs (controller=nominal_mpc "
                "controller.oracle=true) of the same problem and seeds here (repeatable)")] = None,
            baseline: Annotated[Optional[list[str]], typer.Option(
                metavar="KEY=VALUE", help="add the paired per-seed difference in cost and tube size to the group "
                "whose runs match this (repeatable conditions), with a 95 % bootstrap interval, e.g. "
                "controller=lambda_tube")] = None,
            columns: Annotated[Optional[str], typer.Option(
                help="comma-separated columns to show (csv names or method, n, tube, step_ms, ratio, viol; "
                "'paper': the one-column set; 'all')")] = None,
            transpose: Annotated[bool, typer.Option("--transpose", help="one column per group, one row per "
                                                    "metric")] = False,
            caption: Annotated[Optional[str], typer.Option(help="LaTeX caption (default: what the columns are)")]
            = None,
            label: Annotated[str, typer.Option(help="LaTeX label")] = "tab:compare") -> None:
    """The comparison table of sweeps, computed from the parquet files: per plant, scenario and --group-by keys
    the cost, cost ratio to the perfect-knowledge nominal MPC of the same problem and seeds, violations, infeasible
    solves, step ms, QP size, mean tube size and, per parameter in its unit, how much narrower Theta_k ended and
    whether theta* stayed in it (definitions in docs/metrics.md). Two runs of one group with the same seed are
    refused (exit 2) unless --allow-duplicates. A "-" cell is explained in a footnote."""
    from ..analysis.compare import Duplicates, compare as build, render, resolve_columns
    keys, cols, fmt, file_fmt = _compare_options(roots, fmt, out, where, group_by, oracle, baseline, columns)
    from ..analysis.runs import plain
    damaged: list = []
    try:
        table, notes = build(roots, damaged, where=list(where or []), group_by=keys,
                             allow_duplicates=allow_duplicates, sort=sort, descending=desc, oracle=oracle or (),
                             baseline=list(baseline or []))
        if cols is not None:
            resolve_columns(table, cols)
    except (FileNotFoundError, Duplicates, ValueError) as e:
        for d in damaged:
            typer.echo(f"rlc: warning: {d}", err=True)
        _fail(plain(e))

    def show(f: str) -> str:
        return render(table, f, caption=caption, label=label, columns=cols, transpose=transpose)
    text = show(fmt)
    typer.echo(text)
    for d in damaged:
        typer.echo(f"rlc: warning: {d}", err=True)
    for n in notes:
        typer.echo(f"note: {plain(n)}", err=True)
    if out is not None:
        try:
            out.write_text(text if file_fmt == fmt else show(file_fmt))
        except OSError as e:
            typer.echo(f"rlc: cannot write {out}: {e.strerror or e}", err=True)
            raise typer.Exit(code=1) from None
        typer.echo(f"wrote {plain(out)} ({file_fmt})", err=True)


def report(roots: Annotated[list[Path], typer.Argument(
               help="sweeps or runs directories (several: one page over all of them, as rlc compare reads them)",
               show_default=False)],
           out: Annotated[Path, typer.Option("-o", "--out", help="the page to write (.html)")] = Path("report.html"),
           where: Annotated[Optional[list[str]], typer.Option(
               metavar="KEY=VALUE", help="only runs that match (repeatable), as in rlc ls --where")] = None,
           group_by: Annotated[str, typer.Option(help="the comparison table's groups, as in rlc compare")]
           = "controller",
           oracle: Annotated[Optional[list[Path]], typer.Option(
               "--oracle", metavar="DIR", help="also look for the oracle runs here (repeatable), as in rlc "
               "compare")] = None,
           baseline: Annotated[Optional[list[str]], typer.Option(
               metavar="KEY=VALUE", help="the paired statistics against this group, as in rlc compare")] = None,
           allow_duplicates: Annotated[bool, typer.Option(
               "--allow-duplicates", help="pool runs of one configuration that share a seed, as in rlc compare")]
           = False) -> None:
    """One self-contained HTML page for a sweep, to open offline or send: the comparison table of rlc compare, the
    figures of rlc plot as SVG, and every run with its status, seed, duration, what differs and how to view it."""
    from ..analysis import report as rep
    from ..analysis.runs import plain
    keys, _, _, _ = _compare_options(roots, None, None, where, group_by, oracle, baseline, None)
    _check_output_file("--out", out, (".html", ".htm"), mkdir=True)
    import shlex
    command = "rlc report " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if sys.argv[1:2] == ["report"] else ""
    try:
        page = rep.render(rep.collect(roots, where=list(where or []), group_by=keys, oracle=oracle or (),
                                      baseline=list(baseline or []), allow_duplicates=allow_duplicates,
                                      command=command))
    except FileNotFoundError as e:
        _fail(plain(e))
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(page, encoding="utf-8")
    except OSError as e:
        typer.echo(f"rlc: cannot write {plain(out)}: {e.strerror or e}", err=True)
        raise typer.Exit(code=1) from None
    typer.echo(f"wrote {plain(out)} ({len(page) // 1024} KiB)")


def _compare_options(roots, fmt, out, where, group_by, oracle, baseline, columns):
    """`rlc compare`'s options checked (exit 2 naming the option): (group keys, columns or None, format, the
    format of the -o file)."""
    if fmt is not None and fmt not in ("terminal", "markdown", "latex", "csv"):
        _fail(f"--format: expected terminal, markdown, latex or csv (got {fmt!r})")
    _where_conditions(where)
    _where_conditions(baseline, "--baseline")
    keys = tuple(k.strip() for k in group_by.split(",") if k.strip())
    if not keys:
        _fail(f"--group-by: expected comma-separated keys, e.g. scenario,controller (got {group_by!r})")
    for root in [*roots, *(oracle or [])]:
        if not root.is_dir():
            _fail(f"{root}: no such directory")
    if out is not None:
        _check_output_file("--out", out)
    cols = [c.strip() for c in columns.split(",") if c.strip()] if columns is not None else None
    if cols is not None and not cols:
        _fail(f"--columns: expected comma-separated column names, e.g. method,n,cost (got {columns!r})")
    file_fmt = fmt or {".tex": "latex", ".md": "markdown", ".csv": "csv"}.get(out.suffix.lower() if out else "",
                                                                             "terminal")
    return keys, cols, fmt or "terminal", file_fmt
