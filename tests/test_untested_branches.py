"""Branches no test reached before (issue 31, item 4, in part): a resume whose stored iteration disagrees with its
replay (by 1e-6 in one state of one step, or by its step count) is refused with nothing but meta.json written, and
SQP-ILC's `expand="double"` grows the trust region by gamma2 on every accepted f-type step."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from rlc_cli.compose import compose_config
from rlc_cli.runner import run_experiment


# ------------------------------------------------------------------------------------------- resume replay
@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """The default experiment (altitude LC tube), 3 iterations of 20 steps, and its config."""
    root = tmp_path_factory.mktemp("resume")
    rc = compose_config(["runner.iterations=3", "runner.steps=20", "logging.rerun=false",
                         "logging.print_summary=false", f"runner.cache_dir={root / 'cache'}"])
    run_experiment(rc, root / "done", quiet=True)
    return rc, root / "done"


def _interrupted_copy(src, dst, keep: int):
    """`src` as if killed after `keep` iterations: later step files gone, meta.json RUNNING."""
    shutil.copytree(src, dst)
    for f in sorted((dst / "steps").glob("iter-*.parquet"))[keep:]:
        f.unlink()
    m = json.loads((dst / "meta.json").read_text())
    (dst / "meta.json").write_text(json.dumps({**m, "status": "RUNNING"}))
    return dst


def _snapshot(d) -> dict:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def _tamper(path, fn):
    t = pq.read_table(path)
    pq.write_table(fn(t), path)


def _shift_one_state(t: pa.Table) -> pa.Table:
    col = next(c for c in t.column_names if c.startswith("x_"))
    vals = np.asarray(t[col].to_numpy(), float).copy()
    vals[len(vals) // 2] += 1e-6
    return t.set_column(t.column_names.index(col), col, pa.array(vals))


@pytest.mark.parametrize("damage,message", [
    (_shift_one_state, r"resume: replaying iteration 1 does not reproduce its parquet \(x_\w+ differs by 1e-06\)"),
    (lambda t: t.slice(0, t.num_rows - 1), r"resume: iteration 1 on disk has 19 steps, the config 20"),
], ids=["one_state_off_by_1e-6", "one_step_short"])
def test_resume_refuses_a_stored_iteration_its_replay_does_not_reproduce(finished, tmp_path, damage, message):
    """A run interrupted after two iterations whose second stored iteration differs from what the replay computes
    (one state of one step moved by 1e-6, or the step file one row short) is refused: RuntimeError naming the
    iteration and the difference, meta.json FAILED with that error, and no other file written or changed (the
    third iteration not run, the step files, iterations and summary as they were). Catches the replay tolerance
    raised from 1e-9 to 1.0 (issue 31: no test ever made a replay disagree with its parquet), the step-count check
    dropped, a replay that is not compared at all, and (found by it, fixed in runner/loop.py) the resume rewriting
    design.json before its replay was checked."""
    rc, src = finished
    d = _interrupted_copy(src, tmp_path / "run", keep=2)
    _tamper(d / "steps" / "iter-0001.parquet", damage)
    before = _snapshot(d)
    with pytest.raises(RuntimeError, match=message):
        run_experiment(rc, d, quiet=True, resume=True)
    after = _snapshot(d)
    meta = json.loads(after.pop("meta.json"))
    before.pop("meta.json")
    assert after == before  # nothing else written: no iter-0002, the tampered file and the tables untouched
    assert meta["status"] == "FAILED" and meta["error"].startswith("RuntimeError: resume:"), meta


def test_resume_of_an_untampered_copy_finishes(finished, tmp_path):
    """The control for the test above: the same interrupted copy without damage resumes to the same third
    iteration (so the refusals above are the damage's, not the copy's)."""
    rc, src = finished
    d = _interrupted_copy(src, tmp_path / "run", keep=2)
    run_experiment(rc, d, quiet=True, resume=True)
    assert json.loads((d / "meta.json").read_text())["status"] == "COMPLETED"
    a, b = pq.read_table(src / "steps" / "iter-0002.parquet"), pq.read_table(d / "steps" / "iter-0002.parquet")
    cols = [c for c in a.column_names if c.startswith(("x_", "u_"))]
    for c in cols:
        np.testing.assert_array_equal(a[c].to_numpy(), b[c].to_numpy())


# ------------------------------------------------------------------------------------------- SQP-ILC expand
def test_sqp_ilc_expand_double_grows_the_trust_region_in_a_flight(tmp_path):
    """`+experiment=sqp_ilc_msd controller.expand=double`, flown through the runner for 5 iterations: every accepted
    f-type step doubles Delta (Delta_next = gamma2 Delta = 2 Delta, in iterations.parquet) from delta0 = 6, so the
    radius grows 6, 12, 24, 48; theta-type and rejected steps do not grow it. Catches the option shrinking the
    region instead (issue 31: no test flew it), being ignored (Delta stays 6), or growing on theta-type steps."""
    import pandas as pd
    rc = compose_config(["+experiment=sqp_ilc_msd", "controller.expand=double", "runner.iterations=5",
                         "logging.rerun=false", "logging.print_summary=false",
                         f"runner.cache_dir={tmp_path / 'cache'}"])
    run_experiment(rc, tmp_path / "run", quiet=True)
    it = pd.read_parquet(tmp_path / "run" / "iterations.parquet")
    g2 = rc.controller.gamma2
    assert g2 == 2.0 and rc.controller.delta0 == 6.0
    grew = 0
    for _, r in it.iterrows():
        if r["kind"] == "accepted" and not r["theta_type"]:
            assert r["Delta_next"] == pytest.approx(g2 * r["Delta"], rel=1e-12), r.to_dict()
            grew += 1
        elif r["kind"] != "initial":
            assert r["Delta_next"] <= r["Delta"], r.to_dict()
    assert grew >= 3
    assert it["Delta"].iloc[0] == 6.0 and it["Delta_next"].max() >= 6.0 * g2 ** 3
    # each iterate starts from the radius the previous one left
    np.testing.assert_allclose(it["Delta"].to_numpy()[1:], it["Delta_next"].to_numpy()[:-1])


def test_sqp_ilc_expand_keep_and_double_on_the_same_experiments():
    """The state machine on the true mass-spring-damper (7 experiments each): `keep` leaves Delta at delta0 through
    the same accepted f-type steps where `double` multiplies it by gamma2 each time, and the larger region lets
    `double` reach a shorter time T by the fifth iterate. Catches the two options swapped, `double` ignoring
    gamma2 (a hard-coded factor would pass only with gamma2 = 2: checked with gamma2 = 3)."""
    from rlc_cli.controllers.sqp_ilc import SQPFilterILC
    from rlc_cli.plants import mass_spring as ms
    plant = ms.MassSpringDamper()
    hist = {}
    for name, cfg in (("keep", {"expand": "keep"}), ("double", {"expand": "double"}),
                      ("triple", {"expand": "double", "gamma2": 3.0})):
        alg = SQPFilterILC(plant.model_matrices(), cfg, plant.initial_input(), plant.restoration_point())
        while len(alg.history) < 7:
            x = alg.next_trial()
            _, y = ms.simulate(ms.A_TRUE, ms.B_TRUE, ms.C_OUT, x[:80], x[80:])
            alg.observe(x, y[1:])
        hist[name] = alg.history
    for name, factor in (("keep", 1.0), ("double", 2.0), ("triple", 3.0)):
        f_type = [r for r in hist[name] if r["kind"] == "accepted" and not r["theta_type"]]
        assert len(f_type) >= 4, name
        for r in f_type:
            assert r["Delta_next"] == pytest.approx(factor * r["Delta"], rel=1e-12), (name, r)
    assert hist["double"][5]["T"] < hist["keep"][5]["T"] - 0.1
