"""A time-varying set-point (core.contracts: `ReferenceSchedule` on the plant, `ReferenceTracking` on the
controller): the altitude plants' validated schedule, the runner handing it to the controller when it changes
(never rebuilding a QP), the reference in the parquet, the preflight's refusals (docs/design-notes.md, "Wind that
the altitude loop feels")."""
import textwrap

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from rlc_cli.cli import app
from rlc_cli.compose import compose_config
from rlc_cli.config import ConfigError
from rlc_cli.runner import build_plant, control_problem, run_experiment
from rlc_cli.runner.build import build_controller, preflight, varying_reference

QUIET = ["logging.parquet=true", "logging.rerun=false", "logging.print_summary=false", "runner.progress=never"]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("ref_cache")  # one offline design (scenario=none) serves every tube controller


def test_the_schedule_is_piecewise_constant_and_validated():
    p, _ = build_plant(compose_config(["scenario=none", "plant.reference=[[0.5,1.0],[1.2,0.6]]"]))
    got = [p.reference(t)[0] for t in (0.0, 0.4, 0.5, 1.1, 1.2, 9.0)]
    assert got == [0.8, 0.8, 1.0, 1.0, 0.6, 0.6]  # z_ref before the first entry
    np.testing.assert_allclose(p.reference_points(), [[0.8, 0], [1.0, 0], [0.6, 0]])
    assert varying_reference(p)
    assert not varying_reference(build_plant(compose_config(["scenario=none"]))[0])
    for bad, what in (("[[0,1.6]]", "set-point 1.6 must lie strictly inside"),
                      ("[[1,0.7],[0.5,0.9]]", "strictly increasing t"), ("[[-1,0.7]]", "reference")):
        with pytest.raises(ConfigError, match="reference") as e:
            compose_config(["scenario=none", f"plant.reference={bad}"])
        assert what in str(e.value)


def test_the_wind_steps_alternate_about_z_ref_and_hover_turns_them_off():
    p, _ = build_plant(compose_config(["scenario=wind"]))
    z = [p.reference(0.1 * k)[0] for k in range(10)]
    assert z == pytest.approx([1.0] * 4 + [0.6] * 4 + [1.0] * 2)  # +-0.2 m, 0.4 s each
    assert not varying_reference(build_plant(compose_config(["scenario=wind", "scenario.manoeuvre=hover"]))[0])
    assert not varying_reference(build_plant(compose_config(["scenario=wind", "scenario.mode=disturbance"]))[0])
    with pytest.raises(ValueError, match="scenario.step_height"):
        build_plant(compose_config(["scenario=wind", "scenario.step_height=0.8"]))


CONTROLLERS = [("lambda_tube", []), ("nominal_mpc", []), ("flexible_tube", []),
               ("flexible_tube", ["controller.backend=cvxpy"]), ("efficient_homothetic", []),
               ("homothetic_tube", [])]


@pytest.mark.parametrize("ctl,extra", CONTROLLERS, ids=[c + "".join(e)[-6:] for c, e in CONTROLLERS])
def test_the_reference_reaches_the_qp_without_rebuilding_it(cache, ctl, extra):
    """From hover at 0.8 m the plan ends at 0.8 m; after set_reference((1.0, 0)) the plan of the same state ends at
    the new set-point, with the QP's data updated through its parameters only (the assembly is not called again)."""
    rc = compose_config(["scenario=none", f"controller={ctl}", *extra, "controller.horizon=30",
                         f"runner.cache_dir={cache}"])
    plant, _ = build_plant(rc)
    pr = control_problem(rc, plant)
    c, _, _ = build_controller(rc, plant, pr, cache)
    qp = getattr(c, "_aqp", None) or getattr(c, "qp", None) or getattr(c, "ht", None)
    for attr in ("_assemble", "_assemble_all", "_build_ht", "_build_cvxpy"):  # never again after the build
        if hasattr(c, attr):
            setattr(c, attr, lambda *a, **k: pytest.fail("the QP was rebuilt"))
    x = np.array([0.8, 0.0])
    c.reset(x, 0)
    end0 = c.step(0, x).info.x_pred[-1]
    assert end0[0] == pytest.approx(0.8, abs=0.02)
    c.set_reference(np.array([1.0, 0.0]))
    c.reset(x, 0)
    dec = c.step(0, x)
    assert dec.info.solved
    end1 = dec.info.x_pred[-1]
    assert end1[0] == pytest.approx(1.0, abs=0.02) and abs(end1[1]) < 0.05
    assert (getattr(c, "_aqp", None) or getattr(c, "qp", None) or getattr(c, "ht", None)) is qp
    assert float(dec.u[0]) > float(pr.model.steady_input(0.5 * (pr.theta_lo + pr.theta_hi), x)[0])  # climbs


def test_a_run_logs_the_reference_and_scores_against_it(tmp_path, cache):
    out = tmp_path / "run"
    s = run_experiment(compose_config(["scenario=none", "plant.reference=[[0.3,1.0]]", "runner.steps=6",
                                       f"runner.cache_dir={cache}", *QUIET]), out, quiet=True)
    df = pq.read_table(out / "steps" / "iter-0000.parquet").to_pandas()
    assert df["ref_z"].tolist() == [0.8, 0.8, 0.8, 1.0, 1.0, 1.0] and (df["ref_z_dot"] == 0).all()
    rc = compose_config(["scenario=none"])
    pr = control_problem(rc, build_plant(rc)[0])
    Q, R = pr.Q, pr.R
    dx = np.c_[df["x_z"] - df["ref_z"], df["x_z_dot"] - df["ref_z_dot"]]
    du = df["u_applied_thrust"].to_numpy() - 9.81 / df["theta_true_inv_mass"].to_numpy()
    want = np.einsum("ki,ij,kj->k", dx, Q, dx) + R[0, 0] * du ** 2
    np.testing.assert_allclose(df["stage_cost"], want, rtol=1e-9)
    assert s["violations"] == 0
    # a constant set-point keeps the columns of every other run
    out2 = tmp_path / "hover"
    run_experiment(compose_config(["scenario=none", "runner.steps=2", f"runner.cache_dir={cache}", *QUIET]), out2,
                   quiet=True)
    assert not [c for c in pq.read_schema(out2 / "steps" / "iter-0000.parquet").names if c.startswith("ref_")]


def test_the_terminal_set_must_fit_at_every_set_point(cache):
    """z_ref = 1.45 lies inside [0.1, 1.5], but x_ref + a_f X0 reaches above z_max (a_f X0 spans about +0.2 m)."""
    with pytest.raises(ConfigError, match=r"plant.reference: at the set-point \[1.45, 0.0\] the terminal set"):
        preflight(compose_config(["scenario=none", "plant.reference=[[1,1.45]]", f"runner.cache_dir={cache}"]))
    preflight(compose_config(["scenario=none", "plant.reference=[[1,1.2]]", f"runner.cache_dir={cache}"]))


HOLD = '''
import numpy as np
from rlc_cli.core.contracts import Decision

class Hold:
    """Hover thrust at the prior centre: no set_reference."""
    name = "hold"

    def __init__(self, problem, settings):
        self.pr = problem

    def reset(self, x0, iteration):
        pass

    def step(self, k, x):
        th = 0.5 * (self.pr.theta_lo + self.pr.theta_hi)
        return Decision(u=np.atleast_1d(self.pr.model.steady_input(th, self.pr.x_ref)))

    def end_iteration(self, trace):
        pass
'''


def test_a_controller_without_set_reference_is_refused_when_the_reference_varies(tmp_path, monkeypatch):
    pkg = tmp_path / "hold_pkg"
    (pkg / "conf" / "controller").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "ctl.py").write_text(textwrap.dedent(HOLD))
    (pkg / "conf" / "controller" / "hold.yaml").write_text("_target_: hold_pkg.ctl.Hold\nname: hold\n")
    monkeypatch.setenv("RLC_CONFIG_PATH", str(pkg / "conf"))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["run", "scenario=wind", "controller=hold", "runner.steps=3", *QUIET])
    assert r.exit_code == 2 and "scenario.manoeuvre: the set-point varies in time, and hold has no set_reference" \
        in r.output, r.output
    r = CliRunner().invoke(app, ["run", "scenario=none", "controller=hold", "plant.reference=[[0.2,1.0]]", *QUIET])
    assert r.exit_code == 2 and "plant.reference: the set-point varies" in r.output, r.output
    assert not (tmp_path / "runs").exists()  # refused before any run directory
    preflight(compose_config(["scenario=wind", "controller=hold", "scenario.manoeuvre=hover"]))  # hover: accepted
