"""The compiled condensed LC QP (rlc_cli/core/_condensed_c.pyx, docs/kernels.md "LC step") against its numpy reference
`LambdaTube._solve_condensed` on the same inputs: every step of real flights (every LC plant, both hover inputs, the
robust tube, noise, the power loss with its infeasible steps and the warm starts after them, the relearned set of a
second iteration) and random states and sets; the same verdicts, solutions equal to 1e-11. Where the kernel hands a
step over (an iteration limit) the reference answers it; without the extension the reference runs, with a notice."""
import os
import pickle
import shutil
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from golden.cases import overrides
from rlc_cli.compose import compose_config
from rlc_cli.controllers import lambda_tube
from rlc_cli.controllers.lambda_tube import LambdaTube
from rlc_cli.core import kernels
from rlc_cli.runner import run_experiment

built = pytest.mark.skipif(lambda_tube._CONDENSED is None, reason=f"kernel off: {lambda_tube._CONDENSED_WHY}")
ATOL = 1e-11


def test_the_lc_kernel_is_built_where_a_compiler_is():
    if kernels.FORCED_OFF or shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler here, or the kernels are switched off")
    assert lambda_tube._CONDENSED is not None, lambda_tube._CONDENSED_WHY


def _agree(k, r):
    assert k.status == r.status, (k.status, r.status)
    if r.solved:
        np.testing.assert_allclose(k.z, r.z, rtol=1e-12, atol=ATOL)
        assert k.objective == pytest.approx(r.objective, rel=1e-11, abs=ATOL)


FLIGHTS = {  # name: (golden case of tests/golden/cases.py, more overrides)
    "alt_lambda_tube": ("alt_lambda_tube", []),  # two iterations: the second starts from the learned set
    "alt_robust_tube": ("alt_robust_tube", []),
    "alt_lambda_tube_power_loss": ("alt_lambda_tube_power_loss", []),  # infeasible steps, then feasible ones
    "decoupled_noise": ("decoupled_noise", []),  # measurement noise: s0 > 0
    "decoupled_relinearised": ("decoupled_wind", ["controller.hover_input=relinearised"]),
    "linear_lambda_tube": ("linear_lambda_tube", []),
    "direct_wind": ("direct_wind", []),
    # infeasible at every step (the robust tube does not fit the 12-state plant); its dual runs off along a Farkas
    # ray on some steps (`_diverged`): the kernel answers them all
    "direct_robust_tube": ("direct_wind", ["controller=robust_tube", "scenario=mass_drop", "runner.steps=12"]),
}


@built
@pytest.mark.parametrize("name", sorted(FLIGHTS))
def test_kernel_equals_reference_on_every_step_of_a_flight(name, tmp_path, monkeypatch):
    pairs = []
    kernel_solve = LambdaTube._solve_kernel

    farkas = []

    def both(self, prm):
        k = kernel_solve(self, prm)
        farkas.append(self._kernel.last_farkas)
        pairs.append((k, self._solve_condensed(prm)))
        return k
    monkeypatch.setattr(LambdaTube, "_solve_kernel", both)
    case, more = FLIGHTS[name]
    rc = compose_config([*overrides(case, tmp_path / "cache"), *more, "logging.parquet=false"])
    run_experiment(rc, tmp_path / "run", quiet=True)
    assert len(pairs) >= 6
    handed = [r for k, r in pairs if k is None]
    assert len(handed) <= (0 if name == "direct_robust_tube" else 1), f"{len(handed)} steps handed to the reference"
    for k, r in pairs:
        if k is not None:
            _agree(k, r)
    if name == "alt_lambda_tube_power_loss":  # both verdicts occur
        assert {r.solved for _, r in pairs} == {True, False}
    if name == "direct_robust_tube":
        assert not any(r.solved for _, r in pairs) and any(farkas)


def _params(ctl, pr, z, vz, w_eta, a, b):
    lo, hi = pr.theta_lo[0], pr.theta_hi[0]
    eta = w_eta * (hi - lo)
    tb = np.array([lo + eta / 2 + a * (hi - lo - eta)])
    th_hat = tb + (b - 0.5) * eta
    return ctl.params_for(np.array([z, vz]), th_hat, tb, np.array([eta]))


@built
@settings(max_examples=60, deadline=None)
@given(z=st.floats(0.0, 1.6), vz=st.floats(-2.0, 2.0), w_eta=st.floats(0.01, 1.0), a=st.floats(0, 1),
       b=st.floats(0, 1))
def test_kernel_equals_reference_on_random_states_and_sets(altitude_lc, z, vz, w_eta, a, b):
    ctl, pr = altitude_lc
    prm = _params(ctl, pr, z, vz, w_eta, a, b)
    k = ctl._solve_kernel(prm)
    assert k is not None
    _agree(k, ctl._solve_condensed(prm))


@built
def test_a_step_the_kernel_hands_over_is_the_reference_s(altitude_lc):
    """A kernel at its iteration limit (max_iter = 1) answers MAX_ITER; `_solve` then returns the reference's
    solution. The kernel pickles as its definition (the same answers after a round trip)."""
    ctl, pr = altitude_lc
    prm = _params(ctl, pr, 1.2, 1.0, 0.2, 0.3, 0.7)  # 5 iterations from a cold start
    full = ctl._solve_kernel(prm)
    args = list(ctl._kernel.__reduce__()[1])
    args[-3] = 1  # max_iter (the arguments end max_iter, max_cuts, layout)
    tight = lambda_tube._CONDENSED.LCCondensedKernel(*args)
    orig = ctl._kernel
    try:
        ctl.__dict__["_kernel"] = tight
        assert ctl._solve_kernel(prm) is None
        assert tight.solve(*np.split(prm, [ctl.o_th, ctl.o_tb, ctl.o_eta, ctl.o_rho, ctl.o_x, ctl.o_ref, ctl.o_uss,
                                           ctl.o_eu0])[1:])[0] == lambda_tube._CONDENSED.MAX_ITER
        assert tight.solve_packed(prm)[0] == lambda_tube._CONDENSED.MAX_ITER
        res, is_tight = ctl._solve(prm)
        assert is_tight and res.solved
        _agree(res, ctl._solve_condensed(prm))
        _agree(full, res)
    finally:
        ctl.__dict__["_kernel"] = orig
    again = pickle.loads(pickle.dumps(orig))
    ctl.__dict__["_kernel"] = again
    try:
        _agree(ctl._solve_kernel(prm), full)
    finally:
        ctl.__dict__["_kernel"] = orig


def test_a_model_with_its_own_dynamics_runs_the_reference(altitude_lc):
    """The kernel computes A(theta), B(theta), E(theta) from AffineModel's arrays: for a model that defines its own
    no kernel is made (the reference solves its QP)."""
    ctl, _ = altitude_lc
    model = ctl.problem.model
    base = type(model)

    class Own(base):
        def A_of(self, theta):
            return super().A_of(theta)
    fresh = LambdaTube.__new__(LambdaTube)
    fresh.__dict__.update({k: v for k, v in ctl.__dict__.items() if k != "_kernel"})
    object.__setattr__(model, "__class__", Own)
    try:
        assert fresh._kernel is None
    finally:
        object.__setattr__(model, "__class__", base)
    del fresh.__dict__["_kernel"]
    assert (fresh._kernel is None) == (lambda_tube._CONDENSED is None)


OFF = """
import sys
from pathlib import Path
from rlc_cli.compose import compose_config
from rlc_cli.runner import run_experiment
s = run_experiment(compose_config(["runner.steps=8", "logging.parquet=false", "logging.rerun=false",
                                   "logging.print_summary=false", "runner.progress=never",
                                   f"runner.cache_dir={sys.argv[1]}"]), Path(sys.argv[2]), quiet=True)
print(repr(float(s["total_cost"])))
"""


def _off_run(tmp_path, env_value, tag):
    env = {k: v for k, v in os.environ.items() if k != "RLC_NO_KERNELS"}
    if env_value is not None:
        env["RLC_NO_KERNELS"] = env_value
    r = subprocess.run([sys.executable, "-c", OFF, str(tmp_path / "cache"), str(tmp_path / tag)], capture_output=True,
                       text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    return float(r.stdout.split()[-1]), r.stderr


def test_without_the_kernel_the_reference_flies_with_one_notice(tmp_path):
    cost_off, err = _off_run(tmp_path, "1", "off")
    notes = [line for line in err.splitlines() if "condensed LC QP runs the numpy reference" in line]
    assert len(notes) == 1 and "RLC_NO_KERNELS" in notes[0], err
    if lambda_tube._CONDENSED is not None:
        cost_on, err_on = _off_run(tmp_path, None, "on")
        assert "compiled kernels off" not in err_on, err_on
        assert cost_on == pytest.approx(cost_off, rel=1e-11)
