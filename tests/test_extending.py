"""Bring your own plant and controller (issue: user plants from matrices, plugins, `rlc new`)."""
import functools
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from rlc_cli.cli import app
from rlc_cli.compose import compose_config
from rlc_cli.core.design import contraction, lyapunov_residual
from rlc_cli.runner import build_plant, control_problem, run_experiment
from rlc_cli.uncertainty.set_membership import SetMembership

ISSUE_PLANT = ["plant=linear", "plant.A0=[[1,0.1],[0,1]]", "plant.B0=[[0],[0.1]]", "plant.B=[[[0],[0.05]]]",
               "plant.theta_true=[0.8]", "uncertainty.prior.lower=[0.2]", "uncertainty.prior.upper=[1.4]",
               "plant.w_max=[0.01,0.01]", "plant.x_max=[5,2]", "plant.u_max=[1]"]
THREE = ["plant=linear", "plant.A0=[[1,0.1],[0,0.95]]", "plant.A=[[[0,0],[0,0.03]],[[0,0],[0,0]],[[0,0],[0,0]]]",
         "plant.B0=[[0],[0.1]]", "plant.B=[[[0],[0]],[[0],[0.02]],[[0],[0]]]", "plant.E=[[0,0],[0,0],[0,0.01]]",
         "plant.theta_true=[0.5,-0.3,0.4]", "plant.prior_lower=[-1,-1,-1]", "plant.prior_upper=[1,1,1]",
         "plant.w_max=[0.005,0.005]", "plant.x_max=[5,2]", "plant.u_max=[2]", "plant.x0=[0.5,0]"]


@pytest.mark.parametrize("seeds", [pytest.param(2, id="2seeds"),
                                   pytest.param(5, id="5seeds", marks=pytest.mark.slow)])
def test_user_plant_on_the_command_line_runs_with_nominal_and_lambda_tube(proj, seeds):
    """Every job of the sweep is checked on its own (no violation, no consistency loss; lambda_tube feasible, learning,
    its design fitted to the command's matrices): make test flies seeds 0 and 1 (4 jobs), make test-slow seeds 0-4
    (10 jobs, the sample of the issue)."""
    r = CliRunner().invoke(app, ["run", "-m", *ISSUE_PLANT, "controller=nominal_mpc,lambda_tube",
                                 "seed=" + ",".join(str(i) for i in range(seeds)), "runner.steps=60",
                                 "logging.rerun=false", "logging.print_summary=false"])
    assert r.exit_code == 0, r.output
    jobs = sorted((proj / "runs" / "multirun").glob("*/*/*_*"))
    assert len(jobs) == 2 * seeds
    for j in jobs:
        meta = json.loads((j / "meta.json").read_text())
        s = json.loads((j / "summary.json").read_text())
        assert meta["status"] == "COMPLETED" and meta["plant"] == "linear"
        assert s["violations"] == 0 and s["consistency_losses"] == 0, (j.name, s["first_breach"])
        if meta["controller"] == "lambda_tube":
            # it learned (slowly: small inputs near x_ref)
            assert s["infeasible"] == 0 and max(v["width_ratio"] for v in s["learning"].values()) > 1.2
            # the offline design was recomputed from the user's matrices: K, P, X0 fit A(th), B(th) of the command
            d = json.loads((j / "design.json").read_text())
            K, P, H = np.array(d["K"]), np.array(d["P"]), np.array(d["H_x"])
            A = np.array([[1, 0.1], [0, 1]])
            Acl = [A + (np.array([[0], [0.1]]) + th * np.array([[0], [0.05]])) @ K for th in (0.2, 1.4)]
            assert contraction(H, Acl) <= d["lam"] + 1e-6
            for M in Acl:  # Assumption 2 at both vertices (to the SDP solver's accuracy, relative to P)
                res = np.linalg.eigvalsh(lyapunov_residual(M, P, np.eye(2), K, np.eye(1))).max()
                assert res <= 1e-6 * np.abs(P).max(), res


@functools.cache
def _three_problem():
    rc = compose_config(THREE + ["runner.cache_dir=null"])
    plant, _ = build_plant(rc)
    return control_problem(rc, plant)


@settings(max_examples=25, deadline=None)
@given(theta=st.lists(st.floats(-0.95, 0.95), min_size=3, max_size=3), seed=st.integers(0, 2 ** 20),
       vertex=st.booleans())
def test_three_parameter_set_update_is_consistent(theta, seed, vertex):
    pr = _three_problem()  # composed once: the property is about the set update, not the composition
    mod = pr.model
    sme = SetMembership(mod, pr.W.H, pr.W.h, pr.theta_lo, pr.theta_hi, shape="box")
    rng = np.random.default_rng(seed)
    x = np.array([0.5, 0.0])
    th = np.array(theta)
    prev = sme.state.copy()
    for _ in range(25):
        u = rng.uniform(-2, 2, size=1)
        w = 0.005 * (rng.choice([-1.0, 1.0], size=2) if vertex else rng.uniform(-1, 1, size=2))
        x_next = mod.step(x, u, th) + w
        assert sme.update(x, u, x_next)
        assert sme.state.contains(th, tol=1e-7)
        assert np.all(sme.state.lo >= prev.lo - 1e-12) and np.all(sme.state.hi <= prev.hi + 1e-12)
        prev = sme.state.copy()
        x = np.clip(x_next, -4, 4)


def test_three_parameter_plant_runs_with_lambda_tube_through_the_lp_path(tmp_path, monkeypatch):
    import rlc_cli.uncertainty.set_membership as smod
    calls = {"lp": 0}
    real = smod._box_dual_simplex  # the general LP path (the exact dual simplex; HiGHS only as its fallback)

    def counting(*a, **k):
        calls["lp"] += 1
        return real(*a, **k)
    monkeypatch.setattr(smod, "_box_dual_simplex", counting)
    # the numpy reference, whose dual simplex is counted (the compiled kernel runs the same path: test_kernels.py)
    monkeypatch.setattr(smod._kernels, "set_membership_kernel", lambda *a, **k: None)
    rc = compose_config(THREE + ["controller=lambda_tube", "uncertainty.shape=box", "runner.steps=80",
                                 "logging.rerun=false",
                                 "logging.parquet=false", f"runner.cache_dir={tmp_path}"])
    rows = []
    s = run_experiment(rc, tmp_path / "run", quiet=True, trace=rows)
    assert calls["lp"] >= 79  # the 2p LPs once per update: the general path, not the p = 1 closed form
    assert s["violations"] == 0 and s["consistency_losses"] == 0 and s["infeasible"] == 0
    widths = lambda r: np.array([r[f"theta_hi_theta{i}"] - r[f"theta_lo_theta{i}"] for i in range(3)])  # noqa: E731
    assert np.all(widths(rows[-1]) <= widths(rows[0])) and widths(rows[-1]).min() < 0.5 * widths(rows[0]).min()
    assert [k for k in rows[0] if k.startswith("theta_hat_")] == ["theta_hat_theta0", "theta_hat_theta1",
                                                                  "theta_hat_theta2"]


@pytest.mark.parametrize("args,message", [
    (["plant.B0=[[0],[0.1],[1]]"], "plant.B0: expected shape (2, m) (n = 2 rows, from A0), got (3, 1)"),
    (["plant.B=[[[0],[0.05]],[[0],[0.01]]]"], "plant.B: expected one matrix per parameter (1, from theta_true), "
                                              "got 2"),
    (["plant.A=[[[0,1,0],[0,0,0]]]"], "plant.A: entry 0 must have shape (2, 2)"),
    (["plant.theta_true=[1.6]"], "uncertainty.prior: Theta_0 does not contain the true theta [1.6]"),
    (["plant.x_max=null"], "plant.x_max: the state constraint set is unbounded"),
    (["plant.w_max=null", "plant.W_H=[[1,0],[0,1]]", "plant.W_h=[0.1,0.1]"], "plant.W_H: W is unbounded"),
    (["plant.w_max=null", "plant.W_H=[[1,0],[-1,0],[0,1],[0,-1]]", "plant.W_h=[0.1,-0.05,0.1,0.1]"],
     "plant.W_h: W must contain w = 0"),
    (["plant.u_max=[0.0001]", "controller.lam=0.9"],
     "plant: the prestabilising/tube design for lambda_tube is infeasible: lambda-contractive X0 did not converge"),
    pytest.param(["plant.u_max=[0.0001]"], "plant: the prestabilising/tube design for lambda_tube is infeasible: "
                 "lam=auto: no contraction rate", marks=pytest.mark.slow),  # six failed designs: 30 s CPU
    (["plant.B=[[[0],[0]]]"], "plant.theta_true: parameter 0 has no effect"),
    (["plant.prior_upper=null"], "plant.prior_lower: give prior_lower and prior_upper together"),
])
def test_bad_user_plants_exit_2_naming_the_key(proj, args, message):
    r = CliRunner().invoke(app, ["run", *ISSUE_PLANT, *args])
    assert r.exit_code == 2, r.output
    assert message in " ".join(r.output.split()), r.output
    assert not list(proj.glob("runs/2*")) and not list(proj.glob("runs/multirun/*"))  # no run directory
    assert not list(proj.glob("runs/.cache/*"))  # and no file at all


def _env(tmp_path, **extra):
    env = {**os.environ, "OMP_NUM_THREADS": "1", **extra}
    return env


def _rlc(args, cwd, env):
    rlc = Path(sys.executable).with_name("rlc")
    cmd = [str(rlc)] if rlc.exists() else [sys.executable, "-c", "from rlc_cli.cli import main; main()"]
    return subprocess.run(cmd + args, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_plugin_package_from_rlc_new_is_listed_and_sweeps_beside_a_builtin(tmp_path):
    r = CliRunner().invoke(app, ["new", "controller", "my_tube", "--dir", str(tmp_path / "my_pkg")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "my_pkg" / "conf" / "controller" / "my_pkg" / "my_tube.yaml").is_file()
    env = _env(tmp_path, RLC_CONFIG_PATH=str(tmp_path / "my_pkg" / "conf"), PYTHONPATH=str(tmp_path))
    out = _rlc(["list", "--plain"], tmp_path, env)
    assert out.returncode == 0, out.stderr
    line = next(ln for ln in out.stdout.splitlines() if "my_pkg/my_tube" in ln)
    assert "RLC_CONFIG_PATH" in line and "my_pkg.my_tube.MyTube" in line
    # one seed: the plugin's job beside the built-in's in one sweep is the point, not a sample of seeds
    out = _rlc(["run", "-m", "controller=my_pkg/my_tube,nominal_mpc", "seed=1", "runner.steps=15",
                "logging.print_summary=false"], tmp_path, env)
    assert out.returncode == 0, out.stderr[-3000:]
    metas = [json.loads(p.read_text()) for p in (tmp_path / "runs" / "multirun").glob("*/*/*/meta.json")]
    assert sorted((m["controller"], m["seed"], m["status"]) for m in metas) == [
        ("my_tube", 1, "COMPLETED"), ("nominal_mpc", 1, "COMPLETED")]
    # the scaffolded test passes as written
    t = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path / "my_pkg" /
                                                                                              "tests")],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert t.returncode == 0, t.stdout[-2000:]
    # a bad plugin setting is named like a built-in one
    out = _rlc(["run", "controller=my_pkg/my_tube", "controller.gain_scale=7"], tmp_path, env)
    assert out.returncode == 2 and "controller.gain_scale" in out.stderr


def test_entry_point_plugin_is_discovered(tmp_path):
    CliRunner().invoke(app, ["new", "plant", "pendulum", "--dir", str(tmp_path / "lab_pkg")])
    site = tmp_path / "site"
    dist = site / "lab_pkg-0.1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: lab_pkg\nVersion: 0.1.0\n")
    (dist / "entry_points.txt").write_text("[rlc_cli.plugins]\nlab_pkg = lab_pkg:CONF_DIR\n")
    env = _env(tmp_path, PYTHONPATH=os.pathsep.join([str(tmp_path), str(site)]))
    env.pop("RLC_CONFIG_PATH", None)
    out = _rlc(["list", "--plain"], tmp_path, env)
    line = next(ln for ln in out.stdout.splitlines() if "lab_pkg/pendulum" in ln)
    assert "plugin lab_pkg" in line
    out = _rlc(["run", "plant=lab_pkg/pendulum", "controller=nominal_mpc", "scenario=none", "runner.steps=20",
                "logging.print_summary=false"], tmp_path, env)
    assert out.returncode == 0, out.stderr[-3000:]
    s = json.loads(next((tmp_path / "runs").glob("2*/*/summary.json")).read_text())
    assert s["plant"] == "pendulum" and s["violations"] == 0


CA_CONTROLLER = '''
import numpy as np
from rlc_cli.core.contracts import Decision
from rlc_cli.uncertainty.set_membership import SetMembership


class OneStep:
    """Certainty-equivalence one-step inversion for x+ = x + F(x, u) + G th with set-membership learning."""
    def __init__(self, problem, cfg):
        self.pr = problem
        self.sme = SetMembership(problem.model, problem.W.H, problem.W.h, problem.theta_lo, problem.theta_hi,
                                 shape="box")
        self.prev = None

    def reset(self, x0, iteration):
        self.prev = None

    def step(self, k, x):
        if self.prev is not None:
            self.sme.update(*self.prev, x)
        st = self.sme.state
        th = 0.5 * (st.lo + st.hi)
        mod = self.pr.model
        u0 = np.zeros(mod.m)
        need = self.pr.x_ref - x - mod.offset(x, x, u0) - x - mod.regressor(x, u0) @ th + x
        u = np.clip(np.array([0.0, need[0] / 0.05]), *self.pr.u_bounds)
        self.prev = (x.copy(), u.copy())
        return Decision(u=u, info={"theta_hat": th, "theta_lo": st.lo.copy(), "theta_hi": st.hi.copy()})

    def end_iteration(self, trace):
        pass
'''


def test_control_affine_plant_with_a_plugin_controller(tmp_path):
    pkg = tmp_path / "ca_pkg"
    (pkg / "conf" / "controller").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "ctl.py").write_text(textwrap.dedent(CA_CONTROLLER))
    (pkg / "conf" / "controller" / "one_step.yaml").write_text("_target_: ca_pkg.ctl.OneStep\nname: one_step\n")
    env = _env(tmp_path, RLC_CONFIG_PATH=str(pkg / "conf"), PYTHONPATH=str(tmp_path))
    out = _rlc(["run", "plant=control_affine", "scenario=none", "controller=one_step", "plant.x_ref=[1.5]",
                "runner.steps=40", "logging.print_summary=false"], tmp_path, env)
    assert out.returncode == 0, out.stderr[-3000:]
    import pyarrow.parquet as pq
    run = next((tmp_path / "runs").glob("2*/*"))
    t = pq.read_table(run / "steps" / "iter-0000.parquet").to_pydict()
    assert all(t["in_set"]) and not any(t["violated"])
    assert t["theta_width"][-1] < 0.2 * t["theta_width"][0]  # learned on the control-affine model
    assert abs(t["x_x0"][-1] - 1.5) < 0.1
    # the refusal of a method that needs the affine model is the CLI's own (no plugin involved): in-process
    r = CliRunner().invoke(app, ["run", "plant=control_affine", "scenario=none", "controller=nominal_mpc",
                                 f"hydra.run.dir={tmp_path / 'refused'}"])
    assert r.exit_code == 2 and "needs an affine-in-theta linear model" in r.output, r.output
    assert not (tmp_path / "refused").exists()


def test_hypercube_needs_equal_prior_widths_and_box_runs(proj):
    three = [a for a in THREE if not a.startswith("plant.prior_upper")] + ["plant.prior_upper=[1,1,2]"]
    r = CliRunner().invoke(app, ["run", *three, "controller=lambda_tube", "uncertainty.shape=hypercube",
                                 "runner.steps=5"])
    assert r.exit_code == 2 and "uncertainty.shape: the hypercube set needs a prior with equal widths" in r.output
    for shape in ("box", "auto"):  # auto (the default) resolves to the box for unequal widths
        r = CliRunner().invoke(app, ["run", *three, "controller=lambda_tube", f"uncertainty.shape={shape}",
                                     "runner.steps=5", "logging.rerun=false", "logging.print_summary=false"])
        assert r.exit_code == 0, r.output


def test_extra_constraint_rows_without_input_terms(proj):
    """F rows with no G and two inputs: explicit zeros in the assembled matrices must not break the QP maps."""
    r = CliRunner().invoke(app, ["run", "plant=linear", "scenario=none", "controller=nominal_mpc",
                                 "plant.B0=[[0,0],[0.1,0.05]]", "plant.B=[[[0,0],[0.05,0]]]", "plant.u_max=[1,1]",
                                 "plant.F=[[0.3,0.3]]", "plant.cost.R=[1,1]", "runner.steps=10",
                                 "logging.rerun=false", "logging.print_summary=false"])
    assert r.exit_code == 0, r.output
    s = json.loads(next(proj.glob("runs/2*/*/summary.json")).read_text())
    assert s["violations"] == 0 and s["infeasible"] == 0


HOLD_LAST = '''
from __future__ import annotations

from typing import Literal

import numpy as np

from ..core.contracts import BuildContext, ControlProblem, Decision
from ..core.schema import Model


class HoldLastCfg(Model):
    name: Literal["hold_last"] = "hold_last"
    description: str = ""
    gain: float = 0.5


class HoldLast:
    name = "hold_last"
    Config = HoldLastCfg

    @classmethod
    def build(cls, problem: ControlProblem, cfg: HoldLastCfg, ctx: BuildContext):
        return cls(problem, cfg)

    def __init__(self, problem, cfg):
        self.problem, self.gain = problem, cfg.gain
        self.uss = problem.model.steady_input(0.5 * (problem.theta_lo + problem.theta_hi), problem.x_ref)

    def reset(self, x0, iteration):
        pass

    def step(self, k, x):
        u = self.uss - self.gain * (x[0] - self.problem.x_ref[0])
        return Decision(u=np.clip(u, *self.problem.u_bounds))

    def end_iteration(self, trace):
        pass
'''


def test_a_builtin_controller_is_two_files(tmp_path):
    """docs/extending.md section 0: a new built-in is its module and its YAML, nothing else (a copy of the package)."""
    import shutil
    root = Path(__file__).resolve().parents[1]
    shutil.copytree(root / "rlc_cli", tmp_path / "rlc_cli", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(root / "conf", tmp_path / "conf")
    shutil.copy(root / "pyproject.toml", tmp_path / "pyproject.toml")
    (tmp_path / "rlc_cli" / "controllers" / "hold_last.py").write_text(HOLD_LAST)
    yaml = 'name: hold_last\ndescription: "a toy"\n'  # no gain: the class's default, still overridable below
    (tmp_path / "conf" / "controller" / "hold_last.yaml").write_text(yaml)
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    env.pop("RLC_CONF_DIR", None)

    def rlc(*args):
        return subprocess.run([sys.executable, "-m", "rlc_cli.cli", *args], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=300)
    out = rlc("run", "controller=hold_last", "runner.steps=20", "logging.rerun=false", "controller.gain=2.0",
              f"hydra.run.dir={tmp_path / 'run'}", f"runner.cache_dir={tmp_path / 'cache'}")
    assert out.returncode == 0, out.stderr[-2000:]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["controller"] == "hold_last" and summary["steps"] == 20
    assert "gain: 2.0" in (tmp_path / "run" / ".hydra" / "config.yaml").read_text()
    bad = rlc("run", "controller=hold_last", "controller.gain=abc", f"hydra.run.dir={tmp_path / 'bad'}")
    assert bad.returncode == 2 and "controller.gain" in bad.stderr + bad.stdout
    assert not (tmp_path / "bad").exists()


def _two_file_blocks(doc: str) -> dict[str, str]:
    """path -> text of every fenced block of docs/extending.md whose first line names its file, `# PATH  (file i
    of 2)`: the files of the page's two-file walks, exactly as the page writes them."""
    import re
    return {m["path"]: m["body"] for m in re.finditer(
        r"```(?:python|yaml)\n(?P<body># (?P<path>[\w/.]+)  \(file [12] of 2\).*?\n)```", doc, flags=re.S)}


def test_the_two_file_walks_of_this_page_fly(tmp_path):
    """docs/extending.md 0.1 and 0.2, walked for real (issue 29 item 6): a tube method (centre_tube, the lambda tube
    with theta_hat the centre of Theta_k) and a plant with a learned parameter (sliding_mass, theta = 1/m), two files
    each, taken from the page, added to a copy of the package, and flown together in one sweep with lambda_tube."""
    import shutil

    import pandas as pd
    root = Path(__file__).resolve().parents[1]
    files = _two_file_blocks((root / "docs" / "extending.md").read_text())
    walk = {"rlc_cli/controllers/centre_tube.py", "conf/controller/centre_tube.yaml", "rlc_cli/plants/sliding_mass.py",
            "conf/plant/sliding_mass.yaml"}
    assert walk <= set(files), sorted(files)
    shutil.copytree(root / "rlc_cli", tmp_path / "rlc_cli", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(root / "conf", tmp_path / "conf")
    shutil.copy(root / "pyproject.toml", tmp_path / "pyproject.toml")
    for path in walk:
        assert not (tmp_path / path).exists()  # new files, nothing else is touched
        (tmp_path / path).write_text(files[path])
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    env.pop("RLC_CONF_DIR", None)
    out = subprocess.run([sys.executable, "-m", "rlc_cli.cli", "run", "-m", "plant=sliding_mass",
                          "controller=centre_tube,lambda_tube", "scenario=none", "runner.steps=60",
                          "logging.rerun=false", f"hydra.sweep.dir={tmp_path / 'sweep'}",
                          f"runner.cache_dir={tmp_path / 'cache'}"], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    for d in sorted((tmp_path / "sweep").glob("*_controller=*")):
        summary = json.loads((d / "summary.json").read_text())
        steps = pd.read_parquet(d / "steps")
        meta = json.loads((d / "meta.json").read_text())
        assert meta["status"] == "COMPLETED" and summary["violations"] == 0 and len(steps) == 60
        lo, hi, th = steps["theta_lo_inv_mass"], steps["theta_hi_inv_mass"], steps["theta_true_inv_mass"]
        assert (th == 0.8).all() and ((lo <= th) & (th <= hi)).all() and steps["in_set"].all()
        assert hi.iloc[-1] - lo.iloc[-1] < 0.1 * (1.25 - 0.5)  # learned: Theta_k at least ten times narrower
        centre = np.allclose(steps["theta_hat_inv_mass"], 0.5 * (lo + hi), rtol=0, atol=1e-12)
        assert centre == (summary["controller"] == "centre_tube")  # the one hook it overrides, and only there
