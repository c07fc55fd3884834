"""Behaviour is pinned: every golden case (tests/golden/cases.py: every plant, every controller family, a few steps
each) reproduces the step parquet and the summary's numbers recorded before the issue-16 redesign."""
import json

import pyarrow.parquet as pq
import pytest

from golden.cases import CASES, DATA, TWINS, headline, is_timing, run_case, same  # noqa: F401


@pytest.mark.parametrize("name", sorted(CASES))
def test_golden_run_is_unchanged(name, tmp_path):
    want = pq.read_table(DATA / f"{name}.parquet")
    want_cols = {c: want.column(c).to_pylist() for c in want.column_names if not is_timing(c)}
    want_head = json.loads((DATA / f"{name}.summary.json").read_text())
    cols, head, _ = run_case(name, tmp_path)
    assert list(cols) == list(want_cols), "the step columns changed"
    if "qp_iterations" in want_cols and "solved" in want_cols:
        # an infeasible step's iteration count is the length of its certificate's path, which follows round-off
        # (the LC kernel: 33-43 under 1e-14 input perturbations, docs/kernels.md): compared where the QP was solved
        keep = want_cols["solved"]
        for d in (cols, want_cols):
            d["qp_iterations"] = [v if k else None for v, k in zip(d["qp_iterations"], keep)]
    bad = [c for c in want_cols if not same(cols[c], want_cols[c])]
    assert not bad, f"columns differ from the golden run: {bad[:8]}"
    assert set(head) == set(want_head), f"summary keys changed: {set(head) ^ set(want_head)}"
    bad = [k for k in want_head if not same(head[k], want_head[k])]
    assert not bad, f"summary numbers differ: {[(k, head[k], want_head[k]) for k in bad[:5]]}"


@pytest.mark.parametrize("name", TWINS)
def test_the_two_lc_qp_forms_fly_the_same(name):
    """The condensed QP over V (the default, compiled kernel) and the sparse PIQP QP are the same QP: their golden
    recordings agree step by step to the solvers' tolerance (measured at most 7.5e-9 over these cases; the iteration
    counts are the two solvers' own). The same steps are solved, the same ones fall back."""
    a, b = (pq.read_table(DATA / f"{n}.parquet").to_pydict() for n in (name, f"{name}_sparse"))
    assert list(a) == list(b)
    for c in a:
        if is_timing(c) or c == "qp_iterations":
            continue
        if c in ("solved", "fallback", "solver_status", "violated", "in_set", "step", "iteration"):
            assert a[c] == b[c], c
        elif a[c] and isinstance(a[c][0], float):
            assert same(a[c], b[c], rtol=0.0, atol=1e-7), (c, a[c], b[c])
