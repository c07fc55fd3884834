"""`rlc run`'s check before Hydra runs (and so before any run directory exists): every job of the command line is
composed with the Compose API and validated with pydantic; a typo, a bad value or an impossible combination exits
with code 2 and a message that names the field. A sweep is expanded as Hydra's basic sweeper expands it
(`expand_jobs`), and its launcher settings and job directories are checked (`check_sweep_layout`)."""

from __future__ import annotations

import itertools
import math
import sys
from pathlib import Path

import typer

from ..compose import conf_dir, hydra_context
from .common import _fail, _override_values


MAX_VALIDATED_JOBS = 64  # compositions a sweep's check makes before it takes each value once


MAX_VALIDATED_PATCHES = 4096  # value combinations patched into each composition, likewise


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
                       composed: dict | None = None, hand_over: bool = False) -> int:
    """Compose and validate every job (returns their number); raises typer.Exit(2) with a message naming the
    field. A sweep's check says which job it is at (it builds every distinct offline design).

    In a sweep, a job the preflight refuses for a measured reason (`config.Refused`: an infeasible design, X0's
    vertices in 12 dimensions) is no error: it is named in a warning and added to `refused` ({preflight_key:
    reason}); its job then records a REFUSED run (runner.task). A sweep whose every job is refused exits 2.
    `composed`, if given, receives the validated `runner.overwrite` of the (last) job, which `claim_output` needs.
    `hand_over`: every checked config's RunConfig and the plants the preflight built are kept for the Hydra jobs
    of this `rlc run` (runner.task.CHECKED, "the checked jobs"), which then take them instead of validating and
    building again."""
    import copy

    from ..compose import compose_data
    _refuse_job_chdir(overrides)
    try:
        jobs, total = expand_jobs(overrides, multirun)
    except Exception as e:  # noqa: BLE001 - override grammar errors
        _fail(f"bad override: {e}")
    check = _JobCheck(multirun, refused, composed, hand_over, total, sum(len(p) for _, p in jobs))
    with hydra_context():
        if multirun:
            check_sweep_layout(overrides, total)
        for job, patches in jobs:
            try:
                base = compose_data(job)
            except Exception as e:  # noqa: BLE001 - Hydra composition errors: typos, unknown options
                _fail_composition(e, job)
            for patch in patches:
                data = copy.deepcopy(base)
                for key_, v in patch.items():
                    _patch(data, key_, v)
                check.job(data, job, patch)
    return check.finish()


class _JobCheck:
    """validate_overrides' state over the jobs of one command line: the preflight keys checked and refused, the
    offline designs computed (cached only once everything is valid), the progress line."""

    def __init__(self, multirun: bool, refused: dict | None, composed: dict | None, hand_over: bool, total: int,
                 checks: int):
        self.multirun, self.composed, self.total, self.checks = multirun, composed, total, checks
        self.refused: dict[str, str] = {} if refused is None else refused
        self.checked: set[str] = set()  # preflight depends on plant, uncertainty, controller, scenario, tube_states
        self.pending: dict = {}
        self.n_refused = self.jn = 0
        self.tell, self.tty = multirun and total > 1, sys.stderr.isatty()
        self.cover = f"; {checks} configurations hold every value of every axis" if checks < total else ""
        self.hand_over, self.handing = hand_over, False

    def job(self, data: dict, job: list[str], patch: dict) -> None:
        """Validate one composed config and run its preflight (once per preflight key)."""
        from ..config import ConfigError, Refused, preflight_key, validate
        self.jn += 1
        if self.tell and (self.tty or self.jn == 1):
            typer.echo(("\r\033[2K" if self.tty else "") + f"rlc: checking {self.total} jobs before any runs "
                       f"(offline designs included{self.cover})" + (f": {self.jn}/{self.checks}" if self.tty else ""),
                       err=True, nl=not self.tty)
        built: dict = {}
        try:
            rc = validate(data)
            if self.composed is not None:
                self.composed["overwrite"] = bool(rc.runner.overwrite)
            key = preflight_key(rc)
            if key in self.refused:
                self.n_refused += 1
            elif key not in self.checked:
                from ..runner import preflight  # the runner (solvers, designs) only for a valid config
                for w in preflight(rc, self.pending, built):
                    typer.echo(f"rlc: warning: {w}" + (_job_label(job, patch) if self.multirun else ""), err=True)
                self.checked.add(key)
        except Refused as e:
            if not self.multirun:
                _fail(str(e))
            reason = str(e).removeprefix("invalid config:").strip()
            self.refused[key] = reason
            self.n_refused += 1
            built.clear()  # a REFUSED job flies nothing
            typer.echo(("\r\033[2K" if self.tty else "") + f"rlc: warning: refused, recorded as a REFUSED job: "
                       f"{reason}{_job_label(job, patch)}", err=True)
        except ConfigError as e:
            _fail(f"{e}{_job_label(job, patch) if self.multirun else ''}")
        if self.hand_over:
            from ..runner import task  # imported with the runner, once a config is valid
            if not self.handing:  # what an earlier `rlc run` of this process left (its check failed) is dropped
                task.CHECKED.clear()
                self.handing = True
            task.hand_over(data, rc, built.get("plant"))

    def finish(self) -> int:
        """Write the offline designs computed, refuse a sweep of refused jobs only; the number of jobs."""
        try:
            if self.pending:
                from ..runner import write_pending
                write_pending(self.pending)
        except OSError as e:  # an unwritable runner.cache_dir: nothing has run yet
            from ..runner.rundir import RunDirUnwritable
            _fail(str(RunDirUnwritable(Path(next(iter(self.pending))).parent, e, what="runner.cache_dir")))
        if self.n_refused and self.n_refused == self.checks:
            _fail(f"every job of the sweep is refused: {next(iter(self.refused.values()))}")
        if self.tell:
            typer.echo(("\r\033[2K" if self.tty else "") + f"rlc: {self.total} jobs valid" +
                       (f" ({self.cover[2:]})" if self.cover else "") +
                       (f" ({self.n_refused} of them refused, recorded as REFUSED)" if self.n_refused else ""),
                       err=True)
        return self.total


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

    from ..compose import with_searchpath
    from ..runner import task  # registers the rlc_suffix resolver the default subdir uses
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
    from ..compose import compose_data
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
