"""Exact audits (issue 31, item 3): the theta*-in-Theta_k audit below, above and inside the set; exactly one lost step
and one consistency loss in the scenarios whose jump moves theta* below the set (rotor_failure, power_loss) and
above it (mass_drop); the reinflation after a breach equal to Theta_0 intersected with exactly the newest
`breach_window` transitions, computed here interval by interval."""
from __future__ import annotations

import json

import numpy as np
import pytest

from rlc_cli.core.contracts import StepInfo
from rlc_cli.core.models import AffineModel
from rlc_cli.sinks.record import StepRecord
from rlc_cli.uncertainty.set_membership import SetMembership


# ------------------------------------------------------------------------------------------- in_set
def _record(theta_true, lo, hi) -> StepRecord:
    z = np.zeros(1)
    return StepRecord(iteration=0, step=0, t=0.0, trial=0, x=z, y=z, u=z, u_applied=z, w=z,
                      theta_true=np.asarray(theta_true, float),
                      info=StepInfo(theta_lo=np.asarray(lo, float), theta_hi=np.asarray(hi, float)),
                      stage_cost=0.0, margins=z, x_model=z)


@pytest.mark.parametrize("theta,inside", [
    ([1.0, 2.0], True), ([0.5, 2.0], True), ([1.5, 3.0], True),  # inside, on the lower face, on the upper corner
    ([0.5 - 1e-10, 2.0], True), ([1.5, 3.0 + 1e-10], True),  # within the 1e-9 tolerance
    ([0.5 - 1e-8, 2.0], False), ([1.0, 1.9], False), ([-5.0, 2.0], False),  # below the set, in either coordinate
    ([1.5 + 1e-8, 2.0], False), ([1.0, 3.1], False), ([9.0, 9.0], False),  # above it
    ([0.4, 3.1], False),  # below in one coordinate, above in the other
])
def test_in_set_below_above_and_inside(theta, inside):
    """StepRecord.in_set (the parquet's in_set, the consistency-loss count, the 'theta_true left Theta_k' event):
    true exactly when theta_true lies in [theta_lo, theta_hi] (1e-9 tolerance). Catches an audit that checks one
    side only (issue 31: one that never reports theta* below the set was caught only by the golden snapshot), a
    check of any() instead of all(), a tolerance of the wrong sign."""
    assert _record(theta, [0.5, 2.0], [1.5, 3.0]).in_set is inside


# ------------------------------------------------------------------------------------------- scenario jumps
DEC = ["plant=quadrotor_decoupled", "controller=lambda_tube", "logging.print_summary=false", "logging.rerun=false"]
JUMPS = {  # scenario: (jump time s, steps, the side of Theta_k the new theta* lands on, the parameter)
    "rotor_failure": (4.0, 50, "below", "eps_over_mass"),
    "power_loss": (4.0, 50, "below", "eps_over_mass"),
    "mass_drop": (4.0, 50, "above", "inv_mass"),
}
# power_loss's wider prior makes its offline design cost about 15 s when no cache serves it: make test-slow; the
# default suite sees theta* land below the set in rotor_failure
SLOW = {"power_loss"}


@pytest.fixture(scope="module")
def jump_run(tmp_path_factory, request):
    """One seed of one jump scenario (the decoupled quadrotor, LC tube), a second after its jump (the climb to the
    reference takes about 3 s)."""
    from rlc_cli.tasks.reproduce import run_all
    name = request.param
    at, steps, _, _ = JUMPS[name]
    root = tmp_path_factory.mktemp(name)
    (d,) = run_all([([*DEC, f"scenario={name}", f"scenario.at={at}", "seed=0", f"runner.steps={steps}",
                      f"runner.cache_dir={root / 'cache'}"], root / "run")], 1)
    return name, d


@pytest.mark.parametrize("jump_run", [pytest.param(n, marks=[pytest.mark.slow] if n in SLOW else [], id=n)
                                      for n in JUMPS], indirect=True)
def test_jump_loses_theta_exactly_one_step_on_the_right_side(jump_run):
    """At the jump the recorded Theta_k (learned from the transitions before it) misses the new theta* on the side
    the scenario moves it to, for exactly that one step: the breach is detected by the next transition, the
    reinflated set holds theta* and keeps it to the end. summary.json says the same: one consistency loss, one
    breach with lost_steps 1 and detection delay 1, one infeasible update. Catches the audit missing one side
    (rotor_failure and power_loss lose theta* below the set, mass_drop above it), a detection one step late, a
    reinflation that misses theta* (a second lost step), a jump at the wrong step (the scenario test's
    `lost_steps <= 1` let these through)."""
    from rlc_cli.tasks.reproduce import steps_frame
    name, d = jump_run
    at, _, side, par = JUMPS[name]
    sm = json.loads((d / "summary.json").read_text())
    df = steps_frame(d)
    out = df[~df["in_set"]]
    assert out["step"].tolist() == [int(round(at / 0.1))], out
    row = out.iloc[0]
    tru, lo, hi = (float(row[f"theta_{k}_{par}"]) for k in ("true", "lo", "hi"))
    assert (tru < lo - 1e-9) if side == "below" else (tru > hi + 1e-9), (tru, lo, hi)
    assert lo <= hi
    # the step before the jump held the old theta*, the step after holds the new one
    prev, nxt = df[df["step"] == row["step"] - 1].iloc[0], df[df["step"] == row["step"] + 1].iloc[0]
    assert prev["in_set"] and nxt["in_set"]
    assert float(nxt[f"theta_true_{par}"]) == tru != float(prev[f"theta_true_{par}"])
    assert sm["consistency_losses"] == 1 and sm["sme_infeasible"] == 1, sm
    (b,) = sm["breaches"]
    assert b["lost_steps"] == 1 and b["detection_delay_steps"] == 1, b
    assert b["t"] == pytest.approx(at)


# ------------------------------------------------------------------------------------------- reinflation
WB = 0.1  # |w| <= WB
PRIOR = (0.5, 3.0)


def scalar_model() -> AffineModel:
    """x+ = x + theta u + w (n = m = p = 1): the transition (x, u, x+) with u > 0 leaves theta in
    [(x+ - x - WB)/u, (x+ - x + WB)/u]."""
    one = np.ones((1, 1))
    return AffineModel(one, np.zeros((1, 1)), np.zeros(1), np.zeros((1, 1, 1)), one[None], np.zeros((1, 1)))


def interval(u, dx):
    return (dx - WB) / u, (dx + WB) / u


# (theta, u, w) of each transition: five before the jump (theta 1), the jump to 2 on the last one. Their intervals:
# [0.6, 1.6], [0.85, 1.05], [0.95, 1.15], [0.95, 1.05], [1.0, 1.8], then the jump's [1.2, 2.0], which contradicts
# the set [1.0, 1.05] learned before it (a breach) but not the pre-jump [1.0, 1.8] alone, and that one excludes the
# new theta* = 2. The oldest, [0.6, 1.6], would still cut [1.2, 1.8] if the reinflation skipped the empty ones.
TRANSITIONS = [(1.0, 0.25, 0.05), (1.0, 1.0, -0.05), (1.0, 1.0, 0.05), (1.0, 2.0, 0.0), (1.0, 0.25, 0.1),
               (2.0, 0.25, -0.1)]


@pytest.mark.parametrize("shape", ["box", "hypercube"])
@pytest.mark.parametrize("window", [1, 2, 3, 6])
def test_reinflation_is_theta0_with_exactly_the_newest_transitions(window, shape):
    """After the breach the set is Theta_0 ∩ the intervals of exactly the newest `breach_window` transitions (newest
    first, stopping before the intersection would be empty), each interval computed here from its (u, x+ - x):
    window 1 keeps only the jump's transition and holds the new theta* = 2; window 2 adds the pre-jump transition
    that excludes it ([1.2, 1.8], what the option's documentation warns of); window 3 would add [0.95, 1.05]
    (disjoint), so it stops at window 2's set, and so does window 6 (the oldest interval is never reached). Catches
    the breach window off by one (issue 31: the reinflation also using a transition from before the jump changed
    139 of 200 rows of the rotor-failure run, unseen), a reinflation from the old set instead of Theta_0, one that
    skips an empty intersection and goes on instead of stopping."""
    sm = SetMembership(scalar_model(), np.array([[1.0], [-1.0]]), np.array([WB, WB]), np.array([PRIOR[0]]),
                       np.array([PRIOR[1]]), shape=shape, on_breach="reinflate", window=window)
    x = 0.0
    ivs = []
    for k, (th, u, w) in enumerate(TRANSITIONS):
        dx = th * u + w
        ivs.append(interval(u, dx))
        ok = sm.update(np.array([x]), np.array([u]), np.array([x + dx]))
        assert ok is (k < len(TRANSITIONS) - 1), k
        x += dx
    assert sm.breaches == 1 and sm.last_reinflated
    lo, hi = PRIOR
    for a, b in reversed(ivs[-window:]):  # newest first
        if max(lo, a) > min(hi, b):
            break
        lo, hi = max(lo, a), min(hi, b)
    want = {1: (1.2, 2.0), 2: (1.2, 1.8), 3: (1.2, 1.8), 6: (1.2, 1.8)}[window]
    assert (lo, hi) == pytest.approx(want)
    assert sm.state.lo[0] == pytest.approx(lo, abs=1e-12) and sm.state.hi[0] == pytest.approx(hi, abs=1e-12)
    assert sm.state.contains([2.0]) is (window == 1)
