"""Each use of Hydra's internal API (hydra-core 1.3.x, pinned in pyproject.toml) checked against Hydra itself, so
that an upgrade that changes what a patch assumes fails here, not in a user's run: the command line's
(rlc_cli/cli/hydra_internals.py) and the sweep's (rlc_cli/runner/task.py: the sweeper's batch check, the basic and
joblib launchers' job functions, loky's reusable pool), one test per patch function. compose.py patches nothing
(the Compose API and the ConfigStore only). A name a function reads from its module or object at call time is in
the co_names of its code (or of a comprehension's code inside it): that is how a patch of the module attribute
reaches it."""
import inspect

import pytest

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


def test_a_run_composition_is_kept_and_hydra_runs_equal_one_takes_it_with_the_mode_override(monkeypatch):
    """`reuse_run_composition`: the Compose API and `Hydra.run` compose through `Hydra.compose_config`, which calls
    `ConfigLoaderImpl.load_configuration(config_name, overrides, run_mode, from_shell, validate_sweep_overrides)`.
    While the patch is entered, the check's composition (Compose API) and `Hydra.run`'s of the same overrides with
    hydra.mode=RUN appended compose once, and the second is what a fresh composition of those overrides gives,
    hydra node included; other overrides compose; the method is Hydra's own again afterwards."""
    from hydra import compose
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra._internal.hydra import Hydra
    from hydra.core.global_hydra import GlobalHydra
    from hydra.types import RunMode
    from omegaconf import OmegaConf
    assert _params(ConfigLoaderImpl.load_configuration) == ["self", "config_name", "overrides", "run_mode",
                                                            "from_shell", "validate_sweep_overrides"]
    assert "load_configuration" in _reads(Hydra.compose_config)
    assert {"getcwd", "environ", "JobRuntime"} <= _reads(ConfigLoaderImpl._load_configuration_impl)
    original, impl, calls = ConfigLoaderImpl.__dict__["load_configuration"], \
        ConfigLoaderImpl._load_configuration_impl, []
    ovr = ["seed=3", "controller.horizon=7"]
    with hydra_context():
        loader = GlobalHydra.instance().config_loader()
        fresh = loader.load_configuration("config", [*ovr, "hydra.mode=RUN"], RunMode.RUN)
        monkeypatch.setattr(ConfigLoaderImpl, "_load_configuration_impl",
                            lambda self, *a, **k: calls.append(1) or impl(self, *a, **k))
        with hi.reuse_run_composition():
            checked = compose(config_name="config", overrides=ovr)  # the check's: the hydra node dropped
            again = loader.load_configuration("config", [*ovr, "hydra.mode=RUN"], RunMode.RUN, from_shell=True)
            other = loader.load_configuration("config", [*ovr, "hydra.mode=RUN"], RunMode.RUN)  # kept once only
        assert ConfigLoaderImpl.__dict__["load_configuration"] is original
    assert len(calls) == 2 and "hydra" not in checked and checked.seed == 3
    assert OmegaConf.to_container(again) == OmegaConf.to_container(fresh) == OmegaConf.to_container(other)
    assert list(again.hydra.overrides.hydra) == ["hydra.mode=RUN"] and str(again.hydra.mode) == "RunMode.RUN"
    assert OmegaConf.is_struct(again) and OmegaConf.is_readonly(again.hydra) == OmegaConf.is_readonly(fresh.hydra)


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


def test_the_batch_check_composes_every_job_and_skip_batch_check_leaves_it_out():
    """runner/task.py's `skip_batch_check`: `BasicSweeper.sweep` calls `validate_batch_is_legal(batch)`, defined on
    the base class `Sweeper` (not overridden by BasicSweeper), which composes every job of the batch
    (`config_loader.load_sweep_config(master_config=, sweep_overrides=)`); while the patch is entered it composes
    nothing, and after it Hydra's own method is back."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.plugins.sweeper import Sweeper

    from rlc_cli.runner import task
    assert "validate_batch_is_legal" in Sweeper.__dict__ and _params(Sweeper.validate_batch_is_legal) == [
        "self", "batch"]
    assert "validate_batch_is_legal" not in BasicSweeper.__dict__
    assert "validate_batch_is_legal" in _reads(BasicSweeper.sweep)
    composed = []

    class Loader:
        def load_sweep_config(self, master_config, sweep_overrides):
            composed.append(sweep_overrides)
    sweeper = BasicSweeper(max_batch_size=None)
    sweeper.hydra_context, sweeper.config = type("Ctx", (), {"config_loader": Loader()})(), object()
    batch = [["seed=0"], ["seed=1"]]
    sweeper.validate_batch_is_legal(batch)
    assert composed == batch
    original = Sweeper.__dict__["validate_batch_is_legal"]
    with task.skip_batch_check():
        sweeper.validate_batch_is_legal(batch)
    assert composed == batch and Sweeper.__dict__["validate_batch_is_legal"] is original


def test_the_basic_launcher_runs_each_job_through_run_job_and_the_guard_stops_it(tmp_path, monkeypatch):
    """`guard_basic_launcher_jobs`: `BasicLauncher.launch` calls the module function `basic_launcher.run_job` for
    each job (read at call time); while the guard is entered that function raises KeyboardInterrupt once the
    sweep's stop file exists, and runs the job before."""
    from hydra._internal.core_plugins import basic_launcher

    from rlc_cli.runner import task
    assert callable(basic_launcher.run_job) and "run_job" in _reads(basic_launcher.BasicLauncher.launch)
    ran = []
    monkeypatch.setattr(basic_launcher, "run_job", lambda *a, **k: ran.append(a) or "ret")
    stop = tmp_path / "interrupted"
    monkeypatch.setenv(task.STOP_ENV, str(stop))
    with task.guard_basic_launcher_jobs():
        assert basic_launcher.run_job(0) == "ret"
        task.request_stop()
        with pytest.raises(KeyboardInterrupt):
            basic_launcher.run_job(1)
    assert ran == [(0,)] and basic_launcher.run_job(2) == "ret"


def test_the_joblib_launcher_hands_execute_job_to_joblib_and_the_guard_replaces_it():
    """`guard_joblib_jobs`: the joblib launcher's `_core.launch` reads the module global `_core.execute_job` and hands
    it to `delayed`; while the guard is entered that global is `guarded_execute_job` (a module-level function, so
    joblib pickles it by reference to the workers), and Hydra's own function after it."""
    import pickle

    from hydra_plugins.hydra_joblib_launcher import _core

    from rlc_cli.runner import task
    assert callable(_core.execute_job) and {"execute_job", "delayed"} <= _reads(_core.launch)
    original = _core.execute_job
    with task.guard_joblib_jobs():
        assert _core.execute_job is task.guarded_execute_job and task._EXECUTE_JOB is original
        assert pickle.loads(pickle.dumps(_core.execute_job)) is task.guarded_execute_job
    assert _core.execute_job is original and task._EXECUTE_JOB is None


def test_loky_keeps_its_reusable_executor_in_the_module_global_that_stop_loky_workers_shuts_down(monkeypatch):
    """`stop_loky_workers`: loky's `get_reusable_executor` stores the pool it reuses in the module global
    `joblib.externals.loky.reusable_executor._executor` (a `global` assignment); that object is shut down."""
    from joblib.externals.loky import reusable_executor as loky

    from rlc_cli.runner import task
    assert "_executor" in vars(loky)
    assert "_executor" in _reads(loky._ReusablePoolExecutor.get_reusable_executor)
    calls = []

    class Pool:
        def shutdown(self, wait):
            calls.append(wait)
    monkeypatch.setattr(loky, "_executor", Pool())
    task.stop_loky_workers(wait=False)
    monkeypatch.setattr(loky, "_executor", None)
    task.stop_loky_workers(wait=True)
    assert calls == [False]


def test_the_basic_sweeper_numbers_its_jobs_in_the_product_of_the_command_lines_order():
    """cli/validate.py's `check_sweep_layout` names every job's directory as the basic sweeper numbers and writes its
    overrides (it is not a patch: a prediction of Hydra's behaviour): `BasicSweeper.split_arguments` returns, in one
    batch, the cartesian product of the overrides in command-line order (the last axis fastest), each job's overrides
    as `key=value` with a sweep's values from `sweep_string_iterator` and a plain override's from
    `get_value_element_as_str`."""
    import itertools

    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser
    lines = ["seed=0,1", "controller=lambda_tube,nominal_mpc", "runner.steps=3", "+tag='a b'"]
    parsed = OverridesParser.create().parse_overrides(lines)
    axes = [[f"{o.get_key_element()}={v}" for v in o.sweep_string_iterator()] if o.is_sweep_override() else
            [f"{o.get_key_element()}={o.get_value_element_as_str()}"] for o in parsed]
    assert BasicSweeper.split_arguments(parsed, None) == [[list(c) for c in itertools.product(*axes)]]
    assert BasicSweeper.split_arguments(parsed, None)[0][1] == ["seed=0", "controller=nominal_mpc", "runner.steps=3",
                                                                "+tag='a b'"]
