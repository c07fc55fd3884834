"""Spec H, items 1-5 and 7: the thesis author's flight-code constants reproduce with our design functions."""
import numpy as np
import pytest

from rlc_cli.core import design as D
from rlc_cli.core.models import AffineModel, Constraints, euler_affine
from rlc_cli.core.polytope import Polytope

G_ACC, M0 = 9.81, 0.037
THETA_VERTS = [1 / 0.037, 1 / 0.027]
W_CODE = Polytope.box([-1.920e-3, -3.840e-2], [1.920e-3, 3.840e-2])


def altitude_euler():
    A0, B0, B, E0, E = euler_affine(np.array([[0, 1.0], [0, 0]]), np.zeros((2, 1)), np.array([[[0.0], [1.0]]]),
                                    np.zeros(2), np.zeros((1, 2)), 0.1)
    return AffineModel(A0, B0, E0, np.zeros((1, 2, 2)), B, E)


def normalised_constraints():
    """Code coordinates: x = (z - 0.8, z_dot), u = thrust deviation from m0 g (m0 = 37 g)."""
    ud = M0 * G_ACC
    F = np.array([[1 / 0.7, 0], [-1 / 0.7, 0], [0, 0.1], [0, -0.1], [0, 0], [0, 0]])
    G = np.array([[0], [0], [0], [0], [1 / (0.6388 - ud)], [-1 / ud]])
    return F, G


@pytest.mark.parametrize("which,c_expect,lam_expect,wbar_expect", [
    ("decoupled_mass", [0.4404, 0.3322, 0.1337, 0.1772, 1.3203, 0.7568], 0.6000, 0.0740),
    ("decoupled_all_rotors", [0.4438, 0.3348, 0.1041, 0.1380, None, None], 0.7000, 0.0762),
])
def test_tightening_contraction_wbar(constants, which, c_expect, lam_expect, wbar_expect):
    d = constants[which]
    K, H = np.array(d["K"]), np.array(d["H_x"])
    mod = altitude_euler()
    F, G = normalised_constraints()
    c = D.tightening(H, F + G @ K)
    for got, want in zip(c, c_expect):
        if want is not None:
            assert got == pytest.approx(want, abs=5e-5)
    # the state rows match the code's stored c exactly (to its 4 digits)
    np.testing.assert_allclose(c[:4], d["c_code"][:4], atol=5e-5)
    verts = THETA_VERTS if which == "decoupled_mass" else [16.22, 1 / 0.027]
    Acl = [mod.A_of([t]) + mod.B_of([t]) @ K for t in verts]
    assert D.contraction(H, Acl) == pytest.approx(lam_expect, abs=5e-5)
    # w_bar: the design's own (design_tube with the code's K, P, X0), against the code's constant and against the
    # definition max_i max_{w in W} [H_x]_i w in closed form for the centred box W (sum_j |H_ij| r_j), not against
    # `w_tilde` (which the design calls): a w_bar scaled in design_tube fails here
    r = np.array([1.920e-3, 3.840e-2])
    assert float(np.max(np.abs(H) @ r)) == pytest.approx(wbar_expect, abs=5e-5)
    cons = Constraints(F, G, np.ones(F.shape[0]))
    des = D.design_tube(mod, cons, np.array(verts)[:, None], W_CODE, np.diag(d["Q_diag"]), np.array(d["R"]),
                        np.zeros(2), [d["theta_bar0"]], lam_expect, float(d["eta0"]), K=K, P=np.array(d["P"]),
                        H_x=H)
    assert des.w_bar == pytest.approx(float(np.max(np.abs(H) @ r)), rel=1e-9)
    assert des.w_bar == pytest.approx(wbar_expect, abs=5e-5)
    assert des.w_bar == pytest.approx(d["w_bar"], abs=5e-5)


@pytest.mark.parametrize("which", ["decoupled_mass", "decoupled_all_rotors"])
def test_lyapunov_altitude(constants, which):
    d = constants[which]
    K, P = np.array(d["K"]), np.array(d["P"])
    Q, R = np.diag(d["Q_diag"]), np.array(d["R"])
    mod = altitude_euler()
    verts = THETA_VERTS if which == "decoupled_mass" else [16.22, 1 / 0.027]
    for t in verts:
        Acl = mod.A_of([t]) + mod.B_of([t]) @ K
        eig = np.linalg.eigvalsh(D.lyapunov_residual(Acl, P, Q, K, R))
        assert eig.max() < -0.1, (t, eig)


def test_lyapunov_full_state(constants):
    d = constants["full_state"]
    Ac, B0c, B1c = (np.array(d[k]) for k in ("A_c", "B0_c", "B1_c"))
    K, P = np.array(d["K"]), np.array(d["P"])
    Q, R = np.diag(d["Q_diag"]), np.diag(d["R_diag"])
    A0, B0, B, _, _ = euler_affine(Ac, B0c, B1c[None], np.zeros(12), np.zeros((1, 12)), d["Ts"])
    worst = -np.inf
    for t in THETA_VERTS:
        Acl = A0 + (B0 + t * B[0]) @ K
        worst = max(worst, np.linalg.eigvalsh(D.lyapunov_residual(Acl, P, Q, K, R)).max())
    assert worst < 0  # max eigenvalue about -0.31
    assert worst == pytest.approx(-0.31, abs=0.02)


def test_closed_loop_eigenvalues(constants):
    K = np.array(constants["decoupled_mass"]["K"])
    mod = altitude_euler()
    e27 = np.linalg.eigvals(mod.A_of([THETA_VERTS[1]]) + mod.B_of([THETA_VERTS[1]]) @ K)
    e37 = np.linalg.eigvals(mod.A_of([THETA_VERTS[0]]) + mod.B_of([THETA_VERTS[0]]) @ K)
    # m = 27 g (theta = 37.04): 0.437 and -0.091; m = 37 g (theta = 27.03): 0.397 +- 0.290i
    np.testing.assert_allclose(sorted(e27.real), [-0.091, 0.437], atol=5e-4)
    assert np.allclose(e27.imag, 0)
    np.testing.assert_allclose(e37.real, [0.397, 0.397], atol=5e-4)
    np.testing.assert_allclose(sorted(np.abs(e37.imag)), [0.290, 0.290], atol=5e-4)


def test_kohler_constants(constants):
    d = constants["decoupled_mass"]
    K, H = np.array(d["K"]), np.array(d["H_x"])
    mod = altitude_euler()
    X0 = Polytope(H, np.ones(H.shape[0]))
    tb = d["theta_bar0"]
    rho = X0.support_rows(H @ (mod.A_of([tb]) + mod.B_of([tb]) @ K)).max()
    assert rho == pytest.approx(0.600, abs=5e-4)
    assert D.parametric_lipschitz(H, mod, K) == pytest.approx(0.0296, abs=5e-5)
    assert X0.vertices().shape[0] == 10  # the code's X0: 10 facets, 10 vertices


def test_qp_size_matches_flight_code_layout(constants):
    """With the code's X0 (10 facets) and one tube row per facet and vertex, our LC QP has the flight code's
    125 x 615 layout; the default merges parallel tube rows (exact) to 125 x 255."""

    from rlc_cli.core.contracts import ControlProblem
    from rlc_cli.controllers.lambda_tube import LambdaTube
    d = constants["decoupled_mass"]
    mod = altitude_euler()
    F, G = normalised_constraints()
    cons = Constraints(F, G, np.ones(6))
    K, P, H = np.array(d["K"]), np.array(d["P"]), np.array(d["H_x"])
    pr = ControlProblem(model=mod, constraints=cons, theta_lo=np.array([THETA_VERTS[0]]),
                        theta_hi=np.array([THETA_VERTS[1]]), W=W_CODE, x_ref=np.zeros(2),
                        x_bounds=(np.array([-0.7, -10]), np.array([0.7, 10])),
                        u_bounds=(np.array([-M0 * G_ACC]), np.array([0.6388 - M0 * G_ACC])))
    des = D.design_tube(mod, cons, pr.theta_vertices, W_CODE, np.diag(d["Q_diag"]), np.array(d["R"]),
                        np.zeros(2), [d["theta_bar0"]], 0.6, 10.01, K=K, P=P, H_x=H)
    from rlc_cli.controllers.lambda_tube import LambdaTubeCfg
    from rlc_cli.core.contracts import BuildContext
    from rlc_cli.uncertainty.set_membership import LMSCfg, SetMembershipCfg
    unc = SetMembershipCfg(name="set_membership", shape="hypercube", lms=LMSCfg(policy="warn"))
    ctx = BuildContext(uncertainty=unc, steps=150, Q=np.diag(d["Q_diag"]), R=np.array(d["R"]), design=des)
    for rowwise, size in ((True, (125, 615)), (False, (125, 255))):
        cfg = LambdaTubeCfg(horizon=20, rowwise=rowwise, rho_mode="lambda")
        ctl = LambdaTube(pr, cfg, des, ctx)
        assert ctl.qp.size == size
