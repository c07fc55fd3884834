"""Issue 28 item 2, the first kernels (docs/kernels.md): the compiled set-membership update and LMS step against the
numpy reference, in the same run, on the same transitions.

Cases: the bench plants of bench_sme.py (n = 2 and 4 states, p = 1..4, hypercube) and the models of the two built-in
plants (the altitude loop, p = 1; the direct 12-state quadrotor with wind, p = 3), shape as `uncertainty.shape=auto`
resolves it. Transitions (x, u, x+ = model(x, u, theta*) + w, w inside W) are drawn once; `SetMembership.update`
(method "auto") and `LMSEstimator.update` run them with `kernel=True` and `kernel=False`, in alternating blocks of
`block` calls (one clock read per block, so the clock's own cost is not in the figure), both from the same state.
Per-call CPU (process_time) medians over the blocks; the largest difference of the two estimators' sets and
estimates (they must agree to round-off). Goals (issue 28): update <= 25 us for p <= 4, LMS step <= 10 us."""
from __future__ import annotations

import argparse
import time

import numpy as np

from rlc_cli.uncertainty import _kernels
from rlc_cli.uncertainty.point_estimate import LMSEstimator
from rlc_cli.uncertainty.set_membership import SetMembership, resolve_shape

GOAL_SM_US, GOAL_LMS_US = 25.0, 10.0


def _bench_case(n: int, p: int, seed: int = 0) -> dict:
    import bench_sme
    w = np.full(n, 0.01)
    return {"name": f"bench plant n = {n}, p = {p}", "model": bench_sme.plant(n, p, seed),
            "H_w": np.vstack([np.eye(n), -np.eye(n)]), "h_w": np.concatenate([w, w]),
            "lo": np.full(p, 0.2), "hi": np.full(p, 1.4), "x0": np.zeros(n), "x_spread": 1.0,
            "u": (np.full(1, -1.0), np.full(1, 1.0))}


def _plant_case(name: str, overrides: list[str]) -> dict:
    from rlc_cli.compose import compose_config
    from rlc_cli.runner import build_plant, control_problem
    rc = compose_config([*overrides, "runner.cache_dir=null"])
    plant, _ = build_plant(rc)
    pr = control_problem(rc, plant)
    return {"name": name, "model": pr.model, "H_w": pr.W.H, "h_w": pr.W.h, "lo": pr.theta_lo, "hi": pr.theta_hi,
            "x0": np.asarray(pr.x_ref, float), "x_spread": 0.2, "u": pr.u_bounds,
            "shape": resolve_shape(rc.uncertainty.shape, pr.theta_lo, pr.theta_hi)}


def transitions(case: dict, count: int, seed: int = 1) -> list[tuple]:
    """`count` transitions around x0 with theta* inside the prior and w inside the box W (W is a box here)."""
    rng = np.random.default_rng(seed)
    mod, n = case["model"], case["model"].n
    theta = rng.uniform(case["lo"] + 0.25 * (case["hi"] - case["lo"]), case["hi"] - 0.25 * (case["hi"] - case["lo"]))
    w_max = case["h_w"][:n]
    out = []
    for _ in range(count):
        x = case["x0"] + case["x_spread"] * rng.uniform(-1, 1, size=n)
        u = rng.uniform(*case["u"])
        out.append((x, u, mod.step(x, u, theta) + rng.uniform(-w_max, w_max)))
    return out


def _timed(blocks: list, run) -> list[float]:
    """Per-call CPU us of `run(block)` for each block."""
    out = []
    for b in blocks:
        c0 = time.process_time()
        run(b)
        out.append(1e6 * (time.process_time() - c0) / len(b))
    return out


def run_case(case: dict, count: int, block: int) -> dict:
    """Kernel and reference on the same transitions, alternating blocks; medians and the largest difference."""
    mod, shape = case["model"], case.get("shape", "hypercube")
    sme = {k: SetMembership(mod, case["H_w"], case["h_w"], case["lo"], case["hi"], shape=shape, kernel=k)
           for k in (True, False)}
    sup = 1.0  # mu well inside any bound: the step's cost does not depend on it
    lms = {k: LMSEstimator(mod, 0.5 * (case["lo"] + case["hi"]), 1e-3, sup, kernel=k) for k in (True, False)}
    trs = transitions(case, count)
    blocks = [trs[i:i + block] for i in range(0, count, block)]
    cpu = {("sm", k): [] for k in (True, False)} | {("lms", k): [] for k in (True, False)}
    diff = {"sm": 0.0, "lms": 0.0}
    lo, hi = case["lo"], case["hi"]
    for i, b in enumerate(blocks):
        for k in ((True, False) if i % 2 == 0 else (False, True)):
            cpu["sm", k] += _timed([b], lambda bb, e=sme[k]: [e.update(*t) for t in bb])
            cpu["lms", k] += _timed([b], lambda bb, e=lms[k]: [e.update(*t, lo, hi) for t in bb])
        a, r = sme[True].state, sme[False].state
        diff["sm"] = max(diff["sm"], float(np.max(np.abs(a.lo - r.lo))), float(np.max(np.abs(a.hi - r.hi))))
        diff["lms"] = max(diff["lms"], float(np.max(np.abs(lms[True].theta_hat - lms[False].theta_hat))))
    med = {f"{w}_{'kernel' if k else 'numpy'}_us": float(np.median(v)) for (w, k), v in cpu.items()}
    return {"case": case["name"], "n": mod.n, "p": mod.p, "shape": shape, "calls": count, **med,
            "sm_max_difference": diff["sm"], "lms_max_difference": diff["lms"],
            "final_eta": sme[True].state.eta}


def main(count: int = 2000, block: int = 20, quiet: bool = False) -> dict:
    if not _kernels.ENABLED:
        raise RuntimeError(f"the compiled kernels are off ({_kernels.WHY}): nothing to compare")
    cases = [_bench_case(n, p) for n in (2, 4) for p in (1, 2, 3, 4)]
    cases += [_plant_case("altitude loop", []), _plant_case("direct quadrotor, wind", ["plant=quadrotor",
                                                                                        "scenario=wind"])]
    rows = [run_case(c, count, block) for c in cases]
    res = {"what": "per-call CPU us, medians over blocks, kernel and numpy reference on the same transitions",
           "goal_sm_us": GOAL_SM_US, "goal_lms_us": GOAL_LMS_US, "rows": rows}
    if not quiet:
        print("| case | shape | SM kernel us | SM numpy us | ratio | LMS kernel us | LMS numpy us | ratio | max diff |")
        print("|---|---|---|---|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['case']} | {r['shape']} | {r['sm_kernel_us']:.1f} | {r['sm_numpy_us']:.1f} | "
                  f"{r['sm_numpy_us'] / r['sm_kernel_us']:.0f}x | {r['lms_kernel_us']:.1f} | {r['lms_numpy_us']:.1f} |"
                  f" {r['lms_numpy_us'] / r['lms_kernel_us']:.0f}x | "
                  f"{max(r['sm_max_difference'], r['lms_max_difference']):.1e} |")
    return res


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=2000, help="transitions per case")
    ap.add_argument("--block", type=int, default=20, help="calls per clock read")
    a = ap.parse_args()
    main(a.count, a.block)
