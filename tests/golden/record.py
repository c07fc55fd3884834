"""Record the golden outputs: `python -m tests.golden.record [CASE ...]` (all cases without arguments)."""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq

from tests.golden.cases import CASES, DATA, run_case


def main(names: list[str]) -> None:
    DATA.mkdir(parents=True, exist_ok=True)
    for name in names or list(CASES):
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as d:
            _, head, table = run_case(name, Path(d))
        pq.write_table(table, DATA / f"{name}.parquet")
        (DATA / f"{name}.summary.json").write_text(json.dumps(head, indent=1, sort_keys=True) + "\n")
        print(f"{name}: {table.num_rows} rows, {time.perf_counter() - t0:.1f} s", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
