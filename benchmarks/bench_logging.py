"""Logging overhead per step: the same run with `logging=default` (parquet + Rerun), `logging=minimal` (parquet)
and logging off, CPU time (`time.process_time`, OMP_NUM_THREADS=1), ratios within the same run of this script.

Per step, inside one run per mode: the CPU of the step itself (measure, decide, simulate: `runner.loop._step`) and
the CPU spent in the recorders per step (rlc_cli/runner/recorders.py: every step record and the iteration
flushes; their set-up and close, once per run, are reported apart), all timed by wrapping those functions for this
script only (a run's set-up and design jitter by seconds on a shared machine and would swamp a difference of run
lengths). Overhead = (step + recorders) / step; the off run's step time is the baseline. The goal (issue 20) is
default <= 1.10x."""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from rlc_cli.compose import compose_config
from rlc_cli.runner import loop, recorders, run_experiment

PLANTS = {"direct": ["plant=quadrotor", "scenario=wind"], "altitude": []}
# "no_sections": the default logging without the planned tube cross-sections (logging.tube_states=null), to
# measure what recording them by default costs (issue 26: the tube figure from every default run)
MODES = {"off": ["logging.parquet=false", "logging.rerun=false"], "minimal": ["logging=minimal"], "default": [],
         "no_sections": ["logging.tube_states=null"]}

SECTION_REPEATS = 3


class _Timer:
    """CPU seconds spent inside the wrapped functions (for this benchmark only)."""

    def __init__(self, targets):
        self.s = 0.0
        self.targets = targets
        self._orig = []

    def __enter__(self):
        for owner, name in self.targets:
            f = getattr(owner, name)
            self._orig.append((owner, name, f))
            setattr(owner, name, self._wrap(f))
        return self

    def _wrap(self, f):
        def g(*a, **k):
            c0 = time.process_time()
            try:
                return f(*a, **k)
            finally:
                self.s += time.process_time() - c0
        return g

    def __exit__(self, *exc):
        for owner, name, f in self._orig:
            setattr(owner, name, f)


def _run(plant: str, mode: str, steps: int, tmp: Path, rep: int = 0) -> tuple[float, float, float]:
    """(step CPU per step, recorder CPU per step, recorder set-up + close CPU) of one run."""
    rc = compose_config([*PLANTS[plant], *MODES[mode], f"runner.steps={steps}", f"runner.cache_dir={tmp}/cache",
                         "logging.print_summary=false", "runner.progress=never"])
    cls = (recorders.Parquet, recorders.Recording)
    per_step = [(c, n) for c in cls for n in ("step", "iteration") if n in vars(c)]
    once = [(c, n) for c in cls for n in ("__init__", "finish", "close") if n in vars(c)]
    with _Timer([(loop, "_step")]) as st, _Timer(per_step) as rt, _Timer(once) as ot:
        run_experiment(rc, tmp / f"{plant}-{mode}-{rep}", quiet=True)
    return st.s / steps, rt.s / steps, ot.s


def bench(plant: str, steps: int = 60) -> dict:
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        run_experiment(compose_config([*PLANTS[plant], "runner.steps=2", f"runner.cache_dir={tmp}/cache",
                                       "logging.print_summary=false", "runner.progress=never"]),
                       tmp / "warm", quiet=True)  # the offline design goes into the cache; imports warm
        res = {m: _run(plant, m, steps, tmp) for m in MODES}
        # the cross-sections' cost is a difference of two noisy runs: default and no_sections alternate
        # SECTION_REPEATS times and each keeps its least CPU (the other columns are the single pass above)
        sec = {m: res[m] for m in ("default", "no_sections")}
        for rep in range(1, SECTION_REPEATS):
            for m in sec:
                sec[m] = tuple(min(a, b) for a, b in zip(sec[m], _run(plant, m, steps, tmp, rep)))
    step_ms = {m: 1e3 * v[0] for m, v in res.items()}
    rec_ms = {m: 1e3 * v[1] for m, v in res.items()}
    return {"plant": plant, "steps": steps, "step_ms": step_ms, "recorder_ms": rec_ms,
            "recorder_setup_close_ms": {m: 1e3 * v[2] for m, v in res.items()},
            "ratio_default": (step_ms["default"] + rec_ms["default"]) / step_ms["default"],
            "ratio_minimal": (step_ms["minimal"] + rec_ms["minimal"]) / step_ms["minimal"],
            "ratio_default_vs_off_run": (step_ms["default"] + rec_ms["default"]) / step_ms["off"],
            # the cross-sections: recorder ms per step with / without them, and their once-per-run set-up (the
            # plane's projection of X0)
            "sections_recorder_ms": 1e3 * (sec["default"][1] - sec["no_sections"][1]),
            "sections_setup_ms": 1e3 * (sec["default"][2] - sec["no_sections"][2]),
            "ratio_sections": (sec["default"][0] + sec["default"][1]) / (sec["default"][0] + sec["no_sections"][1])}


def main(plants=("direct", "altitude"), steps: int = 60, out: Path | None = None, quiet: bool = False) -> dict:
    rows = [bench(p, steps) for p in plants]
    res = {"what": "logging overhead per step (CPU)", "goal_ratio": 1.10, "rows": rows}
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(res, indent=2))
    if not quiet:
        print("| plant | step ms (off run) | recorders ms/step: minimal | default | minimal overhead | "
              "default overhead | default vs the off run's step | Rerun set-up + close ms (once) | "
              "tube cross-sections: ms/step | their overhead |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['plant']} | {r['step_ms']['off']:.3f} | {r['recorder_ms']['minimal']:.3f} | "
                  f"{r['recorder_ms']['default']:.3f} | {r['ratio_minimal']:.3f} | {r['ratio_default']:.3f} | "
                  f"{r['ratio_default_vs_off_run']:.3f} | {r['recorder_setup_close_ms']['default']:.0f} | "
                  f"{r['sections_recorder_ms']:.3f} | {r['ratio_sections']:.3f} |")
    return res


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--plant", choices=("direct", "altitude", "both"), default="both")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/logging.json"))
    a = ap.parse_args()
    main(("direct", "altitude") if a.plant == "both" else (a.plant,), a.steps, a.out)
