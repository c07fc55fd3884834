"""The direct-plant matrix with a mid-flight package release (issue 17; docs/design-notes.md, "The direct matrix").

`scenario=mass_drop scenario.at=T` releases the 5 g package at t = T: the true mass drops from 32 to 27 g, so
theta* = 1/m jumps from 31.25 to 37.04 (the upper edge of the prior) and leaves Theta_k. The set-membership update
detects the breach at the next sample and reinflates (`on_breach=reinflate`); `summary.json`'s `breaches` declares
the jump with its detection delay and the steps theta* spent outside Theta_k. The checks: zero constraint
violations for every tube job, theta* in Theta_k at every step outside the declared breach windows, the jump
detected within one step and relearned.

The default suite flies one seed of LC, FT and EHT with the release at 2 s of a 4 s flight (tests/conftest.py's
shared_direct_mass_drop, flown once for this module, test_direct_tubes and test_blueprint); `make test-slow` flies
the full matrix (mass_drop with the release at 7.5 s of the default 15 s, wind; seeds 0-2; nominal, robust, LC,
FT, EHT) through `rlc run -m`, and power_loss in the same kind of sweep: its tube jobs are recorded as REFUSED runs
with the measured reason (config.Refused, docs/outputs.md) while the nominal MPC's jobs fly.
"""
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rlc_cli.analysis.compare import compare
from rlc_cli.cli import app
from rlc_cli.tasks.reproduce import steps_frame

TUBES = ("lambda_tube", "efficient_homothetic", "flexible_tube")
ALL = ("nominal_mpc", "robust_tube", *TUBES)
RELEASE_FAST, STEPS_FAST = 2.0, 40  # release at step 20 of 40: 20 steps of learning before, 20 after
RELEASE_MATRIX = 7.5  # the middle of the default 150 steps at 10 Hz
NAMES = {"mass_drop": ["inv_mass"], "wind": ["inv_mass", "wind_ax", "wind_ay"]}


def _windows(sm) -> set[int]:
    """The steps of the declared breach windows: from the jump's step for the steps theta* was outside Theta_k."""
    return {b["step"] + i for b in sm["breaches"] for i in range(b["lost_steps"] or 0)}


def check_run(d, names, release=None):
    """Zero violations; theta* in Theta_k at every step outside the declared breach windows; with a release, exactly
    one breach at the release step, detected at the next sample, theta* outside for at most that step, relearned."""
    sm = json.loads((d / "summary.json").read_text())
    df = steps_frame(d)
    assert sm["violations"] == 0 and int(df["violated"].sum()) == 0, d
    inside = df["step"].isin(_windows(sm))
    for name in names:
        th = df[f"theta_true_{name}"]
        ok = (df[f"theta_lo_{name}"] <= th + 1e-12) & (th <= df[f"theta_hi_{name}"] + 1e-12)
        assert (ok | inside).all(), (d, name, list(df["step"][~ok]))
    if release is not None:
        (b,) = sm["breaches"]
        assert b["step"] == round(release / 0.1) and b["theta_after"][0] == pytest.approx(1 / 0.027), b
        assert b["detection_delay_steps"] == 1 and b["lost_steps"] <= 1 and b["relearned_t"] is not None, b
        assert len(_windows(sm)) == b["lost_steps"] == sm["consistency_losses"], (b, sm["consistency_losses"])
        after = df[df["t"] >= b["t"] + 0.15]
        assert after["in_set"].all()  # reinflated: theta* back in Theta_k from the detection on
    return sm, df


def ordered(root, scenario) -> dict:
    """The thesis' ordering from the parquet logs as `rlc compare` reads them: mean tube size and cost of EHT and FT
    <= LC's. EHT's cost ties LC's (no tube constraint active after the first step; 5e-7 relative either side in the
    measured runs): the cost compares to 1e-5 relative. Returns {method: (tube size, cost)}."""
    t = compare(root, where=[f"scenario={scenario}"])[0].set_index("controller")
    o = {c: (float(t.loc[c, "tube_size"]), float(t.loc[c, "cost"])) for c in TUBES}
    for c in ("efficient_homothetic", "flexible_tube"):
        assert o[c][0] <= o["lambda_tube"][0] and o[c][1] <= o["lambda_tube"][1] * (1 + 1e-5), (scenario, o)
    return o


def test_release_mid_flight_lc_ft_eht(shared_direct_mass_drop):
    """The runs are tests/conftest.py's shared_direct_mass_drop (LC, EHT, FT; seed 0, the release at 2 s of 4 s),
    which test_direct_tubes reads before the release."""
    sh = shared_direct_mass_drop
    assert (sh.at, sh.steps) == (RELEASE_FAST, STEPS_FAST) and set(sh.runs) == set(TUBES)
    for c, d in sh.runs.items():
        sm, df = check_run(d, ["inv_mass"], RELEASE_FAST)
        assert len(df) == STEPS_FAST, c
        after = df[df["t"] >= RELEASE_FAST]
        np.testing.assert_allclose(after["theta_true_inv_mass"], 1 / 0.027, rtol=1e-12)
        assert df["solved"].iloc[1:].all(), c  # only the prior step may be infeasible (stationary tube 1.9 > a_f)
        assert abs(df["x_z"].iloc[-1] - 0.8) < 0.1, c  # the lighter vehicle holds the reference


@pytest.mark.slow
def test_direct_matrix_with_release(tmp_path, monkeypatch):
    """The issue's sweep on the direct plant, mass_drop with a release at 7.5 s, wind, seeds 0-2, five controllers:
    every job runs, every tube job has zero violations and theta* in Theta_k outside its breach windows, and the
    thesis' ordering (EHT <= LC, FT <= LC in tube size and cost) holds per scenario."""
    monkeypatch.chdir(tmp_path)
    ctl = ",".join(ALL)
    common = [f"controller={ctl}", "seed=0,1,2", "logging.rerun=false", "logging.print_summary=false"]
    for over in (["scenario=mass_drop", f"scenario.at={RELEASE_MATRIX}"], ["scenario=wind"]):
        r = CliRunner().invoke(app, ["run", "-m", "plant=quadrotor", *over, *common])
        assert r.exit_code == 0, r.output
    sums = {}
    for p in (tmp_path / "runs" / "multirun").glob("*/*/*/summary.json"):
        sm = json.loads(p.read_text())
        sums[(sm["scenario"], sm["controller"], sm["seed"])] = p.parent
    assert set(sums) == {(s, c, k) for s in NAMES for c in ALL for k in range(3)}
    for (sc, c, _), d in sums.items():
        if c in TUBES:
            check_run(d, NAMES[sc], RELEASE_MATRIX if sc == "mass_drop" else None)
        else:  # nominal (the prior centre) and robust (no learning, fallback where infeasible): counted, no violation
            assert json.loads((d / "summary.json").read_text())["violations"] == 0, d
    for sc in NAMES:
        ordered(tmp_path / "runs" / "multirun", sc)


@pytest.mark.slow
def test_power_loss_refused_in_the_sweep(tmp_path, monkeypatch):
    """power_loss in the issue's sweep: every tube job is a REFUSED run with the measured reason (no contraction rate
    gives a usable X0), the nominal MPC's jobs fly it (no tube design) with zero violations, the sweep exits 0, and
    `rlc compare` keeps the refused configurations in its notes."""
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["run", "-m", "plant=quadrotor", "scenario=power_loss", f"controller={','.join(ALL)}",
                                 "seed=0,1,2", "logging.rerun=false", "hydra.sweep.dir=sweep"])
    assert r.exit_code == 0, r.output
    metas = {(m["controller"], m["seed"]): m for m in
             (json.loads(p.read_text()) for p in (tmp_path / "sweep").glob("*/meta.json"))}
    assert set(metas) == {(c, k) for c in ALL for k in range(3)}
    for (c, _), m in metas.items():
        if c == "nominal_mpc":
            assert m["status"] == "COMPLETED"
            assert json.loads((Path(m["run_dir"]) / "summary.json").read_text())["violations"] == 0
        else:
            assert m["status"] == "REFUSED", m
            assert "contracts only by 2.93" in m["refused"] and "power_loss does not couple the blocks" in m["refused"]
    table, notes = compare(tmp_path / "sweep")
    assert list(table["controller"]) == ["nominal_mpc"] and int(table["runs"].iloc[0]) == 3
    assert sorted(n.split(" on ")[0] for n in notes if n.startswith("refused: ")) == \
        sorted(f"refused: {c}" for c in ALL if c != "nominal_mpc")
