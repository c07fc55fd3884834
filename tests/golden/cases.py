"""Golden runs: a fixed set of short runs over every plant and every controller family.

`python -m tests.golden.record` writes their step parquet and summary headline numbers into tests/golden/data/
(recorded before the issue-16 redesign on the main of 2026-12-17); `tests/test_golden.py` runs them again and
compares. Timing columns (solve_ms, build times) and the random run_id are excluded: they are the only values
allowed to differ.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent / "data"

ALT = ["runner.steps=12"]
CASES: dict[str, list[str]] = {
    "alt_lambda_tube": [*ALT, "scenario.at=0.5", "runner.iterations=2"],
    "alt_robust_tube": [*ALT, "controller=robust_tube"],
    "alt_nominal_mpc": [*ALT, "controller=nominal_mpc"],
    "alt_homothetic": ["runner.steps=4", "controller=homothetic_tube"],
    "alt_efficient_homothetic": ["runner.steps=6", "controller=efficient_homothetic"],
    "alt_flexible_tube": ["runner.steps=6", "controller=flexible_tube"],
    "alt_lambda_tube_power_loss": [*ALT, "plant=quadrotor_decoupled", "scenario=power_loss", "scenario.at=0.5"],
    "decoupled_wind": ["runner.steps=8", "plant=quadrotor_decoupled", "scenario=wind"],
    "decoupled_noise": ["runner.steps=8", "plant=quadrotor_decoupled", "plant.noise=true", "scenario=none"],
    "direct_wind": ["runner.steps=6", "plant=quadrotor", "scenario=wind"],
    "direct_nominal": ["runner.steps=6", "plant=quadrotor", "scenario=wind", "controller=nominal_mpc"],
    "linear_lambda_tube": ["runner.steps=10", "plant=linear", "scenario=none"],
    "linear_nominal": ["runner.steps=10", "plant=linear", "scenario=none", "controller=nominal_mpc"],
    "brake_raempc": ["+experiment=raempc_brake", "runner.iterations=3"],
    "brake_rempc": ["+experiment=raempc_brake", "controller=rempc", "controller.adapt=false",
                    "runner.iterations=2"],
    "msd_sqp_ilc": ["+experiment=sqp_ilc_msd", "runner.iterations=2"],
    "cart_raeilc": ["+experiment=raeilc_cartpole", "runner.iterations=1", "runner.steps=30"],
    "cart_adaptive_mpc_shrinking": ["+experiment=raeilc_cartpole", "controller=adaptive_mpc_shrinking",
                                    "controller.q_tube=false", "runner.iterations=1", "runner.steps=30"],
}
# The LC QP's two forms (controller.qp_form): the default (auto) is the condensed QP over V, solved by the compiled
# kernel (docs/kernels.md, "LC step"; recorded 2026-12-25 with it); the `_sparse` twins pin the sparse PIQP QP (the
# recordings of before, unchanged). tests/test_golden.py checks each pair agrees to the solvers' tolerance.
TWINS = ("alt_lambda_tube", "alt_robust_tube", "alt_lambda_tube_power_loss", "decoupled_wind", "decoupled_noise",
         "direct_wind", "linear_lambda_tube")
CASES.update({f"{n}_sparse": [*CASES[n], "controller.qp_form=sparse"] for n in TWINS})
# every case logs parquet; one also records with Rerun, so the recorder path runs (its file is not compared)
RERUN = {"alt_lambda_tube"}

VOLATILE = ("run_id", "solve_ms", "build_s", "duration", "wall", "_ms", "time_s", "seconds")


def is_timing(key: str) -> bool:
    return any(t in key for t in VOLATILE)


def overrides(name: str, cache: Path) -> list[str]:
    rr = "true" if name in RERUN else "false"
    return [*CASES[name], f"runner.cache_dir={cache}", "logging.parquet=true", f"logging.rerun={rr}",
            "logging.print_summary=false", "runner.progress=never"]


def headline(summary: dict) -> dict:
    """The summary's numbers (flattened), without timings."""
    out: dict = {}

    def walk(prefix, v):
        if isinstance(v, dict):
            for k, x in v.items():
                walk(f"{prefix}.{k}" if prefix else str(k), x)
        elif isinstance(v, (bool, int, float, str)) or v is None:
            if not is_timing(prefix):
                out[prefix] = v
        elif isinstance(v, list) and all(isinstance(x, (int, float, bool)) or x is None for x in v):
            if not is_timing(prefix):
                out[prefix] = v
    walk("", summary)
    return out


def run_case(name: str, workdir: Path):
    """Run one case into workdir/run; returns (steps table as a dict of columns, headline, iterations table)."""
    import pyarrow.parquet as pq

    from rlc_cli.compose import compose_config
    from rlc_cli.runner import run_experiment
    rc = compose_config(overrides(name, workdir / "cache"))
    summary = run_experiment(rc, workdir / "run", quiet=True)
    files = sorted((workdir / "run" / "steps").glob("iter-*.parquet"))
    steps = [pq.read_table(f) for f in files]
    import pyarrow as pa
    table = pa.concat_tables(steps)
    cols = {c: table.column(c).to_pylist() for c in table.column_names if not is_timing(c)}
    return cols, headline(json.loads(json.dumps(summary, default=str))), table


def same(a, b, rtol=1e-9, atol=1e-12) -> bool:
    """Equal values; floats equal within round-off (a refactor may reorder a sum), NaN equal to NaN."""
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same(x, y, rtol, atol) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        if a is None or b is None:
            return a is b
        if math.isnan(a) and math.isnan(b):
            return True
        return bool(np.isclose(a, b, rtol=rtol, atol=atol))
    return a == b
