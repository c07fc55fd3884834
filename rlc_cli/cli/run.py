"""`rlc run`: the command line read (`--config-path`, `--config-name`, `-m`, the flags that run no job), every job
validated (validate.py), the run directory claimed before Hydra writes anything (`claim_output`), then Hydra's own
entry point (`runner.hydra_entry`) on the rewritten `sys.argv`; after it a sweep's closing table, or after Ctrl-C
what was kept and how to go on."""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Optional

import typer

from ..compose import conf_dir, hydra_context
from .common import _fail, _override_values
from .validate import validate_overrides


# Hydra flags that do not run a job (nothing to validate); flags that take a value
_NO_RUN_FLAGS = {"--help", "-h", "--hydra-help", "--cfg", "-c", "--info", "-i", "--version", "--shell-completion",
                 "-sc"}


_VALUE_FLAGS = {"--config-path", "-cp", "--config-name", "-cn", "--config-dir", "-cd", "--cfg", "-c", "--package",
                "-p", "--info", "-i", "--experimental-rerun", "--shell-completion", "-sc"}


def _complete_overrides(ctx: typer.Context, args: list[str], incomplete: str) -> list[str]:
    from ..compose import searchpath_override
    from .hydra_internals import complete
    words = [w for w in (ctx.params.get("overrides") or []) if w != incomplete]  # earlier tokens: ctx.params
    sp = searchpath_override()
    words = ([sp] if sp else []) + words
    try:
        return complete(words, incomplete)
    except Exception:  # noqa: BLE001 - completion must never crash the shell
        return []


def _split_argv(argv: list[str]) -> tuple[list[str], bool, bool]:
    """(overrides, multirun, runs_a_job)."""
    overrides, multirun, runs = [], False, True
    i = 0
    while i < len(argv):
        a = argv[i]
        flag = a.split("=", 1)[0]
        if flag in _NO_RUN_FLAGS:
            runs = False
        if a in ("-m", "--multirun"):
            multirun = True
        elif a.startswith("-"):
            if flag in _VALUE_FLAGS and "=" not in a:
                i += 1
        else:
            overrides.append(a)
        i += 1
    return overrides, multirun, runs


def _take_config_path(argv: list[str]) -> tuple[list[str], Path | None]:
    """(argv without `--config-path DIR`/`-cp DIR`, DIR resolved against the current directory, or None). rlc then
    composes, validates and runs from DIR as if RLC_CONF_DIR=DIR (the same checks as its own conf/)."""
    rest, found, i = [], None, 0
    while i < len(argv):
        a = argv[i]
        flag, eq, val = a.partition("=")
        if flag in ("--config-path", "-cp"):
            if not eq:
                if i + 1 >= len(argv):
                    _fail(f"{flag}: give a config directory")
                val, i = argv[i + 1], i + 1
            found = val
        else:
            rest.append(a)
        i += 1
    if found is None:
        return argv, None
    d = Path(found).expanduser().resolve()
    if not (d / "config.yaml").is_file():
        _fail(f"--config-path: {found} is not a config directory (no {d / 'config.yaml'})")
    return rest, d


def _check_config_name(argv: list[str]) -> None:
    """rlc validates every job from its primary config `config.yaml`: another `--config-name` would run unchecked."""
    for i, a in enumerate(argv):
        flag, eq, val = a.partition("=")
        if flag in ("--config-name", "-cn"):
            val = val if eq else (argv[i + 1] if i + 1 < len(argv) else "")
            if Path(val).stem != "config":
                _fail(f"--config-name: rlc runs the primary config config.yaml (got {val!r}); select a named "
                      "experiment with +experiment=NAME, or point --config-path at a directory whose config.yaml "
                      "is yours")


def claim_output(overrides: list[str], multirun: bool, overwrite: bool | None = None):
    """Before Hydra writes anything (.hydra/, the log): a run directory named literally by `hydra.run.dir=` is checked,
    created and locked (the job reuses this process's lock; the caller releases it), and refused if unsafe, a
    file, unwritable, locked by another writer or already holding a run without runner.overwrite=true; a literal
    `hydra.sweep.dir=` of a sweep is refused if it holds runs. An interpolated directory: its literal part must be
    writable. Exits 2 with the reason (docs/outputs.md). `overwrite`: the composed runner.overwrite when the
    caller has validated the job already (else it is composed here when no override names it)."""
    import os

    from ..runner.rundir import RunDir, RunDirError, open_run_dir, unsafe_reason
    key = "hydra.sweep.dir" if multirun else "hydra.run.dir"
    vals = _override_values(overrides, key)
    value = vals[0] if vals else None
    if value is None:
        import yaml
        value = str(((yaml.safe_load((conf_dir() / "config.yaml").read_text()) or {}).get("hydra", {})
                     .get("sweep" if multirun else "run", {})).get("dir", "runs"))
    if "${" in value:  # resolvable without a Hydra run (oc.env, now): judged as resolved
        from omegaconf import OmegaConf
        try:
            value = str(OmegaConf.create({"d": value}).d)
        except Exception:  # noqa: BLE001 - hydra:... needs the run; its literal part is checked below
            pass
    if vals is not None and unsafe_reason(value, forbid_cwd=True):
        _fail(f"{key}: unsafe run directory {value!r}: {unsafe_reason(value, forbid_cwd=True)}")
    if "${" in value or (multirun and vals is None):
        anc = Path(value.split("${", 1)[0] or ".")
        anc = anc if value.split("${", 1)[0].endswith("/") or anc == Path(".") else anc.parent
        while not anc.exists() and anc != anc.parent:
            anc = anc.parent
        if not anc.is_dir() or not os.access(anc, os.W_OK | os.X_OK):
            _fail(f"cannot write run directory {value}: {anc} is "
                  f"{'not a directory' if not anc.is_dir() else 'not writable'}")
        return None
    ow = _override_values(overrides, "runner.overwrite")
    composed_overwrite, overwrite = overwrite, ow is not None and any(v.strip().lower() == "true" for v in ow)
    if multirun:
        sweep = Path(value)
        if sweep.exists() and not sweep.is_dir():
            _fail(f"cannot write run directory {sweep}: it is an existing file, not a directory")
        held = sorted({m.parent for m in sweep.glob("**/" + RunDir.META)}) if sweep.is_dir() else []
        if held and not overwrite:
            _fail(f"{key}: {sweep} already holds {len(held)} run(s) (e.g. {held[0]}): pass runner.overwrite=true "
                  "to replace the jobs' directories, or choose another directory")
        return None
    if ow is None and composed_overwrite is not None:  # a runner option may set it: the composed value decides
        overwrite = composed_overwrite
    elif ow is None:
        from ..compose import compose_data
        with hydra_context():
            overwrite = bool(compose_data(overrides)["runner"].get("overwrite", False))
    try:
        return open_run_dir(RunDir(value), overwrite=overwrite, forbid_cwd=True)
    except RunDirError as e:
        _fail(str(e))


def _run_help(ovr: list[str]) -> None:
    """`rlc run --help`: rlc's template (conf/config.yaml, hydra.help) with rlc's group list and the composed config
    (unresolved, as Hydra prints it). Hydra's own app help formats its group lists by building a config repository
    per group, 121 deep copies of a ConfigStore that holds rlc's schema/ defaults (measured: 7 s CPU, 90 % of the
    command), for the group list that rlc's template replaces anyway."""
    import string

    from hydra import compose
    from omegaconf import OmegaConf, open_dict

    from ..compose import hydra_context, with_searchpath
    from ..runner.task import config_groups  # registers the template's ${rlc_config_groups:} resolver
    try:
        with hydra_context():
            cfg = compose(config_name="config", overrides=with_searchpath(ovr), return_hydra_config=True)
    except Exception as e:  # noqa: BLE001 - a bad override in a help request: Hydra's message, exit 2
        _fail(f"invalid config:\n  {' '.join(str(e).split())}")
    template = str(cfg.hydra.help.template)
    with open_dict(cfg):
        del cfg["hydra"]
    typer.echo(string.Template(template).safe_substitute(CONFIG=OmegaConf.to_yaml(cfg),
                                                         APP_CONFIG_GROUPS=config_groups(), HYDRA_CONFIG_GROUPS=""))


def run(overrides: Annotated[Optional[list[str]], typer.Argument(
        help="Hydra overrides and flags (-m, --cfg job, --help, ...)", autocompletion=_complete_overrides)] = None
        ) -> None:
    """Run one experiment (or a sweep with -m). Everything after `run` is Hydra's command line."""
    argv, conf = _take_config_path(list(overrides or []))
    if conf is not None:  # --config-path DIR: validated and run from DIR, exactly as from rlc's conf/
        with _conf_dir_env(conf):
            return run(argv)
    _check_config_name(argv)
    ovr, multirun, runs = _split_argv(argv)
    custom_cp = any(a in ("-cp", "--config-path") or a.startswith("--config-path=") for a in argv)
    if not custom_cp and any(a in ("--help", "-h") for a in argv if a not in ovr):
        return _run_help(ovr)
    if multirun and not runs and any(a.split("=", 1)[0] in ("--cfg", "-c", "--info", "-i") for a in argv):
        _fail("-m (multirun) cannot be combined with --cfg or --info: show one job's config without -m")
    own = _own_config(ovr, custom_cp)
    from contextlib import nullcontext

    from .hydra_internals import reuse_run_composition
    with reuse_run_composition() if own and runs and not multirun else nullcontext():  # the check's composition
        _check_and_launch(argv, ovr, multirun, runs, custom_cp, own)


def _check_and_launch(argv: list[str], ovr: list[str], multirun: bool, runs: bool, custom_cp: bool, own: bool) -> None:
    """`rlc run` after its command line is read: every job checked, the output claimed, Hydra's entry point run on
    the rewritten argv; then a sweep's closing table, or after Ctrl-C what was kept."""
    refused: dict[str, str] = {}
    composed: dict = {}
    # every job composed and validated here, its plant built; each Hydra job takes them (runner.task, "the checked
    # jobs"): composed once more by Hydra, validated and built once
    total = validate_overrides(ovr, multirun, refused, composed, hand_over=True) if runs and not custom_cp else 0
    lock = claim_output(ovr, multirun, composed.get("overwrite")) if runs and not custom_cp else None
    if not custom_cp:
        argv = ["--config-path", str(conf_dir()), *argv]
    from ..compose import with_searchpath
    flags = [a for a in argv if a not in ovr]
    extra, sweep_dir = [], None
    if multirun and runs and not any(o.startswith("hydra.sweep.dir=") for o in ovr):
        # an absolute, literal sweep directory: launcher workers (joblib/loky processes that may be reused, SLURM
        # jobs) resolve interpolations themselves, against their own working directory and clock
        from datetime import datetime
        stamp = datetime.now().strftime("%Y-%m-%d/%H-%M-%S-%f")
        sweep_dir = Path.cwd() / "runs" / "multirun" / stamp
        extra.append(f"hydra.sweep.dir='{sweep_dir.as_posix()}'")
    elif multirun and runs:
        given = (_override_values(ovr, "hydra.sweep.dir") or [""])[0].strip("'\"")
        sweep_dir = Path(given) if given and "${" not in given else None
    if "--hydra-help" in flags and not custom_cp and (conf_dir() / "hydra" / "hydra_help" / "rlc.yaml").is_file() \
            and not any(o.startswith("hydra/hydra_help=") for o in ovr):
        extra.append("hydra/hydra_help=rlc")  # Hydra composes this help without config.yaml: name rlc's template
    argv = flags + with_searchpath(ovr) + extra  # plugin config dirs (RLC_CONFIG_PATH, entry points) on the path
    from ..runner import hydra_entry
    old, sys.argv = sys.argv, ["rlc run", *argv]
    from contextlib import nullcontext

    from ..runner.progress import SweepProgress
    from ..runner.task import CHECKED, FAILED_RUNS, RUN_DIRS, sweep_launch
    n_failed, n_runs = len(FAILED_RUNS), len(RUN_DIRS)
    watch = SweepProgress(sweep_dir, total) if sweep_dir is not None and total > 1 else nullcontext()
    import os

    from ..config import REFUSED_ENV, SWEEP_ENV
    if refused:  # the jobs (and the launcher's workers, started now) record these as REFUSED runs
        os.environ[REFUSED_ENV] = json.dumps(refused)
    if multirun and runs:  # one id for the sweep, in every job's meta.json (`rlc ls --where sweep=ID`)
        import gc
        import uuid
        os.environ[SWEEP_ENV] = uuid.uuid4().hex[:8]
        gc.enable()  # the sweep's own process waits on (or runs) many jobs: it collects as usual (cli.app.main)
    try:
        from .hydra_internals import groups_without_schema
        helping = groups_without_schema() if "--hydra-help" in flags else nullcontext()
        with watch, sweep_launch(multirun, validated=total > 0), helping, _mode_from_flags(own):
            hydra_entry()
    except KeyboardInterrupt as e:
        _say_interrupted(RUN_DIRS[n_runs:], sweep_dir)
        raise typer.Exit(code=_interrupt_code(e)) from None
    finally:
        sys.argv = old
        CHECKED.clear()
        os.environ.pop(REFUSED_ENV, None)
        os.environ.pop(SWEEP_ENV, None)
        if lock is not None:
            lock.release()
    if sweep_dir is not None and sweep_dir.is_dir():
        _closing_table(sweep_dir)
    if len(FAILED_RUNS) > n_failed:  # runs that ended FAILED at a step (named on stderr, docs/outputs.md)
        raise typer.Exit(code=1)


@contextmanager
def _conf_dir_env(conf: Path):
    """RLC_CONF_DIR=conf while entered (`--config-path DIR`), the previous value after."""
    import os
    old_conf = os.environ.get("RLC_CONF_DIR")
    os.environ["RLC_CONF_DIR"] = str(conf)
    try:
        yield
    finally:
        if old_conf is None:
            os.environ.pop("RLC_CONF_DIR", None)
        else:
            os.environ["RLC_CONF_DIR"] = old_conf


def _own_config(ovr: list[str], custom_cp: bool) -> bool:
    """Only rlc's own config is composed: no --config-path, RLC_CONF_DIR or plugin config directory, and no
    hydra.mode, hydra/ or hydra.searchpath override (what `_mode_from_flags` and the reused composition rely on)."""
    import os

    from ..compose import plugin_dirs
    return not custom_cp and not os.environ.get("RLC_CONF_DIR") and not plugin_dirs() and \
        not any(o.lstrip("+~").startswith(("hydra.mode", "hydra/", "hydra.searchpath")) for o in ovr)


@contextmanager
def _mode_from_flags(own: bool):
    """Hydra composes the whole config once more before a run only to read `hydra.mode` (`Hydra.get_mode`, about a
    third of a short run's start-up). rlc's own conf/ never sets it (tests/test_startup.py checks), so where only
    rlc's config is composed (`own`, `_own_config`), the mode is the command line's -m or not, which is what Hydra
    then uses (hydra_internals.mode_from_command_line)."""
    if not own:
        yield
        return
    from .hydra_internals import mode_from_command_line
    with mode_from_command_line():
        yield


def _interrupt_code(e: KeyboardInterrupt) -> int:
    """The exit status after an interrupt the run handled: 128 + the signal, as a shell reports a process that the
    signal ended (130 for Ctrl-C's SIGINT, 143 for SIGTERM; docs/outputs.md, "Guards, readers and signals")."""
    import signal

    from ..runner.loop import Terminated
    return 128 + (signal.SIGTERM if isinstance(e, Terminated) else signal.SIGINT)


def _say_interrupted(run_dirs: list[str], sweep_dir: Path | None) -> None:
    """Ctrl-C: what was kept and how to go on (the loop has set meta.json INTERRUPTED, docs/outputs.md)."""
    from ..core import layout
    for d in run_dirs[-1:] if sweep_dir is None else run_dirs:
        done = len(list((Path(d) / layout.STEPS).glob(layout.ITER_GLOB)))
        typer.echo(f"rlc: interrupted: {d} keeps its {done} finished iteration(s); continue with: rlc resume {d}",
                   err=True)
    if sweep_dir is not None:
        typer.echo(f"rlc: interrupted sweep {sweep_dir}: finished jobs are complete; `rlc ls {sweep_dir}` lists "
                   "them, `rlc resume JOB_DIR` continues an interrupted one", err=True)


def _closing_table(sweep_dir: Path) -> None:
    """After a sweep: one table of every job (status, cost, violations) and the next command."""
    from rich.console import Console
    from rich.table import Table

    from ..analysis.runs import find_runs, markup, plain
    runs = sorted(find_runs(sweep_dir), key=lambda r: (len(r.path.name.split("_", 1)[0]), r.path.name))
    typer.echo(plain(f"{len(runs)} jobs in {sweep_dir}", False))  # a line of its own: a long path never wraps
    t = Table()
    heads = (("job", "right"), ("controller", "left"), ("scenario", "left"), ("seed", "right"), ("status", "left"),
             ("cost", "right"), ("viol", "right"), ("infeas", "right"))
    for c, just in heads:  # a number is never cut: in a narrow terminal it folds, in a log the table is wide enough
        t.add_column(c, justify=just, no_wrap=c in ("status", "controller", "scenario"), overflow="fold")
    rows = []
    for r in runs:
        s = r.summary or {}
        cost = s.get("total_cost")
        rows.append([plain(x, False) for x in (r.path.name.split("_", 1)[0], r.meta.get("controller"),
                                               r.meta.get("scenario"), r.meta.get("seed"), r.status,
                                               f"{cost:.5g}" if isinstance(cost, (int, float)) else "-",
                                               s.get("violations", "-"), s.get("infeasible", "-"))])
        t.add_row(*(markup(x) for x in rows[-1]))
    con = Console(stderr=False)
    need = 1 + sum(3 + max([len(h), *(len(row[i]) for row in rows)]) for i, (h, _) in enumerate(heads))
    if not con.is_terminal:  # a log file or a pipe: as wide as the table (rich would take 80 columns and cut)
        con = Console(stderr=False, width=max(need, con.width))
    con.print(t)
    reasons: dict[tuple, str] = {}
    for r in runs:
        if r.status == "REFUSED":
            reasons.setdefault((r.meta.get("controller"), r.meta.get("scenario")), str(r.meta.get("refused", "")))
    for (ctl, sc), why in reasons.items():  # a refusal is a result of the comparison: say which and why
        typer.echo(plain(f"REFUSED: {ctl} on {sc}: {why.splitlines()[0][:300]}", False))
    typer.echo(f"next: rlc compare {sweep_dir}   (rlc ls {sweep_dir} for every column)")
