"""Set-membership update (LP 2.12 on a box/hypercube) per transition, p = 1..4: the exact dual simplex path
(`method="auto"`) against the earlier HiGHS LP path (`method="lp"`) on the same transitions, in the same run, both
in numpy (`kernel=False`; the compiled kernel against this numpy path is bench_kernels.py).

A linear plant x+ = (A0 + sum_i th_i A_i) x + (B0 + sum_i th_i B_i) u + w (n = 2 and n = 4 states, |w| <= w_max),
excited by random inputs, theta* inside the prior; both estimators see the same (x, u, x+) and are timed in
alternating order (CPU time, `time.process_time`). Reports the medians, their ratio, and the largest difference
between the two sets (they must agree: both are the exact LP box)."""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from rlc_cli.core.models import AffineModel
from rlc_cli.uncertainty.set_membership import SetMembership


def plant(n: int, p: int, seed: int) -> AffineModel:
    """A stable-ish chain of double integrators; theta_i scales entry i of the coupling (A) or input (B) terms."""
    rng = np.random.default_rng(seed)
    A0 = np.eye(n) + 0.1 * np.diag(np.ones(n - 1), 1)
    B0 = np.zeros((n, 1))
    B0[-1, 0] = 0.1
    A = np.zeros((p, n, n))
    B = np.zeros((p, n, 1))
    for i in range(p):
        if i % 2 == 0:
            B[i] = 0.05 * rng.uniform(0.5, 1.0, size=(n, 1))
        else:
            A[i, rng.integers(0, n), rng.integers(0, n)] = -0.05
    return AffineModel(A0, B0, np.zeros(n), A, B, np.zeros((p, n)))


def run(n: int, p: int, steps: int, shape: str, seed: int = 0) -> dict:
    mod = plant(n, p, seed)
    rng = np.random.default_rng(seed + 1)
    w_max = np.full(n, 0.01)
    H_w = np.vstack([np.eye(n), -np.eye(n)])
    h_w = np.concatenate([w_max, w_max])
    lo0, hi0 = np.full(p, 0.2), np.full(p, 1.4)
    theta = rng.uniform(0.4, 1.2, size=p)
    est = {m: SetMembership(mod, H_w, h_w, lo0, hi0, shape=shape, method=m, kernel=False) for m in ("auto", "lp")}
    cpu = {"auto": [], "lp": []}
    diff = 0.0
    x = np.zeros(n)
    for k in range(steps):
        u = rng.uniform(-1.0, 1.0, size=1)
        x_next = mod.step(x, u, theta) + rng.uniform(-w_max, w_max)
        for m in (("auto", "lp") if k % 2 == 0 else ("lp", "auto")):
            c0 = time.process_time()
            est[m].update(x, u, x_next)
            cpu[m].append(time.process_time() - c0)
        a, b = est["auto"].state, est["lp"].state
        diff = max(diff, float(np.max(np.abs(a.lo - b.lo))), float(np.max(np.abs(a.hi - b.hi))))
        assert est["auto"].state.contains(theta, tol=1e-7), "theta* left the set"
        x = np.clip(x_next, -2.0, 2.0)
    med = {m: 1e3 * float(np.median(v)) for m, v in cpu.items()}
    p95 = {m: 1e3 * float(np.percentile(v, 95)) for m, v in cpu.items()}
    return {"n": n, "p": p, "shape": shape, "steps": steps, "auto_ms": med["auto"], "lp_ms": med["lp"],
            "auto_p95_ms": p95["auto"], "lp_p95_ms": p95["lp"], "ratio": med["auto"] / med["lp"],
            "max_set_difference": diff, "final_eta": est["auto"].state.eta}


def main(steps: int = 200, out: Path | None = None, quiet: bool = False) -> dict:
    rows = [run(n, p, steps, shape) for n in (2, 4) for p in (1, 2, 3, 4) for shape in ("hypercube",)]
    res = {"what": "set-membership update per transition (CPU ms, median)", "goal_ms": 0.5, "rows": rows}
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(res, indent=2))
    if not quiet:
        print("| n | p | dual simplex ms | HiGHS LP ms | ratio | p95 ms | max |set diff| |")
        print("|---|---|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['n']} | {r['p']} | {r['auto_ms']:.3f} | {r['lp_ms']:.3f} | {r['ratio']:.2f} | "
                  f"{r['auto_p95_ms']:.3f} | {r['max_set_difference']:.1e} |")
    return res


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/sme.json"))
    a = ap.parse_args()
    main(a.steps, a.out)
