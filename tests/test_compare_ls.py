"""`rlc compare` on a real sweep: the table in every format, values recomputed from the parquet files; its selection,
grouping, sorting, duplicate refusal and LaTeX; `rlc ls` columns, sort, JSON and 80-column table; `rlc note`,
`archive`, `rm` (issue 19).

One module fixture flies the runs once: a sweep of the six methods and one of the oracle nominal MPC, seeds 0 and 1
(14 runs of 12 steps). The selection and listing tests read four of them, nominal_mpc with and without the oracle,
copied into a folder of their own and copied again to make a second "sweep" (they had a 4-run sweep of their own
before, the same configurations at 3 steps)."""
import io
import json
import re
import shutil

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from rlc_cli.cli import app

ENV = {"COLUMNS": "80", "NO_COLOR": "1"}


def invoke(*args, env=None):
    return CliRunner().invoke(app, [str(a) for a in args], env={**ENV, **(env or {})})


SMALL = ["runner.steps=12", "logging.rerun=false", "logging.print_summary=false"]
METHODS = ("homothetic_tube", "lambda_tube", "flexible_tube", "efficient_homothetic", "robust_tube", "nominal_mpc")


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """root/methods: the six methods, seeds 0 and 1 (12 runs); root/oracle: nominal_mpc with the oracle, seeds 0
    and 1 (2 runs); every run 12 steps, parquet only."""
    root = tmp_path_factory.mktemp("cmp")
    cache = root / "cache"
    r1 = CliRunner().invoke(app, ["run", "-m", "controller=" + ",".join(METHODS), "seed=0,1",
                                  f"hydra.sweep.dir={root / 'sweep' / 'methods'}", f"runner.cache_dir={cache}", *SMALL])
    r2 = CliRunner().invoke(app, ["run", "-m", "controller=nominal_mpc", "controller.oracle=true", "seed=0,1",
                                  f"hydra.sweep.dir={root / 'sweep' / 'oracle'}", f"runner.cache_dir={cache}", *SMALL])
    assert r1.exit_code == 0 and r2.exit_code == 0, (r1.output, r2.output)
    return root / "sweep"


@pytest.fixture(scope="module")
def sweeps(sweep, tmp_path_factory):
    """root/a: nominal_mpc with and without the oracle, seeds 0 and 1 (4 runs, copied from `sweep`); root/b: a copy
    of a (the same (group, seed) twice under root, as a date folder holding two sweeps)."""
    root = tmp_path_factory.mktemp("cmpls")
    for p in [*(p for p in _runs(sweep / "methods") if "controller=nominal_mpc," in p.name + ","),
              *_runs(sweep / "oracle")]:
        shutil.copytree(p, root / "a" / p.name)
    assert len(_runs(root / "a")) == 4 and sum(map(_oracle, _runs(root / "a"))) == 2
    shutil.copytree(root / "a", root / "b")
    return root


def _runs(d):
    return sorted(p for p in d.iterdir() if (p / "meta.json").is_file())


def _cost(run):
    return float(pd.concat([pd.read_parquet(f) for f in sorted(run.glob("steps/iter-*.parquet"))])["stage_cost"].sum())


def _oracle(run):
    return "controller.oracle=true" in run.name.lower()


def _csv(*args):
    r = invoke("compare", *args, "--format", "csv")
    assert r.exit_code == 0, r.output
    return pd.read_csv(io.StringIO(r.stdout))


def _steps(d):
    return pd.concat([pd.read_parquet(f) for f in sorted(d.glob("steps/iter-*.parquet"))])


def test_csv_values_are_recomputed_from_the_parquet(sweep):
    r = CliRunner().invoke(app, ["compare", str(sweep), "--format", "csv"])
    assert r.exit_code == 0, r.output
    t = pd.read_csv(io.StringIO(r.output)).set_index("controller")
    assert set(t.index) == {*METHODS, "nominal_mpc (oracle)"}
    runs = {c: sorted(p for p in (sweep / "methods").iterdir() if p.is_dir() and f"controller={c}," in p.name + ",")
            for c in METHODS}
    runs["nominal_mpc (oracle)"] = sorted(p for p in (sweep / "oracle").iterdir() if p.is_dir())
    costs = {c: [float(_steps(d)["stage_cost"].sum()) for d in ds] for c, ds in runs.items()}
    for c, ds in runs.items():
        assert len(ds) == 2 and t.loc[c, "runs"] == 2
        assert t.loc[c, "cost"] == pytest.approx(np.mean(costs[c]), rel=1e-12)
        assert t.loc[c, "cost_ratio"] == pytest.approx(np.mean(costs[c]) / np.mean(costs["nominal_mpc (oracle)"]),
                                                       rel=1e-12)
        df = pd.concat([_steps(d) for d in ds])
        assert t.loc[c, "violations"] == int(df["violated"].sum())
        assert t.loc[c, "infeasible"] == int((~df["solved"]).sum())
        ms = df["solve_ms"][df["solve_ms"] > 0]
        assert t.loc[c, "solve_ms_median"] == pytest.approx(ms.median(), rel=1e-12)
        last = [_steps(d).iloc[-1] for d in ds]  # the set of the last step, per parameter in its unit
        widths = [float(r["theta_hi_inv_mass"] - r["theta_lo_inv_mass"]) for r in last]
        assert t.loc[c, "width[inv_mass]"] == pytest.approx(np.mean(widths), rel=1e-12)
        assert t.loc[c, "narrow[inv_mass]"] == pytest.approx(np.mean([(1 / 0.027 - 1 / 0.037) / w for w in widths]),
                                                             rel=1e-9)
    assert t.loc["nominal_mpc (oracle)", "cost_ratio"] == pytest.approx(1.0)
    assert np.isnan(t.loc["nominal_mpc", "tube_size"]) and t.loc["lambda_tube", "tube_size"] > 0
    assert t.loc["lambda_tube", "width[inv_mass]"] < t.loc["robust_tube", "width[inv_mass]"]  # learning shrinks the set
    # conservatism (docs/design-notes.md, "The RAMPC family"): the exact homothetic tube is the tightest of the
    # homothetic family, LC the loosest
    assert t.loc["homothetic_tube", "tube_size"] <= t.loc["efficient_homothetic", "tube_size"] + 1e-9
    assert t.loc["efficient_homothetic", "tube_size"] <= t.loc["lambda_tube", "tube_size"] + 1e-9


def test_markdown_latex_terminal(sweep):
    csv = pd.read_csv(io.StringIO(CliRunner().invoke(app, ["compare", str(sweep), "--format", "csv"]).output))
    md = CliRunner().invoke(app, ["compare", str(sweep), "--format", "markdown"])
    assert md.exit_code == 0
    lines = [ln for ln in md.output.splitlines() if ln.startswith("| quadrotor_altitude")]
    assert len(lines) == 7
    row = next(ln for ln in lines if "| lambda_tube |" in ln).split("|")
    lam = csv.set_index("controller").loc["lambda_tube"]
    assert row[5].strip().startswith(f"{lam['cost']:.4g}") and row[6].strip() == f"{lam['cost_ratio']:.4g}"
    tex = CliRunner().invoke(app, ["compare", str(sweep), "--format", "latex"])
    assert tex.exit_code == 0 and r"\begin{tabular}" in tex.output and r"lambda\_tube" in tex.output
    term = CliRunner().invoke(app, ["compare", str(sweep)])
    assert term.exit_code == 0 and "cost / oracle" in term.output
    bad = CliRunner().invoke(app, ["compare", str(sweep), "--format", "html"])
    assert bad.exit_code == 2 and "--format" in bad.output


def test_group_means_and_the_oracle_ratio(sweeps):
    t = _csv(sweeps / "a").set_index("controller")
    runs = _runs(sweeps / "a")
    nom = [_cost(p) for p in runs if not _oracle(p)]
    ora = [_cost(p) for p in runs if _oracle(p)]
    assert list(t.index) == ["nominal_mpc", "nominal_mpc (oracle)"] and list(t["runs"]) == [2, 2]
    assert t.loc["nominal_mpc", "cost"] == pytest.approx(np.mean(nom), rel=1e-12)
    assert t.loc["nominal_mpc", "cost_std"] == pytest.approx(np.std(nom), rel=1e-9)
    assert t.loc["nominal_mpc", "cost_ratio"] == pytest.approx(np.mean(nom) / np.mean(ora), rel=1e-12)
    assert t.loc["nominal_mpc (oracle)", "cost_ratio"] == pytest.approx(1.0)
    assert "dup" not in t.columns  # no duplicates: no dup column


def test_group_by_where_and_sort(sweeps):
    t = _csv(sweeps / "a", "--group-by", "seed,controller")
    assert list(t.columns[:4]) == ["plant", "scenario", "seed", "controller"] and len(t) == 4
    costs = {(json.loads((p / "meta.json").read_text())["seed"], "nominal_mpc (oracle)" if _oracle(p)
              else "nominal_mpc"): _cost(p) for p in _runs(sweeps / "a")}
    for _, row in t.iterrows():
        assert row["runs"] == 1 and row["cost"] == pytest.approx(costs[(row["seed"], row["controller"])], rel=1e-12)
    w = _csv(sweeps / "a", "--where", "seed=1", "--where", "controller.oracle=false")
    assert list(w["controller"]) == ["nominal_mpc"] and w["runs"].tolist() == [1]
    assert w["cost"].iloc[0] == pytest.approx(costs[(1, "nominal_mpc")], rel=1e-12)
    up = _csv(sweeps / "a", "--group-by", "seed,controller", "--sort", "cost")
    down = _csv(sweeps / "a", "--group-by", "seed,controller", "--sort", "cost", "--desc")
    assert list(up["cost"]) == sorted(costs.values()) and list(down["cost"]) == sorted(costs.values())[::-1]
    bad = invoke("compare", sweeps / "a", "--sort", "bogus")
    assert bad.exit_code == 2 and "--sort: expected one of" in bad.output and "cost_ratio" in bad.output
    none = invoke("compare", sweeps / "a", "--where", "seed=7")
    assert none.exit_code == 2 and "no completed runs" in none.output and "seed=7" in none.output
    bad = invoke("compare", sweeps / "a", "--where", "seed")
    assert bad.exit_code == 2 and "--where: expected key=value" in bad.output


def test_pooled_sweeps_are_refused_or_marked(sweeps):
    r = invoke("compare", sweeps)
    assert r.exit_code == 2, r.output
    err = " ".join(r.stderr.split())
    assert "runs of the same group and seed would be pooled" in err and "--allow-duplicates" in err
    assert "controller=nominal_mpc seed=0: 2 runs (identical configs" in err
    first = _runs(sweeps / "a")[0].name
    assert str(sweeps / "a" / first) in r.stderr.replace("\n", "") and str(sweeps / "b" / first) in \
        r.stderr.replace("\n", "")
    t = _csv(sweeps, "--allow-duplicates").set_index("controller")
    assert list(t["runs"]) == [4, 4] and list(t["dup"]) == [2, 2]
    nom = [_cost(p) for p in _runs(sweeps / "a") if not _oracle(p)]
    assert t.loc["nominal_mpc", "cost"] == pytest.approx(np.mean(nom), rel=1e-12)  # copies: the same mean
    term = invoke("compare", sweeps, "--allow-duplicates", env={"COLUMNS": "250"})
    assert term.exit_code == 0 and "dup: runs of the group that repeat a seed" in term.stdout
    assert term.stderr.count("note: duplicate ") == 4  # 2 groups x 2 seeds


def test_a_dash_is_explained(sweeps):
    r = invoke("compare", sweeps / "a")
    assert r.exit_code == 0
    out = " ".join(r.stdout.split())
    assert "-: not defined for this method or these runs, e.g. tube size of nominal_mpc: the method plans no tube" \
        in out
    md = invoke("compare", sweeps / "a", "--format", "markdown").stdout
    assert "| - |" in md and "-: not defined" in md


def test_latex_booktabs_caption_label(sweeps, tmp_path):
    out = tmp_path / "cmp.tex"
    r = invoke("compare", sweeps / "a", "-o", out)
    assert r.exit_code == 0 and "┃" in r.stdout  # the terminal table on stdout, LaTeX in the .tex file
    tex = out.read_text()
    for s in (r"\begin{table}", r"\toprule", r"\midrule", r"\bottomrule", r"\caption{Comparison of 4 runs",
              r"\label{tab:compare}", r"nominal\_mpc (oracle)", r"quadrotor\_altitude", r"\end{table}"):
        assert s in tex, (s, tex)
    assert re.search(r"\$\d+ \\times \d+\$", tex) and r"$\pm$" in tex and r"\hline" not in tex
    main, more = tex.split(r"\end{table}")[:2]  # the paper's table, then the other columns
    body = main.split(r"\midrule")[1].split(r"\bottomrule")[0].strip().splitlines()
    assert len(body) == 2 and all(ln.count(" & ") == 6 for ln in body)  # 7 columns, one row per group
    assert r"\begin{tabular}{lrrrrrr}" in main and r"\label{tab:compare-more}" in more
    assert "QP size" in more and "infeasible" in more and "ms" in main
    r = invoke("compare", sweeps / "a", "--format", "latex", "--caption", "Costs of 50% runs", "--label", "tab:x")
    assert r"\caption{Costs of 50\% runs}" in r.stdout and r"\label{tab:x}" in r.stdout


def test_reproduce_latex_uses_the_same_writer():
    from rlc_cli.tasks.reproduce import Row, render
    rows = [Row("max |u| of the final input", "<= 40", 39.5, "<= 40", True),
            Row("early dip [s]", "0.15 at j = 20", 0.1, "qualitative: < T*", False, False)]
    tex = render(rows, "latex", title="rlc reproduce sqp_ilc", notes=("a 100 % note",))
    for s in (r"\toprule", r"\bottomrule", r"\caption{rlc reproduce sqp\_ilc: paper vs measured",
              r"\label{tab:sqp_ilc}",
              r"max $|$u$|$ of the final input & $\leq$ 40 & 39.5 & $\leq$ 40 & pass \\",
              r"FAIL (reported)", r"a 100 \% note"):
        assert s in tex, (s, tex)
    r = invoke("reproduce", "sqp_ilc", "--format", "html")
    assert r.exit_code == 2 and "latex" in r.output


def _ls_json(root, *args):
    r = invoke("ls", root, "--json", *args)
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def test_ls_json_has_the_new_fields_and_sorts(sweeps):
    recs = _ls_json(sweeps / "a")
    assert len(recs) == 4
    for rec in recs:
        meta = json.loads((sweeps / "a" / rec["run"] / "meta.json").read_text())
        assert rec["plant"] == "quadrotor_altitude" and rec["status"] == "COMPLETED"
        assert rec["start"] == meta["start"] and rec["duration_s"] == pytest.approx(meta["duration_s"])
        assert rec["cost"] == pytest.approx(_cost(sweeps / "a" / rec["run"]), rel=1e-12)
        assert isinstance(rec["overrides"], list) and rec["notes"] == []
    by_cost = _ls_json(sweeps / "a", "--sort", "cost")
    assert [r["cost"] for r in by_cost] == sorted(r["cost"] for r in recs)
    down = _ls_json(sweeps / "a", "--sort", "duration", "--desc")
    assert [r["duration_s"] for r in down] == sorted((r["duration_s"] for r in recs), reverse=True)
    bad = invoke("ls", sweeps / "a", "--sort", "bogus")
    assert bad.exit_code == 2 and "--sort: expected one of" in bad.output and "duration" in bad.output


def test_ls_at_80_columns_never_wraps_a_status(sweeps):
    r = invoke("ls", sweeps)
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    assert all(len(ln) <= 80 for ln in lines), r.stdout
    assert sum(ln.count("COMPLETED") for ln in lines) == 8  # one whole word per run, none split over lines
    assert not any(re.search(r"\bCOMPL(?!ETED)", ln) for ln in lines), r.stdout
    runs = [ln.split()[0] for ln in lines if "COMPLETED" in ln]  # a long name loses its middle, on one line
    assert all(re.fullmatch(r"[ab]/\d+_controller\S*…\S*seed=\d", name) for name in runs), runs
    title = re.sub(r"\s+", " ", " ".join(lines[:3]))  # the title may wrap (a long temporary path)
    assert "plant quadrotor_altitude" in title  # one plant for all: said once, in the title
    assert "left out to fit:" in r.stdout  # and what did not fit is named
    wide = invoke("ls", sweeps / "a", "--wide")
    head = next(ln for ln in wide.stdout.splitlines() if " status " in ln)
    for c in ("run", "status", "controller", "seed", "start", "duration", "overrides", "cost", "viol"):
        assert re.search(rf"\b{c}\b", head), (c, head)
    assert "narrow[inv_mass]" in head  # the learning per parameter, named by the parameter
    plain = [ln.split("\t") for ln in invoke("ls", sweeps / "a", "--plain").stdout.splitlines()]
    assert plain[0] == ["run", "status", "controller", "scenario", "seed", "overrides", "cost", "viol", "infeas",
                        "narrower", "tags", "error", "sweep"]  # a header row names the columns
    plain = plain[1:]
    assert len(plain) == 4 and all(len(row) == 13 and row[1] == "COMPLETED" for row in plain)


def test_note_round_trip(sweeps, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(_runs(sweeps / "a")[0], run)
    assert invoke("note", run, "first [bold]look[/bold]").exit_code == 0
    assert invoke("note", run, "second").exit_code == 0
    notes = json.loads((run / "meta.json").read_text())["notes"]
    assert [n["text"] for n in notes] == ["first [bold]look[/bold]", "second"] and all("time" in n for n in notes)
    show = invoke("show", run, env={"COLUMNS": "200"})
    assert show.exit_code == 0 and "first [bold]look[/bold]" in show.stdout and "second" in show.stdout
    (rec,) = _ls_json(tmp_path)
    assert [n["text"] for n in rec["notes"]] == ["first [bold]look[/bold]", "second"]
    wide = invoke("ls", tmp_path, "--wide")
    assert "first [bold]look[/bold] | second" in wide.stdout, wide.stdout
    for bad in ("", "  ", "two\nlines", "\x1b[31mred"):
        r = invoke("note", run, bad)
        assert r.exit_code == 2 and "note:" in r.output, (bad, r.output)
    assert len(json.loads((run / "meta.json").read_text())["notes"]) == 2
    r = invoke("note", tmp_path, "x")
    assert r.exit_code == 2 and "is not a run directory" in r.output


def test_archive_moves_and_ls_skips_it(sweeps, tmp_path):
    root = tmp_path / "runs"
    for p in _runs(sweeps / "a")[:2]:
        shutil.copytree(p, root / "day" / p.name)
    first, second = sorted((root / "day").iterdir())
    r = invoke("archive", first, "--root", root)
    assert r.exit_code == 0, r.output
    assert not first.exists() and (root / ".archive" / "day" / first.name / "meta.json").is_file()
    assert [rec["run"] for rec in _ls_json(root)] == [f"day/{second.name}"]
    assert [rec["run"] for rec in _ls_json(root / ".archive")] == [f"day/{first.name}"]
    r = invoke("archive", second, "--root", tmp_path / "elsewhere")
    assert r.exit_code == 2 and "is not under --root" in r.output and second.exists()


def test_rm_refuses_a_non_run_dir_and_without_yes(sweeps, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(_runs(sweeps / "a")[0], run)
    other = tmp_path / "notarun"
    other.mkdir()
    (other / "data.txt").write_text("keep me")
    root = ["--root", tmp_path]  # the runs lie in tmp_path, not in runs/ of the current directory
    r = invoke("rm", other, "--yes", *root)
    assert r.exit_code == 2 and "is not a run directory (no meta.json)" in r.output and (other / "data.txt").exists()
    r = invoke("rm", run, *root)
    assert r.exit_code == 2 and "--yes" in r.output and (run / "meta.json").is_file()
    r = invoke("rm", run, other, "--yes", *root)  # one bad directory: nothing is deleted
    assert r.exit_code == 2 and run.is_dir()
    r = invoke("rm", run, "--yes")  # outside the default --root (runs/): refused
    assert r.exit_code == 2 and "is not inside --root runs" in r.output and run.is_dir()
    r = invoke("rm", run, "--yes", *root)
    assert r.exit_code == 0 and not run.exists() and other.exists()


def test_help_has_no_typer_placeholders():
    import typer.main
    names = sorted(typer.main.get_command(app).commands)
    assert {"compare", "ls", "note", "archive", "rm", "show", "bench", "plot", "reproduce"} <= set(names)
    for name in [None, *(n for n in names if n != "run")]:  # `run --help` is Hydra's help
        r = invoke(*([name] if name else []), "--help", env={"COLUMNS": "100"})
        assert r.exit_code == 0, (name, r.output)
        assert "<bool>" not in r.output and not re.search(r"\{[a-z_]+\}", r.output), (name, r.output)
    show = invoke("show", "--help").output
    assert re.search(r"Usage: \S+ show \[OPTIONS\] RUN_DIR\b", show), show  # the program name: the runner's
    bench = " ".join(invoke("bench", "--help", env={"COLUMNS": "200"}).output.split())
    assert re.search(r"--seed <int range> \[x>=0\] seed of the random initial state", bench), bench
    rep = " ".join(invoke("reproduce", "--help", env={"COLUMNS": "200"}).output.split())
    assert "--runs-dir,--out" in rep and "the FOLDER the run directories go into" in rep and "latex" in rep
    cmp = invoke("compare", "--help", env={"COLUMNS": "100"}).output
    doc = [ln.strip() for ln in cmp.split("Arguments")[0].splitlines()[3:] if ln.strip() and "─" not in ln]
    assert all(len(ln) > 60 for ln in doc[:-1]), doc  # one reflowed paragraph: no line broken short


def test_hydra_help_leaves_out_the_broken_completion_flag():
    r = invoke("run", "--hydra-help")
    assert r.exit_code == 0, r.output
    assert "== Flags ==" in r.output and "--multirun,-m" in r.output
    assert "-sc install" not in r.output and "--shell-completion,-sc :" not in r.output
    assert "rlc --install-completion" in r.output


def test_reproduce_notes_cite_the_repository():
    from pathlib import Path

    from rlc_cli.tasks.reproduce import REGISTRY
    root = Path(__file__).resolve().parents[1]
    for rep in REGISTRY.values():
        for note in rep.notes:
            assert "spec" not in note, (rep.name, note)
            for doc in re.findall(r"docs/[\w.-]+\.md", note):
                assert (root / doc).is_file(), doc
