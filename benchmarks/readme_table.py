"""`make bench`'s last step: the README's performance table is benchmarks/results/bench.md, spliced between the
README's `<!-- bench:begin -->` and `<!-- bench:end -->` markers (the text outside them is left as it is). A pure
text function plus a small main, so the splice is tested without running a benchmark (tests/test_bench_readme.py)."""
from __future__ import annotations

import argparse
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"


def splice(readme: str, table: str) -> str:
    """`readme` with the text between the markers replaced by `table`; a README without both markers (in that
    order, once each) is an error rather than a silent append."""
    if readme.count(BEGIN) != 1 or readme.count(END) != 1 or readme.index(BEGIN) > readme.index(END):
        raise ValueError(f"the README needs exactly one {BEGIN} ... {END} block")
    head, rest = readme.split(BEGIN)
    _, tail = rest.split(END)
    return f"{head}{BEGIN}\n{table.strip()}\n{END}{tail}"


def main(readme: Path = ROOT / "README.md", table: Path = ROOT / "benchmarks" / "results" / "bench.md") -> None:
    readme.write_text(splice(readme.read_text(), table.read_text()))
    print(f"[bench] {readme.name}: performance table updated from {table.relative_to(ROOT)}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--readme", type=Path, default=ROOT / "README.md")
    ap.add_argument("--table", type=Path, default=ROOT / "benchmarks" / "results" / "bench.md")
    a = ap.parse_args()
    main(a.readme, a.table)
