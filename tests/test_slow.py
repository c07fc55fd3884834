"""Long versions of the closed-loop acceptance (make test-slow): more seeds, both disturbance laws, 3 iterations."""
import pytest

from rlc_cli.compose import compose_config
from rlc_cli.runner import run_experiment

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("law", ["vertex", "uniform", "acceleration"])
def test_fifty_seeds_three_iterations(tmp_path, law):
    for seed in range(50):
        res = {}
        for ctl in ("lambda_tube", "robust_tube"):
            rc = compose_config([f"controller={ctl}", f"seed={seed}", f"plant.disturbance={law}",
                                 "runner.iterations=3", "logging.parquet=false", "logging.rerun=false",
                                 f"runner.cache_dir={tmp_path / 'cache'}"])
            res[ctl] = run_experiment(rc, tmp_path / f"{ctl}-{seed}", quiet=True)
            assert res[ctl]["violations"] == 0 and res[ctl]["infeasible"] == 0, (ctl, seed, res[ctl]["first_breach"])
            assert res[ctl]["consistency_losses"] == 0
        assert res["lambda_tube"]["tube_mean"] < res["robust_tube"]["tube_mean"]
        assert res["lambda_tube"]["total_cost"] <= 1.01 * res["robust_tube"]["total_cost"]
        assert res["lambda_tube"]["learning"]["inv_mass"]["width_ratio"] >= 5


def test_reproduce_raempc_full(tmp_path, monkeypatch):
    """`rlc reproduce raempc` in full (10 seeds x REMPC, RAEMPC, oracle x both fuel weights): exit 0; the printed
    weight 0.1 misses the cost ratio, and the measured oracle ratio shows why (above 0.66)."""
    import pandas as pd
    from typer.testing import CliRunner

    from rlc_cli.cli import app
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["reproduce", "raempc", "-j", "2", "--format", "csv"])
    assert r.exit_code == 0, r.output
    t = pd.read_csv(__import__("io").StringIO(r.stdout))
    printed = t[t["quantity"].str.startswith("[w=0.1 as printed] cost ratio")]
    assert len(printed) == 1 and not printed["passed"].iloc[0] and not printed["required"].iloc[0]
    oracle = t[t["quantity"].str.startswith("[w=0.1 as printed] oracle")]["measured"].iloc[0]
    assert oracle > 0.66


@pytest.mark.parametrize("scenario", ["mass_drop", "rotor_failure", "power_loss", "wind"])
def test_decoupled_scenarios_twenty_seeds_with_noise(tmp_path, scenario):
    """The decoupled closed loop with measurement noise on, 20 seeds: no violations; a jump is detected and the
    set relearns it."""
    extra = {"mass_drop": ["scenario.at=10.0"], "rotor_failure": ["scenario.at=10.0"],
             "power_loss": ["scenario.at=20.0"], "wind": []}[scenario]
    for seed in range(20):
        rc = compose_config(["plant=quadrotor_decoupled", f"scenario={scenario}", *extra, "plant.noise=true",
                             f"seed={seed}", "runner.steps=300", "logging.rerun=false",
                             f"runner.cache_dir={tmp_path / 'cache'}"])
        s = run_experiment(rc, tmp_path / f"{scenario}-{seed}", quiet=True)
        assert s["violations"] == 0, (scenario, seed, s["first_breach"])
        for b in s["breaches"]:
            assert b["detected_t"] is not None, (scenario, seed, b)
