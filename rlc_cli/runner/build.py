"""Building a run: the scenario, the plant, what the controller may know (`ControlProblem`), the controller, and
the checks that need the built plant (`preflight`, run before any directory exists). Every class comes from the
registry; the plant's and the controller's optional capabilities are what their classes declare (`spec`,
core.contracts.PlantSpec / ControllerSpec), checked against the built objects here, once, and read from the spec
(`PlantView`, `ControllerView`), never probed."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .. import registry
from ..config import TUBE_CONTROLLERS, ConfigError, PluginCfg, Refused, RunConfig, load_target
from ..core import contracts as C
from ..core.contracts import BuildContext, ControlProblem, NamedModel
from ..uncertainty.set_membership import SetMembershipCfg, resolve_shape
from .design import block_spec, tube_design, weights


def build_scenario(rc: RunConfig):
    return registry.entry("scenario", rc.scenario.name).cls(rc.scenario)


def build_plant(rc: RunConfig):
    """(plant, scenario): a built-in plant from its class's `build`, a plugin plant as `cls(settings, scenario)`;
    checked against `Plant` and its class's spec (`check_declared`)."""
    scenario = build_scenario(rc)
    if isinstance(rc.plant, PluginCfg):
        plant = load_target(rc.plant.target)(rc.plant.settings(), scenario)
    else:
        plant = registry.entry("plant", rc.plant.name).cls.build(rc.plant, scenario, rc)
    check_declared("plant", plant, C.plant_spec(type(plant)))
    return plant, scenario


def check_declared(section: str, obj, spec) -> None:
    """A plant or controller (class or built object) that lacks a required method, lacks what its spec declares or
    has a capability its spec does not declare is refused, naming each (core.contracts.spec_errors; exit 2)."""
    errs = C.spec_errors(obj, spec)
    if errs:
        raise ConfigError("invalid config:\n" + "\n".join(f"  {section}: {e}" for e in errs))


def control_problem(rc: RunConfig, plant) -> ControlProblem:
    pr = plant.problem()
    if not isinstance(pr.model, NamedModel):  # the names and units the step table and the summary are written in
        missing = [a for a in NamedModel.__annotations__ if a not in dir(pr.model)]
        raise TypeError(f"plant {rc.plant.name!r}: its problem().model ({type(pr.model).__name__}) does not declare "
                        f"{', '.join(missing)} (core.contracts.NamedModel)")
    prior = rc.uncertainty.prior if isinstance(rc.uncertainty, SetMembershipCfg) else None
    box = prior.box() if prior is not None else None
    if box is not None:
        pr = ControlProblem(**{**pr.__dict__, "theta_lo": np.asarray(box[0], float),
                               "theta_hi": np.asarray(box[1], float)})
    n, m = pr.model.n, pr.model.m
    if pr.Q is None or pr.R is None:
        pr = ControlProblem(**{**pr.__dict__, "Q": np.eye(n) if pr.Q is None else pr.Q,
                               "R": np.eye(m) if pr.R is None else pr.R})
    return pr


def controller_class(rc: RunConfig):
    c = rc.controller
    return load_target(c.target) if isinstance(c, PluginCfg) else registry.entry("controller", c.name).cls


def build_controller(rc: RunConfig, plant, problem: ControlProblem, cache_dir: Path | None):
    """(controller, tube design or None, design info). A class whose spec declares `offline_design="tube"` gets the
    cached offline design in its `BuildContext`; a plugin class is built as `cls(problem, settings)` unless it has a
    `build` classmethod (core.contracts.Builds). The built controller is checked against its class's spec."""
    c, cls = rc.controller, controller_class(rc)
    check_declared("controller", cls, C.controller_spec(cls))
    if isinstance(c, PluginCfg) and not isinstance(cls, C.Builds):
        ctl, design, info = cls(problem, c.settings()), None, {}
    else:
        cfg = c.settings() if isinstance(c, PluginCfg) else c
        Q, R = weights(rc, problem)
        design, info = None, {}
        if C.controller_spec(cls).offline_design == "tube":
            design, key, cached = tube_design(rc, problem, cache_dir, plant=plant)
            info = {"hash": key, "cached": cached}
        ctx = BuildContext(uncertainty=rc.uncertainty, steps=rc.runner.steps, Q=Q, R=R, design=design,
                           truth=plant.theta_true)
        ctl = cls.build(problem, cfg, ctx)
    check_declared("controller", ctl, C.controller_spec(type(ctl)))
    return ctl, design, info


def set_shape(rc: RunConfig, problem: ControlProblem) -> str:
    return resolve_shape(rc.uncertainty.shape, problem.theta_lo, problem.theta_hi)


def _checked_build(rc: RunConfig, built: dict | None):
    """(plant, problem) for the preflight, a build that fails as a ConfigError naming the plant; `built`, if given,
    receives the (plant, scenario) under "plant" (the job's run can take them instead of building its own)."""
    try:
        plant, scenario = build_plant(rc)
        problem = control_problem(rc, plant)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"invalid config:\n  plant: {e}") from None
    except ArithmeticError as e:  # finite settings whose products overflow (plant.dt=1e308)
        raise ConfigError(f"invalid config:\n  plant: building the plant failed ({type(e).__name__}: {e}); check the "
                          "magnitudes of its settings") from None
    if built is not None:
        built["plant"] = (plant, scenario)
    return plant, problem


def preflight(rc: RunConfig, pending: dict | None = None, built: dict | None = None) -> list[str]:
    """Checks that need the built plant (run by `rlc run` before Hydra creates any directory): the parameter
    dimensions, theta*(0) in Theta_0 (plugin plants too), and for tube controllers the offline design (SDP, X0),
    which is then cached for the run. Raises ConfigError naming the part that fails; returns warnings (a tube that
    may be infeasible near the reference at the prior: in a comparison sweep that is a result, not an error).
    `built` (a dict), if given, receives the plant it built (`_checked_build`)."""
    warnings: list[str] = []
    plant, problem = _checked_build(rc, built)
    _check_finite_problem(rc, problem)
    _check_tube_states(rc, problem)
    p = problem.model.p
    if problem.theta_lo is None or problem.theta_lo.shape != (p,) or problem.theta_hi.shape != (p,):
        raise ConfigError(f"invalid config:\n  uncertainty.prior: Theta_0 needs {p} bounds per side for "
                          f"{rc.plant.name}")
    from ..core.models import AffineModel
    cls = controller_class(rc)
    spec = C.controller_spec(cls)
    check_declared("controller", cls, spec)
    if not isinstance(problem.model, AffineModel) and spec.needs_affine_model:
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
    _check_reference(rc, plant, spec)
    # HT's exact inclusion needs X0's vertices (EHT, FT: per-facet LPs or the product X0's block vertices)
    if spec.needs_x0_vertices and problem.model.n > 4:
        raise Refused(f"invalid config:\n  controller: {rc.controller.name} needs the vertices of X0, "
                          f"enumerated for n <= 4 states only (this model has {problem.model.n}: in 12 dimensions the "
                          f"vertex count explodes, docs/design-notes.md{C.plant_spec(type(plant)).x0_vertices_hint}); "
                          "use lambda_tube, efficient_homothetic, flexible_tube or robust_tube")
    if rc.controller.name in TUBE_CONTROLLERS:
        warnings += _check_tube(rc, plant, problem, pending)
    if "preflight" in spec.offers and not isinstance(rc.controller, PluginCfg):
        Q, R = weights(rc, problem)  # the part of the build that can fail on the model, without the build itself
        ctx = BuildContext(uncertainty=rc.uncertainty, steps=rc.runner.steps, Q=Q, R=R, truth=plant.theta_true)
        try:
            cls.preflight(problem, rc.controller, ctx)
        except (np.linalg.LinAlgError, ValueError) as e:
            raise ConfigError(f"invalid config:\n  plant: {rc.controller.name} cannot be built for this model "
                              f"({type(e).__name__}: {e})") from None
    return warnings


def _check_tube(rc: RunConfig, plant, problem: ControlProblem, pending: dict | None) -> list[str]:
    """The tube methods' preflight: a plant's declared refusal of lam=auto with the SDP design (PlantSpec
    .sdp_auto_refusal), the block spec, the LMS gain bound and the offline design itself (computed and cached here;
    infeasible: Refused), then the terminal set at every set-point; returns the warnings."""
    from ..core.design import DesignError
    refusal = C.plant_spec(type(plant)).sdp_auto_refusal
    if refusal and rc.controller.lam == "auto" and rc.controller.design == "sdp":
        raise ConfigError(f"invalid config:\n  controller.lam: {refusal}")
    try:
        block_spec(rc, plant)
    except ValueError as e:
        raise ConfigError(f"invalid config:\n  {e}") from None
    if isinstance(rc.controller, PluginCfg):
        return []
    warnings = _check_lms_gain(rc, problem)
    cache = Path(rc.runner.cache_dir) if rc.runner.cache_dir else None
    try:
        d, _, _ = tube_design(rc, problem, cache, pending, plant)
    except (DesignError, RuntimeError, ArithmeticError, np.linalg.LinAlgError) as e:
        hint = " (an LP failed numerically: check the scaling of the constraint bounds)" \
            if "LP failed" in str(e) else ""
        raise Refused(f"invalid config:\n  plant: the prestabilising/tube design for {rc.controller.name} "
                      f"is infeasible: {e}{hint}") from None
    _check_terminal_at_references(rc, plant, problem, d)
    return warnings + _stationary_tube_warning(rc, d)


def _stationary_tube_warning(rc: RunConfig, d) -> list[str]:
    """A tube that may not be feasible near the reference at the prior (its stationary size exceeds the terminal
    scaling a_f): a warning, not a refusal (in a sweep that is a result; the summary counts what happened)."""
    if d.s_stationary < d.a_f:
        return []
    tip = "controller.lam=auto" if rc.controller.lam != "auto" else "a smaller W or prior, or wider bounds"
    when = ("until learning shrinks the set" if rc.controller.adapt else
            "at any step near the reference (no learning: fallback inputs throughout)")
    return [f"controller.lam: the stationary tube {d.s_stationary:.3g} does not fit the terminal set "
            f"(a_f = {d.a_f:.3g}) at the prior: {rc.controller.name} may be infeasible {when} (a plan whose tube has "
            f"grown to that size has no terminal step; a shorter-grown one may still fit); the run goes on, counts "
            f"its infeasible QPs and says how many there were (try {tip})"]


def _reference_field(rc: RunConfig, scenario_key: str = "manoeuvre") -> str:
    """The setting that makes the set-point vary: the plant's own schedule, else the scenario's `scenario_key`."""
    if getattr(rc.plant, "reference", None) is not None:  # allow: a pydantic field (the altitude plants' schedule)
        return "plant.reference"
    return f"scenario.{scenario_key}"


def _check_reference(rc: RunConfig, plant, spec: C.ControllerSpec) -> None:
    """A varying set-point needs a controller that takes it (`ReferenceTracking.set_reference`)."""
    if not varying_reference(plant) or "set_reference" in spec.offers:
        return
    field = _reference_field(rc)
    hint = " (or scenario.manoeuvre=hover, the constant z_ref)" if field == "scenario.manoeuvre" else ""
    raise ConfigError(f"invalid config:\n  {field}: the set-point varies in time, and {rc.controller.name} has no "
                      f"set_reference (core.contracts.ReferenceTracking) to follow it; use a controller that has "
                      f"one, e.g. lambda_tube or nominal_mpc, or a constant set-point{hint}")


def _check_terminal_at_references(rc: RunConfig, plant, problem: ControlProblem, d) -> None:
    """The terminal set moves with the set-point, x_ref + a_f X0: at every set-point of the schedule it must satisfy
    the constraints with the hover input of every vertex of Theta_0, f - F x_ref - G u_ss(th) >= a_f c (the design
    checks this at problem.x_ref only, core.design.design_tube)."""
    if not varying_reference(plant):
        return
    cons, mod = problem.constraints, problem.model
    pts = np.asarray(plant.reference_points(), float)
    for xr in pts:
        uss = np.array([mod.steady_input(t, xr) for t in problem.theta_vertices])
        slack = np.min(cons.f[None, :] - (cons.F @ xr)[None, :] - uss @ cons.G.T, axis=0) - d.a_f * d.c
        if np.any(slack < -1e-9):
            i = int(np.argmin(slack))
            field = _reference_field(rc, "step_height")
            raise ConfigError(f"invalid config:\n  {field}: at the set-point {np.round(xr, 4).tolist()} the "
                              f"terminal set x_ref + a_f X0 (a_f = {d.a_f:.3g}) leaves the constraint "
                              f"{cons.names[i]} by {-slack[i]:.3g}; choose set-points further inside the constraints")


def _check_tube_states(rc: RunConfig, problem: ControlProblem) -> None:
    """An explicit `logging.tube_states` names two different states of the model (the recorder projects X0 on them);
    `auto` is resolved by the recorder (runner.recorders.tube_pair)."""
    names = rc.logging.tube_states
    if names is None or names == "auto":
        return
    states = tuple(problem.model.state_names)
    unknown = [nm for nm in names if nm not in states]
    if unknown:
        raise ConfigError(f"invalid config:\n  logging.tube_states: {', '.join(map(repr, unknown))} is not a state of "
                          f"the {rc.plant.name} plant (its states: {', '.join(states)})")
    if names[0] == names[1]:
        raise ConfigError(f"invalid config:\n  logging.tube_states: give two different states (got {list(names)})")


def _arrays(obj, name: str, depth: int = 0):
    """(name, float array) of a built problem: its arrays, those of its fields and of their fields."""
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "fc":
            yield name, obj
    elif isinstance(obj, (tuple, list)) and depth < 3:
        for i, v in enumerate(obj):
            yield from _arrays(v, f"{name}[{i}]", depth + 1)
    elif depth < 2 and not isinstance(obj, type):
        try:
            fields = vars(obj)
        except TypeError:  # no __dict__: no fields to look into
            return
        for k, v in fields.items():
            yield from _arrays(v, f"{name}.{k}", depth + 1)


def _check_finite_problem(rc: RunConfig, problem: ControlProblem) -> None:
    """The built model, constraints, prior and W hold finite numbers: finite settings can still overflow (a huge
    plant.a_max makes W infinite). The state and input boxes may be infinite (unbounded states), never nan."""
    for name, a in _arrays(problem, "problem"):
        unbounded_ok = name.startswith(("problem.x_bounds", "problem.u_bounds"))
        if np.any(np.isnan(a)) or (not unbounded_ok and not np.all(np.isfinite(a))):
            raise ConfigError(f"invalid config:\n  plant: the built {rc.plant.name} plant is not finite ({name} holds "
                              "inf or nan: a setting overflowed); check the magnitudes of its settings")


def _check_lms_gain(rc: RunConfig, problem: ControlProblem) -> list[str]:
    """The tube controllers' LMS point estimate: its gain keeps the Lemma-4 bound 1/mu > sup ||D||^2 over the state
    and input box (point_estimate.py). A given `uncertainty.lms.mu` that breaks it is refused (policy=warn: a
    warning); the default 0.9 / sup ||D||^2 needs a finite, positive sup."""
    lms = rc.uncertainty.lms if isinstance(rc.uncertainty, SetMembershipCfg) else None
    if lms is None:
        return []
    from ..core.polytope import box_vertices
    from ..uncertainty.point_estimate import lms_bound_violation, lms_gain_bound
    with np.errstate(over="ignore", invalid="ignore"):
        sup_D2 = lms_gain_bound(problem.model, box_vertices(*problem.x_bounds), box_vertices(*problem.u_bounds))
    if not np.isfinite(sup_D2):
        raise ConfigError("invalid config:\n  plant: sup ||D(x,u)||^2 over the state and input box is not finite (an "
                          "unbounded or overflowing bound); the LMS gain (Lemma 4) needs finite state and input bounds")
    if lms.mu is None:
        if sup_D2 <= 0:
            raise ConfigError("invalid config:\n  uncertainty.lms.mu: sup ||D(x,u)||^2 is 0 over the state and input "
                              "box, so the default 0.9 / sup ||D||^2 is undefined; give uncertainty.lms.mu")
        return []
    msg = lms_bound_violation(lms.mu, sup_D2)
    if msg is None:
        return []
    if lms.policy == "enforce":
        raise ConfigError(f"invalid config:\n  uncertainty.lms.mu: {msg} (give a smaller mu, leave it null for "
                          "0.9 / sup||D||^2, or uncertainty.lms.policy=warn)")
    return [f"uncertainty.lms.mu: {msg}"]


@dataclass(frozen=True)
class PlantView:
    """A plant's optional capabilities as its spec declares them (core.contracts.PlantSpec, checked against the plant
    when it was built), resolved once: the loop and the recorders call these, never probe the plant."""

    plant: Any
    state_names: tuple[str, ...]  # the truth's states (more than the model's when projected)
    projected: bool
    project: Callable
    measure: Callable | None
    stage_cost: Callable | None
    terminal_cost: Callable | None
    duration: Callable | None
    audit_sets: Callable | None
    force: Callable | None
    reference: Callable | None = None  # x_ref(t) of a plant whose set-point varies (`varying_reference`), else None
    tube_states: tuple[str, str] | None = None  # the plant's declared default pair (`TubeStates`), else None
    pose: Callable | None = None  # the recording's 3D view (`Posed`, `Rotors`, `Scene`, `TruthVisuals`)
    rotors: Callable | None = None
    scene: Callable | None = None
    truth_visuals: Callable | None = None
    steady_input: Callable | None = None  # u_ss(theta, x_ref) of the model (`SteadyInput`), else None: u_ss = 0

    @classmethod
    def of(cls, plant, model) -> "PlantView":
        offers = C.plant_spec(type(plant)).offers
        proj = "project" in offers
        return cls(plant, tuple(plant.full_state_names) if proj else tuple(model.state_names), proj,
                   plant.project if proj else (lambda x: x),
                   plant.measure if "measure" in offers else None,
                   plant.stage_cost if "stage_cost" in offers else None,
                   plant.terminal_cost if "terminal_cost" in offers else None,
                   plant.duration if "duration" in offers else None,
                   plant.audit_sets if "audit_sets" in offers else None,
                   plant.force if "force" in offers else None,
                   plant.reference if varying_reference(plant) else None,
                   tuple(plant.tube_states) if "tube_states" in offers else None,
                   plant.pose if "pose" in offers else None,
                   plant.rotors if "rotors" in offers else None,
                   plant.scene if "scene" in offers else None,
                   plant.truth_visuals if "truth_visuals" in offers else None,
                   model.steady_input if isinstance(model, C.SteadyInput) else None)


def varying_reference(plant) -> bool:
    """Whether the plant's set-point moves away from the design point `problem().x_ref` (its spec offers
    `reference`, core.contracts.ReferenceSchedule)."""
    if "reference" not in C.plant_spec(type(plant)).offers:
        return False
    pts = np.asarray(plant.reference_points(), float)
    return bool(pts.size) and not np.allclose(pts, np.asarray(plant.problem().x_ref, float)[None, :], rtol=0,
                                               atol=0)


@dataclass(frozen=True)
class ControllerView:
    """A controller's optional capabilities as its spec declares them (core.contracts.ControllerSpec), resolved once."""

    ctl: Any
    tube_horizon: int | None
    extra_columns: dict[str, str]
    multi_trial: bool
    iteration_info: Callable[[], dict]
    iteration_arrays: Callable[[], dict | None]
    iteration_visuals: Callable[[], Any] | None
    qp_size: list | None
    design_info: dict | None
    fallback: Callable[[int, Any], Any] | None
    set_reference: Callable[[Any], None] | None = None

    @classmethod
    def of(cls, ctl) -> "ControllerView":
        spec = C.controller_spec(type(ctl))
        has = spec.offers.__contains__
        ex = ctl.extra_columns if has("extra_columns") else None
        if isinstance(ex, str):  # its letters would be the names
            raise ConfigError(f"invalid config:\n  controller: {type(ctl).__name__}.extra_columns is the string "
                              f"{ex!r}; give a list of names or a mapping name -> Rerun entity path "
                              "(core.contracts.ExtraColumns)")
        ex = ({str(k): str(v) for k, v in ex.items()} if isinstance(ex, dict) else
              {str(k): f"/controller/{k}" for k in (ex or ())})
        return cls(ctl, ctl.N if has("tube_rows") else None, ex, spec.multi_trial,
                   ctl.iteration_info if has("iteration_info") else dict,
                   ctl.iteration_arrays if has("iteration_arrays") else (lambda: None),
                   ctl.iteration_visuals if has("iteration_visuals") else None,
                   list(ctl.qp_size) if has("qp_size") else None,
                   ctl.design_info if has("design_info") else None,
                   ctl.fallback if has("fallback") else None,
                   ctl.set_reference if has("set_reference") else None)
