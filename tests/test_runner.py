"""Runner semantics: carry-over of learning between iterations, the audit, the design cache."""
import json

import numpy as np
import pytest

from rlc_cli.analysis.metrics import first_breach
from rlc_cli.compose import compose_config
from rlc_cli.runner import build_plant, run_experiment


def _run(tmp_path, *ovr):
    rc = compose_config(["logging.parquet=false", "logging.rerun=false", "runner.steps=40", "runner.iterations=2",
                         f"runner.cache_dir={tmp_path / 'cache'}", *ovr])
    rows = []
    run_experiment(rc, tmp_path / "run", quiet=True, trace=rows)
    return rows


@pytest.mark.parametrize("carry", [True, False])
def test_learning_carries_over_between_iterations_unless_disabled(tmp_path, carry):
    rows = _run(tmp_path, f"controller.carry_over={str(carry).lower()}")
    it0 = [r for r in rows if r["iteration"] == 0]
    it1 = [r for r in rows if r["iteration"] == 1]
    prior = 1 / 0.027 - 1 / 0.037
    assert it0[0]["theta_width"] == pytest.approx(prior)
    assert it0[-1]["theta_width"] < prior / 5
    if carry:
        assert it1[0]["theta_width"] == pytest.approx(it0[-1]["theta_width"], rel=0, abs=1e-9)
    else:
        assert it1[0]["theta_width"] == pytest.approx(prior)
    # the plant is reset between iterations (runner.reset=reset)
    assert (it1[0]["x_z"], it1[0]["x_z_dot"]) == (it0[0]["x_z"], it0[0]["x_z_dot"])


def test_margins_are_fractions_of_the_constraint_ranges():
    rc = compose_config(["runner.cache_dir=null"])
    plant, _ = build_plant(rc)
    cons = plant.constraints
    m = cons.margins(np.array([1.5 + 0.14, 0.0]), np.array([0.3]))
    assert m[0] == pytest.approx(-0.1)  # 0.14 m above z_max: 10 % of the 1.4 m range
    m = cons.margins(np.array([0.8, 0.0]), np.array([-0.06388]))
    assert m[5] == pytest.approx(-0.1) and m[4] == pytest.approx(1.1)


def test_first_breach_names_kind_and_place():
    base = {"violated": False, "in_set": True, "solved": True, "iteration": 0, "t": 0.0,
            "min_constraint_margin": 0.5, "solver_status": "optimal"}
    rows = [dict(base, step=k) for k in range(5)]
    rows[3] = dict(rows[3], in_set=False, violated=True, min_constraint_margin=-0.2, t=0.3)
    b = first_breach(rows)
    assert b["step"] == 3 and "constraint violation" in b["kind"] and "Theta_k" in b["kind"]
    assert first_breach([dict(base, step=0)]) is None
    rows[1] = dict(rows[1], solver_status="nonfinite_state", violated=True, solved=False)  # a failed step
    assert first_breach(rows)["step"] == 1 and first_breach(rows)["kind"].startswith("nonfinite_state")


def test_mass_drop_is_caught_by_the_audit(tmp_path):
    rows = _run(tmp_path, "scenario.at=2.0", "runner.iterations=1")
    lost = [r for r in rows if not r["in_set"]]
    assert lost and lost[0]["t"] == pytest.approx(2.0)
    assert lost[0]["theta_true_inv_mass"] == pytest.approx(1 / 0.027)
    assert all(r["in_set"] for r in rows if r["t"] < 2.0)


def test_design_is_cached_and_copied_into_the_run(tmp_path):
    _run(tmp_path)
    cached = list((tmp_path / "cache").glob("design-*.json"))
    assert len(cached) == 1
    run_design = json.loads((tmp_path / "run" / "design.json").read_text())
    assert run_design["cached"] is False and run_design["hash"] in cached[0].name
    _run(tmp_path / "second", f"runner.cache_dir={tmp_path / 'cache'}")
    again = json.loads((tmp_path / "second" / "run" / "design.json").read_text())
    assert again["cached"] is True and again["H_x"] == run_design["H_x"]


def test_design_store_is_read_before_computing_and_recorded_on_request(tmp_path, monkeypatch, capsys):
    """RLC_DESIGN_STORE (runner/design.py): a new design is added with RLC_DESIGN_STORE_RECORD=1 and read back by a
    process that has not computed it (its memo empty), identical to the computed one. Computing it is a long phase
    of its own and says so on stderr; reading it back says nothing."""
    from rlc_cli.runner import control_problem, design
    store = tmp_path / "store"
    monkeypatch.setenv("RLC_DESIGN_STORE", str(store))
    monkeypatch.setenv("RLC_DESIGN_STORE_RECORD", "1")
    monkeypatch.setattr(design, "_MEMO", {})
    rc = compose_config(["runner.cache_dir=null"])
    plant, _ = build_plant(rc)
    problem = control_problem(rc, plant)
    d1, key, cached = design.tube_design(rc, problem, None, plant=plant)
    assert not cached and (store / f"{key}.json").is_file()
    err = capsys.readouterr().err
    assert err.count("rlc: computing the offline tube design for lambda_tube") == 1 and "offline design done in" in err
    monkeypatch.setattr(design, "_MEMO", {})
    monkeypatch.delenv("RLC_DESIGN_STORE_RECORD")
    d2, key2, _ = design.tube_design(rc, problem, None, plant=plant)
    assert key2 == key and np.array_equal(d1.H_x, d2.H_x) and d1.s_stationary == d2.s_stationary
    assert list(store.iterdir()) == [store / f"{key}.json"]
    assert "offline tube design" not in capsys.readouterr().err
