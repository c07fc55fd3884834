"""The Controller protocol and what a controller returns.

Every method is one class behind `Controller`; the runner only ever calls `reset`, `step` and `end_iteration`.
Controllers never see the true parameter: they get a `ControlProblem` (what the plant lets them know).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..core.models import AffineModel, Constraints
from ..core.polytope import Polytope


@dataclass(frozen=True)
class ControlProblem:
    """What the controller is allowed to know (DESIGN.md: `plant.model()`)."""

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
    noise: np.ndarray | None = None  # measurement-noise box |n| <= noise on the controller's state (spec D.1)

    @property
    def theta_vertices(self) -> np.ndarray:
        from ..core.polytope import box_vertices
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

    def end_iteration(self, trace: IterationTrace) -> None: ...
