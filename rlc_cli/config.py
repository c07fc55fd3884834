"""pydantic models of the composed Hydra config. Every value is checked before anything runs.

`validate(dict) -> RunConfig` raises `ConfigError` (a Hydra CompactHydraException: printed without a traceback)
whose message names every offending field with its value. The CLI validates every job of a sweep before Hydra
creates a directory, and the job validates again (the same function) before it simulates.
"""

from __future__ import annotations

import re
from typing import Annotated, Any, Literal, Optional, Union

import numpy as np
from hydra.errors import CompactHydraException
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator


class ConfigError(CompactHydraException):
    """An invalid configuration (message names the field and the value)."""


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


PosFloat = Annotated[float, Field(gt=0)]


def _pd(name: str, v: Optional[list]) -> Optional[list]:
    """Q/R given as a diagonal (list of numbers) or a full matrix (list of lists); must be positive definite."""
    if v is None:
        return v
    M = np.diag(v) if np.ndim(v) == 1 else np.asarray(v, float)
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise ValueError(f"{name} must be a diagonal list or a square matrix")
    if not np.allclose(M, M.T) or np.linalg.eigvalsh(0.5 * (M + M.T)).min() <= 0:
        raise ValueError(f"{name} must be symmetric positive definite")
    return v


# ---------------------------------------------------------------------------------------------- plant
class CostWeights(_M):
    Q: list[Any] = [1.0, 0.3]
    R: list[Any] = [0.4]

    _q = field_validator("Q")(lambda v: _pd("Q", v))
    _r = field_validator("R")(lambda v: _pd("R", v))


class QuadrotorAltitudeCfg(_M):
    name: Literal["quadrotor_altitude"]
    description: str = ""
    dt: PosFloat = 0.1
    g: PosFloat = 9.81
    mass: PosFloat = 0.032
    mass_prior: tuple[PosFloat, PosFloat] = (0.027, 0.037)
    discretization: Literal["zoh", "euler"] = "zoh"
    a_max: Annotated[float, Field(ge=0)] = 0.384
    disturbance: Literal["uniform", "vertex", "acceleration", "none"] = "uniform"
    z_ref: float = 0.8
    z_min: float = 0.1
    z_max: float = 1.5
    vz_max: PosFloat = 10.0
    thrust_max: PosFloat = 0.6388
    x0: tuple[float, float] = (0.4, 0.0)
    cost: CostWeights = CostWeights()

    @model_validator(mode="after")
    def _check(self):
        lo, hi = self.mass_prior
        if not lo < hi:
            raise ValueError(f"mass_prior: must be increasing (got {list(self.mass_prior)})")
        if not lo <= self.mass <= hi:
            raise ValueError(f"mass: the true mass {self.mass} is outside mass_prior {list(self.mass_prior)}: "
                             "theta* must lie in Theta_0")
        if not self.z_min < self.z_ref < self.z_max:
            raise ValueError(f"z_ref: {self.z_ref} must lie strictly inside [z_min, z_max] = [{self.z_min}, "
                             f"{self.z_max}]")
        if not self.z_min <= self.x0[0] <= self.z_max or abs(self.x0[1]) > self.vz_max:
            raise ValueError(f"x0: {list(self.x0)} violates the state constraints")
        if self.thrust_max <= self.g * hi:
            raise ValueError(f"thrust_max: {self.thrust_max} N cannot hover the heaviest prior mass {hi} kg")
        return self


Plant = Annotated[Union[QuadrotorAltitudeCfg], Field(discriminator="name")]


# ---------------------------------------------------------------------------------------------- uncertainty
class Prior(_M):
    lower: Optional[list[float]] = None
    upper: Optional[list[float]] = None


class LMSCfg(_M):
    mu: Optional[PosFloat] = None  # None: 0.9 / sup ||D||^2 (spec A.4, PROPOSED)
    policy: Literal["enforce", "warn"] = "enforce"


class SetMembershipCfg(_M):
    name: Literal["set_membership"]
    description: str = ""
    shape: Literal["hypercube"] = "hypercube"
    prior: Prior = Prior()
    lms: LMSCfg = LMSCfg()


Uncertainty = Annotated[Union[SetMembershipCfg], Field(discriminator="name")]


# ---------------------------------------------------------------------------------------------- controllers
class SolverCfg(_M):
    eps: Annotated[float, Field(gt=0, lt=1e-2)] = 1e-8
    max_iter: Annotated[int, Field(ge=10)] = 200


class _MPCBase(_M):
    description: str = ""
    horizon: Annotated[int, Field(ge=1, le=500)] = 20
    Q: Optional[list[Any]] = None  # None: the plant's cost weights
    R: Optional[list[Any]] = None
    solver: SolverCfg = SolverCfg()
    carry_over: bool = True

    _q = field_validator("Q")(lambda v: _pd("Q", v))
    _r = field_validator("R")(lambda v: _pd("R", v))


class NominalMPCCfg(_MPCBase):
    name: Literal["nominal_mpc"]
    theta: Optional[list[float]] = None  # None: the prior centre
    oracle: bool = False  # true: the true initial parameter ("perfect model knowledge" reference)


class LambdaTubeCfg(_MPCBase):
    name: Literal["lambda_tube", "robust_tube"]
    lam: Annotated[float, Field(gt=0, lt=1)] = 0.6
    sdp_rate: Optional[Annotated[float, Field(gt=0, lt=1)]] = 0.57
    rho_mode: Literal["min", "lambda", "kohler"] = "min"
    rowwise: bool = False
    adapt: bool = True
    max_facets: Annotated[int, Field(ge=3)] = 200

    @model_validator(mode="after")
    def _check(self):
        if self.sdp_rate is not None and self.sdp_rate >= self.lam:
            raise ValueError(f"sdp_rate: {self.sdp_rate} must be below lam={self.lam}: a lambda-contractive X0 "
                             "needs the closed loop to contract faster than lambda")
        if self.name == "robust_tube" and self.adapt:
            raise ValueError("adapt: robust_tube is lambda_tube without learning, adapt must be false")
        return self


Controller = Annotated[Union[NominalMPCCfg, LambdaTubeCfg], Field(discriminator="name")]


# ---------------------------------------------------------------------------------------------- scenario, runner
class MassDropCfg(_M):
    name: Literal["mass_drop"]
    description: str = ""
    at: Optional[Annotated[float, Field(ge=0)]] = None  # release time [s]; None: no release
    package_mass: Annotated[float, Field(ge=0)] = 0.005


Scenario = Annotated[Union[MassDropCfg], Field(discriminator="name")]


class RunnerCfg(_M):
    name: str = "default"
    description: str = ""
    iterations: Annotated[int, Field(ge=1, le=100000)] = 1
    steps: Annotated[int, Field(ge=1, le=10_000_000)] = 150
    reset: Literal["reset", "continuous"] = "reset"
    progress: Literal["auto", "always", "never"] = "auto"
    cache_dir: Optional[str] = "runs/.cache"


class LoggingCfg(_M):
    name: str = "default"
    description: str = ""
    parquet: bool = True
    rerun: bool = True
    rerun_horizon: bool = True  # log the predicted tube/trajectory every step
    print_summary: bool = True


class RunConfig(_M):
    plant: Plant
    uncertainty: Uncertainty
    controller: Controller
    scenario: Scenario
    runner: RunnerCfg = RunnerCfg()
    logging: LoggingCfg = LoggingCfg()
    seed: Annotated[int, Field(ge=0)] = 0
    out_dir: Optional[str] = None

    @model_validator(mode="after")
    def _cross(self):
        pr = self.uncertainty.prior
        if (pr.lower is None) != (pr.upper is None):
            raise ValueError("uncertainty.prior: give both lower and upper, or neither")
        if pr.lower is not None:
            lo, hi = np.asarray(pr.lower), np.asarray(pr.upper)
            if lo.shape != hi.shape or lo.size != 1:
                raise ValueError("uncertainty.prior: lower/upper must have one entry per parameter (1 for "
                                 f"{self.plant.name})")
            if np.any(lo >= hi):
                raise ValueError(f"uncertainty.prior: empty, lower {pr.lower} >= upper {pr.upper}")
            th = 1.0 / self.plant.mass
            if not (lo[0] <= th <= hi[0]):
                raise ValueError(f"uncertainty.prior: [{lo[0]}, {hi[0]}] does not contain the true theta = 1/m = "
                                 f"{th:.4g}")
        if self.controller.name == "nominal_mpc" and self.controller.theta is not None \
                and len(self.controller.theta) != 1:
            raise ValueError("controller.theta: must have one entry per parameter")
        return self


_TAGS = {"quadrotor_altitude", "set_membership", "nominal_mpc", "lambda_tube", "robust_tube", "mass_drop",
         "function-after[_check(), QuadrotorAltitudeCfg]"}


def _loc(err) -> str:
    parts = [str(p) for p in err["loc"] if str(p) not in _TAGS and not str(p).startswith("function-")]
    return ".".join(parts) or "<root>"


def format_errors(e: ValidationError) -> str:
    lines = []
    for err in e.errors():
        msg = err["msg"].removeprefix("Value error, ")
        inp = err.get("input")
        loc = _loc(err)
        m = re.match(r"^([A-Za-z_][\w.]*): (.*)$", msg, re.S)
        if m and isinstance(inp, dict):  # a cross-field check that names its field
            loc = m.group(1) if loc == "<root>" else f"{loc}.{m.group(1)}"
            msg = m.group(2)
        shown = "" if isinstance(inp, dict) else f" (got {inp!r})"
        lines.append(f"  {loc}: {msg}{shown}")
    return "invalid config:\n" + "\n".join(lines)


def validate(data: dict) -> RunConfig:
    data = {k: v for k, v in data.items() if k != "hydra"}
    try:
        return RunConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_errors(e)) from None
