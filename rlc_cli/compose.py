"""Where the configs live and how one job's config is composed outside `@hydra.main` (validation, tests, bench).

The packaged `rlc_cli/conf` is the primary config directory (so `rlc` works from any directory after a plain
`pip install`); `RLC_CONF_DIR` points elsewhere.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path


def conf_dir() -> Path:
    if env := os.environ.get("RLC_CONF_DIR"):
        return Path(env).resolve()
    return Path(__file__).resolve().parent / "conf"


@contextmanager
def hydra_context():
    """A fresh Compose-API context on the config directory (GlobalHydra cleared before and after)."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
            yield
    finally:
        GlobalHydra.instance().clear()


def compose_data(overrides) -> dict:
    """The composed job config as a plain dict, without the hydra node and the run-time `out_dir` (needs a
    `hydra_context()`)."""
    from hydra import compose
    from omegaconf import OmegaConf, open_dict
    cfg = compose(config_name="config", overrides=list(overrides))
    with open_dict(cfg):
        if "out_dir" in cfg:
            del cfg["out_dir"]
    return OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)


def compose_config(overrides=()):
    """The defaults plus `overrides`, validated exactly as `rlc run` validates them."""
    from .config import validate
    with hydra_context():
        return validate(compose_data(overrides))
