"""Per-step benchmark of the altitude LC RAMPC (SME + LMS + QP, N = 20) against a hand-assembled PIQP nominal MPC
of the same horizon, measured in lock-step in the same process (`make bench`, `rlc bench`).

Protocol: episodes start from spread initial altitudes (transients keep the active sets changing); at every step
both controllers compute a decision for the same measured state, in alternating order; the plant is driven by the
LC input. Wall time (perf_counter) and CPU time (process_time) per step; medians and p95; the ratio LC / nominal
is taken within the run (the machine is shared and noisy, absolute numbers are not comparable across runs).
"""

from __future__ import annotations

import json
import platform
import time
from datetime import datetime
from pathlib import Path

import numpy as np


def _compose(overrides):
    from ..compose import compose_config
    return compose_config(overrides)


def _save(res: dict, out_dir: Path | None, prefix: str) -> Path:
    """The result as JSON under runs/bench/ (for later comparison); its path goes into res["path"]."""
    out_dir = Path(out_dir or "runs/bench")
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{prefix}-{datetime.now().strftime('%Y%m%d-%H%M%S')}.json"
    path.write_text(json.dumps(res, indent=2))
    res["path"] = str(path)
    return path


def _stats(a) -> dict:
    a = np.asarray(a, float)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "mean": float(a.mean()),
            "max": float(a.max()), "n": int(a.size)}


def _lockstep(lc, nm, plant, initial, steps: int, warmup: int, episode: int, seed: int) -> dict:
    """Both controllers decide for the same measured state at every step (alternating order); the plant is driven by
    the LC input; `initial(rng)` starts each episode. Returns the per-step wall/CPU/QP times and solve counts."""
    rng = np.random.default_rng(seed)
    wall = {"lc": [], "nominal": [], "lc_qp": [], "nominal_qp": []}
    cpu = {"lc": [], "nominal": []}
    solved = {"lc": 0, "nominal": 0}
    x = None
    for k in range(steps + warmup):
        if k % episode == 0:
            x = initial(rng)
            lc.reset(x, k // episode)
        order = ("lc", "nominal") if k % 2 == 0 else ("nominal", "lc")
        dec = {}
        for name in order:
            ctl = lc if name == "lc" else nm
            c0, w0 = time.process_time(), time.perf_counter()
            dec[name] = ctl.step(k % episode, x)
            w1, c1 = time.perf_counter(), time.process_time()
            if k >= warmup:
                wall[name].append((w1 - w0) * 1e3)
                cpu[name].append((c1 - c0) * 1e3)
                wall[f"{name}_qp"].append(dec[name].info.solve_ms)
                solved[name] += bool(dec[name].info.solved)
        x, _ = plant.simulate(x, dec["lc"].u, (k % episode) * plant.dt, rng)
    return {"wall_ms": {k_: _stats(v) for k_, v in wall.items()}, "cpu_ms": {k_: _stats(v) for k_, v in cpu.items()},
            "solved": solved}


def _header(what: str, horizon: int, steps: int, lc, nm) -> dict:
    return {"benchmark": what, "when": datetime.now().isoformat(timespec="seconds"), "host": platform.node(),
            "python": platform.python_version(), "horizon": horizon, "steps": steps,
            "qp_size": {"lc": list(lc.qp_size), "nominal": list(nm.qp.size)},
            "lc_qp_form": lc.qp_form}


def _ratios(res: dict, ratio_le: float, lc_ms_le: float | None) -> dict:
    res["ratio_median_wall"] = res["wall_ms"]["lc"]["median"] / res["wall_ms"]["nominal"]["median"]
    res["ratio_p95_wall"] = res["wall_ms"]["lc"]["p95"] / res["wall_ms"]["nominal"]["p95"]
    res["ratio_median_cpu"] = res["cpu_ms"]["lc"]["median"] / res["cpu_ms"]["nominal"]["median"]
    met = res["ratio_median_wall"] <= ratio_le and (lc_ms_le is None or res["wall_ms"]["lc"]["median"] <= lc_ms_le)
    res["target"] = {"ratio_median_le": ratio_le, "lc_median_ms_le": lc_ms_le, "met": bool(met)}
    return res


def run_bench(steps: int = 600, warmup: int = 20, horizon: int = 20, seed: int = 0, out_dir: Path | None = None,
              quiet: bool = False) -> dict:
    from ..runner import build_controller, build_plant, control_problem
    rc_lc = _compose([f"controller.horizon={horizon}", "runner.cache_dir=null", "plant.disturbance=uniform"])
    rc_nm = _compose(["controller=nominal_mpc", f"controller.horizon={horizon}", "runner.cache_dir=null"])
    plant, _ = build_plant(rc_lc)
    pr = control_problem(rc_lc, plant)
    lc, design, _ = build_controller(rc_lc, plant, pr, None)
    nm, _, _ = build_controller(rc_nm, plant, pr, None)
    res = _lockstep(lc, nm, plant, lambda rng: np.array([rng.uniform(0.3, 1.3), rng.uniform(-0.5, 0.5)]),
                    steps, warmup, 120, seed)
    res = {**_header("altitude LC RAMPC step (SME + LMS + QP) vs hand-assembled PIQP nominal MPC", horizon, steps,
                     lc, nm), **res}
    _ratios(res, 3.0, 1.0)
    _save(res, out_dir, "bench")
    if not quiet:
        _print(res)
    return res


def run_direct_bench(steps: int = 300, warmup: int = 10, horizon: int = 20, seed: int = 0,
                     out_dir: Path | None = None, quiet: bool = False) -> dict:
    """The direct architecture's LC step (12 states, 4 rotor thrusts, wind: th = (1/m, wind_ax, wind_ay), block design,
    SME + LMS + QP) against the hand-assembled PIQP nominal MPC of the same model and horizon, in lock-step.
    Episodes of 60 steps start hovering at spread positions (the set restarts at the prior: its first step is the
    infeasible QP at the prior, counted like any other). Target ratio <= 2 (issue 3; the compass goal is 1.5)."""
    from ..plants import quadrotor as qd
    from ..runner import build_controller, build_plant, control_problem
    base = ["plant=quadrotor", "scenario=wind", f"controller.horizon={horizon}", "runner.cache_dir=null"]
    rc_lc = _compose([*base, "controller=lambda_tube"])
    rc_nm = _compose([*base, "controller=nominal_mpc"])
    plant, _ = build_plant(rc_lc)
    pr = control_problem(rc_lc, plant)
    t0 = time.perf_counter()
    lc, design, _ = build_controller(rc_lc, plant, pr, None)
    t_design = time.perf_counter() - t0
    nm, _, _ = build_controller(rc_nm, plant, pr, None)

    def initial(rng):
        return qd.hover_state((rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.5, 1.1)),
                              rng.uniform(-0.2, 0.2))
    res = _lockstep(lc, nm, plant, initial, steps, warmup, 60, seed)
    res = {**_header("direct (12-state) LC RAMPC step (SME + LMS + QP) vs hand-assembled PIQP nominal MPC", horizon,
                     steps, lc, nm),
           "design": {"facets": int(design.H_x.shape[0]), "lam": design.lam, "seconds": t_design}, **res}
    _ratios(res, 2.0, None)
    _save(res, out_dir, "bench-direct")
    if not quiet:
        _print(res)
    return res


def _print(res: dict) -> None:
    from rich.console import Console
    from rich.table import Table
    t = Table(title=f"{res['benchmark']}: per-step time, N = {res['horizon']}, {res['steps']} steps (ms)")
    for c in ("what", "QP size", "wall median", "wall p95", "CPU median", "CPU p95", "QP-only median"):
        t.add_column(c)
    for name, label in (("lc", "LC RAMPC step (SME+LMS+QP)"), ("nominal", "nominal MPC (PIQP, hand-assembled)")):
        w, c, q = res["wall_ms"][name], res["cpu_ms"][name], res["wall_ms"][f"{name}_qp"]
        t.add_row(label, "x".join(map(str, res["qp_size"][name])), f"{w['median']:.3f}", f"{w['p95']:.3f}",
                  f"{c['median']:.3f}", f"{c['p95']:.3f}", f"{q['median']:.3f}")
    con = Console()
    con.print(t)
    tg = res["target"]
    ms = f" and LC median <= {tg['lc_median_ms_le']} ms" if tg["lc_median_ms_le"] is not None else ""
    con.print(f"ratio LC / nominal: median {res['ratio_median_wall']:.2f} (wall), {res['ratio_median_cpu']:.2f} "
              f"(CPU), p95 {res['ratio_p95_wall']:.2f};  target ratio <= {tg['ratio_median_le']}{ms}: "
              f"{'met' if tg['met'] else 'NOT met'}")
    con.print(f"written to {res['path']}")


SWEEP = ["scenario=mass_drop,none", "controller=nominal_mpc,lambda_tube,robust_tube", "seed=0,1,2,3"]
LAUNCHERS = {"basic": [], "joblib_2": ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"]}


def _timed_sweep(exe: list, args: list, cwd: str) -> dict:
    """One `rlc run -m` subprocess: wall time, the CPU of the sweep's processes (its launcher workers included:
    they are its children and are reaped when the sweep ends), the load before, and the time until the first job
    started (start-up, rlc's validation of every job, worker start: the sweep's serial part)."""
    import json as _json
    import os
    import resource
    import subprocess
    load0 = os.getloadavg()[0]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t_start = datetime.now().astimezone()
    t0 = time.perf_counter()
    p = subprocess.run(exe + ["run", "-m", *args], cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise RuntimeError(f"sweep {args} failed: {p.stderr[-2000:]}")
    starts = [datetime.fromisoformat(_json.loads(m.read_text())["start"])
              for m in Path(cwd, "runs", "multirun").rglob("meta.json")
              if datetime.fromisoformat(_json.loads(m.read_text())["start"]) >= t_start]
    return {"wall_s": wall, "cpu_s": (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime),
            "load_before": load0, "to_first_job_s": (min(starts) - t_start).total_seconds() if starts else None}


def _sweep_throughput(exe: list, steps: int, repeats: int, tmp: str) -> dict:
    """Both launchers `repeats` times each, in the order basic, joblib, joblib, basic, ... (a drifting load falls
    on both alike); medians. Parallel efficiency = speed-up / workers = basic wall / (2 x joblib wall)."""
    import subprocess
    sweep = [*SWEEP, f"runner.steps={steps}", "logging.print_summary=false"]
    # the designs of every controller, imports and files warm before anything is timed (both launchers alike)
    subprocess.run(exe + ["run", "-m", "controller=nominal_mpc,lambda_tube,robust_tube", "runner.steps=2",
                          "logging.print_summary=false"], cwd=tmp, check=True, capture_output=True)
    order = [n for k in range(repeats) for n in (("basic", "joblib_2") if k % 2 == 0 else ("joblib_2", "basic"))]
    runs: dict = {n: [] for n in LAUNCHERS}
    for name in order:
        runs[name].append(_timed_sweep(exe, [*sweep, *LAUNCHERS[name]], tmp))
    res: dict = {}
    for name, rs in runs.items():
        wall = float(np.median([r["wall_s"] for r in rs]))
        res[name] = {"wall_s": wall, "runs_per_min": 24 * 60 / wall,
                     "cpu_s": float(np.median([r["cpu_s"] for r in rs])), "repeats": rs}
    res["parallel_efficiency"] = res["basic"]["wall_s"] / (2 * res["joblib_2"]["wall_s"])
    res["cpu_ratio_joblib_to_basic"] = res["joblib_2"]["cpu_s"] / res["basic"]["cpu_s"]
    return res


def run_sweep_bench(out_dir: Path | None = None, steps: int = 150, quiet: bool = False, repeats: int = 2) -> dict:
    """Throughput of a 24-run sweep (2 scenarios x 3 controllers x 4 seeds, altitude loop) with the basic launcher
    vs joblib with 2 workers (runs per minute, parallel efficiency, CPU of each sweep, the load), and the logging
    overhead (parquet + Rerun on vs both off, same runs in-process) as a ratio. Each sweep runs as a real
    `rlc run -m` subprocess. On a shared machine the efficiency is bounded by the cores the other users leave:
    the CPU ratio (joblib / basic) is the part that depends on rlc alone (docs/performance.md)."""
    import os
    import sys
    import tempfile

    from ..runner import run_experiment
    exe = [sys.executable, "-c", "from rlc_cli.cli import main; main()"]
    res: dict = {"benchmark": "sweep throughput and logging overhead", "runs": 24, "steps_per_run": steps,
                 "when": datetime.now().isoformat(timespec="seconds"), "host": platform.node(),
                 "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory() as tmp:
        res.update(_sweep_throughput(exe, steps, repeats, tmp))
        res["load_after"] = os.getloadavg()[0]
        times: dict = {"on": [], "off": [], "on_wall": [], "off_wall": []}
        run_experiment(_compose(["runner.steps=2", f"runner.cache_dir={tmp}/runs/.cache"]), Path(tmp) / "log-warm",
                       quiet=True)  # Rerun, pyarrow and the design imported/read before anything is timed
        for rep in range(3):
            for mode in (("on", "off") if rep % 2 == 0 else ("off", "on")):
                rc = _compose([f"seed={rep}", f"runner.steps={2 * steps}", f"runner.cache_dir={tmp}/runs/.cache",
                               f"logging.parquet={'true' if mode == 'on' else 'false'}",
                               f"logging.rerun={'true' if mode == 'on' else 'false'}"])
                c0, t0 = time.process_time(), time.perf_counter()
                run_experiment(rc, Path(tmp) / f"log-{mode}-{rep}", quiet=True)
                times[mode].append(time.process_time() - c0)  # CPU: the other users' load is not counted
                times[f"{mode}_wall"].append(time.perf_counter() - t0)
        res["logging"] = {"what": "whole runs, CPU (process_time)", **{f"{k}_s": float(np.median(v))
                                                                       for k, v in times.items()}}
        res["logging_overhead_ratio"] = res["logging"]["on_s"] / res["logging"]["off_s"]
    res["targets"] = {"parallel_efficiency_ge": 0.8, "logging_overhead_lt": 1.10,
                      "met": bool(res["parallel_efficiency"] >= 0.8 and res["logging_overhead_ratio"] < 1.10)}
    path = _save(res, out_dir, "sweep")
    if not quiet:
        from rich.console import Console
        con = Console()
        b, j = res["basic"], res["joblib_2"]
        con.print(f"24-run sweep (median of {repeats}): basic {b['wall_s']:.1f} s ({b['runs_per_min']:.1f} runs/min, "
                  f"CPU {b['cpu_s']:.1f} s), joblib x2 {j['wall_s']:.1f} s ({j['runs_per_min']:.1f} runs/min, CPU "
                  f"{j['cpu_s']:.1f} s); parallel efficiency {res['parallel_efficiency']:.0%} (target >= 80 %), "
                  f"CPU joblib / basic {res['cpu_ratio_joblib_to_basic']:.2f}; load "
                  f"{b['repeats'][0]['load_before']:.1f} -> {res['load_after']:.1f} on {res['cpus']} cores")
        con.print(f"logging overhead (parquet + Rerun vs off, whole runs, CPU): x{res['logging_overhead_ratio']:.3f} "
                  f"(target < 1.10); written to {path}")
    return res


def run_learning_bench(out_dir: Path | None = None, quiet: bool = False) -> dict:
    """The learning chapters' cost per iteration, each against a baseline measured in the same run:

    SQP-ILC (ch. 2): wall time of one Algorithm-1 iteration (all subproblems + the simulated trial(s)), median over
    the 100 iterations of `+experiment=sqp_ilc_msd`, against the time of one simulated trial (80 exact ZOH steps of
    the true plant) - the ratio says how many trials' worth of computing an iteration costs.
    RAEMPC (ch. 3): wall time of one lifted-QP solve (cvxpy DPP + PIQP, 46 variables) against one solve of the same
    QP through PIQP's own API with the matrices cvxpy hands it (the parameter-to-solver overhead of cvxpy).
    """
    import cvxpy as cp

    from ..plants.mass_spring import A_TRUE, B_TRUE, C_OUT, simulate
    from ..runner import build_controller, build_plant, control_problem
    res: dict = {"host": platform.node(), "python": platform.python_version(), "when": datetime.now().isoformat()}
    # ---- SQP-ILC
    rc = _compose(["+experiment=sqp_ilc_msd", "runner.cache_dir=null"])
    plant, _ = build_plant(rc)
    ctl, _, _ = build_controller(rc, plant, control_problem(rc, plant), None)
    alg, n = ctl.alg, rc.plant.n_samples
    it_ms, trial_ms = [], []
    for _ in range(rc.runner.iterations):
        t0 = time.perf_counter()
        more = True
        while more:
            x = alg.next_trial()
            t1 = time.perf_counter()
            _, y = simulate(A_TRUE, B_TRUE, C_OUT, x[:n], x[n:])
            trial_ms.append((time.perf_counter() - t1) * 1e3)
            more = alg.observe(x, y[1:])
        it_ms.append((time.perf_counter() - t0) * 1e3)
    res["sqp_ilc"] = {"iteration_ms": _stats(it_ms), "trial_ms": _stats(trial_ms),
                      "ratio_iteration_to_trial": float(np.median(it_ms) / np.median(trial_ms)),
                      "final_T": float(alg.iterate[n:].sum())}
    # ---- RAEMPC lifted QP
    rc = _compose(["+experiment=raempc_brake", "runner.cache_dir=null"])
    plant, _ = build_plant(rc)
    ctl, _, _ = build_controller(rc, plant, control_problem(rc, plant), None)
    rng = np.random.default_rng(0)
    cv_ms, raw_ms, direct_ok = [], [], []
    import piqp
    import scipy.sparse as sp
    for i in range(200):
        ctl.theta_use = rng.uniform(-2, 4, 5)
        ctl.r_use = ctl.tube_radius(rng.uniform(1.6, 3.5))
        t0 = time.perf_counter()
        ok, _, _ = ctl.solve(float(rng.uniform(0, 2)), 5 * i)
        cv_ms.append((time.perf_counter() - t0) * 1e3)
        data, _, _ = ctl.qp.get_problem_data(cp.PIQP)  # the matrices cvxpy hands PIQP for this solve
        csc = lambda M: sp.csc_matrix(M) if M is not None else None  # noqa: E731
        solver = piqp.SparseSolver()
        solver.settings.eps_abs = solver.settings.eps_rel = 1e-10
        n_var = int(data["n_var"])
        P = csc(data["P"]) if data["P"] is not None else sp.csc_matrix((n_var, n_var))
        solver.setup(P, np.asarray(data["q"], float), csc(data["A"]), np.asarray(data["b"], float),
                     csc(data["F"]), None, np.asarray(data["G"], float), data.get("lower_bounds"),
                     data.get("upper_bounds"))
        t0 = time.perf_counter()
        status = solver.solve()
        raw_ms.append((time.perf_counter() - t0) * 1e3)
        direct_ok.append(status == piqp.PIQP_SOLVED and ok)
    res["raempc_qp"] = {"cvxpy_piqp_ms": _stats(cv_ms), "piqp_direct_ms": _stats(raw_ms),
                        "ratio_cvxpy_to_direct": float(np.median(cv_ms) / np.median(raw_ms)),
                        "all_solved": bool(all(direct_ok))}
    res["raeilc_nlp"] = _raeilc_nlp_bench()
    _save(res, out_dir, "learning")
    if not quiet:
        for N, v in res["raeilc_nlp"].items():
            print(f"RAEILC tube NLP, N = {N}: IPOPT with the parametric lookup (MX) build {v['lookup_build_s']:.2f} s, "
                  f"solve median {v['lookup_ms']['median']:.1f} ms; hat basis (SX, expanded) build "
                  f"{v['hat_build_s']:.2f} s, solve {v['hat_ms']['median']:.1f} ms: solve ratio hat / lookup "
                  f"{v['ratio_hat_to_lookup']:.2f}, build ratio {v['build_ratio_hat_to_lookup']:.1f}")
        s, r = res["sqp_ilc"], res["raempc_qp"]
        print(f"SQP-ILC: one Algorithm-1 iteration median {s['iteration_ms']['median']:.2f} ms "
              f"(p95 {s['iteration_ms']['p95']:.2f}), one simulated trial {s['trial_ms']['median']:.3f} ms: "
              f"ratio {s['ratio_iteration_to_trial']:.1f}; final T = {s['final_T']:.4f} s")
        print(f"RAEMPC lifted QP: cvxpy+PIQP median {r['cvxpy_piqp_ms']['median']:.3f} ms, PIQP direct "
              f"{r['piqp_direct_ms']['median']:.3f} ms: ratio {r['ratio_cvxpy_to_direct']:.1f}")
        print(f"saved {res['path']}")
    return res


def _raeilc_nlp_bench(horizons=(50, 200), repeats: int = 5) -> dict:
    """Ch. 4's problem R at t = n_t - 1 - N from rest with the prior sets (101 knots): IPOPT through CasADi with the
    parametric lookup interpolant (MX, the default) against the hat basis (SX, expanded), warm-started from the
    first solution; build time (once per horizon) and solve time."""
    from ..controllers.raeilc import tube_constants
    from ..controllers.shrinking_tube_nlp import NLPConstants, ShrinkingTubeNLP
    from ..plants.cart_pendulum import CartPendulumModel
    k = tube_constants(0.9, (0.15, 0.5), 2.5, 5.0, 0.001, model=CartPendulumModel.create())
    d = k.design
    nc = NLPConstants(P=d.P, c=d.c, b=k.bounds, u_max=5.0, w_d=k.w_d, knot_lo=-2.5, knot_hi=2.5, n_knots=101,
                      terminal_trace=float(np.trace(np.linalg.inv(d.P))) / 5)
    cK, zK = np.ones(101), np.full(101, 0.99)
    out = {}
    for N in horizons:
        row = {}
        for interp in ("lookup", "hat"):
            nlp = ShrinkingTubeNLP(nc, CartPendulumModel.terms, expand=interp == "hat", interp=interp)
            nlp.solver(N)
            r = nlp.solve(N, np.zeros(3), cK, zK, 0.918, 100.0, np.zeros(N), np.zeros((N, 3)), np.zeros(N))
            ms = []
            for _ in range(repeats):
                r2 = nlp.solve(N, np.zeros(3), cK, zK, 0.918, 100.0, r["u"], r["y"][1:], r["s"][1:])
                ms.append(r2["ms"])
            row[f"{interp}_build_s"] = nlp.build_s
            row[f"{interp}_ms"] = _stats(ms)
            row[f"{interp}_objective"] = r2["objective"]
        row["ratio_hat_to_lookup"] = row["hat_ms"]["median"] / row["lookup_ms"]["median"]
        row["build_ratio_hat_to_lookup"] = row["hat_build_s"] / row["lookup_build_s"]
        out[str(N)] = row
    return out


PARAM_PLANTS = {  # n_theta -> overrides of a linear plant with that many parameters (tests/test_extending.py's family)
    1: ["plant=linear", "plant.A0=[[1,0.1],[0,0.95]]", "plant.A=[[[0,0],[0,0.03]]]", "plant.B0=[[0],[0.1]]",
        "plant.B=[[[0],[0]]]", "plant.E=[[0,0]]", "plant.theta_true=[0.5]", "plant.prior_lower=[-1]",
        "plant.prior_upper=[1]", "plant.w_max=[0.005,0.005]", "plant.x_max=[5,2]", "plant.u_max=[2]",
        "plant.x0=[0.5,0]", "uncertainty.shape=box", "scenario=none"],
    2: ["plant=linear", "plant.A0=[[1,0.1],[0,0.95]]", "plant.A=[[[0,0],[0,0.03]],[[0,0],[0,0]]]",
        "plant.B0=[[0],[0.1]]", "plant.B=[[[0],[0]],[[0],[0.02]]]", "plant.E=[[0,0],[0,0]]",
        "plant.theta_true=[0.5,-0.3]", "plant.prior_lower=[-1,-1]", "plant.prior_upper=[1,1]",
        "plant.w_max=[0.005,0.005]", "plant.x_max=[5,2]", "plant.u_max=[2]", "plant.x0=[0.5,0]",
        "uncertainty.shape=box", "scenario=none"],
    3: ["plant=linear", "plant.A0=[[1,0.1],[0,0.95]]", "plant.A=[[[0,0],[0,0.03]],[[0,0],[0,0]],[[0,0],[0,0]]]",
        "plant.B0=[[0],[0.1]]", "plant.B=[[[0],[0]],[[0],[0.02]],[[0],[0]]]", "plant.E=[[0,0],[0,0],[0,0.01]]",
        "plant.theta_true=[0.5,-0.3,0.4]", "plant.prior_lower=[-1,-1,-1]", "plant.prior_upper=[1,1,1]",
        "plant.w_max=[0.005,0.005]", "plant.x_max=[5,2]", "plant.u_max=[2]", "plant.x0=[0.5,0]",
        "uncertainty.shape=box", "scenario=none"],
}
METHODS = ("lambda_tube", "efficient_homothetic", "flexible_tube", "homothetic_tube")


def run_methods_bench(steps: int = 60, out_dir: Path | None = None, quiet: bool = False) -> dict:
    """Issue 4's benchmark: every tube method's closed-loop step time (learning + QP, median/p95) on the altitude
    model with N = 20, against the hand-assembled PIQP nominal MPC of the same horizon measured in the same run and
    on the same states (the LC closed loop's), with variable/row counts; and the step time against N in {10, 20, 40}
    and n_theta in {1, 2, 3} (a linear plant family). The 12-state model is not tractable for these methods here
    (see docs/design-notes.md)."""
    from ..runner import build_controller, build_plant, control_problem, run_experiment
    res: dict = {"host": platform.node(), "python": platform.python_version(), "when": datetime.now().isoformat(),
                 "steps": steps, "cases": []}
    import tempfile

    def case(over, label):
        rc0 = _compose([*over, "controller=lambda_tube", "logging.rerun=false", "logging.parquet=false",
                        f"runner.steps={steps}", "runner.cache_dir=runs/.cache"])
        rows: list = []
        with tempfile.TemporaryDirectory() as td:
            run_experiment(rc0, Path(td), quiet=True, trace=rows)
        states = [np.array([r[k] for k in r if k.startswith("x_")]) for r in rows]
        out = {"case": label}
        for name in ("nominal_mpc", *METHODS):
            rc = _compose([*over, f"controller={name}", "runner.cache_dir=runs/.cache"])
            plant, _ = build_plant(rc)
            pr = control_problem(rc, plant)
            try:
                ctl, _, _ = build_controller(rc, plant, pr, Path("runs/.cache"))
            except Exception as e:  # noqa: BLE001 - a method that cannot be built is reported, not fatal
                out[name] = {"error": f"{type(e).__name__}: {e}"[:200]}
                continue
            ctl.reset(states[0], 0)
            ms, solved = [], 0
            for x in states:
                t0 = time.perf_counter()
                dec = ctl.step(0, x)
                ms.append((time.perf_counter() - t0) * 1e3)
                solved += bool(dec.info.solved)
            size = getattr(ctl, "qp_size", None) or list(ctl.qp.size)
            out[name] = {**_stats(ms[5:]), "solved": solved, "qp_size": list(size)}
        base = out["nominal_mpc"]["median"]
        for name in METHODS:
            if "median" in out[name]:
                out[name]["ratio_to_nominal"] = out[name]["median"] / base
        res["cases"].append(out)
        if not quiet:
            print(f"{label}: nominal {base:.3f} ms; " + ", ".join(
                f"{m} {out[m]['median']:.3f} ms (x{out[m]['ratio_to_nominal']:.1f}, {out[m]['qp_size'][0]}x"
                f"{out[m]['qp_size'][1]})" if "median" in out[m] else f"{m}: {out[m]['error']}" for m in METHODS),
                flush=True)
    case([], "altitude N=20")
    for N in (10, 40):
        case([f"controller.horizon={N}"], f"altitude N={N}")
    for p in (1, 2, 3):
        case(PARAM_PLANTS[p], f"linear n_theta={p} N=20")
    _save(res, out_dir, "methods")
    if not quiet:
        print(f"saved {res['path']}")
    return res
