"""Crazyflie 2.x full quadrotor: nonlinear 12-state truth and the controllers' affine models (thesis ch. 3).

Pure numerics (no I/O, no configuration classes). Units: SI throughout (m, s, kg, N, rad).

Frames and conventions: right-handed world frame with z up; body frame x forward, y left, z up;
ZYX Euler angles eta = (phi, theta, psi) = (roll, pitch, yaw), R(eta) = R_z(psi) R_y(theta) R_x(phi) maps body to
world. Rotors are numbered 1..4 in the public API (M1 front-right, M2 back-right, M3 back-left, M4 front-left, X
configuration, M1/M3 spinning CCW); arrays over rotors are indexed 0..3 = M1..M4.

State  x = (x, y, z, vx, vy, vz, phi, theta, psi, p, q, r)   (position, world velocity, ZYX angles, body rates)
Input  f = (f1, f2, f3, f4)   rotor thrusts [N], saturated to [0, f_max]; eps = (eps_1..eps_4) rotor efficiencies.

Nonlinear model (the standard rigid body):

    p_dot     = v
    v_dot     = (1/m) R(eta) [0; 0; sum_i eps_i f_i] - [0; 0; g] + a_ext
    eta_dot   = T(eta) omega,  T = [[1, s_phi t_th, c_phi t_th], [0, c_phi, -s_phi], [0, s_phi/c_th, c_phi/c_th]]
    omega_dot = J^{-1} (M diag(eps) f - omega x (J omega))

with the mixer (torque = r_i x (0, 0, f_i) for rotor i at r_i = (+-l, +-l, 0), plus the drag torque -+kappa f_i)

    M = [[-l, -l,  l,  l],            roll  (-,-,+,+): the left rotors M3, M4 lift the left side
         [-l,  l,  l, -l],            pitch (-,+,+,-): the back rotors M2, M3 push the nose down (+theta)
         [-k,  k, -k,  k]]            yaw   (-,+,-,+): the CCW rotors M1, M3 react clockwise

Sign check of the hover linearisation: R e_3 = (s_th c_phi, -s_phi, c_th c_phi) at psi = 0, so a positive
pitch accelerates +x (vx_dot = g theta) and a positive roll accelerates -y (vy_dot = -g phi).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.models import AffineModel, euler_affine, zoh_affine

STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r")
INPUT_NAMES = ("f1", "f2", "f3", "f4")
# the SI unit of every state, input and parameter name of the quadrotor models (direct and altitude): the rotor
# efficiencies eps, eps_1..eps_4 are dimensionless and take the default "-" (core.models.unit)
UNITS = {"x": "m", "y": "m", "z": "m", "vx": "m/s", "vy": "m/s", "vz": "m/s", "z_dot": "m/s", "roll": "rad",
         "pitch": "rad", "yaw": "rad", "p": "rad/s", "q": "rad/s", "r": "rad/s", "thrust": "N", "f1": "N", "f2": "N",
         "f3": "N", "f4": "N", "inv_mass": "1/kg", "eps_over_mass": "1/kg", "wind_ax": "m/s^2", "wind_ay": "m/s^2",
         "wind_az": "m/s^2"}
DIRECT_KINDS = ("mass", "wind", "rotor_failure", "power_loss")

# state indices
IX, IY, IZ, IVX, IVY, IVZ, IPHI, ITH, IPSI, IP, IQ, IR = range(12)

# bounded measurement noise (thesis sec. 2.9): position, velocity, angles, body rates (half-widths of the box)
NOISE_BOUNDS = np.array([0.01] * 3 + [0.02] * 3 + [0.0044] * 3 + [0.02] * 3)


@dataclass(frozen=True)
class CrazyflieParams:
    """Crazyflie 2.0 parameters (the flight code's and Förster's 2015 identification).

    m [kg] true mass (27 g bare + 5 g package), g [m/s^2], L [m] centre-to-rotor arm (moment arm l = L/sqrt 2),
    J [kg m^2] principal inertia (diagonal), kappa [m] yaw-torque / thrust ratio, f_max [N] per-rotor thrust limit.
    """

    m: float = 0.032
    g: float = 9.81
    L: float = 0.046
    J: tuple[float, float, float] = (16.57e-6, 16.66e-6, 29.26e-6)
    kappa: float = 0.005964
    f_max: float = 0.1597

    @property
    def l(self) -> float:  # noqa: E743 (the moment arm's usual symbol)
        """Moment arm l = L / sqrt(2) [m] (X configuration)."""
        return self.L / math.sqrt(2.0)

    @property
    def J_diag(self) -> np.ndarray:
        return np.array(self.J, dtype=float)

    @property
    def mixer(self) -> np.ndarray:
        """M (3x4): body torques (tau_x, tau_y, tau_z) = M f for rotor thrusts f = (f1..f4)."""
        l, k = self.l, self.kappa
        return np.array([[-l, -l, l, l], [-l, l, l, -l], [-k, k, -k, k]])

    @property
    def rotor_body_positions(self) -> np.ndarray:
        """(4, 3) rotor positions in the body frame: M1 front-right, M2 back-right, M3 back-left, M4 front-left."""
        l = self.l
        return np.array([[l, -l, 0.0], [-l, -l, 0.0], [-l, l, 0.0], [l, l, 0.0]])

    @property
    def thrust_max_total(self) -> float:
        return 4.0 * self.f_max


DEFAULT_PARAMS = CrazyflieParams()


# ------------------------------------------------------------------------------------------------ kinematics
def rotation_matrix(eta) -> np.ndarray:
    """R(eta) = R_z(psi) R_y(theta) R_x(phi) (body -> world), eta = (phi, theta, psi)."""
    phi, th, psi = (float(a) for a in eta[:3])
    cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th), math.cos(psi), math.sin(psi)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cf, -sf], [0.0, sf, cf]])
    Ry = np.array([[ct, 0.0, st], [0.0, 1.0, 0.0], [-st, 0.0, ct]])
    Rz = np.array([[cp, -sp, 0.0], [sp, cp, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ Ry @ Rx


def euler_rate_matrix(eta) -> np.ndarray:
    """T(eta): eta_dot = T(eta) omega for ZYX angles and body rates omega = (p, q, r); singular at |theta| = pi/2."""
    phi, th = float(eta[0]), float(eta[1])
    cf, sf, ct, tt = math.cos(phi), math.sin(phi), math.cos(th), math.tan(th)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def _vec(v, n: int, default: float) -> np.ndarray:
    if v is None:
        return np.full(n, default)
    a = np.asarray(v, dtype=float)
    return np.full(n, float(a)) if a.ndim == 0 else a.reshape(n)


def rhs(x, f, eps=None, m=None, a_ext=None, p: CrazyflieParams = DEFAULT_PARAMS) -> np.ndarray:
    """x_dot of the nonlinear 12-state model; the readable reference implementation.

    x (12,) state, f (4,) rotor thrusts [N] (used as given: saturation is the simulator's job), eps (4,) rotor
    efficiencies (default 1), m [kg] (default p.m), a_ext (3,) external acceleration in the world frame [m/s^2]
    (wind force / m; default 0).
    """
    x = np.asarray(x, dtype=float)
    f = np.asarray(f, dtype=float).reshape(4)
    eps = _vec(eps, 4, 1.0)
    a_ext = _vec(a_ext, 3, 0.0)
    m = p.m if m is None else float(m)
    J = p.J_diag
    fe = eps * f
    omega = x[9:12]
    xd = np.empty(12)
    xd[0:3] = x[3:6]
    xd[3:6] = rotation_matrix(x[6:9]) @ np.array([0.0, 0.0, fe.sum()]) / m - np.array([0.0, 0.0, p.g]) + a_ext
    xd[6:9] = euler_rate_matrix(x[6:9]) @ omega
    xd[9:12] = (p.mixer @ fe - np.cross(omega, J * omega)) / J
    return xd


# ------------------------------------------------------------------------------------------------ fast integrator
# The simulators integrate on Python floats (12 scalars per stage): ~10x faster than small numpy arrays.
def _deriv(s, T, tx, ty, tz, c, rate_cmd=None):
    """Scalar core of `rhs` with the collective body thrust T = sum eps_i f_i and torques (tx, ty, tz) given.

    c = (1/m, g, ax, ay, az, Jx, Jy, Jz, tau_rate). With rate_cmd = (p_c, q_c, r_c) the body-rate equation is
    replaced by the ideal inner rate loop omega_dot = (omega_cmd - omega) / tau_rate (the onboard rate loop).
    """
    _, _, _, vx, vy, vz, ph, th, ps, wp, wq, wr = s
    inv_m, g, ax, ay, az, Jx, Jy, Jz, tau_r = c
    cf, sf, ct, st, cp, sp = math.cos(ph), math.sin(ph), math.cos(th), math.sin(th), math.cos(ps), math.sin(ps)
    a = T * inv_m
    tt = st / ct
    if rate_cmd is None:
        dp = (tx - (Jz - Jy) * wq * wr) / Jx
        dq = (ty - (Jx - Jz) * wr * wp) / Jy
        dr = (tz - (Jy - Jx) * wp * wq) / Jz
    else:
        dp = (rate_cmd[0] - wp) / tau_r
        dq = (rate_cmd[1] - wq) / tau_r
        dr = (rate_cmd[2] - wr) / tau_r
    return (vx, vy, vz,
            a * (cp * st * cf + sp * sf) + ax,
            a * (sp * st * cf - cp * sf) + ay,
            a * ct * cf - g + az,
            wp + sf * tt * wq + cf * tt * wr,
            cf * wq - sf * wr,
            (sf * wq + cf * wr) / ct,
            dp, dq, dr)


def _consts(p: CrazyflieParams, m, a_ext, tau_rate=0.0):
    m = p.m if m is None else float(m)
    a = _vec(a_ext, 3, 0.0)
    return (1.0 / m, p.g, float(a[0]), float(a[1]), float(a[2]), p.J[0], p.J[1], p.J[2], float(tau_rate))


def _rk4_const(s, n: int, h: float, T, tx, ty, tz, c, rate_cmd=None):
    """n RK4 steps of length h with the forces (and the rate command) held constant; s is a list of 12 floats."""
    h2, h6 = 0.5 * h, h / 6.0
    for _ in range(n):
        k1 = _deriv(s, T, tx, ty, tz, c, rate_cmd)
        k2 = _deriv([a + h2 * b for a, b in zip(s, k1)], T, tx, ty, tz, c, rate_cmd)
        k3 = _deriv([a + h2 * b for a, b in zip(s, k2)], T, tx, ty, tz, c, rate_cmd)
        k4 = _deriv([a + h * b for a, b in zip(s, k3)], T, tx, ty, tz, c, rate_cmd)
        s = [a + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]
    return s


def _n_steps(duration: float, h: float) -> tuple[int, float]:
    """Equal steps of length <= h covering `duration` exactly."""
    n = max(1, int(math.ceil(duration / h - 1e-9)))
    return n, duration / n


def simulate_hold(x, f_cmd, duration: float, p: CrazyflieParams = DEFAULT_PARAMS, m=None, eps=None, a_ext=None,
                  h: float = 1e-3, motor_tau: float | None = None, f_state=None) -> tuple[np.ndarray, np.ndarray]:
    """Integrate the nonlinear model (RK4, step <= h) over `duration` [s] with the commanded thrusts held (ZOH).

    f_cmd (4,) [N] is saturated to [0, f_max]. Without motor lag (motor_tau None or 0) the actual thrusts equal the
    saturated command. With motor_tau > 0 [s] the actual thrusts follow f_dot = (sat(f_cmd) - f) / motor_tau, an extra
    integrated state starting at f_state (default: the saturated command, i.e. no transient).
    Returns (x_next (12,), f_state_next (4,) = actual thrusts at the end).
    """
    f_sat = np.clip(np.asarray(f_cmd, dtype=float).reshape(4), 0.0, p.f_max)
    eps = _vec(eps, 4, 1.0)
    c = _consts(p, m, a_ext)
    n, hs = _n_steps(float(duration), h)
    s = [float(v) for v in np.asarray(x, dtype=float).reshape(12)]
    Mx = p.mixer
    if not motor_tau:
        fe = eps * f_sat
        tau = Mx @ fe
        s = _rk4_const(s, n, hs, float(fe.sum()), float(tau[0]), float(tau[1]), float(tau[2]), c)
        return np.array(s), f_sat.copy()

    # motor lag: augmented state (x, f_actual), forces recomputed at every RK4 stage
    fa = f_sat.copy() if f_state is None else np.asarray(f_state, dtype=float).reshape(4).copy()
    W = Mx * eps  # torque per actual thrust
    e = [float(v) for v in eps]
    Wl = [[float(v) for v in row] for row in W]
    fc = [float(v) for v in f_sat]
    inv_tau = 1.0 / float(motor_tau)
    z = s + [float(v) for v in fa]

    def d(zz):
        fz = zz[12:]
        T = sum(ei * fi for ei, fi in zip(e, fz))
        t = [sum(wi * fi for wi, fi in zip(row, fz)) for row in Wl]
        return list(_deriv(zz[:12], T, t[0], t[1], t[2], c)) + [(a - b) * inv_tau for a, b in zip(fc, fz)]

    h2, h6 = 0.5 * hs, hs / 6.0
    for _ in range(n):
        k1 = d(z)
        k2 = d([a + h2 * b for a, b in zip(z, k1)])
        k3 = d([a + h2 * b for a, b in zip(z, k2)])
        k4 = d([a + hs * b for a, b in zip(z, k3)])
        z = [a + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(z, k1, k2, k3, k4)]
    return np.array(z[:12]), np.array(z[12:])


# ------------------------------------------------------------------------------------------------ linearisation
def hover_state(pos=(0.0, 0.0, 0.0), yaw: float = 0.0) -> np.ndarray:
    x = np.zeros(12)
    x[0:3] = pos
    x[IPSI] = yaw
    return x


def trim_thrusts(p: CrazyflieParams = DEFAULT_PARAMS, m=None, eps=None) -> np.ndarray:
    """Hover thrusts f_i = m g / (4 eps_i): every rotor delivers m g / 4, so the torques vanish (M 1 = 0)."""
    m = p.m if m is None else float(m)
    return m * p.g / (4.0 * _vec(eps, 4, 1.0))


def hover_jacobians(p: CrazyflieParams = DEFAULT_PARAMS, m=None, eps=None) -> tuple[np.ndarray, np.ndarray]:
    """Analytic linearisation (Ac (12x12), Bc (12x4)) of `rhs` at hover.

    Operating point: angles 0, rates 0, velocity 0, f = trim_thrusts(p, m, eps) (m g / 4 per rotor for eps = 1),
    a_ext = 0. Then d(R e3 T/m)/d(theta, phi) = g (e_x, -e_y), dvz/df_i = eps_i / m, domega/df = J^{-1} M diag(eps),
    the Euler-rate matrix is the identity and the gyroscopic term has zero derivative (omega = 0).
    x_dot ~ Ac (x - x0) + Bc (f - f0) (the hover point is an equilibrium, position and yaw arbitrary at yaw 0).
    """
    m = p.m if m is None else float(m)
    eps = _vec(eps, 4, 1.0)
    Ac = np.zeros((12, 12))
    Ac[IX, IVX] = Ac[IY, IVY] = Ac[IZ, IVZ] = 1.0
    Ac[IVX, ITH] = p.g
    Ac[IVY, IPHI] = -p.g
    Ac[IPHI, IP] = Ac[ITH, IQ] = Ac[IPSI, IR] = 1.0
    Bc = np.zeros((12, 4))
    Bc[IVZ, :] = eps / m
    Bc[IP:IR + 1, :] = (p.mixer * eps) / p.J_diag[:, None]
    return Ac, Bc


def fd_jacobians(x0, f0, p: CrazyflieParams = DEFAULT_PARAMS, m=None, eps=None, a_ext=None,
                 step: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Central finite differences (d rhs/dx (12x12), d rhs/df (12x4)) at (x0, f0); for checking `hover_jacobians`.

    The thrust perturbation is scaled by the thrust magnitude (step * max(|f0|, 0.01 N)).
    """
    x0 = np.asarray(x0, dtype=float)
    f0 = np.asarray(f0, dtype=float)
    A = np.zeros((12, 12))
    B = np.zeros((12, 4))
    for j in range(12):
        dx = np.zeros(12)
        dx[j] = step
        A[:, j] = (rhs(x0 + dx, f0, eps, m, a_ext, p) - rhs(x0 - dx, f0, eps, m, a_ext, p)) / (2 * step)
    hf = step * max(float(np.max(np.abs(f0))), 0.01)
    for j in range(4):
        df = np.zeros(4)
        df[j] = hf
        B[:, j] = (rhs(x0, f0 + df, eps, m, a_ext, p) - rhs(x0, f0 - df, eps, m, a_ext, p)) / (2 * hf)
    return A, B


# ------------------------------------------------------------------------------------------------ direct models
def _rotor_index(rotor) -> int:
    if rotor is None:
        raise ValueError("kind 'rotor_failure' needs rotor in {1, 2, 3, 4} (M1..M4)")
    r = int(float(rotor))
    if r not in (1, 2, 3, 4) or float(rotor) != r:
        raise ValueError(f"rotor must be 1, 2, 3 or 4 (M1..M4, 1-based), got {rotor!r}")
    return r - 1


def direct_model_ct(p: CrazyflieParams = DEFAULT_PARAMS, kind: str = "mass", rotor=None, m_known=None):
    """Continuous-time affine pieces of the DIRECT architecture's model (absolute thrust:
    Fix 1 of docs/design-notes.md, "Model and coordinates").

    x_dot = Ac x + (Bc0 + sum_i th_i Bc_i) f + ec0 + sum_i th_i ec_i, with f the ABSOLUTE rotor thrusts and the
    known gravity term ec0 = -g e_vz (no constant state). Ac is the hover Ac of `hover_jacobians` for every kind.

    kind "mass":          th = (1/m,);            Bc_1 = e_vz 1^T; Bc0 = rate rows J^{-1} M.
    kind "wind":          th = (1/m, wind_ax, wind_ay); Bc_1 = e_vz 1^T; ec_2 = e_vx, ec_3 = e_vy; Bc0 = J^{-1} M rows.
    kind "rotor_failure": th = (eps_r,), mass known (m_known, default p.m), rotor r in 1..4;
                          Bc0 = the other rotors' columns (e_vz/m and J^{-1} M_i), Bc_1 = rotor r's column.
    kind "power_loss":    th = (eps/m, eps);      Bc_1 = e_vz 1^T, Bc_2 = rate rows J^{-1} M (torques scaled by eps).
    Returns (Ac, Bc0, Bc (p,12,4), ec0, ec (p,12), param_names).
    """
    if kind not in DIRECT_KINDS:
        raise ValueError(f"unknown kind {kind!r}; expected one of {DIRECT_KINDS}")
    Ac, _ = hover_jacobians(p, 1.0)
    JM = p.mixer / p.J_diag[:, None]  # J^{-1} M, (3, 4)
    rates = slice(IP, IR + 1)
    ec0 = np.zeros(12)
    ec0[IVZ] = -p.g
    Bc0 = np.zeros((12, 4))
    if kind == "mass":
        Bc = np.zeros((1, 12, 4))
        Bc[0, IVZ, :] = 1.0
        Bc0[rates] = JM
        ec = np.zeros((1, 12))
        names = ("inv_mass",)
    elif kind == "wind":
        Bc = np.zeros((3, 12, 4))
        Bc[0, IVZ, :] = 1.0
        Bc0[rates] = JM
        ec = np.zeros((3, 12))
        ec[1, IVX] = 1.0
        ec[2, IVY] = 1.0
        names = ("inv_mass", "wind_ax", "wind_ay")
    elif kind == "rotor_failure":
        r = _rotor_index(rotor)
        m = p.m if m_known is None else float(m_known)
        Bc0[IVZ, :] = 1.0 / m
        Bc0[rates] = JM
        Bc = np.zeros((1, 12, 4))
        Bc[0, :, r] = Bc0[:, r]
        Bc0[:, r] = 0.0
        ec = np.zeros((1, 12))
        names = (f"eps_{r + 1}",)
    else:  # power_loss
        Bc = np.zeros((2, 12, 4))
        Bc[0, IVZ, :] = 1.0
        Bc[1][rates] = JM
        ec = np.zeros((2, 12))
        names = ("eps_over_mass", "eps")
    return Ac, Bc0, Bc, ec0, ec, names


def direct_model(p: CrazyflieParams = DEFAULT_PARAMS, kind: str = "mass", Ts: float = 0.1,
                 discretization: str = "zoh", rotor=None, m_known=None) -> AffineModel:
    """The DIRECT architecture's controller model (12 states, 4 absolute rotor thrusts) at the MPC period Ts [s].

    x+ = A0 x + B(th) f + E(th) + w: exact ZOH of `direct_model_ct` (`zoh_affine`) or forward Euler
    (discretization="euler", the flight code's choice). A does not depend on th (A_i = 0). rotor is 1-based (M1..M4).
    Use `direct_theta` for the true parameter vector of a scenario.
    """
    Ac, Bc0, Bc, ec0, ec, names = direct_model_ct(p, kind, rotor, m_known)
    if discretization == "zoh":
        disc = zoh_affine
    elif discretization == "euler":
        disc = euler_affine
    else:
        raise ValueError(f"discretization must be 'zoh' or 'euler', got {discretization!r}")
    A0, B0, B, E0, E = disc(Ac, Bc0, Bc, ec0, ec, float(Ts))
    n_p = len(names)
    meta = {"architecture": "direct", "kind": kind, "rotor": rotor, "discretization": discretization,
            "m_known": (p.m if m_known is None else float(m_known)) if kind == "rotor_failure" else None,
            "linearisation": "hover, angles 0, vx_dot = g pitch, vy_dot = -g roll"}
    return AffineModel(A0=A0, B0=B0, E0=E0, A=np.zeros((n_p, 12, 12)), B=B, E=E, state_names=STATE_NAMES,
                       input_names=INPUT_NAMES, param_names=names, dt=float(Ts), meta=meta, units=UNITS)


def direct_theta(kind: str, m: float, eps=None, a_ext=None, rotor=None) -> np.ndarray:
    """True parameter vector of `direct_model` for a scenario (m [kg], eps (4,) or scalar, a_ext (3,) [m/s^2]).

    power_loss expects equal efficiencies (a scalar eps or eps_1 = .. = eps_4); rotor_failure reads eps[rotor - 1].
    """
    e = _vec(eps, 4, 1.0)
    if kind == "mass":
        return np.array([1.0 / m])
    if kind == "wind":
        a = _vec(a_ext, 3, 0.0)
        return np.array([1.0 / m, a[0], a[1]])
    if kind == "rotor_failure":
        return np.array([e[_rotor_index(rotor)]])
    if kind == "power_loss":
        return np.array([e[0] / m, e[0]])
    raise ValueError(f"unknown kind {kind!r}; expected one of {DIRECT_KINDS}")


# ------------------------------------------------------------------------------------------------ decoupled loop
def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class DecoupledInnerLoop:
    """x/y/yaw loop of the DECOUPLED architecture: the flight code's 200 Hz rate-mode LQR.

    With e = x - x_ref, the x/y errors (position and velocity) rotated into the yaw frame
    (e_xb = c_psi e_x + s_psi e_y, e_yb = -s_psi e_x + c_psi e_y) and e_yaw wrapped to [-pi, pi):

        rollRate  = -(-k_pos e_yb - k_vel e_vyb + k_att roll)
        pitchRate = -( k_pos e_xb + k_vel e_vxb + k_att pitch)
        yawRate   = -k_yaw e_yaw

    (k_pos, k_vel, k_att, k_yaw) = (1.71, 1.33, 5.12, 2.84). Sign check (z up, y left): e_x > 0 -> pitchRate < 0 ->
    pitch < 0 -> vx_dot = g pitch < 0 (towards the reference); e_y > 0 -> rollRate > 0 -> vy_dot = -g roll < 0.
    The commands are body rates tracked by the onboard rate loop, simulated as omega_dot = (omega_cmd - omega)/tau_rate
    (rotor torques, hence any torque imbalance, are absorbed by this ideal loop).
    """

    k_pos: float = 1.71
    k_vel: float = 1.33
    k_att: float = 5.12
    k_yaw: float = 2.84
    tau_rate: float = 0.02

    def rate_command(self, x, ref=(0.0, 0.0, 0.0)) -> tuple[float, float, float]:
        """Body-rate command (p_cmd, q_cmd, r_cmd) [rad/s] from the (measured) state x and ref = (x, y, yaw)."""
        ex, ey = float(x[IX]) - ref[0], float(x[IY]) - ref[1]
        evx, evy = float(x[IVX]), float(x[IVY])
        psi = float(x[IPSI])
        c, s = math.cos(psi), math.sin(psi)
        exb, eyb = c * ex + s * ey, -s * ex + c * ey
        evxb, evyb = c * evx + s * evy, -s * evx + c * evy
        roll_rate = -(-self.k_pos * eyb - self.k_vel * evyb + self.k_att * float(x[IPHI]))
        pitch_rate = -(self.k_pos * exb + self.k_vel * evxb + self.k_att * float(x[ITH]))
        yaw_rate = -self.k_yaw * _wrap(psi - ref[2])
        return roll_rate, pitch_rate, yaw_rate


def simulate_decoupled(x, T_cmd: float, duration: float, p: CrazyflieParams = DEFAULT_PARAMS, m=None, eps=None,
                       a_ext=None, ref=(0.0, 0.0, 0.0), loop_dt: float = 0.005, h: float = 1e-3,
                       loop: DecoupledInnerLoop | None = None, measure_fn=None) -> np.ndarray:
    """Decoupled architecture over `duration` [s] with the collective thrust command T_cmd [N] held (altitude MPC).

    Each rotor gets T_cmd / 4 (saturated to [0, f_max]) times its efficiency, so the collective thrust is
    sum_i eps_i T_cmd / 4 (= (3 + eps_r)/4 T_cmd for one weak rotor r). The LQR of `loop` is evaluated every loop_dt
    (200 Hz) with the state (or measure_fn(state), e.g. a `measure` closure) and its rate command held in between;
    RK4 at step <= h inside. ref = (x_ref [m], y_ref [m], yaw_ref [rad]). Returns x_next (12,).
    """
    loop = DecoupledInnerLoop() if loop is None else loop
    eps = _vec(eps, 4, 1.0)
    f_rotor = min(max(float(T_cmd) / 4.0, 0.0), p.f_max)
    T = float(eps.sum()) * f_rotor
    c = _consts(p, m, a_ext, loop.tau_rate)
    ref = tuple(float(v) for v in ref)
    s = [float(v) for v in np.asarray(x, dtype=float).reshape(12)]
    n_loop, dt_loop = _n_steps(float(duration), loop_dt)
    n, hs = _n_steps(dt_loop, h)
    for _ in range(n_loop):
        meas = s if measure_fn is None else measure_fn(np.array(s))
        cmd = loop.rate_command(meas, ref)
        s = _rk4_const(s, n, hs, T, 0.0, 0.0, 0.0, c, cmd)
    return np.array(s)


# ------------------------------------------------------------------------------------------------ measurement, viewer
def measure(x, rng: np.random.Generator, bounds=None) -> np.ndarray:
    """x + n with n uniform in the box |n| <= bounds (thesis sec. 2.9).

    bounds: (12,) per state, (4,) per group (position, velocity, angles, rates), a scalar, or None for
    NOISE_BOUNDS = (0.01 m, 0.02 m/s, 0.0044 rad, 0.02 rad/s).
    """
    x = np.asarray(x, dtype=float)
    if bounds is None:
        b = NOISE_BOUNDS
    else:
        b = np.asarray(bounds, dtype=float)
        if b.ndim == 0:
            b = np.full(12, float(b))
        elif b.shape == (4,):
            b = np.repeat(b, 3)
        b = b.reshape(12)
    return x + rng.uniform(-b, b)


def euler_to_quaternion(eta) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of R_z(psi) R_y(theta) R_x(phi), i.e. q = q_z(psi) q_y(theta) q_x(phi)."""
    phi, th, psi = (0.5 * float(a) for a in eta[:3])
    cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th), math.cos(psi), math.sin(psi)
    return np.array([sf * ct * cp - cf * st * sp,
                     cf * st * cp + sf * ct * sp,
                     cf * ct * sp - sf * st * cp,
                     cf * ct * cp + sf * st * sp])


def pose(x) -> tuple[np.ndarray, np.ndarray]:
    """(translation (3,) [m], rotation quaternion (4,) in x, y, z, w order) of the body for a 3D viewer."""
    x = np.asarray(x, dtype=float)
    return x[0:3].copy(), euler_to_quaternion(x[6:9])


def rotor_positions(x, p: CrazyflieParams = DEFAULT_PARAMS) -> tuple[np.ndarray, np.ndarray]:
    """World positions (4, 3) of rotors M1..M4 (rows 0..3) and the world thrust direction (3,) (body z axis)."""
    x = np.asarray(x, dtype=float)
    R = rotation_matrix(x[6:9])
    return x[0:3] + p.rotor_body_positions @ R.T, R[:, 2].copy()
