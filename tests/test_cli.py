"""`rlc` end to end through Typer's CliRunner (in-process Hydra) and a subprocess."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from rlc_cli.cli import app

SMALL = ["runner.steps=12", "logging.print_summary=false"]


def invoke(*args):
    return CliRunner().invoke(app, list(args))


def test_single_run_writes_a_complete_run_dir(proj):
    r = invoke("run", "controller=robust_tube", "seed=3", *SMALL)
    assert r.exit_code == 0, r.output
    dirs = list((proj / "runs").glob("2*/*"))
    assert len(dirs) == 1
    d = dirs[0]
    assert "controller=robust_tube" in d.name and "seed=3" in d.name
    for f in ("meta.json", "summary.json", "iterations.parquet", "recording.rrd", "design.json",
              ".hydra/config.yaml", ".hydra/overrides.yaml", "steps/iter-0000.parquet"):
        assert (d / f).is_file(), f
    meta = json.loads((d / "meta.json").read_text())
    assert meta["status"] == "COMPLETED" and meta["seed"] == 3 and meta["controller"] == "robust_tube"
    assert meta["packages"]["rerun-sdk"].startswith("0.41")
    assert pq.read_table(d / "steps" / "iter-0000.parquet").num_rows == 12
    # rlc show reads it back
    r = invoke("show", str(d))
    assert r.exit_code == 0, r.output
    assert "COMPLETED" in r.output and "robust_tube" in r.output


def test_horizon_iterations_seed_overrides(proj):
    r = invoke("run", "controller.horizon=30", "runner.iterations=3", "seed=4", "runner.steps=5",
               "logging.print_summary=false", "logging.rerun=false")
    assert r.exit_code == 0, r.output
    d = next((proj / "runs").glob("2*/*"))
    assert sorted(p.name for p in (d / "steps").iterdir()) == [f"iter-000{i}.parquet" for i in range(3)]
    s = json.loads((d / "summary.json").read_text())
    assert s["iterations"] == 3 and s["seed"] == 4 and s["qp_size"][0] == 30 * 1  # the condensed QP: V = (v_0..v_29)


def test_cfg_job_prints_config_and_runs_nothing(proj):
    r = invoke("run", "controller=nominal_mpc", "--cfg", "job")
    assert r.exit_code == 0, r.output
    assert "name: nominal_mpc" in r.output and "quadrotor_altitude" in r.output
    assert not (proj / "runs").exists()


def test_help_lists_config_groups(proj):
    r = invoke("run", "--help")
    assert r.exit_code == 0, r.output
    assert "Configuration groups" in r.output and "lambda_tube" in r.output and "robust_tube" in r.output
    groups = r.output.split("== Configuration groups ==")[1].split("== Config ==")[0]
    assert "controller: adaptive_mpc_shrinking" in groups and "schema/" not in groups  # not the defaults nodes
    config = r.output.split("== Config ==")[1]
    assert "\n  horizon: 20\n" in config and "\nseed: 0\n" in config and "Examples:" in config
    r = invoke("run", "controller.horizon=7", "seed=3", "--help")  # the overrides are composed into the config
    assert r.exit_code == 0 and "\n  horizon: 7\n" in r.output and "\nseed: 3\n" in r.output
    bad = invoke("run", "controller=nosuch", "--help")
    assert bad.exit_code == 2 and "controller/nosuch" in bad.output


@pytest.mark.slow
def test_run_help_is_hydras_own_help_text(capsys):
    """rlc renders `rlc run --help` itself (cli.run._run_help: Hydra's app help costs 7 s CPU formatting group lists
    that rlc's template replaces); the text is Hydra's, byte for byte."""
    from rlc_cli.compose import conf_dir
    from rlc_cli.runner import hydra_entry
    ours = invoke("run", "--help").output
    old, sys.argv = sys.argv, ["rlc run", "--config-path", str(conf_dir()), "--help"]
    try:
        with pytest.raises(SystemExit):
            hydra_entry()
    finally:
        sys.argv = old
    assert capsys.readouterr().out == ours


@pytest.mark.parametrize("args,field", [
    (["controller.horizn=3"], "controller.horizn"),
    (["controller.horizon=abc"], "controller.horizon"),
    (["controller.horizon=0"], "controller.horizon"),
    (["plant.mass=0.5"], "plant.mass"),
    (["controller=nosuch"], "controller/nosuch"),
    (["plant.disturbance=gaussian"], "plant.disturbance"),
    (["-m", "controller.lam=0.6,1.5"], "controller.lam: Input should be less than 1"),
    (["-m", "seed=0,1,-2"], "seed: Input should be greater than or equal to 0 (got -2)"),
    (["-m", "controller=nominal_mpc,robust_tube", "controller.adapt=true"], "controller.adapt"),
    (["-m", "--cfg", "job"], "cannot be combined"),
])
def test_bad_override_exits_2_names_the_field_and_writes_nothing(proj, args, field):
    r = invoke("run", *args)
    assert r.exit_code == 2, r.output
    assert field in r.output
    assert not (proj / "runs").exists()


@pytest.mark.parametrize(("typo", "meant"), [("controller.horzon=3", "controller.horizon"),
                                             ("runner.step=3", "runner.steps"),
                                             ("contrler.horizon=3", "controller.horizon")])
def test_key_typo_suggests_the_key(proj, typo, meant):
    r = invoke("run", typo)
    assert r.exit_code == 2 and f"did you mean {meant}?" in r.output, r.output
    assert "+" + typo not in r.output  # not Hydra's advice to append an unknown key (pydantic refuses it)


def test_list_describes_every_option(proj):
    r = invoke("list")
    assert r.exit_code == 0, r.output
    for opt in ("lambda_tube", "robust_tube", "nominal_mpc", "quadrotor_altitude", "set_membership", "mass_drop"):
        assert opt in r.output


def test_completion_through_typer(proj):
    env = {**os.environ, "_RLC_COMPLETE": "complete_bash", "COMP_WORDS": "rlc run controller=", "COMP_CWORD": "2"}
    # Typer's completion entry point names the program from argv[0]: the installed script where there is one (one
    # process: the interpreter's run was thrown away whenever the script exists)
    rlc = Path(sys.executable).with_name("rlc")
    cmd = [str(rlc)] if rlc.exists() else [sys.executable, "-c", "from rlc_cli.cli import main; main()"]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
    assert "controller=lambda_tube" in out.stdout and "controller=nominal_mpc" in out.stdout, out.stdout + out.stderr
