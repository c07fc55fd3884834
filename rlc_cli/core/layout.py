"""The names of a run directory's files (docs/outputs.md), in one place for the writers (runner, sinks) and the
readers (analysis, tasks, cli). Names and path arithmetic only: nothing here touches the filesystem."""

from __future__ import annotations

from pathlib import Path

META = "meta.json"
SUMMARY = "summary.json"
DESIGN = "design.json"
RECORDING = "recording.rrd"
RECORDING_BEFORE_RESUME = ".recording-before-resume.rrd"
STEPS = "steps"  # steps/iter-NNNN.parquet: one row per step of iteration NNNN
ITERATIONS = "iterations.parquet"  # one row per iteration
SETS = "sets"  # sets/iter-NNNN.parquet: per-iteration arrays (learned sets, partitions)
HYDRA = ".hydra"  # Hydra's config.yaml, overrides.yaml, hydra.yaml
ITER_GLOB = "iter-*.parquet"


def iter_name(iteration: int) -> str:
    return f"iter-{iteration:04d}.parquet"


def step_file(run_dir, iteration: int) -> Path:
    return Path(run_dir) / STEPS / iter_name(iteration)


def set_file(run_dir, iteration: int) -> Path:
    return Path(run_dir) / SETS / iter_name(iteration)
