"""`make bench`, part 3: the learning chapters' cost per iteration (SQP-ILC, RAEMPC), ratios within the run."""
from rlc_cli.tasks.bench import run_learning_bench

if __name__ == "__main__":
    run_learning_bench()
