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
    from .compose import compose_config
    return compose_config(overrides)


def _stats(a) -> dict:
    a = np.asarray(a, float)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "mean": float(a.mean()),
            "max": float(a.max()), "n": int(a.size)}


def run_bench(steps: int = 600, warmup: int = 20, horizon: int = 20, seed: int = 0, out_dir: Path | None = None,
              quiet: bool = False) -> dict:
    from .runner import build_controller, build_plant, control_problem
    rc_lc = _compose([f"controller.horizon={horizon}", "runner.cache_dir=null", "plant.disturbance=uniform"])
    rc_nm = _compose(["controller=nominal_mpc", f"controller.horizon={horizon}", "runner.cache_dir=null"])
    plant, _ = build_plant(rc_lc)
    pr = control_problem(rc_lc, plant)
    lc, design, _ = build_controller(rc_lc, plant, pr, None)
    nm, _, _ = build_controller(rc_nm, plant, pr, None)
    rng = np.random.default_rng(seed)
    episode = 120
    wall = {"lc": [], "nominal": [], "lc_qp": [], "nominal_qp": []}
    cpu = {"lc": [], "nominal": []}
    solved = {"lc": 0, "nominal": 0}
    total = steps + warmup
    k = 0
    x = None
    while k < total:
        if k % episode == 0:
            x = np.array([rng.uniform(0.3, 1.3), rng.uniform(-0.5, 0.5)])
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
                wall[f"{name}_qp"].append(dec[name].info["solve_ms"])
                solved[name] += bool(dec[name].info["solved"])
        x, _ = plant.simulate(x, dec["lc"].u, (k % episode) * plant.dt, rng)
        k += 1
    res = {"benchmark": "altitude LC RAMPC step (SME + LMS + QP) vs hand-assembled PIQP nominal MPC",
           "when": datetime.now().isoformat(timespec="seconds"), "host": platform.node(),
           "python": platform.python_version(), "horizon": horizon, "steps": steps,
           "qp_size": {"lc": list(lc.qp.size), "nominal": list(nm.qp.size)},
           "wall_ms": {k_: _stats(v) for k_, v in wall.items()}, "cpu_ms": {k_: _stats(v) for k_, v in cpu.items()},
           "solved": solved}
    res["ratio_median_wall"] = res["wall_ms"]["lc"]["median"] / res["wall_ms"]["nominal"]["median"]
    res["ratio_p95_wall"] = res["wall_ms"]["lc"]["p95"] / res["wall_ms"]["nominal"]["p95"]
    res["ratio_median_cpu"] = res["cpu_ms"]["lc"]["median"] / res["cpu_ms"]["nominal"]["median"]
    res["target"] = {"ratio_median_le": 3.0, "lc_median_ms_le": 1.0,
                     "met": bool(res["ratio_median_wall"] <= 3.0 and res["wall_ms"]["lc"]["median"] <= 1.0)}
    out_dir = Path(out_dir or "runs/bench")
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"bench-{datetime.now().strftime('%Y%m%d-%H%M%S')}.json"
    path.write_text(json.dumps(res, indent=2))
    res["path"] = str(path)
    if not quiet:
        _print(res)
    return res


def _print(res: dict) -> None:
    from rich.console import Console
    from rich.table import Table
    t = Table(title=f"per-step time, N = {res['horizon']}, {res['steps']} steps (ms)")
    for c in ("what", "QP size", "wall median", "wall p95", "CPU median", "CPU p95", "QP-only median"):
        t.add_column(c)
    for name, label in (("lc", "LC RAMPC step (SME+LMS+QP)"), ("nominal", "nominal MPC (PIQP, hand-assembled)")):
        w, c, q = res["wall_ms"][name], res["cpu_ms"][name], res["wall_ms"][f"{name}_qp"]
        t.add_row(label, "x".join(map(str, res["qp_size"][name])), f"{w['median']:.3f}", f"{w['p95']:.3f}",
                  f"{c['median']:.3f}", f"{c['p95']:.3f}", f"{q['median']:.3f}")
    con = Console()
    con.print(t)
    tg = res["target"]
    con.print(f"ratio LC / nominal: median {res['ratio_median_wall']:.2f} (wall), {res['ratio_median_cpu']:.2f} "
              f"(CPU), p95 {res['ratio_p95_wall']:.2f};  target ratio <= {tg['ratio_median_le']} and LC median <= "
              f"{tg['lc_median_ms_le']} ms: {'met' if tg['met'] else 'NOT met'}")
    con.print(f"written to {res['path']}")
