"""`make bench`: the altitude LC RAMPC step against a hand-assembled PIQP nominal MPC, same run (rlc_cli/bench.py)."""
import argparse

from rlc_cli.bench import run_bench

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    run_bench(steps=a.steps, horizon=a.horizon, seed=a.seed)
