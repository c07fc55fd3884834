"""Start-up time of the CLI (issue 19, "Feedback on long work"): `rlc --help`, `rlc ls <empty dir>` and two rejected
overrides (`rlc run controller.horzon=3`, a key typo, and `rlc run controller.horizon=abc`, a bad value; both exit 2
before anything is designed). Each command is a fresh subprocess; wall and CPU time (the child's user + system time,
`resource.RUSAGE_CHILDREN`) are the median of --repeat runs after one uncounted run (bytecode cached), with
`python -c pass` measured in the same run as the baseline (ratios to it are comparable across machines). The goal
is about a second for each. Writes benchmarks/results/startup.json; this is a benchmark, not a timed test
(tests/test_startup.py checks the structural cause: the config path imports no solver, scipy.optimize, pandas,
pyarrow, matplotlib or rerun)."""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
RLC = [PY, "-c", "import sys; from rlc_cli.cli import main; sys.argv[0] = 'rlc'; sys.exit(main())"]


def _time(cmd: list[str], cwd: Path, expect: int, env: dict) -> tuple[float, float]:
    """Wall and CPU seconds of one subprocess run of `cmd`; its exit code must be `expect`."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != expect:
        raise SystemExit(f"{' '.join(cmd[-2:])}: exit {proc.returncode}, expected {expect}\n{proc.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def run(repeat: int = 5, src: Path = ROOT, quiet: bool = False) -> dict:
    """Every command's median wall and CPU seconds, with `python -c pass` (the baseline) measured in the same run."""
    src = Path(src).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        # PYTHONPATH precedes the editable install. Bytecode goes to a private cache that the uncounted first run
        # of each command fills: what an installed rlc meets from its second start on, also where the environment
        # sets PYTHONDONTWRITEBYTECODE (a shared checkout), without writing __pycache__ into the tree.
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env.update(COLUMNS="100", PYTHONPATH=str(src), PYTHONPYCACHEPREFIX=str(Path(tmp) / "pycache"))
        empty = Path(tmp) / "runs"
        empty.mkdir()
        cases = {
            "python -c pass": ([PY, "-c", "pass"], 0),
            "rlc --help": ([*RLC, "--help"], 0),
            "rlc ls <empty dir>": ([*RLC, "ls", str(empty)], 0),
            "rlc run controller.horzon=3": ([*RLC, "run", "controller.horzon=3"], 2),
            "rlc run controller.horizon=abc": ([*RLC, "run", "controller.horizon=abc"], 2),
            "rlc run --help": ([*RLC, "run", "--help"], 0),
        }
        results = {}
        for name, (cmd, expect) in cases.items():
            _time(cmd, src, expect, env)  # warm the file cache and the bytecode once, not counted
            samples = [_time(cmd, src, expect, env) for _ in range(repeat)]
            results[name] = {"wall_s": statistics.median(w for w, _ in samples),
                             "cpu_s": statistics.median(c for _, c in samples),
                             "exit": expect, "runs": repeat}
    base = results["python -c pass"]
    if not quiet:
        print(f"{'command':34s} {'wall s':>8s} {'cpu s':>8s} {'wall/py':>8s} {'cpu/py':>8s}")
    for name, r in results.items():
        r["wall_ratio"] = r["wall_s"] / base["wall_s"]
        r["cpu_ratio"] = r["cpu_s"] / max(base["cpu_s"], 1e-6)
        if not quiet:
            print(f"{name:34s} {r['wall_s']:8.3f} {r['cpu_s']:8.3f} {r['wall_ratio']:8.1f} {r['cpu_ratio']:8.1f}")
    return {"src": str(src), "python": sys.version.split()[0], "cpus": os.cpu_count(),
            "load_1min": os.getloadavg()[0], "results": results}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs per command (the median is reported)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "startup.json")
    ap.add_argument("--src", type=Path, default=ROOT,
                    help="a checkout whose rlc_cli/ and conf/ to time (e.g. an exported older commit, for a "
                         "before/after comparison on the same machine); default: this one")
    args = ap.parse_args()
    res = run(args.repeat, args.src)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
