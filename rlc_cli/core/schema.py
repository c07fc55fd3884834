"""What every config model shares: the pydantic base, positive numbers, weights, priors, solver settings.

The config of each built-in plant, controller, uncertainty model and scenario lives beside its class (its `Config`
attribute); `rlc_cli.config` assembles the run config from them through `rlc_cli.registry`.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Optional, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

PosFloat = Annotated[float, Field(gt=0)]
Matrix = list[list[float]]


def _strict_numbers(schema) -> None:
    """Mark every int, float and bool of a core schema strict (in place): a bool, a numeric string or, for an int,
    a float is refused instead of coerced (`controller.horizon=true` would otherwise run N = 1), and a bool field
    takes only a real boolean (Hydra's `true`/`false`, YAML's), not `1`, `yes` or the string `'true'`."""
    if isinstance(schema, dict):
        if schema.get("type") in ("int", "float", "bool"):
            schema["strict"] = True
        for v in schema.values():
            _strict_numbers(v)
    elif isinstance(schema, list):
        for v in schema:
            _strict_numbers(v)


class Model(BaseModel):
    """Every built-in config: unknown keys are errors, values are frozen after validation, numbers are finite
    (inf and nan are refused: a field where inf means something must say so and take it as a string or None)
    and of their declared type (strict ints, floats and bools: no bool for a number, no numeric string, no float
    for an int, no 1/"yes"/"true" for a bool). A subclass inherits all of it."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @classmethod
    def __get_pydantic_core_schema__(cls, source, handler):
        schema = handler(source)
        _strict_numbers(schema)
        return schema


def finite_numbers(name: str, v) -> None:
    """A (nested) list of real numbers, all finite: no bool, no string, no inf/nan (for `list[Any]` fields)."""
    if isinstance(v, (list, tuple)):
        for x in v:
            finite_numbers(name, x)
    elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{name} must hold finite numbers, not {v!r}")


def positive_definite(name: str, v: Optional[list]) -> Optional[list]:
    """Q/R given as a diagonal (list of numbers) or a full matrix (list of lists); must be positive definite."""
    if v is None:
        return v
    finite_numbers(name, v)
    try:
        M = np.diag(v) if np.ndim(v) == 1 else np.asarray(v, float)
    except ValueError:  # ragged: numbers mixed with rows, rows of different lengths
        M = np.zeros(0)
    if M.ndim != 2 or M.shape[0] != M.shape[1] or not M.size:
        raise ValueError(f"{name} must be a diagonal list or a square matrix")
    if not np.allclose(M, M.T) or np.linalg.eigvalsh(0.5 * (M + M.T)).min() <= 0:
        raise ValueError(f"{name} must be symmetric positive definite")
    return v


def weight_size(name: str, v: Optional[list], size: int, what: str) -> None:
    """Q or R (a diagonal list or a square matrix, `positive_definite` checked it) is `size` x `size`: one row per
    state or input of the plant (`what` says whose, e.g. "the quadrotor_altitude plant has 2 states")."""
    if v is None:
        return
    got = (len(v), len(v)) if np.ndim(v) == 1 else shape_of(v)
    if got != (size, size):
        raise ValueError(f"{name}: expected {size} x {size} (or a diagonal of {size}): {what}; got "
                         f"{'a diagonal of ' + str(len(v)) if np.ndim(v) == 1 else f'shape {got}'}")


def plural(k: int, word: str) -> str:
    return f"{k} {word}" + ("" if k == 1 else "s")


class CostWeights(Model):
    """Performance weights the runs are scored with (controllers default to them)."""

    Q: list[Any] = [1.0, 0.3]
    R: list[Any] = [0.4]

    _q = field_validator("Q")(lambda v: positive_definite("Q", v))
    _r = field_validator("R")(lambda v: positive_definite("R", v))


def shape_of(v) -> tuple:
    """The numpy shape of a (nested) list."""
    return np.asarray(v, float).shape


def load_target(path: str):
    """The object a dotted path `pkg.module.Name` (or `pkg.module:Name`) names."""
    import importlib
    mod, _, attr = path.replace(":", ".").rpartition(".")
    if not mod:
        raise ValueError(f"_target_: {path!r} is not a dotted path pkg.module.Class")
    try:
        return getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"_target_: cannot import {path!r} ({type(e).__name__}: {e})") from None


class Prior(Model):
    """Theta_0 as a box (lower, upper) or as H theta <= h (its bounding box seeds the hypercube/box estimator)."""

    lower: Optional[list[float]] = None
    upper: Optional[list[float]] = None
    H: Optional[list[list[float]]] = None
    h: Optional[list[float]] = None

    def box(self):
        if self.lower is not None:
            return np.asarray(self.lower, float), np.asarray(self.upper, float)
        if self.H is not None:
            from .polytope import Polytope
            return Polytope(np.asarray(self.H, float), np.asarray(self.h, float)).bounding_box()
        return None


class SolverCfg(Model):
    eps: Annotated[float, Field(gt=0, lt=1e-2)] = 1e-8
    max_iter: Annotated[int, Field(ge=10)] = 200


class MPCBase(Model):
    """What the MPC controllers share: horizon, weights (None: the plant's), QP solver settings."""

    description: str = ""
    horizon: Annotated[int, Field(ge=1, le=500)] = 20
    Q: Optional[list[Any]] = None  # None: the plant's cost weights
    R: Optional[list[Any]] = None
    solver: SolverCfg = SolverCfg()
    carry_over: bool = True

    _q = field_validator("Q")(lambda v: positive_definite("Q", v))
    _r = field_validator("R")(lambda v: positive_definite("R", v))


class TubeDesignCfg(MPCBase):
    """The settings every tube method shares (docs/extending.md 0.1): the offline design of K, P and X0 that
    runner/design.py computes and caches (lam, sdp_rate, max_facets, design, block_pole, block_shares) and the
    options of the shared tube algebra (rho_mode, rowwise, adapt). A tube method's Config subclasses it, narrows
    `name` and adds its own options with their checks; nothing here names a method."""

    name: str
    lam: Union[Annotated[float, Field(gt=0, lt=1)], Literal["auto"]] = "auto"
    sdp_rate: Optional[Annotated[float, Field(gt=0, lt=1)]] = 0.57
    rho_mode: Literal["min", "lambda", "kohler"] = "min"
    rowwise: bool = False
    adapt: bool = True
    max_facets: Annotated[int, Field(ge=3)] = 200
    # K, P, X0: sdp (SDP 2.19 + the joint lambda-contractive recursion) | block (pole placement per decoupled block
    # of the plant and a product X0, core.design.block_design) | auto (block where the plant declares blocks)
    design: Literal["auto", "sdp", "block"] = "auto"
    block_pole: Annotated[float, Field(gt=0, lt=1)] = 0.7  # block design: closed-loop poles pole * (1 .. 0.8)
    block_shares: Optional[list[Annotated[float, Field(gt=0)]]] = None  # input margin per block; None: the plant's

    @model_validator(mode="after")
    def _check_design(self):
        if self.sdp_rate is not None and self.lam != "auto" and self.sdp_rate >= self.lam:
            raise ValueError(f"sdp_rate: {self.sdp_rate} must be below lam={self.lam}: a lambda-contractive X0 "
                             "needs the closed loop to contract faster than lambda")
        if self.block_shares is not None and sum(self.block_shares) > 1 + 1e-12:
            raise ValueError(f"block_shares: {self.block_shares} sum to more than 1 (each input's margin is split)")
        return self
