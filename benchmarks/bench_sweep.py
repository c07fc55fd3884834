"""`make bench`, part 2: sweep throughput (basic vs joblib x2) and logging overhead (rlc_cli/tasks/bench.py)."""
from rlc_cli.tasks.bench import run_sweep_bench

if __name__ == "__main__":
    run_sweep_bench()
