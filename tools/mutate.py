"""`make mutate`: mutmut over the modules docs/mutation.md lists (or the ones named), resuming where a run stopped.

    python tools/mutate.py [--max-children N] [--rerun | --survivors] [MODULE ...]

MODULE is a path under rlc_cli/ (a file, or a folder ending in /) out of the configured set (setup.cfg [mutmut]
only_mutate); none: all of them. mutmut 3 reruns every mutant it is given by name; this script gives it the
modules' names and keeps only the mutants without a result (or with no test), so an interrupted `make mutate`
goes on where it stopped (`--survivors`: those and the survivors again, after adding a test; `--rerun`: every
mutant of the modules again). Each mutant runs only the tests that called its function in mutmut's stats run
(docs/mutation.md, "How it runs").
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from configparser import ConfigParser
from fnmatch import fnmatch
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def configured() -> list[str]:
    cfg = ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    return cfg.get("mutmut", "only_mutate").split()


def mutant_globs(modules: list[str]) -> list[str]:
    """rlc_cli/core/qp.py -> rlc_cli.core.qp.*; rlc_cli/core/ -> rlc_cli.core.* (mutmut's mutant names)."""
    patterns = configured()
    out = []
    for m in modules:
        probe = m if m.endswith(".py") else m.rstrip("/") + "/x.py"
        if not any(fnmatch(probe, p) for p in patterns):
            raise SystemExit(f"{m}: not among the configured modules ({' '.join(patterns)})")
        dotted = m.removesuffix(".py").rstrip("/").replace("/", ".")
        out.append(f"{dotted}.*")
    return out


def drop_stale_copies() -> None:
    """mutmut regenerates a module's mutants only when the source is newer than its copy in mutants/ (mtime); a
    source edited while the copies were being written kept an old copy. Here each module's sha256 is recorded
    (mutants/rlc-sources.json) and a copy whose source changed since is deleted: mutmut writes it anew, and keeps the
    results of the functions whose hash did not change."""
    book = ROOT / "mutants" / "rlc-sources.json"
    old = json.loads(book.read_text()) if book.exists() else {}
    new = {}
    for path in sorted((ROOT / "rlc_cli").rglob("*.py")):
        rel = str(path.relative_to(ROOT))
        if any(fnmatch(rel, p) for p in configured()):
            new[rel] = hashlib.sha256(path.read_bytes()).hexdigest()
            if old.get(rel) != new[rel]:
                (ROOT / "mutants" / rel).unlink(missing_ok=True)
    book.parent.mkdir(exist_ok=True)
    book.write_text(json.dumps(new, indent=1))


def resume_only(rerun: bool, survivors: bool) -> None:
    """Keep, of the mutants matched by name, those without a result or with no tests (a test added since may call
    the function; an unchanged one costs nothing) and, with `survivors`, the survivors; all with `rerun`."""
    import mutmut.__main__ as mm
    collect = mm.collect_source_file_mutation_data

    def unchecked(*, mutant_names):
        mutants, by_path = collect(mutant_names=mutant_names)
        if not rerun:
            again = (None, 33, 0) if survivors else (None, 33)  # 33: no tests, 0: survived
            mutants = [(m, key, result) for m, key, result in mutants if result in again]
        print(f"    {len(mutants)} mutants to run")
        return mutants, by_path
    mm.collect_source_file_mutation_data = unchecked


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("modules", nargs="*")
    ap.add_argument("--max-children", type=int, default=1)
    ap.add_argument("--rerun", action="store_true")
    ap.add_argument("--survivors", action="store_true")
    a = ap.parse_args(argv)
    modules = a.modules or [p.removesuffix("*") for p in configured()]
    globs = mutant_globs(modules)
    import os
    os.chdir(ROOT)
    drop_stale_copies()
    import mutmut.__main__ as mm
    resume_only(a.rerun, a.survivors)
    try:
        mm.cli(["run", "--max-children", str(a.max_children), *globs], standalone_mode=False)
    except SystemExit as e:
        return int(e.code or 0)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
