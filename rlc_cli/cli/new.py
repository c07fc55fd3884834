"""`rlc new`: a controller or plant scaffolded in the user's package."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import _fail


def new(kind: Annotated[str, typer.Argument(help="controller or plant")],
        name: Annotated[str, typer.Argument(help="lower-case identifier, e.g. my_tube")],
        dir: Annotated[Path, typer.Option("--dir", help="the package directory to write into")] = Path("my_rlc"),
        force: Annotated[bool, typer.Option(help="overwrite existing files")] = False) -> None:
    """Scaffold a controller or plant in your package: the class, its yaml and a closed-loop test."""
    from ..analysis.runs import plain
    from ..scaffold import project_dir, scaffold
    try:
        written = scaffold(kind, name, dir, force=force)
    except (ValueError, FileExistsError) as e:
        typer.echo(f"rlc: {e}", err=True)
        raise typer.Exit(code=2) from None
    except OSError as e:  # nothing is left behind (scaffold removes what it had written)
        _fail(f"cannot write {plain(e.filename or dir)}: {e.strerror or e}")
    pkg = dir.resolve()
    for p in written:
        typer.echo(f"wrote {p}")
    installable = project_dir(pkg) is not None or (pkg.parent / "pyproject.toml").exists()
    if not installable:
        typer.echo(f"note: no pyproject.toml written: --dir {dir} is the current directory or above it, so its "
                   f"place ({pkg.parent}) is outside the directory you named; to pip-install the package, run "
                   "rlc new from the directory above it")
    group = "controller" if kind == "controller" else "plant"
    extra = " controller=nominal_mpc scenario=none" if kind == "plant" else ""
    install = (f"\nor install the package (pip install -e {pkg.parent}): its rlc_cli.plugins entry point adds the "
               "configs." if installable else "")
    typer.echo(f"\nuse it:\n  export RLC_CONFIG_PATH={pkg / 'conf'} PYTHONPATH={pkg.parent}\n"
               f"  rlc run {group}={pkg.name}/{name}{extra}{install}\ntest it: pytest {pkg / 'tests'}")
