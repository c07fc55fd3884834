"""Behaviour is pinned: every golden case (tests/golden/cases.py: every plant, every controller family, a few steps
each) reproduces the step parquet and the summary's numbers recorded before the issue-16 redesign."""
import json

import pyarrow.parquet as pq
import pytest

from golden.cases import CASES, DATA, headline, is_timing, run_case, same  # noqa: F401


@pytest.mark.parametrize("name", sorted(CASES))
def test_golden_run_is_unchanged(name, tmp_path):
    want = pq.read_table(DATA / f"{name}.parquet")
    want_cols = {c: want.column(c).to_pylist() for c in want.column_names if not is_timing(c)}
    want_head = json.loads((DATA / f"{name}.summary.json").read_text())
    cols, head, _ = run_case(name, tmp_path)
    assert list(cols) == list(want_cols), "the step columns changed"
    bad = [c for c in want_cols if not same(cols[c], want_cols[c])]
    assert not bad, f"columns differ from the golden run: {bad[:8]}"
    assert set(head) == set(want_head), f"summary keys changed: {set(head) ^ set(want_head)}"
    bad = [k for k in want_head if not same(head[k], want_head[k])]
    assert not bad, f"summary numbers differ: {[(k, head[k], want_head[k]) for k in bad[:5]]}"
