"""Each use of Hydra's internal API (hydra-core 1.3.x, pinned in pyproject.toml) checked against Hydra itself, so
that an upgrade that changes what a patch assumes fails here, not in a user's run: the command line's
(rlc_cli/cli/hydra_internals.py) and the sweep's (rlc_cli/runner/task.py: the sweeper's batch check, the basic and
joblib launchers' job functions). A name a function reads from its module or object at call time is in the co_names
of its code (or of a comprehension's code inside it): that is how a patch of the module attribute reaches it."""
import inspect

from rlc_cli.cli import hydra_internals as hi
from rlc_cli.compose import SCHEMA_GROUP, hydra_context


def _params(f) -> list[str]:
    return list(inspect.signature(f).parameters)


def _reads(f) -> set[str]:
    """The global and attribute names `f` reads, its nested code (a generator expression, a lambda) included."""
    names, todo = set(), [f.__code__]
    while todo:
        code = todo.pop()
        names |= set(code.co_names)
        todo += [c for c in code.co_consts if inspect.iscode(c)]
    return names


def test_get_mode_is_what_hydra_asks_for_the_mode_and_none_means_the_command_line():
    """`mode_from_command_line`: `_run_hydra` asks `hydra.get_mode(config_name=, overrides=)`; `_run_app` reads None
    as "the command line decides" and adds hydra.mode=RUN or MULTIRUN to the overrides."""
    from hydra._internal import utils
    from hydra._internal.hydra import Hydra
    assert "get_mode" in Hydra.__dict__ and _params(Hydra.get_mode) == ["self", "config_name", "overrides"]
    assert "get_mode" in _reads(utils._run_hydra)
    assert _params(utils._run_app) == ["run", "multirun", "mode", "hydra", "config_name", "task_function",
                                       "overrides"]
    calls = []

    class FakeHydra:
        def run(self, config_name, task_function, overrides):
            calls.append(("run", list(overrides)))

        def multirun(self, config_name, task_function, overrides):
            calls.append(("multirun", list(overrides)))
    for run, multirun in ((True, False), (False, True)):
        utils._run_app(run=run, multirun=multirun, mode=None, hydra=FakeHydra(), config_name="config",
                       task_function=None, overrides=["seed=1"])
    assert calls == [("run", ["seed=1", "hydra.mode=RUN"]), ("multirun", ["seed=1", "hydra.mode=MULTIRUN"])]
    original = Hydra.__dict__["get_mode"]
    with hi.mode_from_command_line():
        assert Hydra.get_mode(object(), config_name="config", overrides=["-m"]) is None
    assert Hydra.__dict__["get_mode"] is original


def test_format_config_groups_is_the_help_listing_and_reads_the_config_store():
    """`groups_without_schema`: `Hydra.get_help` lists groups through `format_config_groups(predicate)`, which sees
    the groups of `ConfigStore.instance().repo`: without rlc's schema/ nodes while the patch is entered."""
    from hydra._internal.hydra import Hydra
    from hydra.core.config_store import ConfigStore
    from hydra.core.global_hydra import GlobalHydra
    assert _params(Hydra.format_config_groups) == ["self", "predicate", "compact"]
    assert "format_config_groups" in _reads(Hydra.get_help)
    original = Hydra.format_config_groups
    with hydra_context():
        assert isinstance(ConfigStore.instance().repo, dict) and SCHEMA_GROUP in ConfigStore.instance().repo
        hydra = GlobalHydra.instance().hydra
        schema = lambda g: g.startswith(SCHEMA_GROUP + "/")  # noqa: E731
        assert f"{SCHEMA_GROUP}/controller: " in hydra.format_config_groups(schema)
        with hi.groups_without_schema():
            assert hydra.format_config_groups(schema) == ""
            assert "controller: " in hydra.format_config_groups(lambda g: g == "controller")
        assert SCHEMA_GROUP in ConfigStore.instance().repo
    assert Hydra.format_config_groups is original


def test_bash_completion_query_completes_an_override():
    """`complete`: `BashCompletion._query(config_name, line)` answers the options of a group."""
    from hydra._internal.core_plugins.bash_completion import BashCompletion
    assert _params(BashCompletion._query) == ["self", "config_name", "line"]
    got = hi.complete([], "controller=")
    assert "controller=lambda_tube" in got and "controller=nominal_mpc" in got


def test_the_sweeps_patches_reach_the_sweeper_and_the_launchers():
    """runner/task.py's `sweep_launch` replaces `Sweeper.validate_batch_is_legal` on the base class (the basic
    sweeper calls it and does not override it); `_stop_on_interrupt` replaces the module functions the basic
    launcher (`basic_launcher.run_job`) and the joblib launcher (`_core.execute_job`) run each job through."""
    from hydra._internal.core_plugins import basic_launcher
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.plugins.sweeper import Sweeper
    from hydra_plugins.hydra_joblib_launcher import _core
    assert "validate_batch_is_legal" in Sweeper.__dict__ and _params(Sweeper.validate_batch_is_legal) == [
        "self", "batch"]
    assert "validate_batch_is_legal" not in BasicSweeper.__dict__
    assert "validate_batch_is_legal" in _reads(BasicSweeper.sweep)
    assert callable(basic_launcher.run_job) and "run_job" in _reads(basic_launcher.BasicLauncher.launch)
    assert callable(_core.execute_job) and "execute_job" in _reads(_core.launch)
