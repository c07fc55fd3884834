"""The compiled kernels (docs/kernels.md) against the numpy reference on the same random inputs: the box of LP 2.12
(interval, separable and dual-simplex paths), the whole set-membership update (hypercube and box, breaches and
reinflation, an AffineModel and a model with its own regressor) and the LMS step agree to 1e-12; and the fallback:
RLC_NO_KERNELS=1 (read once, at import) runs the reference with one notice on stderr."""
import os
import pickle
import shutil
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rlc_cli.core.models import AffineModel, ControlAffineModel
from rlc_cli.uncertainty import _kernels
from rlc_cli.uncertainty.point_estimate import LMSEstimator, lms_step
from rlc_cli.uncertainty.set_membership import SetMembership, _box_dual_simplex, box_intersect

TOL = 1e-12
built = pytest.mark.skipif(not _kernels.ENABLED, reason=f"compiled kernels off: {_kernels.WHY}")


def test_the_kernels_are_built_where_a_compiler_is():
    """`make install` builds the extension on a machine with a C compiler: a silent build failure is caught here."""
    if _kernels.FORCED_OFF or shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler here, or the kernels are switched off")
    assert _kernels.ENABLED, _kernels.WHY


def _rows(rng, p: int, r: int, kind: str, lo, hi):
    """r rows G th <= g around a point inside the box: dense, separable (one parameter a row) or with zero rows;
    slack below zero now and then (an empty intersection)."""
    G = rng.normal(size=(r, p))
    if kind == "separable":
        G = G * (np.arange(p)[None, :] == rng.integers(0, p, size=r)[:, None])
    elif kind == "zeros":
        G[rng.random(r) < 0.3] = 0.0
    th = rng.uniform(lo, hi)
    slack = rng.exponential(0.3, size=r) - (0.2 if rng.random() < 0.15 else 0.0)
    return G, G @ th + slack


@built
@settings(max_examples=300, deadline=None)
@given(seed=st.integers(0, 2 ** 31), p=st.integers(1, 5), r=st.integers(0, 12),
       kind=st.sampled_from(["dense", "separable", "zeros"]))
def test_box_intersect_agrees(seed, p, r, kind):
    rng = np.random.default_rng(seed)
    lo = rng.uniform(-2.0, 0.5, size=p)
    hi = lo + rng.uniform(0.01, 2.0, size=p)
    G, g = _rows(rng, p, r, kind, lo, hi)
    got = _kernels.compiled.box_intersect(lo, hi, G, g)
    if got is None:  # no convergence: the reference's dual simplex gave up too (and the caller runs HiGHS)
        assert _box_dual_simplex(lo, hi, G, g) is None
        return
    want = box_intersect(lo, hi, G, g, "auto")
    np.testing.assert_allclose(got[0], want[0], rtol=0, atol=TOL)
    np.testing.assert_allclose(got[1], want[1], rtol=0, atol=TOL)


def _affine(rng, n: int, m: int, p: int) -> AffineModel:
    A0 = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    A = 0.05 * rng.normal(size=(p, n, n)) * (rng.random((p, n, n)) < 0.4)
    B = 0.1 * rng.normal(size=(p, n, m))
    return AffineModel(A0, 0.1 * rng.normal(size=(n, m)), 0.01 * rng.normal(size=n), A, B,
                       0.01 * rng.normal(size=(p, n)))


def _twins(model, n, p, shape, rng, **kw):
    w = np.full(n, 0.02)
    H_w, h_w = np.vstack([np.eye(n), -np.eye(n)]), np.concatenate([w, w])
    lo0, hi0 = np.full(p, 0.2), np.full(p, 1.4)
    return [SetMembership(model, H_w, h_w, lo0, hi0, shape=shape, kernel=k, **kw) for k in (True, False)]


def _same_state(a: SetMembership, b: SetMembership) -> None:
    for f in ("lo", "hi", "theta_bar"):
        np.testing.assert_allclose(getattr(a.state, f), getattr(b.state, f), rtol=0, atol=TOL, err_msg=f)
    assert abs(a.state.eta - b.state.eta) <= TOL
    assert (a.state.updates, a.state.infeasible, a.breaches, a.last_reinflated) == \
        (b.state.updates, b.state.infeasible, b.breaches, b.last_reinflated)


@built
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2 ** 31), n=st.integers(1, 4), m=st.integers(1, 2), p=st.integers(1, 4),
       shape=st.sampled_from(["hypercube", "box"]), on_breach=st.sampled_from(["reinflate", "keep"]),
       window=st.integers(1, 3), loud=st.booleans())
def test_set_membership_update_agrees(seed, n, m, p, shape, on_breach, window, loud):
    """40 transitions of a random affine plant; `loud`: disturbances beyond W now and then (breaches)."""
    rng = np.random.default_rng(seed)
    model = _affine(rng, n, m, p)
    kern, ref = _twins(model, n, p, shape, rng, on_breach=on_breach, window=window,
                       noise=np.full(n, 0.001) if seed % 3 == 0 else None)
    assert kern._kernel is not None and ref._kernel is None
    theta = rng.uniform(0.3, 1.3, size=p)
    x = rng.uniform(-1, 1, size=n)
    for _ in range(40):
        u = rng.uniform(-1, 1, size=m)
        w = rng.uniform(-0.02, 0.02, size=n) * (5.0 if loud and rng.random() < 0.1 else 1.0)
        x_next = model.step(x, u, theta) + w
        assert kern.update(x, u, x_next) == ref.update(x, u, x_next)
        _same_state(kern, ref)
        x = np.clip(x_next, -2, 2)


@built
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2 ** 31), p=st.integers(1, 3), shape=st.sampled_from(["hypercube", "box"]))
def test_update_from_rows_agrees(seed, p, shape):
    """A model with its own regressor (ControlAffineModel): Python computes the rows, the kernel the rest."""
    rng = np.random.default_rng(seed)
    n, m = 2, 1
    Gm = 0.1 * rng.normal(size=(n, p))

    def F(x, u):
        return 0.1 * np.sin(x) + 0.1 * u[0]

    def Gf(x, u):
        return Gm * (1.0 + 0.5 * np.cos(x[0]))

    model = ControlAffineModel(F=F, G=Gf, n=n, m=m, p=p)
    kern, ref = _twins(model, n, p, shape, rng)
    assert kern._kernel is not None and not kern._affine
    theta = rng.uniform(0.3, 1.3, size=p)
    x = rng.uniform(-1, 1, size=n)
    for _ in range(30):
        u = rng.uniform(-1, 1, size=m)
        x_next = model.step(x, u, theta) + rng.uniform(-0.02, 0.02, size=n)
        assert kern.update(x, u, x_next) == ref.update(x, u, x_next)
        _same_state(kern, ref)
        x = x_next


@built
@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2 ** 31), n=st.integers(1, 12), m=st.integers(1, 4), p=st.integers(1, 4))
def test_lms_step_agrees(seed, n, m, p):
    rng = np.random.default_rng(seed)
    model = _affine(rng, n, m, p)
    lo, hi = np.full(p, 0.2), np.full(p, 1.4)
    th = rng.uniform(0.1, 1.5, size=p)
    xp, up, x = rng.normal(size=n), rng.normal(size=m), rng.normal(size=n)
    mu = float(rng.uniform(0.01, 2.0))
    want = lms_step(model, th, mu, xp, up, x, lo, hi)
    got = _kernels.lms_kernel(model, True).step(th, mu, xp, up, x, lo, hi)
    np.testing.assert_allclose(got, want, rtol=0, atol=TOL)
    est = [LMSEstimator(model, th, mu, 1e-9, kernel=k) for k in (True, False)]
    for _ in range(5):
        a, b = (e.update(xp, up, x, lo, hi) for e in est)
        np.testing.assert_allclose(a, b, rtol=0, atol=TOL)
        xp, up, x = x, rng.normal(size=m), rng.normal(size=n)


@built
def test_kernel_inputs_and_pickling():
    """Lists and integer arrays are converted; a wrong length is an error; the kernel objects pickle."""
    rng = np.random.default_rng(0)
    model = _affine(rng, 2, 1, 2)
    lms = _kernels.lms_kernel(model, True)
    a = lms.step([1, 1], 0.5, [0, 1], [1], np.array([1, 0]), [0, 0], [2, 2])
    b = lms_step(model, np.ones(2), 0.5, np.array([0.0, 1.0]), np.ones(1), np.array([1.0, 0.0]), np.zeros(2),
                 np.full(2, 2.0))
    np.testing.assert_allclose(a, b, rtol=0, atol=TOL)
    with pytest.raises(ValueError):
        lms.step(np.ones(3), 0.5, np.zeros(2), np.ones(1), np.zeros(2), np.zeros(2), np.ones(2))
    kern, _ = _twins(model, 2, 2, "box", rng)
    for k in (lms, kern._kernel):
        assert type(pickle.loads(pickle.dumps(k))) is type(k)


FALLBACK = """
import numpy as np
from rlc_cli.core.models import AffineModel
from rlc_cli.uncertainty import _kernels
from rlc_cli.uncertainty.point_estimate import LMSEstimator
from rlc_cli.uncertainty.set_membership import SetMembership
m = AffineModel(np.eye(2), np.array([[0.0], [0.1]]), np.zeros(2), np.array([[[0, 0], [0, -0.05]]]),
                np.array([[[0.0], [0.05]]]), np.zeros((1, 2)))
ests = [SetMembership(m, np.vstack([np.eye(2), -np.eye(2)]), np.full(4, 0.01), [0.2], [1.4]) for _ in range(2)]
lms = LMSEstimator(m, [0.8], 0.5, 1.0)
x = np.array([0.3, -0.2])
for k in range(20):
    u = np.array([np.sin(k)])
    xn = m.step(x, u, [0.9]) + 0.01 * np.cos([k, 2 * k])
    for e in ests:
        e.update(x, u, xn)
    lms.update(x, u, xn, ests[0].state.lo, ests[0].state.hi)
    x = xn
print(_kernels.ENABLED, ests[0]._kernel is None, lms._kernel is None, repr(ests[0].state.lo.tolist()),
      repr(lms.theta_hat.tolist()))
"""


def _fallback_run(env_value):
    env = {k: v for k, v in os.environ.items() if k != "RLC_NO_KERNELS"}
    if env_value is not None:
        env["RLC_NO_KERNELS"] = env_value
    r = subprocess.run([sys.executable, "-c", FALLBACK], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout.split(), r.stderr


def test_fallback_runs_the_reference_with_one_notice():
    out, err = _fallback_run("1")
    assert out[:3] == ["False", "True", "True"], out
    notices = [line for line in err.splitlines() if "compiled kernels off" in line]
    assert len(notices) == 1 and "RLC_NO_KERNELS" in notices[0], err
    if _kernels.ENABLED:  # the same numbers with the kernels on, and then no notice
        on, err_on = _fallback_run(None)
        assert on[:3] == ["True", "False", "False"] and "compiled kernels" not in err_on, (on, err_on)
        for a, b in zip(out[3:], on[3:]):
            np.testing.assert_allclose(eval(a), eval(b), rtol=0, atol=TOL)


def test_asking_for_an_absent_kernel_is_an_error(monkeypatch):
    monkeypatch.setattr(_kernels, "compiled", None)
    model = _affine(np.random.default_rng(0), 2, 1, 1)
    with pytest.raises(RuntimeError, match="kernels"):
        _kernels.lms_kernel(model, True)
    assert _kernels.lms_kernel(model, False) is None
