"""`make bench`, part 4: the tube methods (LC, EHT, FT, HT) against the nominal MPC; N and n_theta sweeps.

`python benchmarks/bench_methods.py --backends [--steps 300] [--horizon 20] [--plant-args ...]`: the EHT and FT
step (learning + QP + reported tube) with the assembled QP (`controller.backend=assembled`, core.qp.AffineQP) and
with the cvxpy oracle, against the hand-assembled PIQP nominal MPC, all in the same process: every controller flies
its own closed loop from the same starts (the same plant, seed and disturbance draws), one step of each in rotating
order, CPU time (process_time) and wall time per step; ratios are medians over the same run. Targets (issue 20,
altitude loop, N = 20): EHT <= 3x, FT <= 4x, HT <= 20x the nominal and HT <= 2 ms.

`python benchmarks/bench_methods.py --growth [--steps 20] [--quick]`: the cost growth (issue 20) of every tube method
(LC, EHT, FT, HT, default backends) and the nominal: step time against the horizon N in {10, 20, 40, 80} (altitude
loop, n_theta = 1) and against n_theta in {1, 2, 3, 4} (N = 20, the linear 2-state family of `linear_family`), each
point a lock-step run of its own (every controller flies its own closed loop from the same start and disturbance
draws, rotating order, CPU time per step, median), and the fitted exponents: the least-squares slope of log(step
time) against log N and against log n_theta, and, since the tube rows grow as 2^n_theta, the fitted factor per added
parameter (exp of the slope of log(step time) against n_theta). `--quick` times 8 steps per point (a smoke run)."""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from rlc_cli.tasks.bench import _save, _stats, run_methods_bench  # noqa: E402

LOOPS = (("nominal", "nominal_mpc", None), ("eht", "efficient_homothetic", "assembled"),
         ("eht_cvxpy", "efficient_homothetic", "cvxpy"), ("ft", "flexible_tube", "assembled"),
         ("ft_cvxpy", "flexible_tube", "cvxpy"), ("ft_condensed", "flexible_tube", "condensed"),
         ("ht", "homothetic_tube", "assembled"),
         ("ht_cvxpy", "homothetic_tube", "cvxpy"))
TARGETS = {"eht": 3.0, "ft": 4.0, "ht": 20.0}
MS_TARGETS = {"ht": 2.0}  # CPU median per step, ms


def _build(overrides: list[str]):
    """(controller, plant) for one composed configuration (designs cached in runs/.cache)."""
    from rlc_cli.compose import compose_config
    from rlc_cli.runner import build_controller, build_plant, control_problem
    rc = compose_config([*overrides, "runner.cache_dir=runs/.cache"])
    plant, _ = build_plant(rc)
    return build_controller(rc, plant, control_problem(rc, plant), Path("runs/.cache"))[0], plant


def _fly(ctls: dict, plant, initial, steps: int, warmup: int, episode: int, seed: int):
    """Every controller flies its own closed loop from the same starts (`initial(rng)` per episode) and the same
    disturbance draws, one step of each in rotating order; CPU (process_time) and wall ms per step after `warmup`,
    and the solved counts."""
    keys = list(ctls)
    rng0 = np.random.default_rng(seed)
    xs, rngs = {}, {}
    cpu = {k: [] for k in keys}
    wall = {k: [] for k in keys}
    solved = {k: 0 for k in keys}
    for k in range(steps + warmup):
        if k % episode == 0:
            x0 = initial(rng0)
            for key in keys:
                xs[key] = x0.copy()
                rngs[key] = np.random.default_rng([seed, k])
                ctls[key].reset(x0, k // episode)
        r = k % len(keys)
        for key in keys[r:] + keys[:r]:  # rotating order
            c0, w0 = time.process_time(), time.perf_counter()
            dec = ctls[key].step(k % episode, xs[key])
            w1, c1 = time.perf_counter(), time.process_time()
            if k >= warmup:
                cpu[key].append((c1 - c0) * 1e3)
                wall[key].append((w1 - w0) * 1e3)
                solved[key] += bool(dec.info.solved)
            xs[key], _ = plant.simulate(xs[key], dec.u, (k % episode) * plant.dt, rngs[key])
    return cpu, wall, solved


def _altitude_start(rng):
    return np.array([rng.uniform(0.3, 1.3), rng.uniform(-0.5, 0.5)])


def bench_backends(steps: int = 300, warmup: int = 10, horizon: int = 20, episode: int = 60, seed: int = 0,
                   extra: tuple[str, ...] = (), quiet: bool = False) -> dict:
    base = [*extra, f"controller.horizon={horizon}", "runner.cache_dir=runs/.cache", "plant.disturbance=uniform"]
    ctls, plant = {}, None
    for key, name, backend in LOOPS:
        over = [*base, f"controller={name}"] + ([f"controller.backend={backend}"] if backend else [])
        ctls[key], plant = _build(over)
    keys = list(ctls)
    cpu, wall, solved = _fly(ctls, plant, _altitude_start, steps, warmup, episode, seed)
    res = {"benchmark": "EHT/FT/HT step, assembled QP vs cvxpy oracle vs hand-assembled PIQP nominal",
           "overrides": base, "steps": steps, "horizon": horizon,
           "cpu_ms": {k: _stats(v) for k, v in cpu.items()}, "wall_ms": {k: _stats(v) for k, v in wall.items()},
           "solved": solved,
           "qp_size": {k: list(getattr(c, "qp_size", None) or c.qp.size) for k, c in ctls.items()}}
    nom = res["cpu_ms"]["nominal"]["median"]
    nom_w = res["wall_ms"]["nominal"]["median"]
    res["ratio_cpu_median"] = {k: res["cpu_ms"][k]["median"] / nom for k in keys if k != "nominal"}
    res["ratio_wall_median"] = {k: res["wall_ms"][k]["median"] / nom_w for k in keys if k != "nominal"}
    res["targets"] = {k: {"ratio_le": t, "met": bool(res["ratio_cpu_median"][k] <= t)} for k, t in TARGETS.items()}
    for k, t in MS_TARGETS.items():
        res["targets"][k].update(ms_le=t, met=bool(res["targets"][k]["met"] and res["cpu_ms"][k]["median"] <= t))
    _save(res, None, "bench-tube-backends")
    if not quiet:
        print(f"{'loop':<10} {'qp size':>10} {'cpu med':>8} {'cpu p95':>8} {'wall med':>8} {'x nominal':>9} solved")
        for k in keys:
            c, w = res["cpu_ms"][k], res["wall_ms"][k]
            ratio = "" if k == "nominal" else f"{res['ratio_cpu_median'][k]:.2f}"
            size = "x".join(map(str, res["qp_size"][k]))
            print(f"{k:<10} {size:>10} {c['median']:8.3f} {c['p95']:8.3f} {w['median']:8.3f} {ratio:>9} "
                  f"{solved[k]}/{steps}")
        for k, t in res["targets"].items():
            ms = f" and <= {t['ms_le']} ms" if "ms_le" in t else ""
            print(f"target {k} <= {t['ratio_le']}x nominal{ms} (CPU median): {'met' if t['met'] else 'NOT met'}")
        print(f"saved {res['path']}")
    return res


GROWTH = (("nominal", "nominal_mpc"), ("lc", "lambda_tube"), ("eht", "efficient_homothetic"),
          ("ft", "flexible_tube"), ("ht", "homothetic_tube"))
HORIZONS = (10, 20, 40, 80)
N_THETA = (1, 2, 3, 4)
# the linear 2-state family x+ = A(th) x + B(th) u + E(th) + w; parameter r enters through one term (tests/
# test_extending.py's family for r < 3: a damping term, an input gain, an offset; r = 3: a spring term)
_FAMILY = (("A", [[0, 0], [0, 0.03]]), ("B", [[0], [0.02]]), ("E", [0, 0.01]), ("A", [[0, 0], [-0.02, 0]]))
_FAMILY_TRUE = (0.5, -0.3, 0.4, 0.2)


def linear_family(p: int) -> list[str]:
    """Hydra overrides of the linear plant with p parameters (p <= 4), box prior [-1, 1]^p, box set estimate."""
    zA, zB, zE = [[0, 0], [0, 0]], [[0], [0]], [0, 0]
    A = [term if kind == "A" else zA for kind, term in _FAMILY[:p]]
    B = [term if kind == "B" else zB for kind, term in _FAMILY[:p]]
    E = [term if kind == "E" else zE for kind, term in _FAMILY[:p]]
    lst = lambda v: str(v).replace(" ", "")  # noqa: E731
    return ["plant=linear", "plant.A0=[[1,0.1],[0,0.95]]", f"plant.A={lst(A)}", "plant.B0=[[0],[0.1]]",
            f"plant.B={lst(B)}", f"plant.E={lst(E)}", f"plant.theta_true={lst(list(_FAMILY_TRUE[:p]))}",
            f"plant.prior_lower={lst([-1] * p)}", f"plant.prior_upper={lst([1] * p)}", "plant.w_max=[0.005,0.005]",
            "plant.x_max=[5,2]", "plant.u_max=[2]", "plant.x0=[0.5,0]", "uncertainty.shape=box", "scenario=none"]


def exponent(xs, ys) -> float:
    """The least-squares slope of log y against log x (step time ~ x^slope)."""
    return float(np.polyfit(np.log(np.asarray(xs, float)), np.log(np.asarray(ys, float)), 1)[0])


def growth_factor(xs, ys) -> float:
    """exp of the least-squares slope of log y against x (step time ~ factor^x)."""
    return float(np.exp(np.polyfit(np.asarray(xs, float), np.log(np.asarray(ys, float)), 1)[0]))


def _growth_point(over: list[str], steps: int, warmup: int, seed: int) -> dict:
    """One point of the growth table: every method of GROWTH built for `over` and flown in lock-step; CPU median
    and p95 per step (ms), QP size, solved count; a method that cannot be built is reported with its error."""
    ctls, plant, out = {}, None, {}
    for key, name in GROWTH:
        try:
            ctls[key], plant = _build([*over, f"controller={name}"])
        except Exception as e:  # noqa: BLE001 - reported in the table, the other methods still run
            out[key] = {"error": f"{type(e).__name__}: {e}"[:200]}
    x0 = np.asarray(plant.initial_state(), float)
    cpu, wall, solved = _fly(ctls, plant, lambda rng: x0.copy(), steps, warmup, steps + warmup, seed)
    for key, c in ctls.items():
        size = getattr(c, "qp_size", None) or c.qp.size
        out[key] = {"cpu_ms": _stats(cpu[key]), "wall_ms": _stats(wall[key]), "solved": solved[key],
                    "qp_size": [int(v) for v in size]}
    base = out["nominal"]["cpu_ms"]["median"]
    for key in ctls:
        out[key]["ratio_to_nominal"] = out[key]["cpu_ms"]["median"] / base
    return out


def bench_growth(steps: int = 20, warmup: int = 3, seed: int = 0, quick: bool = False, quiet: bool = False) -> dict:
    """The cost growth table (module docstring): step time against N and n_theta for every method, fitted exponents."""
    steps = 8 if quick else steps
    t0 = time.perf_counter()
    res: dict = {"benchmark": "cost growth: step time (CPU median) against N and n_theta, every tube method and the "
                              "nominal, default backends", "steps": steps, "warmup": warmup,
                 "horizon_case": "altitude (quadrotor_altitude, n_theta = 1), plant.disturbance=uniform",
                 "n_theta_case": "linear 2-state family (bench_methods.linear_family), N = 20",
                 "horizon": {}, "n_theta": {}}
    for N in HORIZONS:
        res["horizon"][str(N)] = _growth_point([f"controller.horizon={N}", "plant.disturbance=uniform"], steps,
                                               warmup, seed)
        if not quiet:
            _print_point(f"altitude N={N}", res["horizon"][str(N)])
    for p in N_THETA:
        res["n_theta"][str(p)] = _growth_point([*linear_family(p), "controller.horizon=20"], steps, warmup, seed)
        if not quiet:
            _print_point(f"linear n_theta={p} N=20", res["n_theta"][str(p)])
    res["exponent_N"], res["exponent_n_theta"], res["factor_per_theta"] = {}, {}, {}
    for key, _ in GROWTH:
        for axis, xs, name in (("horizon", HORIZONS, "exponent_N"), ("n_theta", N_THETA, "exponent_n_theta")):
            pts = [(x, res[axis][str(x)][key]["cpu_ms"]["median"]) for x in xs if "cpu_ms" in res[axis][str(x)][key]]
            res[name][key] = exponent(*zip(*pts)) if len(pts) >= 2 else None
            if axis == "n_theta":  # the tube rows grow as 2^n_theta: the fitted factor per added parameter
                res["factor_per_theta"][key] = growth_factor(*zip(*pts)) if len(pts) >= 2 else None
    res["seconds"] = time.perf_counter() - t0
    _save(res, None, "bench-growth")
    if not quiet:
        print(growth_markdown(res))
        print(f"saved {res['path']} ({res['seconds']:.0f} s)")
    return res


def _print_point(label: str, pt: dict) -> None:
    print(f"{label}: " + ", ".join(f"{k} {v['cpu_ms']['median']:.3f} ms" if "cpu_ms" in v else f"{k}: {v['error']}"
                                   for k, v in pt.items()), flush=True)


def growth_markdown(res: dict) -> str:
    """The growth table: one row per method, the CPU median (ms) at every N and n_theta, the fitted exponents."""
    head = ([f"N={N}" for N in HORIZONS] + ["slope vs N"] + [f"n_theta={p}" for p in N_THETA] + ["slope vs n_theta",
                                                                                                  "factor per theta"])
    out = ["| method | " + " | ".join(head) + " |", "|---" * (len(head) + 1) + "|"]

    def cell(pt):
        return f"{pt['cpu_ms']['median']:.3g}" if "cpu_ms" in pt else "n/a"

    def slope(v):
        return "" if v is None else f"{v:.2f}"
    for key, _ in GROWTH:
        row = [cell(res["horizon"][str(N)][key]) for N in HORIZONS] + [slope(res["exponent_N"][key])]
        row += [cell(res["n_theta"][str(p)][key]) for p in N_THETA] + [slope(res["exponent_n_theta"][key]),
                                                                      slope(res.get("factor_per_theta", {}).get(key))]
        out.append(f"| {key} | " + " | ".join(row) + " |")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--backends", action="store_true", help="EHT/FT/HT assembled vs cvxpy vs the PIQP nominal")
    ap.add_argument("--growth", action="store_true", help="step time against N and n_theta, fitted exponents")
    ap.add_argument("--quick", action="store_true", help="--growth: 8 steps per point (a smoke run)")
    ap.add_argument("--steps", type=int, default=None, help="timed steps (default 300 --backends, 20 --growth)")
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("extra", nargs="*", help="Hydra overrides for every loop, e.g. scenario=wind")
    a = ap.parse_args()
    if a.backends:
        bench_backends(steps=a.steps or 300, horizon=a.horizon, extra=tuple(a.extra))
    elif a.growth:
        bench_growth(steps=a.steps or 20, quick=a.quick)
    else:
        run_methods_bench()
