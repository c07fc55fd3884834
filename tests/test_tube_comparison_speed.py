"""`+experiment=tube_comparison_speed` and `+experiment=tube_comparison_dwell` (issue 26 item 7, second and third
flights; docs/design-notes.md, "The speed-limit tube comparison" and "The speed-limit flight from hover").

The principle (committed before the first closed-loop run): the shelf shuttle 0.30 <-> 1.28 m every 3 s under a
0.6 m/s vertical speed limit, below the 1.41 m/s the unconstrained plan flies, so that the plans ride their
tightened speed bounds. Measured (5 seeds x 6 methods): every tube method's first plan is infeasible at the prior
Theta_0 (the first 6 steps are flown by the fallback, with 5 speed-limit violations); after that the learning tubes
are feasible at every step with no violation and cost FT = HT = EHT < LC (by 0.174, 0.43 %); the robust tube is
infeasible at every transit (100 of the 144 later steps) and its fallback breaks the limit 4 times a transit.

The third flight starts at rest on the low shelf's set-point and hovers 3 s before the first climb. Measured: every
learning tube has a plan at every step and breaks nothing, the costs order FT = HT = EHT < LC (by 0.171, 0.54 %),
the robust tube has no plan at any transit. These tests pin what was measured.
"""
from pathlib import Path

import numpy as np
import pytest
import test_tube_comparison as tube_comparison  # its _rc and _fly, for this experiment

from rlc_cli.runner.build import build_controller, build_plant, control_problem, preflight

EXP = "+experiment=tube_comparison_speed"
VZ_MAX, W_VZ = 0.6, 0.384 * 0.1  # the speed limit and the disturbance's bound on z_dot per step (a_max Ts)
LEARNING = ("flexible_tube", "homothetic_tube", "efficient_homothetic", "lambda_tube")


def _rc(tmp_path, *overrides):
    return tube_comparison._rc(tmp_path, *overrides, exp=EXP)


def _fly(tmp_path, controller, seed, steps=None, extra=()):
    return tube_comparison._fly(tmp_path, controller, seed, steps, extra, exp=EXP)


def _first_plan_exists(tmp_path, controller, z0, z1) -> bool:
    """One decision of the method at the prior Theta_0, at rest at z0 with the set-point z1 (no plant step)."""
    rc = _rc(tmp_path, f"controller={controller}", f"plant.x0=[{z0},0.0]", f"plant.reference=[[0.0,{z1}]]")
    plant, _ = build_plant(rc)
    ctl, _, _ = build_controller(rc, plant, control_problem(rc, plant), Path(tmp_path / "cache"))
    ctl.set_reference(np.array([z1, 0.0]))
    return not ctl.step(0, np.array([z0, 0.0])).info.fallback


def test_the_flight_validates_and_its_first_climb_has_no_plan_at_the_prior(tmp_path):
    """The experiment validates for every method of the sweep, and the cause of its infeasible start: at the prior
    the first plan from rest on the low shelf exists for a 0.1 m climb (every method), for 0.2 m only for the
    less conservative tubes (FT, HT, EHT; not LC, not the robust tube), and for the flight's 0.98 m for none."""
    rc = _rc(tmp_path)
    assert rc.experiment.name == "tube_comparison_speed" and rc.plant.vz_max == VZ_MAX
    assert [z for _, z in rc.plant.reference] == [1.28, 0.30, 1.28, 0.30, 1.28]
    for c in (*LEARNING, "robust_tube"):
        assert preflight(_rc(tmp_path, f"controller={c}")) == []
    assert preflight(_rc(tmp_path, "controller=nominal_mpc", "controller.oracle=true")) == []
    for c in ("flexible_tube", "lambda_tube", "robust_tube"):
        assert _first_plan_exists(tmp_path, c, 0.30, 0.40), c
        assert not _first_plan_exists(tmp_path, c, 0.30, 1.28), c
    assert _first_plan_exists(tmp_path, "flexible_tube", 0.30, 0.50)
    assert not _first_plan_exists(tmp_path, "lambda_tube", 0.30, 0.50)
    assert not _first_plan_exists(tmp_path, "robust_tube", 0.30, 0.50)


def test_after_the_infeasible_start_the_learning_tubes_ride_the_speed_limit(tmp_path, capfd):
    """The first 2 s (seed 0), LC and FT: steps 0-5 on the fallback, with speed-limit violations at 0.1-0.5 s, and
    the runner says so; from 0.6 s on (Theta_k 43x narrower) every step solved, no violation, and the flown speed
    within the limit plus one step of disturbance while the plan rides the tightened bound."""
    for c in ("lambda_tube", "flexible_tube"):
        capfd.readouterr()
        _, s = _fly(tmp_path, c, 0, steps=20)
        assert f"rlc: warning: {c} had no feasible plan for the first 6 step(s)" in capfd.readouterr().err
        assert (~s.solved).to_numpy().nonzero()[0].tolist() == [0, 1, 2, 3, 4, 5], c
        assert s.violated.to_numpy().nonzero()[0].tolist() == [1, 2, 3, 4, 5], c
        late = s[s.t >= 0.6 - 1e-9]
        assert late.solved.all() and not late.violated.any(), c
        assert np.abs(late.x_z_dot).max() <= VZ_MAX + W_VZ, c
        assert late.theta_width.iloc[0] < 10.01 / 20  # learnt on the fallback's dash


@pytest.mark.slow
def test_the_sweep_orders_the_learning_costs_and_the_robust_tube_falls_back(tmp_path):
    """The experiment's sweep on seeds 0-2 (the measured table has 0-4), as measured: FT, HT and EHT tie in cost
    (1e-6 relative), LC costs more by 0.17 (0.43 %), the robust tube is infeasible at every transit (100 of the steps
    after 0.6 s) and costs about 3x the oracle; the learning tubes violate nothing after 0.6 s; the tube sizes order
    FT < HT = EHT < LC < robust."""
    measured_lc = {0: 40.4973, 1: 41.2018}
    for seed in (0, 1, 2):
        res, steps = {}, {}
        for c in (*LEARNING, "robust_tube"):
            res[c], steps[c] = _fly(tmp_path, c, seed)
        res["oracle"] = _fly(tmp_path, "nominal_mpc", seed, extra=("controller.oracle=true",))[0]
        cost = {c: r["total_cost"] for c, r in res.items()}
        if seed in measured_lc:
            assert cost["lambda_tube"] == pytest.approx(measured_lc[seed], abs=2e-3)
        for c in ("homothetic_tube", "efficient_homothetic"):
            assert cost[c] == pytest.approx(cost["flexible_tube"], rel=1e-6), (c, seed)
        assert 0.15 < cost["lambda_tube"] - cost["homothetic_tube"] < 0.2, seed
        assert cost["robust_tube"] > 2.5 * cost["oracle"] and cost["oracle"] < cost["flexible_tube"]
        for c in LEARNING:
            late = steps[c][steps[c].t >= 0.6 - 1e-9]
            assert late.solved.all() and not late.violated.any(), (c, seed)
        late = steps["robust_tube"][steps["robust_tube"].t >= 0.6 - 1e-9]
        assert (~late.solved).sum() == 100, seed
        tube = {c: res[c]["tube_mean"] for c in (*LEARNING, "robust_tube")}
        assert tube["flexible_tube"] < tube["homothetic_tube"] < tube["lambda_tube"] < tube["robust_tube"]
        assert tube["efficient_homothetic"] == pytest.approx(tube["homothetic_tube"], rel=1e-4)


DWELL = "+experiment=tube_comparison_dwell"


def test_from_hover_every_learning_tube_plans_the_first_climb(tmp_path, capfd):
    """The hover and the first 1.5 s of the first climb (45 steps, seed 0): every learning tube has a plan at every
    step and breaks nothing (no warning of an infeasible start), Theta_k is 0.014 1/kg wide at the climb (730x
    narrower than the prior); HT and FT fly the same climb (cost 7.9290 to 1e-6), LC's slower plan costs 0.036 more;
    the robust tube has no plan from the switch on (15 steps)."""
    res, steps = {}, {}
    for c in ("lambda_tube", "homothetic_tube", "flexible_tube", "robust_tube"):
        res[c], steps[c] = tube_comparison._fly(tmp_path, c, 0, steps=45, exp=DWELL)
    assert "no feasible plan" not in capfd.readouterr().err
    for c in ("lambda_tube", "homothetic_tube", "flexible_tube"):
        assert res[c]["violations"] == 0 and res[c]["infeasible"] == 0, c
        assert steps[c].theta_width.iloc[30] == pytest.approx(0.013725, abs=1e-5), c
    assert res["homothetic_tube"]["total_cost"] == pytest.approx(7.92899, abs=1e-4)
    assert res["flexible_tube"]["total_cost"] == pytest.approx(res["homothetic_tube"]["total_cost"], rel=1e-6)
    assert res["lambda_tube"]["total_cost"] - res["homothetic_tube"]["total_cost"] == pytest.approx(0.0356, abs=2e-3)
    robust = steps["robust_tube"]
    assert (~robust.solved).to_numpy().nonzero()[0].tolist() == list(range(30, 45))


@pytest.mark.slow
def test_from_hover_the_sweep_orders_the_costs(tmp_path):
    """The third flight's sweep on seeds 0-2 (the measured table has 0-4), as measured: no learning tube without a
    plan or with a violation; FT, HT and EHT tie (1e-6 relative), LC costs 0.171 more (0.54 %); the robust tube has
    no plan for 100 steps a run; the oracle is the cheapest; the tube sizes order FT < HT = EHT < LC < robust."""
    measured_lc = {0: 31.7679, 1: 31.4272}
    for seed in (0, 1, 2):
        res = {c: tube_comparison._fly(tmp_path, c, seed, exp=DWELL)[0] for c in (*LEARNING, "robust_tube")}
        res["oracle"] = tube_comparison._fly(tmp_path, "nominal_mpc", seed, extra=("controller.oracle=true",),
                                             exp=DWELL)[0]
        cost = {c: r["total_cost"] for c, r in res.items()}
        if seed in measured_lc:
            assert cost["lambda_tube"] == pytest.approx(measured_lc[seed], abs=2e-3)
        for c in LEARNING:
            assert res[c]["violations"] == 0 and res[c]["infeasible"] == 0, (c, seed)
        for c in ("homothetic_tube", "efficient_homothetic"):
            assert cost[c] == pytest.approx(cost["flexible_tube"], rel=1e-6), (c, seed)
        assert 0.16 < cost["lambda_tube"] - cost["homothetic_tube"] < 0.18, seed
        assert res["robust_tube"]["infeasible"] == 100 and cost["robust_tube"] > 3 * cost["oracle"]
        assert cost["oracle"] < cost["flexible_tube"]
        tube = {c: res[c]["tube_mean"] for c in (*LEARNING, "robust_tube")}
        assert tube["flexible_tube"] < tube["homothetic_tube"] < tube["lambda_tube"] < tube["robust_tube"]
        assert tube["efficient_homothetic"] == pytest.approx(tube["homothetic_tube"], rel=1e-4)
