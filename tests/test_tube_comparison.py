"""`+experiment=tube_comparison` (issue 26 item 7; docs/design-notes.md, "The tube comparison experiment").

The principle (committed before the first closed-loop run): a shuttle between 0.30 and 1.28 m every 2 s, each
set-point at the limit the terminal set x_ref + a_f X0 admits next to the floor and the ceiling, so that every
transition asks for more than the thrust range. Measured (5 seeds x 6 methods): the tube sizes keep the thesis
ordering FT < HT < EHT < LC < robust, the costs do not. The thrust reaches a bound only at the switch step, whose
input (the plan's first) no method tightens, so the four learning tubes fly the same flight and tie in cost to 1e-7;
the robust tube costs 0.2 % less (its prior-centre model, not its tube). These tests pin what was measured.
"""
import numpy as np
import pandas as pd
import pytest

from rlc_cli.compose import compose_config
from rlc_cli.config import ConfigError
from rlc_cli.runner import run_experiment
from rlc_cli.runner.build import preflight

EXP = "+experiment=tube_comparison"
LOW, HIGH = 0.30, 1.28


def _rc(tmp_path, *overrides, exp=EXP):
    return compose_config([exp, f"runner.cache_dir={tmp_path / 'cache'}", "logging.rerun=false",
                           "logging.print_summary=false", *overrides])


def _fly(tmp_path, controller, seed, steps=None, extra=(), exp=EXP):
    """(summary, step file) of one flight of the experiment `exp` (also used by test_tube_comparison_speed)."""
    ov = [f"controller={controller}", f"seed={seed}", *extra]
    if steps is not None:
        ov.append(f"runner.steps={steps}")
    run_dir = tmp_path / f"{controller}-{'-'.join(extra) or 'plain'}-{seed}"
    res = run_experiment(_rc(tmp_path, *ov, exp=exp), run_dir, quiet=True)
    return res, pd.read_parquet(run_dir / "steps" / "iter-0000.parquet")


def test_the_shelves_sit_at_the_terminal_set_limit(tmp_path):
    """The experiment composes and validates for every method of the sweep; its set-points are the closest to the
    floor and the ceiling (to the cm) that the preflight admits: one cm further out is refused."""
    rc = _rc(tmp_path)
    assert rc.experiment.name == "tube_comparison"
    ref = rc.plant.reference
    assert [z for _, z in ref] == [HIGH, LOW] * 4 and [t for t, _ in ref] == [2.0 * i for i in range(8)]
    assert tuple(rc.plant.x0) == (LOW, 0.0) and rc.runner.steps == 150
    for c in ("flexible_tube", "homothetic_tube", "efficient_homothetic", "lambda_tube", "robust_tube"):
        assert preflight(_rc(tmp_path, f"controller={c}")) == []
    assert preflight(_rc(tmp_path, "controller=nominal_mpc", "controller.oracle=true")) == []
    for bad, row in ((f"[[0,{HIGH + 0.01}],[2,{LOW}]]", "z_max"), (f"[[0,{HIGH}],[2,{LOW - 0.01}]]", "z_min")):
        with pytest.raises(ConfigError, match=f"leaves the constraint {row}"):
            preflight(_rc(tmp_path, f"plant.reference={bad}"))


def test_first_transitions_separate_the_tubes_not_the_costs(tmp_path):
    """The first climb and the start of the first descent (25 steps, seed 0), LC against FT: FT's tube is smaller at
    every step after the first, the thrust touches a bound only at the switch steps (t = 0 and 2 s; an untightened
    first input), every other commanded thrust is interior, and the two methods fly the same flight: equal cost and
    states to solver round-off (measured 25-step cost 11.1300)."""
    lc, s_lc = _fly(tmp_path, "lambda_tube", 0, steps=25)
    ft, s_ft = _fly(tmp_path, "flexible_tube", 0, steps=25)
    for r in (lc, ft):
        assert r["violations"] == 0 and r["infeasible"] == 0
    assert lc["total_cost"] == pytest.approx(11.1300, abs=1e-3)
    assert ft["total_cost"] == pytest.approx(lc["total_cost"], rel=1e-7)
    assert np.allclose(s_ft.x_z, s_lc.x_z, atol=1e-6)
    assert ft["tube_mean"] < 0.8 * lc["tube_mean"]
    assert np.all(s_ft.tube_s_max[1:].values < s_lc.tube_s_max[1:].values)
    u = s_lc.u_thrust.values
    at_bound = np.flatnonzero((u > 0.6388 - 1e-6) | (u < 1e-6))
    assert at_bound.tolist() == [0, 20]
    interior = np.delete(u, at_bound)
    assert 0.15 < interior.min() and interior.max() < 0.46


@pytest.mark.slow
def test_the_sweep_orders_the_tubes_and_ties_the_costs(tmp_path):
    """The experiment's sweep on seeds 0-2 (the measured table has 0-4): the thesis' tube ordering per seed, the cost
    ordering not: the four learning tubes tie (to 1e-6 relative), the robust tube is cheaper than LC (measured by
    0.096 on average, [0.084, 0.109]), the oracle ties with LC within 0.05 %. Costs as measured per seed."""
    measured_lc = {0: 49.062, 1: 48.510, 2: 48.911}
    measured_robust = {0: 48.944, 1: 48.418, 2: 48.836}
    for seed in measured_lc:
        res = {c: _fly(tmp_path, c, seed)[0] for c in
               ("flexible_tube", "homothetic_tube", "efficient_homothetic", "lambda_tube", "robust_tube")}
        res["oracle"] = _fly(tmp_path, "nominal_mpc", seed, extra=("controller.oracle=true",))[0]
        for c, r in res.items():
            assert r["violations"] == 0 and r["infeasible"] == 0, (c, seed)
        tube = {c: res[c]["tube_mean"] for c in res if c != "oracle"}
        assert tube["flexible_tube"] < tube["homothetic_tube"] < tube["efficient_homothetic"] < \
            tube["lambda_tube"] < tube["robust_tube"], (seed, tube)
        cost = {c: r["total_cost"] for c, r in res.items()}
        assert cost["lambda_tube"] == pytest.approx(measured_lc[seed], abs=2e-3)
        assert cost["robust_tube"] == pytest.approx(measured_robust[seed], abs=2e-3)
        for c in ("flexible_tube", "homothetic_tube", "efficient_homothetic"):
            assert cost[c] == pytest.approx(cost["lambda_tube"], rel=1e-6), (c, seed)
        assert cost["robust_tube"] < cost["lambda_tube"] - 0.05  # the opposite of the thesis' LC <= robust
        assert cost["oracle"] == pytest.approx(cost["lambda_tube"], rel=5e-4)
