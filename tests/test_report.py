"""`rlc report FOLDER... -o report.html` (rlc_cli/analysis/report.py): one static page per sweep, built from the run
directories. Checked against what the other commands say of the same folders: the table is `rlc compare`'s (cell
for cell), every run directory on disk is a row with the status its meta.json stores, refused and failed runs carry
their reason, the figures are inline SVG, and the page needs no server, script or network. The browser test opens
the file in Debian's Chromium (as tests/test_viewer.py does) and reads the rendered table and figures."""

from __future__ import annotations

import json
import os
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rlc_cli.cli import app
from rlc_cli.plants.quadrotor_altitude import QuadrotorAltitude

STEPS = ["runner.steps=12", "logging.rerun=false", "logging.print_summary=false"]  # the methods' sweep records
#                                                                                   (the tube figure reads it)


def _invoke(*args):
    r = CliRunner().invoke(app, [str(a) for a in args])
    return r


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> Path:
    """Under one folder: a sweep of two methods x two seeds, their oracle runs, a sweep with a REFUSED job (the
    homothetic tube on the 12-state plant) beside a flown one, and a run whose plant raised (FAILED)."""
    root = tmp_path_factory.mktemp("report")
    cache = f"runner.cache_dir={root / 'cache'}"
    for name, args in (("methods", ["controller=lambda_tube,nominal_mpc", "seed=0,1", "logging.rerun=true"]),
                       ("oracle", ["controller=nominal_mpc", "controller.oracle=true", "seed=0,1"]),
                       ("refused", ["controller=homothetic_tube", "plant=quadrotor,quadrotor_altitude"])):
        r = _invoke("run", "-m", *STEPS, *args, cache, f"hydra.sweep.dir={root / 'sweeps' / name}")
        assert r.exit_code == 0, r.output
    calls = {"n": 0}
    orig = QuadrotorAltitude.simulate

    def boom(self, *a, **kw):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("rotor <b>model</b> diverged")
        return orig(self, *a, **kw)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(QuadrotorAltitude, "simulate", boom)
        r = _invoke("run", *STEPS, cache, f"hydra.run.dir={root / 'sweeps' / 'failed'}")
    assert r.exit_code == 1, r.output
    return root / "sweeps"


@pytest.fixture(scope="module")
def page(folders) -> tuple[Path, str]:
    out = folders.parent / "out" / "report.html"
    r = _invoke("report", folders, "-o", out)
    assert r.exit_code == 0, r.output
    assert f"wrote {out}" in r.output
    return out, out.read_text(encoding="utf-8")


class _Tables(HTMLParser):
    """The cells of every <table id=...> of a page: {id: [[cell text, ...] per <tr> of <tbody>]}, and the tags seen."""

    def __init__(self):
        super().__init__()
        self.tables: dict[str, list[list[str]]] = {}
        self.tags: list[tuple[str, dict]] = []
        self._table, self._row, self._cell, self._body = None, None, None, False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append((tag, a))
        if tag == "table" and "id" in a:
            self._table = self.tables.setdefault(a["id"], [])
        elif tag == "tbody":
            self._body = True
        elif tag == "tr" and self._body and self._table is not None:
            self._row = []
            self._table.append(self._row)
        elif tag == "td" and self._row is not None:
            self._cell = []

    def handle_endtag(self, tag):
        if tag == "td" and self._cell is not None:
            self._row.append(" ".join("".join(self._cell).split()))
            self._cell = None
        elif tag == "tbody":
            self._body = False
        elif tag == "table":
            self._table, self._row = None, None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def _parse(html: str) -> _Tables:
    p = _Tables()
    p.feed(html)
    return p


def _run_dirs(root: Path) -> dict[str, dict]:
    """Every run directory below `root` (a meta.json), read here from the files: path -> meta."""
    out = {}
    for dirpath, _, files in os.walk(root):
        if "meta.json" in files:
            out[dirpath] = json.loads((Path(dirpath) / "meta.json").read_text())
    return out


def test_the_table_is_rlc_compares(folders, page):
    r = _invoke("compare", folders, "--format", "markdown")
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("| ")]
    heads = [c.strip() for c in lines[0].strip("|").split(" | ")]
    want = [[c.strip().replace("\\|", "|") for c in ln.strip("|").split(" | ")] for ln in lines[1:]]
    shared = [i for i, h in enumerate(heads) if h in ("plant", "scenario")]  # the same in every row: named above
    assert [{row[i] for row in want} for i in shared] == [{"quadrotor_altitude"}, {"mass_drop"}]
    want = [[c for i, c in enumerate(row) if i not in shared] for row in want]
    got = _parse(page[1]).tables["compare-table"]
    assert len(want) == 4  # lambda_tube, nominal_mpc, the oracle (altitude) and the homothetic tube that flew
    assert got == want
    methods = {row[0] for row in got}
    assert methods == {"lambda_tube", "nominal_mpc", "nominal_mpc (oracle)", "homothetic_tube"}
    assert "refused: homothetic_tube on quadrotor" in page[1]  # compare's note on the refused job
    assert "every row: plant quadrotor_altitude, scenario mass_drop." in " ".join(page[1].split())


def test_every_run_is_a_row_with_its_stored_status_and_reason(folders, page):
    runs = _run_dirs(folders)
    assert len(runs) == 4 + 2 + 2 + 1
    rows = _parse(page[1]).tables["runs-table"]
    assert len(rows) == len(runs)
    by_name = {}
    for row in rows:
        name = row[0].split("open:")[0].strip()
        by_name[str(Path(name).resolve())] = row
    assert set(by_name) == {str(Path(p).resolve()) for p in runs}
    for path, meta in runs.items():
        row = by_name[str(Path(path).resolve())]
        assert row[1] == meta["status"]
        assert row[2].split(" ")[0] == meta["controller"] and row[4] == str(meta["seed"])
        assert f"rlc view {path} --web" in row[0]
    statuses = sorted(m["status"] for m in runs.values())
    assert statuses == ["COMPLETED"] * 7 + ["FAILED", "REFUSED"]
    refused = [r for r in rows if r[1] == "REFUSED"][0]
    assert "homothetic_tube needs the vertices of X0" in refused[7]
    failed = [r for r in rows if r[1] == "FAILED"][0]
    assert "plant_error" in failed[7] and "rotor <b>model</b> diverged" in failed[7]
    oracle = [r for r in rows if "/oracle/" in r[0]]
    assert len(oracle) == 2 and {r[2] for r in oracle} == {"nominal_mpc (oracle)"}
    assert {r[6] for r in rows if r[1] == "COMPLETED"} == {"plant=quadrotor_altitude"}  # the refused job's plant
    #                                                                                     differs
    assert "9 runs: 7 COMPLETED, 1 FAILED, 1 REFUSED" in " ".join(re.sub(r"<[^>]+>", "", page[1]).split())


def test_the_figures_are_inline_svg_per_plant_and_a_kind_that_does_not_apply_says_why(page):
    p = _parse(page[1])
    figs = [a for t, a in p.tags if t == "figure"]
    assert [(f["data-plant"], f["data-kind"]) for f in figs] == \
        [("quadrotor_altitude", k) for k in ("trajectory", "parameters", "tube", "cost", "solve_time")]
    html = page[1]
    assert html.count("<svg") == 5  # the plant of the refused job flew nothing: no figures of it
    assert "<?xml" not in html and "<!DOCTYPE svg" not in html


def test_the_page_is_self_contained_and_escapes_run_text(page):
    html = page[1]
    tags = _parse(html).tags
    assert not [t for t, _ in tags if t in ("script", "iframe", "link", "img")]
    for _, a in tags:
        for k in ("src", "href"):
            v = a.get(k)
            assert v is None or v.startswith("#"), (k, v)  # only links within the page (the nav, SVG's <use>)
    assert "rotor &lt;b&gt;model&lt;/b&gt; diverged" in html and "<b>model</b>" not in html


def test_bad_arguments_are_named(folders, tmp_path):
    r = _invoke("report", folders, "-o", tmp_path / "r.txt")
    assert r.exit_code == 2 and "--out" in r.output and ".html" in r.output
    r = _invoke("report", tmp_path / "absent", "-o", tmp_path / "r.html")
    assert r.exit_code == 2 and "no such directory" in r.output
    (tmp_path / "empty").mkdir()
    r = _invoke("report", tmp_path / "empty", "-o", tmp_path / "r.html")
    assert r.exit_code == 2 and "no runs under" in r.output
    assert not (tmp_path / "r.html").exists()
    r = _invoke("report", folders, "--where", "controller=nope", "-o", tmp_path / "r.html")
    assert r.exit_code == 2 and "no runs under" in r.output


def test_browser_renders_the_table_the_runs_and_the_figures(page, folders, tmp_path):
    """Chromium opens the file (no server): the rendered table has compare's rows, the runs table a row per run
    directory, and each figure is drawn (an <svg> with a real size on the page). A screenshot is kept."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    from test_viewer import _browser
    n_runs = len(_run_dirs(folders))
    with sync_api.sync_playwright() as pw:
        browser = _browser(pw)
        view = browser.new_page(viewport={"width": 1400, "height": 1000})
        view.goto(page[0].resolve().as_uri())
        rows = view.locator("#compare-table tbody tr")
        assert rows.count() == 4
        assert view.locator("#runs-table tbody tr.run").count() == n_runs
        sizes = view.eval_on_selector_all("figure svg", "els => els.map(e => [e.getBoundingClientRect().width, "
                                          "e.getBoundingClientRect().height])")
        assert len(sizes) == 5 and all(w > 200 and h > 100 for w, h in sizes), sizes
        first = view.locator("#compare-table tbody tr").first.inner_text()
        assert "homothetic_tube" in first or "lambda_tube" in first
        view.screenshot(path=str(tmp_path / "report.png"), full_page=True)
        browser.close()
    assert np.asarray(sizes).min() > 0


def test_the_stationary_tube_hint_says_what_happened():
    """The summary's row for a stationary tube above a_f at the prior counts the infeasible QPs of the run, and with
    none says the plans fitted (issue 30: it said "cannot be feasible" for runs with 0 or 1 infeasible QP)."""
    from rlc_cli.analysis.metrics import stationary_hint
    assert stationary_hint({"infeasible": 1, "steps": 150, "iterations": 1}) == (
        "[red]hint[/red]", "1 of 150 QPs infeasible (fallback inputs); the stationary tube exceeds the terminal set "
        "at the prior, so near the reference a grown tube no longer fits (try another controller.lam)")
    assert stationary_hint({"infeasible": 3, "steps": 20, "iterations": 4})[1].startswith("3 of 80 QPs")
    label, text = stationary_hint({"infeasible": 0, "steps": 150, "iterations": 1})
    assert label == "note" and "every QP of this run was feasible" in text


def test_show_reads_a_design_whose_invariance_was_not_checked(folders, capsys, monkeypatch):
    """A 12-state design has no X0 vertices: terminal_invariant_at_prior and eta are null in summary.json, which
    `rlc show` printed with a TypeError (reported as a damaged summary.json)."""
    from rlc_cli.analysis.metrics import print_summary
    path = next((folders / "methods").glob("0_*"))
    s = json.loads((path / "summary.json").read_text())
    s["design"].update(terminal_invariant_at_prior=None, eta_terminal_invariant=None, s_stationary_at_prior=1.9,
                       a_f=1.0)
    s["infeasible"] = 0
    monkeypatch.setenv("COLUMNS", "300")  # one line per row (rich wraps cells at the terminal's width)
    print_summary(path, s)
    out = " ".join(capsys.readouterr().out.split())
    assert "not checked (no X0 vertices)" in out and "every QP of this run was feasible" in out


def test_a_figure_that_fails_is_named_and_the_page_kept(folders, monkeypatch):
    """A figure kind that raises while drawing (here: cost, RuntimeError) is named with its error; the other figures
    and the tables are still on the page."""
    from rlc_cli.analysis import figures, report

    def boom(data, states=None, iteration=None):
        raise RuntimeError("no <cost> today")
    monkeypatch.setitem(figures.KINDS, "cost", boom)
    html = report.render(report.collect([folders / "methods"]))
    assert "not drawn: RuntimeError: no &lt;cost&gt; today" in html
    assert html.count("<svg") == 4 and len(_parse(html).tables["runs-table"]) == 4


def test_a_refused_run_without_a_reason_reads_refused():
    """meta.json's `refused` absent, empty or blank (a hand-edited or older run): the row says `refused`, no
    IndexError; a reason of several lines shows its first."""
    from rlc_cli.analysis.report import _reason
    from rlc_cli.analysis.runs import Run
    for value, said in ((None, "refused"), ("", "refused"), ("  \n ", "refused"), ("why\nmore", "why")):
        meta = {"status": "REFUSED", **({} if value is None else {"refused": value})}
        assert _reason(Run(path=Path("r"), meta=meta, summary=None)) == said
