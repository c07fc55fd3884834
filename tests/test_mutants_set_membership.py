"""uncertainty/set_membership.py against its module docstring (thesis eqs. 2.8-2.10, LP 2.12, sec. 2.9): Delta_k's
rows G_k = -H_w D, g_k = h_w + H_w d written out here; the box update as the bounding box of the intersection, by
one LP per bound written here (scipy's linprog on the rows as given, not the module's stacked LP); the hypercube
rule (eta' = max width, only if it shrinks, the centre clipped to th_bar -+ (eta - eta')/2); a breach kept or
reinflated from Theta_0 and the newest `window` transitions; the noise inflation |H_w| n_bar + max |H_w A(th)| n_bar
(the mutants the rest of the suite let live: docs/mutation.md)."""

import itertools

import numpy as np
import pytest
from rlc_cli.core.models import AffineModel
from rlc_cli.uncertainty import set_membership as sm
from rlc_cli.uncertainty.set_membership import SetMembership, SetState


def lp_box(lo, hi, G, g):
    """max / min th_j over {lo <= th <= hi, G th <= g}, one LP each; None when empty."""
    from scipy.optimize import linprog
    p = len(lo)
    out_lo, out_hi = np.empty(p), np.empty(p)
    for j in range(p):
        for sgn, out in ((1.0, out_hi), (-1.0, out_lo)):
            c = np.zeros(p)
            c[j] = -sgn
            r = linprog(c, A_ub=G, b_ub=g, bounds=list(zip(lo, hi)), method="highs")
            if r.status == 2:
                return None
            out[j] = r.x[j]
    return out_lo, out_hi


# x+ = A(th) x + B(th) u + E(th) + w, |w|_inf <= 0.1: two states, one input, two parameters
MOD = AffineModel(A0=np.array([[1.0, 0.1], [0.0, 0.9]]), B0=np.array([[0.0], [0.5]]), E0=np.array([0.0, -0.2]),
                  A=np.array([[[0.0, 0.0], [0.2, 0.0]], [[0.0, 0.0], [0.0, 0.0]]]),
                  B=np.array([[[0.0], [0.0]], [[0.0], [0.3]]]), E=np.array([[0.1, 0.0], [0.0, 0.05]]))
H_W, H_W_h = np.vstack([np.eye(2), -np.eye(2)]), np.full(4, 0.1)


def D_and_d(x, u, x_next):
    D = np.stack([MOD.A[k] @ x + MOD.B[k] @ u + MOD.E[k] for k in range(2)], axis=1)
    d = MOD.A0 @ x + MOD.B0 @ u + MOD.E0 - x_next
    return D, d


def test_nonfalsified_rows_are_the_definition():
    x, u, x_next = np.array([0.4, -1.2]), np.array([0.8]), np.array([0.3, -0.6])
    D, d = D_and_d(x, u, x_next)
    G, g = sm.nonfalsified(MOD, H_W, H_W_h, x, u, x_next)
    np.testing.assert_allclose(G, -H_W @ D, atol=1e-15)
    np.testing.assert_allclose(g, H_W_h + H_W @ d, atol=1e-15)
    # theta* with |w| <= 0.1 satisfies its rows
    th = np.array([0.7, -0.4])
    nxt = MOD.step(x, u, th) + np.array([0.1, -0.1])
    G, g = sm.nonfalsified(MOD, H_W, H_W_h, x, u, nxt)
    assert np.all(G @ th <= g + 1e-12)


def test_interval_intersect_closed_form():
    # 2 th <= 3 (th <= 1.5), -4 th <= 2 (th >= -0.5), 0 th <= 1 (no constraint), within [-1, 1]
    assert sm.interval_intersect(-1.0, 1.0, [2.0, -4.0, 0.0], [3.0, 2.0, 1.0]) == (-0.5, 1.0)
    assert sm.interval_intersect(-1.0, 2.0, [[2.0], [4.0]], [[3.0], [2.0]]) == (-1.0, 0.5)  # the tighter of two
    assert sm.interval_intersect(-1.0, 1.0, [-1.0, -2.0], [-0.2, 0.2]) == (0.2, 1.0)  # th >= 0.2, th >= -0.1
    assert sm.interval_intersect(-1.0, 1.0, [0.0], [-1e-3]) == (1.0, 0.0)  # 0 <= -1e-3: empty
    assert sm.interval_intersect(-1.0, 1.0, [0.0], [-1e-13]) == (-1.0, 1.0)  # round-off of a zero row
    assert sm.interval_intersect(-1.0, 1.0, [1e-13], [-5.0]) == (1.0, 0.0)  # |a| <= tol: a zero row, 0 <= -5 fails
    lo, hi = sm.interval_intersect(0.0, 1.0, [1.0], [-0.5])
    assert lo > hi  # th <= -0.5 on [0, 1]


def test_interval_intersect_tolerance_argument():
    assert sm.interval_intersect(-1.0, 1.0, [1e-6], [1e-7], tol=1e-5) == (-1.0, 1.0)
    assert sm.interval_intersect(-1.0, 1.0, [1e-6], [1e-7], tol=1e-7) == (-1.0, 0.1)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("method", ["auto", "lp"])
def test_box_intersect_is_the_bounding_box_by_lps(seed, method):
    rng = np.random.default_rng(seed)
    p = 2 + seed % 2
    th = rng.uniform(-0.5, 0.5, p)
    G = rng.standard_normal((6, p))
    g = G @ th + rng.uniform(0.05, 0.6, 6)  # th inside: never empty
    lo, hi = -np.ones(p), np.ones(p)
    want = lp_box(lo, hi, G, g)
    got = sm.box_intersect(lo, hi, G, g, method)
    np.testing.assert_allclose(got[0], want[0], atol=1e-8)
    np.testing.assert_allclose(got[1], want[1], atol=1e-8)
    assert np.all(got[0] <= th + 1e-9) and np.all(th <= got[1] + 1e-9)


@pytest.mark.parametrize("method", ["auto", "lp"])
def test_box_intersect_by_hand(method):
    lo, hi = np.array([0.0, 0.0]), np.array([2.0, 2.0])
    # th1 + th2 <= 1 on [0, 2]^2: the triangle's box [0, 1]^2
    a, b = sm.box_intersect(lo, hi, np.array([[1.0, 1.0]]), np.array([1.0]), method)
    np.testing.assert_allclose(a, [0, 0], atol=1e-12)
    np.testing.assert_allclose(b, [1, 1], atol=1e-12)
    # th1 - th2 >= 1.5 and th1 + th2 <= 2.5: th1 in [1.5, 2], th2 in [0, 0.5]
    a, b = sm.box_intersect(lo, hi, np.array([[-1.0, 1.0], [1.0, 1.0]]), np.array([-1.5, 2.5]), method)
    np.testing.assert_allclose(a, [1.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(b, [2.0, 0.5], atol=1e-12)
    # th1 + th2 <= -1: empty
    a, b = sm.box_intersect(lo, hi, np.array([[1.0, 1.0]]), np.array([-1.0]), method)
    assert np.any(a > b)
    # a row that does not cut: the box itself
    a, b = sm.box_intersect(lo, hi, np.array([[1.0, 1.0]]), np.array([10.0]), method)
    np.testing.assert_array_equal(a, lo)
    np.testing.assert_array_equal(b, hi)
    # p = 1
    a, b = sm.box_intersect([0.0], [2.0], np.array([[2.0], [-1.0]]), np.array([3.0, -0.25]), method)
    assert (a.tolist(), b.tolist()) == ([0.25], [1.5])


def test_separable_rows_and_tiny_couplings():
    lo, hi = np.array([-1.0, -2.0]), np.array([1.0, 2.0])
    # 2 th1 <= 1, -th2 <= 1 (th2 >= -1), th2 + 1e-14 th1 <= 1.5: the tiny term moved to the right at its worst case
    G = np.array([[2.0, 0.0], [0.0, -1.0], [1e-14, 1.0]])
    g = np.array([1.0, 1.0, 1.5])
    a, b = sm._separable(G, g, lo, hi)
    np.testing.assert_array_equal(a, [-1.0, -1.0])
    assert b[0] == 0.5 and b[1] == pytest.approx(1.5 - 1e-14, abs=0) and b[1] < 1.5
    assert sm._separable(np.array([[1.0, 0.5]]), np.array([1.0]), lo, hi) is None  # coupled
    a, b = sm._separable(np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([-1e-3, 5.0]), lo, hi)
    assert np.all(a > b)  # 0 <= -1e-3: empty
    a, b = sm._separable(np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([0.0, 0.5]), lo, hi)
    np.testing.assert_array_equal(a, lo)
    np.testing.assert_array_equal(b, [0.5, 2.0])
    # a row of only tiny entries relative to its largest (1e-13 of 1): its small entry goes to the rhs
    a, b = sm._separable(np.array([[1.0, 1e-13]]), np.array([0.5]), lo, hi)
    assert b[0] == pytest.approx(0.5 - 2e-13, abs=1e-16) and b[1] == 2.0


@pytest.mark.parametrize("tb, eta, lo, hi, want_tb, want_eta", [
    ([0.0, 0.0], 2.0, [-0.2, -0.5], [0.6, 0.1], [0.2, -0.2], 0.8),  # eta' = 0.8, centre (0.2, -0.2) within 0.6
    ([0.0, 0.0], 2.0, [0.7, 0.7], [0.9, 0.8], [0.8, 0.75], 0.2),  # centre (0.8, 0.75) within 0.9 of (0, 0)
    ([0.0, 0.0], 1.0, [-1.0, 0.0], [0.5, 0.1], [0.0, 0.0], 1.0),  # eta' = 1.5 >= 1: unchanged
    ([0.0, 0.0], 1.0, [0.0, 0.0], [1.0, 0.2], [0.0, 0.0], 1.0),  # eta' = 1.0, not < 1: unchanged
    ([1.0], 1.0, [1.3], [1.3], [1.3], 0.0),  # exactly identified: eta' = 0
])
def test_hypercube_rule(tb, eta, lo, hi, want_tb, want_eta):
    lo, hi = np.array(lo), np.array(hi)
    eta_new = float(np.max(hi - lo))
    if eta_new < eta:  # the docstring's rule, written out
        half = (eta - eta_new) / 2
        want_tb = np.clip((lo + hi) / 2, np.array(tb) - half, np.array(tb) + half)
    got_tb, got_eta = sm.hypercube_update(np.array(tb), eta, lo, hi)
    np.testing.assert_allclose(got_tb, want_tb, atol=1e-15)
    assert got_eta == pytest.approx(want_eta, abs=1e-15)


def test_hypercube_rule_clips_the_centre():
    # eta 1 -> 0.2 (half 0.4): the new centre (0.8, -0.9) moves at most 0.4 from (0, 0)
    tb, eta = sm.hypercube_update(np.zeros(2), 1.0, np.array([0.7, -1.0]), np.array([0.9, -0.8]))
    np.testing.assert_allclose(tb, [0.4, -0.4], atol=1e-15)
    assert eta == pytest.approx(0.2)
    tb, eta = sm.hypercube_update(np.zeros(1), 1.0, np.array([0.2]), np.array([0.1]))  # crossed: eta' < 0 -> 0
    assert eta == 0.0 and tb[0] == pytest.approx(0.15)


def test_resolve_shape():
    assert sm.resolve_shape("auto", [0, 0], [1, 1]) == "hypercube"
    assert sm.resolve_shape("auto", [0, 1], [1, 2 + 1e-12]) == "hypercube"  # equal to rtol 1e-9
    assert sm.resolve_shape("auto", [0, 0], [1, 2]) == "box"
    assert sm.resolve_shape("box", [0, 0], [1, 1]) == "box"
    assert sm.resolve_shape("hypercube", [0, 0], [1, 2]) == "hypercube"


def test_set_state_copy_and_contains():
    s = SetState(np.array([0.0, -1.0]), np.array([1.0, 1.0]), np.array([0.5, 0.0]), 2.0, 3, 1)
    c = s.copy()
    assert (c.eta, c.updates, c.infeasible) == (2.0, 3, 1)
    for a in ("lo", "hi", "theta_bar"):
        np.testing.assert_array_equal(getattr(c, a), getattr(s, a))
        assert getattr(c, a) is not getattr(s, a)
    assert s.contains([0.5, 0.5]) and s.contains([1.0 + 5e-10, -1.0 - 5e-10])
    assert not s.contains([1.0 + 2e-9, 0.0]) and not s.contains([0.5, -1.0 - 2e-9])
    assert s.contains([1.05, 0.0], tol=0.1) and not s.contains([1.05, 0.0], tol=0.01)


def test_constructor_refusals_and_priors():
    with pytest.raises(ValueError, match=r"^unknown set shape 'ball'$"):
        SetMembership(MOD, H_W, H_W_h, [0, 0], [1, 1], shape="ball")
    with pytest.raises(ValueError, match=r"^unknown breach policy 'ignore'$"):
        SetMembership(MOD, H_W, H_W_h, [0, 0], [1, 1], on_breach="ignore")
    cube = SetMembership(MOD, H_W, H_W_h, [0.0, 0.0], [1.0, 2.0], shape="hypercube")
    st = cube.state  # one width (the largest) around the prior's centre
    np.testing.assert_allclose(st.theta_bar, [0.5, 1.0])
    np.testing.assert_allclose(st.lo, [-0.5, 0.0])
    np.testing.assert_allclose(st.hi, [1.5, 2.0])
    assert st.eta == 2.0 and (st.updates, st.infeasible) == (0, 0)
    box = SetMembership(MOD, H_W, H_W_h, [0.0, 0.0], [1.0, 2.0], shape="box")
    np.testing.assert_array_equal(box.state.lo, [0, 0])
    np.testing.assert_array_equal(box.state.hi, [1, 2])
    np.testing.assert_array_equal(box.state.theta_bar, [0.5, 1.0])
    assert box.state.eta == 2.0
    assert SetMembership(MOD, H_W, H_W_h, [0, 0], [1, 1], window=0).window == 1


def test_noise_inflation_formula():
    n = np.array([0.01, 0.02])
    est = SetMembership(MOD, H_W, H_W_h, [0.0, -1.0], [1.0, 1.0], shape="box", noise=n)
    worst = np.max([np.abs(H_W @ (MOD.A0 + np.tensordot(np.array(th), MOD.A, 1))) @ n
                    for th in itertools.product([0.0, 1.0], [-1.0, 1.0])], axis=0)
    np.testing.assert_allclose(est.noise_inflation(), np.abs(H_W) @ n + worst, atol=1e-15)
    np.testing.assert_allclose(est.h_eff, H_W_h + np.abs(H_W) @ n + worst, atol=1e-15)
    quiet = SetMembership(MOD, H_W, H_W_h, [0.0, -1.0], [1.0, 1.0], noise=[0.0, 0.0])
    np.testing.assert_array_equal(quiet.noise_inflation(), np.zeros(4))
    np.testing.assert_array_equal(SetMembership(MOD, H_W, H_W_h, [0, 0], [1, 1]).h_eff, H_W_h)


def transitions(theta, rng, k):
    out = []
    x = np.zeros(2)
    for _ in range(k):
        u = rng.uniform(-1, 1, 1)
        nxt = MOD.step(x, u, theta) + rng.uniform(-0.1, 0.1, 2)
        out.append((x, u, nxt))
        x = np.clip(nxt, -2, 2)
    return out


@pytest.mark.parametrize("kernel", [None, False])
@pytest.mark.parametrize("shape", ["box", "hypercube"])
def test_updates_follow_the_definition(kernel, shape):
    """Each step: the new box is the previous set's box intersected with Delta_k (LPs here), then the shape's
    rule; theta* stays inside; update() says True; updates counts."""
    theta = np.array([0.6, -0.3])
    est = SetMembership(MOD, H_W, H_W_h, [-1.0, -1.0], [1.0, 1.0], shape=shape, kernel=kernel)
    for k, (x, u, nxt) in enumerate(transitions(theta, np.random.default_rng(3), 12), start=1):
        prev = est.state.copy()
        D, d = D_and_d(x, u, nxt)
        want = lp_box(prev.lo, prev.hi, -H_W @ D, H_W_h + H_W @ d)
        assert est.update(x, u, nxt) is True
        st = est.state
        if shape == "box":
            np.testing.assert_allclose(st.lo, want[0], atol=1e-8)
            np.testing.assert_allclose(st.hi, want[1], atol=1e-8)
            np.testing.assert_allclose(st.theta_bar, (want[0] + want[1]) / 2, atol=1e-8)
            assert st.eta == pytest.approx(np.max(want[1] - want[0]), abs=1e-8)
        else:
            tb, eta = sm.hypercube_update(prev.theta_bar, prev.eta, *want)
            np.testing.assert_allclose(st.theta_bar, tb, atol=1e-8)
            assert st.eta == pytest.approx(eta, abs=1e-8)
            np.testing.assert_allclose(st.lo, tb - eta / 2, atol=1e-8)
            np.testing.assert_allclose(st.hi, tb + eta / 2, atol=1e-8)
        assert st.contains(theta) and st.updates == k and st.infeasible == 0
    assert est.breaches == 0 and est.last_reinflated is False
    est.reset()
    np.testing.assert_array_equal(est.state.lo, est.prior().lo)
    assert est.state.updates == 0 and est._recent == []


@pytest.mark.parametrize("kernel", [None, False])
@pytest.mark.parametrize("shape", ["box", "hypercube"])
def test_a_breach_is_kept_or_reinflated(kernel, shape):
    theta = np.array([0.6, -0.3])
    data = transitions(theta, np.random.default_rng(4), 15)
    jump = np.array([-0.7, -0.9])  # theta* jumps far outside the learned set
    x, u = np.array([2.0, 2.0]), np.array([2.0])  # an informative transition: th1 to -+0.25, th2 to -+0.15
    nxt = MOD.step(x, u, jump)
    for policy in ("keep", "reinflate"):
        est = SetMembership(MOD, H_W, H_W_h, [-1.0, -1.0], [1.0, 1.0], shape=shape, kernel=kernel, on_breach=policy)
        for t in data:
            est.update(*t)
        before = est.state.copy()
        assert not before.contains(jump)
        assert est.update(x, u, nxt) is False
        assert est.breaches == 1 and est.state.infeasible == 1 and est.state.updates == 16
        if policy == "keep":
            np.testing.assert_array_equal(est.state.lo, before.lo)
            np.testing.assert_array_equal(est.state.hi, before.hi)
            assert est.last_reinflated is False
        else:  # Theta_0 ∩ Delta of the newest transition (window 1), then the shape's cube inside Theta_0
            D, d = D_and_d(x, u, nxt)
            want = lp_box(-np.ones(2), np.ones(2), -H_W @ D, H_W_h + H_W @ d)
            if shape == "box":
                np.testing.assert_allclose(est.state.lo, want[0], atol=1e-8)
                np.testing.assert_allclose(est.state.hi, want[1], atol=1e-8)
            else:
                eta = float(np.max(want[1] - want[0]))
                c = np.clip((want[0] + want[1]) / 2, -1 + eta / 2, 1 - eta / 2)
                np.testing.assert_allclose(est.state.theta_bar, c, atol=1e-8)
                assert est.state.eta == pytest.approx(eta, abs=1e-8)
                np.testing.assert_allclose(est.state.lo, c - eta / 2, atol=1e-8)
            assert est.state.contains(jump) and est.last_reinflated is True
            assert len(est._recent) == 1
            assert est.update(*transitions(jump, np.random.default_rng(5), 1)[0]) is True  # consistent with jump
            assert est.last_reinflated is False


@pytest.mark.parametrize("kernel", [None, False])
def test_reinflation_window_uses_the_newest_transitions_that_stay_consistent(kernel):
    """window 3: Theta_0 ∩ Delta_newest ∩ Delta_2nd ∩ Delta_3rd, newest first, stopping before it empties."""
    theta, jump = np.array([0.6, -0.3]), np.array([-0.7, 0.8])
    rng = np.random.default_rng(8)
    est = SetMembership(MOD, H_W, H_W_h, [-1.0, -1.0], [1.0, 1.0], shape="box", window=3, kernel=kernel)
    before = transitions(theta, rng, 10)
    for t in before:
        est.update(*t)
    after = transitions(jump, rng, 3)
    rows = []
    for t in after:
        ok = est.update(*t)
        D, d = D_and_d(*t)
        rows.insert(0, (-H_W @ D, H_W_h + H_W @ d))
        if not ok:
            break
    assert est.breaches == 1
    lo, hi = -np.ones(2), np.ones(2)
    D, d = D_and_d(*before[-1])
    history = rows + [(-H_W @ D, H_W_h + H_W @ d)]
    for G, g in history[:3]:
        got = lp_box(lo, hi, G, g)
        if got is None:
            break
        lo, hi = got
    np.testing.assert_allclose(est.state.lo, lo, atol=1e-8)
    np.testing.assert_allclose(est.state.hi, hi, atol=1e-8)


def test_a_disabled_estimator_never_moves():
    est = SetMembership(MOD, H_W, H_W_h, [-1.0, -1.0], [1.0, 1.0], enabled=False)
    x, u = np.array([0.5, 0.5]), np.array([1.0])
    assert est.update(x, u, MOD.step(x, u, np.array([5.0, 5.0]))) is True
    np.testing.assert_array_equal(est.state.lo, [-1, -1])
    assert est.state.updates == 0 and est.breaches == 0


class OwnRegressor(AffineModel):
    """The same dynamics with its own regressor (Python code): the kernel then takes the rows (update_rows)."""

    def regressor(self, x, u):
        return np.stack([self.A[k] @ x + self.B[k] @ u + self.E[k] for k in range(self.A.shape[0])], axis=1)


@pytest.mark.parametrize("shape", ["box", "hypercube"])
def test_a_model_with_its_own_regressor_gives_the_same_sets(shape):
    own = OwnRegressor(MOD.A0, MOD.B0, MOD.E0, MOD.A, MOD.B, MOD.E)
    theta = np.array([0.6, -0.3])
    a = SetMembership(own, H_W, H_W_h, [-1.0, -1.0], [1.0, 1.0], shape=shape)
    b = SetMembership(MOD, H_W, H_W_h, [-1.0, -1.0], [1.0, 1.0], shape=shape, kernel=False)
    for t in transitions(theta, np.random.default_rng(11), 10):
        prev = a.state.copy()
        D, d = D_and_d(*t)
        want = lp_box(prev.lo, prev.hi, -H_W @ D, H_W_h + H_W @ d)
        assert a.update(*t) is True and b.update(*t) is True
        np.testing.assert_allclose(a.state.lo, b.state.lo, atol=1e-9)
        np.testing.assert_allclose(a.state.hi, b.state.hi, atol=1e-9)
        np.testing.assert_allclose(a.state.theta_bar, b.state.theta_bar, atol=1e-9)
        assert a.state.eta == pytest.approx(b.state.eta, abs=1e-9)
        if shape == "box":
            np.testing.assert_allclose(a.state.lo, want[0], atol=1e-8)
            np.testing.assert_allclose(a.state.hi, want[1], atol=1e-8)
    assert a.state.updates == 10 and a.breaches == 0
    np.testing.assert_allclose(a._recent[0][0], -H_W @ D_and_d(*t)[0], atol=1e-15)


@pytest.mark.parametrize("kernel", [None, False])
@pytest.mark.parametrize("window", [1, 2, 3])
def test_the_newest_window_transitions_are_kept_newest_first(kernel, window):
    est = SetMembership(MOD, H_W, H_W_h, [-1.0, -1.0], [1.0, 1.0], shape="box", window=window, kernel=kernel)
    data = transitions(np.array([0.6, -0.3]), np.random.default_rng(12), 5)
    for k, t in enumerate(data, start=1):
        est.update(*t)
        assert len(est._recent) == min(k, window)
        for (G, g), s in zip(est._recent, data[k - 1::-1]):
            D, d = D_and_d(*s)
            np.testing.assert_allclose(G, -H_W @ D, atol=1e-15)
            np.testing.assert_allclose(g, H_W_h + H_W @ d, atol=1e-15)


@pytest.mark.parametrize("kernel", [None, False])
@pytest.mark.parametrize("shape", ["box", "hypercube"])
@pytest.mark.parametrize("jump", [(-0.7, -0.9), (0.95, 0.9)])
def test_reinflation_after_each_breach(kernel, shape, jump):
    """Two breaches, each reinflated: the counts, theta_bar and eta of the new set, the hypercube kept inside Theta_0
    (clipped at the lower or the upper side), reset() clears the flag."""
    jump = np.array(jump)
    est = SetMembership(MOD, H_W, H_W_h, [-1.0, -1.0], [1.0, 1.0], shape=shape, kernel=kernel)
    for t in transitions(np.array([0.6, -0.3]), np.random.default_rng(4), 15):
        est.update(*t)
    for n, theta in enumerate((jump, np.array([0.6, -0.3])), start=1):
        x, u = np.array([2.0, 2.0]), np.array([2.0])
        nxt = MOD.step(x, u, theta)
        if est.state.contains(theta):
            continue
        assert est.update(x, u, nxt) is False
        assert est.breaches == n and est.state.infeasible == n
        D, d = D_and_d(x, u, nxt)
        lo, hi = lp_box(-np.ones(2), np.ones(2), -H_W @ D, H_W_h + H_W @ d)
        st = est.state
        if shape == "box":
            np.testing.assert_allclose((st.lo, st.hi), (lo, hi), atol=1e-8)
            np.testing.assert_allclose(st.theta_bar, (lo + hi) / 2, atol=1e-8)
            assert st.eta == pytest.approx(np.max(hi - lo), abs=1e-8)
        else:
            eta = float(np.max(hi - lo))
            c = np.clip((lo + hi) / 2, -1 + eta / 2, 1 - eta / 2)
            np.testing.assert_allclose(st.theta_bar, c, atol=1e-8)
            np.testing.assert_allclose(st.hi, c + eta / 2, atol=1e-8)
            assert np.all(st.lo >= -1 - 1e-12) and np.all(st.hi <= 1 + 1e-12)
        assert st.contains(theta) and est.last_reinflated is True
    est.reset()
    assert est.last_reinflated is False and est.state.infeasible == 0


def test_settle_collapses_a_crossing_within_round_off_and_breaches_beyond():
    """_settle's rule (its docstring): lo > hi + 1e-9 max(1, |hi_prev|) is a breach; a smaller crossing collapses to
    the midpoint, clipped into the previous set."""
    def fresh(hi_prev=1.0):
        est = SetMembership(MOD, H_W, H_W_h, [-hi_prev, -hi_prev], [hi_prev, hi_prev], shape="box", kernel=False)
        return est, est.state
    est, st = fresh()
    assert est._settle(st, np.array([0.5 + 4e-10, 0.2]), np.array([0.5, 0.3])) is True  # crossed by 4e-10
    assert st.lo[0] == st.hi[0] == pytest.approx(0.5 + 2e-10, abs=1e-16) and (st.lo[1], st.hi[1]) == (0.2, 0.3)
    assert st.theta_bar[1] == pytest.approx(0.25) and st.eta == pytest.approx(0.1)
    est, st = fresh()
    assert est._settle(st, np.array([0.5, 0.2]), np.array([0.5 + 5e-10, 0.3])) is True  # narrow, not crossed
    assert (st.lo[0], st.hi[0]) == (0.5, 0.5 + 5e-10)
    est, st = fresh()
    assert est._settle(st, np.array([0.5 + 1.5e-9, 0.2]), np.array([0.5, 0.3])) is False  # beyond 1e-9: a breach
    assert est.breaches == 1
    est, st = fresh(1e3)  # the round-off allowance grows with |hi_prev|: 1e-6 here
    assert est._settle(st, np.array([0.5 + 1e-7, 0.2]), np.array([0.5, 0.3])) is True
    est, st = fresh()  # the midpoint clipped into the previous set, above and below
    assert est._settle(st, np.array([1.0 + 4e-10, -1.0]), np.array([1.0, -1.0 - 4e-10])) is True
    np.testing.assert_array_equal(st.lo, [1.0, -1.0])
    np.testing.assert_array_equal(st.hi, [1.0, -1.0])


def test_more_closed_form_edges():
    # a zero row violated beside a coupled row: empty (the separable form cannot answer, the simplex must)
    for method in ("auto", "lp"):
        a, b = sm.box_intersect(np.zeros(2), np.ones(2), np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([-1.0, 1.0]),
                                method)
        assert a.shape == b.shape == (2,) and np.any(a > b)
    a, b = sm._box_dual_simplex(np.zeros(3), np.ones(3), np.array([[1.0, 1.0, 1.0]]), np.array([-1.0]))
    assert a.shape == b.shape == (3,) and np.any(a > b)
    a, b = sm._box_dual_simplex(np.zeros(3), np.ones(3), np.array([[0.0, 0.0, 0.0]]), np.array([-1.0]))
    assert a.shape == b.shape == (3,) and np.any(a > b)
    assert sm.resolve_shape("auto", [0, 0], [1, 1 + 1e-7]) == "box"  # equal widths means to rtol 1e-9
    s = SetState(np.array([0.5]), np.array([1.0]), np.array([0.75]), 0.5)
    assert s.contains([0.25], tol=0.25) and s.contains([1.25], tol=0.25)  # inclusive at lo - tol and hi + tol
    assert not s.contains([0.125], tol=0.25) and not s.contains([1.5], tol=0.25)


def test_integer_inputs_are_read_as_floats():
    # a box and a prior given as integers: the same sets as with floats (no truncation of the new bounds)
    a, b = sm.box_intersect([0, 0], [2, 2], np.array([[2.0, 0.0], [0.0, -4.0]]), np.array([3.0, -1.0]))
    np.testing.assert_array_equal(a, [0.0, 0.25])
    np.testing.assert_array_equal(b, [1.5, 2.0])
    theta = np.array([0.6, -0.3])
    data = transitions(theta, np.random.default_rng(13), 6)
    for kernel in (None, False):
        i = SetMembership(MOD, H_W.astype(int), H_W_h, [-1, -1], [1, 1], shape="box", kernel=kernel)
        f = SetMembership(MOD, H_W, H_W_h, [-1.0, -1.0], [1.0, 1.0], shape="box", kernel=kernel)
        assert i.last_reinflated is False and i.breaches == 0 and i.h_eff.dtype == np.float64
        for t in data:
            i.update(*t)
            f.update(*t)
        np.testing.assert_allclose(i.state.lo, f.state.lo, atol=1e-12)
        np.testing.assert_allclose(i.state.hi, f.state.hi, atol=1e-12)


class OffsetModel:
    """x+ = x + F + G th (no A_of): the noise enters through the identity."""

    def __init__(self, G):
        self.G = np.asarray(G, float)

    def regressor(self, x, u):
        return self.G

    def offset(self, x_next, x, u):
        return np.asarray(x, float) - np.asarray(x_next, float)


def test_noise_inflation_without_a_state_matrix_and_priors_off_the_origin():
    n = np.array([0.01, 0.03])
    est = SetMembership(OffsetModel(np.eye(2)), H_W, H_W_h, [0.0, -1.0], [1.0, 1.0], shape="box", noise=n,
                        kernel=False)
    np.testing.assert_allclose(est.noise_inflation(), 2 * np.abs(H_W) @ n, atol=1e-15)  # |H_w| n twice
    box = SetMembership(MOD, H_W, H_W_h, [1.0, -3.0], [2.0, 1.0], shape="box")
    assert box.state.eta == 4.0 and box.state.theta_bar.tolist() == [1.5, -1.0]
    cube = SetMembership(MOD, H_W, H_W_h, [1.0, -3.0], [2.0, 1.0], shape="hypercube")
    assert cube.state.eta == 4.0
    np.testing.assert_array_equal(cube.state.lo, [-0.5, -3.0])
    np.testing.assert_array_equal(cube.state.hi, [3.5, 1.0])
