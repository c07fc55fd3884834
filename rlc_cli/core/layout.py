"""The names of a run directory's files (docs/outputs.md), in one place for the writers (runner, sinks) and the
readers (analysis, tasks, cli). Names and path arithmetic only: nothing here touches the filesystem."""

from __future__ import annotations

from fnmatch import fnmatch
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
HYDRA_FILES = ("config.yaml", "hydra.yaml", "overrides.yaml")
LOG = "rlc.log"  # Hydra's job log (hydra.job.name: rlc)
LOCK = ".rlc.lock"  # "pid@host" of the writer, locked while the run is live
ITER_GLOB = "iter-*.parquet"
# what makes a directory hold a run: any of these present (Hydra's .hydra/ and rlc.log are not run files)
RUN_FILES = (META, SUMMARY, DESIGN, RECORDING, RECORDING_BEFORE_RESUME, STEPS, ITERATIONS, SETS)
DIRS = (STEPS, SETS, HYDRA)  # the directories of a run; every other name of it is a regular file


def is_temp(name: str) -> bool:
    """A writer's temporary file: `.<name>.<pid>.<hex>.tmp` (atomic writes) or `.<name>.merged` (the recording's
    merge on resume), removed or renamed when the write ends (docs/outputs.md)."""
    return name.startswith(".") and name.endswith((".tmp", ".merged"))


def own_name(name: str) -> bool:
    """`name` is one rlc (or Hydra, for rlc) writes at the top of a run directory (docs/outputs.md's layout)."""
    return name in RUN_FILES or name in (HYDRA, LOG, LOCK) or is_temp(name)


def own_child(folder: str, name: str) -> bool:
    """`name` is one rlc (or Hydra) writes inside the run's directory `folder` (steps/, sets/, .hydra/)."""
    if folder == HYDRA:
        return name in HYDRA_FILES
    return fnmatch(name, ITER_GLOB) or is_temp(name)


def iter_name(iteration: int) -> str:
    return f"iter-{iteration:04d}.parquet"


def step_file(run_dir, iteration: int) -> Path:
    return Path(run_dir) / STEPS / iter_name(iteration)


def set_file(run_dir, iteration: int) -> Path:
    return Path(run_dir) / SETS / iter_name(iteration)
