"""benchmarks/bench_overhead.py's timers (issue 28's overhead rows): a timed `rlc run` subprocess reports its one run
with as many timed steps and simulations as it flew, and their times inside the process's wall and CPU time; the
timers wrap what runner/loop.py builds (`_build`, `_loop`), so a change there that they no longer reach fails here."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
import bench_overhead  # noqa: E402


def test_a_timed_run_reports_its_steps_and_simulations_within_its_wall_and_cpu_time(tmp_path):
    env = bench_overhead.timed_env(tmp_path, bench_overhead.ROOT, private_bytecode=False)  # no cold compile
    cwd = tmp_path / "work"
    cwd.mkdir()
    wall, cpu, runs = bench_overhead.timed([*bench_overhead.RLC, "run", "runner.steps=4", "logging.rerun=false",
                                            "logging.print_summary=false"], cwd, env)
    (t,) = runs
    assert t["steps"] == 4
    assert 0 < t["step_cpu"] + t["sim_cpu"] < cpu and 0 < t["step_wall"] + t["sim_wall"] < wall
    assert not list(cwd.glob("times-*"))  # the sums' directory is removed
