"""`rlc reproduce`: a named reproduction run, paper vs measured with tolerances."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import _check_output_dir, _fail


def reproduce(name: Annotated[str, typer.Argument(help="a registered reproduction (rlc reproduce --list)")] = "",
              seeds: Annotated[Optional[int], typer.Option(help="seeds per configuration (default: the paper's)")]
              = None,
              jobs: Annotated[int, typer.Option("-j", "--jobs", help="parallel worker processes")] = 1,
              out: Annotated[Path, typer.Option(
                  "--runs-dir", "--out", help="the FOLDER the run directories go into (a new <name>/<time>/ "
                  "below it; --out is the older name of this option, unlike plot/compare -o, which name a file)")]
              = Path("runs/reproduce"),
              fmt: Annotated[str, typer.Option("--format", help="terminal | markdown | csv | latex")] = "terminal",
              caption: Annotated[Optional[str], typer.Option(help="LaTeX caption (default: the reproduction)")]
              = None,
              label: Annotated[Optional[str], typer.Option(help="LaTeX label (default: tab:NAME)")] = None,
              list_: Annotated[bool, typer.Option("--list", help="list the reproductions")] = False) -> None:
    """Run a named reproduction and print paper vs measured with tolerances; exit 0 only if every required row
    passes (rows marked "reported" are shown, not judged)."""
    from ..tasks.reproduce import REGISTRY, all_required_pass, render
    from ..tasks.reproduce import reproduce as run_reproduction
    if list_ or not name:
        for rep in REGISTRY.values():
            typer.echo(f"{rep.name}\t{rep.description}")
        raise typer.Exit(0 if list_ else 2)
    if name not in REGISTRY:
        _fail(f"unknown reproduction {name!r}; known: {', '.join(sorted(REGISTRY))}")
    if fmt not in ("terminal", "markdown", "csv", "latex"):
        _fail(f"--format: expected terminal, markdown, csv or latex (got {fmt!r})")
    if seeds is not None and seeds < 1:
        _fail("--seeds: must be >= 1")
    _check_output_dir("--runs-dir", out)
    from ..runner.rundir import RunDirError
    try:
        rows, root = run_reproduction(name, out, seeds, max(1, jobs))
    except (OSError, RunDirError) as e:  # a full or read-only disk while the runs are written
        from ..analysis.runs import plain
        what = f"{e.strerror} ({e.filename})" if isinstance(e, OSError) and e.strerror else str(e)
        typer.echo(f"rlc: cannot write --runs-dir {plain(out)}: {plain(what)}", err=True)
        raise typer.Exit(code=1) from None
    ok = all_required_pass(rows)
    typer.echo(render(rows, fmt, title=f"rlc reproduce {name}", caption=caption, label=label,
                      notes=REGISTRY[name].notes if fmt == "latex" else ()))
    if fmt == "terminal":
        for note in REGISTRY[name].notes:
            typer.echo(f"note: {note}")
        typer.echo(f"runs: {root}")
        typer.echo("all required rows pass" if ok else "some required rows FAIL")
    raise typer.Exit(0 if ok else 1)
