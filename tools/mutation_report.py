"""The per-module table of docs/mutation.md from mutmut's results (mutants/*.meta), and the equivalent mutants.

    python tools/mutation_report.py [--survivors] [--check]
    python tools/mutation_report.py --mark MUTANT "why it is equivalent"

Per module of setup.cfg [mutmut] only_mutate: mutants, killed, survived, timeout, no tests (no killing test calls
the function), equivalent (marked in tools/mutation_equivalents.toml), not run, and the score = killed /
non-equivalent mutants (a timeout is not counted as killed). A module with mutants not yet run says so instead of
a score. An equivalence mark names the mutant and the sha256 of its diff: a mark whose mutant changed (the code
moved on) is stale, counted as not marked and listed. The table and the list of equivalents replace what stands
between the markers of docs/mutation.md; the rest of that page is prose. `--survivors` prints every surviving
unmarked mutant's diff; `--check` exits 1 if a fully run module scores below 90 % (docs/mutation.md); `--mark`
records a mutant as equivalent (its name, its diff's sha256 and the reason) in tools/mutation_equivalents.toml.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import tomllib
from configparser import ConfigParser
from fnmatch import fnmatch
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "mutation.md"
EQUIVALENTS = ROOT / "tools" / "mutation_equivalents.toml"
GOAL = 0.90
KILLED, SURVIVED, TIMEOUT, NO_TESTS = {1, 3}, {0}, {36, 24, -24, 152, 255}, {5, 33}
MARKS = {"table": ("<!-- mutation-table -->", "<!-- /mutation-table -->"),
         "equivalents": ("<!-- mutation-equivalents -->", "<!-- /mutation-equivalents -->")}


def modules() -> list[Path]:
    cfg = ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    patterns, skip = (cfg.get("mutmut", k, fallback="").split() for k in ("only_mutate", "do_not_mutate"))
    files = sorted(p.relative_to(ROOT) for p in (ROOT / "rlc_cli").rglob("*.py") if p.stat().st_size)
    return [f for f in files if any(fnmatch(str(f), p) for p in patterns) and not any(fnmatch(str(f), p) for p in skip)]


def results(path: Path) -> dict[str, int | None]:
    meta = ROOT / "mutants" / f"{path}.meta"
    if not meta.exists():
        return {}
    return json.loads(meta.read_text())["exit_code_by_key"]


def diff_of(name: str, path: Path) -> str:
    from mutmut.mutation.diff_apply import get_diff_for_mutant
    return get_diff_for_mutant(name, path=path)


def diff_sha(diff: str) -> str:
    return hashlib.sha256(diff.encode()).hexdigest()[:12]


def equivalents() -> dict[str, dict]:
    return tomllib.loads(EQUIVALENTS.read_text()) if EQUIVALENTS.exists() else {}


def mark(name: str, reason: str) -> None:
    path = Path(name.rsplit(".", 1)[0].replace(".", "/") + ".py")  # rlc_cli.core.polytope.x_f__mutmut_1
    if name not in results(path):
        raise SystemExit(f"{name}: no such mutant in mutants/{path}.meta")
    sha = diff_sha(diff_of(name, path))
    q = lambda v: json.dumps(v, ensure_ascii=False)  # noqa: E731 - a TOML basic string is a JSON string
    entry = f'\n[{q(name)}]\ndiff = "{sha}"\nreason = {q(reason)}\n'
    with EQUIVALENTS.open("a") as f:
        f.write(entry)


def tally(path: Path, marks: dict[str, dict], stale: list[str]) -> dict:
    res = results(path)
    row = {"module": str(path), "mutants": len(res), "killed": 0, "survived": 0, "timeout": 0, "no_tests": 0,
           "equivalent": 0, "other": 0, "not_run": 0, "survivors": []}
    for name, code in res.items():
        if name in marks and code not in KILLED:
            try:
                diff = diff_of(name, path)
            except FileNotFoundError:  # its module's copy in mutants/ is a plain one (the source changed since its
                diff = ""  # mutants were written, tools/mutate.py): the mark cannot be checked, so it is stale
            if diff and diff_sha(diff) == marks[name]["diff"]:
                row["equivalent"] += 1
                continue
            stale.append(name)
        if code is None:
            row["not_run"] += 1
        elif code in KILLED:
            row["killed"] += 1
        elif code in SURVIVED:
            row["survived"] += 1
            row["survivors"].append(name)
        elif code in TIMEOUT:
            row["timeout"] += 1
        elif code in NO_TESTS:
            row["no_tests"] += 1
            row["survivors"].append(name)
        else:
            row["other"] += 1
    return row


def score(row: dict) -> str:
    if row["mutants"] == 0:
        return "not run" if not (ROOT / "mutants" / f"{row['module']}.meta").exists() else "no mutants"
    if row["not_run"] == row["mutants"]:
        return "not run"
    if row["not_run"]:
        return f"partial ({row['not_run']} not run)"
    live = row["mutants"] - row["equivalent"]
    return f"{100 * row['killed'] / live:.1f} %" if live else "-"


def table(rows: list[dict]) -> str:
    head = "| module | mutants | killed | survived | timeout | no tests | equivalent | other | score |"
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        cells = [f"`{r['module'].removeprefix('rlc_cli/')}`"] + [str(r[k]) if r["mutants"] else "-" for k in
                 ("mutants", "killed", "survived", "timeout", "no_tests", "equivalent", "other")] + [score(r)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def equivalents_list(marks: dict[str, dict], stale: list[str]) -> str:
    if not marks:
        return "(none marked)"
    lines = [f"- `{n}`: {m['reason']}" + (" **(stale: the mutant changed; re-examine)**" if n in stale else "")
             for n, m in sorted(marks.items())]
    return "\n".join(lines)


def replace(text: str, which: str, body: str) -> str:
    start, end = MARKS[which]
    i, j = text.index(start) + len(start), text.index(end)
    return text[:i] + "\n" + body + "\n" + text[j:]


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--survivors", action="store_true", help="print the diff of every unmarked survivor")
    ap.add_argument("--check", action="store_true", help=f"exit 1 below {GOAL:.0%} in a fully run module")
    ap.add_argument("--mark", nargs=2, metavar=("MUTANT", "REASON"), help="record an equivalent mutant")
    a = ap.parse_args(argv)
    os.chdir(ROOT)  # mutmut's helpers read mutants/ and setup.cfg from the working directory
    if a.mark:
        mark(*a.mark)
        return 0
    marks, stale = equivalents(), []
    rows = [tally(p, marks, stale) for p in modules()]
    text = replace(replace(DOC.read_text(), "table", table(rows)), "equivalents", equivalents_list(marks, stale))
    DOC.write_text(text)
    print(table(rows))
    for r in rows:
        for name in r["survivors"] if a.survivors else ():
            print(f"\n## {name}\n{diff_of(name, Path(r['module']))}")
    if stale:
        print("stale equivalence marks:", *stale, sep="\n  ")
    low = [r["module"] for r in rows if r["mutants"] and not r["not_run"]
           and r["killed"] < GOAL * (r["mutants"] - r["equivalent"])]
    if a.check and low:
        print("below the goal:", *low)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
