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
