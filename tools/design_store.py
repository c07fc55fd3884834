"""Check or regenerate a design store (RLC_DESIGN_STORE, e.g. tests/data/designs): every entry carries the inputs it
was designed from (runner/design.py: design_inputs), so it can be recomputed without the config that made it.

    .venv/bin/python tools/design_store.py check [DIR]   # recompute every entry, compare every field (exit 1 if any
                                                         # differs or is not a verified entry of this code)
    .venv/bin/python tools/design_store.py rekey [DIR]   # after an edit of the design code (DESIGN_SOURCES): recompute
                                                         # every entry and write it under its new key, saying which
                                                         # fields changed; --accept keeps designs whose numbers moved
    RLC_DESIGN_STORE_RECORD=1 make test                  # adds the designs of keys not yet stored (a new test)

DIR defaults to tests/data/designs. `make test-slow` runs `check` (tests/test_design_cache.py).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RTOL = 1e-6  # solvers (SCS/Clarabel, HiGHS) on another machine may differ in the last digits


def differences(old: dict, new: dict, rtol: float = RTOL) -> list[str]:
    """The fields of two design JSONs that differ: names, shapes, strings exactly; numbers to rtol (null = nan)."""
    import numpy as np
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "<absent>"), new.get(k, "<absent>")
        if isinstance(a, str) or isinstance(b, str):
            if a != b:
                out.append(f"{k}: {a!r} != {b!r}")
            continue
        fa, fb = (np.asarray(np.nan if v is None else v, float) for v in (a, b))
        if fa.shape != fb.shape:
            out.append(f"{k}: shape {fa.shape} != {fb.shape}")
        elif not np.allclose(fa, fb, rtol=rtol, atol=rtol, equal_nan=True):
            gap = float(np.nanmax(np.abs(fa - fb))) if fa.size else math.nan
            out.append(f"{k}: differs by up to {gap:.3g}")
    return out


def recompute(entry: dict):
    from rlc_cli.runner import design
    return json.loads(json.dumps(design.compute_design(entry["inputs"]).to_json(), default=design.json_default))


def check(store: Path) -> int:
    from rlc_cli.runner import design
    bad = 0
    for p in sorted(store.glob("*.json")):
        entry = json.loads(p.read_text())
        why = design.verify_entry(entry, p.stem)
        diff = differences(entry.get("design", {}), recompute(entry)) if why is None else []
        if why or diff:
            bad += 1
        print(f"{p.name}: {why or ('; '.join(diff) if diff else 'recomputed, every field equal')}", flush=True)
    print(f"{bad} of {len(list(store.glob('*.json')))} entries bad" if bad else "every entry recomputed equal")
    return 1 if bad else 0


def rekey(store: Path, accept: bool) -> int:
    from rlc_cli.runner import design
    from rlc_cli.runner.rundir import write_json
    bad = 0
    for p in sorted(store.glob("*.json")):
        entry = json.loads(p.read_text())
        if not isinstance(entry, dict) or "inputs" not in entry:
            print(f"{p.name}: no inputs (an entry older than {design.DESIGN_VERSION}): left as is")
            bad += 1
            continue
        new = recompute(entry)
        diff = differences(entry.get("design", {}), new)
        key = design.design_key(entry["inputs"])
        if diff and not accept:
            print(f"{p.name}: the recomputed design differs ({'; '.join(diff)}): left as is (--accept keeps it)")
            bad += 1
            continue
        write_json(store / f"{key}.json", design.make_entry(key, entry["inputs"], new))
        if key != p.stem:
            p.unlink()
        print(f"{p.name} -> {key}.json{' (changed: ' + '; '.join(diff) + ')' if diff else ''}", flush=True)
    return 1 if bad else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("command", choices=["check", "rekey"])
    ap.add_argument("store", nargs="?", type=Path, default=ROOT / "tests" / "data" / "designs")
    ap.add_argument("--accept", action="store_true", help="rekey: keep recomputed designs that differ")
    a = ap.parse_args(argv)
    if not a.store.is_dir():
        print(f"design_store: {a.store} is not a directory", file=sys.stderr)
        return 2
    return check(a.store) if a.command == "check" else rekey(a.store, a.accept)


if __name__ == "__main__":
    sys.exit(main())
