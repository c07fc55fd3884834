"""analysis/compare.py on run directories written out here (meta.json, summary.json, .hydra/config.yaml and one step
table each; docs/outputs.md's layout): every number of the table worked by hand from the definitions of
docs/metrics.md (the mutants the rest of the suite let live: docs/mutation.md). No run is flown."""

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml
from rlc_cli.analysis import compare as cmp


def write_run(root, name, *, controller="lambda_tube", seed=0, cost=(1.0, 2.0), oracle=False, plant="p",
              scenario="s", status="COMPLETED", solve_ms=(0.0, 2.0), tube=(1.0, 3.0), lo=(0.0, 0.5), hi=(4.0, 1.5),
              true=(1.0, 1.0), violated=(False, True), solved=(True, False), start="2026-01-01T00:00:00",
              horizon=20, prior=(0.0, 4.0), qp=(10, 20), units=None, learn=True):
    d = root / name
    (d / "steps").mkdir(parents=True)
    (d / ".hydra").mkdir()
    meta = {"run_id": name, "status": status, "controller": controller, "plant": plant, "scenario": scenario,
            "seed": seed, "start": start, "iterations_done": 1}
    (d / "meta.json").write_text(json.dumps(meta))
    summ = {"controller": controller, "plant": plant, "scenario": scenario, "seed": seed, "iterations": 1,
            "steps": len(cost), "total_cost": float(sum(cost)), "violations": int(sum(violated)),
            "qp_size": list(qp) if qp else None, "units": units or {"a": "kg"},
            "learning": {"a": {"prior": list(prior)}}}
    (d / "summary.json").write_text(json.dumps(summ))
    cfg = {"controller": {"name": controller, "oracle": oracle, "horizon": horizon},
           "plant": {"name": plant, "mass": 1.0}, "scenario": {"name": scenario}, "seed": seed,
           "runner": {"steps": len(cost), "iterations": 1, "reset": True}}
    (d / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    cols = {"iteration": [0] * len(cost), "step": list(range(len(cost))), "stage_cost": list(cost),
            "violated": list(violated), "solved": list(solved), "solve_ms": list(solve_ms), "tube_s_mean": list(tube)}
    if learn:
        cols.update(theta_lo_a=list(lo), theta_hi_a=list(hi), theta_true_a=list(true))
    t = pa.table(cols)
    pq.write_table(t, d / "steps" / "iter-0000.parquet")
    return d


def test_one_group_and_its_oracle(tmp_path):
    for s in (0, 1):
        write_run(tmp_path, f"lc{s}", seed=s, cost=(1.0, 2.0 + s), solve_ms=(0.0, 2.0 + 2 * s),
                  tube=(1.0, 3.0 + s), true=(1.0, 1.0 + s))
        write_run(tmp_path, f"or{s}", controller="nominal_mpc", oracle=True, seed=s, cost=(0.5, 1.0 + s),
                  tube=(np.nan, np.nan), qp=None)
    table, notes = cmp.compare(tmp_path)
    assert notes == [] and list(table["controller"]) == ["lambda_tube", cmp.ORACLE]
    lc = table.iloc[0].to_dict()
    # costs 3 and 4 (mean 3.5, population std 0.5); oracle costs 1.5 and 2.5 (mean 2): ratio 1.75
    assert (lc["plant"], lc["scenario"], lc["runs"], lc["cost"], lc["cost_std"]) == ("p", "s", 2, 3.5, 0.5)
    assert lc["cost_ratio"] == pytest.approx(1.75) and (lc["violations"], lc["infeasible"]) == (2, 2)
    # solve_ms > 0: 2 and 4: median 3, p95 2 + 0.95 * 2 = 3.9; tube means 2 and 2.5 -> 2.25
    assert (lc["solve_ms_median"], lc["solve_ms_p95"], lc["tube_size"]) == (3.0, pytest.approx(3.9), 2.25)
    # final width 1 of the prior 4: narrow 4; theta* = 2 > 1.5 in seed 1: inside 1 of 2
    assert (lc["qp_size"], lc["narrow[a]"], lc["width[a]"], lc["inside[a]"]) == ("10 x 20", 4.0, 1.0, "1/2")
    orc = table.iloc[1].to_dict()
    assert orc["cost_ratio"] == pytest.approx(1.0) and orc["qp_size"] == "-" and np.isnan(orc["tube_size"])
    assert list(table.columns) == ["plant", "scenario", "controller", "runs", "cost", "cost_std", "cost_ratio",
                                   "violations", "infeasible", "solve_ms_median", "solve_ms_p95", "qp_size",
                                   "tube_size", "narrow[a]", "width[a]", "inside[a]"]
    assert table.attrs["units"] == {"a": "kg"}


def test_ratio_needs_the_oracle_of_every_seed_and_problem(tmp_path):
    write_run(tmp_path, "lc0", seed=0)
    write_run(tmp_path, "lc1", seed=1)
    write_run(tmp_path, "or0", controller="nominal_mpc", oracle=True, seed=0)
    write_run(tmp_path / "elsewhere", "or1", controller="nominal_mpc", oracle=True, seed=1, cost=(1.0, 1.0))
    write_run(tmp_path / "longer", "or1", controller="nominal_mpc", oracle=True, seed=1, cost=(1.0, 1.0, 1.0),
              solve_ms=(1, 1, 1), tube=(1, 1, 1), lo=(0, 0, 0), hi=(1, 1, 1), true=(0, 0, 0),
              violated=(False,) * 3, solved=(True,) * 3)
    table, _ = cmp.compare(tmp_path / "lc0")
    assert np.isnan(table.iloc[0]["cost_ratio"])  # no oracle below the folder
    table, _ = cmp.compare([tmp_path / "lc0", tmp_path / "lc1"], oracle=[tmp_path / "or0", tmp_path / "elsewhere"])
    assert table.iloc[0]["cost_ratio"] == pytest.approx(3.0 / 2.5)  # oracle costs 3 (seed 0) and 2 (seed 1)
    table, _ = cmp.compare([tmp_path / "lc0", tmp_path / "lc1"], oracle=[tmp_path / "or0", tmp_path / "longer"])
    assert np.isnan(table.iloc[0]["cost_ratio"])  # seed 1's oracle flew another problem (3 steps)


def test_newest_oracle_of_a_seed_is_used_with_a_note(tmp_path):
    write_run(tmp_path, "lc0")
    write_run(tmp_path, "or_old", controller="nominal_mpc", oracle=True, cost=(1.0, 1.0), start="2026-01-01")
    write_run(tmp_path, "or_new", controller="nominal_mpc", oracle=True, cost=(2.0, 4.0), start="2026-01-02")
    table, notes = cmp.compare(tmp_path, where=["controller=lambda_tube"])
    assert len(table) == 1 and table.iloc[0]["cost_ratio"] == pytest.approx(0.5)
    assert notes == [f"oracle of seed 0: 2 runs of the same problem, the newest is used ({tmp_path / 'or_new'})"]


def test_scenarios_are_separate_rows_and_sorting(tmp_path):
    write_run(tmp_path, "a", scenario="wind", cost=(5.0, 5.0))
    write_run(tmp_path, "b", scenario="calm", cost=(1.0, 1.0))
    write_run(tmp_path, "c", scenario="calm", controller="robust_tube", cost=(3.0, 1.0), horizon=30)
    table, _ = cmp.compare(tmp_path)
    assert [tuple(r) for r in table[["scenario", "controller", "cost"]].itertuples(index=False)] == [
        ("calm", "lambda_tube", 2.0), ("calm", "robust_tube", 4.0), ("wind", "lambda_tube", 10.0)]
    table, _ = cmp.compare(tmp_path, sort="cost", descending=True)
    assert list(table["cost"]) == [10.0, 4.0, 2.0] and list(table.index) == [0, 1, 2]
    assert "index" not in table.columns
    table, _ = cmp.compare(tmp_path, sort="cost")
    assert list(table["cost"]) == [2.0, 4.0, 10.0]
    with pytest.raises(ValueError, match=r"--sort: expected one of plant, scenario, controller, runs, .* \(got 'x'\)"):
        cmp.compare(tmp_path, sort="x")
    table, _ = cmp.compare(tmp_path, group_by=("controller.horizon", "plant"))
    assert list(table.columns[:3]) == ["plant", "scenario", "controller.horizon"]
    assert list(table["controller.horizon"]) == ["20", "30", "20"] and list(table["runs"]) == [1, 1, 1]


def test_duplicate_seeds_are_refused_or_counted(tmp_path):
    write_run(tmp_path, "a", cost=(1.0, 1.0))
    write_run(tmp_path, "b", cost=(3.0, 3.0), horizon=30)
    with pytest.raises(cmp.Duplicates) as e:
        cmp.compare(tmp_path)
    assert str(e.value).startswith("runs of the same group and seed would be pooled (several sweeps in one folder?):\n"
                                   f"  plant=p scenario=s controller=lambda_tube seed=0: 2 runs (differ in "
                                   f"controller.horizon): {tmp_path / 'a'}, {tmp_path / 'b'}\nselect one sweep")
    table, notes = cmp.compare(tmp_path, allow_duplicates=True)
    assert (table.iloc[0]["runs"], table.iloc[0]["dup"], table.iloc[0]["cost"]) == (2, 1, 4.0)
    assert notes == [f"duplicate plant=p scenario=s controller=lambda_tube seed=0: 2 runs (differ in "
                     f"controller.horizon): {tmp_path / 'a'}, {tmp_path / 'b'}"]
    table, _ = cmp.compare(tmp_path, group_by=("controller", "seed"))  # one seed per group: no duplicate
    assert "dup" not in table.columns and list(table["runs"]) == [2]
    assert cmp.describe_duplicates({("p", "s", "x", 0): [str(tmp_path / "a"), str(tmp_path / "a")]},
                                   ("controller",))[0].endswith("(identical configs (copies or reruns)): "
                                                                f"{tmp_path / 'a'}, {tmp_path / 'a'}")


def test_skipped_runs_are_noted(tmp_path):
    write_run(tmp_path, "good")
    write_run(tmp_path, "failed", status="FAILED", seed=1)
    empty = write_run(tmp_path, "empty", seed=2)
    (empty / "steps" / "iter-0000.parquet").unlink()
    meta = json.loads((empty / "meta.json").read_text())
    (empty / "meta.json").write_text(json.dumps({**meta, "iterations_done": 0}))
    bad = write_run(tmp_path, "bad", seed=3)
    pq.write_table(pa.table({"x": [1]}), bad / "steps" / "iter-0000.parquet")
    write_run(tmp_path, "refused", status="REFUSED", seed=4, controller="robust_tube")
    write_run(tmp_path, "refused2", status="REFUSED", seed=5, controller="robust_tube")
    for r in ("refused", "refused2"):
        m = json.loads((tmp_path / r / "meta.json").read_text())
        (tmp_path / r / "meta.json").write_text(json.dumps({**m, "refused": "no tube\nmore"}))
    damaged = []
    table, notes = cmp.compare(tmp_path, damaged=damaged)
    assert list(table["runs"]) == [1] and len(damaged) == 1 and "KeyError" in damaged[0].reason
    assert sorted(notes) == sorted([f"skipped {tmp_path / 'failed'} (FAILED)",
                                    f"skipped {tmp_path / 'empty'} (no step files)",
                                    f"skipped {tmp_path / 'bad'} (DAMAGED)",
                                    "refused: robust_tube on p/s (2 jobs, no run): no tube"])
    with pytest.raises(FileNotFoundError, match=r"no completed runs under .* with controller=x$"):
        cmp.compare(tmp_path, where=["controller=x"])


def test_paired_differences_to_a_baseline(tmp_path):
    for s, (c_lc, c_rt) in enumerate(((2.0, 3.0), (4.0, 4.0), (6.0, 9.0))):
        write_run(tmp_path, f"lc{s}", seed=s, cost=(c_lc, 0.0), tube=(1.0, 1.0))
        write_run(tmp_path, f"rt{s}", seed=s, controller="robust_tube", cost=(c_rt, 0.0), tube=(2.0, 2.0))
    table, _ = cmp.compare(tmp_path, baseline=["controller=lambda_tube"])
    lc, rt = (table.iloc[i].to_dict() for i in range(2))
    assert table.attrs["baseline"] == "controller=lambda_tube" and list(table.columns[-11:]) == list(cmp.PAIRED)
    assert (lc["d_cost"], lc["d_cost_lo"], lc["d_cost_hi"], lc["d_cost_tie"], lc["d_cost_sig"]) == (
        0.0, 0.0, 0.0, True, False)
    assert (rt["pairs"], rt["d_cost"], rt["d_tube"], rt["d_tube_lo"], rt["d_tube_hi"]) == (3, 4 / 3, 1.0, 1.0, 1.0)
    assert rt["d_tube_sig"] and not rt["d_tube_tie"] and not rt["d_cost_tie"]
    assert 0.0 <= rt["d_cost_lo"] < 4 / 3 < rt["d_cost_hi"] <= 3.0
    with pytest.raises(ValueError, match=r"^--baseline controller=x: no group whose runs all match it$"):
        cmp.compare(tmp_path, baseline=["controller=x"])


def test_paired_bootstrap_limits():
    nan3 = cmp.paired(np.array([]))
    assert all(np.isnan(nan3))
    assert cmp.paired(np.array([2.0, 2.0])) == (2.0, 2.0, 2.0)
    m, lo, hi = cmp.paired(np.array([1.0, 3.0]))
    assert m == 2.0 and np.isnan(lo) and np.isnan(hi)
    m, lo, hi = cmp.paired(np.array([1.0, 2.0, 3.0, 10.0]))
    assert m == 4.0 and 1.0 <= lo < 4.0 < hi <= 10.0
    d = np.random.default_rng(1).normal(1.0, 1.0, 30)
    m, lo, hi = cmp.paired(d)
    se = d.std(ddof=1) / np.sqrt(d.size)  # the bootstrap interval is close to the normal one, mean +- 1.96 se
    assert lo == pytest.approx(m - 1.96 * se, abs=0.4 * se) and hi == pytest.approx(m + 1.96 * se, abs=0.4 * se)
    assert cmp.paired(d, seed=0) == cmp.paired(d) != cmp.paired(d, seed=5)
    _, lo90, hi90 = cmp.paired(d, confidence=0.9)
    assert lo < lo90 < hi90 < hi


def two_methods(tmp_path):
    """lambda_tube (2 seeds, costs 3 and 4, oracle for both: ratio 1.75) and robust_tube (1 seed, no tube, no oracle,
    no learning), on one plant and scenario."""
    for s in (0, 1):
        write_run(tmp_path, f"lc{s}", seed=s, cost=(1.0, 2.0 + s), solve_ms=(0.0, 2.0 + 2 * s), tube=(1.0, 3.0 + s),
                  true=(1.0, 1.0 + s))
        write_run(tmp_path, f"or{s}", controller="nominal_mpc", oracle=True, seed=s, cost=(0.5, 1.0 + s))
    write_run(tmp_path, "rt", controller="robust_tube", seed=5, cost=(1.0, 0.25), tube=(np.nan, np.nan),
              solve_ms=(0, 0), qp=None)
    table, _ = cmp.compare(tmp_path)
    t = table[table["controller"] != cmp.ORACLE].reset_index(drop=True)
    t.attrs = dict(table.attrs)
    t.loc[1, ["narrow[a]", "width[a]", "inside[a]"]] = [np.nan, np.nan, "-"]  # a method that learns nothing
    return t


UNDEF = ("-: not defined for this method or these runs, e.g. cost / oracle of robust_tube: no oracle run "
         "(controller=nominal_mpc controller.oracle=true) of the same problem (plant, scenario, steps) and seeds in "
         "these folders (or --oracle DIR); tube size of robust_tube: the method plans no tube; step ms of "
         "robust_tube: no step solved an optimisation problem")


def test_markdown_table_cell_for_cell(tmp_path):
    t = two_methods(tmp_path)
    md = cmp.render(t, "markdown", columns=["method", "n", "cost", "ratio", "tube", "step_ms", "qp_size", "viol",
                                            "infeasible", "narrow[a]", "width[a]", "inside[a]"])
    lines = md.splitlines()
    assert lines[:4] == [
        "| method | n | cost | cost / oracle | tube size | step ms | QP size | violations | infeasible | a narrower | "
        "a width [kg] | θ* in Θ (a) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
        "| lambda_tube | 2 | 3.5 ± 0.5 | 1.75 | 2.25 | 3 | 10 x 20 | 2 | 2 | 4 | 1 | 1/2 |",
        "| robust_tube | 1 | 1.25 | - | - | - | - | 1 | 1 | - | - | - |"]
    assert lines[4:] == ["", lines[5], "cost: mean ± std over seeds; n = 1: one run, no spread"]
    assert lines[5].startswith(UNDEF.split("; tube size")[0] + "; tube size of robust_tube: the method plans no tube")
    for part in ("step ms of robust_tube: no step solved an optimisation problem",
                 "QP size of robust_tube: the method reports no QP size",
                 "a narrower of robust_tube: the method learns no parameter set, or not this parameter",
                 "a width [kg] of robust_tube: the runs do not learn this parameter",
                 "θ* in Θ (a) of robust_tube: the runs do not learn this parameter"):
        assert "; " + part in lines[5], part


def test_column_selection_and_csv(tmp_path):
    t = two_methods(tmp_path)
    assert cmp.resolve_columns(t, ["paper"]) == list(cmp.PAPER)
    assert cmp.resolve_columns(t, ["screen"]) == [*cmp.PAPER, "infeasible", "narrow[a]", "inside[a]"]
    assert cmp.resolve_columns(t, ["all", "n"]) == [c for c in t.columns if c != "cost_std"]
    assert cmp.resolve_columns(t, ["tube", "method", "tube"]) == ["tube_size", "controller"]
    with pytest.raises(ValueError, match=r"^--columns: 'cost_std' is not a column of this table \(expected some of "
                                         r"plant, scenario, controller, runs, .*, method, n, tube, step_ms, ratio, "
                                         r"viol, all, paper\)$"):
        cmp.resolve_columns(t, ["cost_std"])
    assert cmp.render(t, "csv", columns=["method", "cost"]).splitlines() == [
        "controller,cost,cost_std", "lambda_tube,3.5,0.5", "robust_tube,1.25,0.0"]
    assert cmp.render(t, "csv").splitlines()[0] == ",".join(t.columns)
    t2 = t.assign(plant=["p", "q"])
    assert cmp._groups(t2) == ["plant"] and cmp._groups(t) == []


def test_terminal_table_and_footnotes(tmp_path):
    t = two_methods(tmp_path)
    out = cmp.render(t)
    assert out.splitlines()[0].strip() == "rlc compare: plant p, scenario s"
    assert "│ lambda_tube │ 2 │ 2          │ 2.25      │ 3.5 ± 0.5 │ 1.75          │ 3       │ 2          │ 4" in out
    assert "cost: mean ± std over seeds; n = 1: one run, no spread" in out
    assert cmp.render(t, footnote=False).count("not defined") == 0 and "not defined" in out
    lone = t.iloc[:1].copy()
    lone.attrs = dict(t.attrs)
    assert cmp.footnotes(lone) == []
    notes = cmp.footnotes(t, ["controller", "cost"])
    assert notes == ["cost: mean ± std over seeds; n = 1: one run, no spread"]


def test_cells_of_the_paired_columns():
    row = {"runs": 3, "cost": 1.0, "cost_std": 0.123456, "pairs": 2, "d_cost": 0.5, "d_cost_lo": np.nan,
           "d_cost_hi": np.nan, "d_cost_tie": False, "d_cost_sig": False}
    assert cmp._cell(row, "cost") == "1 ± 0.12"
    assert cmp._cell(row, "d_cost") == "0.5 (n = 2)"
    row.update(d_cost=0.123456, d_cost_lo=0.0456789, d_cost_hi=0.2, d_cost_sig=True)
    assert cmp._cell(row, "d_cost") == "0.123 [0.0457, 0.2] *"
    row.update(d_cost_sig=False)
    assert cmp._cell(row, "d_cost") == "0.123 [0.0457, 0.2]"
    row.update(d_cost_tie=True)
    assert cmp._cell(row, "d_cost") == "0.12 (tie)"
    row.update(d_cost=0.0)
    assert cmp._cell(row, "d_cost") == "0 [0.0457, 0.2]"
    row.update(d_cost=np.nan)
    assert cmp._cell(row, "d_cost") == "-"
    row.update(cost=np.inf)
    assert cmp._cell(row, "cost") == "-"
    assert cmp._cell({"solve_ms_p95": 1.23456}, "solve_ms_p95") == "1.23"
    assert cmp._cell({"narrow[a]": 1.23456}, "narrow[a]") == "1.23"
    assert cmp._cell({"tube_size": 1.23456}, "tube_size") == "1.235"
    assert cmp._fmt(np.float32(2.5)) == "2.5" and cmp._fmt(7) == "7" and cmp._fmt(np.nan) == "-"


def test_headings():
    import pandas as pd
    t = pd.DataFrame({"narrow[wind_az]": [1.0]})
    t.attrs = {"units": {"wind_az": "m/s^2"}, "baseline": "controller=lc"}
    assert cmp.head("narrow[wind_az]", t) == "wind_az narrower"
    assert cmp.head("width[wind_az]", t) == "wind_az width [m/s^2]"
    assert cmp.head("inside[wind_az]", t) == "θ* in Θ (wind_az)"
    assert cmp.head("width[b]", t) == "b width [-]"
    assert cmp.head("d_cost", t) == "Δ cost vs controller=lc" and cmp.head("d_tube", t) == "Δ tube vs controller=lc"
    assert cmp.head("d_tube", pd.DataFrame()) == "Δ tube vs baseline"
    assert cmp.head("solve_ms_p95", t) == "step ms (p95)" and cmp.head("other[x]", t) == "other[x]"
    assert cmp._param("narrow[a[1]]") == ("narrow", "a[1]") and cmp._param("narrow") is None
    assert cmp._param("x]") is None


LATEX_SMALL = [
    '\\begin{table}[htbp]',
    '\\centering',
    '\\caption{C}',
    '\\label{tab:x}',
    '\\begin{tabular}{lrrlr}',
    '\\toprule',
    'method & n & cost & QP size & a narrower \\\\',
    '\\midrule',
    'lambda\\_tube & 2 & 3.5 $\\pm$ 0.5 & $10 \\times 20$ & 4 \\\\',
    'robust\\_tube & 1 & 1.25 & - & - \\\\',
    '\\bottomrule',
    '\\end{tabular}',
    '\\par\\smallskip',
    ('{\\footnotesize -: not defined for this method or these runs, e.g. QP size of robust\\_tube: the metho'
     'd reports no QP size; a narrower of robust\\_tube: the method learns no parameter set, or not this pa'
     'rameter \\\\ cost: mean $\\pm$ std over seeds; n = 1: one run, no spread}'),
    '\\end{table}',
]
LATEX_TRANSPOSED = [
    '\\begin{table}[htbp]',
    '\\centering',
    '\\caption{C}',
    '\\label{tab:x}',
    '\\begin{tabular}{lrr}',
    '\\toprule',
    ' & lambda\\_tube & robust\\_tube \\\\',
    '\\midrule',
    'n & 2 & 1 \\\\',
    'cost & 3.5 $\\pm$ 0.5 & 1.25 \\\\',
    '\\bottomrule',
    '\\end{tabular}',
    '\\end{table}',
]
LATEX_PAPER = [
    '\\begin{table}[htbp]',
    '\\centering',
    '\\setlength{\\tabcolsep}{4pt}',
    ('\\caption{Comparison of 3 runs (plant p, scenario s): n: seeds per method; viol.: constraint violatio'
     'ns (steps, summed); tube: mean tube size; cost: mean $\\pm$ std over seeds; ratio: cost / the perfect'
     "-knowledge nominal MPC's over the same seeds; ms: median step time (docs/metrics.md).}"),
    '\\label{tab:compare}',
    '\\begin{tabular}{lrrrrrr}',
    '\\toprule',
    'method & n & viol. & tube & cost & ratio & ms \\\\',
    '\\midrule',
    'lambda\\_tube & 2 & 2 & 2.25 & 3.5 $\\pm$ 0.5 & 1.75 & 3 \\\\',
    'robust\\_tube & 1 & 1 & - & 1.25 & - & - \\\\',
    '\\bottomrule',
    '\\end{tabular}',
    '\\par\\smallskip',
    ('{\\footnotesize -: not defined for this method or these runs, e.g. tube size of robust\\_tube: the met'
     'hod plans no tube; cost / oracle of robust\\_tube: no oracle run (controller=nominal\\_mpc controller.'
     'oracle=true) of the same problem (plant, scenario, steps) and seeds in these folders (or --oracle DI'
     'R); step ms of robust\\_tube: no step solved an optimisation problem \\\\ cost: mean $\\pm$ std over see'
     'ds; n = 1: one run, no spread}'),
    '\\end{table}',
    '',
    '\\begin{table}[htbp]',
    '\\centering',
    '\\caption{Comparison (continued): the other columns (docs/metrics.md).}',
    '\\label{tab:compare-more}',
    '\\begin{tabular}{lrr}',
    '\\toprule',
    ' & lambda\\_tube & robust\\_tube \\\\',
    '\\midrule',
    'infeasible & 2 & 1 \\\\',
    'step ms (p95) & 3.9 & - \\\\',
    'QP size & $10 \\times 20$ & - \\\\',
    'a narrower & 4 & - \\\\',
    'a width [kg] & 1 & - \\\\',
    '$\\theta$* in $\\Theta$ (a) & 1/2 & - \\\\',
    '\\bottomrule',
    '\\end{tabular}',
    '\\par\\smallskip',
    ('{\\footnotesize -: not defined for this method or these runs, e.g. step ms (p95) of robust\\_tube: no '
     'step solved an optimisation problem; QP size of robust\\_tube: the method reports no QP size; a narro'
     'wer of robust\\_tube: the method learns no parameter set, or not this parameter; a width [kg] of robu'
     'st\\_tube: the runs do not learn this parameter; $\\theta$* in $\\Theta$ (a) of robust\\_tube: the runs '
     'do not learn this parameter}'),
    '\\end{table}',
]


def test_latex_tables_line_for_line(tmp_path):
    """The cells are those of the markdown test, escaped (docs/metrics.md); the default is the paper's columns with
    short headings and a 4 pt column gap, then the rest transposed (6 columns > 2 rows) under the -more label."""
    t = two_methods(tmp_path)
    cols = ["method", "n", "cost", "qp_size", "narrow[a]"]
    assert cmp.render(t, "latex", columns=cols, caption="C", label="tab:x").split("\n") == LATEX_SMALL
    assert cmp.render(t, "latex", columns=["method", "n", "cost"], caption="C", label="tab:x", transpose=True,
                      footnote=False).split("\n") == LATEX_TRANSPOSED
    assert cmp.render(t, "latex").split("\n") == LATEX_PAPER


def _paired_row(base_costs, costs, seeds=None, base_seeds=None):
    """_add_paired on one row (1) against its baseline row (0): per-seed costs, tube 1 everywhere."""
    seeds = list(range(len(costs))) if seeds is None else seeds
    base_seeds = list(range(len(base_costs))) if base_seeds is None else base_seeds
    members = {0: [{"seed": s, "cost": c, "tube_size": 1.0} for s, c in zip(base_seeds, base_costs)],
               1: [{"seed": s, "cost": c, "tube_size": 1.0} for s, c in zip(seeds, costs)], 2: []}
    rows = [{}, {}, {}]
    cmp._add_paired(rows, members, {0: 0, 1: 0})  # row 2: no baseline in its plant and scenario
    assert rows[2]["pairs"] == 0 and all(np.isnan(rows[2][k]) for k in ("d_cost", "d_cost_lo", "d_cost_hi"))
    assert not rows[2]["d_cost_tie"] and not rows[2]["d_cost_sig"]
    return rows[1]


def test_paired_significance_and_ties():
    sig = lambda r: (r["d_cost_tie"], r["d_cost_sig"])  # noqa: E731
    assert sig(_paired_row([1.0] * 3, [1.5] * 3)) == (False, True)  # identical differences 0.5: [0.5, 0.5]
    assert sig(_paired_row([1.0] * 3, [0.5] * 3)) == (False, True)  # [-0.5, -0.5]
    assert sig(_paired_row([1.0] * 3, [1.0 + 1e-9] * 3)) == (True, False)  # within 1e-6 of the baseline: a tie
    r = _paired_row([1.0] * 3, [1.0, 1.0, 1.5])  # BCa interval [0, 0.5] (the all-baseline resample): touches 0
    assert (r["d_cost_lo"], r["d_cost_hi"], sig(r)) == (0.0, 0.5, (False, False))
    r = _paired_row([1.0] * 3, [1.0, 1.0, 0.5])  # [-0.5, 0]
    assert (r["d_cost_lo"], r["d_cost_hi"], sig(r)) == (-0.5, 0.0, (False, False))
    thr = cmp.TIE_RTOL * 1e-12  # a baseline of 0: the tolerance of a cost of 1e-12
    assert _paired_row([0.0] * 3, [thr] * 3)["d_cost_tie"] and not _paired_row([0.0] * 3, [1e-10] * 3)["d_cost_tie"]
    assert _paired_row([4.0] * 3, [4.0 + 2e-6] * 3)["d_cost_tie"]  # 2e-6 <= 1e-6 * 4


def test_paired_over_the_shared_seeds_in_seed_order():
    from scipy.stats import bootstrap
    r = _paired_row([1.0, 2.0, 3.0, 9.0], [2.0, 2.5, 5.0], seeds=[10, 2, 3], base_seeds=[2, 3, 10, 11])
    d = np.array([2.0 - 3.0, 2.5 - 1.0, 5.0 - 2.0])  # the shared seeds sorted as text: "10", "2", "3"
    ci = bootstrap((d,), np.mean, confidence_level=0.95, n_resamples=9999, method="BCa", vectorized=True,
                   random_state=np.random.default_rng(0)).confidence_interval
    assert r["pairs"] == 3 and r["d_cost"] == pytest.approx(d.mean())
    assert (r["d_cost_lo"], r["d_cost_hi"]) == (pytest.approx(ci.low), pytest.approx(ci.high))


def test_baseline_of_several_groups_is_the_one_sharing_the_other_keys(tmp_path):
    for h in (20, 30):
        for s in range(2):
            write_run(tmp_path, f"lc{h}_{s}", seed=s, horizon=h, cost=(1.0, float(h)))
            write_run(tmp_path, f"rt{h}_{s}", seed=s, horizon=h, controller="robust_tube", cost=(1.0, h + 1.0 + s))
    table, _ = cmp.compare(tmp_path, group_by=("controller", "controller.horizon"),
                           baseline=["controller=lambda_tube"])
    got = {(r["controller"], r["controller.horizon"]): r["d_cost"] for _, r in table.iterrows()}
    assert got == {("lambda_tube", "20"): 0.0, ("lambda_tube", "30"): 0.0, ("robust_tube", "20"): 1.5,
                   ("robust_tube", "30"): 1.5}
    msg = ("--baseline controller=lambda_tube: 2 groups of p/s match it; add a condition (e.g. "
           "controller.horizon=20)")
    table, _ = cmp.compare(tmp_path, group_by=("controller", "controller.horizon"),
                           baseline=["controller=lambda_tube", "controller.horizon=30"])
    assert sorted(table["d_cost"]) == [-10.0, -8.5, 0.0, 1.5]
    assert table.attrs["baseline"] == "controller=lambda_tube controller.horizon=30"
    with pytest.raises(ValueError, match=r"^--baseline a=1 b=2: no group whose runs all match it$"):
        cmp.compare(tmp_path, baseline=["a=1", "b=2"], group_by=("controller", "controller.horizon"))
    write_run(tmp_path, "rt40", horizon=40, controller="robust_tube")  # shares no horizon with a baseline
    with pytest.raises(ValueError) as e:
        cmp.compare(tmp_path, group_by=("controller", "controller.horizon"), baseline=["controller=lambda_tube"])
    assert str(e.value) == msg


def test_baseline_footnote_and_group_names(tmp_path):
    write_run(tmp_path, "lc", cost=(1.0, 1.0))
    write_run(tmp_path, "rt", controller="robust_tube", cost=(1.0, 2.0), tube=(np.nan, np.nan))
    table, _ = cmp.compare(tmp_path, baseline=["controller=lambda_tube"], group_by=("controller", "runner.x"))
    notes = cmp.footnotes(table)
    assert notes[0].startswith("-: not defined for this method or these runs, e.g. runner.x of lambda_tube -: "
                               "no value; ") and "; Δ tube vs controller=lambda_tube of robust_tube -: " in notes[0]
    assert notes[1:] == ["cost: mean ± std over seeds; n = 1: one run, no spread",
                         "Δ: mean over the shared seeds of the paired difference to controller=lambda_tube [95% "
                         "bootstrap interval over seeds]; *: the interval excludes 0; tie: every per-seed "
                         "difference within 1e-06 of the baseline (solver round-off) (docs/metrics.md)"]
    table, _ = cmp.compare(tmp_path, group_by=(), allow_duplicates=True)
    assert cmp.footnotes(table, ["tube_size"]) == ["-: not defined for this method or these runs, e.g. tube size "
                                                   "of s: the method plans no tube"]


def test_dup_footnote_and_duplicate_listing(tmp_path):
    for name, seed, h in (("a", 2, 20), ("b", 2, 30), ("c", 10, 20), ("d", 10, 30)):
        write_run(tmp_path, name, seed=seed, horizon=h, cost=(1.0, 1.0))
    table, notes = cmp.compare(tmp_path, allow_duplicates=True)
    assert notes == [f"duplicate plant=p scenario=s controller=lambda_tube seed={s}: 2 runs (differ in "  # as text
                     f"controller.horizon): {tmp_path / a}, {tmp_path / b}" for s, a, b in ((10, "c", "d"),
                                                                                           (2, "a", "b"))]
    dup = "dup: runs of the group that repeat a seed of another run of the group (pooled by --allow-duplicates; " \
          "listed in the notes)"
    assert cmp.footnotes(table, ["controller", "dup"]) == [dup] and table.iloc[0]["dup"] == 2
    one = table.assign(dup=[1])
    assert cmp.footnotes(one, ["controller", "dup"]) == [dup]
    assert cmp.footnotes(table.assign(dup=[0]), ["controller", "dup"]) == []
    assert cmp.footnotes(table, ["controller"]) == []


def test_differing_keys_leave_out_the_output_dir_and_hydra(tmp_path):
    a, b = write_run(tmp_path, "a"), write_run(tmp_path, "b", horizon=30)
    for d, v in ((a, 1), (b, 2)):
        cfg = yaml.safe_load((d / ".hydra" / "config.yaml").read_text())
        cfg.update(out_dir=str(d), hydra={"run": {"dir": str(d)}}, k1=v, k2=v, k3=v, k4=v, k5=v, k6=v)
        (d / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    assert cmp.differing([str(a), str(b)]) == ["controller.horizon", "k1", "k2", "k3", "k4", "k5", "k6"]
    (line,) = cmp.describe_duplicates({("p", "s", "x", 0): [str(a), str(b)]}, ("controller",))
    assert line == (f"plant=p scenario=s controller=x seed=0: 2 runs (differ in controller.horizon, k1, k2, k3, k4, "
                    f"k5): {a}, {b}")


def test_percentile_interval_where_bca_is_undefined(monkeypatch):
    """BCa undefined (its interval not finite): the percentile interval of the same resamples (docs/metrics.md)."""
    import scipy.stats
    real = scipy.stats.bootstrap
    calls = []

    def fake(data, statistic, **kw):
        calls.append(kw["method"])
        if kw["method"] == "BCa":
            from types import SimpleNamespace
            return SimpleNamespace(confidence_interval=SimpleNamespace(low=np.nan, high=1.0))
        return real(data, statistic, **kw)
    monkeypatch.setattr(scipy.stats, "bootstrap", fake)
    d = np.random.default_rng(7).normal(2.0, 1.0, 25)  # many distinct resample means: the seed shows
    m, lo, hi = cmp.paired(d, confidence=0.9, seed=3)
    ci = real((d,), np.mean, confidence_level=0.9, n_resamples=9999, method="percentile", vectorized=True,
              random_state=np.random.default_rng(3)).confidence_interval
    assert calls == ["BCa", "percentile"] and (m, lo, hi) == (d.mean(), ci.low, ci.high)


def test_single_pair_and_table_helpers(tmp_path):
    import pandas as pd
    assert cmp.paired(np.array([2.0])) == (2.0, 2.0, 2.0)
    assert cmp.head("width[b]", pd.DataFrame({"width[b]": [1.0]})) == "b width [-]"
    assert cmp._fmt(1.23456) == "1.235"
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        write_run(tmp_path, name, seed=seed, horizon=20 + len(name) * (name == "b"))
    table, _ = cmp.compare(tmp_path, allow_duplicates=True)
    assert cmp.resolve_columns(table, ["paper"]) == ["controller", "runs", "dup", "violations", "tube_size", "cost",
                                                     "cost_ratio", "solve_ms_median"]
    assert cmp.resolve_columns(table, ["infeasible", "all"])[:2] == ["infeasible", "plant"]
    assert cmp.resolve_columns(table, ["infeasible", "paper"])[:2] == ["infeasible", "controller"]
    assert cmp.resolve_columns(table, ["infeasible", "screen"])[:2] == ["infeasible", "controller"]



def _meta(d, **kw):
    (d / "meta.json").write_text(json.dumps({**json.loads((d / "meta.json").read_text()), **kw}))


def _summary(d, **kw):
    s = json.loads((d / "summary.json").read_text())
    s.update(kw)
    (d / "summary.json").write_text(json.dumps({k: v for k, v in s.items() if v is not None}))


def test_run_metrics_from_the_step_table(tmp_path):
    from rlc_cli.analysis.runs import load_run
    three = dict(cost=(1.0, 1.0, 1.0), solve_ms=(0.5, 0.0, 3.0), tube=(1.0, 1.0, 4.0), lo=(0.0, 0.5, 1.0),
                 hi=(4.0, 3.0, 1.5), true=(1.0, 1.0, 1.0 - 1e-9), violated=(False,) * 3, solved=(True, True, False))
    d = write_run(tmp_path, "a", prior=(1.0, 5.0), **three)
    m = cmp.run_metrics(load_run(d))
    assert (m["infeasible"], list(m["solve_ms"]), m["tube_size"]) == (1, [0.5, 3.0], 2.0)
    assert m["learning"] == {"a": (8.0, 0.5, True)} and m["start"] == "2026-01-01T00:00:00"
    b = write_run(tmp_path, "b", **{**three, "true": (1.0, 1.0, 1.5 + 1e-9)}, prior=(0.0, 0.5))
    _summary(b, learning=None, prior_interval={"a": [0.0, 0.5]})  # an older run: the prior from prior_interval
    assert cmp.run_metrics(load_run(b))["learning"] == {"a": (1.0, 0.5, True)}
    for prior in ([0.0, None], [0.0, 1.0, 2.0]):  # no usable prior: no ratio
        _summary(b, learning={"a": {"prior": prior}})
        assert np.isnan(cmp.run_metrics(load_run(b))["learning"]["a"][0])
    c = write_run(tmp_path, "c", **{**three, "lo": (0, 0, 1.0), "hi": (4, 4, 1.0), "true": (0, 0, 1.0 - 2e-9)},
                  prior=(0.0, 0.5))
    assert cmp.run_metrics(load_run(c))["learning"]["a"][0] == np.inf and not cmp.run_metrics(load_run(c))[
        "learning"]["a"][2]
    _summary(c, learning={"a": {"prior": [1.0, 1.0]}})
    assert np.isnan(cmp.run_metrics(load_run(c))["learning"]["a"][0])
    e = write_run(tmp_path, "e", **{**three, "true": (1.0, 1.0, 1.5 + 2e-9)})
    assert cmp.run_metrics(load_run(e))["learning"]["a"][2] is False
    f = write_run(tmp_path, "f", **{**three, "true": (1.0, 1.0, 1.0 - 0.5e-9)})
    assert cmp.run_metrics(load_run(f))["learning"]["a"][2] is True


def test_labels_from_config_or_meta(tmp_path):
    from rlc_cli.analysis.runs import load_run
    d = write_run(tmp_path, "a", controller="nominal_mpc")
    assert cmp._label(load_run(d)) == "nominal_mpc"
    (d / ".hydra" / "config.yaml").write_text(yaml.safe_dump({"controller": {"oracle": True}}))
    assert cmp._label(load_run(d)) == cmp.ORACLE  # the name from meta.json
    (d / ".hydra" / "config.yaml").write_text(yaml.safe_dump({"controller": {"name": "lambda_tube", "oracle": True}}))
    assert cmp._label(load_run(d)) == "lambda_tube"
    (d / ".hydra" / "config.yaml").write_text(yaml.safe_dump({"plant": {}}))
    _meta(d, controller=None)
    m = json.loads((d / "meta.json").read_text())
    del m["controller"]
    (d / "meta.json").write_text(json.dumps(m))
    assert cmp._label(load_run(d)) == "?"


def test_compare_details_warning_free(tmp_path):
    import warnings
    write_run(tmp_path, "lc", cost=(1.0, 1.0), units={"b": "m"})
    write_run(tmp_path, "rt", controller="robust_tube", cost=(2.0, 2.0), solve_ms=(0, 0), learn=False,
              units={"b": "m"})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no mean or median of an empty list
        table, _ = cmp.compare([tmp_path, tmp_path], group_by=("plant", "controller"))  # a folder twice: once
    assert list(table.columns[:3]) == ["plant", "scenario", "controller"] and list(table["runs"]) == [1, 1]
    assert list(table["controller"]) == ["lambda_tube", "robust_tube"]
    assert cmp.group_columns(("scenario", "plant", "controller")) == ["plant", "scenario", "controller"]
    rt = table.iloc[1]
    assert np.isnan(rt["narrow[a]"]) and np.isnan(rt["width[a]"]) and rt["inside[a]"] == "-"
    assert np.isnan(rt["solve_ms_median"]) and np.isnan(rt["solve_ms_p95"]) and table.attrs["units"] == {"a": "-"}
    with pytest.raises(FileNotFoundError) as e:
        cmp.compare([tmp_path / "none1", tmp_path / "none2"])
    assert str(e.value) == f"no completed runs under {tmp_path / 'none1'}, {tmp_path / 'none2'}"
    with pytest.raises(FileNotFoundError, match=r" with controller=x seed=0$"):
        cmp.compare(tmp_path, where=["controller=x", "seed=0"])


def test_refused_jobs_are_one_note_per_method(tmp_path):
    """A REFUSED job's reason is the first line of meta.json's `refused`, at most 300 characters; a meta.json
    without one gives an empty reason (it raised IndexError before)."""
    write_run(tmp_path, "ok")
    for name, c, why in (("r1", "robust_tube", None), ("r2", "flexible_tube", "x" * 400 + "\nsecond line"),
                         ("r3", "robust_tube", ""), ("r4", "flexible_tube", "x"), ("r5", "flexible_tube", "x")):
        d = write_run(tmp_path, name, controller=c, status="REFUSED")
        if why is not None:
            _meta(d, refused=why)
    _, notes = cmp.compare(tmp_path)
    assert notes == [f"refused: flexible_tube on p/s (3 jobs, no run): {'x' * 300}",
                     "refused: robust_tube on p/s (2 jobs, no run): "]


def test_oracle_choice_and_damaged_oracles(tmp_path):
    write_run(tmp_path / "runs", "lc", cost=(1.0, 3.0))
    o = tmp_path / "oracles"
    write_run(o, "o1", controller="nominal_mpc", oracle=True, cost=(1.0, 1.0), start="2026-01-01")
    write_run(o, "o2", controller="nominal_mpc", oracle=True, cost=(1.0, 3.0), start="2026-01-03")
    write_run(o, "o3", controller="nominal_mpc", oracle=True, cost=(4.0, 4.0), start="2026-01-02")
    nostart = write_run(o, "o4", controller="nominal_mpc", oracle=True, cost=(8.0, 8.0))
    m = json.loads((nostart / "meta.json").read_text())
    del m["start"]
    (nostart / "meta.json").write_text(json.dumps(m))
    bad = write_run(o, "o5", controller="nominal_mpc", oracle=True, seed=1)
    pq.write_table(pa.table({"x": [1]}), bad / "steps" / "iter-0000.parquet")
    write_run(o, "o6", controller="nominal_mpc", oracle=True, status="FAILED", cost=(0.1, 0.1))
    damaged = []
    table, notes = cmp.compare(tmp_path / "runs", oracle=[o], damaged=damaged)
    assert table.iloc[0]["cost_ratio"] == pytest.approx(1.0)  # o2, the newest of 4 (a run without start: oldest)
    assert notes[-1] == f"oracle of seed 0: 4 runs of the same problem, the newest is used ({o / 'o2'})"
    assert [d.name for d in damaged] == ["steps/"] and "KeyError" in damaged[0].reason


def test_refusal_text_of_several_duplicates(tmp_path):
    for name, seed, h in (("a", 10, 20), ("b", 10, 30), ("c", 2, 20), ("d", 2, 30)):
        write_run(tmp_path, name, seed=seed, horizon=h)
    with pytest.raises(cmp.Duplicates) as e:
        cmp.compare(tmp_path)
    line = "plant=p scenario=s controller=lambda_tube seed={}: 2 runs (differ in controller.horizon): {}, {}"
    assert str(e.value) == (
        "runs of the same group and seed would be pooled (several sweeps in one folder?):\n  "
        + line.format(10, tmp_path / "a", tmp_path / "b") + "\n  " + line.format(2, tmp_path / "c", tmp_path / "d")
        + "\nselect one sweep with --where sweep=ID (rlc ls shows the sweep column), split the groups with "
        "--group-by, or pass --allow-duplicates to pool them (marked in the dup column)")



def test_cells_alignment_and_captions(tmp_path):
    row = {"pairs": 4, "d_tube": 0.123456, "d_tube_lo": np.nan, "d_tube_hi": 1.0, "d_tube_tie": False,
           "d_tube_sig": False}
    assert cmp._cell(row, "d_tube") == "0.123 (n = 4)"
    row.update(d_tube_lo=0.0456789, d_tube_hi=0.23456)
    assert cmp._cell(row, "d_tube") == "0.123 [0.0457, 0.235]"
    assert cmp._cell({"controller": "a\nb"}, "controller") == "a b"
    assert [cmp._align(c) for c in ("plant", "scenario", "controller", "qp_size", "controller.horizon", "d_cost",
                                    "cost", "narrow[a]")] == ["l", "l", "l", "l", "l", "r", "r", "r"]
    t = two_methods(tmp_path)
    for c in ("d_tube", "d_cost"):
        paired_cols = {c: [1.0, 1.0], f"{c}_lo": [0.0, 0.0], f"{c}_hi": [2.0, 2.0], f"{c}_sig": [False, False],
                       f"{c}_tie": [False, False], "pairs": [2, 2]}
        notes = cmp.footnotes(t.assign(**paired_cols), ["controller", c])
        assert notes[-1].startswith("Δ: mean over the shared seeds"), c
    long = ("n seeds per method, constraint violations (steps, summed), mean tube size, mean cost ± std over seeds, "
            "cost relative to the perfect-knowledge nominal MPC, median step time in ms (docs/metrics.md).").replace(
                "±", r"$\pm$")  # latex.escape
    cap = lambda tex: next(ln for ln in tex.split("\n") if ln.startswith("\\caption"))  # noqa: E731
    assert cap(cmp.render(t, "latex", columns=["plant", "method", "n"])) == \
        "\\caption{Comparison of 3 runs (scenario s): " + long + "}"
    assert cap(cmp.render(t, "latex", columns=["plant", "scenario", "method"])) == \
        "\\caption{Comparison of 3 runs: " + long + "}"
    one = t.iloc[:1].copy()
    one.attrs = dict(t.attrs)
    assert cap(cmp.render(one, "latex", columns=["method"])) == \
        "\\caption{Comparison of 2 runs (plant p, scenario s): " + long + "}"
    two = t.assign(plant=["p", "q"])
    assert cap(cmp.render(two, "latex", columns=["method"])) == \
        "\\caption{Comparison of 3 runs (scenario s): " + long + "}"
    heads, body, align = cmp._grid(t.assign(h=["20", "30"]), ["controller", "h", "runs"], True)
    assert (heads, body, align) == (["", "lambda_tube 20", "robust_tube 30"], [["n", "2", "1"]], "lrr")


def test_a_run_whose_step_files_do_not_concatenate_is_skipped(tmp_path):
    write_run(tmp_path, "good")
    bad = write_run(tmp_path, "bad", seed=1)
    pq.write_table(pa.table({"other": ["x"]}), bad / "steps" / "iter-0001.parquet")
    _meta(bad, iterations_done=2)
    damaged = []
    table, notes = cmp.compare(tmp_path, damaged=damaged)
    assert list(table["runs"]) == [1] and notes == [f"skipped {bad} (DAMAGED)"]
    assert len(damaged) == 1 and damaged[0].name == "steps/"
