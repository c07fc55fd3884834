"""FT and EHT on the 12-state direct quadrotor (plant=quadrotor) against the hand-assembled PIQP nominal MPC.

`python benchmarks/bench_direct_tubes.py [--steps 60] [--horizon 20] [--scenario mass_drop] [extra overrides]`:
every controller (nominal_mpc, lambda_tube, efficient_homothetic, flexible_tube; assembled backends) flies its own
closed loop from the plant's start (the same seed and disturbance draws), one step of each in rotating order; CPU
time (process_time) and wall time per step (learning + QP + reported tube), median and p95, and the ratios of the
medians against the nominal of the same run. Targets (issue 28, N = 20): EHT <= 3x, FT <= 5x the nominal, and every
tube method's p95 <= 0.1 dt. `ft_sparse` is FT on its sparse QP (`controller.backend=assembled`, PIQP), the form
the condensed default replaces, and `eht_qp` EHT with the QP at every step (`controller.unconstrained_first=false`),
both timed in the same run; the result counts the EHT steps that took the unconstrained optimum. The result goes
to runs/bench/bench-direct-tubes-*.json.
Keep --steps short on a shared machine (EHT's and the sparse FT's steps are slow: docs/design-notes.md, "The direct
matrix"). `make bench` runs `run` (part `direct_tubes` of bench_all.py): both
scenarios, mass_drop and wind, one after the other.
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from rlc_cli.tasks.bench import _save, _stats  # noqa: E402

LOOPS = (("nominal", "nominal_mpc", ()), ("lc", "lambda_tube", ()), ("eht", "efficient_homothetic", ()),
         ("ft", "flexible_tube", ()), ("ft_sparse", "flexible_tube", ("controller.backend=assembled",)),
         ("eht_qp", "efficient_homothetic", ("controller.unconstrained_first=false",)))
TARGETS = {"eht": 3.0, "ft": 5.0}  # issue 28: the step / the PIQP nominal's (median CPU)
REALTIME = 0.1  # issue 28: step p95 / dt for every tube method (real-time with a 10x margin)


def _controllers(scenario: str, horizon: int, extra: tuple[str, ...], keys):
    from rlc_cli.compose import compose_config
    from rlc_cli.runner import build_controller, build_plant, control_problem
    base = ["plant=quadrotor", f"scenario={scenario}", f"controller.horizon={horizon}",
            "runner.cache_dir=runs/.cache", *extra]
    from bench_step import CondensedNominal
    ctls, plant = {}, None
    for key, name, more in LOOPS:
        if key in keys:
            rc = compose_config([*base, f"controller={name}", *more])
            plant, _ = build_plant(rc)
            ctls[key] = build_controller(rc, plant, control_problem(rc, plant), Path("runs/.cache"))[0]
    if "nominal" in ctls:  # the fastest honest nominal: condensed, a persistent DAQP workspace (bench_step.py)
        ctls["daqp_nominal"] = CondensedNominal(ctls["nominal"])
    return ctls, plant, base


def bench(steps: int = 60, warmup: int = 5, horizon: int = 20, scenario: str = "mass_drop", seed: int = 0,
          extra: tuple[str, ...] = (), keys=tuple(k for k, _, _ in LOOPS), quiet: bool = False) -> dict:
    ctls, plant, base = _controllers(scenario, horizon, extra, keys)
    keys = list(ctls)
    x0 = plant.initial_state()
    xs = {k: x0.copy() for k in keys}
    rngs = {k: np.random.default_rng(seed) for k in keys}
    for key in keys:
        if hasattr(ctls[key], "reset"):
            ctls[key].reset(x0, 0)
    cpu, wall = {k: [] for k in keys}, {k: [] for k in keys}
    solved = {k: 0 for k in keys}
    shortcut = 0  # EHT steps that took `unconstrained_first` (the QP not called)
    for k in range(steps + warmup):
        r = k % len(keys)
        for key in keys[r:] + keys[:r]:  # rotating order
            c0, w0 = time.process_time(), time.perf_counter()
            dec = ctls[key].step(k, xs[key])
            w1, c1 = time.perf_counter(), time.process_time()
            if k >= warmup:
                cpu[key].append((c1 - c0) * 1e3)
                wall[key].append((w1 - w0) * 1e3)
                solved[key] += bool(dec.info.solved)
                shortcut += key == "eht" and ctls[key].last_unconstrained
            xs[key], _ = plant.simulate(xs[key], dec.u, k * plant.dt, rngs[key])
    res = {"benchmark": "FT/EHT step on the 12-state direct plant vs the hand-assembled PIQP nominal",
           "overrides": base, "steps": steps, "horizon": horizon, "load_avg_1min": os.getloadavg()[0],
           "cpu_ms": {k: _stats(v) for k, v in cpu.items()}, "wall_ms": {k: _stats(v) for k, v in wall.items()},
           "solved": solved, "qp_size": {k: list(getattr(c, "qp_size", None) or c.qp.size) for k, c in ctls.items()}}
    nom, nom_w = res["cpu_ms"]["nominal"]["median"], res["wall_ms"]["nominal"]["median"]
    res["ratio_cpu_median"] = {k: res["cpu_ms"][k]["median"] / nom for k in keys if k != "nominal"}
    res["ratio_wall_median"] = {k: res["wall_ms"][k]["median"] / nom_w for k in keys if k != "nominal"}
    res["targets"] = {k: {"ratio_le": t, "met": bool(res["ratio_cpu_median"][k] <= t)}
                      for k, t in TARGETS.items() if k in keys}
    res["dt_s"] = float(plant.dt)
    res["eht_shortcut_steps"] = int(shortcut)
    res["p95_over_dt"] = {k: res["cpu_ms"][k]["p95"] * 1e-3 / plant.dt for k in keys if "nominal" not in k}
    _save(res, None, "bench-direct-tubes")
    if not quiet:
        _print(res, keys, steps)
    return res


def _print(res: dict, keys, steps: int) -> None:
    print(f"direct plant, {res['overrides'][1]}, N = {res['horizon']}, load {res['load_avg_1min']:.1f}")
    print(f"{'loop':<8} {'qp size':>11} {'cpu med':>8} {'cpu p95':>8} {'wall med':>8} {'wall p95':>8} "
          f"{'x nominal':>9} solved")
    for k in keys:
        c, w = res["cpu_ms"][k], res["wall_ms"][k]
        ratio = "" if k == "nominal" else f"{res['ratio_cpu_median'][k]:.1f}"
        size = "x".join(map(str, res["qp_size"][k]))
        print(f"{k:<8} {size:>11} {c['median']:8.2f} {c['p95']:8.2f} {w['median']:8.2f} {w['p95']:8.2f} "
              f"{ratio:>9} {res['solved'][k]}/{steps}")
    for k, t in res["targets"].items():
        print(f"target {k} <= {t['ratio_le']}x nominal (CPU median): {'met' if t['met'] else 'NOT met'}")
    print(f"saved {res['path']}")


def run(quick: bool = False, quiet: bool = True) -> dict:
    """bench_all's part: mass_drop and wind at N = 20 (15 timed steps each with --quick, 40 without)."""
    steps = 15 if quick else 40
    return {"cases": [bench(steps=steps, warmup=3 if quick else 5, scenario=sc, quiet=quiet)
                      for sc in ("mass_drop", "wind")]}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--scenario", default="mass_drop")
    ap.add_argument("--only", default="nominal,lc,eht,ft,ft_sparse,eht_qp", help="loops to run (comma list)")
    ap.add_argument("extra", nargs="*", help="Hydra overrides for every loop")
    a = ap.parse_args()
    bench(steps=a.steps, horizon=a.horizon, scenario=a.scenario, extra=tuple(a.extra), keys=a.only.split(","))
