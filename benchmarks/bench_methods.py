"""`make bench`, part 4: the tube methods (LC, EHT, FT, HT) against the nominal MPC; N and n_theta sweeps."""
from rlc_cli.tasks.bench import run_methods_bench

if __name__ == "__main__":
    run_methods_bench()
