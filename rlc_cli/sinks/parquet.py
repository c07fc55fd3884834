"""Per-iteration parquet files, written atomically (temp file, fsync, rename): a file is complete or absent.

Layout (docs/outputs.md): `steps/iter-NNNN.parquet` (one row per step) and `iterations.parquet` (one row per
iteration, rewritten atomically after every iteration). The schema metadata carries `rlc.schema_version` and
`rlc.run` (controller, plant, seed); the run id is the `run_id` column.
"""

from __future__ import annotations

import json
import os
import uuid
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..core import layout

SCHEMA_VERSION = "1"


def _atomic_write(table: pa.Table, path: Path) -> None:
    """`table` at `path` via a temp file unique to this writer (pid and a random part), removed if the write fails
    (a full disk leaves no partial file behind)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with pa.OSFile(str(tmp), "wb") as sink:  # closed here even when a write fails (else a full disk stays full)
            pq.write_table(table, sink, compression="zstd")
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


class ParquetSink:
    def __init__(self, run_dir: Path, run_id: str, schema: pa.Schema, meta: dict):
        self.dir = Path(run_dir) / layout.STEPS
        self.dir.mkdir(parents=True, exist_ok=True)
        self.run_dir = Path(run_dir)
        self.schema = schema.with_metadata({"rlc.schema_version": SCHEMA_VERSION, "rlc.run": json.dumps(meta)})
        self.run_id = run_id
        self._rows: list[dict] = []  # the iteration's step rows, kept as they come (columns built at its end)
        self._iters: list[dict] = []

    def step(self, row: dict) -> None:
        self._rows.append(row)

    def _column(self, f: pa.Field, rows: list[dict]) -> pa.Array:
        """One column of the step table from the rows: floats through numpy, a fixed-size list (the tube) from one
        stacked array, the solver status dictionary-encoded."""
        name = f.name
        if pa.types.is_dictionary(f.type):
            return pa.array([r[name] for r in rows], pa.string()).dictionary_encode().cast(f.type)
        if pa.types.is_fixed_size_list(f.type):
            flat = np.concatenate([np.asarray(r[name], float).ravel() for r in rows]) if rows else np.zeros(0)
            if flat.size != len(rows) * f.type.list_size:
                return pa.array([np.asarray(r[name], float).tolist() for r in rows], f.type)  # the size check's error
            return pa.FixedSizeListArray.from_arrays(pa.array(flat, f.type.value_type), f.type.list_size).cast(f.type)
        if pa.types.is_float64(f.type):
            return pa.array(np.fromiter((r[name] for r in rows), np.float64, len(rows)), f.type)
        return pa.array([r[name] for r in rows], f.type)

    def end_iteration(self, iteration: int, summary: dict) -> Path:
        rows, self._rows = self._rows, []
        table = pa.Table.from_arrays([self._column(f, rows) for f in self.schema], schema=self.schema)
        path = layout.step_file(self.run_dir, iteration)
        _atomic_write(table, path)
        self._iters.append(summary)
        _atomic_write(pa.Table.from_pylist(self._iters), self.run_dir / layout.ITERATIONS)
        return path

    def iteration_arrays(self, iteration: int, arrays: dict) -> Path:
        """A controller's per-iteration arrays (e.g. the learned set function's knots) as one table per iteration,
        `sets/iter-NNNN.parquet`, one column per array (padded with NaN to the longest)."""
        n = max(len(np.atleast_1d(v)) for v in arrays.values())
        cols = {k: np.concatenate([np.asarray(v, float).ravel(), np.full(n - np.asarray(v).size, np.nan)])
                for k, v in arrays.items()}
        d = self.run_dir / layout.SETS
        d.mkdir(exist_ok=True)
        path = layout.set_file(self.run_dir, iteration)
        _atomic_write(pa.table(cols), path)
        return path

    def add_summary(self, summary: dict) -> None:
        """An iteration already on disk (resume): counted in iterations.parquet, its step file left as it is."""
        self._iters.append(summary)

    def write_iterations(self) -> None:
        """(Re)write iterations.parquet from every iteration counted so far."""
        if self._iters:
            _atomic_write(pa.Table.from_pylist(self._iters), self.run_dir / layout.ITERATIONS)

    def close(self) -> None:
        return None


def read_steps(run_dir) -> "pa.Table":
    """All finished iterations of a run (skips temp files)."""
    files = sorted((Path(run_dir) / layout.STEPS).glob(layout.ITER_GLOB))
    return pa.concat_tables([pq.read_table(f) for f in files]) if files else pa.table({})
