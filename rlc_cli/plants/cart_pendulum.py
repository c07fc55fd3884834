"""The cart-pendulum of the dissertation's chapter 4 (sec. 4.5) with its state-dependent cart drag.

State x = (phi, phi_dot, p, p_dot), input u (force, |u| <= 5), dt = 0.04, D(phi) = 8 - cos^2 phi:

    x_{t+1} = x_t + 0.04 [ phi_dot ;
                           (39.2 sin phi - 0.2 phi_dot - cos phi phi_dot^2 sin phi + cos phi u) / D ;
                           p_dot ;
                           (9.8 sin phi cos phi - 0.05 cos phi phi_dot + 2 u - 2 phi_dot^2 sin phi) / D ]
            + 0.04 [0 ; -cos phi p_dot / D ; 0 ; -2 p_dot / D] theta(p_dot) + d_t,        ||d_t||_2 <= M_d,

    theta(p_dot) = 0.1 exp(-8 / (p_dot^2 + 0.01)) p_dot^2 + 0.9                       (the unknown drag)

i.e. the class form (4.1) x+ = f(x, u) + G(x, u) theta(x) + d with f = x + F. A cart-pole with cart mass 3.5,
bob mass 0.5, length 2 (sec. 4.5). X = {|phi| <= 0.52, |phi_dot| <= 1.57, |p| <= 200, |p_dot| <= 2.5},
U = {|u| <= 5}, M_d = 0.001, n_t = 201 states (200 inputs, 8 s), reset to x_0 = 0 every iteration.

Economic cost (4.5), scored on true data: J = V_f(x_200) + sum_t l(x_t, u_t), l = -0.04 p_dot, V_f = |y|^2 with
y = (phi, phi_dot, p_dot) (p left out: docs/design-notes.md, "Dissertation ch. 4"). So J ~ -(displacement) + V_f.

The math is written once (`_terms`) over an array namespace, so the numpy plant and the CasADi NLP of the
controllers share it.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from ..core.schema import (Model, PosFloat)

import math
from dataclasses import dataclass

import numpy as np

from ..core.contracts import ControlProblem, PlantSpec
from ..core.models import Constraints, ControlAffineModel
from ..core.polytope import Polytope

DT = 0.04
STATE_NAMES = ("phi", "phi_dot", "p", "p_dot")
REDUCED = (0, 1, 3)  # y = (phi, phi_dot, p_dot): p feeds back into nothing (docs/design-notes.md, "Dissertation ch. 4")


def theta_true(p_dot, a: float = 0.1, b: float = 8.0, eps: float = 0.01, base: float = 0.9):
    """theta(p_dot) = a exp(-b / (p_dot^2 + eps)) p_dot^2 + base (sec. 4.5)."""
    v2 = np.asarray(p_dot, float) ** 2
    return a * np.exp(-b / (v2 + eps)) * v2 + base


def theta_lipschitz(p_max: float = 2.5, n: int = 20001, **kw) -> float:
    """max |d theta / d p_dot| on |p_dot| <= p_max (0.3170 at |p_dot| = 2.5), by a fine grid."""
    v = np.linspace(-p_max, p_max, n)
    return float(np.max(np.abs(np.gradient(theta_true(v, **kw), v))))


def _terms(phi, dphi, dp, u, sin, cos):
    """(F_1..F_4, G_1..G_4) of x+ = x + F + G theta, as scalars of whichever array library `sin`/`cos` come from."""
    s, c = sin(phi), cos(phi)
    D = 8.0 - c * c
    F = (DT * dphi,
         DT * (39.2 * s - 0.2 * dphi - c * dphi * dphi * s + c * u) / D,
         DT * dp,
         DT * (9.8 * s * c - 0.05 * c * dphi + 2.0 * u - 2.0 * dphi * dphi * s) / D)
    G = (0.0 * phi, -DT * c * dp / D, 0.0 * phi, -DT * 2.0 * dp / D)
    return F, G


def F(x, u) -> np.ndarray:
    Fv, _ = _terms(x[0], x[1], x[3], u[0], np.sin, np.cos)
    return np.array(Fv, float)


def G(x, u=None) -> np.ndarray:
    _, Gv = _terms(x[0], x[1], x[3], 0.0, np.sin, np.cos)
    return np.array(Gv, float).reshape(4, 1)


def step(x, u, theta) -> np.ndarray:
    """f(x, u) + G(x, u) theta (no disturbance)."""
    x = np.asarray(x, float)
    Fv, Gv = _terms(x[0], x[1], x[3], float(np.atleast_1d(u)[0]), np.sin, np.cos)
    return x + np.array(Fv, float) + np.array(Gv, float) * float(theta)


def reduced_G(y) -> np.ndarray:
    """G on y = (phi, phi_dot, p_dot) (p's row dropped), shape (3,)."""
    _, Gv = _terms(y[0], y[1], y[2], 0.0, np.sin, np.cos)
    return np.array(Gv, float)[list(REDUCED)]


def reduced_step(y, u, theta) -> np.ndarray:
    """The same map on y = (phi, phi_dot, p_dot)."""
    x = np.array([y[0], y[1], 0.0, y[2]])
    return step(x, u, theta)[list(REDUCED)]


def reduced_jacobians(y, u, theta, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """A = d(f + G theta)/dy (3x3), B = d/du (3x1) by central differences (error ~ h^2 ~ 1e-12)."""
    y = np.asarray(y, float)
    A = np.zeros((3, 3))
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        A[:, i] = (reduced_step(y + e, [u], theta) - reduced_step(y - e, [u], theta)) / (2 * h)
    B = ((reduced_step(y, [u + h], theta) - reduced_step(y, [u - h], theta)) / (2 * h)).reshape(3, 1)
    return A, B


def g_norm_bound(p_dot) -> np.ndarray:
    """max over phi of ||G(x)||_2 = 0.04 |p_dot| sqrt(cos^2 phi + 4) / (8 - cos^2 phi), attained at phi = 0."""
    return DT * np.abs(np.asarray(p_dot, float)) * math.sqrt(5.0) / 7.0


def ball_noise(rng, radius: float, n: int = 4) -> np.ndarray:
    """Uniform in the n-ball of `radius`: Gaussian direction, radius r U^{1/n} (docs/design-notes.md, ch. 4)."""
    v = rng.standard_normal(n)
    v /= max(np.linalg.norm(v), 1e-300)
    return radius * rng.uniform() ** (1.0 / n) * v


@dataclass(frozen=True)
class CartPendulumModel(ControlAffineModel):
    """What the ch. 4 controllers (RAEILC, its comparator, their CasADi NLP) know of the cart-pendulum: the class
    form x+ = x + F(x, u) + G(x) theta (inherited: F, G, n, m, p, names, dt), the reduced coordinates
    y = x[reduced] = (phi, phi_dot, p_dot) and their maps, the bound on ||G||, the symbolic terms and L_theta, the
    Lipschitz constant of the drag theta(p_dot) on |p_dot| <= p_dot_max (assumed known, Assumption 15). Never the
    drag law itself. `problem().model` of `CartPendulum`; `create` builds it from the plant's config values."""

    L_theta: float = float("nan")
    reduced: tuple[int, ...] = REDUCED

    @classmethod
    def create(cls, p_dot_max: float = 2.5, a: float = 0.1, b: float = 8.0, eps: float = 0.01,
               base: float = 0.9) -> CartPendulumModel:
        return cls(F=F, G=G, n=4, m=1, p=1, state_names=STATE_NAMES, input_names=("u",), param_names=("theta",),
                   dt=DT, meta={"state_dependent_theta": True},
                   units={"phi": "rad", "phi_dot": "rad/s", "p": "m", "p_dot": "m/s", "u": "N"},
                   L_theta=theta_lipschitz(p_dot_max, a=a, b=b, eps=eps, base=base))

    @staticmethod
    def terms(phi, dphi, p_dot, u, sin, cos):
        """(F_1..F_4, G_1..G_4) as scalars of the array library of `sin`/`cos` (numpy, or CasADi's ca.sin/ca.cos)."""
        return _terms(phi, dphi, p_dot, u, sin, cos)

    def step(self, x, u, th) -> np.ndarray:
        """x + F(x, u) + G(x) theta (no disturbance); theta a scalar or a 1-vector."""
        return step(x, u, float(np.asarray(th, float).reshape(-1)[0]))

    @staticmethod
    def reduced_G(y) -> np.ndarray:
        return reduced_G(y)

    @staticmethod
    def reduced_step(y, u, theta) -> np.ndarray:
        return reduced_step(y, u, theta)

    @staticmethod
    def reduced_jacobians(y, u, theta, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
        return reduced_jacobians(y, u, theta, h)

    @staticmethod
    def g_norm_bound(p_dot) -> np.ndarray:
        return g_norm_bound(p_dot)


class CartPendulumCfg(Model):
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

    def n_params(self, effects=None) -> int:
        return 1

    def theta_true0(self, effects=None) -> np.ndarray:
        return np.array([self.drag_base])

    def default_prior(self, effects=None):
        return np.array([self.prior_centre - self.prior_radius]), np.array([self.prior_centre + self.prior_radius])

    def sizes(self) -> tuple[int, int]:
        """(states, inputs): (phi, phi_dot, p, p_dot); the force."""
        return 4, 1

    @model_validator(mode="after")
    def _check(self):
        if len(self.x0) != 4:
            raise ValueError(f"x0: (phi, phi_dot, p, p_dot), 4 values (got {len(self.x0)})")
        hi = np.array([self.phi_max, self.phi_dot_max, self.p_max, self.p_dot_max])
        if np.any(np.abs(self.x0) > hi):
            raise ValueError(f"x0: {self.x0} violates the state bounds")
        v = np.linspace(-self.p_dot_max, self.p_dot_max, 2001)
        th = theta_true(v, self.drag_a, self.drag_b, self.drag_eps, self.drag_base)
        if np.any(np.abs(th - self.prior_centre) > self.prior_radius):
            raise ValueError(f"prior_radius: B({self.prior_centre}, {self.prior_radius}) does not contain theta(p_dot) "
                             f"over |p_dot| <= {self.p_dot_max} (range [{th.min():.4f}, {th.max():.4f}])")
        return self


class CartPendulum:
    """The runner's plant: reset to x_0 every iteration, true drag theta(p_dot), uniform ball noise."""

    name = "cart_pendulum"
    Config = CartPendulumCfg
    spec = PlantSpec(offers={"stage_cost", "terminal_cost", "audit_sets", "scene", "truth_visuals"},
                     parameter="partitioned", paired_only="learns over iterations", reset="reset",
                     reset_reason="restarts every iteration from x_0")
    state_names = STATE_NAMES
    input_names = ("u",)

    @classmethod
    def build(cls, cfg, scenario, run):
        return cls(cfg, scenario)

    def __init__(self, cfg, scenario=None):
        self.cfg = cfg
        self.x0 = np.asarray(cfg.x0, float)
        self.model = CartPendulumModel.create(cfg.p_dot_max, cfg.drag_a, cfg.drag_b, cfg.drag_eps, cfg.drag_base)
        self.x_hi = np.array([cfg.phi_max, cfg.phi_dot_max, cfg.p_max, cfg.p_dot_max], float)
        self.x_lo = -self.x_hi
        self.u_hi = np.array([cfg.u_max], float)
        self.u_lo = -self.u_hi
        Fm = np.vstack([np.eye(4), -np.eye(4), np.zeros((2, 4))])
        Gm = np.vstack([np.zeros((8, 1)), [[1.0]], [[-1.0]]])
        f = np.concatenate([self.x_hi, self.x_hi, self.u_hi, self.u_hi])
        names = tuple(f"{s}<=max" for s in STATE_NAMES) + tuple(f"{s}>=min" for s in STATE_NAMES) + ("u<=max",
                                                                                                     "u>=min")
        self.constraints = Constraints(Fm, Gm, f, names=names, scale=np.concatenate([2 * self.x_hi, 2 * self.x_hi,
                                                                                      2 * self.u_hi, 2 * self.u_hi]))
        # The lumped disturbance is bounded in the 2-norm; the box is only what generic sinks read.
        self.W = Polytope.box(-np.full(4, cfg.noise), np.full(4, cfg.noise))
        self._x = self.x0.copy()

    def theta_of(self, p_dot):
        c = self.cfg
        return theta_true(p_dot, c.drag_a, c.drag_b, c.drag_eps, c.drag_base)

    # --------------------------------------------------------------------------- protocol
    def initial_state(self) -> np.ndarray:
        self._x = self.x0.copy()
        return self.x0.copy()

    def theta_true(self, t: float) -> np.ndarray:
        """theta at the state the plant is in now (the runner asks once per step, before simulating)."""
        return np.array([float(self.theta_of(self._x[3]))])

    def saturate(self, u) -> np.ndarray:
        return np.clip(np.asarray(u, float), self.u_lo, self.u_hi)

    def simulate(self, x, u, t: float, rng) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, float)
        u = self.saturate(u)
        d = ball_noise(rng, self.cfg.noise) if self.cfg.noise > 0 else np.zeros(4)
        x_next = step(x, u, float(self.theta_of(x[3]))) + d
        self._x = x_next.copy()
        return x_next, d

    def stage_cost(self, x, u, x_prev, t: float) -> float:
        """l(x_t, u_t) = -0.04 p_dot_t (sec. 4.5); the terminal V_f is `terminal_cost`."""
        return -DT * float(x[3])

    def terminal_cost(self, x) -> float:
        """V_f(x_{n_t - 1}) = phi^2 + phi_dot^2 + p_dot^2."""
        y = np.asarray(x, float)[list(REDUCED)]
        return float(y @ y)

    def scene(self, x, u) -> dict:
        """The cart (a box at p), the rod and bob (length 2, phi from the upright; the model's mirrored sign:
        phi > 0 leans towards -p) and the force as an arrow, for the recording's 3D view."""
        p, phi = float(x[2]), float(x[0])
        pivot = np.array([p, 0.0, 0.3])
        bob = pivot + 2.0 * np.array([-np.sin(phi), 0.0, np.cos(phi)])
        return {"/world/cart": ("boxes", (pivot[None, :] - [0, 0, 0.15], [[0.4, 0.25, 0.15]])),
                "/world/rod": ("strips", [np.vstack([pivot, bob])]),
                "/world/bob": ("points", bob[None, :]),
                "/world/force": ("arrows", (pivot[None, :] - [0, 0, 0.15], [[0.2 * float(u[0]), 0.0, 0.0]]))}

    def truth_visuals(self) -> dict:
        """The true drag over p_dot for the recording's drag view (next to a controller's learned band)."""
        v = np.linspace(-self.cfg.p_dot_max, self.cfg.p_dot_max, 401)
        return {"/drag/truth": ("line", np.column_stack([v, self.theta_of(v)]))}

    def audit_sets(self, arrays: dict) -> float:
        """min over a fine p_dot grid of z^j - |theta(p_dot) - c^j| for a controller's Theta^j knots (>= 0: the
        true drag is inside the learned set function everywhere, not only at the visited states)."""
        v = np.linspace(-self.cfg.p_dot_max, self.cfg.p_dot_max, 5001)
        c = np.interp(v, arrays["knot_v"], arrays["knot_c"])
        z = np.interp(v, arrays["knot_v"], arrays["knot_z"])
        return float(np.min(z - np.abs(self.theta_of(v) - c)))

    def problem(self) -> ControlProblem:
        c = self.cfg
        lo, hi = np.array([c.prior_centre - c.prior_radius]), np.array([c.prior_centre + c.prior_radius])
        return ControlProblem(model=self.model, constraints=self.constraints, theta_lo=lo, theta_hi=hi, W=self.W,
                              x_ref=np.zeros(4), x_bounds=(self.x_lo, self.x_hi), u_bounds=(self.u_lo, self.u_hi),
                              Q=np.zeros((4, 4)), R=np.zeros((1, 1)),
                              economic={"stage": "-dt p_dot", "terminal": "|(phi, phi_dot, p_dot)|^2",
                                        "noise_radius": c.noise, "prior_centre": c.prior_centre,
                                        "prior_radius": c.prior_radius})
