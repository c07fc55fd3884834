"""`make mutate`: mutmut over the modules docs/mutation.md lists (or the ones named), resuming where a run stopped.

    python tools/mutate.py [--max-children N] [--rerun | --survivors] [--dry-run] [MODULE ...] [--functions NAME ...]

MODULE is a path under rlc_cli/ (a file, or a folder ending in /) out of the configured set (setup.cfg [mutmut]
only_mutate); none: all of them. mutmut 3 reruns every mutant it is given by name; this script gives it the
modules' names and keeps only the mutants without a result (or with no test), so an interrupted `make mutate`
goes on where it stopped (`--survivors`: those and every other mutant not killed, survivors and timeouts, again
after adding a test, less those tools/mutation_equivalents.toml marks; `--rerun`: every mutant of the modules
again). Each mutant runs only the tests that called its function in mutmut's stats run (docs/mutation.md, "How it
runs"). Only the named modules' mutants are written (mutmut alone rewrites those of every configured module whose
source changed); `--dry-run` writes them and prints how many mutants the run would try, then stops before any test.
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


def named_sources(modules: list[str]) -> set[str]:
    """The configured source files (rlc_cli/...py) that the named files and folders cover."""
    patterns = configured()
    out = set()
    for path in sorted((ROOT / "rlc_cli").rglob("*.py")):
        rel = str(path.relative_to(ROOT))
        if any(fnmatch(rel, p) for p in patterns) and any(
                rel == m or (not m.endswith(".py") and rel.startswith(m.rstrip("/") + "/")) for m in modules):
            out.add(rel)
    return out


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


def function_globs(module_globs: list[str], functions: list[str]) -> list[str]:
    """mutmut's names of the functions' mutants in each module: func -> module.x_func__mutmut_*, Class.method ->
    module.xǁClassǁmethod__mutmut_* (a name a module lacks matches nothing)."""
    out = []
    for g in module_globs:
        mod = g.removesuffix("*")
        for f in functions:
            cls, _, meth = f.rpartition(".")
            out.append(f"{mod}x\u01c1{cls}\u01c1{meth}__mutmut_*" if cls else f"{mod}x_{f}__mutmut_*")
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


def generate_only(named: set[str]) -> None:
    """mutmut 3.8 writes the mutants of every module that `only_mutate` matches before it filters the mutants by name
    (`create_mutants` walks every source file): with the other modules' sources changed since their copies, a run of one
    module rewrote (and reset the results of the changed functions of) all of them. Here the walk yields the named
    modules and the files mutmut only copies (so those stay fresh); any other configured module keeps its copy in
    mutants/ as it is, and its functions' hashes are taken from its .meta, so mutmut neither drops its stats (it keeps
    the stats of the modules it knows the hashes of) nor sees its functions as changed."""
    import mutmut.__main__ as mm
    walk, create = mm.walk_source_files, mm.create_mutants
    skipped: list[Path] = []

    def named_or_copied():
        for path in walk():
            if str(path) in named or not mm.config().should_mutate(path):
                yield path
            else:
                skipped.append(path)

    def create_named(max_children):
        stats = create(max_children)
        for path in skipped:
            data = mm.SourceFileMutationData(path=path)
            data.load()
            mm.state().current_function_hashes.update(
                {mm.get_mutant_name(path, f): h for f, h in data.hash_by_function_name.items()})
        print(f"    {len(skipped)} configured modules not named: their copies left as they are")
        return stats

    mm.walk_source_files, mm.create_mutants = named_or_copied, create_named


def stats_cover(named: set[str]) -> None:
    """mutmut's stats (which test calls which function) come from a run of the killing tests over mutants/; a module
    whose mutants were first written after the last full stats run has none, and every one of its mutants would get *no
    tests*. When a named module's functions are missing from the hashes the stats were saved with, the stats are
    collected anew (all killing tests, about 2 minutes)."""
    import mutmut.__main__ as mm
    book = ROOT / "mutants" / "mutmut-stats.json"
    known = set(json.loads(book.read_text()).get("function_hashes", {})) if book.exists() else set()
    collect = mm.collect_or_load_stats

    def collect_covering(runner, **kw):
        collect(runner, **kw)
        modules = {mm.get_module_from_key(k) for k in mm.state().current_function_hashes}
        fresh = [m for m in modules if any(m == n.removesuffix(".py").replace("/", ".") for n in named)
                 and not any(mm.get_module_from_key(k) == m for k in known)]
        if known and fresh:
            print(f"    no stats yet for {', '.join(sorted(fresh))}: collecting them anew")
            mm.run_stats_collection(runner)
    mm.collect_or_load_stats = collect_covering


class DryRun(Exception):
    pass


def dry_run() -> None:
    """Stop after the mutants are written and counted: no stats run, no clean run, no mutant."""
    import mutmut.__main__ as mm
    mm.get_mutant_runner = lambda max_children: None
    mm.collect_or_load_stats = lambda runner, **kw: None


def resume_only(rerun: bool, survivors: bool, dry: bool = False) -> None:
    """Keep, of the mutants matched by name, those without a result or with no tests (a test added since may call
    the function; an unchanged one costs nothing) and, with `survivors`, every other one not killed (survivors,
    timeouts, crashes); all with `rerun`."""
    import mutmut.__main__ as mm
    collect = mm.collect_source_file_mutation_data

    def unchecked(*, mutant_names):
        mutants, by_path = collect(mutant_names=mutant_names)
        if not rerun:
            if survivors:  # every one not killed (1, 3) nor marked equivalent: survivors (0), timeouts, crashes...
                import tomllib
                marked = tomllib.loads((ROOT / "tools" / "mutation_equivalents.toml").read_text())
                mutants = [(m, key, result) for m, key, result in mutants if result not in (1, 3) and key not in marked]
            else:  # not run, or no tests (33)
                mutants = [(m, key, result) for m, key, result in mutants if result in (None, 33)]
        print(f"    {len(mutants)} mutants to run")
        if dry:
            raise DryRun
        # the progress line counts the modules in by_path: only those of the mutants asked for
        paths = {str(m.path) for m, _, _ in mutants}
        return mutants, {p: d for p, d in by_path.items() if p in paths}
    mm.collect_source_file_mutation_data = unchecked


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("modules", nargs="*")
    ap.add_argument("--max-children", type=int, default=1)
    ap.add_argument("--rerun", action="store_true")
    ap.add_argument("--survivors", action="store_true")
    ap.add_argument("--dry-run", action="store_true")
    ap.add_argument("--functions", nargs="+", default=None, metavar="NAME",
                    help="only the mutants of these functions of the named modules: func or Class.method")
    a = ap.parse_args(argv)
    modules = a.modules or [p.removesuffix("*") for p in configured()]
    globs = mutant_globs(modules)
    if a.functions:
        globs = function_globs(globs, a.functions)
    import os
    os.chdir(ROOT)
    drop_stale_copies()
    import mutmut.__main__ as mm
    generate_only(named_sources(modules))
    if a.dry_run:
        dry_run()
    else:
        stats_cover(named_sources(modules))
    resume_only(a.rerun, a.survivors, a.dry_run)
    try:
        mm.cli(["run", "--max-children", str(a.max_children), *globs], standalone_mode=False)
    except DryRun:
        return 0
    except SystemExit as e:
        return int(e.code or 0)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
