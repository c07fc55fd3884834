"""core/models.py against its docstrings (thesis eqs. 2.1-2.7 with the affine term): A(th), B(th), E(th), the step,
the regressor D and offset d with w = -(d + D th), the steady input, the zero-order hold (Ad = e^{Ac dt}, Gamma =
int_0^dt e^{Ac s} ds, computed here by quadrature), forward Euler, the control-affine model, constraint margins
and units (the mutants the rest of the suite let live: docs/mutation.md)."""

import numpy as np
import pytest
from rlc_cli.core import models as md
from rlc_cli.core.models import AffineModel, Constraints, ControlAffineModel

RNG = np.random.default_rng(0)
N, M, P = 3, 2, 2
MOD = AffineModel(A0=RNG.standard_normal((N, N)), B0=RNG.standard_normal((N, M)), E0=RNG.standard_normal(N),
                  A=RNG.standard_normal((P, N, N)), B=RNG.standard_normal((P, N, M)), E=RNG.standard_normal((P, N)),
                  state_names=("x", "v", "z"), input_names=("f", "g"), param_names=("a", "b"),
                  units={"x": "m", "v": "m/s", "a": "1/kg"})


def test_parameter_dependent_matrices_and_step():
    th = np.array([0.7, -1.3])
    A = MOD.A0 + th[0] * MOD.A[0] + th[1] * MOD.A[1]
    B = MOD.B0 + th[0] * MOD.B[0] + th[1] * MOD.B[1]
    E = MOD.E0 + th[0] * MOD.E[0] + th[1] * MOD.E[1]
    np.testing.assert_allclose(MOD.A_of(th), A, atol=1e-14)
    np.testing.assert_allclose(MOD.B_of(th), B, atol=1e-14)
    np.testing.assert_allclose(MOD.E_of(th), E, atol=1e-14)
    np.testing.assert_allclose(MOD.A_of([1, 0]), MOD.A0 + MOD.A[0], atol=1e-14)  # an integer theta
    x, u = np.array([0.3, -0.2, 1.1]), np.array([0.5, -0.4])
    np.testing.assert_allclose(MOD.step(x, u, th), A @ x + B @ u + E, atol=1e-13)
    assert (MOD.n, MOD.m, MOD.p) == (3, 2, 2)


def test_regressor_and_offset_recover_the_disturbance():
    th = np.array([0.7, -1.3])
    x, u = np.array([0.3, -0.2, 1.1]), np.array([0.5, -0.4])
    w = np.array([0.01, -0.02, 0.03])
    x_next = MOD.step(x, u, th) + w
    D = MOD.regressor(x, u)
    want = np.stack([MOD.A[k] @ x + MOD.B[k] @ u + MOD.E[k] for k in range(P)], axis=1)
    np.testing.assert_allclose(D, want, atol=1e-14)
    d = MOD.offset(x_next, x, u)
    np.testing.assert_allclose(d, MOD.A0 @ x + MOD.B0 @ u + MOD.E0 - x_next, atol=1e-14)
    np.testing.assert_allclose(-(d + D @ th), w, atol=1e-13)
    np.testing.assert_allclose(MOD.regressor([0, 0, 1], [1, 0]), want_at(np.array([0, 0, 1.0]), np.array([1.0, 0])))


def want_at(x, u):
    return np.stack([MOD.A[k] @ x + MOD.B[k] @ u + MOD.E[k] for k in range(P)], axis=1)


def test_steady_input_one_and_two_inputs():
    th = np.array([0.2, 0.1])
    x_ref = np.array([1.0, 0.0, -0.5])
    rhs = x_ref - MOD.A_of(th) @ x_ref - MOD.E_of(th)
    u2 = MOD.steady_input(th, x_ref)  # least squares over two inputs
    np.testing.assert_allclose(u2, np.linalg.pinv(MOD.B_of(th)) @ rhs, atol=1e-12)
    one = AffineModel(MOD.A0, MOD.B0[:, :1], MOD.E0, MOD.A, MOD.B[:, :, :1], MOD.E)
    b = one.B_of(th)[:, 0]
    u1 = one.steady_input(th, x_ref)
    assert u1.shape == (1,) and u1[0] == pytest.approx(b @ rhs / (b @ b), rel=1e-12)
    zero = AffineModel(MOD.A0, np.zeros((N, 1)), MOD.E0, MOD.A, np.zeros((P, N, 1)), MOD.E)
    np.testing.assert_array_equal(zero.steady_input(th, x_ref), [0.0])  # no input authority: lstsq's 0


def test_zero_order_hold_is_the_integral():
    Ac = np.array([[0.0, 1.0], [-2.0, -0.3]])
    Bc0, Bc = np.array([[0.0], [1.0]]), np.array([[[0.0], [0.5]], [[0.2], [0.0]]])
    ec0, ec = np.array([0.0, -9.81]), np.array([[0.1, 0.0], [0.0, 0.3]])
    dt = 0.1
    from scipy.linalg import expm
    s = np.linspace(0.0, dt, 2001)
    vals = np.array([expm(Ac * t) for t in s])
    Gamma = np.sum((vals[1:] + vals[:-1]) / 2 * np.diff(s)[:, None, None], axis=0)  # the trapezoid rule
    Ad, Bd0, Bd, ed0, ed = md.zoh_affine(Ac, Bc0, Bc, ec0, ec, dt)
    np.testing.assert_allclose(Ad, expm(Ac * dt), atol=1e-12)
    np.testing.assert_allclose(Bd0, Gamma @ Bc0, atol=1e-9)
    np.testing.assert_allclose(Bd, np.stack([Gamma @ Bc[k] for k in range(2)]), atol=1e-9)
    np.testing.assert_allclose(ed0, Gamma @ ec0, atol=1e-9)
    np.testing.assert_allclose(ed, np.stack([Gamma @ ec[k] for k in range(2)]), atol=1e-9)


def test_forward_euler():
    Ac = [[0, 1], [-2, -0.3]]
    Ad, Bd0, Bd, ed0, ed = md.euler_affine(Ac, [[0], [1]], [[[0], [2]]], [0, -9.81], [[1, 0]], 0.1)
    np.testing.assert_allclose(Ad, [[1.0, 0.1], [-0.2, 0.97]], atol=1e-15)
    np.testing.assert_allclose(Bd0, [[0.0], [0.1]], atol=1e-15)
    np.testing.assert_allclose(Bd, [[[0.0], [0.2]]], atol=1e-15)
    np.testing.assert_allclose(ed0, [0.0, -0.981], atol=1e-15)
    np.testing.assert_allclose(ed, [[0.1, 0.0]], atol=1e-15)
    assert all(a.dtype == np.float64 for a in (Ad, Bd0, Bd, ed0, ed))


def test_control_affine_model():
    def F(x, u):
        return [0.1 * x[1], -0.2 * x[0] + u[0]]

    def G(x, u):
        return [[x[0], 0.0], [0.0, u[0] ** 2]]
    mod = ControlAffineModel(F, G, n=2, m=1, p=2)
    x, u, th = np.array([1.5, -0.5]), np.array([2.0]), np.array([0.3, -0.1])
    Dx = np.array([[1.5, 0.0], [0.0, 4.0]])
    np.testing.assert_allclose(mod.regressor(x, u), Dx)
    step = x + np.array([-0.05, -0.3 + 2.0]) + Dx @ th
    np.testing.assert_allclose(mod.step([1.5, -0.5], [2], th), step, atol=1e-15)
    x_next = step + np.array([0.01, 0.02])
    d = mod.offset(x_next, [1.5, -0.5], [2])
    np.testing.assert_allclose(d, x + np.array([-0.05, 1.7]) - x_next, atol=1e-15)
    np.testing.assert_allclose(-(d + Dx @ th), [0.01, 0.02], atol=1e-14)


def test_constraint_margins():
    c = Constraints(F=np.array([[1.0, 0.0], [0.0, -1.0], [1.0, 1.0]]), G=np.array([[0.0], [1.0], [0.0]]),
                    f=np.array([2.0, 0.0, -4.0]))
    x, u = np.array([1.0, 3.0]), np.array([0.5])
    # f - F x - G u = (1, 2.5, -8); scale |f| or 1 where f = 0
    np.testing.assert_allclose(c.margins(x, u), [0.5, 2.5, -2.0], atol=1e-15)
    s = Constraints(c.F, c.G, c.f, scale=np.array([4.0, 5.0, 2.0]))
    np.testing.assert_allclose(s.margins([1, 3], [0.5]), [0.25, 0.5, -4.0], atol=1e-15)


def test_units():
    assert md.unit(MOD, "x") == "m" and md.unit(MOD, "a") == "1/kg" and md.unit(MOD, "f") == "-"
    assert md.DIMENSIONLESS == "-"
    assert md.units_of(MOD) == {"x": "m", "v": "m/s", "z": "-", "f": "-", "g": "-", "a": "1/kg", "b": "-"}
    assert list(md.units_of(MOD)) == ["x", "v", "z", "f", "g", "a", "b"]


def test_control_affine_callables_get_float_arrays_and_any_shape():
    """F and G are handed float arrays (an integer state in, a callable that fills arrays like x out: nothing is
    truncated), and their results are read as R^n and R^{n x p} whatever their shape (a column, a flat list)."""
    def F(x, u):
        out, half_u = np.zeros_like(x), np.zeros_like(u)
        half_u[0] = 0.5 * u[0]
        out[0] = 0.1 * x[1]
        out[1] = half_u[0]
        return out.reshape(-1, 1)  # a column

    def G(x, u):
        gx, gu = np.zeros_like(x), np.zeros_like(u)
        gx[0], gu[0] = 0.5 * x[0], 0.25 * u[0]
        return [gx[0], 0.0, 0.0, gu[0]]  # flat
    mod = ControlAffineModel(F, G, n=2, m=1, p=2)
    x, u, th = [1, -1], [1], np.array([2.0, 4.0])
    Dx = np.array([[0.5, 0.0], [0.0, 0.25]])
    np.testing.assert_allclose(mod.regressor(x, u), Dx, atol=1e-15)
    fx = np.array([-0.1, 0.5])
    np.testing.assert_allclose(mod.step(x, u, th), np.array([1.0, -1.0]) + fx + Dx @ th, atol=1e-15)
    np.testing.assert_allclose(mod.offset([0, 0], x, u), np.array([1.0, -1.0]) + fx, atol=1e-15)
    c = Constraints(F=np.eye(2), G=np.zeros((2, 1)), f=np.array([0.5, -0.25]))
    np.testing.assert_allclose(c.margins([0.0, 0.0], [0.0]), [1.0, -1.0], atol=1e-15)  # scale |f| below 1 too
