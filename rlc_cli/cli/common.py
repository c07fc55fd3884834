"""What the commands of `rlc` share: the one way a command refuses (`_fail`: `rlc: <message>` on stderr, exit 2),
the checks of their options (an output file or folder, tags, `--where` conditions, an override's values) and the
reading of the run a command names (a damaged file named in a warning; a damaged meta.json exits 1,
docs/outputs.md "Damaged run directories")."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..core import layout


def _fail(msg: str):
    typer.echo(f"rlc: {msg}", err=True)
    raise typer.Exit(code=2)


def _override_values(overrides: list[str], key: str) -> list[str] | None:
    """The values (a sweep: each of them) the last override of `key` gives, or None without one."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    found = None
    for o in OverridesParser.create().parse_overrides([o for o in overrides if o.split("=", 1)[0].lstrip("+~")
                                                       == key]):
        found = list(o.sweep_string_iterator()) if o.is_sweep_override() else [str(o.value() or "")]
    return found


def _check_output_file(opt: str, out: Path, suffixes: tuple[str, ...] | None = None, mkdir: bool = False) -> None:
    """An output file option: a known suffix (when `suffixes` is given), not a directory, a parent directory that
    exists (or, with `mkdir`, can be created below an existing writable one)."""
    import os
    if suffixes is not None and out.suffix.lower() not in suffixes:
        _fail(f"{opt}: {out}: unknown file type {out.suffix or '(no suffix)'!r}; use one of {', '.join(suffixes)}")
    if out.is_dir():
        _fail(f"{opt}: {out} is a directory; give a file name")
    parent = out.parent
    if not mkdir and not parent.is_dir():
        _fail(f"{opt}: cannot write {out}: the directory {parent} does not exist")
    anc = parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir() or not os.access(anc, os.W_OK | os.X_OK):
        _fail(f"{opt}: cannot write {out}: {anc} is {'not a directory' if not anc.is_dir() else 'not writable'}")


def _check_output_dir(opt: str, d: Path) -> None:
    """A folder option that rlc creates (with its parents) and writes into: an existing one must be a writable
    directory, a missing one must lie below one; else `rlc: cannot write OPT DIR: <why>`, exit 2, before anything
    runs."""
    import os

    from ..analysis.runs import plain
    anc = d
    while not os.path.lexists(anc) and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        _fail(f"cannot write {opt} {plain(d)}: {plain(anc)} is not a directory")
    if not os.access(anc, os.W_OK | os.X_OK):
        _fail(f"cannot write {opt} {plain(d)}: {plain(anc)} is not writable")


def _check_tags(tags: list[str]) -> None:
    """A tag is one printable word-ish string: not blank, no control character (newline, tab, escape: they break
    `rlc ls --plain`), no comma (`rlc ls` joins tags with commas)."""
    import unicodedata
    for t in tags:
        if not t.strip():
            _fail(f"tag {t!r}: a tag must not be empty or blank")
        bad = next((c for c in t if unicodedata.category(c) in ("Cc", "Cf", "Zl", "Zp")), None)
        if bad is not None:
            _fail(f"tag {t!r}: a tag must not contain control characters (found {bad!r})")
        if "," in t:
            _fail(f"tag {t!r}: a tag must not contain a comma (rlc ls joins tags with commas)")


def _where_conditions(conds: Optional[list[str]], opt: str = "--where") -> list[str]:
    """The `key=value` conditions of a selecting option; anything else exits 2 naming the option."""
    for cond in conds or []:
        if "=" not in cond or not cond.partition("=")[0].strip():
            _fail(f"{opt}: expected key=value, e.g. controller=lambda_tube (got {cond!r})")
    return list(conds or [])


def _open_run(path: Path):
    """The one run a command names (analysis.runs.load_run, every file checked): exit 2 if it is no run directory,
    exit 1 with the named damage if its meta.json is damaged (nothing about the run can be trusted)."""
    from ..analysis.runs import load_run
    try:
        run = load_run(path)
    except FileNotFoundError as e:
        typer.echo(f"rlc: {e}", err=True)
        raise typer.Exit(code=2) from None
    run.check()
    if run.meta_damaged:
        _warn_damage([run], skip=layout.META)
        typer.echo(f"rlc: {next(d for d in run.damage if d.name == 'meta.json')}", err=True)
        raise typer.Exit(code=1)
    return run


def _warn_damage(runs, skip: str | None = None) -> None:
    """`rlc: warning: <run>: <file> is damaged: <reason>` on stderr, once per damaged file."""
    seen = set()
    for r in runs:
        for d in r.damage:
            if d.name != skip and str(d) not in seen:
                seen.add(str(d))
                typer.echo(f"rlc: warning: {d}", err=True)


def _run_meta(run_dir: Path) -> dict:
    """A run directory's meta.json for a command that changes or moves the run: exit 2 if `run_dir` is no run
    directory, 1 if its meta.json is damaged."""
    from ..analysis.runs import Damaged, plain, read_json
    if not (run_dir / layout.META).is_file():
        _fail(f"{plain(run_dir)} is not a run directory (no meta.json)")
    try:
        return read_json(run_dir, layout.META)
    except Damaged as d:
        typer.echo(f"rlc: {d}", err=True)
        raise typer.Exit(code=1) from None
