"""Controller build time (issue 28 item 1): `runner.build.build_controller` on the 12-state plant with the wind
scenario, CPU seconds (`time.process_time`) with single-threaded BLAS (a multithreaded BLAS's process time counts
every thread), the offline design already cached (its own time is not the build's), minimum of `--repeat` builds in
one process. The goal is <= 0.5 s per tube method.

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
from rlc_cli.runner.build import build_controller, build_plant, control_problem  # noqa: E402

CONTROLLERS = ("nominal_mpc", "lambda_tube", "efficient_homothetic", "flexible_tube")
GOAL_S = 0.5


def build_s(controller: str, repeat: int, cache: Path) -> float:
    rc = compose_config(["plant=quadrotor", "scenario=wind", f"controller={controller}", f"runner.cache_dir={cache}"])
    plant, _ = build_plant(rc)
    problem = control_problem(rc, plant)
    build_controller(rc, plant, problem, cache)  # the design into the cache, imports warm
    times = []
    for _ in range(repeat):
        t = time.process_time()
        build_controller(rc, plant, problem, cache)
        times.append(time.process_time() - t)
    return min(times)


def main(controllers=CONTROLLERS, repeat: int = 3) -> list[dict]:
    with tempfile.TemporaryDirectory() as d:
        rows = [{"controller": c, "build_s": build_s(c, repeat, Path(d))} for c in controllers]
    print("| controller | build, CPU s (min of %d) | goal |" % repeat)
    print("|---|---|---|")
    for r in rows:
        met = "met" if r["build_s"] <= GOAL_S else "not met"
        goal = "-" if r["controller"] == "nominal_mpc" else f"<= {GOAL_S} ({met})"
        print(f"| {r['controller']} | {r['build_s']:.3f} | {goal} |")
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    a = ap.parse_args()
    main(tuple(c for c in a.controllers.split(",") if c), a.repeat)
