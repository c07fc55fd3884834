"""Every tube method on every built-in plant: the step's p95 CPU time against the plant's sample time dt (issue 28:
real-time with a 10x margin, p95 <= 0.1 dt).

`python benchmarks/bench_realtime.py [--steps 60]`: for each built-in plant and each controller whose spec declares
the offline tube design (LC, HT, EHT, FT, the robust tube), compose the default experiment with that plant and
controller, build it as the runner does (refusals are reported with their reason, not timed), and fly one closed
loop from the plant's start: the controller sees what the runner gives it (the plant's measurement, or its state in
the model's coordinates), each `step` timed by process_time. Reports median and p95 CPU ms, dt and p95 / dt per pair.
`make bench` runs it as part `realtime` of bench_all.py.
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from rlc_cli.tasks.bench import _save, _stats  # noqa: E402

GOAL = 0.1  # step p95 / dt


def _pair(plant_name: str, ctl_name: str):
    """(controller, plant, PlantView) built as the runner builds them, or the refusal's message."""
    from rlc_cli.compose import compose_config
    from rlc_cli.config import ConfigError
    from rlc_cli.core.design import DesignError
    from rlc_cli.runner import build_controller, build_plant, control_problem
    from rlc_cli.runner.build import PlantView, preflight
    try:
        rc = compose_config([f"plant={plant_name}", f"controller={ctl_name}", "runner.cache_dir=runs/.cache"])
        preflight(rc)  # the run's own refusals (a pairing the plant or the method declines)
        plant, _ = build_plant(rc)
        pr = control_problem(rc, plant)
        ctl = build_controller(rc, plant, pr, Path("runs/.cache"))[0]
    except (ConfigError, DesignError, ValueError) as e:
        return str(e).strip().splitlines()[-1][:160]
    return ctl, plant, PlantView.of(plant, pr.model)


def fly(ctl, plant, pv, steps: int, warmup: int, seed: int = 0) -> list[float]:
    rng = np.random.default_rng(seed)
    x = np.asarray(plant.initial_state(), float)
    ctl.reset(pv.project(x), 0)
    cpu = []
    for k in range(steps + warmup):
        y = pv.measure(x, rng) if pv.measure is not None else pv.project(x)
        c0 = time.process_time()
        dec = ctl.step(k, y)
        c1 = time.process_time()
        if k >= warmup:
            cpu.append((c1 - c0) * 1e3)
        x, _ = plant.simulate(x, np.asarray(dec.u, float), k * plant.dt, rng)
    return cpu


def run(steps: int = 60, warmup: int = 5, quiet: bool = True) -> dict:
    from rlc_cli import registry
    plants = sorted(registry.builtins("plant"))
    methods = sorted(registry.names("controller", lambda e: e.spec.offline_design == "tube"))
    rows = []
    for p in plants:
        for m in methods:
            built = _pair(p, m)
            if isinstance(built, str):
                rows.append({"plant": p, "controller": m, "refused": built})
                continue
            ctl, plant, pv = built
            st = _stats(fly(ctl, plant, pv, steps, warmup))
            r = st["p95"] * 1e-3 / plant.dt
            rows.append({"plant": p, "controller": m, "dt_s": float(plant.dt), "cpu_ms": st, "p95_over_dt": r,
                         "met": bool(r <= GOAL)})
            if not quiet:
                print(f"{p:<22} {m:<22} median {st['median']:7.2f} ms  p95 {st['p95']:7.2f} ms  dt {plant.dt:g} s  "
                      f"p95/dt {r:.4f}")
    timed = [r for r in rows if "refused" not in r]
    res = {"benchmark": "tube methods x built-in plants: step p95 / dt", "steps": steps, "goal_p95_over_dt": GOAL,
           "load_avg_1min": os.getloadavg()[0], "rows": rows,
           "worst": max(timed, key=lambda r: r["p95_over_dt"]) if timed else None,
           "met": bool(timed) and all(r["met"] for r in timed)}
    _save(res, None, "bench-realtime")
    if not quiet:
        for r in rows:
            if "refused" in r:
                print(f"{r['plant']:<22} {r['controller']:<22} refused: {r['refused']}")
    return res


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=60)
    a = ap.parse_args()
    run(steps=a.steps, quiet=False)
