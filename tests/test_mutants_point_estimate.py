"""uncertainty/point_estimate.py against its module docstring (thesis eqs. 2.20-2.21, Lemma 4): the gain bound
sup ||D(x, u)||_2^2 over the vertex pairs, computed here one pair at a time from D(x, u) = sum_p (A_p x + B_p u +
E_p) e_p' written out; the refusal (policy enforce) or warning of a gain with 1/mu <= sup ||D||^2; the estimator's
reset, its disabled mode (a projection only) and its reference step (the mutants the rest of the suite let live:
docs/mutation.md)."""

import itertools
import warnings

import numpy as np
import pytest
from rlc_cli.core.models import AffineModel
from rlc_cli.uncertainty.point_estimate import LMSEstimator, lms_bound_violation, lms_gain_bound


def model(seed, n=2, m=1, p=2):
    rng = np.random.default_rng(seed)
    return AffineModel(A0=np.eye(n) + 0.1 * rng.standard_normal((n, n)), B0=rng.standard_normal((n, m)),
                       E0=rng.standard_normal(n), A=rng.standard_normal((p, n, n)), B=rng.standard_normal((p, n, m)),
                       E=rng.standard_normal((p, n)))


def D_of(mod, x, u):
    """The regressor: column k is A_k x + B_k u + E_k."""
    return np.stack([mod.A[k] @ x + mod.B[k] @ u + mod.E[k] for k in range(mod.A.shape[0])], axis=1)


def box(lo, hi):
    return np.array(list(itertools.product(*zip(lo, hi))), float)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gain_bound_is_the_largest_squared_norm_over_the_vertex_pairs(seed):
    mod = model(seed)
    X, U = box([-1.0, -2.0], [3.0, 0.5]), box([-1.5], [2.0])
    want = max(np.linalg.norm(D_of(mod, x, u), 2) ** 2 for x in X for u in U)
    assert lms_gain_bound(mod, X, U) == pytest.approx(want, rel=1e-12)
    # one vertex each (1-D arrays): the one pair
    assert lms_gain_bound(mod, X[1], U[0]) == pytest.approx(np.linalg.norm(D_of(mod, X[1], U[0]), 2) ** 2,
                                                            rel=1e-12)


def test_gain_bound_over_many_chunks():
    # 70000 input points: 2 state points per chunk (200000 // 70000), so the 5 state points take 3 chunks, and the
    # largest pair is in the last one
    mod = AffineModel(A0=np.eye(1), B0=np.ones((1, 1)), E0=np.zeros(1), A=np.ones((1, 1, 1)), B=np.ones((1, 1, 1)),
                      E=np.zeros((1, 1)))  # D(x, u) = x + u
    X = np.array([[0.0], [1.0], [-1.0], [2.0], [-7.0]])
    U = np.linspace(-1.0, 1.0, 70000)[:, None]
    assert lms_gain_bound(mod, X, U) == pytest.approx(64.0, rel=1e-12)  # (-7 - 1)^2
    assert lms_gain_bound(mod, X[:4], U) == pytest.approx(9.0, rel=1e-12)  # (2 + 1)^2


def test_bound_violation_message_and_edge():
    assert lms_bound_violation(0.24, 4.0) is None
    msg = "LMS gain mu=0.25 violates the Lemma-4 bound 1/sup||D||^2 = 0.25; the l2 prediction-error guarantee does " \
          "not hold"
    assert lms_bound_violation(0.25, 4.0) == msg  # 1/mu > sup is strict: mu = 1/sup breaks it
    assert lms_bound_violation(3.0, 4.0).startswith("LMS gain mu=3 violates the Lemma-4 bound 1/sup||D||^2 = 0.25;")
    assert lms_bound_violation(1e9, 0.0) is None  # D = 0 everywhere: any gain
    assert lms_bound_violation(3.0, 0.5).startswith("LMS gain mu=3 violates the Lemma-4 bound 1/sup||D||^2 = 2;")
    assert lms_bound_violation(1.9, 0.5) is None


def test_estimator_refuses_or_warns_of_a_gain_too_large():
    mod = model(3)
    with pytest.raises(ValueError, match=r"^LMS gain mu=0\.5 violates the Lemma-4 bound 1/sup\|\|D\|\|\^2 = 0\.5;"):
        LMSEstimator(mod, np.zeros(2), 0.5, 2.0, policy="enforce")
    with pytest.raises(ValueError):
        LMSEstimator(mod, np.zeros(2), 0.5, 2.0)  # enforce is the default
    with pytest.warns(UserWarning, match=r"^LMS gain mu=0\.5 violates") as rec:
        est = LMSEstimator(mod, np.zeros(2), 0.5, 2.0, policy="warn")
    # stacklevel=2 names the caller (here, or mutmut's trampoline around it), not point_estimate.py itself
    assert len(rec) == 1 and not rec[0].filename.endswith("uncertainty/point_estimate.py")
    assert est.bound == 0.5 and est.mu == 0.5
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ok = LMSEstimator(mod, np.zeros(2), 0.4, 2.0, policy="warn")
    assert ok.bound == 0.5
    assert LMSEstimator(mod, np.zeros(2), 1e6, 0.0).bound == np.inf
    assert LMSEstimator(mod, np.zeros(2), 1.0, 0.5).bound == 2.0  # sup ||D||^2 below 1
    with pytest.raises(ValueError, match=r"^LMS gain mu=3 violates"):
        LMSEstimator(mod, np.zeros(2), 3.0, 0.5)


@pytest.mark.parametrize("kernel", [None, False])
def test_estimator_steps_resets_and_projects(kernel):
    mod = model(4)
    th0 = np.array([0.3, -0.2])
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    x, u, x_next = np.array([0.5, -1.0]), np.array([0.7]), np.array([0.1, 0.4])
    mu = 0.05
    est = LMSEstimator(mod, th0, mu, 1.0, kernel=kernel)
    pred = (mod.A0 + np.tensordot(th0, mod.A, 1)) @ x + (mod.B0 + np.tensordot(th0, mod.B, 1)) @ u \
        + mod.E0 + th0 @ mod.E
    want = np.clip(th0 + mu * D_of(mod, x, u).T @ (x_next - pred), lo, hi)
    np.testing.assert_allclose(est.update(x, u, x_next, lo, hi), want, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(est.theta_hat, want, rtol=1e-12, atol=1e-14)
    est.reset()
    np.testing.assert_array_equal(est.theta_hat, th0)
    assert est.theta_hat is not est.theta0  # a copy: a later step leaves theta0 alone
    est.update(x, u, x_next, lo, hi)
    np.testing.assert_array_equal(est.theta0, th0)
    off = LMSEstimator(mod, np.array([3.0, -0.5]), mu, 1.0, enabled=False, kernel=kernel)
    np.testing.assert_array_equal(off.update(x, u, x_next, lo, hi), [1.0, -0.5])  # the projection only
    np.testing.assert_array_equal(off.update(x, u, x_next, np.array([-0.2, 0.0]), hi), [1.0, 0.0])


def test_integer_prior_and_both_bounds_of_the_projection():
    mod = model(5)
    est = LMSEstimator(mod, [1, 0], 10.0, 0.01, kernel=False)  # an integer theta0 is kept as floats
    assert est.theta0.dtype == np.float64 and est.theta_hat.dtype == np.float64
    th0 = np.array([1.0, 0.0])
    lo, hi = th0 - 1e-9, th0 + 1e-9
    x, u = np.array([0.5, -1.0]), np.array([0.7])
    pred = mod.step(x, u, th0)
    hit_lo = hit_hi = False
    for sign in (1.0, -1.0):  # opposite errors, opposite steps: each bound binds in one of them
        x_next = pred + sign * np.array([3.0, -2.0])
        want = np.clip(th0 + 10.0 * D_of(mod, x, u).T @ (x_next - pred), lo, hi)
        hit_lo |= bool(np.any(want == lo))
        hit_hi |= bool(np.any(want == hi))
        for kernel in (None, False):
            e = LMSEstimator(mod, th0, 10.0, 0.01, kernel=kernel)
            np.testing.assert_allclose(e.update(x, u, x_next, lo, hi), want, rtol=0, atol=1e-15)
    assert hit_lo and hit_hi


def test_kernel_choice(monkeypatch):
    """docs/kernels.md: `kernel` False keeps `lms_step` (the reference); None follows _kernels.ENABLED."""
    from rlc_cli.uncertainty import _kernels
    from rlc_cli.uncertainty import point_estimate as pe
    calls = []
    ref = pe.lms_step
    monkeypatch.setattr(pe, "lms_step", lambda *a: calls.append(1) or ref(*a))
    mod = model(6)
    x, u, x_next = np.array([0.5, -1.0]), np.array([0.7]), np.array([0.1, 0.4])
    box = (-np.ones(2), np.ones(2))
    LMSEstimator(mod, np.zeros(2), 0.05, 1.0, kernel=False).update(x, u, x_next, *box)
    assert len(calls) == 1
    LMSEstimator(mod, np.zeros(2), 0.05, 1.0, kernel=None).update(x, u, x_next, *box)
    assert len(calls) == (1 if _kernels.ENABLED else 2)
    LMSEstimator(mod, np.zeros(2), 0.05, 1.0, enabled=False, kernel=False).update(x, u, x_next, *box)
    assert len(calls) == (1 if _kernels.ENABLED else 2)  # disabled: the projection only
