"""The comparison layer across runs (issue 26): sweeps that can be told apart (sweep_id / sweep_dir in meta.json,
`--where sweep=`), `rlc compare` over several folders with the oracle found in any of them, the paired per-seed
differences with their bootstrap interval, `--columns`, a LaTeX table that fits one column, and terminal output that
survives a log file (no truncated number, a progress line that never merges with other output).

Two real sweeps of the same configuration (nominal_mpc and lambda_tube, seeds 0-2, 6 steps) into one date folder,
and an oracle sweep beside them: 15 runs of 6 steps, flown once for the module."""
import io
import json
import re

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from rlc_cli.analysis.compare import MIN_PAIRS, paired
from rlc_cli.cli import app

ENV = {"COLUMNS": "80", "NO_COLOR": "1"}
SMALL = ["runner.steps=6", "logging.rerun=false", "logging.print_summary=false"]
SEEDS = "seed=0,1,2"


def invoke(*args, env=None):
    return CliRunner().invoke(app, [str(a) for a in args], env={**ENV, **(env or {})})


@pytest.fixture(scope="module")
def date(tmp_path_factory):
    """date/t1, date/t2: the same two-method sweep twice (one date folder, two sweeps); date/t3: the oracle."""
    root = tmp_path_factory.mktemp("date")
    cache = root / "cache"
    for name, ovr in (("t1", ["controller=nominal_mpc,lambda_tube"]), ("t2", ["controller=nominal_mpc,lambda_tube"]),
                      ("t3", ["controller=nominal_mpc", "controller.oracle=true"])):
        r = invoke("run", "-m", *ovr, SEEDS, f"hydra.sweep.dir={root / 'date' / name}", f"runner.cache_dir={cache}",
                   *SMALL)
        assert r.exit_code == 0, r.output
    return root / "date"


def _jobs(d):
    return sorted(p for p in d.iterdir() if (p / "meta.json").is_file())


def _meta(run):
    return json.loads((run / "meta.json").read_text())


def _csv(*args):
    r = invoke("compare", *args, "--format", "csv")
    assert r.exit_code == 0, r.output
    return pd.read_csv(io.StringIO(r.stdout)).set_index("controller")


def _cost(run):
    return float(pd.concat([pd.read_parquet(f) for f in sorted(run.glob("steps/iter-*.parquet"))])["stage_cost"].sum())


def test_every_job_records_its_sweep(date):
    ids = {}
    for name in ("t1", "t2", "t3"):
        metas = [_meta(j) for j in _jobs(date / name)]
        assert len(metas) == (6 if name != "t3" else 3)
        assert len({m["sweep_id"] for m in metas}) == 1  # one id per `rlc run -m` command
        assert {m["sweep_dir"] for m in metas} == {str((date / name).resolve())}
        assert re.fullmatch(r"[0-9a-f]{8}", metas[0]["sweep_id"])
        ids[name] = metas[0]["sweep_id"]
    assert len(set(ids.values())) == 3
    r = invoke("ls", date, "--plain")
    rows = [ln.split("\t") for ln in r.stdout.splitlines()]
    col = rows[0].index("sweep")
    assert sorted({row[col] for row in rows[1:]}) == sorted(ids.values())


def test_where_sweep_selects_one_of_two_sweeps_in_a_date_folder(date):
    """The README's case: a date folder holding two sweeps of the same configuration is refused (the seeds would be
    pooled); `--where sweep=ID` (or the sweep's folder) selects one, and the oracle is still found in its own
    sweep of that folder, so the cost ratio is there."""
    r = invoke("compare", date)
    assert r.exit_code == 2 and "would be pooled" in r.output and "--where sweep=" in " ".join(r.output.split())
    sid = _meta(_jobs(date / "t2")[0])["sweep_id"]
    for sel in (sid, str(date / "t2"), "t2"):
        t = _csv(date, "--where", f"sweep={sel}")
        assert set(t.index) == {"nominal_mpc", "lambda_tube"} and list(t["runs"]) == [3, 3], sel
        costs = {c: np.mean([_cost(j) for j in _jobs(date / "t2") if _meta(j)["controller"] == c]) for c in t.index}
        oracle = np.mean([_cost(j) for j in _jobs(date / "t3")])
        for c in t.index:
            assert t.loc[c, "cost_ratio"] == pytest.approx(costs[c] / oracle, rel=1e-12)
    ls = invoke("ls", date, "--where", f"sweep={sid}", "--plain")
    assert len(ls.stdout.splitlines()) == 1 + 6
    bad = invoke("compare", date, "--where", "sweep=ffffffff")
    assert bad.exit_code == 2 and "no completed run" in bad.output.lower() or "no run" in bad.output.lower()


def test_compare_over_several_folders_finds_the_oracle_in_any(date):
    alone = _csv(date / "t1")
    assert alone["cost_ratio"].isna().all()  # no oracle run below t1
    for args in ((date / "t1", date / "t3"), (date / "t1", "--oracle", date / "t3")):
        t = _csv(*args)
        oracle = np.mean([_cost(j) for j in _jobs(date / "t3")])
        lc = np.mean([_cost(j) for j in _jobs(date / "t1") if _meta(j)["controller"] == "lambda_tube"])
        assert t.loc["lambda_tube", "cost_ratio"] == pytest.approx(lc / oracle, rel=1e-12)
        assert ("nominal_mpc (oracle)" in t.index) == ("--oracle" not in args)  # --oracle: the denominator only
    r = invoke("compare", date / "t1", date / "t3", "--format", "markdown", "--columns", "method,n,ratio")
    assert r.stdout.splitlines()[0] == "| method | n | cost / oracle |"


def test_paired_differences_to_a_baseline(date):
    """--baseline: per group, the mean per-seed difference in cost and tube to the baseline's runs of the same seed,
    recomputed here from the parquet files; the baseline against itself is exactly 0 with the interval [0, 0]."""
    t = _csv(date / "t1", date / "t3", "--baseline", "controller=lambda_tube")
    assert t.loc["lambda_tube", "d_cost"] == 0 and t.loc["lambda_tube", "d_cost_lo"] == 0
    assert t.loc["lambda_tube", "d_cost_hi"] == 0 and t.loc["lambda_tube", "pairs"] == 3
    per = {(_meta(j)["controller"], _meta(j)["seed"]): _cost(j) for j in _jobs(date / "t1")}
    d = [per["nominal_mpc", s] - per["lambda_tube", s] for s in range(3)]
    assert t.loc["nominal_mpc", "d_cost"] == pytest.approx(np.mean(d), rel=1e-12)
    lo, hi = t.loc["nominal_mpc", "d_cost_lo"], t.loc["nominal_mpc", "d_cost_hi"]
    assert lo <= np.mean(d) <= hi and lo >= min(d) - 1e-15 and hi <= max(d) + 1e-15
    assert np.isnan(t.loc["nominal_mpc", "d_tube"])  # no tube in the nominal MPC
    term = invoke("compare", date / "t1", date / "t3", "--baseline", "controller=lambda_tube", env={"COLUMNS": "250"})
    assert "Δ cost vs controller=lambda_tube" in term.stdout and "0 [0, 0]" in term.stdout
    bad = invoke("compare", date / "t1", "--baseline", "controller=flexible_tube")
    assert bad.exit_code == 2 and "--baseline" in bad.output


def test_the_bootstrap_interval_of_a_known_shift():
    """paired(): identical differences give the degenerate interval, a shift of 0.3 against seed-to-seed noise of
    0.01 is detected (the interval excludes 0 and holds 0.3), noise around 0 is not, fewer than MIN_PAIRS pairs give
    no interval; the same numbers give the same interval (a seeded generator)."""
    assert paired(np.zeros(5)) == (0.0, 0.0, 0.0)
    rng = np.random.default_rng(3)
    shift = 0.3 + 0.01 * rng.standard_normal(8)
    m, lo, hi = paired(shift)
    assert 0 < lo < 0.3 < hi and hi - lo < 0.05 and m == pytest.approx(shift.mean())
    assert paired(shift) == (m, lo, hi)
    noise = 0.01 * rng.standard_normal(8)
    _, lo, hi = paired(noise - noise.mean())
    assert lo < 0 < hi
    m, lo, hi = paired(np.array([0.1, 0.2])[:MIN_PAIRS - 1])
    assert m == pytest.approx(0.15) and np.isnan(lo) and np.isnan(hi)


def _cm_width_pt(text: str) -> float:
    """The width of `text` set in Computer Modern Roman 10 pt (LaTeX's article default), measured with the cmr10
    and cmsy10 fonts matplotlib ships: math symbols from cmsy10, everything else from cmr10."""
    from matplotlib import font_manager
    from matplotlib.ft2font import FT2Font
    fonts = {n: FT2Font(font_manager.findfont(n)) for n in ("cmr10", "cmsy10")}

    def w(s, font):
        f = fonts[font]
        f.set_size(10, 72)
        f.set_text(s)
        return f.get_width_height()[0] / 64.0
    total = 0.0
    for part in re.split(r"(\$[^$]*\$)", text):
        if part.startswith("$"):
            sym = {r"\pm": "\u00b1", r"\times": "\u00d7", r"\theta": "θ", r"\Theta": "Θ", r"\in": "∈"}
            inner = part.strip("$")
            total += sum(w(ch, "cmsy10" if ch in "\u00b1\u00d7∈" else "cmr10")
                         for ch in "".join(sym.get(t, t) for t in re.split(r"(\\[a-zA-Z]+)", inner)))
        else:
            total += w(part.replace(r"\_", "_"), "cmr10")
    return total


def test_the_default_latex_table_fits_one_column(date):
    """The default LaTeX table is the paper's 7 columns (method, n, viol., tube, cost, ratio, ms) and, set in
    cmr10 at 10 pt with its 4 pt \\tabcolsep, fits the 345 pt text width of a one-column article (the old 13-column
    table ran 340 pt past an A4 text width); the rest goes to a second table. No `± 0` for one seed."""
    r = invoke("compare", date / "t1", date / "t3", "--format", "latex")
    main = r.stdout.split(r"\end{table}")[0]
    lines = main.split(r"\toprule")[1].split(r"\bottomrule")[0].replace(r"\midrule", "").splitlines()
    cells = [[c.strip() for c in ln.rstrip("\\ ").split(" & ")] for ln in lines if ln.strip()]
    assert len(cells[0]) == 7 and cells[0] == ["method", "n", "viol.", "tube", "cost", "ratio", "ms"]
    colsep = float(re.search(r"\\setlength\{\\tabcolsep\}\{([\d.]+)pt\}", main)[1])
    width = sum(max(_cm_width_pt(row[i]) for row in cells) for i in range(7)) + 2 * colsep * 7
    assert width <= 345, width
    assert r"\label{tab:compare-more}" in r.stdout
    one = invoke("compare", date / "t1", "--where", "seed=0", "--format", "latex").stdout
    body = one.split(r"\toprule")[1].split(r"\bottomrule")[0]
    assert r"$\pm$" not in body and "n = 1: one run, no spread" in one  # a single seed: the cost alone (n = 1)
    assert "$\\pm$ 0 " not in r.stdout


def test_columns_and_transpose(date):
    r = invoke("compare", date / "t1", "--columns", "method,n,cost,narrow[inv_mass]", "--format", "markdown")
    assert r.stdout.splitlines()[0] == "| method | n | cost | inv_mass narrower |"
    r = invoke("compare", date / "t1", "--columns", "method,cost", "--transpose", "--format", "markdown")
    assert r.stdout.splitlines()[0] == "|  | lambda_tube | nominal_mpc |"
    bad = invoke("compare", date / "t1", "--columns", "method,bogus")
    assert bad.exit_code == 2 and "'bogus' is not a column" in bad.output and "narrow[inv_mass]" in bad.output


def test_a_log_file_gets_every_number_whole(date):
    """Not a terminal (a log file, a pipe): the compare table and the sweep's closing table are as wide as they
    need, so no number is cut to `1.07…`."""
    r = invoke("compare", date / "t1", date / "t3", env={"COLUMNS": "60"})
    assert "…" not in r.stdout
    t = _csv(date / "t1", date / "t3")
    for c in t.index:
        assert f"{t.loc[c, 'cost']:.4g}" in r.stdout
    out = invoke("run", "-m", "controller=nominal_mpc", "seed=0", f"hydra.sweep.dir={date.parent / 'log'}",
                 f"runner.cache_dir={date.parent / 'cache'}", *SMALL, env={"COLUMNS": "40"})
    assert out.exit_code == 0 and "…" not in out.stdout
    cost = _cost(_jobs(date.parent / "log")[0])
    assert f"{cost:.5g}" in out.stdout


def test_the_progress_line_is_erased_around_other_output():
    """In a terminal the sweep's progress line is rewritten in place; any other write (Hydra's job lines) first
    erases it and then draws it again, so the two never run together on one line."""
    from rlc_cli.runner.progress import SweepProgress, _ClearsProgress

    class Tty(io.StringIO):
        def isatty(self):
            return True
    term = Tty()
    p = SweepProgress(".", total=2, stream=term)
    with p.lock:
        p._line = p._drawn = "rlc: sweep 0/2 jobs done"
        term.write("\r" + p._line)
    proxy = _ClearsProgress(term, p)
    proxy.write("[HYDRA] #0 : controller=nominal_mpc\n")
    text = term.getvalue()
    before, after = text.split("[HYDRA]")
    assert before.endswith("\r\x1b[2K") or before.endswith("\r\x1b[K"), repr(before)  # erased first
    assert after.endswith("rlc: sweep 0/2 jobs done"), repr(after)  # then drawn again below
    assert "done[HYDRA]" not in text


def test_round_off_differences_are_a_tie_not_a_finding():
    """Two methods flying the same path differ in cost by the solver's round-off (1e-8 relative): the bootstrap
    interval of such differences excludes 0, but they are a tie, never marked `*`; a real shift still is."""
    from rlc_cli.analysis.compare import _add_paired
    base = [{"seed": s, "cost": 48.8 + s, "tube_size": 0.1} for s in range(5)]
    same = [{"seed": s, "cost": 48.8 + s + 2e-8 * (1 + s), "tube_size": 0.07} for s in range(5)]
    worse = [{"seed": s, "cost": 48.8 + s + 0.05 * (1 + 0.1 * s), "tube_size": 0.2} for s in range(5)]
    rows = [{}, {}, {}]
    _add_paired(rows, {0: base, 1: same, 2: worse}, {0: 0, 1: 0, 2: 0})
    assert rows[0]["d_cost"] == 0 and rows[0]["d_cost_tie"] and not rows[0]["d_cost_sig"]
    assert rows[1]["d_cost_lo"] > 0 and rows[1]["d_cost_tie"] and not rows[1]["d_cost_sig"]
    assert rows[1]["d_tube_sig"] and not rows[1]["d_tube_tie"]  # the tube differs for real
    assert rows[2]["d_cost_sig"] and not rows[2]["d_cost_tie"] and rows[2]["pairs"] == 5


def test_plot_draws_several_folders_together(date, tmp_path):
    """`rlc plot A B` reads its runs from every folder, as compare does (a run reached twice is drawn once); a
    folder that does not exist exits 2 naming it."""
    out = tmp_path / "f.png"
    r = invoke("plot", date / "t1", date / "t3", "-o", out)
    assert r.exit_code == 0, r.output
    assert out.is_file() and "(9 runs)" in r.stdout
    r = invoke("plot", date / "t1", date / "t1", "-o", out)
    assert r.exit_code == 0 and "(6 runs)" in r.stdout, r.output
    r = invoke("plot", date / "t1", date / "nowhere", "-o", out)
    assert r.exit_code == 2 and "nowhere: no such run or directory" in r.output


def test_the_cost_ratio_is_per_scenario(tmp_path):
    """Oracle runs in two scenarios (issue 31: a ratio that pooled every scenario's oracle into one denominator went
    unnoticed): each scenario's row divides by the oracle runs of that scenario and those seeds only."""
    root = tmp_path / "two"
    for name, ovr in (("m", ["controller=lambda_tube"]), ("o", ["controller=nominal_mpc", "controller.oracle=true"])):
        r = invoke("run", "-m", "scenario=mass_drop,wind", *ovr, "seed=0,1", f"hydra.sweep.dir={root / name}",
                   f"runner.cache_dir={tmp_path / 'cache'}", *SMALL)
        assert r.exit_code == 0, r.output
    r = invoke("compare", root, "--format", "csv")
    assert r.exit_code == 0, r.output
    t = pd.read_csv(io.StringIO(r.stdout)).set_index(["scenario", "controller"])
    costs = {}
    for job in _jobs(root / "m") + _jobs(root / "o"):
        scen = json.loads((job / "summary.json").read_text())["scenario"]
        costs.setdefault((scen, "oracle" if job.parent.name == "o" else "lambda_tube"), []).append(_cost(job))
    ratios = {s: np.mean(costs[(s, "lambda_tube")]) / np.mean(costs[(s, "oracle")]) for s in ("mass_drop", "wind")}
    assert abs(ratios["mass_drop"] - ratios["wind"]) > 1e-3  # the two scenarios' ratios differ: a pooled one is wrong
    for s, want in ratios.items():
        assert t.loc[(s, "lambda_tube"), "cost_ratio"] == pytest.approx(want, rel=1e-12), s
        assert t.loc[(s, "nominal_mpc (oracle)"), "cost_ratio"] == pytest.approx(1.0, rel=1e-12)
