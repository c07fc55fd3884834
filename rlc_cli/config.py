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
from pydantic import (BaseModel, ConfigDict, Discriminator, Field, Tag, ValidationError, field_validator,
                      model_validator)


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
    """Performance weights the runs are scored with (controllers default to them)."""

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


    def n_params(self) -> int:
        return 1

    def theta_true0(self) -> np.ndarray:
        return np.array([1.0 / self.mass])

    def default_prior(self, scenario=None):
        from .plants.quadrotor_altitude import altitude_prior
        return altitude_prior(self.mass_prior, scenario, self.mass)


class QuadrotorDecoupledCfg(QuadrotorAltitudeCfg):
    """The decoupled architecture on the full 12-state Crazyflie (spec E.4): altitude RAMPC on (z, z_dot) with the
    collective thrust, x/y/yaw by the flight code's rate-mode LQR at `loop_dt` (plants/quadrotor_decoupled.py)."""

    name: Literal["quadrotor_decoupled"]
    loop_dt: PosFloat = 0.005  # the inner loop (LQR + rate loop) period [s] (200 Hz)
    h: PosFloat = 0.001  # RK4 step of the truth [s]
    w_margin: Annotated[float, Field(ge=0)] = 0.05  # acceleration added to W for the tilt/linearisation error
    position0: tuple[float, float] = (0.1, -0.1)  # initial x, y [m] (z from x0)
    yaw0: float = 0.2
    xy_ref: tuple[float, float] = (0.0, 0.0)
    yaw_ref: float = 0.0
    noise: bool = False  # bounded measurement noise (spec D.1): the SME inflates, the tube starts around it
    noise_bounds: tuple[PosFloat, PosFloat, PosFloat, PosFloat] = (0.01, 0.02, 0.0044, 0.02)  # pos, vel, ang, rate

    @model_validator(mode="after")
    def _check_loop(self):
        k = self.dt / self.loop_dt
        if abs(k - round(k)) > 1e-9 or k < 1:
            raise ValueError(f"loop_dt: the MPC period dt={self.dt} must be a multiple of loop_dt={self.loop_dt}")
        if self.h > self.loop_dt:
            raise ValueError(f"h: the integration step {self.h} must not exceed loop_dt={self.loop_dt}")
        return self


class QuadrotorCfg(_M):
    """The direct architecture (spec E.4): one MPC over 12 states and 4 rotor thrusts (plants/quadrotor_direct.py)."""

    name: Literal["quadrotor"]
    description: str = ""
    dt: PosFloat = 0.1
    h: PosFloat = 0.001
    g: PosFloat = 9.81
    mass: PosFloat = 0.032
    mass_prior: tuple[PosFloat, PosFloat] = (0.027, 0.037)
    discretization: Literal["zoh", "euler"] = "zoh"
    a_max: Annotated[float, Field(ge=0)] = 0.384  # disturbance acceleration bound per axis [m/s^2]
    w_margin: Annotated[float, Field(ge=0)] = 0.1  # linearisation error on the translational rows [m/s^2]
    w_attitude: Annotated[float, Field(ge=0)] = 0.002  # W on the angle rows [rad]
    w_rate: Annotated[float, Field(ge=0)] = 0.05  # W on the body-rate rows [rad/s]
    disturbance: Literal["uniform", "vertex", "none"] = "uniform"
    disturbance_axes: Literal["z", "xyz"] = "z"  # where a_max acts: z (the flight code's W, spec E.4) | xyz
    motor_tau: Optional[PosFloat] = None  # first-order motor lag [s]; null: ideal motors
    xy_max: PosFloat = 0.7
    z_ref: float = 0.8
    z_min: float = 0.1
    z_max: float = 1.5
    v_max: PosFloat = 10.0
    angle_max: PosFloat = 1.5707963
    rotor_thrust_max: PosFloat = 0.1597
    position0: tuple[float, float, float] = (0.1, -0.1, 0.6)
    yaw0: float = 0.0
    noise: bool = False
    cost: CostWeights = CostWeights(Q=[0.9, 0.9, 1.0, 0.3, 0.3, 0.3, 0.05, 0.05, 0.1, 0.02, 0.02, 0.02], R=[0.4] * 4)

    def n_params(self, scenario=None) -> int:
        return len(self.default_prior(scenario)[0])

    def theta_true0(self, scenario=None) -> np.ndarray:
        lo, hi = self.default_prior(scenario)
        kind = _direct_kind(scenario)
        if kind in ("mass", "wind"):
            th = np.zeros(len(lo))
            th[0] = 1.0 / self.mass
            return th
        return np.array([1.0 / self.mass, 1.0]) if kind == "power_loss" else np.array([1.0])

    def default_prior(self, scenario=None):
        from .plants.quadrotor_direct import direct_prior
        return direct_prior(self, scenario, _direct_kind(scenario))

    @model_validator(mode="after")
    def _check(self):
        lo, hi = self.mass_prior
        if not lo < hi or not lo <= self.mass <= hi:
            raise ValueError(f"mass: {self.mass} must lie in an increasing mass_prior {list(self.mass_prior)}")
        if not self.z_min < self.z_ref < self.z_max:
            raise ValueError(f"z_ref: {self.z_ref} must lie strictly inside [z_min, z_max]")
        if 4 * self.rotor_thrust_max <= self.g * hi:
            raise ValueError(f"rotor_thrust_max: 4 x {self.rotor_thrust_max} N cannot hover {hi} kg")
        x, y, z = self.position0
        if max(abs(x), abs(y)) > self.xy_max or not self.z_min <= z <= self.z_max:
            raise ValueError(f"position0: {list(self.position0)} violates the position constraints")
        return self


def _direct_kind(scenario) -> str:
    name = getattr(scenario, "name", "none")
    if name == "wind":
        return "wind" if scenario.mode == "parameter" else "mass"
    return name if name in ("rotor_failure", "power_loss") else "mass"


QUADROTOR_PLANTS = {"quadrotor_altitude", "quadrotor_decoupled", "quadrotor"}

Matrix = list[list[float]]


def _shape(v) -> tuple:
    return np.asarray(v, float).shape


class _UserPlantCfg(_M):
    """What the user plants share: theta_true and an optional own prior (prior_lower/prior_upper)."""

    theta_true: list[float]
    prior_lower: Optional[list[float]] = None
    prior_upper: Optional[list[float]] = None

    def n_params(self) -> int:
        return len(self.theta_true)

    def theta_true0(self) -> np.ndarray:
        return np.asarray(self.theta_true, float)

    def default_prior(self):
        if self.prior_lower is None or self.prior_upper is None:
            return None
        return np.asarray(self.prior_lower, float), np.asarray(self.prior_upper, float)

    @model_validator(mode="after")
    def _prior_pair(self):
        if (self.prior_lower is None) != (self.prior_upper is None):
            raise ValueError("prior_lower: give prior_lower and prior_upper together")
        return self


class LinearCfg(_UserPlantCfg):
    """A user's affine-in-theta plant x+ = A(th) x + B(th) u + E(th) + w (rlc_cli/plants/linear.py)."""

    name: Literal["linear"]
    description: str = ""
    dt: PosFloat = 1.0
    A0: Matrix
    A: list[Matrix] = []
    B0: Matrix
    B: list[Matrix] = []
    E0: Optional[list[float]] = None
    E: list[list[float]] = []
    w_max: Optional[list[Annotated[float, Field(ge=0)]]] = None
    W_H: Optional[Matrix] = None
    W_h: Optional[list[float]] = None
    x_min: Optional[list[float]] = None
    x_max: Optional[list[float]] = None
    u_min: Optional[list[float]] = None
    u_max: Optional[list[float]] = None
    F: Optional[Matrix] = None
    G: Optional[Matrix] = None
    x0: Optional[list[float]] = None
    x_ref: Optional[list[float]] = None
    state_names: Optional[list[str]] = None
    input_names: Optional[list[str]] = None
    param_names: Optional[list[str]] = None
    disturbance: Literal["uniform", "vertex", "none"] = "uniform"
    cost: Optional[CostWeights] = None

    def x_bounds(self):
        n = _shape(self.A0)[0]
        hi = np.asarray(self.x_max, float) if self.x_max is not None else np.full(n, np.inf)
        lo = np.asarray(self.x_min, float) if self.x_min is not None else -hi
        return lo, hi

    def u_bounds(self):
        m = _shape(self.B0)[1]
        hi = np.asarray(self.u_max, float) if self.u_max is not None else np.full(m, np.inf)
        lo = np.asarray(self.u_min, float) if self.u_min is not None else -hi
        return lo, hi

    def W_polytope(self, n: int):
        from .core.polytope import Polytope
        if self.W_H is not None:
            return Polytope(np.asarray(self.W_H, float), np.asarray(self.W_h, float))
        w = np.asarray(self.w_max, float) if self.w_max is not None else np.zeros(n)
        return Polytope.box(-w, w)

    @model_validator(mode="after")
    def _check(self):
        from .core.polytope import Polytope
        sA0 = _shape(self.A0)
        if len(sA0) != 2 or sA0[0] != sA0[1] or sA0[0] == 0:
            raise ValueError(f"A0: expected a square n x n matrix, got shape {sA0}")
        n = sA0[0]
        sB0 = _shape(self.B0)
        if len(sB0) != 2 or sB0[0] != n or sB0[1] == 0:
            raise ValueError(f"B0: expected shape ({n}, m) (n = {n} rows, from A0), got {sB0}")
        m = sB0[1]
        p = len(self.theta_true)
        if p == 0:
            raise ValueError("theta_true: at least one parameter is needed")
        for key, lst, shp in (("A", self.A, (n, n)), ("B", self.B, (n, m)), ("E", self.E, (n,))):
            if lst and len(lst) != p:
                raise ValueError(f"{key}: expected one matrix per parameter ({p}, from theta_true), got {len(lst)}")
            for i, M in enumerate(lst):
                if _shape(M) != shp:
                    raise ValueError(f"{key}: entry {i} must have shape {shp}, got {_shape(M)}")
        if not (self.A or self.B or self.E):
            raise ValueError("A: at least one of A, B, E must depend on theta (give A_i, B_i or E_i)")
        for j in range(p):
            parts = [np.asarray(lst[j], float) for lst in (self.A, self.B, self.E) if lst]
            if all(np.all(M == 0) for M in parts):
                raise ValueError(f"theta_true: parameter {j} has no effect (A_{j}, B_{j}, E_{j} are all zero)")
        for key, v, size in (("E0", self.E0, n), ("x0", self.x0, n), ("x_ref", self.x_ref, n),
                             ("x_min", self.x_min, n), ("x_max", self.x_max, n), ("u_min", self.u_min, m),
                             ("u_max", self.u_max, m), ("w_max", self.w_max, n)):
            if v is not None and _shape(v) != (size,):
                raise ValueError(f"{key}: expected {size} entries, got shape {_shape(v)}")
        for key, names, size in (("state_names", self.state_names, n), ("input_names", self.input_names, m),
                                 ("param_names", self.param_names, p)):
            if names is not None and (len(names) != size or len(set(names)) != size):
                raise ValueError(f"{key}: expected {size} distinct names, got {names}")
        if self.W_H is not None or self.W_h is not None:
            if self.W_H is None or self.W_h is None:
                raise ValueError("W_H: give W_H and W_h together")
            if _shape(self.W_H)[1:] != (n,) or _shape(self.W_h) != (_shape(self.W_H)[0],):
                raise ValueError(f"W_H: expected shape (r, {n}) with W_h of r entries, got {_shape(self.W_H)} and "
                                 f"{_shape(self.W_h)}")
            if self.w_max is not None:
                raise ValueError("w_max: give W as a box (w_max) or as W_H w <= W_h, not both")
            if np.any(np.asarray(self.W_h, float) < 0):
                raise ValueError("W_h: W must contain w = 0 (every entry of W_h must be >= 0)")
            if not Polytope(np.asarray(self.W_H, float), np.asarray(self.W_h, float)).is_bounded():
                raise ValueError("W_H: W is unbounded")
        if self.F is not None:
            if _shape(self.F)[1:] != (n,):
                raise ValueError(f"F: expected shape (r, {n}), got {_shape(self.F)}")
            if self.G is not None and _shape(self.G) != (_shape(self.F)[0], m):
                raise ValueError(f"G: expected shape ({_shape(self.F)[0]}, {m}) (one row per row of F), got "
                                 f"{_shape(self.G)}")
        elif self.G is not None:
            raise ValueError("G: give F (one row per constraint) with G")
        lo, hi = self.x_bounds()
        if np.any(lo >= hi):
            raise ValueError(f"x_min: must be below x_max (x_min {lo.tolist()}, x_max {hi.tolist()})")
        ulo, uhi = self.u_bounds()
        if np.any(ulo >= uhi):
            raise ValueError(f"u_min: must be below u_max (u_min {ulo.tolist()}, u_max {uhi.tolist()})")
        # the state constraint set must be bounded (tube shapes X0 and gain bounds need it)
        rows_H, rows_h = [], []
        for i in range(n):
            if np.isfinite(hi[i]):
                rows_H.append(np.eye(n)[i]); rows_h.append(hi[i])
            if np.isfinite(lo[i]):
                rows_H.append(-np.eye(n)[i]); rows_h.append(-lo[i])
        if self.F is not None:
            G = np.asarray(self.G, float) if self.G is not None else np.zeros((_shape(self.F)[0], m))
            for r, row in enumerate(np.asarray(self.F, float)):
                if np.all(G[r] == 0):
                    rows_H.append(row); rows_h.append(1.0)
        if not rows_H or not Polytope(np.array(rows_H), np.array(rows_h)).is_bounded():
            raise ValueError("x_max: the state constraint set is unbounded; bound every state with x_min/x_max or "
                             "state rows of F")
        x_ref = np.asarray(self.x_ref, float) if self.x_ref is not None else np.zeros(n)
        x0 = np.asarray(self.x0, float) if self.x0 is not None else x_ref
        if np.any(x0 > hi) or np.any(x0 < lo):
            raise ValueError(f"x0: {x0.tolist()} violates the state bounds")
        if np.any(x_ref >= hi) or np.any(x_ref <= lo):
            raise ValueError(f"x_ref: {x_ref.tolist()} must lie strictly inside the state bounds")
        if self.cost is not None:
            for key, M, size in (("cost.Q", self.cost.Q, n), ("cost.R", self.cost.R, m)):
                if (np.diag(M) if np.ndim(M) == 1 else np.asarray(M, float)).shape != (size, size):
                    raise ValueError(f"{key}: expected {size} x {size} (or a diagonal of {size}), got {_shape(M)}")
        return self


class ControlAffineCfg(_UserPlantCfg):
    """x+ = x + F(x, u) + G(x, u) th + d from callables (rlc_cli/plants/control_affine.py)."""

    name: Literal["control_affine"]
    description: str = ""
    dt: PosFloat = 1.0
    F: str
    G: str
    d_max: list[Annotated[float, Field(ge=0)]]
    x_min: Optional[list[float]] = None
    x_max: list[float]
    u_min: Optional[list[float]] = None
    u_max: list[float]
    x0: list[float]
    x_ref: Optional[list[float]] = None
    state_names: Optional[list[str]] = None
    input_names: Optional[list[str]] = None
    param_names: Optional[list[str]] = None
    disturbance: Literal["uniform", "vertex", "none"] = "uniform"

    def x_bounds(self):
        hi = np.asarray(self.x_max, float)
        return (np.asarray(self.x_min, float) if self.x_min is not None else -hi), hi

    def u_bounds(self):
        hi = np.asarray(self.u_max, float)
        return (np.asarray(self.u_min, float) if self.u_min is not None else -hi), hi

    @model_validator(mode="after")
    def _check(self):
        n, m = len(self.x_max), len(self.u_max)
        for key in ("F", "G"):
            try:
                fn = load_target(getattr(self, key))
            except ValueError as e:
                raise ValueError(f"{key}: {str(e).split(': ', 1)[-1]}") from None
            if not callable(fn):
                raise ValueError(f"{key}: {getattr(self, key)!r} is not callable")
        for key, v, size in (("x_min", self.x_min, n), ("x0", self.x0, n), ("x_ref", self.x_ref, n),
                             ("d_max", self.d_max, n), ("u_min", self.u_min, m)):
            if v is not None and len(v) != size:
                raise ValueError(f"{key}: expected {size} entries, got {len(v)}")
        lo, hi = self.x_bounds()
        if np.any(lo >= hi):
            raise ValueError("x_min: must be below x_max")
        ulo, uhi = self.u_bounds()
        if np.any(ulo >= uhi):
            raise ValueError("u_min: must be below u_max")
        if np.any(np.asarray(self.x0) < lo) or np.any(np.asarray(self.x0) > hi):
            raise ValueError(f"x0: {self.x0} violates the state bounds")
        if self.x_ref is not None and (np.any(np.asarray(self.x_ref) <= lo) or np.any(np.asarray(self.x_ref) >= hi)):
            raise ValueError(f"x_ref: {self.x_ref} must lie strictly inside the state bounds")
        return self


class BrakeCfg(_M):
    """The bilinear brake of ch. 3 (rlc_cli/plants/brake.py): x+ = (1-a) x - b x u1 + c u2 + g theta^{k mod n_c} + v."""

    name: Literal["brake"]
    description: str = ""
    dt: PosFloat = 1.0
    theta: list[float] = [1.0, 3.9, 2.8, -0.8, -1.9]  # the n_c-periodic true parameter (sec. 3.6)
    decay: Annotated[float, Field(gt=0, lt=1)] = 0.15
    brake_gain: PosFloat = 0.01
    engine_gain: PosFloat = 0.05
    theta_gain: float = 0.3
    v_max: Annotated[float, Field(ge=0)] = 0.1
    noise: Literal["sign", "uniform", "worst", "none"] = "sign"
    x_min: float = -10.0
    x_max: float = 10.0
    brake_max: PosFloat = 30.0
    engine_max: PosFloat = 10.0
    x0: float = 0.0
    x_ref: Union[float, list[float]] = 6.154
    fuel_weight: Annotated[float, Field(ge=0)] = 0.1  # as printed; 0.05 is the calibrated reading
    rate_weight: Annotated[float, Field(ge=0)] = 1.5
    prior_centre: float = 0.9
    prior_radius: PosFloat = 3.5

    def n_params(self) -> int:
        return 1

    def theta_true0(self) -> np.ndarray:
        return np.array([self.theta[0]])

    def default_prior(self):
        return np.array([self.prior_centre - self.prior_radius]), np.array([self.prior_centre + self.prior_radius])

    @model_validator(mode="after")
    def _check(self):
        if not self.theta:
            raise ValueError("theta: give the periodic schedule (at least one value)")
        if isinstance(self.x_ref, list) and len(self.x_ref) not in (1, len(self.theta)):
            raise ValueError(f"x_ref: a constant or one value per phase ({len(self.theta)}), got {len(self.x_ref)}")
        if not self.x_min < self.x0 < self.x_max:
            raise ValueError(f"x0: {self.x0} must lie inside [x_min, x_max] = [{self.x_min}, {self.x_max}]")
        if self.brake_gain * self.brake_max > 2 * (1 - self.decay):
            raise ValueError("brake_gain: b u1_max must be <= 2 (1 - decay) for the error dynamics to contract")
        far = [t for t in self.theta if abs(t - self.prior_centre) > self.prior_radius]
        if far:
            raise ValueError(f"prior_radius: Theta_0 = B({self.prior_centre}, {self.prior_radius}) does not contain "
                             f"the true theta {far}")
        return self


class MassSpringCfg(_M):
    """Ch. 2 mass-spring-damper (rlc_cli/plants/mass_spring.py): true (2.36) vs model (2.37), free sample periods."""

    name: Literal["mass_spring_damper"]
    description: str = ""
    n_samples: Annotated[int, Field(ge=2, le=1000)] = 80
    u_max: PosFloat = 40.0
    tau_max: PosFloat = 1.0
    waypoints: list[tuple[int, float]] = [(40, 1.0), (80, 0.0)]  # (k of y_k = C z_k, target), (2.39)
    band: PosFloat = 0.2
    T0: PosFloat = 1.0  # the initial trial duration: tau_k = T0 / n, u = 0

    def n_params(self) -> int:
        return 0

    def theta_true0(self) -> np.ndarray:
        return np.zeros(0)

    def default_prior(self):
        return np.zeros(0), np.zeros(0)

    @model_validator(mode="after")
    def _check(self):
        ks = [k for k, _ in self.waypoints]
        if not self.waypoints or any(not 1 <= k <= self.n_samples for k in ks) or len(set(ks)) != len(ks):
            raise ValueError(f"waypoints: sample indices must be distinct and in 1..n_samples={self.n_samples} "
                             f"(got {ks})")
        if self.T0 / self.n_samples > self.tau_max:
            raise ValueError(f"T0: {self.T0} s over {self.n_samples} samples exceeds tau_max={self.tau_max}")
        return self


class CartPendulumCfg(_M):
    """Ch. 4 cart-pendulum (rlc_cli/plants/cart_pendulum.py): dt = 0.04, drag theta(p_dot) unknown to the controller."""

    name: Literal["cart_pendulum"]
    description: str = ""
    phi_max: PosFloat = 0.52
    phi_dot_max: PosFloat = 1.57
    p_max: PosFloat = 200.0
    p_dot_max: PosFloat = 2.5
    u_max: PosFloat = 5.0
    noise: Annotated[float, Field(ge=0)] = 0.001  # M_d: ||d_t||_2 <= M_d, uniform in the 4-ball
    x0: list[float] = [0.0, 0.0, 0.0, 0.0]
    drag_a: Annotated[float, Field(ge=0)] = 0.1  # theta = a exp(-b / (p_dot^2 + eps)) p_dot^2 + base
    drag_b: Annotated[float, Field(ge=0)] = 8.0
    drag_eps: PosFloat = 0.01
    drag_base: float = 0.9
    prior_centre: float = 1.0  # Theta^0_{X_i} = B(1, 0.99) for every cell (sec. 4.5)
    prior_radius: PosFloat = 0.99

    def n_params(self) -> int:
        return 1

    def theta_true0(self) -> np.ndarray:
        return np.array([self.drag_base])

    def default_prior(self):
        return np.array([self.prior_centre - self.prior_radius]), np.array([self.prior_centre + self.prior_radius])

    @model_validator(mode="after")
    def _check(self):
        if len(self.x0) != 4:
            raise ValueError(f"x0: (phi, phi_dot, p, p_dot), 4 values (got {len(self.x0)})")
        hi = np.array([self.phi_max, self.phi_dot_max, self.p_max, self.p_dot_max])
        if np.any(np.abs(self.x0) > hi):
            raise ValueError(f"x0: {self.x0} violates the state bounds")
        from .plants.cart_pendulum import theta_true
        v = np.linspace(-self.p_dot_max, self.p_dot_max, 2001)
        th = theta_true(v, self.drag_a, self.drag_b, self.drag_eps, self.drag_base)
        if np.any(np.abs(th - self.prior_centre) > self.prior_radius):
            raise ValueError(f"prior_radius: B({self.prior_centre}, {self.prior_radius}) does not contain theta(p_dot) "
                             f"over |p_dot| <= {self.p_dot_max} (range [{th.min():.4f}, {th.max():.4f}])")
        return self


class PluginCfg(BaseModel):
    """A class from any importable package: `_target_: pkg.module.Class` plus the class's own settings, which its
    `Config` (a pydantic model, optional) validates."""

    model_config = ConfigDict(extra="allow", frozen=True, populate_by_name=True)
    target: str = Field(alias="_target_")
    name: str
    description: str = ""

    def settings(self):
        return load_settings(self)


def load_target(path: str):
    import importlib
    mod, _, attr = path.replace(":", ".").rpartition(".")
    if not mod:
        raise ValueError(f"_target_: {path!r} is not a dotted path pkg.module.Class")
    try:
        return getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"_target_: cannot import {path!r} ({type(e).__name__}: {e})") from None


def load_settings(cfg: "PluginCfg"):
    """The plugin's settings validated by its class's `Config` model (or a plain namespace without one)."""
    from types import SimpleNamespace
    cls = load_target(cfg.target)
    data = {k: v for k, v in (cfg.model_extra or {}).items()}
    data.update(name=cfg.name, description=cfg.description)
    model = getattr(cls, "Config", None)
    if isinstance(model, type) and issubclass(model, BaseModel):
        if model.model_config.get("extra") == "forbid":  # name/description are rlc's, pass them only if declared
            for k in ("name", "description"):
                if k not in model.model_fields:
                    data.pop(k)
        try:
            return model.model_validate(data)
        except ValidationError as e:
            err = e.errors()[0]
            loc = ".".join(str(p) for p in err["loc"]) or "<root>"
            raise ValueError(f"{loc}: {err['msg']} (got {err.get('input')!r})") from None
    return SimpleNamespace(**data)


def _tag(builtin: set[str]):
    def pick(v):
        d = v if isinstance(v, dict) else getattr(v, "__dict__", {})
        if isinstance(v, PluginCfg) or (isinstance(d, dict) and "_target_" in d):
            return "plugin"
        name = d.get("name") if isinstance(d, dict) else getattr(v, "name", None)
        return name if name in builtin else "unknown"
    return pick


Plant = Annotated[Union[Annotated[QuadrotorAltitudeCfg, Tag("quadrotor_altitude")],
                        Annotated[QuadrotorDecoupledCfg, Tag("quadrotor_decoupled")],
                        Annotated[QuadrotorCfg, Tag("quadrotor")], Annotated[LinearCfg, Tag("linear")],
                        Annotated[ControlAffineCfg, Tag("control_affine")], Annotated[BrakeCfg, Tag("brake")],
                        Annotated[MassSpringCfg, Tag("mass_spring_damper")],
                        Annotated[CartPendulumCfg, Tag("cart_pendulum")], Annotated[PluginCfg, Tag("plugin")]],
                  Discriminator(_tag({"quadrotor_altitude", "quadrotor_decoupled", "quadrotor", "linear",
                                      "control_affine",
                                      "brake", "mass_spring_damper", "cart_pendulum"}),
                                custom_error_type="unknown_plant",
                                custom_error_message="unknown plant: give a built-in name or a _target_ class")]


# ---------------------------------------------------------------------------------------------- uncertainty
class Prior(_M):
    """Theta_0 as a box (lower, upper) or as H theta <= h (its bounding box seeds the hypercube/box estimator)."""

    lower: Optional[list[float]] = None
    upper: Optional[list[float]] = None
    H: Optional[list[list[float]]] = None
    h: Optional[list[float]] = None

    def box(self):
        if self.lower is not None:
            return np.asarray(self.lower, float), np.asarray(self.upper, float)
        if self.H is not None:
            from .core.polytope import Polytope
            return Polytope(np.asarray(self.H, float), np.asarray(self.h, float)).bounding_box()
        return None


class LMSCfg(_M):
    mu: Optional[PosFloat] = None  # None: 0.9 / sup ||D||^2 (spec A.4, PROPOSED)
    policy: Literal["enforce", "warn"] = "enforce"


class SetMembershipCfg(_M):
    name: Literal["set_membership"]
    description: str = ""
    shape: Literal["hypercube", "box", "auto"] = "hypercube"  # auto: hypercube if the prior widths are equal, else box
    prior: Prior = Prior()
    lms: LMSCfg = LMSCfg()
    on_breach: Literal["reinflate", "keep"] = "reinflate"  # the data falsify Theta_k (a parameter jump): restart
    breach_window: Annotated[int, Field(ge=1, le=1000)] = 1  # reinflate to Theta_0 ∩ the newest transitions


class PeriodicCfg(_M):
    """Ch. 3 Algorithm 2: one ball B(c^i, z^i) per intra-cycle index (rlc_cli/uncertainty/periodic.py)."""

    name: Literal["periodic"]
    description: str = ""
    K_omega: Annotated[float, Field(gt=0, lt=1)] = 0.99
    beta: PosFloat = 1.0
    reading: Literal["decoupled", "literal"] = "decoupled"
    centre: Optional[float] = None  # None: the plant's prior centre
    radius: Optional[PosFloat] = None


class PartitionedCfg(_M):
    """Ch. 4 sec. 4.4: one interval per cell along p_dot, per-cell estimator, Lipschitz propagation, interpolation
    (rlc_cli/uncertainty/partitioned.py)."""

    name: Literal["partitioned"]
    description: str = ""
    n_cells: Annotated[int, Field(ge=1, le=2000)] = 100
    K_omega: Annotated[float, Field(gt=0, le=1)] = 0.95
    beta: PosFloat = 0.01
    L_theta: Optional[PosFloat] = None  # None: the Lipschitz constant of the plant's theta (assumed known, 0.3170)
    interpolation: Literal["regularised", "printed"] = "regularised"
    centre_mode: Literal["const", "smooth"] = "const"
    propagate: bool = True


class NoUncertaintyCfg(_M):
    """No parameter set: the method learns from trials with a fixed (wrong) model (SQP-ILC)."""

    name: Literal["none"]
    description: str = ""


Uncertainty = Annotated[Union[SetMembershipCfg, PeriodicCfg, PartitionedCfg, NoUncertaintyCfg],
                        Field(discriminator="name")]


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
    name: Literal["lambda_tube", "robust_tube", "homothetic_tube", "efficient_homothetic", "flexible_tube"]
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
    hover_input: Literal["rigorous", "relinearised"] = "rigorous"  # spec D.2: Fix 1 (default) | the code's Fix 2
    # lambda_tube / robust_tube QP: sparse (x_hat, x_bar, v, s; PIQP) | condensed (v, s; DAQP on a working set of
    # rows, exact) | auto (condensed for n >= 8 states: the 12-state quadrotor)
    qp_form: Literal["auto", "sparse", "condensed"] = "auto"
    beta: Literal["online", "offline"] = "online"  # efficient_homothetic: dilation bound over Theta_k | lambda_i
    form: Literal["vertex", "dual"] = "vertex"  # homothetic_tube: inclusion at the set's vertices | LP dual (2.30)
    cost: Literal["quadratic", "minmax"] = "quadratic"  # flexible_tube: theta_hat quadratic | min-max LP ([2])
    reading: Literal["split", "nominal_centre"] = "split"  # efficient_homothetic: spec C.4's two readings of sec. 2.8

    @model_validator(mode="after")
    def _check(self):
        if self.sdp_rate is not None and self.lam != "auto" and self.sdp_rate >= self.lam:
            raise ValueError(f"sdp_rate: {self.sdp_rate} must be below lam={self.lam}: a lambda-contractive X0 "
                             "needs the closed loop to contract faster than lambda")
        if self.block_shares is not None and sum(self.block_shares) > 1 + 1e-12:
            raise ValueError(f"block_shares: {self.block_shares} sum to more than 1 (each input's margin is split)")
        if self.name == "robust_tube" and self.adapt:
            raise ValueError("adapt: robust_tube is lambda_tube without learning, adapt must be false")
        if self.qp_form == "condensed" and self.name not in ("lambda_tube", "robust_tube"):
            raise ValueError(f"qp_form: the condensed form is the lambda-contractive tube's; {self.name} builds its "
                             "own QP (use auto or sparse)")
        if self.cost == "minmax" and self.name != "flexible_tube":
            raise ValueError(f"cost: the min-max cost is the flexible tube's; {self.name} uses the quadratic cost")
        if self.name in ("homothetic_tube", "efficient_homothetic", "flexible_tube") and \
                self.hover_input != "rigorous":
            raise ValueError("hover_input: the homothetic tube supports the rigorous (absolute-thrust) form only")
        return self


class RAEMPCCfg(_M):
    """Ch. 3 Algorithm 3 (raempc) and its non-adaptive comparator (rempc), rlc_cli/controllers/raempc.py."""

    name: Literal["raempc", "rempc"]
    description: str = ""
    horizon: Annotated[int, Field(ge=2, le=500)] = 15  # n_h
    period: Annotated[int, Field(ge=1)] = 5  # P: solve every P steps (a multiple of n_c)
    adapt: bool = True
    switch_test: bool = True  # Alg. 3 line 5 candidate test before adopting a new model
    terminal: Literal["tightened", "none"] = "tightened"  # X_bar^f = X_bar_j (V^f = 0), or no terminal set
    oracle: bool = False  # rempc only: the true periodic theta, z = 0 (a perfect-knowledge reference)
    carry_over: bool = True
    solver: SolverCfg = SolverCfg(eps=1e-10)

    @model_validator(mode="after")
    def _check(self):
        if self.name == "rempc" and self.adapt:
            raise ValueError("adapt: rempc is raempc without adaptation, adapt must be false")
        if self.oracle and self.name != "rempc":
            raise ValueError("oracle: only rempc (no adaptation) can run with the true parameter")
        if self.period > self.horizon:
            raise ValueError(f"period: P = {self.period} must not exceed the horizon {self.horizon}")
        return self


class SQPILCCfg(_M):
    """Ch. 2 Algorithm 1 (rlc_cli/controllers/sqp_ilc.py): Table 2.1 constants and the spec's resolutions."""

    name: Literal["sqp_ilc"]
    description: str = ""
    gamma0: PosFloat = 0.1
    gamma1: PosFloat = 0.5
    gamma2: PosFloat = 2.0
    eta1: PosFloat = 0.01
    eta2: PosFloat = 0.9
    gamma_theta: PosFloat = 1e-4
    kappa_delta: PosFloat = 0.7
    kappa_mu: PosFloat = 5.0
    mu: Annotated[float, Field(gt=0, lt=1)] = 0.01
    kappa_theta: PosFloat = 1e-4
    kappa_tmd: PosFloat = 0.01
    psi: PosFloat = 2.0
    delta0: PosFloat = 6.0
    tr_norm: Literal["2", "inf"] = "2"
    expand: Literal["keep", "double"] = "keep"
    shrink_factor: Optional[Annotated[float, Field(gt=0, lt=1)]] = None
    clamp_delta_min: bool = True
    on_deadlock: Literal["log", "unclamp"] = "log"
    theta_target: Annotated[float, Field(ge=0)] = 0.01
    restoration_grid: Annotated[int, Field(ge=1, le=1000)] = 50
    tie_break_eps: Annotated[float, Field(ge=0)] = 0.0
    chi_tol: Annotated[float, Field(ge=0)] = 0.0
    debug: bool = False

    @field_validator("tr_norm", mode="before")
    @classmethod
    def _norm_str(cls, v):
        return str(v)

    @model_validator(mode="after")
    def _check(self):
        if not (self.gamma0 < self.gamma1 <= 1 <= self.gamma2):
            raise ValueError(f"gamma1: need 0 < gamma0 < gamma1 <= 1 <= gamma2 (got {self.gamma0}, {self.gamma1}, "
                             f"{self.gamma2})")
        if not self.eta1 <= self.eta2 < 1:
            raise ValueError(f"eta1: need 0 < eta1 <= eta2 < 1 (got {self.eta1}, {self.eta2})")
        if not self.psi > 1 / (1 + self.mu):
            raise ValueError(f"psi: need psi > 1/(1+mu) = {1 / (1 + self.mu):.4g} (got {self.psi})")
        return self


class NLPSolverCfg(_M):
    tol: Annotated[float, Field(gt=0, lt=1e-2)] = 1e-7
    max_iter: Annotated[int, Field(ge=10)] = 100
    interp: Literal["lookup", "hat"] = "lookup"  # CasADi parametric interpolant (MX) | hat basis (SX, expanded)


class RAEILCCfg(_M):
    """Ch. 4 Algorithm 4 (raeilc) and the single-partition comparator (adaptive_mpc_shrinking),
    rlc_cli/controllers/raeilc.py; the defaults are the calibrated configuration of learning_ch4_calibration.md."""

    name: Literal["raeilc", "adaptive_mpc_shrinking"]
    description: str = ""
    rho: Annotated[float, Field(gt=0, lt=1)] = 0.9  # the LMI contraction of ||.||_P on (phi, phi_dot, p_dot)
    lmi_region: tuple[PosFloat, PosFloat] = (0.15, 0.5)  # |phi|, |phi_dot| of the design region (calibrated)
    lmi_input_weight: Annotated[float, Field(ge=0)] = 0.0  # weight of c_u^2 = K P^-1 K' in the LMI objective
    input_headroom: Union[Annotated[float, Field(ge=0)], Literal["literal"]] = 100.0  # |u_k| + h s_k <= u_max
    q_tube: bool = True
    q_prefix_max: Annotated[int, Field(ge=0, le=50)] = 5
    q_constants: Literal["corrected", "literal"] = "corrected"
    benchmark_gamma: Annotated[float, Field(ge=0)] = 1e-3
    soft_fallback: Annotated[float, Field(ge=0)] = 1e3  # L1 weight of the phase-1 re-solve (0: none)
    cold_retry: bool = False  # re-solve a failed step from a cold start before the phase-1 re-solve
    solver: NLPSolverCfg = NLPSolverCfg()

    @model_validator(mode="after")
    def _check(self):
        if self.name == "adaptive_mpc_shrinking" and self.q_tube:
            raise ValueError("q_tube: the comparator has no q-tube (a_q = 0, spec 3.7); set controller.q_tube=false")
        return self


Controller = Annotated[Union[Annotated[NominalMPCCfg, Tag("nominal_mpc")], Annotated[LambdaTubeCfg, Tag("lambda_tube")],
                             Annotated[LambdaTubeCfg, Tag("robust_tube")],
                             Annotated[LambdaTubeCfg, Tag("homothetic_tube")],
                             Annotated[LambdaTubeCfg, Tag("efficient_homothetic")],
                             Annotated[LambdaTubeCfg, Tag("flexible_tube")], Annotated[RAEMPCCfg, Tag("raempc")],
                             Annotated[RAEMPCCfg, Tag("rempc")], Annotated[SQPILCCfg, Tag("sqp_ilc")],
                             Annotated[RAEILCCfg, Tag("raeilc")], Annotated[RAEILCCfg, Tag("adaptive_mpc_shrinking")],
                             Annotated[PluginCfg, Tag("plugin")]],
                       Discriminator(_tag({"nominal_mpc", "lambda_tube", "robust_tube", "homothetic_tube",
                                           "efficient_homothetic", "flexible_tube", "raempc", "rempc", "sqp_ilc",
                                           "raeilc", "adaptive_mpc_shrinking"}),
                                     custom_error_type="unknown_controller",
                                     custom_error_message="unknown controller: give a built-in name or a _target_ "
                                                          "class")]
TUBE_CONTROLLERS = {"lambda_tube", "robust_tube", "homothetic_tube", "efficient_homothetic", "flexible_tube"}
LEARNING_PAIRS = {"raempc": ("brake", "periodic"), "rempc": ("brake", "periodic"),
                  "sqp_ilc": ("mass_spring_damper", "none")}  # controller -> (plant, unc.)


# ---------------------------------------------------------------------------------------------- scenario, runner
class MassDropCfg(_M):
    name: Literal["mass_drop"]
    description: str = ""
    at: Optional[Annotated[float, Field(ge=0)]] = None  # release time [s]; None: no release
    package_mass: Annotated[float, Field(ge=0)] = 0.005


class NoScenarioCfg(_M):
    name: Literal["none"]
    description: str = ""

    def events(self, t_prev: float, t: float) -> list[str]:
        return []


class WindCfg(_M):
    name: Literal["wind"]
    description: str = ""
    mode: Literal["parameter", "disturbance"] = "parameter"
    force: tuple[float, float, float] = (0.01, 0.005, 0.0)  # world-frame force [N]
    at: Annotated[float, Field(ge=0)] = 0.0
    accel_prior: PosFloat = 0.5  # parameter mode: |a_w| <= accel_prior per axis [m/s^2]
    gust: Annotated[float, Field(ge=0)] = 0.5  # disturbance mode: |a| <= gust [m/s^2]


class _EfficiencyDropCfg(_M):
    """What the failure scenarios share: efficiencies drop to `efficiency` at `at`, prior eps in [eps_prior_min, 1]."""

    description: str = ""
    efficiency: Annotated[float, Field(gt=0, le=1)] = 0.7
    eps_prior_min: Annotated[float, Field(gt=0, le=1)] = 0.6
    mass_known: bool = True  # the prior is on the efficiency only (theta = eps_bar/m with the plant's mass)

    @model_validator(mode="after")
    def _check(self):
        if self.efficiency < self.eps_prior_min:
            raise ValueError(f"efficiency: {self.efficiency} is below the prior's eps_prior_min={self.eps_prior_min}"
                             ": theta* would leave Theta_0")
        return self


class RotorFailureCfg(_EfficiencyDropCfg):
    name: Literal["rotor_failure"]
    rotor: Annotated[int, Field(ge=1, le=4)] = 2
    at: Optional[Annotated[float, Field(ge=0)]] = 10.0


class PowerLossCfg(_EfficiencyDropCfg):
    name: Literal["power_loss"]
    at: Optional[Annotated[float, Field(ge=0)]] = 20.0


Scenario = Annotated[Union[MassDropCfg, NoScenarioCfg, WindCfg, RotorFailureCfg, PowerLossCfg],
                     Field(discriminator="name")]
QUADROTOR_SCENARIOS = {"wind", "rotor_failure", "power_loss"}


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
    rerun_tube_every: Annotated[int, Field(ge=1)] = 5  # the tube along the horizon (bar chart) every k-th step
    tube_states: Optional[tuple[str, str]] = None  # two state names: the tube cross-sections drawn as 2D polygons
    print_summary: bool = True


class ExperimentCfg(_M):
    """A named, versioned experiment (conf/experiment/NAME.yaml, selected with +experiment=NAME)."""

    name: str
    version: int = 1
    description: str = ""


class RunConfig(_M):
    experiment: Optional[ExperimentCfg] = None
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
        if isinstance(self.plant, PluginCfg):
            try:
                self.plant.settings()  # imports the class and validates its settings (named errors)
            except ValueError as e:
                raise ValueError(f"plant.{e}") from None
            return self._cross_controller(None)
        learning = self._cross_learning()
        if learning is not None:
            return learning
        pr = self.uncertainty.prior
        if (pr.lower is None) != (pr.upper is None):
            raise ValueError("uncertainty.prior: give both lower and upper, or neither")
        if (pr.H is None) != (pr.h is None):
            raise ValueError("uncertainty.prior: give both H and h, or neither")
        if pr.lower is not None and pr.H is not None:
            raise ValueError("uncertainty.prior: give Theta_0 as a box (lower, upper) or as H theta <= h, not both")
        p = self.plant.n_params(self.scenario) if self.plant.name == "quadrotor" else self.plant.n_params()
        if pr.H is not None:
            H, h = np.asarray(pr.H, float), np.asarray(pr.h, float)
            if H.ndim != 2 or H.shape[1] != p or h.shape != (H.shape[0],):
                raise ValueError(f"uncertainty.prior: H must be r x {p} and h must have r entries (got {H.shape} and "
                                 f"{h.shape})")
            from .core.polytope import Polytope
            P = Polytope(H, h)
            if P.is_empty():
                raise ValueError("uncertainty.prior: Theta_0 = {H theta <= h} is empty")
            if not P.is_bounded():
                raise ValueError("uncertainty.prior: Theta_0 = {H theta <= h} is unbounded")
        box = pr.box() or (self.plant.default_prior(self.scenario) if self.plant.name in QUADROTOR_PLANTS
                           else self.plant.default_prior())
        if box is None:
            raise ValueError(f"uncertainty.prior: the {self.plant.name} plant has no prior; give "
                             "uncertainty.prior.lower/upper (or H/h), or plant.prior_lower/prior_upper")
        lo, hi = box
        if lo.shape != (p,) or hi.shape != (p,):
            raise ValueError(f"uncertainty.prior: lower/upper must have one entry per parameter ({p} for "
                             f"{self.plant.name}), got {lo.size} and {hi.size}")
        if np.any(lo >= hi):
            raise ValueError(f"uncertainty.prior: empty, lower {lo.tolist()} is not below upper {hi.tolist()}")
        th = self.plant.theta_true0(self.scenario) if self.plant.name == "quadrotor" else self.plant.theta_true0()
        inside = np.all(lo <= th) and np.all(th <= hi)
        if pr.H is not None:
            inside = inside and bool(np.all(np.asarray(pr.H) @ th <= np.asarray(pr.h) + 1e-12))
        if not inside:
            raise ValueError(f"uncertainty.prior: Theta_0 does not contain the true theta {np.round(th, 6).tolist()} "
                             f"(box [{np.round(lo, 6).tolist()}, {np.round(hi, 6).tolist()}])")
        if self.scenario.name in QUADROTOR_SCENARIOS and self.plant.name not in QUADROTOR_PLANTS:
            raise ValueError(f"scenario: {self.scenario.name} changes a quadrotor (rotors, wind); the "
                             f"{self.plant.name} plant has none (use plant=quadrotor_decoupled or quadrotor)")
        if self.scenario.name == "mass_drop" and self.scenario.at is not None and self.plant.name not in \
                QUADROTOR_PLANTS:
            raise ValueError(f"scenario.at: mass_drop releases a package; the {self.plant.name} plant has no mass "
                             "(use scenario=none)")
        return self._cross_controller(p)

    def _cross_learning(self):
        """The learning chapters' plants, uncertainty models and controllers belong together."""
        c, pl, un = self.controller, self.plant, self.uncertainty
        cname = None if isinstance(c, PluginCfg) else c.name
        if cname in ("raeilc", "adaptive_mpc_shrinking") or pl.name == "cart_pendulum" or un.name == "partitioned":
            if pl.name != "cart_pendulum" or un.name != "partitioned":
                raise ValueError("plant: the ch. 4 learning controllers, the cart_pendulum plant and uncertainty="
                                 f"partitioned go together (got plant={pl.name}, uncertainty={un.name})")
            if cname not in ("raeilc", "adaptive_mpc_shrinking", None):
                raise ValueError(f"controller: the cart_pendulum learns over iterations; use controller=raeilc or "
                                 f"adaptive_mpc_shrinking (got {cname})")
            if self.runner.reset != "reset":
                raise ValueError("runner.reset: every iteration restarts from x_0 (runner.reset=reset)")
            return self
        if cname in LEARNING_PAIRS:
            want_plant, want_unc = LEARNING_PAIRS[cname]
            if pl.name != want_plant:
                raise ValueError(f"plant: {cname} is written for the {want_plant} plant (got plant={pl.name})")
            if un.name != want_unc:
                raise ValueError(f"uncertainty: {cname} needs uncertainty={want_unc} (got {un.name})")
        if pl.name == "mass_spring_damper" or un.name == "none" or cname == "sqp_ilc":
            if pl.name != "mass_spring_damper" or un.name != "none":
                raise ValueError("uncertainty: uncertainty=none (no parameter set) goes with the trial-learning "
                                 f"mass_spring_damper plant (got plant={pl.name}, uncertainty={un.name})")
            if cname not in ("sqp_ilc", None):
                raise ValueError(f"controller: the mass_spring_damper plant learns over trials; use controller="
                                 f"sqp_ilc (got {cname})")
            if self.runner.reset != "reset":
                raise ValueError("runner.reset: SQP-ILC resets the plant before every trial (runner.reset=reset)")
            if self.runner.steps != pl.n_samples:
                raise ValueError(f"runner.steps: one trial has plant.n_samples={pl.n_samples} samples (got "
                                 f"{self.runner.steps})")
            return self
        if cname in LEARNING_PAIRS and self.runner.reset != "continuous":
            raise ValueError(f"runner.reset: {cname} runs one continuous trajectory (iterations are P-step cycles); "
                             "use runner.reset=continuous")
        if un.name == "periodic":
            if pl.name != "brake":
                raise ValueError(f"uncertainty: the periodic estimator needs a plant with a periodic parameter "
                                 f"(brake), got {pl.name}")
            centre = pl.prior_centre if un.centre is None else un.centre
            radius = pl.prior_radius if un.radius is None else un.radius
            far = [t for t in pl.theta if abs(t - centre) > radius]
            if far:
                raise ValueError(f"uncertainty.radius: B({centre}, {radius}) does not contain the true theta {far}")
            return self._cross_controller(1)
        if pl.name == "brake":
            if cname not in LEARNING_PAIRS and not isinstance(c, PluginCfg):
                raise ValueError(f"controller: the brake plant is control-affine with a periodic parameter; use "
                                 f"controller=raempc or rempc (got {cname})")
            return self._cross_controller(1)
        return None

    def _cross_controller(self, p):
        c = self.controller
        if isinstance(c, PluginCfg):
            try:
                c.settings()
            except ValueError as e:
                raise ValueError(f"controller.{e}") from None
            return self
        if c.name == "nominal_mpc" and c.theta is not None and p is not None and len(c.theta) != p:
            raise ValueError(f"controller.theta: must have one entry per parameter ({p})")
        return self


_TAGS = {"homothetic_tube", "efficient_homothetic", "flexible_tube", "quadrotor_altitude", "quadrotor_decoupled",
         "quadrotor", "wind", "rotor_failure", "power_loss",
         "linear", "control_affine", "brake", "periodic", "raempc", "rempc", "plugin",
         "mass_spring_damper", "sqp_ilc", "cart_pendulum", "partitioned", "raeilc", "adaptive_mpc_shrinking",
         "set_membership", "nominal_mpc", "lambda_tube",
         "robust_tube", "mass_drop", "none"}


def _loc(err) -> str:
    parts = [str(p) for p in err["loc"] if str(p) not in _TAGS and not str(p).startswith("function-")
             and "constrained-" not in str(p) and not str(p).startswith("literal[")]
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
