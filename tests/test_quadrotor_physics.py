"""Physics of the 12-state Crazyflie model and its controller models (thesis secs. 2.9-2.10, 3.2-3.5)."""

import math

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from rlc_cli.plants import quadrotor as qd
from rlc_cli.plants.quadrotor import (
    NOISE_BOUNDS,
    CrazyflieParams,
    DecoupledInnerLoop,
    direct_model,
    direct_theta,
    fd_jacobians,
    hover_jacobians,
    hover_state,
    measure,
    pose,
    rhs,
    rotation_matrix,
    rotor_positions,
    simulate_decoupled,
    simulate_hold,
    trim_thrusts,
)

P = CrazyflieParams()
TS = 0.1


def _rk4_reference(x, f, h, eps=None, m=None, a_ext=None):
    """One RK4 step written on the public (numpy) rhs: an independent check of the fast scalar integrator."""
    k1 = rhs(x, f, eps, m, a_ext, P)
    k2 = rhs(x + h / 2 * k1, f, eps, m, a_ext, P)
    k3 = rhs(x + h / 2 * k2, f, eps, m, a_ext, P)
    k4 = rhs(x + h * k3, f, eps, m, a_ext, P)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


# ------------------------------------------------------------------------------------------------ parameters
def test_parameters_and_mixer_geometry():
    assert P.m == pytest.approx(0.032) and P.g == 9.81 and P.f_max == 0.1597
    assert P.l == pytest.approx(0.046 / math.sqrt(2)) and P.l == pytest.approx(0.0325, abs=1e-4)
    M = P.mixer
    assert np.array_equal(np.sign(M), [[-1, -1, 1, 1], [-1, 1, 1, -1], [-1, 1, -1, 1]])
    # roll/pitch rows are r_i x (0, 0, 1) for the rotor positions M1 front-right .. M4 front-left (x fwd, y left)
    r = P.rotor_body_positions
    assert np.allclose(np.cross(r, [0.0, 0.0, 1.0]).T[:2], M[:2])
    assert np.allclose(np.abs(M[2]), P.kappa)
    assert np.allclose(np.linalg.norm(r, axis=1), P.L)
    assert np.allclose(M @ np.ones(4), 0.0)  # equal thrusts: no torque


def test_rotation_and_euler_rate_matrices():
    rng = np.random.default_rng(0)
    for _ in range(5):
        eta = rng.uniform(-1.0, 1.0, 3)
        R = rotation_matrix(eta)
        assert np.allclose(R, Rotation.from_euler("ZYX", eta[::-1]).as_matrix())
        # T(eta) maps body rates to Euler rates: check R_dot = R [omega]_x by finite differences
        w = rng.normal(size=3)
        h = 1e-6
        eta_dot = qd.euler_rate_matrix(eta) @ w
        Rd = (rotation_matrix(eta + h * eta_dot) - rotation_matrix(eta - h * eta_dot)) / (2 * h)
        wx = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        assert np.allclose(Rd, R @ wx, atol=1e-7)


# ------------------------------------------------------------------------------------------------ nonlinear model
def test_hover_is_equilibrium():
    x0 = hover_state((0.3, -0.1, 1.0), yaw=0.4)
    f = trim_thrusts(P)
    assert np.allclose(f, P.m * P.g / 4)
    x1, fa = simulate_hold(x0, f, 1.0, P, h=1e-3)
    assert np.abs(x1 - x0).max() < 1e-9
    assert np.allclose(fa, f)


def test_fast_integrator_matches_reference_rhs():
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.normal(size=12) * 0.3
        f = rng.uniform(0.0, P.f_max, 4)
        eps = rng.uniform(0.6, 1.0, 4)
        a = rng.normal(size=3)
        m = rng.uniform(0.027, 0.037)
        x1, _ = simulate_hold(x, f, 1e-3, P, m, eps, a, h=1e-3)
        assert np.allclose(x1, _rk4_reference(x, f, 1e-3, eps, m, a), rtol=0, atol=1e-12)


def test_linearisation_matches_finite_differences():
    for m in (P.m, 0.027, 0.037):
        x0 = hover_state((0.2, 0.1, 0.8))
        f0 = trim_thrusts(P, m)
        Ac, Bc = hover_jacobians(P, m)
        Af, Bf = fd_jacobians(x0, f0, P, m)
        assert np.abs(Ac - Af).max() < 1e-5
        assert np.abs(Bc - Bf).max() < 1e-5
        assert Ac[qd.IVX, qd.ITH] == P.g and Ac[qd.IVY, qd.IPHI] == -P.g
    # with rotor efficiencies, at the matching trim (every rotor delivers m g / 4)
    eps = np.array([1.0, 0.7, 0.9, 1.0])
    Ac, Bc = hover_jacobians(P, P.m, eps)
    Af, Bf = fd_jacobians(hover_state(), trim_thrusts(P, P.m, eps), P, P.m, eps)
    assert np.abs(Ac - Af).max() < 1e-5 and np.abs(Bc - Bf).max() < 1e-5


def test_tilt_signs():
    x = hover_state()
    f = trim_thrusts(P)
    x[qd.ITH] = 0.1  # positive pitch accelerates +x
    assert rhs(x, f, p=P)[qd.IVX] > 0
    x[qd.ITH] = 0.0
    x[qd.IPHI] = 0.1  # positive roll (left side up) accelerates -y
    assert rhs(x, f, p=P)[qd.IVY] < 0


def test_pure_roll_torque():
    tau_x = 1e-4
    # rotor thrusts with M f = (tau_x, 0, 0) and total thrust m g
    A = np.vstack([np.ones(4), P.mixer])
    f = np.linalg.solve(A, [P.m * P.g, tau_x, 0.0, 0.0])
    assert np.allclose(P.mixer @ f, [tau_x, 0, 0]) and f.sum() == pytest.approx(P.m * P.g)
    # mixer signs: the left rotors (M3, M4, roll row +) push harder than the right ones (M1, M2)
    assert f[2] > f[0] and f[3] > f[1] and f[2] == pytest.approx(f[3]) and f[0] == pytest.approx(f[1])
    x0 = hover_state((0, 0, 1))
    xd = rhs(x0, f, p=P)
    assert xd[qd.IP] == pytest.approx(tau_x / P.J[0]) and xd[qd.IP] > 0
    assert abs(xd[qd.IQ]) < 1e-12 and abs(xd[qd.IR]) < 1e-12
    x1, _ = simulate_hold(x0, f, 0.05, P)
    assert x1[qd.IP] > 0 and x1[qd.IPHI] > 0  # right-hand rule about x forward: the left side goes up
    assert abs(x1[qd.IQ]) < 1e-9 and abs(x1[qd.ITH]) < 1e-9 and abs(x1[qd.IPSI]) < 1e-9
    assert x1[qd.IVY] < 0  # and the tilted thrust pushes towards -y (right)


def test_efficiency_and_external_acceleration():
    x = hover_state((0, 0, 1))
    f = np.full(4, 0.07)
    xd = rhs(x, f, 0.7, P.m, None, P)
    assert xd[qd.IVZ] == pytest.approx(0.7 * 4 * 0.07 / P.m - P.g, abs=1e-12)
    eps = np.array([1.0, 0.7, 1.0, 1.0])
    xd = rhs(x, f, eps, P.m, None, P)
    assert xd[qd.IVZ] == pytest.approx(3.7 * 0.07 / P.m - P.g, abs=1e-12)
    assert np.allclose(xd[9:12], P.mixer @ (eps * f) / P.J_diag)  # weak M2: torque imbalance
    rng = np.random.default_rng(2)
    for _ in range(3):
        x = rng.normal(size=12) * 0.3
        a = rng.normal(size=3)
        d = rhs(x, f, eps, P.m, a, P) - rhs(x, f, eps, P.m, None, P)
        expected = np.zeros(12)
        expected[3:6] = a
        assert np.array_equal(d == 0, expected == 0) and np.allclose(d, expected, rtol=0, atol=1e-14)


def test_saturation_and_motor_lag():
    x0 = hover_state((0, 0, 1))
    f_cmd = np.array([0.2, -0.1, 0.05, 0.1])
    _, fa = simulate_hold(x0, f_cmd, 0.01, P)
    assert np.allclose(fa, [P.f_max, 0.0, 0.05, 0.1])
    f0 = trim_thrusts(P)
    tau = 0.03
    _, fa = simulate_hold(x0, f_cmd, 0.1, P, motor_tau=tau, f_state=f0)
    f_sat = np.clip(f_cmd, 0, P.f_max)
    assert np.allclose(fa, f_sat + (f0 - f_sat) * math.exp(-0.1 / tau), rtol=0, atol=1e-9)
    # at hover the lagged model stays an equilibrium
    x1, fa = simulate_hold(x0, f0, 0.5, P, motor_tau=tau)
    assert np.abs(x1 - x0).max() < 1e-9 and np.allclose(fa, f0)


# ------------------------------------------------------------------------------------------------ direct models
CASES = {
    "mass": dict(m=0.032),
    "wind": dict(m=0.032, a_ext=(0.3, -0.2, 0.0)),
    "rotor_failure": dict(m=0.032, eps=(1.0, 0.7, 1.0, 1.0), rotor=2),
    "power_loss": dict(m=0.032, eps=0.7),
}


def _build(kind):
    c = CASES[kind]
    mod = direct_model(P, kind, TS, rotor=c.get("rotor"), m_known=c["m"] if kind == "rotor_failure" else None)
    th = direct_theta(kind, c["m"], c.get("eps"), c.get("a_ext"), c.get("rotor"))
    return c, mod, th


@pytest.mark.parametrize("kind", list(CASES))
def test_direct_model_matches_expm_of_linearisation(kind):
    c, mod, th = _build(kind)
    assert mod.n == 12 and mod.m == 4 and mod.p == len(th) == len(mod.param_names)
    assert mod.state_names[6:9] == ("roll", "pitch", "yaw") and mod.input_names == ("f1", "f2", "f3", "f4")
    assert np.all(mod.A == 0) and mod.dt == TS
    eps, a = c.get("eps"), c.get("a_ext")
    # the truth linearised (finite differences) about its trim point, with absolute thrusts and the affine term
    x0 = hover_state((0.1, -0.2, 0.8))
    f0 = trim_thrusts(P, c["m"], eps)
    Af, Bf = fd_jacobians(x0, f0, P, c["m"], eps, a)
    ef = rhs(x0, f0, eps, c["m"], a, P) - Af @ x0 - Bf @ f0
    Maug = np.zeros((17, 17))
    Maug[:12, :12], Maug[:12, 12:16], Maug[:12, 16] = Af, Bf, ef
    Phi = expm(Maug * TS)
    assert np.abs(mod.A_of(th) - Phi[:12, :12]).max() < 1e-6
    assert np.abs(mod.B_of(th) - Phi[:12, 12:16]).max() < 1e-6
    assert np.abs(mod.E_of(th) - Phi[:12, 16]).max() < 1e-6
    # gravity is the known affine term E0 (ZOH of -g e_vz), not a state
    assert mod.E0[qd.IVZ] == pytest.approx(-P.g * TS) and mod.E0[qd.IZ] == pytest.approx(-P.g * TS ** 2 / 2)


@pytest.mark.parametrize("kind", list(CASES))
def test_direct_model_one_step_prediction(kind):
    """One MPC period from near hover (|angles| <= 0.02 rad, |rates|, |v| <= 0.05, thrust trim +- 2e-4 N): the
    linear model predicts the nonlinear RK4 truth to 1e-3 in every component (observed <= 3e-4; the error is the
    second-order terms, e.g. -g (phi^2 + theta^2)/2 in vz_dot and the yaw-tilt coupling in vx_dot, vy_dot)."""
    c, mod, th = _build(kind)
    rng = np.random.default_rng(3)
    f0 = trim_thrusts(P, c["m"], c.get("eps"))
    for _ in range(4):
        x = hover_state((0.1, -0.2, 0.8))
        x[3:6] = rng.uniform(-0.05, 0.05, 3)
        x[6:9] = rng.uniform(-0.02, 0.02, 3)
        x[9:12] = rng.uniform(-0.05, 0.05, 3)
        f = f0 + rng.uniform(-2e-4, 2e-4, 4)
        x_true, _ = simulate_hold(x, f, TS, P, c["m"], c.get("eps"), c.get("a_ext"))
        err = np.abs(x_true - mod.step(x, f, th)).max()
        assert err < 1e-3
        assert err < 0.05 * np.abs(x_true - x).max()


def test_direct_model_structure():
    m = direct_model(P, "mass")
    assert m.param_names == ("inv_mass",)
    assert np.allclose(m.B[0][qd.IVZ], TS) and np.allclose(m.B0[qd.IVZ], 0)
    rf = direct_model(P, "rotor_failure", rotor=2)
    assert rf.param_names == ("eps_2",) and rf.meta["m_known"] == P.m
    assert np.all(rf.B0[:, 1] == 0) and np.all(rf.B[0][:, [0, 2, 3]] == 0)  # 1-based rotor 2 = column 1
    assert np.allclose(rf.B_of([1.0]), direct_model(P, "mass").B_of([1 / P.m]))
    pl = direct_model(P, "power_loss")
    assert pl.param_names == ("eps_over_mass", "eps") and np.all(pl.B0 == 0)
    assert np.allclose(pl.B_of([1 / P.m, 1.0]), m.B_of([1 / P.m]))
    w = direct_model(P, "wind")
    assert w.param_names == ("inv_mass", "wind_ax", "wind_ay")
    assert np.allclose(w.E[1][qd.IVX], TS) and np.allclose(w.E[2][qd.IVY], TS) and np.all(w.E[0] == 0)
    eu = direct_model(P, "mass", discretization="euler")
    Ac, _ = hover_jacobians(P)
    assert np.allclose(eu.A0, np.eye(12) + TS * Ac) and eu.E0[qd.IZ] == 0
    for bad in (0, 5, None):
        with pytest.raises(ValueError):
            direct_model(P, "rotor_failure", rotor=bad)
    with pytest.raises(ValueError):
        direct_model(P, "gust")


# ------------------------------------------------------------------------------------------------ decoupled
def _fly_decoupled(x, T, eps=None, seconds=5.0):
    xs = [x]
    for _ in range(int(round(seconds / 0.05))):
        x = simulate_decoupled(x, T, 0.05, P, P.m, eps)
        xs.append(x)
    return np.array(xs)


def test_decoupled_gain_signs():
    loop = DecoupledInnerLoop()
    x = hover_state((0.1, 0, 1))
    assert loop.rate_command(x)[1] < 0  # ahead in x: pitch down (negative pitch accelerates -x)
    x = hover_state((0, 0.1, 1))
    assert loop.rate_command(x)[0] > 0  # left of the reference: positive roll accelerates -y
    x = hover_state((0, 0, 1), yaw=0.2)
    assert loop.rate_command(x)[2] < 0
    # yaw frame: at yaw = pi/2 an x error is a body -y error
    x = hover_state((0.1, 0, 1), yaw=math.pi / 2)
    c = loop.rate_command(x, ref=(0.0, 0.0, math.pi / 2))
    assert c[0] < 0 and abs(c[1]) < 1e-12


def test_decoupled_offsets_decay():
    x0 = hover_state((0.2, -0.2, 1.0), yaw=0.3)
    xs = _fly_decoupled(x0, P.m * P.g)
    xe = xs[-1]
    assert abs(xe[qd.IX]) < 0.2 * 0.2 and abs(xe[qd.IY]) < 0.2 * 0.2 and abs(xe[qd.IPSI]) < 0.2 * 0.3
    assert np.abs(xs[:, [qd.IPHI, qd.ITH]]).max() < 0.5


def test_decoupled_rotor_failure_keeps_xy():
    eps = np.array([1.0, 0.7, 1.0, 1.0])
    x0 = hover_state((0.2, -0.2, 1.0), yaw=0.3)
    T = P.m * P.g * 4 / 3.7  # compensated: the collective thrust (3 + 0.7)/4 T is the hover thrust
    xs = _fly_decoupled(x0, T, eps)
    xe = xs[-1]
    assert abs(xe[qd.IX]) < 0.04 and abs(xe[qd.IY]) < 0.04 and abs(xe[qd.IPSI]) < 0.06
    assert np.abs(xs[:, [qd.IPHI, qd.ITH]]).max() < 0.5
    assert np.abs(xs[:, qd.IVZ]).max() < 0.05  # altitude barely moves (only the transient tilt costs lift)
    # uncompensated, the collective thrust is 3.7/4 of hover: z_ddot = -g 0.3/4 at hover attitude
    x1 = simulate_decoupled(hover_state((0, 0, 1)), P.m * P.g, 0.1, P, P.m, eps)
    assert x1[qd.IVZ] == pytest.approx(-P.g * 0.3 / 4 * 0.1, rel=1e-9)


# ------------------------------------------------------------------------------------------------ helpers
def test_measure_bounds():
    rng = np.random.default_rng(4)
    x = rng.normal(size=12)
    ys = np.array([measure(x, rng) for _ in range(500)])
    assert np.all(np.abs(ys - x) <= NOISE_BOUNDS) and np.all(np.abs(ys - x).max(axis=0) > 0.9 * NOISE_BOUNDS)
    y = measure(x, rng, bounds=(0.0, 0.0, 0.0, 1e-3))
    assert np.array_equal(y[:9], x[:9]) and np.all(np.abs(y[9:] - x[9:]) <= 1e-3)


def test_pose_and_rotors():
    rng = np.random.default_rng(5)
    for _ in range(5):
        x = rng.normal(size=12) * 0.5
        t, q = pose(x)
        assert np.allclose(t, x[:3])
        qs = Rotation.from_euler("ZYX", x[8:5:-1]).as_quat()  # scipy: (x, y, z, w)
        assert np.allclose(q, qs) or np.allclose(q, -qs)
        assert np.allclose(Rotation.from_quat(q).as_matrix(), rotation_matrix(x[6:9]))
        pos, d = rotor_positions(x, P)
        assert np.allclose(np.linalg.norm(pos - x[:3], axis=1), P.L)
        assert np.allclose(d, rotation_matrix(x[6:9])[:, 2])
    pos, d = rotor_positions(hover_state((0, 0, 1)), P)
    l = P.l
    assert np.allclose(pos, [[l, -l, 1], [-l, -l, 1], [-l, l, 1], [l, l, 1]]) and np.allclose(d, [0, 0, 1])
    x = hover_state()
    x[qd.ITH] = 0.2
    assert rotor_positions(x, P)[1][0] > 0  # positive pitch tilts the thrust forward
