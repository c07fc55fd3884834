"""`rlc compare` on a real sweep: the table in every format, values recomputed from the parquet files."""
import io

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from rlc_cli.cli import app

SMALL = ["runner.steps=12", "logging.rerun=false", "logging.print_summary=false"]
METHODS = ("homothetic_tube", "lambda_tube", "flexible_tube", "efficient_homothetic", "robust_tube", "nominal_mpc")


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("cmp")
    cache = root / "cache"
    r1 = CliRunner().invoke(app, ["run", "-m", "controller=" + ",".join(METHODS), "seed=0,1",
                                  f"hydra.sweep.dir={root / 'sweep' / 'methods'}", f"runner.cache_dir={cache}", *SMALL])
    r2 = CliRunner().invoke(app, ["run", "-m", "controller=nominal_mpc", "controller.oracle=true", "seed=0,1",
                                  f"hydra.sweep.dir={root / 'sweep' / 'oracle'}", f"runner.cache_dir={cache}", *SMALL])
    assert r1.exit_code == 0 and r2.exit_code == 0, (r1.output, r2.output)
    return root / "sweep"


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
        widths = [float(_steps(d)["theta_width"].iloc[-1]) for d in ds]
        assert t.loc[c, "set_width"] == pytest.approx(np.mean(widths), rel=1e-12)
    assert t.loc["nominal_mpc (oracle)", "cost_ratio"] == pytest.approx(1.0)
    assert np.isnan(t.loc["nominal_mpc", "tube_size"]) and t.loc["lambda_tube", "tube_size"] > 0
    assert t.loc["lambda_tube", "set_width"] < t.loc["robust_tube", "set_width"]  # learning shrinks the set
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
