"""`make bench`, part 2: sweep throughput (basic vs joblib x2, each `--repeats` times in ABBA order, medians; CPU of
each sweep and the load) and logging overhead (rlc_cli/tasks/bench.py)."""
import argparse

from rlc_cli.tasks.bench import run_sweep_bench

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args()
    run_sweep_bench(steps=a.steps, repeats=a.repeats)
