"""The README's performance table is make bench's output (benchmarks/readme_table.py)."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
from readme_table import BEGIN, END, splice  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def test_splice_replaces_only_the_marked_block():
    readme = f"# rlc\nintro\n{BEGIN}\nold | table\n{END}\nafter\n"
    out = splice(readme, "Measured today.\n\n| a | b |\n|---|---|\n| 1 | 2 |\n")
    assert out == f"# rlc\nintro\n{BEGIN}\nMeasured today.\n\n| a | b |\n|---|---|\n| 1 | 2 |\n{END}\nafter\n"
    assert splice(out, "x") == f"# rlc\nintro\n{BEGIN}\nx\n{END}\nafter\n"  # idempotent shape


@pytest.mark.parametrize("bad", ["no markers", f"{END}\n{BEGIN}", f"{BEGIN}{BEGIN}{END}"])
def test_a_readme_without_one_ordered_block_is_refused(bad):
    with pytest.raises(ValueError, match="exactly one"):
        splice(bad, "t")


def test_the_readme_table_is_the_committed_bench_output():
    readme = (ROOT / "README.md").read_text()
    block = readme.split(BEGIN)[1].split(END)[0].strip()
    assert block == (ROOT / "benchmarks" / "results" / "bench.md").read_text().strip()
