import os
from pathlib import Path

import pytest
from rlc_cli.compose import compose_config

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("OMP_NUM_THREADS", "1")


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
