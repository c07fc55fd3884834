"""SQP-ILC core (chapter 2): the mass-spring-damper numerics, the time-optimal reference, the filter and a short
closed loop of Algorithm 1 against the true plant. Fast (no runner, no I/O)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rlc_cli.core.contracts import IterationTrace
from rlc_cli.controllers.sqp_ilc import KINDS, Filter, SQPFilterILC, SQPILC, SQPILCConfig
from rlc_cli.plants import mass_spring as ms

SYSTEMS = {"true": (ms.A_TRUE, ms.B_TRUE), "model": (ms.A_MODEL, ms.B_MODEL)}


def _rk4_zoh(A, B, tau, steps=4000):
    """Ad, Gamma by RK4 on the augmented system d/dt [Phi, G] = [A Phi, A G + B] from [I, 0]."""
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A, B
    X = np.eye(n + 1)
    h = tau / steps
    for _ in range(steps):
        k1 = M @ X
        k2 = M @ (X + 0.5 * h * k1)
        k3 = M @ (X + 0.5 * h * k2)
        k4 = M @ (X + h * k3)
        X = X + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return X[:n, :n], X[:n, n]


@pytest.mark.parametrize("which", ["true", "model"])
@pytest.mark.parametrize("tau", [0.004, 0.0125, 0.3, 1.0])
def test_discretisation_matches_rk4(which, tau):
    A, B = SYSTEMS[which]
    Ad, Gam = ms.discretise(A, B, tau)
    Ad_r, Gam_r = _rk4_zoh(A, B, tau)
    assert np.max(np.abs(Ad - Ad_r)) < 1e-8
    assert np.max(np.abs(Gam - Gam_r)) < 1e-8


def test_tau_derivatives_of_the_discretisation():
    A, B = SYSTEMS["true"]
    h = 1e-6
    for tau in (0.01, 0.2, 0.9):
        _, _, dAd, dGam = ms.discretise(A, B, tau, derivatives=True)
        Ap, Gp = ms.discretise(A, B, tau + h)
        Am, Gm = ms.discretise(A, B, tau - h)
        assert np.max(np.abs(dAd - (Ap - Am) / (2 * h))) < 1e-7
        assert np.max(np.abs(dGam - (Gp - Gm) / (2 * h))) < 1e-7
        Ad, G = ms.discretise(A, B, tau)
        assert np.allclose(dGam, A @ G + B, atol=1e-12)  # e^{A tau} B = A Gamma + B


def _random_trial(seed, n=80):
    rng = np.random.default_rng(seed)
    return rng.uniform(-40, 40, n), rng.uniform(0.0, 0.02, n)


@pytest.mark.parametrize("which", ["true", "model"])
def test_output_jacobians_vs_central_differences(which):
    A, B = SYSTEMS[which]
    u, tau = _random_trial(1 if which == "true" else 2)
    n = u.size
    Ju, Jt, z = ms.output_jacobians(A, B, ms.C_OUT, u, tau)
    z2, y = ms.simulate(A, B, ms.C_OUT, u, tau)
    assert np.allclose(z, z2)
    h = 1e-6
    y_of = lambda uu, tt: ms.simulate(A, B, ms.C_OUT, uu, tt)[1][1:]
    Ju_fd, Jt_fd = np.zeros((n, n)), np.zeros((n, n))
    for k in range(n):
        e = np.zeros(n)
        e[k] = h
        Ju_fd[:, k] = (y_of(u + e, tau) - y_of(u - e, tau)) / (2 * h)
        Jt_fd[:, k] = (y_of(u, tau + e) - y_of(u, tau - e)) / (2 * h)
    assert np.max(np.abs(Ju - Ju_fd)) <= 1e-6 * max(1.0, np.max(np.abs(Ju)))
    assert np.max(np.abs(Jt - Jt_fd)) <= 1e-6 * max(1.0, np.max(np.abs(Jt)))
    assert np.all(np.triu(Ju, 1) == 0) and np.all(np.triu(Jt, 1) == 0)  # causality: y_m does not depend on k >= m
    assert np.max(np.abs(Jt)) > 1.0  # the tau-Jacobian is not trivially zero here


def test_output_jacobians_are_fast():
    import time
    u, tau = _random_trial(3)
    ms.output_jacobians(ms.A_MODEL, ms.B_MODEL, ms.C_OUT, u, tau)
    t0 = time.perf_counter()
    for _ in range(10):
        ms.output_jacobians(ms.A_MODEL, ms.B_MODEL, ms.C_OUT, u, tau)
    assert (time.perf_counter() - t0) / 10 < 0.05


def test_restoration_point_is_feasible_and_interior():
    xb = ms.restoration_point()
    u, tau = xb[:80], xb[80:]
    _, y = ms.simulate(ms.A_TRUE, ms.B_TRUE, ms.C_OUT, u, tau)
    assert abs(y[40] - 1.0) < 1e-9 and abs(y[80]) < 1e-9
    assert np.allclose(tau, 1 / 80) and 14.0 < np.max(np.abs(u)) < 16.0  # a pilot run gave 14.8


def test_time_optimal_reference():
    ref = ms.time_optimal_reference()
    assert abs(ref.T - 0.3583) / 0.3583 < 0.01
    assert ref.n_switches == 1
    (u1, d1), (u2, d2) = ref.segments
    assert u1 == 40.0 and u2 == -40.0
    assert abs(d1 - 0.1446) < 0.002 and abs(d2 - 0.2137) < 0.002
    assert d1 < ref.t_waypoint < ref.T  # the waypoint sample falls in the -40 segment
    y40, y80 = ref.y_waypoints
    assert abs(y40 - 0.8) < 1e-6 and abs(y80 - 0.2) < 1e-6  # both bands active at their edges
    # the lifted 80-sample version reproduces it on the true plant
    _, y = ms.simulate(ms.A_TRUE, ms.B_TRUE, ms.C_OUT, ref.x[:80], ref.x[80:])
    assert abs(y[40] - y40) < 1e-9 and abs(y[80] - y80) < 1e-9 and abs(ref.x[80:].sum() - ref.T) < 1e-12
    # direct check over ALL inputs on a fine grid (an exact LP per horizon): an upper bound on T* close to it
    T_grid = ms.fine_grid_min_duration(N=200)
    assert ref.T - 1e-6 <= T_grid <= ref.T * 1.002


def test_plant_interface():
    p = ms.MassSpringDamper()
    x = p.initial_state()
    assert np.all(x == 0) and p.state_names == ("p1", "v1", "p2", "v2") and p.input_names == ("u", "tau")
    assert np.allclose(p.saturate([50.0, -0.1]), [40.0, 0.0]) and np.allclose(p.saturate([-50.0, 2.0]), [-40.0, 1.0])
    assert p.duration([3.0, 0.02]) == 0.02
    x1, w = p.simulate(x, np.array([10.0, 0.05]), 0.0, None)
    Ad, G = ms.discretise(ms.A_TRUE, ms.B_TRUE, 0.05)
    assert np.allclose(x1, G * 10.0) and np.all(w == 0) and p.output(x1) == x1[2]


# ----------------------------------------------------------------------------------------------- the filter
# theta is 0 or not tiny: with theta_k below ~1e-12 J the margin gamma theta_k is lost in J's rounding (J <= J_k - g
# theta_k holds for J = J_k in floating point), a property of the arithmetic, not of the filter
thetas = st.one_of(st.just(0.0), st.floats(1e-6, 2.0))
pairs = st.tuples(thetas, st.floats(0.0, 2.0, allow_nan=False))


@settings(max_examples=200, deadline=None)
@given(st.lists(pairs, min_size=1, max_size=30), pairs, st.sampled_from([1e-4, 0.1, 0.3]))
def test_filter_accepted_points_are_not_dominated(seq, current, g):
    f = Filter(g)
    for th, J in seq:
        if f.acceptable(th, J, current=current):
            # an accepted point is not dominated (with the margins) by any entry nor by the current iterate
            for tk, jk in [*f.entries, current]:
                assert not (th > (1 - g) * tk and J > jk - g * tk)
                if tk > 0:
                    assert not (tk <= th and jk <= J)  # in particular, never plainly dominated
            # everything below-left of an accepted point is accepted as well
            assert f.acceptable(th * 0.5, J - 1.0, current=current)
        else:
            # a rejected point is margin-dominated by some entry or by the current iterate
            assert any(th > (1 - g) * tk and J > jk - g * tk for tk, jk in [*f.entries, current])
        f.add(th, J)
        # an entry with theta > 0 never accepts itself
        if th > 0:
            assert not f.acceptable(th, J)
    assert len(f) == len(seq)  # no pruning


def test_filter_small_cases():
    f = Filter(0.1)
    assert f.acceptable(5.0, 5.0)  # empty filter
    f.add(1.0, 1.0)
    assert f.acceptable(0.9, 10.0)  # theta <= 0.9 * 1
    assert not f.acceptable(0.95, 0.95)  # neither margin
    assert f.acceptable(5.0, 0.9)  # J <= 1 - 0.1 * 1
    assert not f.acceptable(0.95, 0.95, current=(0.5, 0.5)) and f.acceptable(0.4, 0.5, current=(0.5, 0.5))


# ----------------------------------------------------------------------------------------------- Algorithm 1
def test_config_and_dpp():
    cfg = SQPILCConfig()
    assert abs(cfg.delta_min - 5.0819) < 1e-3
    assert abs(cfg.compat_bound(cfg.delta_min) - 3.557) < 1e-3 and abs(cfg.compat_bound(6.0) - 3.563) < 1e-3
    assert SQPILCConfig.from_any({"tr_norm": "inf", "expand": "double"}).tr_norm == "inf"
    with pytest.raises(ValueError):
        SQPILCConfig(tr_norm="1")
    for norm in ("2", "inf"):
        alg = SQPFilterILC(ms.SampledModel(ms.A_MODEL, ms.B_MODEL, ms.C_OUT, 1 / 80), {"tr_norm": norm},
                           x_bar=ms.restoration_point())
        assert alg.prob_n.is_dpp() and alg.prob_t.is_dpp() and alg.prob_chi.is_dpp()


def _theta_true(x):
    _, y = ms.simulate(ms.A_TRUE, ms.B_TRUE, ms.C_OUT, x[:80], x[80:])
    return max(0.0, abs(y[40] - 1.0) - 0.2, abs(y[80]) - 0.2)


def test_closed_loop_controller_against_the_true_plant():
    """15 Algorithm-1 iterations through the Controller wrapper and the plant, the way the runner drives them."""
    plant = ms.MassSpringDamper()
    ctl = SQPILC(plant.model_matrices(), plant.restoration_point(), plant.initial_input(), {"debug": True})
    alg = ctl.alg
    trials = 0
    u_max_seen = 0.0
    iterate_x = [alg.iterate]
    while len(alg.history) < 16:
        more = True
        while more:
            x = plant.initial_state()
            ctl.reset(x, trials)
            xs, us = [x], []
            for k in range(80):
                dec = ctl.step(k, x)
                assert dec.info.solved and (k == 0 or dec.info.solve_ms == 0.0)
                x, _ = plant.simulate(x, dec.u, 0.0, None)
                xs.append(x)
                us.append(dec.u)
            us = np.array(us)
            u_max_seen = max(u_max_seen, np.max(np.abs(us[:, 0])))
            assert np.all(us[:, 1] >= 0) and np.all(us[:, 1] <= 1.0)
            more = ctl.end_iteration(IterationTrace(trials, np.array(xs), us, np.zeros(80)))
            trials += 1
        iterate_x.append(alg.iterate)
    H = alg.history
    assert [r["j"] for r in H] == list(range(16)) and H[0]["kind"] == "initial"
    assert all(r["kind"] in KINDS for r in H)
    assert ctl.iteration_info() == H[-1]
    assert u_max_seen <= 40.0 + 1e-9
    # theta and J bookkeeping: recomputed on the true plant for every iterate
    for r, x in zip(H, iterate_x):
        assert abs(r["theta"] - _theta_true(x)) < 1e-12
        assert abs(r["J"] - x[80:] @ x[80:]) < 1e-12 and abs(r["T"] - x[80:].sum()) < 1e-12
    # the duration falls from 1 s; the start is infeasible (theta = 0.8), so a restoration happens, never twice in a row
    assert H[0]["T"] == pytest.approx(1.0) and H[0]["theta"] == pytest.approx(0.8)
    kinds = [r["kind"] for r in H]
    assert "restoration" in kinds
    assert not any(a == b == "restoration" for a, b in zip(kinds, kinds[1:]))
    assert H[-1]["T"] < 0.6 and H[-1]["theta"] < 0.01
    assert trials == sum(r["experiments"] for r in H)
    # theory (Sec. 2.3.4): no feasible point in the filter; every iterate acceptable for the filter it starts with
    assert all(th > 0 for th, _ in alg.filter.entries)
    for r in H[1:]:
        f = Filter(alg.cfg.gamma_theta)
        for th, J in alg.filter.entries[:r["filter_size"]]:
            f.add(th, J)
        if r["kind"] in ("accepted", "restoration"):
            assert f.acceptable(r["theta"], r["J"])
    assert not alg.flags


def test_state_machine_linf_short():
    plant = ms.MassSpringDamper()
    alg = SQPFilterILC(plant.model_matrices(), {"tr_norm": "inf", "debug": True}, plant.initial_input(),
                       plant.restoration_point())
    with pytest.raises(ValueError):
        alg.observe(np.zeros(160), np.zeros(80))  # not the pending trial
    while len(alg.history) < 6:
        x = alg.next_trial()
        _, y = ms.simulate(ms.A_TRUE, ms.B_TRUE, ms.C_OUT, x[:80], x[80:])
        alg.observe(x, y[1:])
    assert alg.history[-1]["T"] < 1.0 and not alg.flags
