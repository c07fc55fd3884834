"""The run directory: every file name of a run, its meta.json and atomic JSON writes (docs/outputs.md)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import uuid
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

PACKAGES = ("rlc-cli", "numpy", "scipy", "cvxpy", "piqp", "clarabel", "hydra-core", "omegaconf", "pydantic",
            "pyarrow", "pandas", "rerun-sdk", "typer", "casadi")


class RunDir:
    """One run's directory and the names of everything in it."""

    META = "meta.json"
    SUMMARY = "summary.json"
    DESIGN = "design.json"
    RECORDING = "recording.rrd"
    RECORDING_BEFORE_RESUME = ".recording-before-resume.rrd"
    STEPS = "steps"
    ITERATIONS = "iterations.parquet"
    SETS = "sets"

    def __init__(self, path):
        self.path = Path(path)

    def __truediv__(self, name: str) -> Path:
        return self.path / name

    @property
    def meta(self) -> Path:
        return self.path / self.META

    @property
    def recording(self) -> Path:
        return self.path / self.RECORDING

    @property
    def recording_before_resume(self) -> Path:
        return self.path / self.RECORDING_BEFORE_RESUME

    def step_file(self, iteration: int) -> Path:
        return self.path / self.STEPS / f"iter-{iteration:04d}.parquet"

    def finished_iterations(self) -> int:
        """Iterations whose step file exists (they are written atomically: complete or absent)."""
        done = 0
        while self.step_file(done).is_file():
            done += 1
        return done

    def read_meta(self) -> dict:
        return json.loads(self.meta.read_text()) if self.meta.is_file() else {}

    def write_json(self, name: str, data: dict) -> None:
        write_json(self.path / name, data)

    def write_meta(self, meta: dict) -> None:
        write_meta(self.meta, meta)


def _finite(o):
    """inf/nan are not JSON: written as null."""
    if isinstance(o, float) and not np.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)


def write_json(path: Path, data: dict) -> None:
    """`data` as JSON at `path`, atomically (a unique temp file per writer, fsync, rename)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    with open(tmp, "w") as fh:
        json.dump(_finite(json.loads(json.dumps(data, default=json_default))), fh, indent=2, allow_nan=False)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_meta(path: Path, meta: dict) -> None:
    """meta.json, atomically; tags added meanwhile by `rlc tag` (another process) are kept."""
    try:
        on_disk = json.loads(Path(path).read_text()).get("tags", [])
    except (OSError, ValueError):
        on_disk = []
    meta["tags"] = sorted(set(meta.get("tags", [])) | set(on_disk))
    write_json(path, meta)


def _git(*args: str) -> str | None:
    src = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", *args], cwd=src, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def _versions() -> dict:
    res = {}
    for p in PACKAGES:
        try:
            res[p] = version(p)
        except PackageNotFoundError:
            res[p] = None
    return res


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def initial_meta(rc, run_dir: RunDir, hydra_meta: dict | None, resume: bool) -> dict:
    """meta.json at the start of a run (a resumed run keeps its id, start, argv and Hydra choices)."""
    dirty = _git("status", "--porcelain")
    prev = run_dir.read_meta() if resume else {}
    meta = {"run_id": prev.get("run_id") or uuid.uuid4().hex[:16], "run_dir": str(run_dir.path),
            "status": "RUNNING", "start": prev.get("start", now()), "end": None, "heartbeat": now(),
            "seed": rc.seed, "host": socket.gethostname(), "pid": os.getpid(), "python": sys.version.split()[0],
            "argv": prev.get("argv", sys.argv),
            "git": {"commit": _git("rev-parse", "HEAD"), "dirty": bool(dirty) if dirty is not None else None},
            "packages": _versions(), "plant": rc.plant.name, "controller": rc.controller.name,
            "scenario": rc.scenario.name, "uncertainty": rc.uncertainty.name,
            "iterations_planned": rc.runner.iterations, "iterations_done": 0,
            "experiment": rc.experiment.model_dump() if rc.experiment else None, **(hydra_meta or {})}
    for k in ("overrides", "choices", "job_num", "mode", "tags", "experiment"):
        if k in prev and k not in (hydra_meta or {}):
            meta[k] = prev[k]
    if resume:
        meta["resumed"] = [*prev.get("resumed", []), {"at": now(), "previous_status": prev.get("status"),
                                                      "pid": os.getpid()}]
    return meta
