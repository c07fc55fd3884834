import os
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf, open_dict

from rlc_cli.cli import conf_dir
from rlc_cli.config import RunConfig, validate

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
os.environ.setdefault("OMP_NUM_THREADS", "1")


def compose_config(overrides=()) -> RunConfig:
    """The packaged defaults plus overrides, validated exactly as `rlc run` does."""
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
            cfg = compose(config_name="config", overrides=list(overrides))
            with open_dict(cfg):
                del cfg["out_dir"]
            return validate(OmegaConf.to_container(cfg, resolve=True))
    finally:
        GlobalHydra.instance().clear()


@pytest.fixture
def rc_factory(tmp_path):
    def make(*overrides):
        return compose_config([f"runner.cache_dir={tmp_path / 'cache'}", *overrides])
    return make


@pytest.fixture
def constants():
    import json
    path = SHARED / "data" / "rampc_code_constants.json"
    if not path.is_file():
        pytest.skip("shared/data/rampc_code_constants.json not available")
    return json.loads(path.read_text())
