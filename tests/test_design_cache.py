"""The offline design cache and store (runner/design.py) verify an entry before they use it, key it by the design
code's source as well as its inputs, and never crash on a directory they cannot write (issues 27 item 4, 31 item 1;
docs/outputs.md, "The design cache")."""

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rlc_cli.compose import compose_config
from rlc_cli.runner import build_plant, control_problem, design

ROOT = Path(__file__).resolve().parents[1]
STORE = ROOT / "tests" / "data" / "designs"


class Computed(Exception):
    """Raised by the stand-in for compute_design: the design was not taken from a file."""


@pytest.fixture
def default_design(tmp_path, monkeypatch):
    """The default config's problem, its key and its design (from the test store), a cache dir holding its entry,
    and a clean process: no memo, no store (so only the cache dir is read)."""
    monkeypatch.setattr(design, "_MEMO", {})
    rc = compose_config([f"runner.cache_dir={tmp_path / 'cache'}"])
    plant, _ = build_plant(rc)
    problem = control_problem(rc, plant)
    good, key, _ = design.tube_design(rc, problem, tmp_path / "cache", plant=plant)
    path = tmp_path / "cache" / f"design-{key}.json"
    assert path.is_file()
    monkeypatch.setattr(design, "_MEMO", {})
    monkeypatch.delenv("RLC_DESIGN_STORE", raising=False)
    return rc, plant, problem, good, key, path


def _recompute_stand_in(monkeypatch, good):
    calls = []

    def fake(inputs, *a, **k):
        calls.append(inputs)
        return good
    monkeypatch.setattr(design, "compute_design", fake)
    return calls


def _tamper(path, change, reseal: bool):
    entry = json.loads(path.read_text())
    change(entry)
    if reseal:  # a careful forger: the checksum made to match the edited content
        entry["sha256"] = design._checksum(entry)
    path.write_text(json.dumps(entry))


def _zero_tightening(entry):
    d = entry["design"]
    d["c"] = [0.0] * len(d["c"])
    d["w_tilde"] = [0.0] * len(d["w_tilde"])
    d["w_bar"] = 0.0


def _null_K(entry):
    entry["design"]["K"] = None


def _flip_checksum(entry):
    s = entry["sha256"]
    entry["sha256"] = ("0" if s[0] != "0" else "1") + s[1:]


def _legacy(entry):  # the layout before DESIGN_VERSION 5: the bare design
    d = entry["design"]
    entry.clear()
    entry.update(d)


@pytest.mark.parametrize("change, reseal, why", [
    (_zero_tightening, True, "the tightening c is not max over X0"),
    (_zero_tightening, False, "checksum does not match"),
    (_null_K, True, "wrong shape of K"),
    (_null_K, False, "checksum does not match"),
    (_flip_checksum, False, "checksum does not match"),
    (_legacy, False, "not a rlc-tube-design/5 entry"),
], ids=["zeroed-resealed", "zeroed", "K-null-resealed", "K-null", "flipped-checksum", "legacy-layout"])
def test_a_bad_cache_entry_is_a_miss_said_on_stderr_and_recomputed(default_design, monkeypatch, capsys, change,
                                                                    reseal, why):
    """A runs/.cache/design-*.json with the tightening zeroed (the tube gone: no constraint tightening) or K null is
    not used (not a silent run, not a traceback): it is said on stderr, recomputed and the entry rewritten."""
    rc, plant, problem, good, key, path = default_design
    _tamper(path, change, reseal)
    calls = _recompute_stand_in(monkeypatch, good)
    capsys.readouterr()
    d, key2, cached = design.tube_design(rc, problem, path.parent, plant=plant)
    err = capsys.readouterr().err
    assert key2 == key and not cached and len(calls) == 1
    assert f"rlc: warning: the offline design {path} is not used" in err and why in err and "recomputed" in err
    assert np.array_equal(d.c, good.c) and d.w_bar == good.w_bar
    assert design.read_entry(path, key)[0] is not None  # rewritten, and verified


def test_a_good_cache_entry_is_used_silently(default_design, monkeypatch, capsys):
    rc, plant, problem, good, key, path = default_design
    calls = _recompute_stand_in(monkeypatch, good)
    capsys.readouterr()
    d, _, cached = design.tube_design(rc, problem, path.parent, plant=plant)
    assert cached and not calls and capsys.readouterr().err == ""
    assert np.array_equal(d.c, good.c) and np.array_equal(d.K, good.K)


def test_a_zeroed_cache_entry_does_not_reach_a_run(default_design, tmp_path, capsys):
    """The finding end to end: a run reading a forged cache entry (tightening 0, checksum resealed) still flies the
    true design and says why."""
    from rlc_cli.runner import run_experiment
    rc, plant, problem, good, key, path = default_design
    _tamper(path, _zero_tightening, reseal=True)
    rc = compose_config([f"runner.cache_dir={path.parent}", "runner.steps=2", "logging=minimal",
                         "logging.parquet=false", "logging.print_summary=false"])
    run_experiment(rc, tmp_path / "run", quiet=True)
    run_design = json.loads((tmp_path / "run" / "design.json").read_text())
    assert np.allclose(run_design["c"], good.c) and run_design["w_bar"] == pytest.approx(good.w_bar)
    assert "is not used" in capsys.readouterr().err


@pytest.mark.parametrize("field, value", [("lam", 1.2), ("a_f", 0.0), ("w_bar", 0.0), ("P", [[1.0, 0.0], [0.0, -1.0]]),
                                          ("c", None)])
def test_design_faults_names_each_broken_invariant(default_design, field, value):
    from rlc_cli.core.design import TubeDesign, design_faults
    rc, plant, problem, good, key, path = default_design
    cons = problem.constraints
    assert design_faults(good, cons.F, cons.G, problem.W) == []
    data = good.to_json()
    data[field] = value if value is not None else (-np.asarray(good.c)).tolist()
    assert design_faults(TubeDesign.from_json(data), cons.F, cons.G, problem.W)


# ---------------------------------------------------------------------------------------------- the code's hash
def test_an_edit_of_the_design_code_is_a_miss_in_the_store(monkeypatch):
    """The store in tests/data/designs holds the default design under today's key; with core/design.py's text
    changed (w_bar four times too small, the unsound tube of issue 31) the key changes, so the design is computed
    (here the stand-in raises) and the tube tests see the edited code's numbers."""
    monkeypatch.setattr(design, "_MEMO", {})
    monkeypatch.setenv("RLC_DESIGN_STORE", str(STORE))
    rc = compose_config(["runner.cache_dir=null"])
    plant, _ = build_plant(rc)
    problem = control_problem(rc, plant)
    inputs = design.design_inputs(rc, problem, plant)
    key = design.design_key(inputs)
    assert (STORE / f"{key}.json").is_file()  # the store would serve it
    real = design._read_source
    mutated = real("core/design.py").replace(b"w_bar=float(wt.max())", b"w_bar=float(wt.max()) / 4")
    assert mutated != real("core/design.py")
    monkeypatch.setattr(design, "_read_source", lambda rel: mutated if rel == "core/design.py" else real(rel))
    monkeypatch.setattr(design, "_CODE_HASH", [])
    assert design.design_key(inputs) != key

    def fail(*a, **k):
        raise Computed
    monkeypatch.setattr(design, "compute_design", fail)
    with pytest.raises(Computed):
        design.tube_design(rc, problem, None, plant=plant)
    monkeypatch.setattr(design, "_read_source", real)
    monkeypatch.setattr(design, "_CODE_HASH", [])
    assert design.tube_design(rc, problem, None, plant=plant)[1] == key  # today's code: read from the store


@pytest.mark.parametrize("rel", design.DESIGN_SOURCES)
def test_each_design_source_is_in_the_key(monkeypatch, rel):
    base = design.design_code_hash()
    real = design._read_source
    monkeypatch.setattr(design, "_read_source", lambda r: real(r) + (b"\n# edited\n" if r == rel else b""))
    monkeypatch.setattr(design, "_CODE_HASH", [])
    assert design.design_code_hash() != base


def _internal_imports(rel: str) -> set[str]:
    """The rlc_cli modules (as paths under rlc_cli/) that a module imports, at any depth of its body."""
    pkg = Path(rel).parent.parts
    out = set()
    for node in ast.walk(ast.parse((ROOT / "rlc_cli" / rel).read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = list(pkg[:len(pkg) - (node.level - 1)] if node.level > 1 else pkg)
            mods = [base + node.module.split(".")] if node.module else [base + [a.name] for a in node.names]
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [node.module] if isinstance(node, ast.ImportFrom) else [a.name for a in node.names]
            mods = [n.split(".")[1:] for n in names if n and n.split(".")[0] == "rlc_cli"]
        else:
            continue
        for m in mods:
            p = Path(*m)
            if (ROOT / "rlc_cli" / p).is_dir():
                p = p / "__init__.py"
            else:
                p = p.with_suffix(".py")
            out.add(p.as_posix())
    return out


def test_the_design_sources_are_an_explicit_list_closed_under_imports():
    """DESIGN_SOURCES is the list below, and every rlc_cli module a listed file imports is listed or exempt with
    its reason (a new helper of the design code must be added to the key or said harmless)."""
    assert design.DESIGN_SOURCES == ("core/design.py", "core/polytope.py", "core/models.py", "runner/design.py")
    known = set(design.DESIGN_SOURCES) | set(design.DESIGN_SOURCES_EXEMPT)
    for rel in design.DESIGN_SOURCES:
        assert (ROOT / "rlc_cli" / rel).is_file()
        assert _internal_imports(rel) <= known, (rel, _internal_imports(rel) - known)


# ---------------------------------------------------------------------------------------------- the test store
def test_every_stored_design_is_a_verified_entry_of_this_code():
    """Each tests/data/designs entry passes the load-time check under its own name: its checksum, its key (from its
    inputs and today's code hash) and the design's invariants. After an edit of DESIGN_SOURCES this fails until the
    store is regenerated: `python tools/design_store.py rekey` (which recomputes each entry from its inputs)."""
    entries = sorted(STORE.glob("*.json"))
    assert len(entries) >= 16
    bad = {p.name: design.verify_entry(json.loads(p.read_text()), p.stem) for p in entries}
    assert not {k: v for k, v in bad.items() if v}, "run: .venv/bin/python tools/design_store.py rekey"


@pytest.mark.slow
def test_every_stored_design_recomputes_equal_field_by_field():
    """make test-slow: every stored design recomputed from its inputs equals the stored one in every field."""
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "design_store.py"), "check", str(STORE)],
                       capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "every entry recomputed equal" in r.stdout


# ---------------------------------------------------------------------------------------------- unwritable dirs
def test_an_unwritable_store_or_cache_is_a_warning_not_a_traceback(default_design, tmp_path, monkeypatch, capsys):
    """RLC_DESIGN_STORE_RECORD=1 with a read-only store, or a read-only runner.cache_dir: the design is computed and
    used, and stderr names the directory that could not be written (the tests run as root, so the refusal of the
    write is simulated)."""
    rc, plant, problem, good, key, path = default_design
    _recompute_stand_in(monkeypatch, good)
    store = tmp_path / "ro-store"
    store.mkdir()
    monkeypatch.setenv("RLC_DESIGN_STORE", str(store))
    monkeypatch.setenv("RLC_DESIGN_STORE_RECORD", "1")

    def refuse(p, data):
        raise PermissionError(13, "Permission denied", str(p))
    monkeypatch.setattr(design, "write_json", refuse)
    path.unlink()
    capsys.readouterr()
    d, _, cached = design.tube_design(rc, problem, path.parent, plant=plant)
    err = capsys.readouterr().err
    assert not cached and np.array_equal(d.K, good.K)
    assert f"cannot keep the offline design in the design store {store} (Permission denied)" in err
    assert f"cannot keep the offline design in the design cache {path.parent} (Permission denied)" in err
    assert "Traceback" not in err


def test_an_unreadable_store_entry_is_a_miss(default_design, tmp_path, monkeypatch, capsys):
    """A store entry that is not a regular file (here a directory of that name) is a miss said on stderr."""
    rc, plant, problem, good, key, path = default_design
    calls = _recompute_stand_in(monkeypatch, good)
    store = tmp_path / "store"
    (store / f"{key}.json").mkdir(parents=True)
    monkeypatch.setenv("RLC_DESIGN_STORE", str(store))
    path.unlink()
    capsys.readouterr()
    design.tube_design(rc, problem, path.parent, plant=plant)
    assert len(calls) == 1 and "not a regular file" in capsys.readouterr().err


def test_rekey_recomputes_an_entry_from_its_inputs_and_files_it_under_its_key(tmp_path, capsys):
    """tools/design_store.py rekey (how the store is regenerated after an edit of the design code): an entry filed
    under a stale name is recomputed from its inputs, compared and written under today's key; `check` then passes.
    One of the cheap stored designs (a 2-state one, well under a second)."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("design_store", ROOT / "tools" / "design_store.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    entries = sorted(STORE.glob("*.json"), key=lambda p: p.stat().st_size)
    src = next(p for p in entries if json.loads(p.read_text())["inputs"]["lam"] != "auto")
    (tmp_path / "0000000000000000.json").write_text(src.read_text())
    assert tool.main(["rekey", str(tmp_path)]) == 0
    assert [p.name for p in tmp_path.iterdir()] == [src.name]
    assert json.loads((tmp_path / src.name).read_text())["design"] == json.loads(src.read_text())["design"]
    assert tool.main(["check", str(tmp_path)]) == 0
    assert "every entry recomputed equal" in capsys.readouterr().out
