"""The imperative shell of one run: validate -> build -> iterations x steps -> sinks -> summary.

`hydra_entry` is the `@hydra.main` task (the CLI rewrites argv and calls it); `run_experiment` does the work from a
validated `RunConfig` and a run directory, so tests and benchmarks can call it without Hydra.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import traceback
import uuid
from dataclasses import dataclass
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf

from .config import RunConfig, validate
from .core.contracts import ControlProblem, IterationTrace
from .core.design import TubeDesign, block_design, design_hash, design_tube

PACKAGES = ("rlc-cli", "numpy", "scipy", "cvxpy", "piqp", "clarabel", "hydra-core", "omegaconf", "pydantic",
            "pyarrow", "pandas", "rerun-sdk", "typer", "casadi")
DESIGN_VERSION = "4"
MAX_TRIALS = 1000  # experiments one iteration may ask for (SQP-ILC restoration line search: <= 51)



def dir_suffix(overrides: str, limit: int = 120) -> str:
    """Run directory names: "<time>_<overrides>", just "<time>" without overrides. "/" (nested groups, paths)
    becomes "-"; names past `limit` characters are cut and end in a hash of the whole (filenames stop at 255 bytes;
    the full overrides are in .hydra/overrides.yaml and meta.json)."""
    if not overrides:
        return ""
    s = str(overrides).replace("/", "-")
    if len(s) > limit:
        import hashlib
        s = s[:limit - 10] + "--" + hashlib.sha1(s.encode()).hexdigest()[:8]
    return f"_{s}"


if not OmegaConf.has_resolver("rlc_suffix"):
    OmegaConf.register_new_resolver("rlc_suffix", dir_suffix)


# ---------------------------------------------------------------------------------------------- helpers
def _finite(o):
    """inf/nan are not JSON: written as null."""
    if isinstance(o, float) and not np.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")  # unique: parallel writers
    with open(tmp, "w") as fh:
        json.dump(_finite(json.loads(json.dumps(data, default=_json_default))), fh, indent=2, allow_nan=False)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_meta(path: Path, meta: dict) -> None:
    """meta.json, atomically; tags added meanwhile by `rlc tag` (another process) are kept."""
    try:
        on_disk = json.loads(Path(path).read_text()).get("tags", [])
    except (OSError, ValueError):
        on_disk = []
    meta["tags"] = sorted(set(meta.get("tags", [])) | set(on_disk))
    _write_json(path, meta)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)


def _git(*args: str) -> str | None:
    src = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", *args], cwd=src, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def _versions() -> dict:
    res = {}
    for p in PACKAGES:
        try:
            res[p] = version(p)
        except PackageNotFoundError:
            res[p] = None
    return res


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


# ---------------------------------------------------------------------------------------------- build
def build_plant(rc: RunConfig):
    from .config import PluginCfg, load_target
    from .plants.linear import LinearPlant
    from .plants.quadrotor_altitude import QuadrotorAltitude
    from .scenarios.mass_drop import MassDrop
    from .scenarios.none import NoScenario
    from .scenarios.power_loss import PowerLoss
    from .scenarios.rotor_failure import RotorFailure
    from .scenarios.wind import Wind
    scenario = {"mass_drop": MassDrop, "none": NoScenario, "wind": Wind, "rotor_failure": RotorFailure,
                "power_loss": PowerLoss}[rc.scenario.name](rc.scenario)
    if isinstance(rc.plant, PluginCfg):
        return load_target(rc.plant.target)(rc.plant.settings(), scenario), scenario
    if rc.plant.name == "control_affine":
        from .plants.control_affine import ControlAffinePlant
        return ControlAffinePlant(rc.plant, scenario, prior=rc.uncertainty.prior.box() or rc.plant.default_prior()), \
            scenario
    if rc.plant.name == "quadrotor":
        from .plants.quadrotor_direct import QuadrotorDirect
        return QuadrotorDirect(rc.plant, scenario), scenario
    if rc.plant.name == "quadrotor_decoupled":
        from .plants.quadrotor_decoupled import QuadrotorDecoupled
        return QuadrotorDecoupled(rc.plant, scenario), scenario
    if rc.plant.name == "mass_spring_damper":
        from .plants.mass_spring import MassSpringDamper
        c = rc.plant
        return MassSpringDamper(c.n_samples, c.u_max, c.tau_max, [tuple(w) for w in c.waypoints], c.band), scenario
    if rc.plant.name == "cart_pendulum":
        from .plants.cart_pendulum import CartPendulum
        return CartPendulum(rc.plant, scenario), scenario
    if rc.plant.name == "brake":
        from .plants.brake import BrakePlant
        return BrakePlant(rc.plant, scenario), scenario
    if rc.plant.name == "linear":
        return LinearPlant(rc.plant, scenario, prior=rc.uncertainty.prior.box() or rc.plant.default_prior()), scenario
    return QuadrotorAltitude(rc.plant, scenario), scenario


def control_problem(rc: RunConfig, plant) -> ControlProblem:
    pr = plant.problem()
    prior = getattr(rc.uncertainty, "prior", None)
    box = prior.box() if prior is not None else None
    if box is not None:
        pr = ControlProblem(**{**pr.__dict__, "theta_lo": np.asarray(box[0], float),
                               "theta_hi": np.asarray(box[1], float)})
    n, m = pr.model.n, pr.model.m
    if pr.Q is None or pr.R is None:
        pr = ControlProblem(**{**pr.__dict__, "Q": np.eye(n) if pr.Q is None else pr.Q,
                               "R": np.eye(m) if pr.R is None else pr.R})
    return pr


def _weights(rc: RunConfig, problem: ControlProblem):
    c = rc.controller
    to = lambda v: np.diag(v) if np.ndim(v) == 1 else np.asarray(v, float)  # noqa: E731
    Q = to(c.Q) if getattr(c, "Q", None) is not None else problem.Q
    R = to(c.R) if getattr(c, "R", None) is not None else problem.R
    return Q, R


def _problem_payload(problem: ControlProblem) -> dict:
    """Everything numeric an offline design depends on (the cache key)."""
    mod, cons = problem.model, problem.constraints
    return {"A0": mod.A0, "A": mod.A, "B0": mod.B0, "B": mod.B, "E0": mod.E0, "E": mod.E, "dt": mod.dt,
            "F": cons.F, "G": cons.G, "f": cons.f, "W_H": problem.W.H, "W_h": problem.W.h, "x_ref": problem.x_ref,
            "theta_lo": problem.theta_lo, "theta_hi": problem.theta_hi}


def tube_design(rc: RunConfig, problem: ControlProblem, cache_dir: Path | None,
                pending: dict | None = None, plant=None) -> tuple[TubeDesign, str, bool]:
    """Offline design for a tube controller, cached by a hash of plant + uncertainty + method config. With
    `pending` (a dict), a new design is not written but stored there (path -> json) for the caller to write."""
    c = rc.controller
    Q, R = _weights(rc, problem)
    blocks = block_spec(rc, plant)
    payload = {"v": DESIGN_VERSION, "problem": _problem_payload(problem), "Q": Q, "R": R, "lam": c.lam,
               "sdp_rate": c.sdp_rate, "max_facets": c.max_facets}
    if blocks is not None:
        payload["block"] = {"pole": c.block_pole, "spec": blocks}
    key = design_hash(payload)
    path = cache_dir / f"design-{key}.json" if cache_dir is not None else None
    if pending is not None and path is not None and str(path) in pending:
        return TubeDesign.from_json(pending[str(path)]), key, True
    if path is not None and path.is_file():
        try:
            return TubeDesign.from_json(json.loads(path.read_text())), key, True
        except (ValueError, TypeError, KeyError):
            pass
    from .core.design import DesignError
    widths = problem.theta_hi - problem.theta_lo
    th_d = 0.5 * (problem.theta_lo + problem.theta_hi)

    def one(lam, rate):
        K = P = H_x = None
        if blocks is not None:
            K, P, H_x = block_design(problem.model, problem.constraints, problem.theta_vertices, problem.x_ref, th_d,
                                     blocks[0], blocks[1], Q, R, lam, c.block_pole, blocks[2], problem.x_bounds,
                                     problem.u_bounds, max_facets=c.max_facets)
        try:
            return design_tube(problem.model, problem.constraints, problem.theta_vertices, problem.W, Q, R,
                               problem.x_ref, th_d, lam, float(np.max(widths)), max_facets=c.max_facets,
                               sdp_rate=rate, K=K, P=P, H_x=H_x, eta_widths=widths)
        except DesignError as e:
            if blocks is None or "contracts only" not in str(e):
                raise
            raise DesignError(f"{e}; block design: theta couples the plant's blocks, which a product X0 does not "
                              f"absorb{getattr(plant, 'block_coupling_hint', '')}") from None
    if c.lam == "auto" and blocks is not None:
        d = auto_lambda(one, False, BLOCK_LAMBDAS)
    elif c.lam == "auto":
        d = auto_lambda(one, c.sdp_rate is not None)
    else:
        d = one(c.lam, c.sdp_rate)
    if path is not None and pending is not None:
        pending[str(path)] = json.loads(json.dumps(d.to_json(), default=_json_default))
    elif path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        _write_json(path, d.to_json())
    return d, key, False


def write_pending(pending: dict) -> None:
    """Write designs computed during validation (after every job validated: a failed command writes nothing)."""
    for path, data in pending.items():
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        _write_json(p, data)


def preflight(rc: RunConfig, pending: dict | None = None) -> list[str]:
    """Checks that need the built plant (run by `rlc run` before Hydra creates any directory): the parameter
    dimensions, theta*(0) in Theta_0 (plugin plants too), and for tube controllers the offline design (SDP, X0),
    which is then cached for the run. Raises ConfigError naming the part that fails; returns warnings (a tube that
    cannot be feasible near the reference at the prior: in a comparison sweep that is a result, not an error)."""
    warnings: list[str] = []
    from .config import TUBE_CONTROLLERS, ConfigError
    from .core.design import DesignError
    try:
        plant, _ = build_plant(rc)
        problem = control_problem(rc, plant)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"invalid config:\n  plant: {e}") from None
    p = problem.model.p
    if problem.theta_lo is None or problem.theta_lo.shape != (p,) or problem.theta_hi.shape != (p,):
        raise ConfigError(f"invalid config:\n  uncertainty.prior: Theta_0 needs {p} bounds per side for "
                          f"{rc.plant.name}")
    from .core.models import AffineModel
    builtin_linear = {"nominal_mpc", "lambda_tube", "robust_tube", "homothetic_tube", "efficient_homothetic",
                      "flexible_tube"}
    if not isinstance(problem.model, AffineModel) and rc.controller.name in builtin_linear and \
            not hasattr(rc.controller, "target"):
        raise ConfigError(f"invalid config:\n  controller: {rc.controller.name} needs an affine-in-theta linear model; "
                          f"the {rc.plant.name} plant gives x+ = x + F(x,u) + G(x,u) theta (use a controller for "
                          "control-affine models, e.g. a plugin)")
    widths = problem.theta_hi - problem.theta_lo
    if rc.controller.name in TUBE_CONTROLLERS and set_shape(rc, problem) == "hypercube" and \
            not np.allclose(widths, widths[0], rtol=1e-9):
        raise ConfigError("invalid config:\n  uncertainty.shape: the hypercube set needs a prior with equal widths "
                          f"(got {np.round(widths, 6).tolist()}): the tube design holds on Theta_0 only; use "
                          "uncertainty.shape=box")
    th = plant.theta_true(0.0)
    if np.any(th < problem.theta_lo) or np.any(th > problem.theta_hi):
        raise ConfigError(f"invalid config:\n  uncertainty.prior: Theta_0 does not contain the true theta "
                          f"{np.round(th, 6).tolist()}")
    # the homothetic family (HT, EHT with either beta, FT) is built on the enumerated vertices of X0
    needs_vertices = rc.controller.name in ("homothetic_tube", "efficient_homothetic", "flexible_tube")
    if needs_vertices and problem.model.n > 4:
        raise ConfigError(f"invalid config:\n  controller: {rc.controller.name} needs the vertices of X0, "
                          f"enumerated for n <= 4 states only (this model has {problem.model.n}: in 12 dimensions the "
                          "vertex count explodes, spec B.2); use lambda_tube or robust_tube")
    if rc.controller.name in TUBE_CONTROLLERS and rc.plant.name == "quadrotor" and rc.controller.lam == "auto" \
            and getattr(rc.controller, "design", "sdp") == "sdp":
        raise ConfigError(
            "invalid config:\n  controller.lam: the SDP tube designs on the 12-state direct model are intractable "
            "(measured: lambda = 0.9 gives a 70-facet X0 but w_bar = 0.36 and a stationary tube of 37 >> a_f = 0.83; "
            "lambda <= 0.8 or >= 0.95 needs more than 200-400 facets), so lam=auto, which tries six rates, is "
            "refused; use controller.design=block (the default), give one controller.lam to try it (bounded to "
            "60 s), or fly plant=quadrotor_decoupled")
    if rc.controller.name in TUBE_CONTROLLERS:
        try:
            block_spec(rc, plant)
        except ValueError as e:
            raise ConfigError(f"invalid config:\n  {e}") from None
    if rc.controller.name in TUBE_CONTROLLERS and not hasattr(rc.controller, "target"):
        cache = Path(rc.runner.cache_dir) if rc.runner.cache_dir else None
        try:
            d, _, _ = tube_design(rc, problem, cache, pending, plant)
        except (DesignError, RuntimeError) as e:
            hint = " (an LP failed numerically: check the scaling of the constraint bounds)" \
                if "LP failed" in str(e) else ""
            raise ConfigError(f"invalid config:\n  plant: the prestabilising/tube design for {rc.controller.name} "
                              f"is infeasible: {e}{hint}") from None
        if not d.s_stationary < d.a_f:
            tip = "controller.lam=auto" if rc.controller.lam != "auto" else "a smaller W or prior, or wider bounds"
            when = ("until learning shrinks the set" if rc.controller.adapt else
                    "at any step near the reference (no learning: fallback inputs throughout)")
            warnings.append(f"controller.lam: the stationary tube {d.s_stationary:.3g} does not fit the terminal set "
                            f"(a_f = {d.a_f:.3g}) at the prior: {rc.controller.name} is infeasible {when}; the run "
                            f"goes on and counts its infeasible QPs (try {tip})")
    if rc.controller.name == "nominal_mpc" and not hasattr(rc.controller, "target"):
        try:
            build_controller(rc, plant, problem, None)
        except (np.linalg.LinAlgError, ValueError) as e:
            raise ConfigError(f"invalid config:\n  plant: nominal_mpc cannot be built for this model "
                              f"({type(e).__name__}: {e}); is (A, B) stabilisable at the nominal theta?") from None
    return warnings


def set_shape(rc: RunConfig, problem: ControlProblem) -> str:
    """uncertainty.shape, with auto resolved: the hypercube (one width, Köhler's) if Theta_0 has equal widths, else
    the box (one width per parameter)."""
    shape = rc.uncertainty.shape
    if shape != "auto":
        return shape
    w = problem.theta_hi - problem.theta_lo
    return "hypercube" if np.allclose(w, w[0], rtol=1e-9) else "box"


AUTO_LAMBDAS = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95)
BLOCK_LAMBDAS = (0.8, 0.9)  # the block design's candidates (below 0.8 the 4-state blocks need > 200 facets)


def block_spec(rc: RunConfig, plant):
    """(blocks, T, shares) for `core.design.block_design` when the controller's design is block (or auto and the
    plant declares `design_blocks`), else None."""
    c = rc.controller
    mode = getattr(c, "design", "sdp")
    if mode == "sdp" or not hasattr(plant, "design_blocks"):
        if mode == "block":
            raise ValueError(f"controller.design: block needs a plant that declares its decoupled blocks "
                             f"({rc.plant.name} does not)")
        return None
    blocks, T, shares = plant.design_blocks()
    if c.block_shares is not None:
        if len(c.block_shares) != len(blocks):
            raise ValueError(f"controller.block_shares: {len(blocks)} values needed (one per block), got "
                             f"{len(c.block_shares)}")
        shares = tuple(c.block_shares)
    return blocks, T, shares


def auto_lambda(design_fn, with_rate: bool, candidates=AUTO_LAMBDAS) -> TubeDesign:
    """`controller.lam=auto`: the contraction rate (from AUTO_LAMBDAS, SDP rate 0.95 lambda) whose design has the
    smallest stationary tube relative to the terminal scaling, s_inf / a_f (feasibility near the reference needs
    s_inf < a_f). Designs that fail are skipped; if all fail, the last error is raised."""
    from .core.design import DesignError
    best, err = None, None
    for lam in candidates:
        try:
            d = design_fn(lam, 0.95 * lam if with_rate else None)
        except (DesignError, RuntimeError) as e:  # RuntimeError: an LP of the design failed numerically
            err = e
            continue
        if not np.isfinite(d.s_stationary):
            continue
        if best is None or d.s_stationary / d.a_f < best.s_stationary / best.a_f:
            best = d
    if best is None:
        raise DesignError(f"lam=auto: no contraction rate in {candidates} gives a valid design (last: {err})")
    return best


@dataclass
class _CtlCfg:
    """The controller config as the controller classes read it (weights resolved, solver flattened)."""

    horizon: int
    Q: np.ndarray
    R: np.ndarray
    solver_eps: float
    solver_max_iter: int
    carry_over: bool
    adapt: bool = True
    mu: float | None = None
    mu_policy: str = "enforce"
    rowwise: bool = False
    rho_mode: str = "min"
    set_shape: str = "hypercube"
    on_breach: str = "reinflate"
    breach_window: int = 1
    hover_input: str = "rigorous"
    qp_form: str = "auto"
    beta: str = "online"
    form: str = "vertex"
    cost: str = "quadratic"
    reading: str = "split"


def build_controller(rc: RunConfig, plant, problem: ControlProblem, cache_dir: Path | None):
    from .config import PluginCfg, load_target
    from .controllers.lambda_tube import LambdaTube
    from .controllers.nominal_mpc import NominalMPC
    from .controllers.robust_tube import RobustTube
    c = rc.controller
    if isinstance(c, PluginCfg):
        return load_target(c.target)(problem, c.settings()), None, {}
    if c.name == "sqp_ilc":
        from .controllers.sqp_ilc import SQPILC, SQPILCConfig
        pc = rc.plant
        x0 = np.concatenate([np.zeros(pc.n_samples), np.full(pc.n_samples, pc.T0 / pc.n_samples)])
        cfg = SQPILCConfig(**c.model_dump())
        return SQPILC(plant.model_matrices(), plant.restoration_point(), x0, cfg, n_samples=pc.n_samples,
                      u_max=pc.u_max, tau_max=pc.tau_max, waypoints=[tuple(w) for w in pc.waypoints],
                      band=pc.band), None, {}
    if c.name in ("raeilc", "adaptive_mpc_shrinking"):
        from types import SimpleNamespace
        from .controllers.adaptive_mpc_shrinking import AdaptiveMPCShrinking
        from .controllers.raeilc import RAEILC, tube_constants
        from .plants.cart_pendulum import theta_lipschitz
        pc, u = rc.plant, rc.uncertainty
        consts = tube_constants(c.rho, c.lmi_region, pc.p_dot_max, pc.u_max, pc.noise, c.lmi_input_weight)
        L_theta = u.L_theta if u.L_theta is not None else theta_lipschitz(pc.p_dot_max, a=pc.drag_a, b=pc.drag_b,
                                                                          eps=pc.drag_eps, base=pc.drag_base)
        unc = SimpleNamespace(n_cells=u.n_cells, K_omega=u.K_omega, beta=u.beta, noise=pc.noise,
                              centre=pc.prior_centre, radius=pc.prior_radius, interpolation=u.interpolation,
                              centre_mode=u.centre_mode, propagate=u.propagate)
        if c.name == "raeilc":
            ctl = RAEILC(problem, c, unc, consts, rc.runner.steps, L_theta)
        else:
            ctl = AdaptiveMPCShrinking(problem, c, unc, consts, rc.runner.steps, L_theta)
        ctl.design_info = {**consts.to_json(), "L_theta": L_theta, "input_headroom": ctl.headroom}
        return ctl, None, {}
    if c.name in ("raempc", "rempc"):
        from types import SimpleNamespace
        from .controllers.raempc import RAEMPC
        from .controllers.rempc import REMPC
        u = rc.uncertainty
        unc = SimpleNamespace(K_omega=u.K_omega, beta=u.beta, reading=u.reading,
                              centre=rc.plant.prior_centre if u.centre is None else u.centre,
                              radius=rc.plant.prior_radius if u.radius is None else u.radius)
        oracle = plant.schedule if getattr(c, "oracle", False) else None  # a reference run may see the truth
        return (RAEMPC if c.name == "raempc" else REMPC)(problem, c, unc, oracle), None, {}
    Q, R = _weights(rc, problem)
    base = dict(horizon=c.horizon, Q=Q, R=R, solver_eps=c.solver.eps, solver_max_iter=c.solver.max_iter,
                carry_over=c.carry_over)
    if c.name == "nominal_mpc":
        if c.oracle:
            theta = plant.theta_true(0.0)
        elif c.theta is not None:
            theta = np.asarray(c.theta, float)
        else:
            theta = 0.5 * (problem.theta_lo + problem.theta_hi)
        return NominalMPC(problem, _CtlCfg(**base), theta), None, {}
    design, key, cached = tube_design(rc, problem, cache_dir, plant=plant)
    cfg = _CtlCfg(**base, adapt=c.adapt, mu=rc.uncertainty.lms.mu, mu_policy=rc.uncertainty.lms.policy,
                  rowwise=c.rowwise, rho_mode=c.rho_mode, set_shape=set_shape(rc, problem),
                  on_breach=rc.uncertainty.on_breach, breach_window=rc.uncertainty.breach_window,
                  hover_input=c.hover_input, qp_form=c.qp_form, beta=c.beta, form=c.form, cost=c.cost,
                  reading=c.reading)
    if c.name == "homothetic_tube":
        from .controllers.homothetic_tube import HomotheticTube
        cls = HomotheticTube
    elif c.name == "efficient_homothetic":
        from .controllers.efficient_homothetic import EfficientHomothetic
        cls = EfficientHomothetic
    elif c.name == "flexible_tube":
        from .controllers.flexible_tube import FlexibleTube
        cls = FlexibleTube
    else:
        cls = RobustTube if c.name == "robust_tube" else LambdaTube
    return cls(problem, cfg, design), design, {"hash": key, "cached": cached}


# ---------------------------------------------------------------------------------------------- the loop
def run_experiment(rc: RunConfig, run_dir: Path, hydra_meta: dict | None = None, quiet: bool = False,
                   trace: list | None = None, resume: bool = False) -> dict:
    """One run into `run_dir`. `trace`, if given, receives every per-step row as it is logged (tests).

    `resume=True` finishes an interrupted run in place: iterations whose parquet exists are replayed (simulated
    again without being written, so the controller's learned state is restored, and checked against the files),
    the remaining ones are run and logged, the recording is continued and merged, meta.json says COMPLETED."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    meta_path = run_dir / "meta.json"
    started = time.time()
    dirty = _git("status", "--porcelain")
    prev = json.loads(meta_path.read_text()) if resume and meta_path.is_file() else {}
    run_id = prev.get("run_id") or uuid.uuid4().hex[:16]  # unique across sweeps (also the Rerun recording id)
    meta = {"run_id": run_id, "run_dir": str(run_dir), "status": "RUNNING", "start": prev.get("start", _now()),
            "end": None, "heartbeat": _now(), "seed": rc.seed, "host": socket.gethostname(), "pid": os.getpid(),
            "python": sys.version.split()[0], "argv": prev.get("argv", sys.argv),
            "git": {"commit": _git("rev-parse", "HEAD"), "dirty": bool(dirty) if dirty is not None else None},
            "packages": _versions(), "plant": rc.plant.name, "controller": rc.controller.name,
            "scenario": rc.scenario.name, "uncertainty": rc.uncertainty.name,
            "iterations_planned": rc.runner.iterations, "iterations_done": 0,
            "experiment": rc.experiment.model_dump() if rc.experiment else None, **(hydra_meta or {})}
    for k in ("overrides", "choices", "job_num", "mode", "tags", "experiment"):
        if k in prev and k not in (hydra_meta or {}):
            meta[k] = prev[k]
    if resume:
        meta["resumed"] = [*prev.get("resumed", []), {"at": _now(), "previous_status": prev.get("status"),
                                                      "pid": os.getpid()}]
    write_meta(meta_path, meta)
    sinks = []
    try:
        summary = _loop(rc, run_dir, run_id, meta, meta_path, sinks, quiet, trace, resume)
        meta.update(status="COMPLETED", end=_now(), duration_s=round(time.time() - started, 3))
        write_meta(meta_path, meta)
        return summary
    except KeyboardInterrupt:
        meta.update(status="INTERRUPTED", end=_now(), duration_s=round(time.time() - started, 3))
        write_meta(meta_path, meta)
        raise
    except BaseException as e:
        meta.update(status="FAILED", end=_now(), duration_s=round(time.time() - started, 3),
                    error=f"{type(e).__name__}: {e}", traceback=traceback.format_exc()[-4000:])
        write_meta(meta_path, meta)
        raise
    finally:
        for s in sinks:
            try:
                s.close()
            except Exception:  # noqa: BLE001 - closing must not mask the run's own error
                pass


def _loop(rc: RunConfig, run_dir: Path, run_id: str, meta: dict, meta_path: Path, sinks: list, quiet: bool,
          trace: list | None, resume: bool = False):
    from .analysis.metrics import iteration_summary, run_summary
    from .sinks.parquet import ParquetSink, step_schema
    plant, scenario = build_plant(rc)
    problem = control_problem(rc, plant)
    cache_dir = Path(rc.runner.cache_dir) if rc.runner.cache_dir else None
    t0 = time.perf_counter()
    ctl, design, design_info = build_controller(rc, plant, problem, cache_dir)
    design_s = time.perf_counter() - t0
    if design is not None:
        _write_json(run_dir / "design.json", {**design.to_json(), **design_info, "build_s": round(design_s, 4)})
    elif getattr(ctl, "design_info", None):  # a controller's own offline design (e.g. the ch. 4 LMI)
        _write_json(run_dir / "design.json", {**ctl.design_info, "build_s": round(design_s, 4)})
    mod = problem.model
    sn, un, pn = mod.state_names, mod.input_names, mod.param_names
    project = getattr(plant, "project", None)  # the truth has more states than the controller's model
    measure = getattr(plant, "measure", None)  # the controller sees a (noisy) measurement
    full_sn = tuple(getattr(plant, "full_state_names", sn)) if project is not None else sn
    N = getattr(ctl, "N", None)
    tube_h = N if hasattr(ctl, "tube_rows") else None
    Q, R = problem.Q, problem.R
    extra_cols = _extra_columns(ctl)
    multi_trial = bool(getattr(ctl, "multi_trial", False))
    pq_sink = None
    if rc.logging.parquet:
        pq_sink = ParquetSink(run_dir, run_id, step_schema(full_sn, un, pn, tube_h, list(extra_cols), multi_trial,
                                                            measured=sn if project is not None else None,
                                                            w_names=sn),
                              {"controller": rc.controller.name, "plant": rc.plant.name, "seed": rc.seed})
        sinks.append(pq_sink)
    done = 0  # iterations already on disk (resume): replayed, not logged again
    if resume:
        while (run_dir / "steps" / f"iter-{done:04d}.parquet").is_file():
            done += 1
    rrd = run_dir / "recording.rrd"
    rrd_prev = run_dir / ".recording-before-resume.rrd"
    if resume and rc.logging.rerun and rrd.is_file():
        if rrd_prev.is_file():  # an earlier resume failed before merging: keep both of its segments
            merge_recordings([rrd_prev, rrd], rrd_prev)
        else:
            os.replace(rrd, rrd_prev)  # continued below in a new segment; both are merged at the end
    rr_sink = None
    if rc.logging.rerun:
        from .sinks.rerun import RerunSink
        lo, hi = problem.x_bounds
        rr_sink = RerunSink(run_dir / "recording.rrd", run_id, sn, un, pn, (lo, hi), problem.u_bounds,
                            problem.x_ref, {"controller": rc.controller.name, "plant": rc.plant.name,
                                            "scenario": rc.scenario.name, "seed": rc.seed},
                            log_horizon=rc.logging.rerun_horizon, pose=getattr(plant, "pose", None),
                            tube_every=rc.logging.rerun_tube_every, extra_paths=extra_cols,
                            rotors=getattr(plant, "rotors", None),
                            full_state_names=full_sn if project is not None else None,
                            pred_axes={ax: sn.index(nm) for ax, nm in enumerate(("x", "y", "z")) if nm in sn} or None,
                            tube_support=_tube_support(design, sn),
                            tube_plane=_tube_plane(rc, design, sn), scene=getattr(plant, "scene", None))
        if hasattr(plant, "pose"):
            iz = sn.index("z") if "z" in sn else 0  # the altitude: the reference point and the limit lines
            rr_sink.static_world(float(problem.x_ref[iz]), float(lo[iz]), float(hi[iz]))
        sinks.append(rr_sink)
        rr_sink.set_time(0, 0, 0.0)
        if hasattr(plant, "truth_visuals"):
            rr_sink.visuals(plant.truth_visuals())
        rr_sink.event(f"run {run_id}: {rc.controller.name} on {rc.plant.name}, scenario {rc.scenario.name}")
        if design is not None and design.s_stationary >= design.a_f:
            rr_sink.event(f"stationary tube {design.s_stationary:.3f} >= terminal scaling a_f {design.a_f:.3f} at the "
                          "prior: the tube MPC is infeasible near the reference until learning shrinks the set "
                          "(fallback inputs meanwhile, counted as infeasible)", "ERROR")
        if design is not None and np.isfinite(design.terminal_lhs) and not design.terminal_invariant:
            rr_sink.event(f"terminal set not invariant at the prior (bound {design.terminal_lhs:.3f} > a_f "
                          f"{design.a_f:.3f}); invariant once eta <= {design.eta_invariant:.4g}", "WARN")

    cons = problem.constraints
    steps, dt = rc.runner.steps, mod.dt
    info_defaults = {"solved": True, "status": "ok", "solve_ms": 0.0, "iterations": 0, "objective": float("nan"),
                     "theta_hat": 0.5 * (problem.theta_lo + problem.theta_hi), "theta_lo": problem.theta_lo,
                     "theta_hi": problem.theta_hi}
    stage_fn = getattr(plant, "stage_cost", None)  # an economic / problem-specific cost (learning chapters)
    dur_fn = getattr(plant, "duration", None)  # variable sample periods (SQP-ILC: tau is a decision)
    iters: list[dict] = []
    all_rows: list[dict] = []
    progress = _progress(rc, quiet)
    task = progress.add_task(rc.controller.name, total=rc.runner.iterations * steps) if progress else None
    x = plant.initial_state()
    x_prev = x.copy()
    t_run = 0.0
    gstep = -1
    try:
        for it in range(rc.runner.iterations):
            replay = it < done
            rng = np.random.default_rng([rc.seed, it])
            rows: list[dict] = []
            for trial in range(MAX_TRIALS):
                if it == 0 or rc.runner.reset == "reset":
                    x = plant.initial_state()
                    x_prev = x.copy()
                    t_run = 0.0
                ctl.reset(x.copy(), it)
                xs, us, costs = [x.copy()], [], []
                t_base = 0.0 if rc.runner.reset == "reset" else it * steps * dt
                for k in range(steps):
                    t = t_run if dur_fn is not None else t_base + k * dt
                    gstep += 1
                    th_true = plant.theta_true(t)
                    xc = project(x) if project is not None else x  # the truth in the controller's coordinates
                    y = measure(x, rng) if measure is not None else xc
                    dec = ctl.step(k, y)
                    u = np.asarray(dec.u, float)
                    u_app = plant.saturate(u)
                    info = {**info_defaults, **dec.info}
                    margins = cons.margins(xc, u)  # the controller's decision is audited, not the actuator's clip
                    if stage_fn is not None:
                        stage = float(stage_fn(x, u_app, x_prev, t))
                    else:
                        uss_true = (mod.steady_input(th_true, problem.x_ref) if hasattr(mod, "steady_input")
                                    else np.zeros(mod.m))  # control-affine models: the input itself is penalised
                        dx, du = xc - problem.x_ref, u_app - uss_true
                        stage = float(dx @ Q @ dx + du @ R @ du)
                    lo_, hi_ = info["theta_lo"], info["theta_hi"]
                    in_set = bool(np.all(th_true >= lo_ - 1e-9) and np.all(th_true <= hi_ + 1e-9))
                    tube = info.get("tube_s")
                    x_next, w = plant.simulate(x, u, t, rng)
                    row = {"run_id": run_id, "iteration": it, "step": k, "t": t}
                    if multi_trial:
                        row["trial"] = trial
                    row.update({f"x_{s}": float(x[i]) for i, s in enumerate(full_sn)})
                    if project is not None:
                        row.update({f"y_{s}": float(y[i]) for i, s in enumerate(sn)})
                    row.update({f"u_{s}": float(u[i]) for i, s in enumerate(un)})
                    row.update({f"u_applied_{s}": float(u_app[i]) for i, s in enumerate(un)})
                    row.update({f"w_{s}": float(w[i]) for i, s in enumerate(sn)})
                    for kind, vals in (("theta_true", th_true), ("theta_hat", info["theta_hat"]), ("theta_lo", lo_),
                                       ("theta_hi", hi_)):
                        row.update({f"{kind}_{p}": float(vals[i]) for i, p in enumerate(pn)})
                    finite_tube = tube is not None and np.all(np.isfinite(tube))
                    row.update({"theta_width": float(np.max(hi_ - lo_)) if len(pn) else 0.0, "stage_cost": stage,
                                "min_constraint_margin": float(margins.min()),
                                "violated": bool(margins.min() < -1e-7),
                                "in_set": in_set, "solve_ms": float(info["solve_ms"]),
                                "solver_status": str(info["status"]), "solved": bool(info["solved"]),
                                "qp_iterations": int(info.get("iterations", 0)), "fallback": bool(info.get("fallback")),
                                "sme_infeasible": bool(info.get("sme_infeasible", False)),
                                "objective": float(info.get("objective", np.nan)),
                                "rho_t": float(info.get("rho_t", np.nan)),
                                "tube_s_mean": float(np.mean(tube)) if finite_tube else float("nan"),
                                "tube_s_max": float(np.max(tube)) if finite_tube else float("nan")})
                    if tube_h is not None:
                        row["tube_s"] = np.asarray(tube, float) if tube is not None else np.full(tube_h + 1, np.nan)
                    if extra_cols:
                        ex = info.get("extra", {})
                        row.update({f"c_{c}": float(ex.get(c, np.nan)) for c in extra_cols})
                    if pq_sink and not replay:
                        pq_sink.step(row)
                    if rr_sink and not replay:
                        rr_sink.set_time(it, gstep, t)
                        rr_sink.step(row, xc if project is not None else x, u, info, x_full=x,
                                     wind=plant.force(t) if hasattr(plant, "force") else None)
                        if not row["solved"]:
                            rr_sink.event(f"QP {row['solver_status']} at iteration {it} step {k}; fallback input",
                                          "WARN")
                        if not in_set:
                            rr_sink.event(f"theta_true left Theta_k at iteration {it} step {k}", "ERROR")
                        if row["sme_infeasible"]:
                            what = (f"reinflated to [{', '.join(f'{v:.4g}' for v in lo_)}] .. "
                                    f"[{', '.join(f'{v:.4g}' for v in hi_)}]" if info.get("sme_reinflated")
                                    else "set kept")
                            rr_sink.event(f"breach: set-membership update infeasible at iteration {it} step {k}, the "
                                          f"data falsify Theta_k ({what})", "ERROR")
                        for ev in scenario.events(t - dt, t):
                            rr_sink.event(ev, "WARN")
                    rows.append(row)
                    if trace is not None:
                        trace.append(row)
                    if project is not None:
                        xs[-1] = y.copy()  # the controller's trace holds what it measured
                        xs.append(project(x_next))
                    else:
                        xs.append(x_next.copy())
                    us.append(u.copy())
                    costs.append(stage)
                    x_prev = x
                    x = x_next
                    t_run += float(dur_fn(u_app)) if dur_fn is not None else dt
                    if progress:
                        progress.advance(task)
                more = ctl.end_iteration(IterationTrace(it, np.array(xs), np.array(us), np.array(costs)))
                if not more:
                    break
                if not multi_trial or rc.runner.reset != "reset":
                    raise RuntimeError(f"{rc.controller.name} asked for another trial in iteration {it}, which needs "
                                       "runner.reset=reset and a controller declaring multi_trial")
            else:
                raise RuntimeError(f"{rc.controller.name}: more than {MAX_TRIALS} trials in iteration {it}")
            isum = iteration_summary(rows, pn)
            term_fn = getattr(plant, "terminal_cost", None)  # V_f(x_{n_t - 1}) of an economic batch cost (4.5)
            if term_fn is not None:
                isum["terminal_cost"] = float(term_fn(x))
                isum["cost"] += isum["terminal_cost"]
                isum.update({f"x_final_{s}": float(x[i]) for i, s in enumerate(full_sn)})
            if multi_trial:
                isum["trials"] = int(rows[-1]["trial"]) + 1
            if hasattr(ctl, "iteration_info"):
                for key, val in ctl.iteration_info().items():
                    isum[key if key not in isum else f"ctl_{key}"] = val
            arrays = ctl.iteration_arrays() if hasattr(ctl, "iteration_arrays") else None  # e.g. learned sets
            if arrays and hasattr(plant, "audit_sets"):
                isum["set_audit_margin"] = plant.audit_sets(arrays)  # the truth checked against them (plant side)
            iters.append(isum)
            all_rows.extend(rows)
            if replay:
                _check_replay(run_dir, it, rows, full_sn, un)
                if pq_sink:
                    pq_sink.add_summary(isum)
                meta.update(iterations_done=it + 1)
                continue
            if pq_sink:
                pq_sink.end_iteration(it, isum)
                if arrays:
                    pq_sink.iteration_arrays(it, arrays)
            if rr_sink:
                rr_sink.iteration_summary(isum)
                if hasattr(ctl, "iteration_visuals"):
                    rr_sink.visuals(ctl.iteration_visuals())
                rr_sink.end_iteration()
            meta.update(iterations_done=it + 1, heartbeat=_now())
            write_meta(meta_path, meta)
    finally:
        if progress:
            progress.stop()
    if pq_sink and done:
        pq_sink.write_iterations()  # a resumed run: the table covers replayed iterations too
    qp_size = (list(ctl.qp_size) if hasattr(ctl, "qp_size") else list(ctl.qp.size) if hasattr(ctl, "qp") and
               hasattr(ctl.qp, "size") else None)
    summary = run_summary(all_rows, iters, pn, problem, design, qp_size, rc,
                          changes=scenario.changes() if hasattr(scenario, "changes") else None)
    _write_json(run_dir / "summary.json", summary)
    if rr_sink:
        last = all_rows[-1]
        rr_sink.set_time(int(last["iteration"]), gstep, float(last["t"]))
        rr_sink.event(f"run finished: cost {summary['total_cost']:.4g}, violations {summary['violations']}")
        if rrd_prev.is_file():
            rr_sink.close()
            sinks.remove(rr_sink)
            meta["recording_merge"] = merge_recordings([rrd_prev, rrd], rrd)
    return summary


def _tube_plane(rc, design, state_names):
    """`logging.tube_states`: (indices of the two states, the X0 vertices projected on them) for drawing the planned
    cross-sections x_l + s_l X0 as polygons; None without the option or without X0 vertices."""
    names = rc.logging.tube_states
    if not names or design is None or design.vertices is None or len(design.vertices) == 0:
        return None
    from scipy.spatial import ConvexHull
    idx = [state_names.index(nm) for nm in names]
    P = np.asarray(design.vertices, float)[:, idx]
    hull = ConvexHull(P)
    return idx, P[hull.vertices]


def _tube_support(design, state_names) -> dict:
    """Support of X0 below/above along the position states (x, y, z) for drawing tube cross-sections."""
    if design is None:
        return {}
    idx = [i for i, nm in enumerate(state_names) if nm in ("x", "y", "z")]
    if design.vertices is not None and len(design.vertices):
        V = np.asarray(design.vertices, float)
        return {i: (float(np.max(-V[:, i])), float(np.max(V[:, i]))) for i in idx}
    from .core.polytope import Polytope  # no vertices (n > 4): two LPs per position state
    X0 = Polytope(design.H_x, np.ones(design.H_x.shape[0]))
    E = np.eye(design.H_x.shape[1])
    return {i: (float(X0.support(-E[i])), float(X0.support(E[i]))) for i in idx}


def _extra_columns(ctl) -> dict[str, str]:
    """A controller's own per-step scalars: `extra_columns` (names, or name -> Rerun entity path) whose values it
    puts in `Decision.info["extra"]`; parquet column `c_<name>`, recording path `/controller/<name>` by default."""
    ex = getattr(ctl, "extra_columns", None) or ()
    if isinstance(ex, dict):
        return {str(k): str(v) for k, v in ex.items()}
    return {str(k): f"/controller/{k}" for k in ex}


def _check_replay(run_dir: Path, it: int, rows: list[dict], sn, un) -> None:
    """A replayed iteration must reproduce its parquet (else the code, config or environment changed)."""
    import pyarrow.parquet as pq
    t = pq.read_table(run_dir / "steps" / f"iter-{it:04d}.parquet").to_pydict()
    if len(t["step"]) != len(rows):
        raise RuntimeError(f"resume: iteration {it} on disk has {len(t['step'])} steps, the config {len(rows)}")
    for col in [f"x_{s}" for s in sn] + [f"u_{s}" for s in un]:
        dev = float(np.max(np.abs(np.asarray(t[col]) - np.array([r[col] for r in rows]))))
        if dev > 1e-9:
            raise RuntimeError(f"resume: replaying iteration {it} does not reproduce its parquet ({col} differs by "
                               f"{dev:.3g}); the code, the config or the environment changed since the run started")


def merge_recordings(parts: list[Path], out: Path) -> str:
    """Merge .rrd segments (the first may lack its footer: a killed run) into `out` with the `rerun` CLI."""
    from .cli import rerun_binary
    exe = rerun_binary()
    if exe is None:
        return "rerun CLI not found: segments kept"
    tmp = out.with_name(f".{out.name}.merged")
    res = subprocess.run([exe, "rrd", "merge", "--continue-on-error", *map(str, parts), "-o", str(tmp)],
                         capture_output=True, text=True, timeout=600)
    if res.returncode != 0 or not tmp.is_file():
        return f"merge failed: {res.stderr.strip()[-300:]}"
    os.replace(tmp, out)
    for p in parts:
        if p != out and p.exists():
            p.unlink()
    return "merged"


def _progress(rc: RunConfig, quiet: bool):
    mode = rc.runner.progress
    total = rc.runner.iterations * rc.runner.steps
    if quiet or mode == "never" or (mode == "auto" and (not sys.stdout.isatty() or total < 500)):
        return None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn
    p = Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                 TimeRemainingColumn(), transient=True)
    p.start()
    return p


# ---------------------------------------------------------------------------------------------- Hydra task
@hydra.main(version_base="1.3", config_path=None, config_name="config")
def hydra_entry(cfg: DictConfig) -> float:
    from hydra.core.hydra_config import HydraConfig
    data = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    rc = validate(data)
    hc = HydraConfig.get()
    run_dir = Path(hc.runtime.output_dir)
    hmeta = {"overrides": list(hc.overrides.task), "choices": {k: v for k, v in hc.runtime.choices.items()
                                                               if not k.startswith("hydra/")},
             "job_num": hc.job.get("num"), "mode": str(hc.mode).split(".")[-1]}
    summary = run_experiment(rc, run_dir, hmeta)
    if rc.logging.print_summary:
        from .analysis.metrics import print_summary
        print_summary(run_dir, summary)
    return float(summary["total_cost"])
