"""EHT and FT: the assembled QP (core.qp.AffineQP, `controller.backend=assembled`, EHT's default) and FT's condensed
QP (DAQP with exact cutting planes, `controller.backend=condensed`, its default) decide as the cvxpy formulation
(`controller.backend=cvxpy`, the oracle) over a closed loop: the same inputs, plans and tubes within the solver's
tolerance, the same QP size for the assembled form; the backend field is validated."""
import numpy as np
import pytest

from rlc_cli.compose import compose_config
from rlc_cli.config import ConfigError
from rlc_cli.runner import build_controller, build_plant, control_problem

# (overrides, closed-loop steps); wind: two parameters (2^2 vertices of Theta_k)
CASES = {
    "eht": (["controller=efficient_homothetic"], 20),
    "eht_nominal_centre": (["controller=efficient_homothetic", "controller.reading=nominal_centre"], 6),
    "ft": (["controller=flexible_tube"], 20),
    "ft_wind": (["controller=flexible_tube", "scenario=wind"], 6),
    "eht_wind_offline": (["controller=efficient_homothetic", "controller.beta=offline", "scenario=wind"], 20),
    "eht_wind_nominal_centre": (["controller=efficient_homothetic", "controller.reading=nominal_centre",
                                 "scenario=wind"], 20),
}
SLOW = {"eht_wind_offline", "eht_wind_nominal_centre"}  # make test-slow; the fast cases cover both readings and p=2


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")  # the offline designs, shared by the cases of one plant
    built = {}

    def get(case):
        if case not in built:
            built[case] = _pair(CASES[case][0], cache)
        return built[case]
    return get


def _pair(over, cache):
    out = {}
    ft = "controller=flexible_tube" in over
    for backend in ("condensed", "assembled", "cvxpy") if ft else ("assembled", "cvxpy"):
        rc = compose_config([*over, f"controller.backend={backend}", f"runner.cache_dir={cache}"])
        plant, _ = build_plant(rc)
        pr = control_problem(rc, plant)
        out[backend] = build_controller(rc, plant, pr, cache)[0]
    return out, plant, pr


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c in SLOW else c for c in sorted(CASES)])
def test_assembled_backend_decides_as_the_cvxpy_oracle(case, pairs):
    """Each backend flies its own closed loop (the same plant, seed and start): per step the inputs agree to 1e-6 of
    the input range, the plans (x_pred), the reported tubes and the QP's objective to solver tolerance; the
    learned sets therefore stay the same too."""
    ctls, plant, pr = pairs(case)
    c = ctls["cvxpy"]
    assert c.backend == "cvxpy" and all(ctl.backend == b for b, ctl in ctls.items())
    assert ctls["assembled"].qp_size == c.qp_size  # the same variables and rows
    u_range = np.asarray(pr.u_bounds[1], float) - np.asarray(pr.u_bounds[0], float)
    steps = CASES[case][1]
    x0 = np.asarray(plant.initial_state(), float)
    xs = {b: x0.copy() for b in ctls}
    rngs = {b: np.random.default_rng(3) for b in xs}
    for b, ctl in ctls.items():
        ctl.reset(xs[b], 0)
    worst_u = 0.0
    for k in range(steps):
        dec = {b: ctl.step(k, xs[b]) for b, ctl in ctls.items()}
        dc = dec["cvxpy"].info
        for b, a in ctls.items():
            da = dec[b].info
            assert da.solved == dc.solved, (b, k, da.status, dc.status)
            du = np.abs(dec[b].u - dec["cvxpy"].u) / u_range
            worst_u = max(worst_u, float(du.max()))
            assert np.all(du <= 1e-6), (b, k, du)
            np.testing.assert_allclose(da.theta_lo, dc.theta_lo, rtol=1e-7, atol=1e-9)
            np.testing.assert_allclose(da.theta_hi, dc.theta_hi, rtol=1e-7, atol=1e-9)
            if dc.solved:
                scale = 1.0 + np.abs(dc.tube_s).max()
                np.testing.assert_allclose(da.tube_s, dc.tube_s, atol=1e-6 * scale)
                np.testing.assert_allclose(da.x_pred, dc.x_pred, atol=1e-6 * (1 + np.abs(dc.x_pred).max()))
                assert da.objective == pytest.approx(dc.objective, rel=1e-6, abs=1e-8)
                np.testing.assert_allclose(np.asarray(a.v_v.value), np.asarray(c.v_v.value),
                                           atol=1e-6 * u_range.max())
        for b in xs:
            xs[b], _ = plant.simulate(xs[b], dec[b].u, k * plant.dt, rngs[b])
    assert worst_u <= 1e-6


def test_assembled_tube_variables_satisfy_the_cvxpy_constraints(pairs):
    """The assembled solution (z, alpha, v, x_hat) put into the cvxpy problem's variables satisfies every cvxpy
    constraint to solver tolerance and reaches the cvxpy optimum: the two QPs are the same problem, not two problems
    that happen to agree on u."""
    ctls, plant, pr = pairs("eht")
    a, c = ctls["assembled"], ctls["cvxpy"]
    x, th, lo, hi = np.array([0.8, 0.1]), np.array([31.25]), np.array([29.0]), np.array([33.5])
    assert a.solve_ht(x, th, lo, hi)[0] and c.solve_ht(x, th, lo, hi)[0]
    J_cvx = c.ht.value
    for var, hold in ((c.v_xh, a.v_xh), (c.v_z, a.v_z), (c.v_v, a.v_v), (c.v_al, a.v_al)):
        var.value = np.asarray(hold.value).reshape(var.shape)
    worst = max(float(np.max(con.violation())) for con in c.ht.constraints)
    assert worst <= 1e-6
    assert c.ht.objective.value == pytest.approx(J_cvx, rel=1e-7)
    assert a.ht.value == pytest.approx(J_cvx, rel=1e-7)


def test_backend_field_is_validated():
    with pytest.raises(ConfigError, match="controller.backend"):
        compose_config(["controller=efficient_homothetic", "controller.backend=osqp"])
    with pytest.raises(ConfigError, match="backend"):  # the min-max cost has no assembled form
        compose_config(["controller=flexible_tube", "controller.cost=minmax", "controller.backend=assembled"])
    rc = compose_config(["controller=flexible_tube", "controller.cost=minmax"])
    assert rc.controller.resolved_backend == "cvxpy"
    assert compose_config(["controller=flexible_tube"]).controller.resolved_backend == "condensed"
    with pytest.raises(ConfigError, match="backend"):
        compose_config(["controller=flexible_tube", "controller.cost=minmax", "controller.backend=condensed"])
