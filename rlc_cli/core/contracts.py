"""The contracts between the runner, the plants and the controllers, in one place (docs/extending.md).

* A plant is a `Plant` (required methods) plus any of the small capability protocols below (`Projected`,
  `Measured`, `EconomicCost`, ...). The runner checks them once when it builds a run (`runner.build`), never in the
  step loop.
* A controller is a `Controller`; the runner calls `reset`, `step` and `end_iteration` only, and reads the optional
  capabilities (`TubeReporting`, `IterationReporting`, ...) once at build time.
* Controllers never see the plant: they get a `ControlProblem` (what the plant lets them know, its model included:
  `problem.model` carries the dynamics, projections and Jacobians a method needs) and a `BuildContext`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Protocol, runtime_checkable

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
class Decision:
    """u to apply and what a researcher wants to see (reaches the parquet and the recording).

    info keys used by the sinks: solved (bool), status (str), solve_ms (float), iterations (int),
    objective (float), theta_hat, theta_lo, theta_hi (arrays), tube_s (array over the horizon),
    x_pred (array N+1 x n: predicted nominal trajectory), sme_infeasible (bool), fallback (bool).
    """

    u: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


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
        same iteration (only for a controller that declares `multi_trial`, with runner.reset=reset); None or False
        ends the iteration."""
        ...


@dataclass(frozen=True)
class BuildContext:
    """What the runner hands a controller class besides the problem and its own validated config.

    run: the validated run config (read-only: the uncertainty, runner and plant sections);
    Q, R: the weights the controller optimises (its own `Q`/`R` if set, else the plant's);
    design: the offline tube design (`core.design.TubeDesign`) for classes that declare `offline_design = "tube"`;
    truth: theta*(t), handed over for oracle reference runs only (a perfect-knowledge comparator), else None.
    """

    run: Any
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
    """A tube method: `N` (horizon) and `tube_rows`; Decision.info["tube_s"] holds the N+1 tube sizes."""

    N: int
    tube_rows: Any


@runtime_checkable
class ExtraColumns(Protocol):
    """Own per-step scalars: names (or name -> Rerun entity path) whose values are in Decision.info["extra"]."""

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
