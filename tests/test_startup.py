"""Start-up stays cheap (issue 19): composing and validating a config, `rlc --help`, `rlc ls` and a rejected override
import no solver, optimiser, dataframe, parquet, plotting or viewer module; the built-in modules import those inside
the functions that use them. A structural check in a fresh interpreter, not a timing (benchmarks/bench_startup.py
measures the time)."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

HEAVY = ("cvxpy", "scipy.optimize", "scipy.linalg", "scipy.sparse", "casadi", "piqp", "daqp", "clarabel", "pandas",
         "pyarrow", "matplotlib", "rerun")


def _loaded_after(body: str, tmp_path) -> dict:
    """Run `body` in a fresh interpreter; return {"heavy": [heavy modules in sys.modules at exit], "exit": code}."""
    script = ("import json, sys\ncode = 0\ntry:\n" + textwrap.indent(textwrap.dedent(body).strip(), "    ")
              + "\nexcept SystemExit as e:\n    code = e.code if isinstance(e.code, int) else 1\n"
              + f"heavy = sorted(m for m in {HEAVY!r} if m in sys.modules)\n"
              + 'print("\\n" + json.dumps({"heavy": heavy, "exit": code}))\n')
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_register_defaults_and_validation_import_no_heavy_module(tmp_path):
    got = _loaded_after("""
        import rlc_cli.config, rlc_cli.compose
        rlc_cli.compose.register_defaults()
        from rlc_cli.config import ConfigError, validate
        from rlc_cli.compose import compose_data, hydra_context
        with hydra_context():
            data = compose_data(["controller.horizon=abc"])
        try:
            validate(data)
        except ConfigError as e:
            assert "controller.horizon" in str(e), str(e)
        else:
            raise AssertionError("horizon=abc validated")
        validate(data | {"controller": data["controller"] | {"horizon": 7}})
    """, tmp_path)
    assert got["heavy"] == []


@pytest.mark.parametrize("argv, code", [
    (["--help"], 0),
    (["ls", "runs"], 0),
    (["run", "controller.horizon=abc"], 2),
    (["run", "controller.horzon=3"], 2),
])
def test_cli_start_imports_no_heavy_module(tmp_path, argv, code):
    (tmp_path / "runs").mkdir()
    got = _loaded_after(f"""
        from rlc_cli.cli import main
        sys.argv = ["rlc", *{argv!r}]
        main()
    """, tmp_path)
    assert (got["exit"], got["heavy"]) == (code, [])


def test_the_guard_sees_a_lazy_import_once_it_runs(tmp_path):
    """The check is not vacuous: the first LP of a Polytope imports scipy.optimize, inside the method."""
    got = _loaded_after("""
        from rlc_cli.core.polytope import Polytope
        before = "scipy.optimize" in sys.modules
        assert not Polytope.box([-1.0, -1.0], [1.0, 1.0]).is_empty()
        assert not before
    """, tmp_path)
    assert "scipy.optimize" in got["heavy"]


def _count_work(monkeypatch) -> dict:
    """Counters of what `rlc run` does per job, filled while the test runs: Hydra compositions asked for
    (`Hydra.compose_config`, the Compose API's and `Hydra.run`'s) and made (`ConfigLoaderImpl.
    _load_configuration_impl`: one asked for may take a kept one, cli.hydra_internals.reuse_run_composition),
    validations (`RunConfig.model_validate`) and plant builds (`runner.build.build_scenario`, which every build of a
    plant calls first)."""
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra._internal.hydra import Hydra

    from rlc_cli.config import RunConfig
    from rlc_cli.runner import build
    calls = {"compose": [], "composed": 0, "validate": 0, "plant": 0}
    compose, model_validate, build_scenario = Hydra.compose_config, RunConfig.model_validate.__func__, \
        build.build_scenario

    def counted(key, f):
        def g(*a, **k):
            calls[key] += 1
            return f(*a, **k)
        return g
    monkeypatch.setattr(ConfigLoaderImpl, "_load_configuration_impl",
                        counted("composed", ConfigLoaderImpl._load_configuration_impl))
    monkeypatch.setattr(Hydra, "compose_config", lambda self, *a, **k: calls["compose"].append(k.get("run_mode"))
                        or compose(self, *a, **k))
    monkeypatch.setattr(RunConfig, "model_validate", classmethod(counted("validate", model_validate)))
    monkeypatch.setattr(build, "build_scenario", counted("plant", build_scenario))
    return calls


def test_a_single_run_composes_once_validates_once_builds_its_plant_once_and_rlc_conf_sets_no_hydra_mode(
        tmp_path, monkeypatch):
    """`rlc run` asks for two compositions, one to validate (cli.validate_overrides, whose runner.overwrite
    claim_output reuses) and Hydra's for the job (Hydra composes the task function's config itself: runner/task.py,
    "the checked jobs"), and makes one: Hydra's takes the check's (cli.hydra_internals.reuse_run_composition,
    where only rlc's own config is composed). The job takes the check's RunConfig and the plant its preflight built,
    so it is validated once and its plant built once. Hydra's extra composition that only reads hydra.mode is
    skipped where rlc's own conf/ is composed (cli.run._mode_from_flags), which is exact only while that conf/ sets
    no hydra.mode: checked here. The .hydra/ files of the job are those of two compositions (test_hydra_internals:
    the kept composition equals a fresh one)."""
    from hydra import compose, initialize_config_dir
    from typer.testing import CliRunner

    from rlc_cli.cli import app
    from rlc_cli.compose import conf_dir, register_defaults
    from rlc_cli.runner import task
    register_defaults()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        for ovr in ([], ["hydra/launcher=joblib"], ["hydra/launcher=submitit_local"]):
            cfg = compose(config_name="config", overrides=ovr, return_hydra_config=True)
            assert cfg.hydra.mode is None, ovr
    calls = _count_work(monkeypatch)
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["run", "runner.steps=2", "logging.rerun=false", f"hydra.run.dir={tmp_path / 'a'}"])
    assert r.exit_code == 0, r.output
    assert (len(calls["compose"]), calls["composed"], calls["validate"], calls["plant"]) == (2, 1, 1, 1), calls
    assert (tmp_path / "a" / "summary.json").is_file() and task.CHECKED == {}
    calls.update(compose=[], composed=0, validate=0, plant=0)  # a hydra.mode override: Hydra reads the mode itself
    r = CliRunner().invoke(app, ["run", "runner.steps=2", "logging.rerun=false", "hydra.mode=RUN",  # (its third
                                 f"hydra.run.dir={tmp_path / 'b'}"])  # composition), none is reused
    assert r.exit_code == 0, r.output
    assert (len(calls["compose"]), calls["composed"], calls["validate"], calls["plant"]) == (3, 3, 1, 1), calls
    assert (tmp_path / "b" / "summary.json").is_file()


def test_a_sweeps_jobs_are_validated_once_and_each_plant_built_once(tmp_path, monkeypatch):
    """A sweep on the basic launcher (jobs in this process): every job is validated once (by the check, which hands
    its RunConfig over) and its plant built once (two seeds share one preflight: the first job takes the plant the
    preflight built, the second builds its own); a refused job is recorded REFUSED from the check's RunConfig."""
    import json

    from typer.testing import CliRunner

    from rlc_cli.cli import app
    calls = _count_work(monkeypatch)
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["run", "-m", "runner.steps=2", "logging.rerun=false", "seed=0,1",
                                 "controller=lambda_tube,homothetic_tube", "plant=quadrotor", "scenario=none",
                                 f"hydra.sweep.dir={tmp_path / 's'}"])
    assert r.exit_code == 0, r.output
    status = {p.name.split("_")[0]: json.loads((p / "meta.json").read_text())["status"]
              for p in (tmp_path / "s").iterdir() if p.is_dir()}
    assert status == {"0": "COMPLETED", "1": "REFUSED", "2": "COMPLETED", "3": "REFUSED"}, status
    assert (calls["validate"], calls["plant"]) == (4, 3), calls  # plants: 2 preflights + the second seed's own


def test_rlc_run_starts_without_the_cyclic_collector_and_its_job_collects(tmp_path):
    """cli.app.main: `rlc run` checks its job with the cyclic garbage collector off; the job turns it on (the
    start-up's objects frozen) before it builds and flies (runner.task.collect_from_here), and the command ends with
    the heap frozen. In-process callers of the app (tests, notebooks) are left as they were."""
    script = textwrap.dedent(f"""
        import gc, json, sys
        from rlc_cli.cli import main, run
        from rlc_cli.runner import loop
        seen = {{}}
        def spy(key, f):
            def g(*a, **k):
                seen[key] = gc.isenabled()
                return f(*a, **k)
            return g
        run.validate_overrides = spy("check", run.validate_overrides)
        loop._build, loop._loop = spy("build", loop._build), spy("loop", loop._loop)
        sys.argv = ["rlc", "run", "runner.steps=2", "logging.rerun=false", "hydra.run.dir={tmp_path / 'r'}"]
        try:
            main()
        except SystemExit as e:
            seen["exit"] = e.code
        print(json.dumps({{**seen, "enabled": gc.isenabled(), "frozen": gc.get_freeze_count() > 0}}))
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got == {"check": False, "build": True, "loop": True, "exit": 0, "enabled": True, "frozen": True}, got
