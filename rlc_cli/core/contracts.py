"""The contracts between the runner, the plants and the controllers, in one place (docs/extending.md).

* A plant is a `Plant` (required methods) plus any of the small capability protocols below (`Projected`,
  `Measured`, `EconomicCost`, ...) that its class declares in its `spec = PlantSpec(offers=...)`.
* A controller is a `Controller`; the runner calls `reset`, `step` and `end_iteration` only, and reads the optional
  capabilities (`TubeReporting`, `IterationReporting`, ...) that its `spec = ControllerSpec(offers=...)` declares.
* The runner reads the specs, never probes a class; it checks each built plant and controller against `Plant` /
  `Controller` and its spec once, when it builds a run (`spec_errors`, `runner.build.check_declared`).
* Controllers never see the plant: they get a `ControlProblem` (what the plant lets them know, its model included:
  `problem.model` carries the dynamics, projections and Jacobians a method needs) and a `BuildContext`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Literal, Protocol, runtime_checkable

import numpy as np

from .models import AffineModel, Constraints
from .polytope import Polytope


@dataclass(frozen=True)
class ControlProblem:
    """What the controller is allowed to know: the model (`AffineModel`, `ControlAffineModel` or a plant's own model
    object with the methods its controllers use), the constraints, the prior Theta_0 and the disturbance set W."""

    model: AffineModel
    constraints: Constraints
    theta_lo: np.ndarray  # prior Theta_0 as a box
    theta_hi: np.ndarray
    W: Polytope  # disturbance set {H_w w <= h_w}
    x_ref: np.ndarray
    x_bounds: tuple[np.ndarray, np.ndarray]  # box of admissible states (for gain bounds)
    u_bounds: tuple[np.ndarray, np.ndarray]
    Q: np.ndarray | None = None  # the plant's performance weights (the cost every run is scored with)
    R: np.ndarray | None = None
    economic: dict | None = None  # an economic stage cost the controller knows (learning chapters), else None
    noise: np.ndarray | None = None  # measurement-noise box |n| <= noise on the controller's state (thesis sec. 2.9)

    @property
    def theta_vertices(self) -> np.ndarray:
        from .polytope import box_vertices
        return box_vertices(self.theta_lo, self.theta_hi)


@dataclass
class StepInfo:
    """What a controller reports with its input, one typed record per step (docs/extending.md 4.4): the fields the
    runner, the parquet and the recording read, each with its default, plus `extra`, the method's own per-step
    scalars (the c_* columns its spec declares with "extra_columns"). theta_hat/theta_lo/theta_hi None: the runner
    fills the prior centre and the prior Theta_0 (`with_prior`)."""

    solved: bool = True
    status: str = "ok"
    solve_ms: float = 0.0
    iterations: int = 0
    objective: float = float("nan")
    theta_hat: np.ndarray | None = None  # (p,) the point estimate
    theta_lo: np.ndarray | None = None  # (p,) the box of Theta_k
    theta_hi: np.ndarray | None = None
    tube_s: np.ndarray | None = None  # (N+1,) tube sizes along the horizon (tube methods)
    x_pred: np.ndarray | None = None  # (N+1, n) the predicted nominal trajectory
    sme_infeasible: bool = False  # the set-membership update was falsified
    sme_reinflated: bool = False  # ... and the set re-inflated
    fallback: bool = False  # the input is the method's fallback, not its optimiser's
    rho_t: float = float("nan")  # the tube's contraction used this step (lambda tube)
    extra: dict[str, float] = field(default_factory=dict)

    @classmethod
    def of(cls, info: StepInfo | dict | None) -> StepInfo:
        """`info` as a StepInfo: a mapping's keys must be field names (a misspelt key is an error, not a lost
        column)."""
        if info is None:
            return cls()
        if isinstance(info, cls):
            return info
        unknown = sorted(set(info) - set(cls.__dataclass_fields__))
        if unknown:
            raise TypeError(f"Decision.info: unknown {', '.join(map(repr, unknown))} (core.contracts.StepInfo has "
                            f"{', '.join(cls.__dataclass_fields__)}; a method's own values go in extra)")
        return cls(**info)

    def update(self, **fields) -> None:
        """Set fields in place (named: a field StepInfo has not is an error)."""
        for k, v in fields.items():
            if k not in self.__dataclass_fields__:
                raise TypeError(f"StepInfo has no field {k!r}")
            setattr(self, k, v)

    def with_prior(self, theta_lo: np.ndarray, theta_hi: np.ndarray) -> StepInfo:
        """A copy whose missing parameter fields are the prior: theta_hat its centre, the box itself."""
        from dataclasses import replace
        return replace(self, theta_hat=0.5 * (theta_lo + theta_hi) if self.theta_hat is None else self.theta_hat,
                       theta_lo=theta_lo if self.theta_lo is None else self.theta_lo,
                       theta_hi=theta_hi if self.theta_hi is None else self.theta_hi)


@dataclass
class Decision:
    """u to apply and what the controller reports with it (`StepInfo`; a mapping of its field names is converted,
    so `Decision(u, info={"solved": False})` and `Decision(u, StepInfo(solved=False))` are the same)."""

    u: np.ndarray
    info: StepInfo = field(default_factory=StepInfo)

    def __post_init__(self):
        self.info = StepInfo.of(self.info)


@dataclass
class IterationTrace:
    iteration: int
    x: np.ndarray  # (steps+1, n)
    u: np.ndarray  # (steps, m)
    stage_cost: np.ndarray


@runtime_checkable
class Controller(Protocol):
    name: str

    def reset(self, x0: np.ndarray, iteration: int) -> None: ...

    def step(self, k: int, x: np.ndarray) -> Decision: ...

    def end_iteration(self, trace: IterationTrace) -> bool | None:
        """The iteration's trial has ended (its flown trace). A true return asks the runner for another trial of the
        same iteration (only for a controller whose spec declares `multi_trial=True`, with runner.reset=reset); None or
        False ends the iteration."""
        ...


@dataclass(frozen=True)
class BuildContext:
    """What the runner hands a controller class besides the problem and its own validated config.

    uncertainty: the run's validated uncertainty settings (the estimator the method runs: `uncertainty.shape`, the
        partitioned or periodic estimator's gains); what the controller knows of the plant is the `ControlProblem`
        alone, never the plant's config;
    steps: the inputs of one iteration (runner.steps);
    Q, R: the weights the controller optimises (its own `Q`/`R` if set, else the plant's);
    design: the offline tube design (`core.design.TubeDesign`) for classes whose spec declares `offline_design="tube"`;
    truth: theta*(t), handed over for oracle reference runs only (a perfect-knowledge comparator), else None.
    """

    uncertainty: Any
    steps: int
    Q: np.ndarray
    R: np.ndarray
    design: Any = None
    truth: Callable[[float], np.ndarray] | None = None


@runtime_checkable
class ControllerClass(Protocol):
    """A controller class: its name, its pydantic config (validated before anything runs) and how it is built."""

    name: ClassVar[str]
    Config: ClassVar[type]

    @classmethod
    def build(cls, problem: ControlProblem, cfg: Any, ctx: BuildContext) -> Controller: ...


# ------------------------------------------------------------------------------------------- controller capabilities
@runtime_checkable
class TubeReporting(Protocol):
    """A tube method: `N` (horizon) and `tube_rows`; Decision.info.tube_s holds the N+1 tube sizes."""

    N: int
    tube_rows: Any


@runtime_checkable
class ExtraColumns(Protocol):
    """Own per-step scalars: names (or name -> Rerun entity path) whose values are in Decision.info.extra."""

    extra_columns: Any


@runtime_checkable
class IterationReporting(Protocol):
    """Per-iteration scalars for iterations.parquet (e.g. the learned set's width)."""

    def iteration_info(self) -> dict: ...


@runtime_checkable
class IterationArrays(Protocol):
    """Per-iteration arrays (e.g. learned sets) written to arrays/iter-NNNN.npz and audited by a `SetAudit` plant."""

    def iteration_arrays(self) -> dict: ...


@runtime_checkable
class IterationVisuals(Protocol):
    """Per-iteration drawings for the recording."""

    def iteration_visuals(self) -> list: ...


@runtime_checkable
class QPSized(Protocol):
    """(variables, constraints) of the QP solved every step."""

    qp_size: tuple[int, int]


@runtime_checkable
class Fallback(Protocol):
    """The method's own answer when its `step` raised (e.g. the tube methods' shifted plan or K x + u_ss): the run
    goes on with it and the step's status names the error; a controller without one fails the run at that step."""

    def fallback(self, k: int, x) -> Decision: ...


@runtime_checkable
class ReferenceTracking(Protocol):
    """A controller that follows a time-varying set-point (`ReferenceSchedule` plants): the runner calls
    `set_reference(x_ref)` before the step at which the reference changes (and at the first step of each iteration).
    The set-point enters the QP through its data only (the linear cost term and the terminal set x_ref + a_f X0 in
    h, cvxpy Parameters); the QP is never rebuilt. A controller without it is refused when the reference varies."""

    def set_reference(self, x_ref: np.ndarray) -> None: ...


@runtime_checkable
class OwnDesign(Protocol):
    """A controller's own offline design (written to design.json), e.g. the ch. 4 LMI."""

    design_info: dict


# ------------------------------------------------------------------------------------------------- plants
@runtime_checkable
class Plant(Protocol):
    """The simulated truth. `problem()` is all a controller may know of it."""

    name: str

    def problem(self) -> ControlProblem: ...

    def initial_state(self) -> np.ndarray: ...

    def theta_true(self, t: float) -> np.ndarray: ...

    def saturate(self, u) -> np.ndarray: ...

    def simulate(self, x: np.ndarray, u: np.ndarray, t: float, rng) -> tuple[np.ndarray, np.ndarray]: ...


@runtime_checkable
class Projected(Protocol):
    """The truth has more states than the controller's model: `project(x)` maps it to the model's coordinates."""

    full_state_names: tuple[str, ...]

    def project(self, x: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class Measured(Protocol):
    """The controller sees a (noisy) measurement of the (projected) state."""

    def measure(self, x: np.ndarray, rng) -> np.ndarray: ...


@runtime_checkable
class EconomicCost(Protocol):
    """The plant's own stage cost l(x, u) (learning chapters), instead of the quadratic tracking cost."""

    def stage_cost(self, x: np.ndarray, u: np.ndarray, x_prev: np.ndarray, t: float) -> float: ...


@runtime_checkable
class TerminalCost(Protocol):
    """V_f(x) added to an iteration's batch cost."""

    def terminal_cost(self, x: np.ndarray) -> float: ...


@runtime_checkable
class VariablePeriod(Protocol):
    """Sample periods that are decisions (SQP-ILC: tau is part of u): the time advances by duration(u)."""

    def duration(self, u: np.ndarray) -> float: ...


@runtime_checkable
class SetAudit(Protocol):
    """Checks a controller's learned sets (`IterationArrays`) against the truth; returns the worst margin."""

    def audit_sets(self, arrays: dict) -> float: ...


@runtime_checkable
class Posed(Protocol):
    """A vehicle drawn in 3D: pose(x) -> (position, quaternion xyzw)."""

    def pose(self, x: np.ndarray): ...


@runtime_checkable
class Forced(Protocol):
    """An external force acting on the truth (wind), drawn in the recording."""

    def force(self, t: float) -> np.ndarray: ...


@runtime_checkable
class TruthVisuals(Protocol):
    """Static drawings of the truth for the recording (e.g. the true drag curve)."""

    def truth_visuals(self) -> list: ...


@runtime_checkable
class ReferenceSchedule(Protocol):
    """A set-point that varies in time: `reference(t)` is x_ref(t) in the model's coordinates, `reference_points()`
    every set-point the schedule visits (k x n, for the preflight's checks). `problem().x_ref` stays the design
    point (the offline tube design is made there); when every point equals it the reference does not vary."""

    def reference(self, t: float) -> np.ndarray: ...

    def reference_points(self) -> np.ndarray: ...


@runtime_checkable
class DesignBlocks(Protocol):
    """Decoupled blocks of the model for the block tube design (core.design.block_design)."""

    def design_blocks(self): ...


@runtime_checkable
class TubeStates(Protocol):
    """The pair of model states the planned tube cross-sections are recorded in by default (`logging.tube_states=
    auto`) on a model of more than two states, e.g. ("z", "vz") on the 12-state quadrotor; a class attribute."""

    tube_states: ClassVar[tuple[str, str]]


@runtime_checkable
class PlantClass(Protocol):
    """A plant class: its name, its pydantic config and how it is built from it and the scenario."""

    name: ClassVar[str]
    Config: ClassVar[type]

    @classmethod
    def build(cls, cfg: Any, scenario: Any, run: Any) -> Plant: ...


@runtime_checkable
class NamedModel(Protocol):
    """What every `problem.model` declares for the runner and the sinks: the names of its states, inputs and
    parameters (the step table's columns) and a unit per name (`units`: {name: SI unit}, e.g. "m", "m/s^2",
    "1/kg"; a name without one is dimensionless, "-": core.models.unit). Checked once when the problem is built."""

    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    param_names: tuple[str, ...]
    units: dict


# ------------------------------------------------------------------------------------- models of specific methods
@runtime_checkable
class ReducedControlAffine(Protocol):
    """`problem.model` for the ch. 4 learning controllers (RAEILC, its comparator): x+ = x + F(x, u) + G(x) theta(x)
    with one scalar theta that depends on the state x[3] (Lipschitz constant L_theta, assumed known), studied on the
    reduced coordinates y = x[reduced] (G linear in y[2]); e.g. `plants.cart_pendulum.CartPendulumModel`."""

    dt: float
    reduced: tuple[int, ...]
    L_theta: float

    def F(self, x, u) -> np.ndarray: ...

    def G(self, x, u=None) -> np.ndarray: ...

    def step(self, x, u, th) -> np.ndarray: ...

    def terms(self, phi, dphi, p_dot, u, sin, cos) -> tuple: ...  # (F, G) term by term, for symbolic libraries

    def reduced_G(self, y) -> np.ndarray: ...

    def reduced_step(self, y, u, theta) -> np.ndarray: ...

    def reduced_jacobians(self, y, u, theta, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]: ...

    def g_norm_bound(self, p_dot) -> np.ndarray: ...  # max over the other states of ||G(x)||_2


@runtime_checkable
class SampledLTI(Protocol):
    """`problem.model` for SQP-ILC: z' = A z + B u, y = C z held over free sample periods, its output Jacobians along
    its own states and the restoration target x_bar; e.g. `plants.mass_spring.SampledModel`."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    x_bar: np.ndarray | None

    def output_jacobians(self, u, tau, z0=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


# ------------------------------------------------------------------------------------- capabilities without a protocol
@runtime_checkable
class Rotors(Protocol):
    """The vehicle's rotors drawn in 3D: rotors(x_full, u) -> (positions (4, 3), thrust vectors (4, 3))."""

    def rotors(self, x: np.ndarray, u: np.ndarray): ...


@runtime_checkable
class Scene(Protocol):
    """A plant drawn in 3D by its own parts: scene(x, u) -> {entity path: drawing} (e.g. the cart and the pole)."""

    def scene(self, x: np.ndarray, u: np.ndarray) -> dict: ...


@runtime_checkable
class CouplingHint(Protocol):
    """A line the block tube design adds to its failure when the blocks' coupling breaks it."""

    def block_coupling_hint(self) -> str: ...


@runtime_checkable
class SteadyInput(Protocol):
    """`problem.model`'s steady input u_ss(theta, x_ref) (`core.models.AffineModel`): the tracking cost penalises
    u - u_ss; a model without it (control-affine) has u_ss = 0."""

    def steady_input(self, th, x_ref) -> np.ndarray: ...


@dataclass(frozen=True)
class ScenarioEffects:
    """What a scenario changes in the vehicle it is flown on, as typed answers (docs/extending.md 4.6): a plant asks
    these, never a scenario's name, and imports no scenario module (an import-linter contract keeps plants and
    scenarios apart). Defaults: nothing changes. A scenario's Config answers `effects()`; the built scenario carries
    the same record as `Scenario.effects`.

    rotors: whose efficiency drops, None, "one" (rotor `rotor`, 1..4) or "all"; eps_prior_min: the prior's lowest
        efficiency then (1 otherwise); mass_known: the prior is on the efficiency only, the plant's mass is known;
    mass_loss: the mass released during the flight [kg] (0: none);
    wind: how the wind enters the controller's model, None (no wind), "parameter" (learned) or "disturbance" (in W);
        wind_force: the configured world-frame force [N] (None: `wind_default` horizontally and the plant's own
        vertical default, `wind_vector`); wind_accel_prior: |a_w| <= this per learned axis [m/s^2]; gust: the
        disturbance mode's bound added to W [m/s^2];
    manoeuvre: (height [m], dwell [s]) of the identification steps the altitude loops fly to learn the wind, else None.
    """

    rotors: Literal["one", "all"] | None = None
    rotor: int | None = None
    eps_prior_min: float = 1.0
    mass_known: bool = False
    mass_loss: float = 0.0
    wind: Literal["parameter", "disturbance"] | None = None
    wind_force: tuple[float, float, float] | None = None
    wind_default: tuple[float, float] = (0.0, 0.0)
    wind_accel_prior: float = 0.0
    gust: float = 0.0
    manoeuvre: tuple[float, float] | None = None

    def wind_vector(self, vertical: float = 0.0) -> np.ndarray:
        """The wind force [N] once it blows: `wind_force`, else `wind_default` with the plant's vertical default."""
        if self.wind_force is not None:
            return np.asarray(self.wind_force, float)
        return np.array([*self.wind_default, float(vertical)])

    @property
    def learns_wind(self) -> bool:
        """The controller's model carries the wind as a parameter."""
        return self.wind == "parameter"


NO_EFFECTS = ScenarioEffects()


@runtime_checkable
class ScenarioConfig(Protocol):
    """What a scenario's pydantic `Config` answers before anything is built (rlc_cli/scenarios/base.py, ScenarioCfg):
    its effects, and why it cannot be flown on a plant (None: it can), a message that starts with the field."""

    def effects(self) -> ScenarioEffects: ...

    def refusal(self, plant: str, vehicle: str | None) -> str | None: ...


@runtime_checkable
class ScenarioView(Protocol):
    """What a plant may ask the built scenario (rlc_cli/scenarios/base.py): its effects, and the truth over time."""

    effects: ScenarioEffects

    def mass(self, t: float, base_mass: float) -> float: ...

    def efficiencies(self, t: float) -> np.ndarray: ...

    def force(self, t: float, vertical: float = 0.0) -> np.ndarray: ...


@runtime_checkable
class ControllerRunChecks(Protocol):
    """A controller class's own checks of its settings against the run config (spec offers "check_run"), called once
    by the validation with the plant's parameter count p (None for a plugin plant): raise ValueError with a message
    that starts with the field (e.g. "controller.theta: ...")."""

    @classmethod
    def check_run(cls, cfg: Any, run: Any, p: int | None) -> None: ...


@runtime_checkable
class Preflight(Protocol):
    """The part of a controller class's build that can fail on the model (spec offers "preflight"), run alone by
    the preflight before any run directory exists: raise ValueError (or LinAlgError) saying why."""

    @classmethod
    def preflight(cls, problem: ControlProblem, cfg: Any, ctx: BuildContext) -> None: ...


@runtime_checkable
class RunChecks(Protocol):
    """A plant class's own checks of the run config it is flown in (spec offers "check_run"), called once by the run
    config's validation: raise ValueError with a message that starts with the field (e.g. "runner.steps: ...")."""

    @classmethod
    def check_run(cls, cfg: Any, run: Any) -> None: ...


@runtime_checkable
class PlantConfig(Protocol):
    """What a built-in plant's pydantic `Config` answers before the plant is built (the run config's checks, config.py):
    the parameter count, theta*(0) and the plant's own prior (None without one) under the scenario's effects
    (`ScenarioEffects`, NO_EFFECTS by default), and (n, m)."""

    def n_params(self, effects: ScenarioEffects = NO_EFFECTS) -> int: ...

    def theta_true0(self, effects: ScenarioEffects = NO_EFFECTS) -> np.ndarray: ...

    def default_prior(self, effects: ScenarioEffects = NO_EFFECTS) -> tuple[np.ndarray, np.ndarray] | None: ...

    def sizes(self) -> tuple[int, int]: ...


@runtime_checkable
class Builds(Protocol):
    """A plugin controller class with its own `build` (ControllerClass.build); without one it is built as
    `cls(problem, settings)` (docs/extending.md 3.3)."""

    @classmethod
    def build(cls, problem: ControlProblem, cfg: Any, ctx: BuildContext) -> Controller: ...


# -------------------------------------------------------------------------------------------------- specs
# A capability's name (the member whose presence marks it) -> its protocol. A spec's `offers` names them; the build
# checks the built object against its spec both ways (`spec_errors`).
PLANT_CAPABILITIES: dict[str, type] = {
    "project": Projected, "measure": Measured, "stage_cost": EconomicCost, "terminal_cost": TerminalCost,
    "duration": VariablePeriod, "audit_sets": SetAudit, "pose": Posed, "rotors": Rotors, "scene": Scene,
    "force": Forced, "truth_visuals": TruthVisuals, "reference": ReferenceSchedule, "design_blocks": DesignBlocks,
    "block_coupling_hint": CouplingHint, "tube_states": TubeStates, "check_run": RunChecks}
CONTROLLER_CAPABILITIES: dict[str, type] = {
    "tube_rows": TubeReporting, "extra_columns": ExtraColumns, "iteration_info": IterationReporting,
    "iteration_arrays": IterationArrays, "iteration_visuals": IterationVisuals, "qp_size": QPSized,
    "fallback": Fallback, "set_reference": ReferenceTracking, "design_info": OwnDesign,
    "check_run": ControllerRunChecks, "preflight": Preflight}


def _known(spec, capabilities: dict[str, type]) -> None:
    object.__setattr__(spec, "offers", frozenset(spec.offers))
    unknown = sorted(spec.offers - set(capabilities))
    if unknown:
        raise TypeError(f"{type(spec).__name__}: unknown capabilities {unknown} (known: {', '.join(capabilities)})")


Reset = Literal["reset", "continuous"]
ParameterKind = Literal["constant", "periodic", "partitioned", "none"]


@dataclass(frozen=True)
class PlantSpec:
    """What a plant class declares beside it, as the class attribute `spec = PlantSpec(...)` (as Gymnasium's
    `EnvSpec`; docs/extending.md 4.3). The runner and the run config's checks read it, never probe the class; a class
    without one offers no optional capability.

    offers: the optional capabilities it implements (keys of PLANT_CAPABILITIES, e.g. {"pose", "measure"});
    vehicle: "quadrotor": the scenarios that change a quadrotor apply (`ScenarioCfg.refusal`);
    x0_vertices_hint: appended to the refusal of a controller that enumerates X0's vertices (n > 4 states);
    sdp_auto_refusal: non-empty: a tube method with controller.lam=auto and design=sdp is refused on this plant with
        this measured reason (the SDP designs intractable on its model);
    parameter: the kind of its unknown parameter, which the uncertainty model must estimate (`UncertaintySpec`):
        "constant" (a set Theta_0 of constant theta), "periodic", "partitioned" (state-dependent, ch. 4), "none";
    paired_only: non-empty: only a controller whose spec pairs with this plant (`ControllerSpec.pairs_with`), or a
        plugin, flies it; the text says why (e.g. "learns over trials");
    reset: the runner.reset every run of it needs (None: either), with `reset_reason`.
    """

    offers: frozenset[str] = frozenset()
    vehicle: str | None = None
    x0_vertices_hint: str = ""
    sdp_auto_refusal: str = ""
    parameter: ParameterKind = "constant"
    paired_only: str = ""
    reset: Reset | None = None
    reset_reason: str = ""

    def __post_init__(self):
        _known(self, PLANT_CAPABILITIES)


@dataclass(frozen=True)
class ControllerSpec:
    """What a controller class declares beside it, as the class attribute `spec = ControllerSpec(...)`
    (docs/extending.md 0 and 4.2); a class without one offers no optional capability and needs nothing.

    offers: the optional capabilities it implements (keys of CONTROLLER_CAPABILITIES, e.g. {"set_reference"});
    offline_design: "tube": the runner computes (and caches) the tube design K, P, X0 and hands it over as
        `BuildContext.design`;
    needs_affine_model: refused on a plant whose model is not affine in theta (a control-affine plant);
    needs_x0_vertices: refused for n > 4 states (X0's vertices are enumerated);
    multi_trial: its `end_iteration` may ask for another trial of the same iteration (runner.reset=reset);
    pairs_with: (plant, uncertainty) the method is written for, checked with the run config;
    reset: the runner.reset it needs (None: either), with `reset_reason`.
    """

    offers: frozenset[str] = frozenset()
    offline_design: Literal["tube"] | None = None
    needs_affine_model: bool = False
    needs_x0_vertices: bool = False
    multi_trial: bool = False
    pairs_with: tuple[str, str] | None = None
    reset: Reset | None = None
    reset_reason: str = ""

    def __post_init__(self):
        _known(self, CONTROLLER_CAPABILITIES)


@dataclass(frozen=True)
class UncertaintySpec:
    """What an uncertainty model's class declares beside it (`spec = UncertaintySpec(...)`): the kind of parameter
    it estimates (`PlantSpec.parameter`, which must match)."""

    parameter: ParameterKind = "constant"


def _spec(cls: type, kind: type):
    """The `spec` the class or its nearest base declares (the one place a spec is looked up), else kind()."""
    spec = next((vars(base)["spec"] for base in cls.__mro__ if "spec" in vars(base)), None)
    if spec is None:
        return kind()
    if not isinstance(spec, kind):
        raise TypeError(f"{cls.__name__}.spec is a {type(spec).__name__}, not a {kind.__name__} (core.contracts)")
    return spec


def plant_spec(cls: type) -> PlantSpec:
    """The `PlantSpec` a plant class declares (or inherits), else PlantSpec() (no optional capability)."""
    return _spec(cls, PlantSpec)


def controller_spec(cls: type) -> ControllerSpec:
    """The `ControllerSpec` a controller class declares (or inherits), else ControllerSpec()."""
    return _spec(cls, ControllerSpec)


def uncertainty_spec(cls: type) -> UncertaintySpec:
    """The `UncertaintySpec` an uncertainty model's class declares (or inherits), else UncertaintySpec()."""
    return _spec(cls, UncertaintySpec)


def _methods(proto: type) -> dict[str, Callable]:
    return {k: v.__func__ if isinstance(v, classmethod) else v for k, v in vars(proto).items()
            if not k.startswith("_") and (callable(v) or isinstance(v, classmethod))}


def _signature(name: str, fn: Callable) -> str:
    import inspect
    params = [p for p in inspect.signature(fn).parameters if p not in ("self", "cls")]
    return f"{name}({', '.join(params)})"


def missing_methods(obj, proto: type) -> list[str]:
    """The methods of `proto` that `obj` (a class or an object) has not, as `name(arguments)`."""
    return [_signature(n, f) for n, f in _methods(proto).items() if n not in dir(obj) or not callable(getattr(obj, n))]


def spec_errors(obj, spec: PlantSpec | ControllerSpec) -> list[str]:
    """What a plant or controller (a class, or the built object) lacks against its protocol and its spec, one line
    each: a required method it has not (`Plant`, `Controller`); a declared capability whose members it has not (on
    a class only its methods are checked: data members are set when it is built); a capability it has that its spec
    does not declare (it would be silently ignored). An empty list: nothing is wrong."""
    required, capabilities = ((Plant, PLANT_CAPABILITIES) if isinstance(spec, PlantSpec) else
                              (Controller, CONTROLLER_CAPABILITIES))
    is_cls = isinstance(obj, type)
    who, have = (obj if is_cls else type(obj)).__name__, set(dir(obj))
    errs = [f"{who} has no {m} (core.contracts.{required.__name__})" for m in missing_methods(obj, required)]
    for name, proto in capabilities.items():
        if name in spec.offers:
            members = list(_methods(proto)) + ([] if is_cls else list(proto.__annotations__))
            missing = [m for m in members if m not in have]
            if missing:
                errs.append(f"{who} declares {name!r} in its spec but has no {', '.join(missing)} "
                            f"(core.contracts.{proto.__name__})")
        elif name in have:
            errs.append(f"{who} has {name} (core.contracts.{proto.__name__}) that its spec does not declare: add "
                        f"{name!r} to `spec = {type(spec).__name__}(offers={{...}})` (docs/extending.md)")
    return errs
