"""uncertainty/periodic.py (dissertation ch. 3, Algorithm 2) against the recursions written out in the test from
sec. 3.4 (eqs. 3.6, 3.7/3.9, 3.12, 3.14/3.16, 3.21 and the acceptance rule), on random transition sequences, in
both readings; the routing of PeriodicEstimator and its radius guard. A killing test of `make mutate` (its name,
docs/mutation.md)."""
from dataclasses import dataclass

import numpy as np
import pytest

from rlc_cli.uncertainty.periodic import PeriodicEstimator, PhaseEstimator


def _reference(centre, radius, K, beta, v_max, reading, steps):
    """Algorithm 2 for one phase, written from the docstring's equations with solves instead of inverses. `steps`:
    (x, x_next, F, G) per cycle. Returns the (theta, c, z, accepted) after each cycle."""
    p = len(centre)
    n = steps[0][0].size
    c, th, z = np.array(centre, float), np.array(centre, float), float(radius)
    om, Sig, V = np.zeros((n, p)), beta * np.eye(p), beta * z ** 2
    xt, eta = np.zeros(n), np.zeros(n)
    out, projected = [], []
    for x, xn, F, G in steps:
        eps = xt - eta
        M = np.eye(n) + om @ np.linalg.solve(Sig, om.T)
        g = np.linalg.solve(M, eps)
        cand = th + np.linalg.solve(Sig, om.T @ g)  # (3.14)
        r = np.linalg.norm(cand - c)
        tb = cand if r <= z else c + (cand - c) * z / r  # the projection onto B(c, z) (3.16)
        projected.append(r > z)
        V = V - eps @ g + (v_max / K) ** 2  # (3.21)
        Sig = Sig + om.T @ om  # (3.12)
        zb = np.sqrt(max(V, 0.0) / np.min(np.linalg.eigvalsh(Sig)))
        ok = zb + np.linalg.norm(tb - c) <= z  # Alg. 2, line 4: the new ball inside the old
        th_prev = th.copy()
        if reading == "decoupled":
            th = tb
        if ok:
            c, z, th = tb.copy(), zb, tb.copy()
        xt = (1 - K) * xt + (xn - x - F - G @ th) + (1 - K) * om @ (th_prev - th)  # (3.7)/(3.9)
        om = (1 - K) * om + G  # (3.6)
        eta = (1 - K) * eta
        out.append((th.copy(), c.copy(), z, ok))
    return out, projected


def _sequence(rng, n, p, cycles, theta_true, v_max):
    """Transitions of x+ = x + F + G theta* + v, |v| <= v_max, with random states, F and G."""
    steps = []
    for _ in range(cycles):
        x, F, G = rng.normal(size=n), 0.1 * rng.normal(size=n), rng.normal(size=(n, p))
        steps.append((x, x + F + G @ theta_true + rng.uniform(-v_max, v_max, size=n), F, G))
    return steps


# (reading, n, p, seed, beta, prior offset, radius, v_max)
CASES = [("decoupled", 1, 1, 0, 2.0, 0.5, 3.0, 0.01), ("decoupled", 2, 1, 1, 2.0, 0.5, 3.0, 0.01),
         ("decoupled", 2, 2, 2, 2.0, 0.5, 3.0, 0.01), ("decoupled", 3, 2, 3, 2.0, 0.5, 3.0, 0.01),
         ("literal", 1, 1, 0, 2.0, 0.5, 3.0, 0.01), ("literal", 2, 2, 2, 2.0, 0.5, 3.0, 0.01),
         ("literal", 3, 2, 3, 2.0, 0.5, 3.0, 0.01),
         # a weak prior Sigma_0, a small ball and more noise: candidates leave the ball, so the projection onto
         # B(c, z) (3.16) is exercised (seen in the decoupled estimate, which always takes it)
         ("literal", 2, 2, 4, 0.01, 0.6, 1.0, 0.01), ("decoupled", 2, 2, 6, 0.01, 0.3, 0.5, 0.1)]


@pytest.mark.parametrize("reading,n,p,seed,beta,offset,radius,v_max", CASES)
def test_a_phase_follows_algorithm_2_written_out(reading, n, p, seed, beta, offset, radius, v_max):
    """Every cycle: the running estimate, the accepted centre and radius and the acceptance equal the recursions
    of sec. 3.4 to 1e-10; the radius never grows and some balls are accepted."""
    rng = np.random.default_rng(seed)
    theta_true = rng.normal(size=p)
    centre, K = theta_true + offset, 0.9
    steps = _sequence(rng, n, p, 40, theta_true, v_max)
    ref, projected = _reference(centre, radius, K, beta, v_max, reading, steps)
    assert beta > 1 or any(projected)
    ph = PhaseEstimator(np.array(centre), radius, K, beta, v_max, reading, n)
    zs, acc = [radius], 0
    for (x, xn, F, G), (th, c, z, ok) in zip(steps, ref):
        assert ph.update(x, None, xn, F, G) == ok
        acc += ok
        np.testing.assert_allclose(ph.theta, th, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(ph.c, c, rtol=1e-10, atol=1e-10)
        assert ph.z == pytest.approx(z, rel=1e-10, abs=1e-12)
        zs.append(ph.z)
    assert np.all(np.diff(zs) <= 1e-12) and acc >= 1 and ph.accepted == acc and ph.updates == len(steps)
    if reading == "literal":
        np.testing.assert_array_equal(ph.theta, ph.c)


def test_a_fresh_phase_starts_at_its_prior():
    ph = PhaseEstimator(np.array([1.0, -2.0]), 0.5, K=0.8, beta=3.0, v_max=0.1, n=2)
    np.testing.assert_array_equal(ph.c, [1.0, -2.0])
    np.testing.assert_array_equal(ph.theta, [1.0, -2.0])
    assert ph.z == 0.5 and ph.V == pytest.approx(3.0 * 0.25) and ph.accepted == 0 and ph.updates == 0
    np.testing.assert_array_equal(ph.Sigma, 3.0 * np.eye(2))
    assert ph.omega.shape == (2, 2) and not ph.omega.any() and not ph.x_tilde.any() and not ph.eta.any()
    assert ph.c is not ph.theta  # two arrays: the decoupled estimate moves without the accepted centre


@dataclass
class _Model:
    """x+ = x + F(x, u) + G(x, u) theta with F = 0.1 u + 0.05 x (a column of lists) and G = [x, u] per state."""
    n: int = 2
    p: int = 2

    def F(self, x, u):  # a column, as a control-affine model may return it
        return [[0.1 * float(np.sum(u)) + 0.05 * xi] for xi in x]

    def regressor(self, x, u):
        return np.column_stack([x, np.full(self.n, float(np.sum(u)))])


def test_the_estimator_routes_step_k_to_phase_k_mod_n_c():
    """Step k updates phase k mod n_c only, with F and G of that transition; the centres, radii and z_max are the
    phases'; a scalar centre is every phase's, an array gives each its own."""
    mod = _Model()
    rng = np.random.default_rng(7)
    est = PeriodicEstimator(mod, 3, 0.5, 2.0, K=0.9, beta=1.0, v_max=0.01)
    np.testing.assert_array_equal(est.centres, np.full((3, 2), 0.5))
    twins = [PhaseEstimator(np.full(2, 0.5), 2.0, 0.9, 1.0, 0.01, "decoupled", 2) for _ in range(3)]
    theta = np.array([0.3, -0.2])
    for k in range(12):
        x, u = rng.normal(size=2), rng.normal(size=1)
        F = np.asarray(mod.F(x, u)).ravel()
        xn = x + F + mod.regressor(x, u) @ theta
        assert est.update(k, x, u, xn) == twins[k % 3].update(x, u, xn, F, mod.regressor(x, u))
        for i in range(3):
            np.testing.assert_allclose(est.phases[i].c, twins[i].c, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(est.radii, [t.z for t in twins], rtol=1e-12)
    assert est.z_max == pytest.approx(max(t.z for t in twins), rel=1e-12)
    assert [ph.updates for ph in est.phases] == [4, 4, 4]
    per = PeriodicEstimator(mod, 2, np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([0.5, 0.7]), 0.9, 1.0, 0.01)
    np.testing.assert_array_equal(per.centres, [[1.0, 2.0], [3.0, 4.0]])
    np.testing.assert_array_equal(per.radii, [0.5, 0.7])


def test_a_radius_that_grows_is_an_error_naming_the_phase():
    """Lemma 14's audit: Algorithm 2 never enlarges a ball, so a phase whose radius grew is a bug, reported."""
    mod = _Model()
    est = PeriodicEstimator(mod, 2, 0.0, 1.0, K=0.9, beta=1.0, v_max=0.01)

    def grows(*args):
        est.phases[1].z += 1e-9
        return False
    est.phases[1].update = grows
    est.update(0, np.zeros(2), np.zeros(1), np.zeros(2))  # phase 0: fine
    with pytest.raises(AssertionError, match="radius of phase 1 grew"):
        est.update(1, np.zeros(2), np.zeros(1), np.zeros(2))
