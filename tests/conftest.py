"""The suite's shared fixtures (every test below tests/ gets them) and its grouping for `make test` (xdist
`--dist loadgroup`, `pytest_collection_modifyitems` below).

Where the tests of a module live: the unit tests of rlc_cli/<path>/<module>.py are tests/<path>/test_<module>.py
(rlc_cli/registry.py: tests/test_registry.py, rlc_cli/runner/build.py: tests/runner/test_build.py,
rlc_cli/core/contracts.py: tests/core/test_contracts.py). A folder of tests has an `__init__.py`, so its files
import as `runner.test_build` and may share a basename with a file in another folder. The files directly in tests/
named after an issue, a finding or a behaviour (test_declared_capabilities.py, test_guards_and_readers.py, ...) test
across modules, most through `rlc run` or `run_experiment`; their top docstrings say what they check.
"""
import os
from pathlib import Path

import pytest
from rlc_cli.compose import compose_config

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture
def proj(tmp_path, monkeypatch):
    """A fresh working directory (tests that run `rlc` as a user would, writing runs/ where they stand)."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.fixture
def rc_factory(tmp_path):
    def make(*overrides):
        return compose_config([f"runner.cache_dir={tmp_path / 'cache'}", *overrides])
    return make


@pytest.fixture
def constants():
    """The thesis author's flight-code constants (tests/data/rampc_code_constants.json, numbers only)."""
    import json
    return json.loads((ROOT / "tests" / "data" / "rampc_code_constants.json").read_text())


# ---------------------------------------------------------------------------------------------- shared designs
# The offline tube designs the suite builds are committed as tests/data/designs/<hash>.json, keyed by the runner's
# cache key: the design's inputs (the plant's matrices, W, Theta_0, the bounds, the weights, the method's design
# settings) and the hash of the design code's source (runner/design.py DESIGN_SOURCES). RLC_DESIGN_STORE
# (runner/design.py) makes every process of the session (this one, xdist workers, the CLI subprocesses and process
# pools the tests start) read a design from there instead of computing it, after verifying it (checksum, key,
# invariants). Any edit of the design code or a changed input misses, and the design is computed as without the
# store, so the suite never checks a design the code would not make today; test_design_cache then fails until the
# store is regenerated (`python tools/design_store.py rekey`), and `make test-slow` recomputes every stored design.
# `RLC_DESIGN_STORE_RECORD=1 make test` adds the designs of keys not yet stored.
os.environ.setdefault("RLC_DESIGN_STORE", str(ROOT / "tests" / "data" / "designs"))


def pytest_collection_modifyitems(config, items):
    """`make test` runs `-n auto --dist loadgroup`: a test that uses a module-scoped fixture (a module's shared runs)
    stays with its module's other such tests on one worker, so the fixture is built once; every other test is
    distributed on its own, which keeps both workers busy to the end.

    A session-scoped fixture named `shared_*` (runs that tests in several modules read) groups every test that uses
    it under the fixture's name instead, so that one worker builds it once for all of them."""
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        defs = [fd for fds in (info.name2fixturedefs.values() if info else ()) for fd in fds]
        shared = sorted(fd.argname for fd in defs if fd.scope == "session" and fd.argname.startswith("shared_"))
        if shared:
            item.add_marker(pytest.mark.xdist_group(shared[0]))
        elif any(fd.scope in ("module", "class", "package") for fd in defs):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))


@pytest.fixture(scope="session")
def altitude_lc(tmp_path_factory):
    """(the default altitude LC controller, its control problem), built once: for tests that solve its QP at
    inputs of their own (test_qp_oracle, test_condensed_kernel). A test that changes it restores it."""
    from rlc_cli.runner import build_controller, build_plant, control_problem
    rc = compose_config([f"runner.cache_dir={tmp_path_factory.mktemp('altitude_lc')}"])
    plant, _ = build_plant(rc)
    pr = control_problem(rc, plant)
    ctl, _, _ = build_controller(rc, plant, pr, None)
    return ctl, pr


# ---------------------------------------------------------------------------------------------- shared runs
DIRECT_RELEASE_AT, DIRECT_STEPS = 2.0, 40  # the package leaves at step 20 of 40: 20 steps of learning before, 20 after


@pytest.fixture(scope="session")
def shared_direct_mass_drop(tmp_path_factory):
    """The direct plant (plant=quadrotor) on mass_drop with the package released mid-flight, seed 0: LC, EHT and FT,
    each flown once for every module that reads them (docs/design-notes.md, "The direct matrix").

    test_direct_matrix checks the release; test_direct_tubes reads the flight before it (until t = at the truth is
    the no-release mass_drop's, so those 20 steps are the no-release flight of that seed, row for row); test_blueprint
    reads LC's recording (the only run that records, the layout of a direct-plant recording). Building the
    controllers is most of the cost (EHT's assembled QP about 5 s, FT's 1.5 s, at load 3-4), so each configuration is
    built once. Returns .at (the release time, s), .steps and .runs ({controller: run dir})."""
    from types import SimpleNamespace

    from rlc_cli.runner import run_experiment
    root = tmp_path_factory.mktemp("direct_mass_drop")
    runs = {}
    for c in ("lambda_tube", "efficient_homothetic", "flexible_tube"):
        runs[c] = root / c
        rec = "true" if c == "lambda_tube" else "false"
        run_experiment(compose_config(["plant=quadrotor", "scenario=mass_drop", f"scenario.at={DIRECT_RELEASE_AT}",
                                       f"controller={c}", "seed=0", f"runner.steps={DIRECT_STEPS}",
                                       f"runner.cache_dir={root / 'cache'}", f"logging.rerun={rec}",
                                       "logging.print_summary=false"]), runs[c], quiet=True)
    return SimpleNamespace(at=DIRECT_RELEASE_AT, steps=DIRECT_STEPS, runs=runs)
