"""Controller build time (issue 28 item 1): `runner.build.build_controller` on the 12-state plant with the wind
scenario, CPU seconds (`time.process_time`) with single-threaded BLAS (a multithreaded BLAS's process time counts
every thread), the offline design already cached (its own time is not the build's), minimum of `--repeat` builds in
one process, each with the process's QP memo emptied first (`core.qp.memo_key`: a second build of the same QP in a
process takes the first one's maps, which is reported beside it as `again_s`). The goal is <= 0.5 s per tube method.

    python benchmarks/bench_build.py [--repeat 3] [--controllers nominal_mpc,lambda_tube,...]
"""
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from rlc_cli.compose import compose_config  # noqa: E402
from rlc_cli.core import qp as Q  # noqa: E402
from rlc_cli.runner.build import build_controller, build_plant, control_problem  # noqa: E402

CONTROLLERS = ("nominal_mpc", "lambda_tube", "efficient_homothetic", "flexible_tube")
GOAL_S = 0.5


def build_s(controller: str, repeat: int, cache: Path) -> tuple[float, float]:
    """(the build with no QP of the process kept, a second build that takes the kept maps), CPU s, min of repeat."""
    rc = compose_config(["plant=quadrotor", "scenario=wind", f"controller={controller}", f"runner.cache_dir={cache}"])
    plant, _ = build_plant(rc)
    problem = control_problem(rc, plant)
    build_controller(rc, plant, problem, cache)  # the design into the cache, imports warm
    first, again = [], []
    for _ in range(repeat):
        Q._MEMO.clear()
        for out in (first, again):
            t = time.process_time()
            build_controller(rc, plant, problem, cache)
            out.append(time.process_time() - t)
    return min(first), min(again)


def main(controllers=CONTROLLERS, repeat: int = 3, quiet: bool = False) -> dict:
    with tempfile.TemporaryDirectory() as d:
        rows = []
        for c in controllers:
            first, again = build_s(c, repeat, Path(d))
            rows.append({"controller": c, "build_s": first, "again_s": again})
    if quiet:
        return {"goal_s": GOAL_S, "repeat": repeat, "rows": rows}
    print("| controller | build, CPU s (min of %d) | again in the process | goal |" % repeat)
    print("|---|---|---|---|")
    for r in rows:
        met = "met" if r["build_s"] <= GOAL_S else "not met"
        goal = "-" if r["controller"] == "nominal_mpc" else f"<= {GOAL_S} ({met})"
        print(f"| {r['controller']} | {r['build_s']:.3f} | {r['again_s']:.3f} | {goal} |")
    return {"goal_s": GOAL_S, "repeat": repeat, "rows": rows}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    a = ap.parse_args()
    main(tuple(c for c in a.controllers.split(",") if c), a.repeat)
