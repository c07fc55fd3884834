"""`rlc new controller|plant NAME [--dir PKG]`: a working skeleton in the user's package.

Writes PKG/NAME.py (the class behind the protocol, with a docstring template for the math and a pydantic Config),
PKG/conf/<group>/PKG/NAME.yaml (so `rlc run controller=PKG/NAME` finds it), PKG/tests/test_NAME.py (runs it closed
loop for a few steps) and, if missing, PKG/__init__.py (exporting CONF_DIR) and a pyproject.toml beside PKG that
declares the `rlc_cli.plugins` entry point (so `pip install -e .` makes the configs visible to rlc); never outside
the directory named (with `--dir .` the place beside PKG is the parent: no pyproject.toml then, `project_dir`).
"""

from __future__ import annotations

import keyword
import re
from pathlib import Path

CONTROLLER = '''"""{title}: <one line: the method and where it comes from (paper, section)>.

The math, with the source's equation numbers (replace this template):

    u_k = K (x_k - x_ref) + u_ss(th_c),    K from the DARE of (A(th_c), B(th_c), Q, R),  th_c = centre of Theta_0

rlc calls `reset(x0, iteration)` before every iteration, `step(k, x)` at every step (return the input and an info
dict: what you put there reaches the parquet log and the recording, see rlc's docs/extending.md) and
`end_iteration(trace)` after every iteration (learning between iterations goes there). The controller never sees
the true parameter: `problem` is what the plant lets it know.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.linalg import solve_discrete_are

from rlc_cli.core.contracts import ControlProblem, Decision, IterationTrace, StepInfo


class {cls}:
    name = "{name}"

    class Config(BaseModel):
        """The yaml's keys, validated before anything runs (a bad value exits rlc with code 2 naming the key)."""

        model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
        name: str = "{name}"
        description: str = ""
        gain_scale: float = Field(1.0, gt=0, le=2)

    def __init__(self, problem: ControlProblem, cfg: "{cls}.Config"):
        self.problem, self.cfg = problem, cfg
        mod = problem.model
        self.theta = 0.5 * (problem.theta_lo + problem.theta_hi)
        A, B = mod.A_of(self.theta), mod.B_of(self.theta)
        P = solve_discrete_are(A, B, problem.Q, problem.R)
        self.K = -cfg.gain_scale * np.linalg.solve(problem.R + B.T @ P @ B, B.T @ P @ A)
        self.u_ss = mod.steady_input(self.theta, problem.x_ref)

    def reset(self, x0: np.ndarray, iteration: int) -> None:
        return None

    def step(self, k: int, x: np.ndarray) -> Decision:
        u = np.clip(self.K @ (x - self.problem.x_ref) + self.u_ss, *self.problem.u_bounds)
        return Decision(u=u, info=StepInfo(status="explicit", theta_hat=self.theta,
                                           theta_lo=self.problem.theta_lo, theta_hi=self.problem.theta_hi))

    def end_iteration(self, trace: IterationTrace) -> None:
        return None
'''

PLANT = '''"""{title}: <one line: the physical system>.

The truth and the model the controller may know (replace this template):

    x = (position, velocity),  x+ = A x + th B_1 u + w,   th = an unknown input gain,  |w_i| <= w_max_i

rlc calls `problem()` once (the model, Theta_0, W and the constraints F x + G u <= f), `initial_state()` at every
iteration, `theta_true(t)` for the audit, and `simulate(x, u, t, rng)` at every step (return x_next and the
disturbance that acted). `saturate(u)` is what the actuator does to a command.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from rlc_cli.core.contracts import ControlProblem
from rlc_cli.core.models import AffineModel, Constraints
from rlc_cli.core.polytope import Polytope


class {cls}:
    name = "{name}"

    class Config(BaseModel):
        """The yaml's keys, validated before anything runs (a bad value exits rlc with code 2 naming the key)."""

        model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
        name: str = "{name}"
        description: str = ""
        dt: float = Field(0.1, gt=0)
        gain: float = Field(1.0, gt=0)            # true input gain th*
        gain_prior: tuple[float, float] = (0.5, 1.5)
        w_max: float = Field(0.005, ge=0)
        x_max: tuple[float, float] = (2.0, 2.0)
        u_max: float = Field(2.0, gt=0)
        x0: tuple[float, float] = (1.0, 0.0)

    def __init__(self, cfg: "{cls}.Config", scenario=None):
        self.cfg, self.scenario = cfg, scenario
        dt = cfg.dt
        self.model = AffineModel(A0=np.array([[1.0, dt], [0.0, 1.0]]), B0=np.zeros((2, 1)), E0=np.zeros(2),
                                 A=np.zeros((1, 2, 2)), B=np.array([[[dt ** 2 / 2], [dt]]]), E=np.zeros((1, 2)),
                                 state_names=("position", "velocity"), input_names=("force",),
                                 param_names=("gain",), dt=dt,
                                 units={{"position": "m", "velocity": "m/s", "force": "N", "gain": "1/kg"}})
        xm, um = np.asarray(cfg.x_max, float), cfg.u_max
        F = np.vstack([np.eye(2), -np.eye(2), np.zeros((2, 2))])
        G = np.vstack([np.zeros((4, 1)), [[1.0]], [[-1.0]]])
        f = np.concatenate([xm, xm, [um, um]])
        self.constraints = Constraints(F, G, f, scale=np.concatenate([2 * xm, 2 * xm, [2 * um, 2 * um]]))
        self.W = Polytope.box(-cfg.w_max * np.ones(2), cfg.w_max * np.ones(2))

    def problem(self) -> ControlProblem:
        xm = np.asarray(self.cfg.x_max, float)
        return ControlProblem(model=self.model, constraints=self.constraints,
                              theta_lo=np.array([self.cfg.gain_prior[0]]), theta_hi=np.array([self.cfg.gain_prior[1]]),
                              W=self.W, x_ref=np.zeros(2), x_bounds=(-xm, xm),
                              u_bounds=(np.array([-self.cfg.u_max]), np.array([self.cfg.u_max])),
                              Q=np.eye(2), R=np.eye(1))

    def initial_state(self) -> np.ndarray:
        return np.array(self.cfg.x0, float)

    def theta_true(self, t: float) -> np.ndarray:
        return np.array([self.cfg.gain])

    def saturate(self, u) -> np.ndarray:
        return np.clip(np.asarray(u, float), -self.cfg.u_max, self.cfg.u_max)

    def simulate(self, x, u, t: float, rng) -> tuple[np.ndarray, np.ndarray]:
        w = rng.uniform(-self.cfg.w_max, self.cfg.w_max, size=2)
        return self.model.step(x, self.saturate(u), self.theta_true(t)) + w, w
'''

YAML = '''_target_: {pkg}.{name}.{cls}
name: {name}
description: "{title} (from `rlc new`; describe it in one line)"
{extra}'''

TEST = '''"""Runs `{name}` closed loop for a few steps through rlc (created by `rlc new`)."""
from pathlib import Path

from rlc_cli.compose import compose_config
from rlc_cli.runner import run_experiment

PKG_ROOT = Path(__file__).resolve().parents[2]
CONF = Path(__file__).resolve().parents[1] / "conf"


def test_{name}_closed_loop(tmp_path, monkeypatch):
    monkeypatch.setenv("RLC_CONFIG_PATH", str(CONF))
    monkeypatch.syspath_prepend(str(PKG_ROOT))
    rc = compose_config([{overrides}, "runner.steps=20", "logging.rerun=false",
                         f"runner.cache_dir={{tmp_path / 'cache'}}"])
    rows = []
    summary = run_experiment(rc, tmp_path / "run", quiet=True, trace=rows)
    assert len(rows) == 20
    assert summary["violations"] == 0
    assert all(r["in_set"] for r in rows)
'''

INIT = '''"""{pkg}: rlc plugins (created by `rlc new`)."""
from pathlib import Path

CONF_DIR = Path(__file__).resolve().parent / "conf"  # the rlc_cli.plugins entry point points here
'''

PYPROJECT = '''[build-system]
requires = ["setuptools>=68"]
build-backend = "setuptools.build_meta"

[project]
name = "{pkg}"
version = "0.1.0"
dependencies = ["rlc-cli"]

[project.entry-points."rlc_cli.plugins"]
{pkg} = "{pkg}:CONF_DIR"

[tool.setuptools.packages.find]
include = ["{pkg}*"]

[tool.setuptools.package-data]
{pkg} = ["conf/**/*.yaml"]
'''


def _class_name(name: str) -> str:
    return "".join(p.capitalize() for p in name.split("_"))


def project_dir(pkg_dir: Path) -> Path | None:
    """Where the package's pyproject.toml goes: beside the package directory, unless the package directory is the
    current directory or one above it (`--dir .`): its parent is then outside anything the user named, and
    nothing is written there (None)."""
    pkg_dir, cwd = Path(pkg_dir).resolve(), Path.cwd().resolve()
    if cwd == pkg_dir or pkg_dir in cwd.parents:
        return None
    return pkg_dir.parent


def scaffold(kind: str, name: str, pkg_dir: Path, force: bool = False) -> list[Path]:
    if kind not in ("controller", "plant"):
        raise ValueError(f"kind must be controller or plant, got {kind!r}")
    if not re.fullmatch(r"[a-z_][a-z0-9_]*", name) or keyword.iskeyword(name):
        raise ValueError(f"NAME must be a lower-case Python identifier, got {name!r}")
    pkg_dir = Path(pkg_dir).resolve()
    pkg = pkg_dir.name
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", pkg):
        raise ValueError(f"--dir must name a Python package directory, got {pkg!r}")
    cls, title = _class_name(name), name.replace("_", " ").capitalize()
    files = {
        pkg_dir / f"{name}.py": (CONTROLLER if kind == "controller" else PLANT).format(title=title, cls=cls,
                                                                                        name=name),
        pkg_dir / "conf" / kind / pkg / f"{name}.yaml": YAML.format(
            pkg=pkg, name=name, cls=cls, title=title, extra="gain_scale: 1.0\n" if kind == "controller" else
            "dt: 0.1\ngain: 1.0\ngain_prior: [0.5, 1.5]\nw_max: 0.005\nx_max: [2.0, 2.0]\nu_max: 2.0\n"
            "x0: [1.0, 0.0]\n"),
        pkg_dir / "tests" / f"test_{name}.py": TEST.format(
            name=name, overrides=(f'"controller={pkg}/{name}"' if kind == "controller"
                                  else f'"plant={pkg}/{name}", "controller=nominal_mpc", "scenario=none"')),
    }
    existing = [p for p in files if p.exists()]
    if existing and not force:
        raise FileExistsError(f"{existing[0]} exists (use --force to overwrite)")
    optional = {pkg_dir / "__init__.py": INIT.format(pkg=pkg)}
    if (project := project_dir(pkg_dir)) is not None:
        optional[project / "pyproject.toml"] = PYPROJECT.format(pkg=pkg)
    written, created, made = [], [], []
    try:
        for path, text in {**files, **{p: t for p, t in optional.items() if not p.exists()}}.items():
            made += _make_dirs(path.parent)
            new = not path.exists()
            path.write_text(text)
            written.append(path)
            created += [path] if new else []
    except OSError:  # a read-only or missing directory, a name too long: leave nothing half-written behind
        for path in created:
            path.unlink(missing_ok=True)
        for d in reversed(made):
            try:
                d.rmdir()
            except OSError:
                pass
        raise
    return written


def _make_dirs(d: Path) -> list[Path]:
    """Create `d` and its missing parents; returns those it created, outermost first. If one cannot be created, the
    ones created before it are removed again and the OSError (naming the one that failed) propagates."""
    missing = []
    p = d
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    missing.reverse()
    made = []
    try:
        for m in missing:
            m.mkdir()
            made.append(m)
    except OSError:
        for m in reversed(made):
            try:
                m.rmdir()
            except OSError:
                pass
        raise
    return made
