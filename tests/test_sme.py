"""Set-membership identification: consistency (theta* in Theta_k) and nestedness, as property tests."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rlc_cli.core.models import AffineModel
from rlc_cli.core.polytope import Polytope
from rlc_cli.plants.quadrotor_altitude import QuadrotorAltitude
from rlc_cli.uncertainty.set_membership import (SetMembership, box_intersect, hypercube_update,
                                                interval_intersect, nonfalsified)


def altitude(rc_factory=None):
    from rlc_cli.compose import compose_config
    rc = compose_config(["runner.cache_dir=null"])
    return QuadrotorAltitude(rc.plant)


PLANT = None


def plant():
    global PLANT
    if PLANT is None:
        PLANT = altitude()
    return PLANT


@settings(max_examples=60, deadline=None)
@given(theta=st.floats(min_value=1 / 0.037, max_value=1 / 0.027),
       seed=st.integers(0, 2 ** 31), law=st.sampled_from(["vertex", "uniform", "mixed"]),
       shape=st.sampled_from(["hypercube", "box"]))
def test_consistent_and_nested(theta, seed, law, shape):
    pl = plant()
    mod, W = pl.model, pl.W
    rng = np.random.default_rng(seed)
    sme = SetMembership(mod, W.H, W.h, pl.theta_lo, pl.theta_hi, shape=shape)
    x = np.array([0.5, 0.0])
    Ad, _, Bd, Ed, _ = pl.exact
    prev = sme.state.copy()
    for k in range(60):
        u = rng.uniform(0.0, 0.6388, size=1)
        if law == "vertex" or (law == "mixed" and k % 2):
            w = pl.w_max * rng.choice([-1.0, 1.0], size=2)
        else:
            w = rng.uniform(-pl.w_max, pl.w_max)
        x_next = Ad @ x + theta * (Bd[0] @ u) + Ed + w
        ok = sme.update(x, u, x_next)
        st_ = sme.state
        assert ok, "the true parameter's data never falsify the set"
        assert st_.contains([theta], tol=1e-9), (k, st_.lo, st_.hi, theta)
        assert np.all(st_.lo >= prev.lo - 1e-12) and np.all(st_.hi <= prev.hi + 1e-12), "nested"
        prev = st_.copy()
        x = np.clip(x_next, [0.1, -3], [1.5, 3])


def test_vertex_disturbances_identify_quickly():
    """With disturbances at the vertices of W, theta* is pinned within a few steps (each sign gives an exact bound)."""
    pl = plant()
    sme = SetMembership(pl.model, pl.W.H, pl.W.h, pl.theta_lo, pl.theta_hi)
    rng = np.random.default_rng(1)
    theta = 31.25
    Ad, _, Bd, Ed, _ = pl.exact
    x = np.array([0.5, 0.0])
    for _ in range(30):
        u = np.array([0.31])
        x_next = Ad @ x + theta * (Bd[0] @ u) + Ed + pl.w_max * rng.choice([-1.0, 1.0], size=2)
        sme.update(x, u, x_next)
        x = x_next
    assert sme.state.eta < 0.01 * (pl.theta_hi - pl.theta_lo)[0]


def test_inconsistent_data_keep_the_set_and_flag():
    pl = plant()
    sme = SetMembership(pl.model, pl.W.H, pl.W.h, pl.theta_lo, pl.theta_hi)
    before = sme.state.copy()
    # a jump no theta in the prior can explain
    assert not sme.update(np.array([0.5, 0.0]), np.array([0.3]), np.array([0.5, 5.0]))
    assert sme.state.infeasible == 1
    np.testing.assert_array_equal(sme.state.lo, before.lo)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10 ** 6))
def test_box_lp_matches_interval_closed_form_and_2d_truth(seed):
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(4, 1))
    th = rng.uniform(-1, 1, size=1)
    g = (G @ th) + rng.uniform(0, 1, size=4)
    a, b = interval_intersect(-2.0, 2.0, G, g)
    assert a <= th[0] + 1e-12 <= b + 2e-12
    # 2-parameter model: the stacked LP gives the exact bounding box (checked by the polytope class)
    G2 = rng.normal(size=(4, 2))
    th2 = rng.uniform(-1, 1, size=2)
    g2 = G2 @ th2 + rng.uniform(0.05, 1, size=4)
    lo, hi = box_intersect(np.array([-2.0, -2.0]), np.array([2.0, 2.0]), G2, g2)
    P = Polytope.box([-2, -2], [2, 2]).intersect(Polytope(G2, g2))
    blo, bhi = P.bounding_box()
    np.testing.assert_allclose(lo, blo, atol=1e-7)
    np.testing.assert_allclose(hi, bhi, atol=1e-7)
    assert np.all(lo <= th2 + 1e-9) and np.all(th2 <= hi + 1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), p=st.integers(2, 4), tiny=st.booleans())
def test_separable_rows_closed_form_equals_the_lp(seed, p, tiny):
    """Rows that each involve one parameter (the direct quadrotor's wind model) take the closed form: the same box
    as the stacked LP, and still sound when round-off leaves tiny cross terms (moved to the right-hand side)."""
    from rlc_cli.uncertainty.set_membership import _box_lp, _separable
    rng = np.random.default_rng(seed)
    rows = 3 * p
    G = np.zeros((rows, p))
    G[np.arange(rows), rng.integers(0, p, rows)] = rng.normal(size=rows)
    if tiny:  # round-off is relative to the row's scale (an absolute 1e-15 on a 1e-3 row is a real coupling)
        G += 1e-15 * np.abs(G).max(axis=1, keepdims=True) * rng.normal(size=G.shape)
    th = rng.uniform(-1, 1, size=p)
    g = G @ th + rng.uniform(0, 0.5, size=rows)
    lo0, hi0 = -2 * np.ones(p), 2 * np.ones(p)
    sep = _separable(G, g, lo0, hi0)
    assert sep is not None
    lo, hi = sep
    assert np.all(lo <= th + 1e-12) and np.all(th <= hi + 1e-12)  # theta* kept
    lo_lp, hi_lp = _box_lp(lo0, hi0, G, g)
    np.testing.assert_allclose(lo, lo_lp, atol=1e-7)
    np.testing.assert_allclose(hi, hi_lp, atol=1e-7)
    assert _separable(np.ones((2, p)), np.ones(2), lo0, hi0) is None  # a coupled row goes to the LP


@settings(max_examples=60, deadline=None)
@given(tb=st.lists(st.floats(-1, 1), min_size=2, max_size=2), eta=st.floats(0.1, 2),
       cut=st.lists(st.floats(0, 1), min_size=4, max_size=4))
def test_hypercube_update_is_nested_and_contains_the_intersection_centre_window(tb, eta, cut):
    tb = np.array(tb)
    lo0, hi0 = tb - eta / 2, tb + eta / 2
    lo = lo0 + np.array(cut[:2]) * eta * 0.5
    hi = hi0 - np.array(cut[2:]) * eta * 0.5
    tb2, eta2 = hypercube_update(tb, eta, lo, hi)
    assert eta2 <= eta
    assert np.all(tb2 - eta2 / 2 >= lo0 - 1e-12) and np.all(tb2 + eta2 / 2 <= hi0 + 1e-12)
    # the new cube contains the intersection box (consistency of the nested rule)
    assert np.all(tb2 - eta2 / 2 <= lo + 1e-12) and np.all(tb2 + eta2 / 2 >= hi - 1e-12)


def test_regressor_and_offset_recover_the_disturbance():
    pl = plant()
    mod = pl.model
    x, u, th, w = np.array([0.7, 0.3]), np.array([0.4]), np.array([30.0]), np.array([1e-3, -2e-2])
    x_next = mod.step(x, u, th) + w
    recovered = -(mod.offset(x_next, x, u) + mod.regressor(x, u) @ th)
    np.testing.assert_allclose(recovered, w, atol=1e-14)
    G, g = nonfalsified(mod, pl.W.H, pl.W.h, x, u, x_next)
    assert np.all(G @ th <= g + 1e-12)
    assert isinstance(mod, AffineModel)


@settings(max_examples=20, deadline=None)
@given(st.integers(1, 6), st.integers(1, 3), st.integers(1, 3), st.integers(0, 10_000))
def test_lms_gain_bound_is_the_max_over_vertex_pairs(n, m, p, seed):
    """The batched Lemma-4 bound equals max ||D(x, u)||_2^2 over every (x, u) vertex pair, one by one."""
    import itertools

    from rlc_cli.uncertainty.point_estimate import lms_gain_bound
    rng = np.random.default_rng(seed)
    mod = AffineModel(np.eye(n), np.zeros((n, m)), np.zeros(n), rng.normal(size=(p, n, n)),
                      rng.normal(size=(p, n, m)), rng.normal(size=(p, n)))
    X = np.array(list(itertools.product(*[sorted(rng.normal(size=2))] * n)))
    U = np.array(list(itertools.product(*[sorted(rng.normal(size=2))] * m)))
    want = max(float(np.linalg.norm(mod.regressor(x, u), 2) ** 2) for x in X for u in U)
    assert lms_gain_bound(mod, X, U) == pytest.approx(want, rel=1e-12)
