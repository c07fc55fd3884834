"""`make bench`: the LC RAMPC step (SME + LMS + QP) against two nominal MPCs of the same model, cost and horizon,
measured in lock-step in the same process: the condensed nominal MPC solved by DAQP (the baseline of the goal: the
fastest nominal architecture of docs/performance.md) and the hand-assembled PIQP nominal (`controller=nominal_mpc`).
Plants: the altitude loop (`--plant altitude`) or the direct 12-state quadrotor with wind (`direct`); `--horizon`
takes several values (default 20 80).

The condensed DAQP nominal (`CondensedNominal`): the nominal MPC's QP (rlc_cli/controllers/nominal_mpc.py) with the
states eliminated, x_l = a_l + Gam_l U (`core.condensed.affine_chain`), so over U = (u_0..u_{N-1}) only:

    min 1/2 U' H U + f(x_k)' U   s.t.  A U <= b(x_k)

H and A are constant (the parameter is fixed) and f, b are affine in x_k. The shift U = Y + c(x_k), c = -H^-1 f,
removes the linear term exactly: min 1/2 Y' H Y s.t. A Y <= d(x_k) = b - A c, with c and d affine in x_k (maps
precomputed). One `daqp.Model` is set up once without a linear term, so each step passes DAQP one vector, d, whose
update is a copy (with f the update recomputes the LDP right-hand side, O(rows x n_U)); DAQP keeps its factorisation
and warm-starts from the last active set. The step is this: d = d_0 - D x_k, update, solve, u = Y_0 + c_u(x_k).
DAQP's own solve time (its `solve_time`) is recorded per step, so the bench reports the solver's share of the
baseline. Its input is checked against the PIQP nominal's at every step (`max_du`).

Protocol (as rlc_cli/tasks/bench.py): episodes from spread initial states; at every step each controller decides for
the same measured state (the order rotates); the plant is driven by the LC input; CPU (process_time) and wall
(perf_counter) per step, medians and p95; ratios within the run."""
from __future__ import annotations

import argparse
import json
import platform
import time
from datetime import datetime
from pathlib import Path

import numpy as np

from rlc_cli.core.condensed import affine_chain
from rlc_cli.core.contracts import Decision

GOAL = {20: 3.0, 80: 3.0}  # LC median CPU / condensed DAQP nominal (issue 28's table; issue 20 had 5 at N = 80)


class CondensedNominal:
    """The nominal MPC of `nm` (a built `NominalMPC`: theta, Q, R, P, constraints) condensed over U, solved by a
    persistent `daqp.Model` (module docstring). `step(k, x)` returns the same kind of Decision as the controllers."""

    def __init__(self, nm):
        import daqp
        pr, mod, N, n, m = nm.problem, nm.problem.model, nm.N, nm.n, nm.m_in
        cons = pr.constraints
        self.N, self.n, self.m_in, self.x_ref = N, n, m, pr.x_ref
        A, B, E = mod.A_of(nm.theta), mod.B_of(nm.theta), mod.E_of(nm.theta)
        # x_l = Phi_l x_k + c_l + Gam_l U: the chain from x_k = 0 and from the unit vectors (exact: affine in x_k)
        Gam, c = affine_chain(A, B, E, np.zeros(n), N)
        Phi = np.stack([affine_chain(A, B, np.zeros(n), np.eye(n)[i], N)[1] for i in range(n)], axis=-1)
        Qs = np.stack([nm.Q] * N + [nm.Pf])  # stage weights, l = 0..N (x_0 is fixed: its term is a constant)
        QG = Qs @ Gam
        Rb = np.kron(np.eye(N), nm.R)
        self.H = 2 * (np.einsum("lnv,lnw->vw", Gam, QG) + Rb)
        self.f_x = 2 * np.einsum("lnv,lnk->vk", QG, Phi)  # f = f_x x_k + f_0
        self.f_c = 2 * np.einsum("lnv,ln->v", QG, c)
        self.f_ref = -2 * np.einsum("lnv->vn", QG)  # times x_ref
        self.f_u = -2 * Rb  # times tile(u_ss)
        has_u = np.any(cons.G != 0, axis=1)
        rows, bx, b0 = [], [], []
        for l in range(N + 1):  # F x_l + G u_l <= f: input rows at l = 0, all at 1..N-1, state rows at N
            sel = has_u if l == 0 else (~has_u if l == N else np.ones_like(has_u))
            for r in np.flatnonzero(sel):
                a = cons.F[r] @ Gam[l]
                if l < N:
                    a[l * m:(l + 1) * m] += cons.G[r]
                rows.append(a)
                bx.append(cons.F[r] @ Phi[l])
                b0.append(cons.f[r] - cons.F[r] @ c[l])
        self.A, self.b_x, self.b_0 = np.array(rows), np.array(bx), np.array(b0)
        self.uss = nm.uss
        # the shift (module docstring): c = c_0 + C x_k, d = d_0 - D x_k; only c's first input block is read back
        f0 = self.f_c + self.f_ref @ self.x_ref + self.f_u @ np.tile(self.uss, N)
        c0, C = -np.linalg.solve(self.H, f0), -np.linalg.solve(self.H, self.f_x)
        self.d_0, self.D = self.b_0 - self.A @ c0, self.b_x + self.A @ C
        # one matvec per step gives both: z = z_0 - Z x_k = (d, -c_u)
        self._rows = self.A.shape[0]
        self._z0 = np.concatenate([self.d_0, -c0[:m]])
        self._Z = np.ascontiguousarray(np.vstack([self.D, C[:m]]))
        self.model = daqp.Model()
        d = self.d_0 - self.D @ pr.x_ref
        self.model.setup(self.H, None, self.A, d, np.full(d.size, -1e30), np.zeros(d.size, dtype=np.int32))
        self.K = nm.K
        self.u_bounds = pr.u_bounds

    @property
    def qp_size(self) -> tuple[int, int]:
        return self.A.shape[1], self.A.shape[0]

    def _data(self, x):
        """The unshifted (f, b) at x_k: the QP the shifted one equals (tests and checks, not the step)."""
        f = self.f_x @ x + self.f_c + self.f_ref @ self.x_ref + self.f_u @ np.tile(self.uss, self.N)
        return f, self.b_0 - self.b_x @ x

    def reset(self, x0, iteration: int) -> None:
        return None

    def step(self, k: int, x):
        t0 = time.perf_counter()
        z = self._z0 - self._Z @ np.asarray(x, float)
        self.model.update(bupper=z[:self._rows])  # DAQP keeps a reference to this view (z stays alive)
        Y, _, flag, info = self.model.solve()
        solved = flag in (1, 2)
        u = Y[:self.m_in] - z[self._rows:] if solved else \
            np.clip(self.K @ (x - self.x_ref) + self.uss, *self.u_bounds)
        ms = (time.perf_counter() - t0) * 1e3
        return Decision(u=u, info={"solved": solved, "solve_ms": ms, "iterations": int(info["iterations"]),
                                   "extra": {"daqp_solve_ms": 1e3 * info["solve_time"]}})


def _stats(a) -> dict:
    a = np.asarray(a, float)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "mean": float(a.mean()),
            "n": int(a.size)}


def _setup(plant_kind: str, horizon: int):
    """(LC, {name: nominal}, plant, initial(rng), episode length) for one plant and horizon."""
    from rlc_cli.compose import compose_config
    from rlc_cli.plants import quadrotor as qd
    from rlc_cli.runner import build_controller, build_plant, control_problem
    if plant_kind == "direct":
        base = ["plant=quadrotor", "scenario=wind", f"controller.horizon={horizon}", "runner.cache_dir=null"]
        episode = 60

        def initial(rng):
            return qd.hover_state((rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.5, 1.1)),
                                  rng.uniform(-0.2, 0.2))
    else:
        base = [f"controller.horizon={horizon}", "runner.cache_dir=null", "plant.disturbance=uniform"]
        episode = 120

        def initial(rng):
            return np.array([rng.uniform(0.3, 1.3), rng.uniform(-0.5, 0.5)])
    rc_lc = compose_config([*base, "controller=lambda_tube"])
    rc_nm = compose_config([*base, "controller=nominal_mpc"])
    plant, _ = build_plant(rc_lc)
    pr = control_problem(rc_lc, plant)
    lc, _, _ = build_controller(rc_lc, plant, pr, None)
    nm, _, _ = build_controller(rc_nm, plant, pr, None)
    return lc, {"daqp_nominal": CondensedNominal(nm), "piqp_nominal": nm}, plant, initial, episode


def lockstep(lc, nominals: dict, plant, initial, steps: int, warmup: int, episode: int, seed: int = 0) -> dict:
    """Every controller decides for the same state at every step (rotating order); the LC input drives the plant."""
    ctl = {"lc": lc, **nominals}
    names = list(ctl)
    cpu = {k: [] for k in names}
    wall = {k: [] for k in names}
    solved = dict.fromkeys(names, 0)
    own = []  # DAQP's own solve time inside the condensed nominal's step (its `solve_time`), ms
    max_du = 0.0
    rng = np.random.default_rng(seed)
    x = None
    for k in range(steps + warmup):
        if k % episode == 0:
            x = initial(rng)
            lc.reset(x, k // episode)
        dec = {}
        for name in names[k % len(names):] + names[:k % len(names)]:
            c0, w0 = time.process_time(), time.perf_counter()
            dec[name] = ctl[name].step(k % episode, x)
            w1, c1 = time.perf_counter(), time.process_time()
            if k >= warmup:
                cpu[name].append((c1 - c0) * 1e3)
                wall[name].append((w1 - w0) * 1e3)
                solved[name] += bool(dec[name].info.solved)
        if k >= warmup:
            own.append(dec["daqp_nominal"].info.extra["daqp_solve_ms"])
        if k >= warmup and dec["daqp_nominal"].info.solved and dec["piqp_nominal"].info.solved:
            max_du = max(max_du, float(np.max(np.abs(dec["daqp_nominal"].u - dec["piqp_nominal"].u))))
        x, _ = plant.simulate(x, dec["lc"].u, (k % episode) * plant.dt, rng)
    return {"cpu_ms": {k: _stats(v) for k, v in cpu.items()}, "wall_ms": {k: _stats(v) for k, v in wall.items()},
            "solved": solved, "max_du_daqp_vs_piqp": max_du, "daqp_own_ms": _stats(own)}


def run(plant_kind: str = "direct", horizons=(20, 80), steps: int | None = None, warmup: int = 10, seed: int = 0,
        out_dir: Path | None = None, quiet: bool = False) -> dict:
    """One lock-step run per horizon; ratios LC / each nominal (CPU and wall medians) within that run."""
    steps = steps or (300 if plant_kind == "direct" else 600)
    out = {"benchmark": f"{plant_kind}: LC step vs condensed DAQP nominal and PIQP nominal",
           "when": datetime.now().isoformat(timespec="seconds"), "host": platform.node(),
           "python": platform.python_version(), "plant": plant_kind, "steps": steps, "cases": []}
    for N in horizons:
        lc, noms, plant, initial, episode = _setup(plant_kind, N)
        res = lockstep(lc, noms, plant, initial, steps, warmup, episode, seed)
        c, w = res["cpu_ms"], res["wall_ms"]
        case = {"horizon": N, "lc_qp_form": lc.qp_form, "qp_size": {"lc": list(lc.qp_size),
                "daqp_nominal": list(noms["daqp_nominal"].qp_size), "piqp_nominal": list(noms["piqp_nominal"].qp.size)},
                **res,
                "ratio_cpu": {k: c["lc"]["median"] / c[k]["median"] for k in noms},
                "ratio_wall": {k: w["lc"]["median"] / w[k]["median"] for k in noms},
                # the baseline's floor: DAQP's own solve against the whole nominal step (wall medians, one clock)
                "daqp_own_share": res["daqp_own_ms"]["median"] / w["daqp_nominal"]["median"]}
        goal = GOAL.get(N)
        case["goal_ratio_le"] = goal
        case["met"] = None if goal is None else bool(case["ratio_cpu"]["daqp_nominal"] <= goal)
        out["cases"].append(case)
        if not quiet:
            print(f"{plant_kind} N={N} (LC form {lc.qp_form}): CPU median ms  LC {c['lc']['median']:.3f}  "
                  f"DAQP nominal {c['daqp_nominal']['median']:.3f} (DAQP's solve "
                  f"{100 * case['daqp_own_share']:.0f} %)  PIQP nominal {c['piqp_nominal']['median']:.3f}"
                  f"  | LC/DAQP {case['ratio_cpu']['daqp_nominal']:.2f} (goal {goal})  LC/PIQP "
                  f"{case['ratio_cpu']['piqp_nominal']:.2f}  | p95 LC {c['lc']['p95']:.3f}  | max|du| DAQP-PIQP "
                  f"{res['max_du_daqp_vs_piqp']:.1e}  solved {res['solved']}", flush=True)
    out_dir = Path(out_dir or "runs/bench")
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"bench-step-{plant_kind}-{datetime.now().strftime('%Y%m%d-%H%M%S')}.json"
    path.write_text(json.dumps(out, indent=2))
    out["path"] = str(path)
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--plant", choices=("altitude", "direct"), default="altitude")
    ap.add_argument("--steps", type=int, default=None, help="measured steps (default 600 altitude, 300 direct)")
    ap.add_argument("--horizon", type=int, nargs="+", default=[20, 80])
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    run(a.plant, tuple(a.horizon), a.steps, seed=a.seed)
