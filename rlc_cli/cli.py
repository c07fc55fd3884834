"""`rlc`: the command line. `rlc run` hands its raw tokens to a `@hydra.main` task.

Before Hydra runs (and so before any run directory exists) every job of the command line is composed with the
Compose API and validated with pydantic; a typo, a bad value or an impossible combination exits with code 2 and a
message that names the field.
"""

from __future__ import annotations

import itertools
import json
import math
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Optional

import typer
from typer.core import TyperGroup

from .compose import conf_dir, hydra_context
from .core import layout
from .sinks.rrd import rerun_binary

def reflow(doc: str | None) -> str | None:
    """A docstring as help text: each paragraph on one line (rich wraps it to the terminal), paragraphs apart by a
    blank line; a paragraph that starts with click's no-rewrap mark `\\b` is kept as written."""
    if not doc:
        return doc
    import inspect
    paragraphs = inspect.cleandoc(doc).split("\n\n")
    return "\n\n".join(p if p.startswith("\b") else " ".join(p.split()) for p in paragraphs)


def first_sentence(doc: str | None) -> str:
    """The first sentence of a docstring's first paragraph, on one line: up to the first ".", "!" or "?" that a
    space and then a capital, a backquote, a quote or a parenthesis follow (so "e.g. .archive/" goes on)."""
    import re
    first = " ".join((reflow(doc) or "").split("\n\n")[0].split())
    return re.split(r"(?<=[.!?])\s+(?=[A-Z`\"(])", first, maxsplit=1)[0]


class CommandGroup(TyperGroup):
    """rlc's command group: help that reads as whole sentences at any width (issue 30). Typer's rich help keeps a
    docstring's single line breaks in the commands list and in every paragraph after the first, so a docstring
    wrapped at 120 columns printed half-empty lines in mid-sentence; here each paragraph is one line, which rich
    wraps to the terminal, and the commands list shows each command's first sentence."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.help = reflow(self.help)
        for cmd in self.commands.values():
            cmd.help = reflow(cmd.help)
            cmd.short_help = cmd.short_help or first_sentence(cmd.help)


app = typer.Typer(no_args_is_help=True, add_completion=True, cls=CommandGroup,
                  help="rlc: a laboratory for robust, adaptive and learning control.\n\n"
                       "`rlc run --help` shows Hydra's help with the config groups; `rlc list` describes every "
                       "option.")



def _plain_help() -> None:
    """Typer (0.29) writes every flag's type as `<bool>` and a required argument as `{run_dir}` in --help; print a
    flag without a type and an argument as RUN_DIR (required) or [RUN_DIR], click's convention."""
    from typer import core
    if not hasattr(core.TyperOption, "display_type_rich") or not hasattr(core.TyperArgument, "_usage_display_name"):
        return
    typed = core.TyperOption.display_type_rich

    def display_type_rich(self, ctx):
        return None if (self.is_flag or self.count) else typed(self, ctx)

    def usage_name(self):
        name = str(self.metavar or self.name).upper()
        return (name if self.required else f"[{name}]") + ("..." if self.nargs != 1 else "")
    core.TyperOption.display_type_rich = display_type_rich
    core.TyperArgument._usage_display_name = usage_name


_plain_help()

# Hydra flags that do not run a job (nothing to validate); flags that take a value
_NO_RUN_FLAGS = {"--help", "-h", "--hydra-help", "--cfg", "-c", "--info", "-i", "--version", "--shell-completion",
                 "-sc"}
_VALUE_FLAGS = {"--config-path", "-cp", "--config-name", "-cn", "--config-dir", "-cd", "--cfg", "-c", "--package",
                "-p", "--info", "-i", "--experimental-rerun", "--shell-completion", "-sc"}
MAX_VALIDATED_JOBS = 64  # compositions a sweep's check makes before it takes each value once
MAX_VALIDATED_PATCHES = 4096  # value combinations patched into each composition, likewise


# ---------------------------------------------------------------------------------------------- completion
def _complete_overrides(ctx: typer.Context, args: list[str], incomplete: str) -> list[str]:
    from hydra._internal.core_plugins.bash_completion import BashCompletion  # private API: hydra-core pinned <1.4
    from hydra.core.global_hydra import GlobalHydra
    from .compose import searchpath_override
    words = [w for w in (ctx.params.get("overrides") or []) if w != incomplete]  # earlier tokens: ctx.params
    sp = searchpath_override()
    words = ([sp] if sp else []) + words
    try:
        with hydra_context():
            return BashCompletion(GlobalHydra.instance().config_loader())._query(
                config_name="config", line=" ".join([*words, incomplete]))
    except Exception:  # noqa: BLE001 - completion must never crash the shell
        return []


# ---------------------------------------------------------------------------------------------- validation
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


GROUPS = {"plant", "uncertainty", "controller", "scenario", "runner", "logging", "experiment"}


def _is_value_key(key: str) -> bool:
    """A plain config value (patched into a composed config) rather than a group choice or a Hydra key."""
    return ("." in key and key.split(".")[0] in GROUPS | {"seed"} or key == "seed") and not any(
        c in key for c in "/@+~") and not key.startswith("hydra")


def _each_value_once(axes: list[list], cap: int) -> list[tuple]:
    """Combinations of `axes` (in product order) to validate: all of them up to `cap`; past it the first `cap` and then
    every value of every axis once (the other axes at their first value), so no value goes unchecked."""
    picked = list(itertools.islice(itertools.product(*axes), cap))
    if math.prod(len(a) for a in axes) > cap:
        firsts = [a[0] for a in axes]
        picked += [tuple(firsts[:i] + [v] + firsts[i + 1:]) for i, ax in enumerate(axes) for v in ax[1:]]
    return picked


def expand_jobs(overrides: list[str], multirun: bool) -> tuple[list[tuple[list[str], list[dict]]], int]:
    """The basic sweeper's cartesian product, as ([(overrides to compose, [value patches per job])], the product's
    size): axes over plain values (seed, controller.horizon, ...) are patched into one composed config instead of
    composing every job (Hydra's compose costs ~0.2 s). Up to MAX_VALIDATED_JOBS compositions and
    MAX_VALIDATED_PATCHES value combinations are the whole product; past them, every value of every axis once."""
    if not multirun:
        return [(overrides, [{}])], 1
    from hydra.core.override_parser.overrides_parser import OverridesParser
    parsed = OverridesParser.create().parse_overrides(overrides)
    comp_axes, value_axes = [], []
    for o in parsed:
        key = o.get_key_element()
        if o.is_sweep_override() and _is_value_key(key) and o.input_line.startswith(key + "="):
            value_axes.append((key, list(o.sweep_iterator())))
        elif o.is_sweep_override():
            comp_axes.append([f"{key}={v}" for v in o.sweep_string_iterator()])
        else:
            comp_axes.append([o.input_line])
    total = math.prod(len(a) for a in comp_axes) * math.prod(len(v) for _, v in value_axes)
    if total == 0:
        raise ValueError("the sweep has no jobs (an axis without values)")
    combos = [list(c) for c in _each_value_once(comp_axes, MAX_VALIDATED_JOBS)]
    patches = [dict(zip([k for k, _ in value_axes], vals)) for vals in
               _each_value_once([v for _, v in value_axes], MAX_VALIDATED_PATCHES)]
    first = [f"{k}={vals[0]!r}" if isinstance(vals[0], str) else f"{k}={vals[0]}" for k, vals in value_axes]
    return [(combo + first, patches) for combo in combos], total


def _patch(data: dict, key: str, value) -> dict:
    node = data
    parts = key.split(".")
    for p in parts[:-1]:
        node = node[p]
    node[parts[-1]] = value
    return data


def validate_overrides(overrides: list[str], multirun: bool = False, refused: dict | None = None,
                       composed: dict | None = None) -> int:
    """Compose and validate every job (returns their number); raises typer.Exit(2) with a message naming the
    field. A sweep's check says which job it is at (it builds every distinct offline design).

    In a sweep, a job the preflight refuses for a measured reason (`config.Refused`: an infeasible design, X0's
    vertices in 12 dimensions) is no error: it is named in a warning and added to `refused` ({preflight_key:
    reason}); its job then records a REFUSED run (runner.task). A sweep whose every job is refused exits 2.
    `composed`, if given, receives the validated `runner.overwrite` of the (last) job, which `claim_output` needs."""
    import copy

    from .compose import compose_data
    from .config import ConfigError, Refused, preflight_key, validate
    _refuse_job_chdir(overrides)
    pending: dict = {}  # offline designs computed while validating, cached only once everything is valid
    try:
        jobs, total = expand_jobs(overrides, multirun)
    except Exception as e:  # noqa: BLE001 - override grammar errors
        _fail(f"bad override: {e}")
    checked: set[str] = set()  # preflight depends on plant, uncertainty, controller, scenario, tube_states only
    refused_here: dict[str, str] = {} if refused is None else refused
    n_refused = 0
    checks, jn = sum(len(p) for _, p in jobs), 0
    tell = multirun and total > 1
    tty = sys.stderr.isatty()
    cover = f"; {checks} configurations hold every value of every axis" if checks < total else ""
    with hydra_context():
        if multirun:
            check_sweep_layout(overrides, total)
        for job, patches in jobs:
            try:
                base = compose_data(job)
            except Exception as e:  # noqa: BLE001 - Hydra composition errors: typos, unknown options
                _fail_composition(e, job)
            for patch in patches:
                jn += 1
                if tell and (tty or jn == 1):
                    typer.echo(("\r\033[2K" if tty else "") + f"rlc: checking {total} jobs before any runs "
                               f"(offline designs included{cover})" + (f": {jn}/{checks}" if tty else ""), err=True,
                               nl=not tty)
                data = copy.deepcopy(base)
                for key_, v in patch.items():
                    _patch(data, key_, v)
                try:
                    rc = validate(data)
                    if composed is not None:
                        composed["overwrite"] = bool(rc.runner.overwrite)
                    key = preflight_key(rc)
                    if key in refused_here:
                        n_refused += 1
                    elif key not in checked:
                        from .runner import preflight  # the runner (solvers, designs) only for a valid config
                        for w in preflight(rc, pending):
                            typer.echo(f"rlc: warning: {w}" + (_job_label(job, patch) if multirun else ""), err=True)
                        checked.add(key)
                except Refused as e:
                    if not multirun:
                        _fail(str(e))
                    reason = str(e).removeprefix("invalid config:").strip()
                    refused_here[key] = reason
                    n_refused += 1
                    typer.echo(("\r\033[2K" if tty else "") + f"rlc: warning: refused, recorded as a REFUSED job: "
                               f"{reason}{_job_label(job, patch)}", err=True)
                except ConfigError as e:
                    _fail(f"{e}{_job_label(job, patch) if multirun else ''}")
    try:
        if pending:
            from .runner import write_pending
            write_pending(pending)
    except OSError as e:  # an unwritable runner.cache_dir: nothing has run yet
        from .runner.rundir import RunDirUnwritable
        _fail(str(RunDirUnwritable(Path(next(iter(pending))).parent, e, what="runner.cache_dir")))
    if n_refused and n_refused == checks:
        _fail(f"every job of the sweep is refused: {next(iter(refused_here.values()))}")
    if tell:
        typer.echo(("\r\033[2K" if tty else "") + f"rlc: {total} jobs valid" + (f" ({cover[2:]})" if cover else "") +
                   (f" ({n_refused} of them refused, recorded as REFUSED)" if n_refused else ""), err=True)
    return total


def _omegaconf_true(value) -> bool:
    """`value` as OmegaConf reads a boolean: true/yes/y/on (any case) or a non-zero integer."""
    if isinstance(value, bool) or value is None:
        return bool(value)
    v = str(value).strip().strip("'\"").lower()
    return v in ("true", "yes", "y", "on") or (v.lstrip("+-").isdigit() and int(v) != 0)


def _refuse_job_chdir(overrides: list[str]) -> None:
    """`hydra.job.chdir=true` (an override, a sweep value, or the primary config.yaml) is refused before anything is
    written: Hydra would make each run directory the job's working directory, where every relative path of the
    config (runner.cache_dir, a plugin's file) means another place, and would write .hydra/ there before the job
    could refuse it (docs/outputs.md, "A run directory is created by rlc or refused"). Exit 2."""
    values = _override_values(overrides, "hydra.job.chdir")
    if values is None:
        import yaml
        hydra_cfg = (yaml.safe_load((conf_dir() / "config.yaml").read_text()) or {}).get("hydra") or {}
        values = [(hydra_cfg.get("job") or {}).get("chdir")]
    if any(_omegaconf_true(v) for v in values):
        _fail("hydra.job.chdir=true: rlc runs every job in the directory it was started from and writes the run "
              "into hydra.run.dir (or the sweep's job directory) without changing into it; leave hydra.job.chdir "
              "false (the config's out_dir names the run directory)")


SLURM_COUNTS = ("nodes", "tasks_per_node", "cpus_per_task", "array_parallelism", "timeout_min")


def _check_launcher(cfg) -> None:
    """The launcher's settings of a composed sweep config: joblib's n_jobs leaves a worker, SLURM's counts >= 1
    (exit 2 naming the setting)."""
    import os

    from omegaconf import OmegaConf
    try:
        launcher = OmegaConf.to_container(cfg.hydra.launcher, resolve=True) if "launcher" in cfg.hydra else {}
    except Exception:  # noqa: BLE001 - a setting only a running sweep resolves: the others as written
        launcher = OmegaConf.to_container(cfg.hydra.launcher, resolve=False)
    n = launcher.get("n_jobs", 1) if isinstance(launcher, dict) else 1
    if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n == 0 or
                          (n < 0 and (os.cpu_count() or 1) + 1 + n < 1)):
        _fail(f"hydra.launcher.n_jobs: must be an integer >= 1 (or joblib's -k: all CPUs but k-1, leaving at least "
              f"one worker), got {n!r}")
    if "submitit" in str(launcher.get("_target_", "")):
        for k in SLURM_COUNTS:
            v = launcher.get(k)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                _fail(f"hydra.launcher.{k}: must be an integer >= 1, got {v!r}")


def check_sweep_layout(overrides: list[str], total: int) -> None:
    """Before a sweep writes anything (needs a `hydra_context()`): the launcher's settings (joblib's n_jobs leaves
    a worker, SLURM's counts >= 1), and every job's directory (`hydra.sweep.subdir` resolved for each job of the
    product, as Hydra's basic sweeper numbers and names them) distinct and strictly inside the sweep directory.
    Exits 2 naming the setting, or two jobs that collide, or the job that escapes (docs/outputs.md)."""
    import posixpath

    from hydra import compose
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    from .compose import with_searchpath
    from .runner import task  # registers the rlc_suffix resolver the default subdir uses
    parsed = OverridesParser.create().parse_overrides(overrides)
    axes: dict[str, tuple[str, list[str]]] = {}  # the basic sweeper's axes: key -> (key_or_group, job lines)
    for o in parsed:
        key = o.get_key_element()
        lines = [f"{key}={v}" for v in o.sweep_string_iterator()] if o.is_sweep_override() else \
            [f"{key}={o.get_value_element_as_str()}"]
        if not o.is_hydra_override():
            axes[key] = (o.key_or_group, lines)
    first = [o.input_line if not o.is_sweep_override() else
             f"{o.get_key_element()}={next(iter(o.sweep_string_iterator()))}" for o in parsed]
    try:
        cfg = compose(config_name="config", overrides=with_searchpath(first), return_hydra_config=True)
    except Exception:  # noqa: BLE001 - composition errors are named by the job checks that follow
        return
    _check_launcher(cfg)
    hyd = OmegaConf.to_container(cfg.hydra, resolve=False)
    node = OmegaConf.create({"hydra": {"job": {**hyd["job"], "num": 0, "id": 0}, "sweep": hyd["sweep"]}})
    try:  # a subdir of hydra.job's keys (the default) resolves in this small node
        OmegaConf.select(node, "hydra.sweep.subdir", throw_on_missing=True)
    except Exception:  # noqa: BLE001 - it names the job's config too (e.g. ${seed}): the whole config, patched
        node = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
    od = cfg.hydra.job.config.override_dirname
    exclude, item_sep, kv_sep = set(od.exclude_keys), str(od.item_sep), str(od.kv_sep)
    value_keys = {k: k.lstrip("+~") for k in axes if _is_value_key(k.lstrip("+~"))}
    names = list(axes)

    def resolved(num: int, combo: tuple, dirname: str) -> str:  # Hydra's own resolution: ~1 ms a job
        node.hydra.job.num = node.hydra.job.id = num
        node.hydra.job.override_dirname = dirname
        for key, line in zip(names, combo):
            if key in value_keys and "seed" in node:  # the whole config: the job's swept values
                OmegaConf.update(node, value_keys[key], OmegaConf.create({"v": line.split("=", 1)[1]}).v,
                                 force_add=True)
        return str(OmegaConf.select(node, "hydra.sweep.subdir"))
    template, fast = hyd["sweep"].get("subdir"), None
    if isinstance(template, str) and "${" not in template:
        fast = lambda num, dirname: template  # noqa: E731 - one directory for every job
    elif template == "${hydra.job.num}${rlc_suffix:${hydra.job.override_dirname}}":
        fast = lambda num, dirname: f"{num}{task.dir_suffix(dirname)}"  # noqa: E731 - the default, in Python
    seen: dict[str, int] = {}
    for num, combo in enumerate(itertools.product(*[lines for _, lines in axes.values()])):
        shown = sorted(line for line, (kg, _) in zip(combo, axes.values()) if kg not in exclude)
        dirname = kv_sep.join(item_sep.join(shown).split("="))
        try:
            sub = fast(num, dirname) if fast is not None else resolved(num, combo, dirname)
            if num == 0 and fast is not None and sub != resolved(num, combo, dirname):
                fast, sub = None, resolved(num, combo, dirname)  # the shortcut must agree with Hydra's resolution
        except Exception:  # noqa: BLE001 - a subdir that only a running job can resolve (hydra: resolver)
            return
        where = posixpath.normpath(posixpath.join("/<sweep>", sub))
        if not where.startswith("/<sweep>/"):
            _fail(f"hydra.sweep.subdir: job {num} ({' '.join(combo)}) would write {sub!r}, which is not a directory "
                  "inside the sweep directory; give a relative subdir below it (the default is "
                  "${hydra.job.num}${rlc_suffix:${hydra.job.override_dirname}})")
        if where in seen:
            _fail(f"hydra.sweep.subdir: jobs {seen[where]} and {num} would share the directory {sub!r} (of "
                  f"{total} jobs); make it differ per job, e.g. with ${{hydra.job.num}}")
        seen[where] = num


def _job_label(job: list[str], patch: dict) -> str:
    """` (job: <its overrides>)` for a sweep's message: the job's overrides with its patched values."""
    shown = [j for j in job if j.split("=", 1)[0] not in patch] + [f"{k}={v}" for k, v in patch.items()]
    return f" (job: {' '.join(shown)})"


def _fail_composition(e: Exception, job: list[str]):
    """Exit 2 for a Hydra composition error (a key typo, an unknown option), with a did-you-mean for a typo."""
    msg = str(e).strip() or type(e).__name__
    hint = _did_you_mean(msg, job)
    if hint:  # Hydra's "+key=value" advice: a key the config class does not declare is refused anyway
        msg = "\n".join(ln for ln in msg.splitlines() if not ln.startswith("To append to your config"))
    _fail(f"invalid override: {msg}{hint}")


def _did_you_mean(msg: str, job: list[str]) -> str:
    """For Hydra's "Could not override 'a.b'" (a key typo): the closest keys of the composed config."""
    import difflib
    import re
    m = re.search(r"Could not override '([^']+)'", msg)
    if not m:
        return ""
    key = m.group(1)
    from .compose import compose_data
    try:
        data = compose_data([o for o in job if o.split("=", 1)[0].lstrip("+~") != key])
    except Exception:  # noqa: BLE001 - another error in the same job: no suggestion
        return ""

    def flat(d, prefix=""):
        for k, v in d.items():
            yield prefix + k
            if isinstance(v, dict):
                yield from flat(v, f"{prefix}{k}.")
    keys = list(flat(data))
    parent, _, leaf = key.rpartition(".")
    siblings = {k.rpartition(".")[2]: k for k in keys if k.rpartition(".")[0] == parent}
    close = [siblings[c] for c in difflib.get_close_matches(leaf, list(siblings), n=2, cutoff=0.7)] if siblings \
        else difflib.get_close_matches(key, keys, n=2, cutoff=0.8)
    return f"\n  did you mean {' or '.join(close)}?" if close else ""


def _fail(msg: str):
    typer.echo(f"rlc: {msg}", err=True)
    raise typer.Exit(code=2)


# ---------------------------------------------------------------------------------------------- option checks
RUN_STATUSES = ("COMPLETED", "FAILED", "REFUSED", "RUNNING", "KILLED", "INTERRUPTED", "DAMAGED")  # what `rlc ls` shows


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

    from .analysis.runs import plain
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


def _override_values(overrides: list[str], key: str) -> list[str] | None:
    """The values (a sweep: each of them) the last override of `key` gives, or None without one."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    found = None
    for o in OverridesParser.create().parse_overrides([o for o in overrides if o.split("=", 1)[0].lstrip("+~")
                                                       == key]):
        found = list(o.sweep_string_iterator()) if o.is_sweep_override() else [str(o.value() or "")]
    return found


def claim_output(overrides: list[str], multirun: bool, overwrite: bool | None = None):
    """Before Hydra writes anything (.hydra/, the log): a run directory named literally by `hydra.run.dir=` is checked,
    created and locked (the job reuses this process's lock; the caller releases it), and refused if unsafe, a
    file, unwritable, locked by another writer or already holding a run without runner.overwrite=true; a literal
    `hydra.sweep.dir=` of a sweep is refused if it holds runs. An interpolated directory: its literal part must be
    writable. Exits 2 with the reason (docs/outputs.md). `overwrite`: the composed runner.overwrite when the
    caller has validated the job already (else it is composed here when no override names it)."""
    import os

    from .runner.rundir import RunDir, RunDirError, open_run_dir, unsafe_reason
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
        from .compose import compose_data
        with hydra_context():
            overwrite = bool(compose_data(overrides)["runner"].get("overwrite", False))
    try:
        return open_run_dir(RunDir(value), overwrite=overwrite, forbid_cwd=True)
    except RunDirError as e:
        _fail(str(e))


# ---------------------------------------------------------------------------------------------- commands
def _run_help(ovr: list[str]) -> None:
    """`rlc run --help`: rlc's template (conf/config.yaml, hydra.help) with rlc's group list and the composed config
    (unresolved, as Hydra prints it). Hydra's own app help formats its group lists by building a config repository
    per group, 121 deep copies of a ConfigStore that holds rlc's schema/ defaults (measured: 7 s CPU, 90 % of the
    command), for the group list that rlc's template replaces anyway."""
    import string

    from hydra import compose
    from omegaconf import OmegaConf, open_dict

    from .compose import hydra_context, with_searchpath
    from .runner.task import config_groups  # registers the template's ${rlc_config_groups:} resolver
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


@app.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True},
             add_help_option=False)
def run(overrides: Annotated[Optional[list[str]], typer.Argument(
        help="Hydra overrides and flags (-m, --cfg job, --help, ...)", autocompletion=_complete_overrides)] = None
        ) -> None:
    """Run one experiment (or a sweep with -m). Everything after `run` is Hydra's command line."""
    argv, conf = _take_config_path(list(overrides or []))
    if conf is not None:  # --config-path DIR: validated and run from DIR, exactly as from rlc's conf/
        import os
        old_conf = os.environ.get("RLC_CONF_DIR")
        os.environ["RLC_CONF_DIR"] = str(conf)
        try:
            return run(argv)
        finally:
            if old_conf is None:
                os.environ.pop("RLC_CONF_DIR", None)
            else:
                os.environ["RLC_CONF_DIR"] = old_conf
    _check_config_name(argv)
    ovr, multirun, runs = _split_argv(argv)
    custom_cp = any(a in ("-cp", "--config-path") or a.startswith("--config-path=") for a in argv)
    if not custom_cp and any(a in ("--help", "-h") for a in argv if a not in ovr):
        return _run_help(ovr)
    if multirun and not runs and any(a.split("=", 1)[0] in ("--cfg", "-c", "--info", "-i") for a in argv):
        _fail("-m (multirun) cannot be combined with --cfg or --info: show one job's config without -m")
    refused: dict[str, str] = {}
    composed: dict = {}
    total = validate_overrides(ovr, multirun, refused, composed) if runs and not custom_cp else 0
    lock = claim_output(ovr, multirun, composed.get("overwrite")) if runs and not custom_cp else None
    if not custom_cp:
        argv = ["--config-path", str(conf_dir()), *argv]
    from .compose import with_searchpath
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
    from .runner import hydra_entry
    old, sys.argv = sys.argv, ["rlc run", *argv]
    from contextlib import nullcontext

    from .runner.progress import SweepProgress
    from .runner.task import FAILED_RUNS, RUN_DIRS, sweep_launch
    n_failed, n_runs = len(FAILED_RUNS), len(RUN_DIRS)
    watch = SweepProgress(sweep_dir, total) if sweep_dir is not None and total > 1 else nullcontext()
    import os

    from .config import REFUSED_ENV, SWEEP_ENV
    if refused:  # the jobs (and the launcher's workers, started now) record these as REFUSED runs
        os.environ[REFUSED_ENV] = json.dumps(refused)
    if multirun and runs:  # one id for the sweep, in every job's meta.json (`rlc ls --where sweep=ID`)
        import uuid
        os.environ[SWEEP_ENV] = uuid.uuid4().hex[:8]
    try:
        from .compose import groups_without_schema
        helping = groups_without_schema() if "--hydra-help" in flags else nullcontext()
        with watch, sweep_launch(multirun, validated=total > 0), helping, _mode_from_flags(ovr, custom_cp):
            hydra_entry()
    except KeyboardInterrupt as e:
        _say_interrupted(RUN_DIRS[n_runs:], sweep_dir)
        raise typer.Exit(code=_interrupt_code(e)) from None
    finally:
        sys.argv = old
        os.environ.pop(REFUSED_ENV, None)
        os.environ.pop(SWEEP_ENV, None)
        if lock is not None:
            lock.release()
    if sweep_dir is not None and sweep_dir.is_dir():
        _closing_table(sweep_dir)
    if len(FAILED_RUNS) > n_failed:  # runs that ended FAILED at a step (named on stderr, docs/outputs.md)
        raise typer.Exit(code=1)


@contextmanager
def _mode_from_flags(ovr: list[str], custom_cp: bool):
    """Hydra composes the whole config once more before a run only to read `hydra.mode` (`Hydra.get_mode`, about a
    third of a short run's start-up). rlc's own conf/ never sets it (tests/test_startup.py checks), so where only
    rlc's config is composed (no --config-path, RLC_CONF_DIR or plugin config directory, no hydra.mode, hydra/ or
    hydra.searchpath override), the mode is the command line's -m or not, which is what Hydra then uses."""
    import os

    from .compose import plugin_dirs
    own = not custom_cp and not os.environ.get("RLC_CONF_DIR") and not plugin_dirs() and \
        not any(o.lstrip("+~").startswith(("hydra.mode", "hydra/", "hydra.searchpath")) for o in ovr)
    if not own:
        yield
        return
    from hydra._internal.hydra import Hydra
    get_mode = Hydra.__dict__["get_mode"]
    Hydra.get_mode = lambda self, config_name, overrides: None
    try:
        yield
    finally:
        Hydra.get_mode = get_mode


def _interrupt_code(e: KeyboardInterrupt) -> int:
    """The exit status after an interrupt the run handled: 128 + the signal, as a shell reports a process that the
    signal ended (130 for Ctrl-C's SIGINT, 143 for SIGTERM; docs/outputs.md, "Guards, readers and signals")."""
    import signal

    from .runner.loop import Terminated
    return 128 + (signal.SIGTERM if isinstance(e, Terminated) else signal.SIGINT)


def _say_interrupted(run_dirs: list[str], sweep_dir: Path | None) -> None:
    """Ctrl-C: what was kept and how to go on (the loop has set meta.json INTERRUPTED, docs/outputs.md)."""
    from .core import layout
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

    from .analysis.runs import find_runs, markup, plain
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


@app.command("list")
def list_options(plain: Annotated[bool, typer.Option("--plain", help="tab-separated lines instead of a table")]
                 = False) -> None:
    """Config groups and their options (built-in and plugged-in), with a one-line description and the source."""
    import yaml
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from .analysis.runs import Damaged, read_yaml
    from .analysis.runs import plain as text
    from .compose import plugin_dirs
    root = conf_dir()
    defaults = {}
    for entry in yaml.safe_load((root / "config.yaml").read_text()).get("defaults", []):
        if isinstance(entry, dict):
            defaults.update(entry)
    rows, unreadable = [], []
    for source, base in [("built-in", root), *[(s, d) for s, d in plugin_dirs()]]:
        for f in sorted(base.rglob("*.yaml")):
            rel = f.relative_to(base).with_suffix("")
            if len(rel.parts) < 2:
                continue
            split = 2 if rel.parts[0] == "hydra" and len(rel.parts) > 2 else 1  # hydra/launcher/NAME
            group, option = "/".join(rel.parts[:split]), "/".join(rel.parts[split:])
            try:  # a regular file of bounded size, UTF-8, YAML (never a FIFO waited on, never a traceback)
                data = read_yaml(base, str(f.relative_to(base)), dict) or {}
            except Damaged as e:
                data = {"description": f"(unreadable: {e.reason})"}
                unreadable.append(f"rlc: cannot read {text(f)}: {e.reason}")
            desc = data.get("description", "") if isinstance(data, dict) else ""
            if isinstance(data, dict) and not desc and isinstance(data.get("experiment"), dict):
                desc = data["experiment"].get("description", "")
            if isinstance(data, dict) and data.get("_target_"):
                desc = f"{desc} (class {data['_target_']})".strip()
            mark = " (default)" if source == "built-in" and defaults.get(group) == option else ""
            rows.append((group, option + mark, desc, source if source == "built-in" else f"{source}: {base}"))
    rows.append(("hydra/launcher", "basic (default), joblib, submitit_local",
                 "serial, parallel local processes, or subprocesses (-m only); submitit_slurm / slurm with the "
                 "[slurm] extra, ray with [ray]", "hydra"))
    if plain:
        for r in rows:
            typer.echo("\t".join(r))
        return _report_unreadable(unreadable)
    t = Table(title="rlc config groups (choose with group=option)")
    for c in ("group", "option", "description", "source"):
        t.add_column(c)
    for r in rows:
        t.add_row(*(escape(c) for c in r))
    Console(width=max(160, Console().width)).print(t)
    _report_unreadable(unreadable)


def _report_unreadable(lines: list[str]) -> None:
    """`rlc list`: each config file it could not read, on stderr, then exit 1 (the readable ones are listed)."""
    for line in lines:
        typer.echo(line, err=True)
    if lines:
        raise typer.Exit(code=1)


@app.command()
def show(run_dir: Annotated[Path, typer.Argument(help="a run directory (runs/<date>/<time>_...)")]) -> None:
    """Summarise one run: status, provenance, headline metrics, per-iteration table, files. A damaged file is named
    in a warning and the rest is shown; a damaged meta.json exits 1 (docs/outputs.md, "Damaged run directories")."""
    from rich.console import Console
    from rich.table import Table

    from .analysis.metrics import print_summary
    from .analysis.runs import Damaged, markup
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


@app.command()
def new(kind: Annotated[str, typer.Argument(help="controller or plant")],
        name: Annotated[str, typer.Argument(help="lower-case identifier, e.g. my_tube")],
        dir: Annotated[Path, typer.Option("--dir", help="the package directory to write into")] = Path("my_rlc"),
        force: Annotated[bool, typer.Option(help="overwrite existing files")] = False) -> None:
    """Scaffold a controller or plant in your package: the class, its yaml and a closed-loop test."""
    from .analysis.runs import plain
    from .scaffold import project_dir, scaffold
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


@app.command()
def bench(steps: Annotated[int, typer.Option(min=1, help="measured steps (>= 500 for the report)")] = 600,
          horizon: Annotated[int, typer.Option(min=1, max=500, help="MPC horizon N (1..500)")] = 20,
          seed: Annotated[int, typer.Option(min=0, help="seed of the random initial state of each episode (both "
                                            "controllers see the same states)")] = 0,
          plant: Annotated[str, typer.Option(help="altitude (2 states) | direct (the 12-state quadrotor, wind)")]
          = "altitude") -> None:
    """Per-step timing of the LC RAMPC step vs a PIQP nominal MPC measured in the same run (writes runs/bench/)."""
    from .tasks.bench import run_bench, run_direct_bench
    if plant not in ("altitude", "direct"):
        typer.echo(f"rlc: invalid option:\n  --plant: expected altitude or direct, got {plant!r}", err=True)
        raise typer.Exit(2)
    (run_bench if plant == "altitude" else run_direct_bench)(steps=steps, horizon=horizon, seed=seed)


def _short(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "-" if v is None else str(v)


def _open_run(path: Path):
    """The one run a command names (analysis.runs.load_run, every file checked): exit 2 if it is no run directory,
    exit 1 with the named damage if its meta.json is damaged (nothing about the run can be trusted)."""
    from .analysis.runs import load_run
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


@app.command("ls")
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
    from .analysis.runs import find_runs, matches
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
    from .analysis.listing import COLUMNS, PLAIN, cell, param_column, record, sort_key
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

    from .analysis.listing import COMPACT, FOLD, WIDE, cell, fit, param_column, shorten
    from .analysis.runs import markup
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


@app.command()
def diff(run_a: Annotated[Path, typer.Argument(help="run directory A")],
         run_b: Annotated[Path, typer.Argument(help="run directory B")]) -> None:
    """The resolved-config keys that differ between two runs, and the headline-metric deltas (B - A). A damaged
    file is named in a warning (its part is left out); a damaged meta.json exits 1."""
    from rich.console import Console
    from rich.table import Table

    from .analysis.runs import config_diff, markup, metric_deltas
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


@app.command()
def tag(run_dir: Annotated[Path, typer.Argument(help="run directory")],
        tags: Annotated[list[str], typer.Argument(help="one or more tags")],
        remove: Annotated[bool, typer.Option("--remove", help="remove the tags instead")] = False) -> None:
    """Add (or remove) tags in a run's meta.json (written atomically)."""
    if not remove:
        _check_tags(tags)
    from .analysis.runs import Damaged, read_json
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
    from .analysis.runs import plain
    from .runner import write_json
    try:
        write_json(run_dir / layout.META, meta)
    except OSError as e:
        typer.echo(f"rlc: cannot write {plain(run_dir / layout.META)}: {e.strerror or e}", err=True)
        raise typer.Exit(code=1) from None


def _run_meta(run_dir: Path) -> dict:
    """A run directory's meta.json for a command that changes or moves the run: exit 2 if `run_dir` is no run
    directory, 1 if its meta.json is damaged."""
    from .analysis.runs import Damaged, plain, read_json
    if not (run_dir / layout.META).is_file():
        _fail(f"{plain(run_dir)} is not a run directory (no meta.json)")
    try:
        return read_json(run_dir, layout.META)
    except Damaged as d:
        typer.echo(f"rlc: {d}", err=True)
        raise typer.Exit(code=1) from None


@app.command()
def note(run_dir: Annotated[Path, typer.Argument(help="run directory")],
         text: Annotated[str, typer.Argument(help="the note (one line)")]) -> None:
    """Append a timestamped note to a run (meta.json `notes`, written atomically; shown by rlc show and by
    rlc ls --wide)."""
    import unicodedata
    from datetime import datetime, timezone

    from .analysis.runs import plain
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


def _runs_to_change(runs: list[Path], verb: str, root: Path | None = None) -> list[Path]:
    """The distinct run directories `rlc rm` or `rlc archive` names, each a real directory (no link) holding a
    meta.json and none of ".", the current directory, its parents, the home or root directory, and, given `root`,
    each strictly inside it (docs/outputs.md, "rm and archive change only idle runs"); exit 2 naming the first that
    is not."""
    from .analysis.runs import plain
    from .runner.rundir import unsafe_reason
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
    from .runner.rundir import RunDir, RunDirError, idle_lock
    locks = []
    for r in runs:
        try:
            locks.append(idle_lock(RunDir(r)))
        except RunDirError as e:
            _fail(str(e))
        stack.callback(locks[-1].release)
    return locks


@app.command()
def archive(runs: Annotated[list[Path], typer.Argument(help="run directories")],
            root: Annotated[Path, typer.Option(help="the runs directory the runs lie in; they move to "
                                               "ROOT/.archive/ (same relative path), which rlc ls skips")]
            = Path("runs")) -> None:
    """Move runs out of the way, into ROOT/.archive/ (rlc ls skips folders whose name starts with a dot; rlc ls
    ROOT/.archive lists them). A live run (its writer holds the lock) is refused."""
    from contextlib import ExitStack

    from .analysis.runs import plain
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


@app.command()
def rm(runs: Annotated[list[Path], typer.Argument(help="run directories")],
       yes: Annotated[bool, typer.Option("--yes", help="really delete (without it rm only lists what it would "
                                         "delete and exits 2)")] = False,
       root: Annotated[Path, typer.Option(help="the runs directory the runs lie in (as for rlc archive); a run "
                                          "outside it is refused")] = Path("runs")) -> None:
    """Delete runs: the files rlc wrote in each run directory, then the directory (each must hold a meta.json and
    lie inside --root: a directory that is not a run is refused, and so is a live run). Files rlc did not write are
    kept and named."""
    from contextlib import ExitStack

    from .analysis.runs import plain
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


def _remove_run(r: Path, lock) -> None:
    """Delete the files rlc wrote in run directory `r` (core/layout.py, .hydra/, rlc.log), then its lock file (held
    until the caller releases it) and the directory once empty; anything else is kept and named on stderr."""
    import errno
    import os

    from .analysis.runs import plain
    from .runner.rundir import RunDir, remove_own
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


@app.command()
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
    from .analysis.metrics import print_summary
    from .config import ConfigError, validate
    from .runner import run_experiment
    from .runner.loop import RunFailed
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
    from .runner.rundir import RunDirError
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
        from .analysis.runs import plain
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

    from .analysis.runs import Damaged, plain, read_yaml
    from .compose import installed_names, installed_searchpath, leaves, looks_importable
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


@app.command()
def view(runs: Annotated[list[Path], typer.Argument(help="run directories (or .rrd files)")],
         web: Annotated[bool, typer.Option("--web", help="serve the web viewer on 127.0.0.1")] = False,
         port: Annotated[int, typer.Option(help="web viewer port")] = 9090,
         grpc_port: Annotated[int, typer.Option(help="gRPC data port")] = 9876,
         renderer: Annotated[str, typer.Option(help="web viewer renderer: auto (webgl without a GPU), webgl or "
                                                    "webgpu")] = "auto",
         separate: Annotated[bool, typer.Option("--separate", help="several runs as separate recordings (one "
                                                                    "at a time) instead of overlaid")] = False) -> None:
    """Open recordings in the Rerun viewer shipped with rerun-sdk. Several runs are overlaid on one timeline: one
    recording with each run under /run<k>, every panel showing that series of each run, named and coloured by run
    (controller / scenario / seed); `--separate` opens them as separate recordings instead. Of several runs, one
    without a usable recording is named in a warning and left out."""
    import os

    from .analysis.runs import plain
    files, bad = [], []
    for r in runs:
        f = r if r.suffix == ".rrd" else r / layout.RECORDING
        why = _recording_problem(f)
        if why is None:
            files.append(str(f))
        else:
            bad.append(plain(why, False) if why.startswith("no recording") else f"{plain(r, False)}: {why}")
    for b in bad if files else bad[:-1]:
        typer.echo(f"rlc: warning: {b}", err=True)
    if not files:
        typer.echo(f"rlc: {bad[-1]}", err=True)
        raise typer.Exit(code=2)
    exe = rerun_binary()
    if exe is None:
        typer.echo("rlc: the `rerun` viewer binary was not found (it ships with rerun-sdk)", err=True)
        raise typer.Exit(code=1)
    if not web and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        typer.echo("rlc: no display (DISPLAY/WAYLAND_DISPLAY unset); use `rlc view ... --web` and open the URL "
                   "in a browser", err=True)
        raise typer.Exit(code=1)
    if len(files) > 1 and not separate:
        files = _overlay(files)
    if web:
        cmd = [exe, "--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port", str(port), "--port", str(grpc_port),
               *files]
        if renderer not in ("auto", "webgl", "webgpu"):
            _fail(f"--renderer: {renderer!r} is not one of auto, webgl, webgpu")
        from .sinks.rrd import web_viewer_url
        typer.echo(f"web viewer: {web_viewer_url(port, grpc_port, renderer)}\n  (bound to 127.0.0.1; from "
                   f"another machine: ssh -L {port}:127.0.0.1:{port} -L {grpc_port}:127.0.0.1:{grpc_port} HOST)")
    else:
        cmd = [exe, *files]
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(exe, cmd)  # become the viewer: signals (Ctrl-C, kill) reach it directly, no orphaned child


def _overlay(files: list[str]) -> list[str]:
    """The runs' recordings overlaid in one recording (sinks/rerun.py `overlay`), written to the temporary folder
    (rlc-view/overlay-<hash of the runs' paths>.rrd, rewritten on every call; the runs are not touched); each run
    named by its recording's name, else its run folder's meta.json (controller / scenario / seed), else its
    folder, and a repeated name gets its folder appended. A recording that cannot be read for it (damaged after its
    header): a warning, and the files are opened as separate recordings."""
    import hashlib
    import tempfile

    from .sinks.rerun import overlay, read_recording_name, recording_name
    labels = []
    for f in files:
        try:
            label = read_recording_name(f)
        except Exception:  # noqa: BLE001 - unreadable: overlay() below says so
            label = None
        meta = Path(f).parent / "meta.json"
        if label is None and meta.is_file():
            m = json.loads(meta.read_text())
            if m.get("controller"):
                label = recording_name(m["controller"], m.get("scenario"), m.get("seed"))
        label = label or Path(f).parent.name
        n = sum(1 for lb in labels if lb == label or lb.startswith(f"{label} ("))
        labels.append(label if n == 0 else f"{label} ({Path(f).parent.name})")
    key = hashlib.sha1("\0".join(str(Path(f).resolve()) for f in files).encode()).hexdigest()[:12]
    out = Path(tempfile.gettempdir()) / "rlc-view" / f"overlay-{key}.rrd"
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        prefixes = overlay(files, labels, out)
    except Exception as e:  # noqa: BLE001 - any reader error: the viewer may still open the files one by one
        typer.echo(f"rlc: warning: the runs could not be overlaid ({str(e).splitlines()[0] if str(e) else e!r}); "
                   "opening them as separate recordings", err=True)
        return files
    for label, pre in prefixes.items():
        typer.echo(f"{pre}: {label}")
    return [str(out)]


def _recording_problem(f: Path) -> str | None:
    """Why `f` is no Rerun recording the viewer can open (None: it is one)."""
    if not f.is_file():
        return f"no recording at {f}"
    try:
        with open(f, "rb") as fh:
            head = fh.read(4)
    except OSError as e:
        return f"{f.name} is damaged: {e.strerror or e}"
    if not head:
        return f"{f.name} is damaged: empty file"
    if not head.startswith(b"RRF"):  # every .rrd file starts with the magic RRF<version>
        return f"{f.name} is damaged: not a Rerun recording (starts with {head!r})"
    return None


def _where_conditions(conds: Optional[list[str]], opt: str = "--where") -> list[str]:
    """The `key=value` conditions of a selecting option; anything else exits 2 naming the option."""
    for cond in conds or []:
        if "=" not in cond or not cond.partition("=")[0].strip():
            _fail(f"{opt}: expected key=value, e.g. controller=lambda_tube (got {cond!r})")
    return list(conds or [])


@app.command()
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

    from .analysis.figures import KINDS, save
    from .analysis.runs import find_runs
    _check_output_file("--out", out, tuple(sorted(f".{s}" for s in FigureCanvasBase.get_supported_filetypes())),
                       mkdir=True)  # figures.save creates missing directories
    if kind not in KINDS:
        typer.echo(f"rlc: --kind must be one of {', '.join(KINDS)} (got {kind!r})", err=True)
        raise typer.Exit(code=2)
    from .analysis.runs import Damaged, matches, plain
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
    from .analysis.figures import duplicate_seeds, load, render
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


@app.command()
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
    from .analysis.compare import Duplicates, compare as build, render, resolve_columns
    keys, cols, fmt, file_fmt = _compare_options(roots, fmt, out, where, group_by, oracle, baseline, columns)
    from .analysis.runs import plain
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


@app.command()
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
    from .analysis import report as rep
    from .analysis.runs import plain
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


@app.command()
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
    from .tasks.reproduce import REGISTRY, all_required_pass, render
    from .tasks.reproduce import reproduce as run_reproduction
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
    from .runner.rundir import RunDirError
    try:
        rows, root = run_reproduction(name, out, seeds, max(1, jobs))
    except (OSError, RunDirError) as e:  # a full or read-only disk while the runs are written
        from .analysis.runs import plain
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


def main() -> None:
    app()


if __name__ == "__main__":
    main()
