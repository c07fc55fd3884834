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
        assert res["lambda_tube"]["width_ratio"] >= 5
