"""analysis/metrics.py on step rows written out here, every expected number worked by hand from docs/metrics.md's
definitions (the mutants the rest of the suite let live: docs/mutation.md)."""

import warnings
from types import SimpleNamespace

import numpy as np
import pytest
from rlc_cli.analysis import metrics


def _row(k, **kw):
    r = {"iteration": 3, "step": k, "t": 0.1 * k, "violated": False, "in_set": True, "solved": True,
         "solve_ms": 1.0, "tube_s_mean": 1.0, "stage_cost": 1.0, "sme_infeasible": False,
         "min_constraint_margin": 0.5, "theta_width": 1.0, "solver_status": "solved",
         "theta_lo_a": 0.0, "theta_hi_a": 1.0, "theta_hat_a": 0.5, "theta_true_a": 0.5}
    r.update(kw)
    return r


def four_rows():
    cols = {"stage_cost": [1.0, 2.0, 3.0, 4.5], "violated": [False, True, False, True],
            "in_set": [True, False, True, True], "solved": [True, True, False, True],
            "sme_infeasible": [0, 0, 1, 1], "min_constraint_margin": [0.5, -0.2, 0.1, 0.3],
            "solve_ms": [0.0, 2.0, 4.0, 10.0], "tube_s_mean": [np.nan, 1.0, 2.0, 6.0],
            "theta_width": [1.0, 0.9, 0.5, 0.25], "theta_lo_a": [0.0, 0.1, 0.2, 0.3],
            "theta_hi_a": [1.0, 0.9, 0.8, 0.55], "theta_hat_a": [0.5, 0.4, 0.45, 0.42]}
    return [_row(k, **{c: v[k] for c, v in cols.items()}) for k in range(4)]


def test_iteration_summary_counts_and_statistics():
    s = metrics.iteration_summary(four_rows(), ["a"])
    # solve_ms > 0: [2, 4, 10]; median 4; p95 by linear interpolation at 0.95 * 2 = 1.9: 4 + 0.9 * 6 = 9.4
    assert s == {"iteration": 3, "status": "completed", "steps": 4, "cost": 10.5, "violations": 2,
                 "consistency_losses": 1, "infeasible": 1, "sme_infeasible": 2, "min_constraint_margin": -0.2,
                 "solve_ms_median": 4.0, "solve_ms_p95": pytest.approx(9.4, abs=1e-12), "tube_mean": 3.0,
                 "theta_width": 0.25, "theta_lo_a": 0.3, "theta_hi_a": 0.55, "theta_hat_a": 0.42}


def test_no_solve_and_no_tube_give_zero_times_and_nan_tube():
    rows = [_row(k, solve_ms=0.0, tube_s_mean=np.nan) for k in range(3)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "mean of empty slice" on a run without a tube
        s = metrics.iteration_summary(rows, [])
    assert (s["solve_ms_median"], s["solve_ms_p95"]) == (0.0, 0.0)
    assert np.isnan(s["tube_mean"])
    fast = metrics.iteration_summary([_row(0, solve_ms=0.25), _row(1, solve_ms=0.0), _row(2, solve_ms=0.75)], [])
    assert (fast["solve_ms_median"], fast["solve_ms_p95"]) == (0.5, pytest.approx(0.725))


def test_first_breach_names_every_kind_of_the_first_bad_step():
    rows = [_row(0), _row(1, solver_status="plant_error", violated=True, in_set=False, solved=False,
                          min_constraint_margin=-0.25), _row(2, violated=True)]
    assert metrics.first_breach(rows) == {
        "kind": "plant_error, constraint violation, theta_true outside Theta_k, QP not solved",
        "iteration": 3, "step": 1, "t": 0.1, "min_constraint_margin": -0.25}
    assert metrics.first_breach([_row(0), _row(1, solved=False)])["kind"] == "QP not solved"
    assert metrics.first_breach([_row(0), _row(1, in_set=False)])["kind"] == "theta_true outside Theta_k"
    assert metrics.first_breach([_row(0, solver_status="nonfinite_state")])["kind"] == "nonfinite_state"
    assert metrics.first_breach([_row(0, solver_status="infeasible")]) is None
    assert metrics.first_breach([_row(0), _row(1)]) is None


def jump_rows():
    """theta* 1.5 -> 2 between t = 0.2 and 0.3 (declared at 0.3; the change 1 -> 1.5 at step 2 is not declared: no
    jump): falsified at step 4 (and at step 1, before the jump: not its detection), in the set again from step 5;
    width 0.4 just before; after detection 3, 1.2, 1.0, 0.8 (twice the width before: 0.8, at step 7)."""
    th = [1, 1, 1.5, 2, 2, 2, 2, 2]
    width = [0.5, 0.3, 0.4, 0.5, 3.0, 1.2, 1.0, 0.8]
    ins = [True, True, True, False, False, True, True, True]
    infeas = [False, True, False, False, True, False, False, False]
    return [_row(k, theta_true_a=float(th[k]), theta_width=width[k], in_set=ins[k], sme_infeasible=infeas[k])
            for k in range(8)]


def test_breach_detection_loss_and_relearning_steps():
    (b,) = metrics.breaches(jump_rows(), ["a"], changes=[0.3])
    assert b == {"step": 3, "t": pytest.approx(0.3), "theta_before": [1.5], "theta_after": [2.0],
                 "detected_t": pytest.approx(0.4), "detection_delay_steps": 1,
                 "consistent_again_t": pytest.approx(0.5), "lost_steps": 2,
                 "relearned_t": pytest.approx(0.7), "recovery_s": pytest.approx(0.4)}
    (b,) = metrics.breaches(jump_rows(), ["a"], changes=[0.1 * 3 + 1e-9])  # at t_k + 1e-9: still this step
    assert b["step"] == 3


def test_a_jump_counts_only_at_a_declared_change_inside_the_step():
    rows = jump_rows()
    step = lambda changes: [b["step"] for b in metrics.breaches(rows, ["a"], changes=changes)]  # noqa: E731
    assert step([0.2]) == [2]  # at t_2: the step into t_2 (the 1 -> 1.5 change), not the next one
    assert step([0.35]) == []  # after t_3: no change of theta* in that step
    assert step([0.25]) == [3] and step([0.15, 0.25]) == [2, 3]
    assert metrics.breaches(rows, ["a"], changes=None) == []
    assert metrics.breaches(rows, [], changes=[0.3]) == []
    two = [_row(0), _row(1, theta_true_a=0.7, sme_infeasible=True)]
    (b,) = metrics.breaches(two, ["a"], changes=[0.1])  # two rows are enough
    assert (b["step"], b["detection_delay_steps"], b["lost_steps"], b["relearned_t"]) == (1, 0, 0, 0.1)
    other = [_row(0), _row(1, theta_true_a=0.7, iteration=4)]  # a new iteration is no jump
    assert metrics.breaches(other, ["a"], changes=[0.1]) == []
    tiny = [_row(0), _row(1, theta_true_a=0.5 * (1 + 1e-13))]  # within rtol 1e-12: no jump
    assert metrics.breaches(tiny, ["a"], changes=[0.1]) == []
    small = [_row(0), _row(1, theta_true_a=0.5 * (1 + 1e-8))]  # beyond rtol 1e-12: a jump
    assert len(metrics.breaches(small, ["a"], changes=[0.1])) == 1
    from_zero = [_row(0, theta_true_a=0.0), _row(1, theta_true_a=5e-9)]  # no absolute tolerance
    assert len(metrics.breaches(from_zero, ["a"], changes=[0.1])) == 1


def test_undetected_and_never_consistent_jump():
    rows = [_row(k, theta_true_a=(0.5 if k < 2 else 0.9), in_set=k < 2) for k in range(4)]
    (b,) = metrics.breaches(rows, ["a"], changes=[0.2])
    assert (b["detected_t"], b["detection_delay_steps"], b["consistent_again_t"], b["lost_steps"],
            b["relearned_t"], b["recovery_s"]) == (None,) * 6


def test_relearning_needs_the_set_to_contain_theta_and_a_point_set_before():
    rows = [_row(0, theta_width=0.0), _row(1, theta_true_a=0.7, sme_infeasible=True, theta_width=0.0, in_set=False),
            _row(2, theta_true_a=0.7, theta_width=0.0, in_set=True)]
    (b,) = metrics.breaches(rows, ["a"], changes=[0.1])
    assert b["relearned_t"] == pytest.approx(0.2) and b["recovery_s"] == pytest.approx(0.1)


def test_learning_per_parameter_with_the_in_set_tolerance():
    problem = SimpleNamespace(theta_lo=np.array([0.0, 2.0]), theta_hi=np.array([4.0, 2.0]))
    rows = [_row(0, theta_lo_a=0.0, theta_hi_a=4.0, theta_true_a=-5e-10, theta_lo_b=2.0, theta_hi_b=2.0,
                 theta_true_b=2.0),
            _row(1, theta_lo_a=1.0, theta_hi_a=2.0, theta_true_a=2.0 + 2e-9, theta_lo_b=2.0, theta_hi_b=2.0,
                 theta_true_b=2.0)]
    out = metrics.learning(rows, ["a", "b"], problem, {"a": "kg"})
    assert out["a"] == {"unit": "kg", "prior": [0.0, 4.0], "final": [1.0, 2.0], "prior_width": 4.0,
                        "final_width": 1.0, "width_ratio": 4.0, "theta_true_inside": False, "outside_steps": 1}
    assert out["b"]["unit"] == "-" and out["b"]["width_ratio"] is None and out["b"]["theta_true_inside"]
    assert metrics._ratio(2.0, 0.0) == float("inf") and metrics._ratio(0.0, 0.0) is None
    assert metrics._ratio(3.0, 1.5) == 2.0 and metrics._ratio(0.5, 0.0) == float("inf")


def test_in_set_tolerance_is_1e9_inclusive_on_both_sides():
    problem = SimpleNamespace(theta_lo=np.array([1.0]), theta_hi=np.array([5.0]))
    true = [1.0 - 1e-9, 2.0 + 1e-9, 1.0 - 3e-9, 2.0 + 3e-9, 1.5]
    rows = [_row(k, theta_lo_a=1.0, theta_hi_a=2.0, theta_true_a=v) for k, v in enumerate(true)]
    out = metrics.learning(rows, ["a"], problem, {})["a"]
    assert (out["outside_steps"], out["prior_width"], out["final_width"], out["width_ratio"]) == (2, 4.0, 1.0, 4.0)


def _design():
    return SimpleNamespace(H_x=np.zeros((6, 2)), vertices=np.zeros((4, 2)), lam=0.9, w_bar=0.01, L_B=1.5,
                           a_f=2.0, terminal_lhs=0.7, terminal_invariant=True, eta_invariant=0.3,
                           s_stationary=0.5, K=np.array([[1.0, 2.0]]))


def _rc():
    return SimpleNamespace(controller=SimpleNamespace(name="lambda_tube"), plant=SimpleNamespace(name="p"),
                           scenario=SimpleNamespace(name="s"), seed=7)


def test_run_summary_totals_over_iterations():
    rows = four_rows()
    iters = [dict(metrics.iteration_summary(rows, ["a"]), extra=1.5, note="x", arr=[1]),
             dict(metrics.iteration_summary(rows, ["a"]), cost=2.0, violations=0, consistency_losses=0,
                  infeasible=3, sme_infeasible=1, min_constraint_margin=-0.5, extra=2.5, note="y")]
    problem = SimpleNamespace(theta_lo=np.array([0.0]), theta_hi=np.array([1.0]))
    s = metrics.run_summary(rows, iters, ["a"], problem, _design(), (10, 20), _rc(), changes=None,
                            units={"a": "m"})
    assert (s["controller"], s["plant"], s["scenario"], s["seed"]) == ("lambda_tube", "p", "s", 7)
    assert (s["iterations"], s["steps"], s["total_cost"], s["cost_per_iteration"]) == (2, 4, 12.5, [10.5, 2.0])
    assert (s["violations"], s["consistency_losses"], s["infeasible"], s["sme_infeasible"]) == (2, 1, 4, 3)
    assert s["min_constraint_margin"] == -0.5 and s["first_breach"]["step"] == 1 and s["breaches"] == []
    assert s["prior_interval"] == {"a": [0.0, 1.0]} and s["final_interval"] == {"a": [0.3, 0.55]}
    assert s["final_theta_hat"] == {"a": 0.42} and s["theta_true"] == {"a": 0.5} and s["units"] == {"a": "m"}
    assert s["learning"]["a"]["width_ratio"] == pytest.approx(1.0 / 0.25) and s["tube_mean"] == 3.0
    assert (s["solve_ms_median"], s["solve_ms_p95"], s["qp_size"]) == (4.0, pytest.approx(9.4), (10, 20))
    assert s["final_iteration"] == {"extra": 2.5, "note": "y"} and "trials" not in s
    assert s["design"] == {"n_facets_X0": 6, "n_vertices_X0": 4, "lambda": 0.9, "w_bar": 0.01, "L_B": 1.5,
                           "a_f": 2.0, "terminal_lhs_at_prior": 0.7, "terminal_invariant_at_prior": True,
                           "eta_terminal_invariant": 0.3, "s_stationary_at_prior": 0.5, "K": [[1.0, 2.0]]}


def test_run_summary_trials_no_tube_and_no_terminal_check():
    rows = [dict(r, trial=0, tube_s_mean=np.nan) for r in four_rows()]
    iters = [dict(metrics.iteration_summary(rows, ["a"]), trials=3), dict(metrics.iteration_summary(rows, ["a"]))]
    d = _design()
    d.terminal_lhs = float("inf")
    problem = SimpleNamespace(theta_lo=np.array([0.0]), theta_hi=np.array([1.0]))
    s = metrics.run_summary(rows, iters, ["a"], problem, d, None, _rc())
    assert s["trials"] == 4 and s["tube_mean"] is None and s["units"] == {}
    assert s["design"]["terminal_invariant_at_prior"] is None
    assert "design" not in metrics.run_summary(rows, iters, ["a"], problem, None, None, _rc())
    iters[-1]["trials"] = 2
    s = metrics.run_summary(rows[:1], iters, ["a"], problem, None, None, _rc())  # one step
    assert s["trials"] == 5 and "trials" not in s["final_iteration"] and s["steps"] == 1


def test_g_formats_numbers_and_dashes_the_rest():
    assert metrics._g(1.234567) == "1.2346" and metrics._g(3, ".2f") == "3.00"
    assert metrics._g(1.5e-7) == "1.5e-07" and metrics._g(None) == "-"
    assert metrics._g(True) == "-" and metrics._g("1") == "-"


def _summary(**kw):
    s = {"controller": "lambda_tube", "plant": "p", "scenario": "s", "seed": 7, "iterations": 2, "steps": 40,
         "total_cost": 12.3456789, "violations": 1, "consistency_losses": 2, "infeasible": 3, "sme_infeasible": 4,
         "final_interval": {"a": [0.25, 0.75]}, "prior_interval": {"a": [0.0, 2.0]}, "theta_true": {"a": 0.5},
         "learning": {"a": {"unit": "kg", "width_ratio": 4.0, "theta_true_inside": False, "outside_steps": 5}},
         "tube_mean": 0.123456, "solve_ms_median": 1.5, "solve_ms_p95": 2.25, "qp_size": (10, 20),
         "design": {"n_facets_X0": 6, "lambda": 0.9, "w_bar": 0.0123456, "s_stationary_at_prior": 2.5,
                    "a_f": 2.0, "terminal_invariant_at_prior": False, "eta_terminal_invariant": 0.25},
         "breaches": [{"t": 1.0, "theta_before": [1.0], "theta_after": [2.0], "detected_t": 1.1,
                       "detection_delay_steps": 1, "lost_steps": 2, "recovery_s": 0.5}],
         "final_iteration": {"x": 1.23456789, "n": 1234567, "blank": ""},
         "first_breach": {"kind": "QP not solved", "iteration": 1, "step": 4, "t": 0.4}}
    s.update(kw)
    return s


def _printed(capsys, monkeypatch, s, run_dir="RUN") -> dict:
    """The printed table as {row title: value}, each cell whole (a wide console: one line per row)."""
    monkeypatch.setenv("COLUMNS", "400")
    metrics.print_summary(run_dir, s)
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"run directory: {run_dir}"  # never wrapped
    assert lines[1].strip() == f"rlc run: {s['controller']} on {s['plant']} ({s['scenario']}, seed {s['seed']})"
    assert not any("┃" in ln for ln in lines)  # no header row
    cells = [[c.strip() for c in ln.split("│")[1:-1]] for ln in lines if ln.startswith("│")]
    assert all(len(c) == 2 for c in cells) and len({k for k, _ in cells}) == len(cells)
    return dict(cells)


def test_print_summary_shows_every_number(capsys, monkeypatch):
    out = _printed(capsys, monkeypatch, _summary())
    assert out == {
        "iterations x steps": "2 x 20", "total cost": "12.3457", "constraint violations": "1",
        "theta_true outside Theta_k": "2", "infeasible QPs": "3", "falsified set updates": "4",
        "Theta_k (a) [kg]": "[0.25, 0.75]  (prior [0, 2], 4x narrower; true 0.5; outside Theta_k at 5 step(s))",
        "mean tube size": "0.1235", "solve time": "median 1.500 ms, p95 2.250 ms", "QP size": "10 variables x 20 rows",
        "tube design": "X0 6 facets, lambda 0.9, w_bar 0.01235, stationary tube 2.5 (a_f 2), terminal set invariant "
                       "at the prior: no (invariant once eta <= 0.25)",
        "hint": "3 of 80 QPs infeasible (fallback inputs); the stationary tube exceeds the terminal set at the prior, "
                "so near the reference a grown tube no longer fits (try another controller.lam)",
        "parameter jump": "t=1.00 s: [1.0] -> [2.0], detected after 1 step(s), theta_true outside Theta_k for 2 "
                          "step(s), relearned in 0.50 s",
        "last iteration": "x=1.2346, n=1234567", "first breach": "QP not solved at iteration 1 step 4 (t=0.40 s)"}


def _design_row(**kw):
    d = {"n_facets_X0": 6, "lambda": 0.9, "w_bar": 0.01, "s_stationary_at_prior": 1.0, "a_f": 2.0,
         "terminal_invariant_at_prior": True, "eta_terminal_invariant": None}
    d.update(kw)
    return d


def test_print_summary_of_a_failed_run(capsys, monkeypatch):
    out = _printed(capsys, monkeypatch, _summary(
        failure={"kind": "plant_error", "iteration": 1, "step": 3, "message": "boom"}, design=_design_row(),
        sme_infeasible=0, learning={}, total_cost=1.5e-07, final_interval={"a": [0.5, 0.5]},
        breaches=[{"t": 1.0, "theta_before": [1.0], "theta_after": [2.0], "detected_t": None,
                   "detection_delay_steps": None, "lost_steps": 2, "recovery_s": None}]))
    assert out["iterations, steps"] == "1 finished and 1 failed iteration(s), 40 steps"
    assert out["run failed"] == ("plant_error at iteration 1 step 3: boom (2 iteration(s) kept, the failed one up "
                                 "to that step)")
    assert out["total cost"] == "1.5e-07"
    assert out["Theta_k (a)"] == "[0.5, 0.5]  (prior [0, 2], infx narrower; true 0.5)"
    assert out["tube design"].endswith("terminal set invariant at the prior: yes")
    assert out["parameter jump"].endswith(", not detected, theta_true outside Theta_k for 2 step(s), not relearned")
    assert "falsified set updates" not in out and "hint" not in out and "note" not in out


def test_print_summary_notes_and_terminal_checks(capsys, monkeypatch):
    tail = "terminal set invariant at the prior: "
    d = _design_row(s_stationary_at_prior=2.0, terminal_invariant_at_prior=False, eta_terminal_invariant=float("nan"))
    out = _printed(capsys, monkeypatch, _summary(design=d, infeasible=0))
    assert out["note"] == ("the stationary tube exceeds the terminal set at the prior, yet every QP of this run was "
                           "feasible: the planned tubes stayed small enough") and "hint" not in out
    assert out["tube design"].endswith(tail + "no (eta unknown)")
    out = _printed(capsys, monkeypatch, _summary(design=_design_row(terminal_invariant_at_prior=False,
                                                                    eta_terminal_invariant=None)))
    assert out["tube design"].endswith(tail + "no (eta unknown)")
    out = _printed(capsys, monkeypatch, _summary(trials=4, design=_design_row(terminal_invariant_at_prior=None),
                                                 iterations=2, steps=41, learning={"a": {"width_ratio": 3.14159}}),
                   run_dir="r" * 450)
    assert out["iterations, trials"] == "2 iterations, 4 trials of 10 steps"
    assert out["tube design"].endswith(tail + "not checked (no X0 vertices)")
    assert out["Theta_k (a)"] == "[0.25, 0.75]  (prior [0, 2], 3.14x narrower; true 0.5)"
    out = _printed(capsys, monkeypatch, _summary(trials=1, learning={"a": {"theta_true_inside": True}}))
    assert out["iterations, trials"] == "2 iterations, 1 trials of 40 steps"
    assert out["Theta_k (a)"] == "[0.25, 0.75]  (prior [0, 2], 4x narrower; true 0.5)"
    out = _printed(capsys, monkeypatch, _summary(iterations=1, learning={}, final_interval={"a": [None, 0.75]}))
    assert out["iterations x steps"] == "1 x 40"
    assert out["Theta_k (a)"] == "[-, 0.75]  (prior [0, 2], -x narrower; true 0.5)"
    for eta, text in ((-1.0, "no (not even for a point set)"), (0.0, "no (invariant once eta <= 0)")):
        d = _design_row(terminal_invariant_at_prior=False, eta_terminal_invariant=eta)
        out = _printed(capsys, monkeypatch, _summary(design=d, learning={}, iterations=3, steps=7,
                                                     prior_interval={"a": [0.5, 2.5]}))
        assert out["tube design"].endswith(tail + text) and out["iterations x steps"] == "3 x 2"
        assert out["Theta_k (a)"] == "[0.25, 0.75]  (prior [0.5, 2.5], 4x narrower; true 0.5)"
    fin = {f"k{i}": float(i) + 0.5 for i in range(13)}
    out = _printed(capsys, monkeypatch, _summary(final_iteration=fin, solve_ms_median=float("inf"), solve_ms_p95=-1e999,
                                                 first_breach={"kind": "x", "iteration": 0, "step": 0,
                                                               "t": float("inf")}))
    assert out["last iteration"] == ", ".join(f"k{i}={i}.5" for i in range(12))
    assert out["solve time"] == "median inf ms, p95 -inf ms"
    assert out["first breach"] == "x at iteration 0 step 0 (t=inf s)"
    assert metrics.stationary_hint({"infeasible": 2})[1].startswith("2 of 0 QPs")
    assert metrics.stationary_hint({"infeasible": 2, "steps": 5})[1].startswith("2 of 5 QPs")


def test_print_summary_titles_are_bold_on_a_terminal(capsys, monkeypatch):
    monkeypatch.setenv("FORCE_COLOR", "1")
    monkeypatch.setenv("COLUMNS", "400")
    metrics.print_summary("RUN", _summary())
    out = capsys.readouterr().out
    assert "\x1b[1mtotal cost" in out and "\x1b[1mconstraint violations" in out
