"""The set-membership box update without HiGHS (rlc_cli/uncertainty/set_membership.py `_box_dual_simplex`): for a box
Theta and the strips of one transition, the batched dual simplex gives the exact bounding box of the intersection (the
2p LPs of LP 2.12): property tests against the stacked HiGHS LP, sampled points of the true intersection, theta*."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rlc_cli.core.models import AffineModel
from rlc_cli.uncertainty.set_membership import SetMembership, _box_dual_simplex, _box_lp, box_intersect


def strips(rng, p: int, n: int, theta, w: float, vertex: bool, dense: float = 0.8):
    """The rows G th <= g of |x+ - d - D th| <= w for one transition with theta* = theta (D random, n states);
    `vertex`: the disturbance at a vertex of W, so some strip edges pass through theta* exactly."""
    D = rng.normal(size=(n, p)) * (rng.random((n, p)) < dense)
    noise = w * rng.choice([-1.0, 1.0], size=n) if vertex else rng.uniform(-w, w, size=n)
    mid = D @ theta + noise
    return np.vstack([D, -D]), np.concatenate([mid + w, w - mid])


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2 ** 31), p=st.integers(2, 4), n=st.integers(1, 8), vertex=st.booleans(),
       w=st.floats(0.01, 0.5))
def test_dual_simplex_box_is_the_lp_box_and_keeps_theta(seed, p, n, vertex, w):
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-1, 1, size=p)
    lo, hi = theta - rng.uniform(0.01, 1, size=p), theta + rng.uniform(0.01, 1, size=p)
    G, g = strips(rng, p, n, theta, w, vertex)
    out = _box_dual_simplex(lo, hi, G, g)
    assert out is not None, "the dual simplex did not converge"
    a, b = out
    assert np.all(a <= theta + 1e-9) and np.all(theta <= b + 1e-9), "theta* left the box"
    assert np.all(a >= lo - 1e-12) and np.all(b <= hi + 1e-12), "the box grew"
    la, hb = _box_lp(lo, hi, G, g)
    np.testing.assert_allclose(a, la, atol=1e-7)
    np.testing.assert_allclose(b, hb, atol=1e-7)
    # every sampled point of the true intersection lies in the box (it contains the intersection)
    pts = rng.uniform(lo, hi, size=(4000, p))
    inside = pts[np.all(pts @ G.T <= g, axis=1)]
    assert np.all(inside >= a - 1e-12) and np.all(inside <= b + 1e-12)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2 ** 31), p=st.integers(2, 4), n=st.integers(1, 6))
def test_empty_intersections_agree_with_the_lp(seed, p, n):
    """Strips around a theta outside the box: the dual simplex reports empty exactly when HiGHS does."""
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-1, 1, size=p)
    lo, hi = -np.ones(p), np.ones(p)
    off = theta + rng.choice([-1.0, 1.0], size=p) * rng.uniform(0.0, 2.0, size=p)  # often outside the box
    G, g = strips(rng, p, n, off, 0.05, False)
    a, b = _box_dual_simplex(lo, hi, G, g)
    la, hb = _box_lp(lo, hi, G, g)
    empty, lp_empty = bool(np.any(a > b)), bool(np.any(la > hb))
    assert empty == lp_empty
    if not empty:
        np.testing.assert_allclose(a, la, atol=1e-7)
        np.testing.assert_allclose(b, hb, atol=1e-7)


def test_rows_that_cannot_cut_return_the_box_and_a_contradiction_is_empty():
    lo, hi = np.array([0.0, 0.0]), np.array([1.0, 2.0])
    G = np.array([[1.0, 1.0], [-1.0, 0.0]])
    a, b = _box_dual_simplex(lo, hi, G, np.array([3.0, 0.5]))  # th1 + th2 <= 3 and th1 >= -0.5: redundant
    np.testing.assert_array_equal(a, lo)
    np.testing.assert_array_equal(b, hi)
    a, b = _box_dual_simplex(lo, hi, G, np.array([2.5, 0.5]))  # th1 + th2 <= 2.5 cuts the corner (1, 2) only
    np.testing.assert_allclose(a, lo)
    np.testing.assert_allclose(b, hi)
    a, b = _box_dual_simplex(lo, hi, np.array([[1.0, 1.0], [-1.0, -1.0]]), np.array([1.0, -1.5]))  # 1.5 <= s <= 1
    assert np.any(a > b)
    a, b = _box_dual_simplex(lo, hi, G, np.array([0.5, 0.0]))  # th1 + th2 <= 0.5 in the box: a triangle
    np.testing.assert_allclose(a, [0.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(b, [0.5, 0.5], atol=1e-14)


@pytest.mark.parametrize("p", [2, 3, 4])
@pytest.mark.parametrize("shape", ["hypercube", "box"])
def test_set_membership_trajectory_is_unchanged_by_the_method(p, shape):
    """The whole estimator along a trajectory: the same sets with the dual simplex as with HiGHS (within 1e-9),
    theta* always inside."""
    rng = np.random.default_rng(p)
    n = 3
    A0 = np.eye(n) + 0.1 * np.diag(np.ones(n - 1), 1)
    B0 = np.zeros((n, 1))
    B0[-1] = 0.1
    A, B = np.zeros((p, n, n)), 0.05 * rng.uniform(0.2, 1.0, size=(p, n, 1))
    A[1, 0, 0] = -0.05
    mod = AffineModel(A0, B0, np.zeros(n), A, B, np.zeros((p, n)))
    Hw, hw = np.vstack([np.eye(n), -np.eye(n)]), np.full(2 * n, 0.01)
    theta = rng.uniform(0.4, 1.2, size=p)
    est = [SetMembership(mod, Hw, hw, np.full(p, 0.2), np.full(p, 1.4), shape=shape, method=m) for m in ("auto", "lp")]
    x = np.zeros(n)
    for k in range(80):
        u = rng.uniform(-1, 1, size=1)
        w = 0.01 * (rng.choice([-1.0, 1.0], size=n) if k % 3 == 0 else rng.uniform(-1, 1, size=n))
        x_next = mod.step(x, u, theta) + w
        assert all(e.update(x, u, x_next) for e in est)
        a, b = est[0].state, est[1].state
        np.testing.assert_allclose(a.lo, b.lo, atol=1e-9)
        np.testing.assert_allclose(a.hi, b.hi, atol=1e-9)
        assert a.contains(theta, tol=1e-9)
        x = np.clip(x_next, -2, 2)
    assert est[0].state.eta < 0.9 * 1.2  # it learned something (the prior width is 1.2)


def test_auto_uses_the_closed_forms_first():
    """p = 1 and separable rows never reach an LP (their closed forms are exact)."""
    lo, hi = np.array([0.0]), np.array([1.0])
    a, b = box_intersect(lo, hi, np.array([[2.0], [-1.0]]), np.array([1.0, -0.25]))
    np.testing.assert_allclose([a[0], b[0]], [0.25, 0.5])
    G = np.array([[1.0, 0.0], [0.0, -1.0]])
    a, b = box_intersect(np.zeros(2), np.ones(2), G, np.array([0.5, -0.25]))
    np.testing.assert_allclose(a, [0.0, 0.25])
    np.testing.assert_allclose(b, [0.5, 1.0])
