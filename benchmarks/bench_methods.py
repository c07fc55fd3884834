"""`make bench`, part 4: the tube methods (LC, EHT, FT, HT) against the nominal MPC; N and n_theta sweeps.

`python benchmarks/bench_methods.py --backends [--steps 300] [--horizon 20] [--plant-args ...]`: the EHT and FT
step (learning + QP + reported tube) with the assembled QP (`controller.backend=assembled`, core.qp.AffineQP) and
with the cvxpy oracle, against the hand-assembled PIQP nominal MPC, all in the same process: every controller flies
its own closed loop from the same starts (the same plant, seed and disturbance draws), one step of each in rotating
order, CPU time (process_time) and wall time per step; ratios are medians over the same run. Targets (issue 20,
altitude loop, N = 20): EHT <= 3x, FT <= 4x the nominal."""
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
         ("ft_cvxpy", "flexible_tube", "cvxpy"))
TARGETS = {"eht": 3.0, "ft": 4.0}


def bench_backends(steps: int = 300, warmup: int = 10, horizon: int = 20, episode: int = 60, seed: int = 0,
                   extra: tuple[str, ...] = (), quiet: bool = False) -> dict:
    from rlc_cli.compose import compose_config
    from rlc_cli.runner import build_controller, build_plant, control_problem
    base = [*extra, f"controller.horizon={horizon}", "runner.cache_dir=runs/.cache", "plant.disturbance=uniform"]
    ctls, plant = {}, None
    for key, name, backend in LOOPS:
        over = [*base, f"controller={name}"] + ([f"controller.backend={backend}"] if backend else [])
        rc = compose_config(over)
        plant, _ = build_plant(rc)
        pr = control_problem(rc, plant)
        ctls[key] = build_controller(rc, plant, pr, Path("runs/.cache"))[0]
    keys = list(ctls)
    rng0 = np.random.default_rng(seed)
    xs, rngs = {}, {}
    cpu = {k: [] for k in keys}
    wall = {k: [] for k in keys}
    solved = {k: 0 for k in keys}
    for k in range(steps + warmup):
        if k % episode == 0:
            x0 = np.array([rng0.uniform(0.3, 1.3), rng0.uniform(-0.5, 0.5)])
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
                solved[key] += bool(dec.info.get("solved", True))
            xs[key], _ = plant.simulate(xs[key], dec.u, (k % episode) * plant.dt, rngs[key])
    res = {"benchmark": "EHT/FT step, assembled QP vs cvxpy oracle vs hand-assembled PIQP nominal",
           "overrides": base, "steps": steps, "horizon": horizon,
           "cpu_ms": {k: _stats(v) for k, v in cpu.items()}, "wall_ms": {k: _stats(v) for k, v in wall.items()},
           "solved": solved,
           "qp_size": {k: list(getattr(c, "qp_size", None) or c.qp.size) for k, c in ctls.items()}}
    nom = res["cpu_ms"]["nominal"]["median"]
    nom_w = res["wall_ms"]["nominal"]["median"]
    res["ratio_cpu_median"] = {k: res["cpu_ms"][k]["median"] / nom for k in keys if k != "nominal"}
    res["ratio_wall_median"] = {k: res["wall_ms"][k]["median"] / nom_w for k in keys if k != "nominal"}
    res["targets"] = {k: {"ratio_le": t, "met": bool(res["ratio_cpu_median"][k] <= t)} for k, t in TARGETS.items()}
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
            print(f"target {k} <= {t['ratio_le']}x nominal (CPU median): {'met' if t['met'] else 'NOT met'}")
        print(f"saved {res['path']}")
    return res


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--backends", action="store_true", help="EHT/FT assembled vs cvxpy vs the PIQP nominal")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("extra", nargs="*", help="Hydra overrides for every loop, e.g. scenario=wind")
    a = ap.parse_args()
    if a.backends:
        bench_backends(steps=a.steps, horizon=a.horizon, extra=tuple(a.extra))
    else:
        run_methods_bench()
