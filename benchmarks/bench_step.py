"""`make bench`: the LC RAMPC step against a hand-assembled PIQP nominal MPC of the same model and horizon, in the
same run (rlc_cli/tasks/bench.py): the altitude loop (`--plant altitude`) or the direct 12-state quadrotor
(`direct`)."""
import argparse

from rlc_cli.tasks.bench import run_bench, run_direct_bench

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--plant", choices=("altitude", "direct"), default="altitude")
    ap.add_argument("--steps", type=int, default=None, help="measured steps (default 600 altitude, 300 direct)")
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    fn = run_bench if a.plant == "altitude" else run_direct_bench
    fn(steps=a.steps or (600 if a.plant == "altitude" else 300), horizon=a.horizon, seed=a.seed)
