"""`rlc resume`: an interrupted run finished in place, a received run directory refused where it names what this
installation does not (docs/outputs.md, "Resuming a run directory you received")."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..core import layout
from .common import _fail, _open_run, _warn_damage
from .run import _interrupt_code, _say_interrupted


def resume(run_dir: Annotated[Path, typer.Argument(help="an interrupted run directory")],
           trust_config: Annotated[bool, typer.Option(
               "--trust-config", help="run the stored .hydra/config.yaml even where the run names a `_target_`, "
               "an import path (plant.F, plant.G), a hydra.searchpath or a runner.cache_dir outside the run that "
               "this installation's own configs do not name (resume imports and calls what it names and writes to "
               "its cache_dir: use it only for a run directory you trust)")] = False) -> None:
    """Finish an interrupted run in place: finished iterations are replayed (not rewritten), the rest are run.

    A run directory from elsewhere is refused when its files (config.yaml, overrides.yaml, hydra.yaml) name a
    `_target_`, an import path, a hydra.searchpath or a runner.cache_dir outside the run that this installation's
    conf/, plugin directories and registry do not name, unless --trust-config (docs/outputs.md, "Resuming a run
    directory you received")."""
    from ..analysis.metrics import print_summary
    from ..config import ConfigError, validate
    from ..runner import run_experiment
    from ..runner.loop import RunFailed
    run = _open_run(run_dir)
    if run.damage:
        _warn_damage([run])
        typer.echo(f"rlc: cannot resume {run_dir}: {run.damage[0].short} (resume replays every file of the run; "
                   "a damaged step file can be moved away to run its iteration again)", err=True)
        raise typer.Exit(code=1)
    if run.status == "COMPLETED":
        typer.echo(f"{run_dir} is already COMPLETED; nothing to resume")
        return
    if run.status == "RUNNING":
        typer.echo(f"rlc: {run_dir} is still RUNNING (pid {run.meta.get('pid')} on {run.meta.get('host')})", err=True)
        raise typer.Exit(code=2)
    if not (run.path / layout.HYDRA / "config.yaml").is_file():
        typer.echo(f"rlc: {run_dir} has no .hydra/config.yaml to resume from", err=True)
        raise typer.Exit(code=2)
    data = dict(run.config())
    data.pop("out_dir", None)
    if not trust_config:
        untrusted = _untrusted_config(run.path, data, run.overrides)
        if untrusted:
            _fail(f"resume: {run_dir} names what this installation does not (its conf/, plugin directories and "
                  "registry):\n  " + "\n  ".join(untrusted) +
                  "\nresume would import and call every _target_ and import path the run names and write to its "
                  "runner.cache_dir; check the run's .hydra/ files and pass --trust-config to resume it as stored")
    try:
        rc = validate(data)
    except ConfigError as e:
        typer.echo(f"rlc: {e}", err=True)
        raise typer.Exit(code=2) from None
    from ..runner.rundir import RunDirError
    try:
        summary = run_experiment(rc, run_dir, resume=True)
    except RunDirError as e:  # locked by a live writer, or output that cannot be written
        typer.echo(f"rlc: {e}", err=True)
        raise typer.Exit(code=e.code) from None
    except RunFailed as e:  # a step failed again (non-finite state, controller error): named, no traceback
        print_summary(run_dir, e.summary)
        typer.echo(f"rlc: run FAILED: {e}", err=True)
        raise typer.Exit(code=1) from None
    except KeyboardInterrupt as e:  # Ctrl-C or SIGTERM: meta.json says INTERRUPTED, as after `rlc run`
        _say_interrupted([str(run_dir)], None)
        raise typer.Exit(code=_interrupt_code(e)) from None
    except Exception as e:  # noqa: BLE001 - e.g. a trusted plugin that fails: meta.json keeps the traceback
        from ..analysis.runs import plain
        typer.echo(f"rlc: resume FAILED: {plain(f'{type(e).__name__}: {e}', False)[:500]} (the traceback is in "
                   f"{run_dir / 'meta.json'})", err=True)
        raise typer.Exit(code=1) from None
    print_summary(run_dir, summary)


def _untrusted_config(run_dir: Path, stored: dict, overrides: list[str]) -> list[str]:
    """What a received run names that this installation does not name itself (compose.installed_names: its conf/,
    plugin directories and registry alone; the run's own files are never the reference): a `_target_`, a string a
    field would import through `load_target` (`plant.F`, `plant.G`, a plugin's dotted path), a `hydra.searchpath`
    entry, a `runner.cache_dir` outside the run directory, wherever it is written (.hydra/config.yaml,
    overrides.yaml, hydra.yaml's overrides and searchpath). A readable line each (docs/outputs.md); nothing of the run
    is imported or composed to find them."""
    import os

    from hydra.core.override_parser.overrides_parser import OverridesParser

    from ..analysis.runs import Damaged, plain, read_yaml
    from ..compose import installed_names, installed_searchpath, leaves, looks_importable
    values, targets = installed_names()
    own_path = installed_searchpath()
    root = Path(run_dir).resolve()
    out: list[str] = []

    def shown(key: str) -> str:
        have = sorted(values.get(key, ()))
        return repr(have[0]) if len(have) == 1 else f"one of {have!r}" if have else repr("<absent>")

    def cache_ok(value) -> bool:
        if value is None or value in values.get("runner.cache_dir", ()):
            return True
        p = (Path.cwd() / os.path.expanduser(str(value))).resolve()
        return p == root or root in p.parents

    def judge(key: str, value, where: str) -> None:
        key = key.lstrip("+~")
        if key == "runner.cache_dir":
            bad = not cache_ok(value)
        elif key == "_target_" or key.endswith("._target_"):
            bad = value not in targets
        elif key.startswith("hydra.searchpath"):
            bad = str(value) not in own_path
        else:
            bad = looks_importable(value) and value not in values.get(key, ())
        if bad:
            out.append(f"{key} = {value!r} (this installation: {shown(key)}), in {where}")

    def judge_overrides(lines, where: str) -> None:
        parser = OverridesParser.create()
        for line in lines if isinstance(lines, list) else [lines]:
            try:
                o = parser.parse_override(str(line))
            except Exception as e:  # noqa: BLE001 - Hydra's grammar errors
                out.append(f"{line!r} in {where} is no override this installation can read "
                           f"({str(e).strip()[:200]})")
                continue
            key = o.get_key_element().split("@", 1)[0]
            vals = list(o.sweep_string_iterator()) if o.is_sweep_override() else [o.value()]
            for v in vals:
                for k, leaf in leaves(v, f"{key}."):
                    judge(k, leaf, where)

    for k, v in leaves(stored):
        judge(k, v, ".hydra/config.yaml")
    judge_overrides(list(overrides), ".hydra/overrides.yaml")
    try:
        hydra = (read_yaml(run_dir, f"{layout.HYDRA}/hydra.yaml", dict) or {}).get("hydra") or {}
    except Damaged as d:
        out.append(f".hydra/hydra.yaml cannot be read ({d.short})")
        hydra = {}
    if isinstance(hydra, dict):
        for entry in hydra.get("searchpath") or []:
            judge("hydra.searchpath", entry, ".hydra/hydra.yaml")
        ovr = hydra.get("overrides") if isinstance(hydra.get("overrides"), dict) else {}
        for part in ("task", "hydra"):
            if isinstance(ovr.get(part), list):
                judge_overrides(ovr[part], f".hydra/hydra.yaml (hydra.overrides.{part})")
    return [plain(o, keep_newlines=False) for o in dict.fromkeys(out)]
