"""`rlc plot`: a paper-style figure from the run files (docs/figures.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ..core import layout
from .common import _check_output_file, _fail, _warn_damage, _where_conditions


def plot(targets: Annotated[list[Path], typer.Argument(
             help="runs or sweep directories (several: their runs drawn together, as rlc compare reads them)",
             show_default=False)],
         kind: Annotated[str, typer.Option(help="trajectory | parameters | tube | cost | solve_time")] = "trajectory",
         out: Annotated[Path, typer.Option("-o", "--out", help="the figure file: .pdf, .svg or .png (the format "
                                           "follows the suffix)")] = Path("fig.png"),
         states: Annotated[Optional[str], typer.Option(help="comma-separated names to draw: states or inputs "
                                                       "(trajectory), one state or a pair (tube), parameters")] = None,
         iteration: Annotated[Optional[int], typer.Option(help="draw this iteration only (negative: from the end)")]
         = None,
         where: Annotated[Optional[list[str]], typer.Option(
             metavar="KEY=VALUE", help="only runs that match (repeatable), as in rlc ls --where, e.g. sweep=ID")]
         = None,
         allow_duplicates: Annotated[bool, typer.Option(
             "--allow-duplicates", help="pool runs of the same configuration and seed (several sweeps in one "
             "folder) instead of refusing them")] = False) -> None:
    """A paper-style figure from the run files (matplotlib; kinds, style and options in docs/figures.md). Runs are
    grouped by the resolved-config keys that differ (as rlc compare groups them); a configuration flown twice with
    the same seed is refused (exit 2) unless --allow-duplicates."""
    from matplotlib.backend_bases import FigureCanvasBase

    from ..analysis.figures import KINDS, save
    from ..analysis.runs import find_runs
    _check_output_file("--out", out, tuple(sorted(f".{s}" for s in FigureCanvasBase.get_supported_filetypes())),
                       mkdir=True)  # figures.save creates missing directories
    if kind not in KINDS:
        typer.echo(f"rlc: --kind must be one of {', '.join(KINDS)} (got {kind!r})", err=True)
        raise typer.Exit(code=2)
    from ..analysis.runs import Damaged, matches, plain
    conds = _where_conditions(where)
    for target in targets:
        if not target.exists():
            _fail(f"{target}: no such run or directory")
    seen: set = set()
    found = [r for t in targets for r in find_runs(t) if (r.path / layout.STEPS).is_dir() and matches(r, conds)
             and not (r.path.resolve() in seen or seen.add(r.path.resolve()))]  # a run under two targets: once
    runs = []
    for r in found:  # every file a figure reads, read (and checked) once here; a damaged run is named and left out
        r.check()
        try:
            if not r.damage:
                r.steps()
                if kind == "cost":
                    r.iterations()
        except Damaged:
            pass
        if not r.damage:
            runs.append(r)
    _warn_damage(found)
    if not runs:
        what = "usable run" if found else "run"
        typer.echo(f"rlc: no {what} with parquet files under {', '.join(plain(t) for t in targets)}", err=True)
        raise typer.Exit(code=1 if found else 2)
    from ..analysis.figures import duplicate_seeds, load, render
    try:
        names = [n.strip() for n in states.split(",") if n.strip()] if states else None
        data = load(runs)
        dups = duplicate_seeds(data)
        if dups and not allow_duplicates:
            typer.echo("rlc: runs of the same configuration and seed would be pooled (several sweeps in one "
                       "folder?):\n  " + "\n  ".join(plain(d) for d in dups) + "\nselect one sweep with --where "
                       "sweep=ID (rlc ls shows the sweep column), or pass --allow-duplicates to pool them", err=True)
            raise typer.Exit(code=2)
        fig = render(kind, data, states=names, iteration=iteration)
    except (ValueError, FileNotFoundError, KeyError) as e:  # e.g. runs without parameters for --kind parameters
        typer.echo(f"rlc: cannot plot {kind}: {plain(e)}", err=True)
        raise typer.Exit(code=2 if str(e).startswith(("--states", "--iteration")) else 1) from None
    path = save(fig, out)
    typer.echo(f"wrote {path} ({len(runs)} run{'' if len(runs) == 1 else 's'})")
