"""`rlc archive` and `rlc rm`: runs moved into ROOT/.archive/ or deleted, each an idle run directory inside --root
(docs/outputs.md, "rm and archive change only idle runs")."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..core import layout
from .common import _fail, _run_meta


def archive(runs: Annotated[list[Path], typer.Argument(help="run directories")],
            root: Annotated[Path, typer.Option(help="the runs directory the runs lie in; they move to "
                                               "ROOT/.archive/ (same relative path), which rlc ls skips")]
            = Path("runs")) -> None:
    """Move runs out of the way, into ROOT/.archive/ (rlc ls skips folders whose name starts with a dot; rlc ls
    ROOT/.archive lists them). A live run (its writer holds the lock) is refused."""
    from contextlib import ExitStack

    from ..analysis.runs import plain
    base = root.resolve()
    moves = []
    for r in _runs_to_change(runs, "archive"):
        src = r.resolve()
        try:
            rel = src.relative_to(base)
        except ValueError:
            _fail(f"{plain(r)} is not under --root {plain(root)} (name the runs directory it lies in)")
        if not rel.parts:
            _fail(f"{plain(r)} is --root itself (name the runs in it)")
        if rel.parts[:1] == (".archive",):
            _fail(f"{plain(r)} is archived already")
        dest = base / ".archive" / rel
        if dest.exists() or dest.is_symlink():
            _fail(f"{plain(dest)} exists already")
        moves.append((src, dest))
    import shutil
    with ExitStack() as stack:
        for (src, dest), lock in zip(moves, _idle_locks([m[0] for m in moves], stack)):
            try:
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.move(str(src), str(dest))
            except OSError as e:
                typer.echo(f"rlc: cannot archive {plain(src)} into {plain(dest.parent)}: {e.strerror or e}",
                           err=True)
                raise typer.Exit(code=1) from None
            lock.moved(dest)
            typer.echo(f"archived {plain(src)} -> {plain(dest)}")


def rm(runs: Annotated[list[Path], typer.Argument(help="run directories")],
       yes: Annotated[bool, typer.Option("--yes", help="really delete (without it rm only lists what it would "
                                         "delete and exits 2)")] = False,
       root: Annotated[Path, typer.Option(help="the runs directory the runs lie in (as for rlc archive); a run "
                                          "outside it is refused")] = Path("runs")) -> None:
    """Delete runs: the files rlc wrote in each run directory, then the directory (each must hold a meta.json and
    lie inside --root: a directory that is not a run is refused, and so is a live run). Files rlc did not write are
    kept and named."""
    from contextlib import ExitStack

    from ..analysis.runs import plain
    targets = _runs_to_change(runs, "delete", root)
    for r in targets:
        if any(p != r / layout.META for p in r.glob(f"*/**/{layout.META}")):
            _fail(f"{plain(r)} holds other runs below it; remove those one by one")
    if not yes:
        _fail("rm deletes " + ", ".join(plain(r) for r in targets) + " for good; pass --yes to do it (or rlc "
              "archive to move them away)")
    with ExitStack() as stack:
        locks = _idle_locks(targets, stack)
        for r, lock in zip(targets, locks):
            _remove_run(r, lock)


def _runs_to_change(runs: list[Path], verb: str, root: Path | None = None) -> list[Path]:
    """The distinct run directories `rlc rm` or `rlc archive` names, each a real directory (no link) holding a
    meta.json and none of ".", the current directory, its parents, the home or root directory, and, given `root`,
    each strictly inside it (docs/outputs.md, "rm and archive change only idle runs"); exit 2 naming the first that
    is not."""
    from ..analysis.runs import plain
    from ..runner.rundir import unsafe_reason
    cwd, distinct = Path.cwd().resolve(), {}
    for r in runs:
        p = r.resolve()
        if p == cwd or p in cwd.parents:
            _fail(f"refusing to {verb} {plain(r)}: it is the current directory or one of its parents")
        if unsafe_reason(str(p)):
            _fail(f"refusing to {verb} {plain(r)}: it is {unsafe_reason(str(p))}")
        if root is not None and p == root.resolve():
            _fail(f"refusing to {verb} {plain(r)}: it is --root itself (name the runs in it)")
        if root is not None and root.resolve() not in p.parents:
            _fail(f"refusing to {verb} {plain(r)}: it is not inside --root {plain(root)} (pass --root DIR, the runs "
                  "directory it lies in)")
        if r.is_symlink() or not r.is_dir():
            _fail(f"{plain(r)} is not a run directory")
        _run_meta(r)
        distinct.setdefault(p, r)
    return list(distinct.values())


def _idle_locks(runs: list[Path], stack) -> list:
    """Each run's lock, taken without waiting and released by `stack`: exit 2 if a writer holds one (a live run)."""
    from ..runner.rundir import RunDir, RunDirError, idle_lock
    locks = []
    for r in runs:
        try:
            locks.append(idle_lock(RunDir(r)))
        except RunDirError as e:
            _fail(str(e))
        stack.callback(locks[-1].release)
    return locks


def _remove_run(r: Path, lock) -> None:
    """Delete the files rlc wrote in run directory `r` (core/layout.py, .hydra/, rlc.log), then its lock file (held
    until the caller releases it) and the directory once empty; anything else is kept and named on stderr."""
    import errno
    import os

    from ..analysis.runs import plain
    from ..runner.rundir import RunDir, remove_own
    left = []
    try:
        left = remove_own(RunDir(r), [n for n in os.listdir(r) if n != layout.LOCK])
        lock.path.unlink(missing_ok=True)
        r.rmdir()
    except OSError as e:
        if e.errno not in (errno.ENOTEMPTY, errno.EEXIST):
            typer.echo(f"rlc: cannot delete {plain(r)}: {e.strerror or e}", err=True)
            raise typer.Exit(code=1) from None
        typer.echo(f"rlc: warning: deleted the run in {plain(r)} but kept the directory: it holds what rlc did not "
                   f"write ({', '.join(left or sorted(os.listdir(r)))})", err=True)
        return
    typer.echo(f"deleted {plain(r)}")
