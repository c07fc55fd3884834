"""Closed loop on the altitude model, disturbances at the vertices of W (issue acceptance): seeds 0-9 in make
test-slow, 0-1 in the default suite (the same checks on every seed: each assertion is about one seed's run, the
seeds differ only in the sequence of W's vertices drawn; each run costs about 1 s CPU)."""
import numpy as np
import pytest

from rlc_cli.runner import run_experiment



@pytest.fixture(scope="module", params=[2, pytest.param(10, marks=pytest.mark.slow)], ids=lambda n: f"{n}seeds")
def results(tmp_path_factory, request):
    from rlc_cli.compose import compose_config
    cache = tmp_path_factory.mktemp("cache")
    out = {}
    for ctl in ("lambda_tube", "robust_tube"):
        for seed in range(request.param):
            rc = compose_config([f"controller={ctl}", f"seed={seed}", "plant.disturbance=vertex",
                                 "logging.parquet=false", "logging.rerun=false", f"runner.cache_dir={cache}"])
            rows = []
            summ = run_experiment(rc, tmp_path_factory.mktemp(f"{ctl}-{seed}"), quiet=True, trace=rows)
            out[ctl, seed] = (summ, rows)
    return out


def _seeds(results) -> list[int]:
    return sorted({seed for _, seed in results})


@pytest.mark.parametrize("ctl", ["lambda_tube", "robust_tube"])
def test_no_violation_and_every_qp_solved(results, ctl):
    for seed in _seeds(results):
        summ, rows = results[ctl, seed]
        assert summ["violations"] == 0, (seed, summ["first_breach"])
        assert summ["infeasible"] == 0, (seed, summ["first_breach"])
        assert all(r["solved"] for r in rows)
        assert summ["consistency_losses"] == 0 and summ["sme_infeasible"] == 0
        # the disturbance really sat on the vertices of W
        w = np.array([[r["w_z"], r["w_z_dot"]] for r in rows])
        np.testing.assert_allclose(np.abs(w), np.broadcast_to([1.92e-3, 3.84e-2], w.shape), rtol=1e-12)


def test_learning_narrows_the_set_and_the_tube(results):
    for seed in _seeds(results):
        lc, _ = results["lambda_tube", seed]
        rt, _ = results["robust_tube", seed]
        assert lc["learning"]["inv_mass"]["width_ratio"] >= 5.0, (seed, lc["final_interval"])
        assert rt["learning"]["inv_mass"]["width_ratio"] == pytest.approx(1.0)
        assert lc["tube_mean"] < rt["tube_mean"], seed
        assert lc["total_cost"] <= 1.01 * rt["total_cost"], (seed, lc["total_cost"], rt["total_cost"])


def test_theta_true_inside_every_step(results):
    for seed in _seeds(results):
        _, rows = results["lambda_tube", seed]
        lo = np.array([r["theta_lo_inv_mass"] for r in rows])
        hi = np.array([r["theta_hi_inv_mass"] for r in rows])
        th = np.array([r["theta_true_inv_mass"] for r in rows])
        assert np.all(lo <= th + 1e-9) and np.all(th <= hi + 1e-9)
        assert np.all(np.diff(lo) >= -1e-12) and np.all(np.diff(hi) <= 1e-12)  # nested: Theta_k+1 in Theta_k
        assert not any(r["sme_infeasible"] for r in rows)  # the data never falsified the set
