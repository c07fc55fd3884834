"""What `rlc run` spends outside its loop (issue 28's goals table), single runs and sweeps.

Single run (`run`): overhead = the run's wall time - sum over its steps of (controller step + plant simulation),
goal <= 1.5 s. Each run is a fresh subprocess of `rlc run` (the default experiment: altitude, lambda_tube,
mass_drop, 150 steps) in a scratch working directory whose design cache (runner.cache_dir, runs/.cache) one
uncounted run filled, as a user's second run finds it. The subprocess is `rlc run` itself; a sitecustomize on its
PYTHONPATH (`_SITECUSTOMIZE`) wraps the built controller's `step` and the plant's `simulate` with timers once the
run has built them, so the in-loop time is measured in the same run as its wall and CPU. Wall is the subprocess's;
CPU its user + system time (`resource.RUSAGE_CHILDREN`, every thread: Rerun's writer included); the in-loop CPU is
the main thread's (`time.thread_time`). Two cases: the recording on, as `rlc run` gives it, and
`logging.rerun=false`. Medians of --repeat runs, bytecode in a private cache filled by the uncounted run (as
benchmarks/bench_startup.py), the load average before and after.

Sweep (`run_sweep`, --sweep): (sweep wall x workers) / the sum of the jobs' in-loop CPU, 24 altitude jobs x 150
steps, joblib x 2 (goal <= 1.5), and the basic launcher beside it; the same timers run in the launcher's workers.
docs/performance.md, "Single-run and sweep overhead"."""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
GOAL_S = 1.5

# Timers on every built controller's step and plant's simulate, in every process that starts with this as its
# sitecustomize (the bench's subprocess and a launcher's workers: PYTHONPATH names its directory): once
# rlc_cli.runner.loop is imported, its `_build` wraps the built objects' `step` and `simulate` (instance attributes,
# so every step of the loop calls them) and its `_loop` writes the run's sums to $RLC_BENCH_TIMES_DIR/<pid>-<n>.json.
_SITECUSTOMIZE = r"""
import os, sys
if os.environ.get("RLC_BENCH_TIMES_DIR"):
    import importlib.abc, importlib.util, itertools, json, time
    _runs, _count = {}, itertools.count()

    def _timed(fn, t, key):
        def call(*a, **k):
            w, c = time.perf_counter(), time.thread_time()
            try:
                return fn(*a, **k)
            finally:
                t[key + "_wall"] += time.perf_counter() - w
                t[key + "_cpu"] += time.thread_time() - c
                t["steps"] += key == "step"
        return call

    def _patch(loop):
        build, run_loop = loop._build, loop._loop

        def _build(*a, **k):
            run = build(*a, **k)
            t = _runs[id(run)] = dict.fromkeys(("step_wall", "step_cpu", "sim_wall", "sim_cpu"), 0.0) | {"steps": 0}
            run.ctl.ctl.step = _timed(run.ctl.ctl.step, t, "step")
            run.plant.plant.simulate = _timed(run.plant.plant.simulate, t, "sim")
            return run

        def _loop(run, *a, **k):
            try:
                return run_loop(run, *a, **k)
            finally:
                t = _runs.pop(id(run), None)
                if t is not None:
                    name = f"{os.getpid()}-{next(_count)}.json"
                    with open(os.path.join(os.environ["RLC_BENCH_TIMES_DIR"], name), "w") as f:
                        json.dump(t, f)
        loop._build, loop._loop = _build, _loop

    class _Finder(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name != "rlc_cli.runner.loop":
                return None
            sys.meta_path.remove(self)
            spec = importlib.util.find_spec(name)
            exec_module = spec.loader.exec_module

            def run_then_patch(module):
                exec_module(module)
                _patch(module)
            spec.loader.exec_module = run_then_patch
            return spec
    sys.meta_path.insert(0, _Finder())
"""

RLC = [PY, "-c", "import sys; from rlc_cli.cli import main; sys.argv[0] = 'rlc'; main()"]


def timed_env(tmp: Path, src: Path, private_bytecode: bool = True) -> dict:
    """The environment of a timed `rlc run`: PYTHONPATH = the timers' sitecustomize, then `src`; bytecode in a
    private cache under `tmp` (`private_bytecode`; its first run compiles every module it imports, the repeats
    measure warm starts), else Python's own __pycache__; single-threaded BLAS. Each run's sums go to the directory
    RLC_BENCH_TIMES_DIR."""
    site = tmp / "site"
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text(_SITECUSTOMIZE)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env.update(COLUMNS="100", PYTHONPATH=os.pathsep.join([str(site), str(src)]), OMP_NUM_THREADS="1")
    if private_bytecode:
        env["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
    return env


def timed(cmd: list[str], cwd: Path, env: dict) -> tuple[float, float, list[dict]]:
    """(wall s, CPU s of the process and its children, the sums of every run it flew) of one subprocess."""
    times = Path(tempfile.mkdtemp(dir=cwd, prefix="times-"))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env={**env, "RLC_BENCH_TIMES_DIR": str(times)})
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd[3:])}: exit {proc.returncode}\n{proc.stderr[-2000:]}")
    runs = [json.loads(f.read_text()) for f in sorted(times.glob("*.json"))]
    shutil.rmtree(times)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), runs


CASES = {"rlc run (recording on)": [], "rlc run logging.rerun=false": ["logging.rerun=false"]}


def _one(args: list[str], cwd: Path, env: dict) -> dict:
    """One `rlc run` subprocess: its wall and CPU seconds, the step and simulation sums of its run, the overhead."""
    wall, cpu, runs = timed([*RLC, "run", *args], cwd, env)
    (t,) = runs
    loop_wall, loop_cpu = t["step_wall"] + t["sim_wall"], t["step_cpu"] + t["sim_cpu"]
    return {"wall_s": wall, "cpu_s": cpu, "loop_wall_s": loop_wall, "loop_cpu_s": loop_cpu, "steps": t["steps"],
            "step_wall_s": t["step_wall"], "sim_wall_s": t["sim_wall"],
            "overhead_wall_s": wall - loop_wall, "overhead_cpu_s": cpu - loop_cpu}


def run(repeat: int = 5, quiet: bool = False, src: Path = ROOT) -> dict:
    """Every case's medians (wall, CPU, in-loop, overhead) over `repeat` runs after one uncounted run."""
    src = Path(src).resolve()
    load = [os.getloadavg()[0]]
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        env = timed_env(Path(tmp), src)
        cwd = Path(tmp) / "work"
        cwd.mkdir()
        for name, args in CASES.items():
            _one(args, cwd, env)  # fills the design cache and the bytecode: not counted
            samples = [_one(args, cwd, env) for _ in range(repeat)]
            med = {k: statistics.median(s[k] for s in samples) for k in samples[0]}
            results[name] = {**med, "runs": repeat, "overhead_wall_samples": [s["overhead_wall_s"] for s in samples],
                             "met": bool(med["overhead_wall_s"] <= GOAL_S)}
            load.append(os.getloadavg()[0])
    if not quiet:
        print(f"{'case':30s} {'wall':>6s} {'cpu':>6s} {'loop':>6s} {'loop cpu':>8s} {'ovh wall':>8s} "
              f"{'ovh cpu':>8s}  (s, medians of {repeat}; load {min(load):.1f}-{max(load):.1f})")
        for name, r in results.items():
            print(f"{name:30s} {r['wall_s']:6.2f} {r['cpu_s']:6.2f} {r['loop_wall_s']:6.3f} {r['loop_cpu_s']:8.3f} "
                  f"{r['overhead_wall_s']:8.2f} {r['overhead_cpu_s']:8.2f}")
    return {"src": str(src), "goal_s": GOAL_S, "cpus": os.cpu_count(), "load_1min": load, "results": results}


SWEEP = ["scenario=mass_drop,none", "controller=nominal_mpc,lambda_tube,robust_tube", "seed=0,1,2,3"]  # 24 jobs
LAUNCHERS = {"joblib x2": ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"], "basic": []}
SWEEP_GOAL = 1.5


def run_sweep(steps: int = 150, repeat: int = 1, quiet: bool = False, src: Path = ROOT,
              launchers: tuple[str, ...] = tuple(LAUNCHERS)) -> dict:
    """Issue 28's sweep overhead: (sweep wall x workers) / sum of the jobs' in-loop CPU (their controller steps and
    plant simulations, measured in the jobs, launcher workers included), for the 24 altitude jobs of
    rlc_cli/tasks/bench.py's sweep (2 scenarios x nominal_mpc, lambda_tube, robust_tube x 4 seeds), `steps` steps,
    each launcher `repeat` times after an uncounted sweep that fills the designs and the bytecode. Also the CPU form
    (all the sweep's processes' CPU / the jobs' in-loop CPU: what rlc adds, whatever the load) and the CPU per job
    outside the loop. The basic launcher (one process, workers = 1) is the same figure without worker start-up."""
    src = Path(src).resolve()
    sweep = [*SWEEP, f"runner.steps={steps}", "logging.print_summary=false"]
    out: dict = {"steps": steps, "jobs": 24, "goal": SWEEP_GOAL, "cpus": os.cpu_count(), "launchers": {}}
    with tempfile.TemporaryDirectory() as tmp:
        env = timed_env(Path(tmp), src)
        cwd = Path(tmp) / "work"
        cwd.mkdir()
        timed([*RLC, "run", "-m", "controller=nominal_mpc,lambda_tube,robust_tube", "runner.steps=2",
               "logging.print_summary=false"], cwd, env)  # designs, bytecode: not counted
        for name in launchers:
            samples = []
            for _ in range(repeat):
                load = os.getloadavg()[0]
                wall, cpu, runs = timed([*RLC, "run", "-m", *sweep, *LAUNCHERS[name]], cwd, env)
                if len(runs) != 24:
                    raise SystemExit(f"{name}: {len(runs)} of 24 jobs timed")
                workers = 2 if name == "joblib x2" else 1
                loop_cpu = sum(r["step_cpu"] + r["sim_cpu"] for r in runs)
                samples.append({"wall_s": wall, "cpu_s": cpu, "workers": workers, "loop_cpu_s": loop_cpu,
                                "loop_wall_s": sum(r["step_wall"] + r["sim_wall"] for r in runs),
                                "ratio": wall * workers / loop_cpu, "cpu_ratio": cpu / loop_cpu,
                                "cpu_per_job_outside_loop_s": (cpu - loop_cpu) / 24, "load_before": load})
            med = {k: statistics.median(s[k] for s in samples) for k in samples[0]}
            out["launchers"][name] = {**med, "runs": repeat, "samples": samples,
                                      "met": bool(med["ratio"] <= SWEEP_GOAL)}
    out["load_after"] = os.getloadavg()[0]
    if not quiet:
        for name, r in out["launchers"].items():
            print(f"sweep {name}: wall {r['wall_s']:.1f} s, CPU {r['cpu_s']:.1f} s, jobs' in-loop CPU "
                  f"{r['loop_cpu_s']:.2f} s; (wall x {r['workers']}) / in-loop CPU = {r['ratio']:.1f} (goal <= "
                  f"{SWEEP_GOAL}), CPU / in-loop CPU = {r['cpu_ratio']:.1f}, CPU per job outside the loop "
                  f"{r['cpu_per_job_outside_loop_s']:.2f} s (load {r['load_before']:.1f})")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs per case (the median is reported)")
    ap.add_argument("--sweep", action="store_true", help="the sweep overhead instead (24 jobs, joblib x2 and basic)")
    ap.add_argument("--steps", type=int, default=150, help="--sweep: steps per job")
    ap.add_argument("--src", type=Path, default=ROOT, help="a checkout to time (an exported older commit for a "
                    "before/after comparison on the same machine); default: this one")
    ap.add_argument("--out", type=Path, default=None, help="default: benchmarks/results/overhead.json "
                    "(sweep_overhead.json with --sweep)")
    args = ap.parse_args()
    res = run_sweep(args.steps, args.repeat, src=args.src) if args.sweep else run(args.repeat, src=args.src)
    out = args.out or ROOT / "benchmarks" / "results" / ("sweep_overhead.json" if args.sweep else "overhead.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
