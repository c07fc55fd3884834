"""The command line's uses of Hydra's internal API (pyproject.toml pins hydra-core 1.3.x, `>=1.3.8,<1.4`), one
function each, named for what it works around; tests/test_hydra_internals.py checks that Hydra still behaves as each
one assumes, so a Hydra upgrade that changes it fails there. (The sweep's own patches, of the basic sweeper and the
launchers, are in runner/task.py; that test file checks them too.)"""

from __future__ import annotations

from contextlib import contextmanager

from ..compose import SCHEMA_GROUP, hydra_context


@contextmanager
def mode_from_command_line():
    """Hydra patch, hydra-core 1.3.x: `hydra._internal.hydra.Hydra.get_mode` composes the whole config once more
    before a run (in MULTIRUN mode, sweep overrides unchecked) only to read `hydra.mode`, about a third of a short
    run's start-up. While this is entered it returns None, which `hydra._internal.utils._run_app` reads as "no mode
    configured": the command line's -m decides, and it adds `hydra.mode=RUN` (or MULTIRUN) to the overrides. Exact
    only for a config that sets no hydra.mode (run.py's `_mode_from_flags` decides when)."""
    from hydra._internal.hydra import Hydra
    get_mode = Hydra.__dict__["get_mode"]
    Hydra.get_mode = lambda self, config_name, overrides: None
    try:
        yield
    finally:
        Hydra.get_mode = get_mode


@contextmanager
def reuse_run_composition():
    """Hydra patch, hydra-core 1.3.x: `hydra._internal.config_loader_impl.ConfigLoaderImpl.load_configuration`
    composes a config (with its hydra node) from the config name, the overrides, the run mode and the loader's
    search path, reading the working directory, the environment (`hydra.job.env_copy`) and, where the config names
    no `hydra.job.name`, Hydra's job runtime; `from_shell` only words its errors. `rlc run`'s check composes the job
    through the Compose API (which then drops the hydra node from what it returns), and `Hydra.run` composes the same
    job again before the task function (runner/task.py, "the checked jobs"), about 0.08 s CPU, with one override
    more: the `hydra.mode=RUN` that `_run_app` appends where no mode is configured (`mode_from_command_line`).
    While this is entered, a RUN-mode composition is kept, a deep copy, under all of those inputs; a later call with
    equal inputs, or with equal inputs and that one override appended, takes the kept copy (once; the override then
    applied to it as Hydra applies a config override and listed in `hydra.overrides.hydra`) instead of composing
    again; any other call composes. Enter it around one run's check and launch only (run.py), in which nothing
    changes the config files or the ConfigStore."""
    import copy

    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.core.utils import JobRuntime
    from hydra.types import RunMode
    load = ConfigLoaderImpl.__dict__["load_configuration"]
    kept: dict = {}
    mode = "hydra.mode=RUN"

    def load_configuration(self, config_name, overrides, run_mode, from_shell=True, validate_sweep_overrides=True):
        if run_mode != RunMode.RUN:
            return load(self, config_name, overrides, run_mode, from_shell, validate_sweep_overrides)
        name = JobRuntime().get("name")
        for given, extra in ((list(overrides), []), (list(overrides)[:-1], list(overrides)[-1:])):
            key = _composition_key(self, config_name, given, validate_sweep_overrides)
            if extra in ([], [mode]) and key in kept and kept[key][1] in (None, name):
                cfg = kept.pop(key)[0]
                for o in OverridesParser.create().parse_overrides(extra):
                    ConfigLoaderImpl._apply_overrides_to_config([o], cfg)
                    cfg.hydra.overrides.hydra.append(o.input_line)
                return cfg
        cfg = load(self, config_name, overrides, run_mode, from_shell, validate_sweep_overrides)
        # a job name equal to the runtime's may be the runtime's (the config names none): reused under that name only
        key = _composition_key(self, config_name, list(overrides), validate_sweep_overrides)
        kept[key] = (copy.deepcopy(cfg), name if cfg.hydra.job.name == name else None)
        return cfg
    ConfigLoaderImpl.load_configuration = load_configuration
    try:
        yield
    finally:
        ConfigLoaderImpl.load_configuration = load


def _composition_key(loader, config_name, overrides: list[str], validate_sweep_overrides: bool) -> tuple:
    """What a RUN-mode composition of `reuse_run_composition` depends on besides the config files and the store."""
    import os
    return (config_name, tuple(overrides), validate_sweep_overrides, os.getcwd(), tuple(sorted(os.environ.items())),
            tuple((e.provider, e.path) for e in loader.config_search_path.get_path()))


@contextmanager
def groups_without_schema():
    """Hydra patch, hydra-core 1.3.x: `hydra._internal.hydra.Hydra.format_config_groups` (which `Hydra.get_help`
    calls for `--hydra-help`) lists config groups by building a config repository per group, each a deep copy of
    the ConfigStore; with rlc's schema/ defaults nodes in it that is 4.5 s CPU for `rlc run --hydra-help` (1.3 s
    without). While this is entered the listing leaves the schema/ nodes out of `ConfigStore.instance().repo` (they
    are not options anyone picks); the composition before it has used them. The help text is unchanged
    (tests/test_compare_ls.py)."""
    from hydra._internal.hydra import Hydra
    from hydra.core.config_store import ConfigStore
    original = Hydra.format_config_groups

    def listing(self, predicate, compact=True):
        repo = ConfigStore.instance().repo
        saved = repo.pop(SCHEMA_GROUP, None)
        try:
            return original(self, predicate, compact)
        finally:
            if saved is not None:
                repo[SCHEMA_GROUP] = saved
    Hydra.format_config_groups = listing
    try:
        yield
    finally:
        Hydra.format_config_groups = original


def complete(words: list[str], incomplete: str) -> list[str]:
    """Hydra's own completions of the override `incomplete` after `words` (hydra-core 1.3.x private API:
    `hydra._internal.core_plugins.bash_completion.BashCompletion._query(config_name, line)`, which Hydra's
    `--shell-completion` script calls; rlc's shell completion is Typer's, and asks Hydra through it)."""
    from hydra._internal.core_plugins.bash_completion import BashCompletion
    from hydra.core.global_hydra import GlobalHydra
    with hydra_context():
        return BashCompletion(GlobalHydra.instance().config_loader())._query(
            config_name="config", line=" ".join([*words, incomplete]))
