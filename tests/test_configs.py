"""Every built-in config option composes and validates, and its pydantic defaults validate too.

The options are the YAML files of conf/<group>/ (the repository's one config directory, `compose.conf_dir()`); each
is composed through the normal path (`compose_data` + `config.validate`, as `rlc run` does), together with the
companions a learning option needs (`companions`).
"""

from __future__ import annotations

import copy
import tomllib
from functools import cache
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from rlc_cli.compose import compose_data, conf_dir, hydra_context
from rlc_cli.config import ConfigError, validate

ROOT = Path(__file__).resolve().parents[1]
GROUPS = ("plant", "uncertainty", "controller", "scenario", "runner", "logging", "experiment")

# The learning chapters' plant, uncertainty model and controllers validate only together (their specs, read by
# RunConfig._cross_pairing: ch. 2 mass_spring_damper + none + sqp_ilc, ch. 3 brake + periodic + raempc/rempc with
# runner.reset=continuous,
# ch. 4 cart_pendulum + partitioned + raeilc/adaptive_mpc_shrinking). Their named experiment supplies the companions:
# every plant/uncertainty/controller an experiment below selects in its `defaults` is composed on top of it; the
# comparators that no experiment selects are listed with theirs.
LEARNING_EXPERIMENTS = ("sqp_ilc_msd", "raempc_brake", "raeilc_cartpole")
COMPARATORS = {("controller", "rempc"): "raempc_brake", ("controller", "adaptive_mpc_shrinking"): "raeilc_cartpole"}

# pydantic defaults known to fail their own validators (the config rewrite fixes them; then drop the entry: they
# XPASS once the class's Config has the right default)
KNOWN_BAD_DEFAULTS: dict = {}  # none since the redesign: each method's Config has its own defaults
# Found by test_pydantic_defaults_validate (not in the known list above): the user-model plants have no model by
# default; their schema makes the model optional although validation needs it. Either keep it that way (and this
# mark) or declare those fields required (then the test keeps them from the YAML and passes).
# Each maps to the refusal its defaults must give (a regex of the ConfigError's message): the test asserts exactly
# that refusal, so it fails if the validator is deleted (the defaults then validate) or raises something else.
USER_MODEL_DEFAULTS = {
    ("plant", "linear"): r"plant\.A: at least one of A, B, E must depend on theta",
    ("plant", "control_affine"): r"uncertainty\.prior: the control_affine plant has no prior",
}


def options() -> list[tuple[str, str]]:
    """(group, option) for every YAML file of the config groups."""
    root = conf_dir()
    return [(g, f.stem) for g in GROUPS for f in sorted((root / g).glob("*.yaml"))]


def load_yaml(group: str, option: str) -> dict:
    return OmegaConf.to_container(OmegaConf.load(conf_dir() / group / f"{option}.yaml"), resolve=True)


@cache
def _learning_table() -> dict[tuple[str, str], str]:
    table = {}
    for exp in LEARNING_EXPERIMENTS:
        for entry in load_yaml("experiment", exp).get("defaults", []):
            if isinstance(entry, dict):
                (key, value), = entry.items()
                group = key.removeprefix("override").strip().strip("/")
                if group in ("plant", "uncertainty", "controller"):
                    table[(group, value)] = exp
    return {**table, **COMPARATORS}


def companions(group: str, option: str) -> list[str]:
    """The overrides that select `option` in a combination that can validate."""
    if group == "experiment":
        return [f"+experiment={option}"]
    exp = _learning_table().get((group, option))
    return ([f"+experiment={exp}"] if exp else []) + [f"{group}={option}"]


def section(group: str, option: str) -> dict:
    """The option's own config dict: the YAML (an experiment's: its `experiment:` node)."""
    data = load_yaml(group, option)
    return data.get("experiment", {}) if group == "experiment" else data


def compose(group: str, option: str) -> dict:
    with hydra_context():
        return compose_data(companions(group, option))


IDS = [f"{g}={o}" for g, o in options()]


@pytest.fixture(scope="module")
def composed():
    """`compose(group, option)` once per option for the module: test_option_validates and
    test_pydantic_defaults_validate start from the same composed combination (the Hydra compose, not the validation,
    was most of their time); each call returns a deep copy, so a test may change what it gets."""
    done: dict[tuple[str, str], dict] = {}

    def get(group: str, option: str) -> dict:
        if (group, option) not in done:
            done[(group, option)] = compose(group, option)
        return copy.deepcopy(done[(group, option)])
    return get


def test_every_group_has_options():
    found = {g for g, _ in options()}
    assert found == set(GROUPS), set(GROUPS) - found
    assert _learning_table(), "no learning options found in the experiments' defaults"


@pytest.mark.parametrize(("group", "option"), options(), ids=IDS)
def test_option_validates(composed, group, option):
    rc = validate(composed(group, option))
    assert getattr(rc, group).name == option, companions(group, option)  # the companions did not replace it


def _defaults_only(data: dict, group: str) -> tuple[dict, list[str]]:
    """The composed combination `data` (changed in place) with the option's section reduced to `name`, `_target_`
    and the fields that have no default (the ones a YAML must give); returns (data, kept required keys)."""
    full = validate(data)  # the model class of the option's section, however config.py builds it
    model = type(getattr(full, group))
    required = {(f.alias or n) for n, f in model.model_fields.items() if f.is_required()}
    sec = data[group]
    keep = [k for k in sec if k in ("name", "_target_") or k in required]
    data[group] = {k: sec[k] for k in keep}
    return data, sorted(required & set(sec))


def _defaults_params():
    out = []
    for g, o in options():
        reason = KNOWN_BAD_DEFAULTS.get((g, o))
        marks = [pytest.mark.xfail(reason=reason, strict=True, raises=ConfigError)] if reason else []
        out.append(pytest.param(g, o, USER_MODEL_DEFAULTS.get((g, o)), marks=marks, id=f"{g}={o}"))
    return out


@pytest.mark.parametrize(("group", "option", "refusal"), _defaults_params())
def test_pydantic_defaults_validate(composed, group, option, refusal):
    """Everything a YAML leaves out falls back to the pydantic default: those defaults must validate on their own
    (in the option's companion combination; fields without a default are kept from the YAML). The user-model
    plants' defaults (`USER_MODEL_DEFAULTS`) must instead be refused with their own message: this was an
    xfail(strict=False) that passed whether the validator worked, was deleted or raised something unrelated."""
    data, _ = _defaults_only(composed(group, option), group)
    if refusal is not None:
        with pytest.raises(ConfigError, match=refusal):
            validate(data)
        return
    rc = validate(data)
    assert getattr(rc, group).name == option


def test_hydra_launcher_options_compose():
    """conf/hydra/launcher/*.yaml: the launcher configs compose (their plugin is installed with the dev extra)."""
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    from hydra import compose as hydra_compose
    files = sorted((conf_dir() / "hydra" / "launcher").glob("*.yaml"))
    assert files
    for f in files:
        with hydra_context():
            cfg = hydra_compose(config_name="config", overrides=[f"hydra/launcher={f.stem}"],
                                return_hydra_config=True)
        assert cfg.hydra.launcher._target_.startswith("hydra_plugins."), f.stem


# ------------------------------------------------------------------------------------------------ packaging
def test_conf_dir_is_the_repository_conf():
    assert conf_dir() == ROOT / "conf"
    assert not (ROOT / "rlc_cli" / "conf").exists(), "a second copy of the configs under rlc_cli/conf"


def test_pyproject_ships_conf_as_rlc_cli_conf():
    """The wheel maps conf/ to the data-only package rlc_cli.conf; `packages` is an explicit list (packages.find
    cannot add it), so it must name every package directory on disk."""
    from setuptools import find_namespace_packages
    st = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert st["package-dir"] == {"rlc_cli.conf": "conf"}
    assert st["package-data"]["rlc_cli.conf"] == ["**/*.yaml"]
    code = {p for p in find_namespace_packages(str(ROOT), include=["rlc_cli*"])
            if (ROOT / p.replace(".", "/") / "__init__.py").is_file() or p == "rlc_cli"}
    data = {"rlc_cli.conf"} | {f"rlc_cli.conf.{p}" for p in find_namespace_packages(str(ROOT / "conf"))}
    listed, on_disk = set(st["packages"]), code | data
    assert listed == on_disk, (f"pyproject.toml [tool.setuptools] packages: add {sorted(on_disk - listed)}, "
                               f"remove {sorted(listed - on_disk)}")


def test_installed_layout_finds_the_shipped_conf(tmp_path):
    """Outside a checkout (site-packages/rlc_cli/conf, no pyproject.toml beside the package) conf_dir() resolves
    the shipped copy."""
    import shutil
    import subprocess
    import sys
    site = tmp_path / "site"
    pkg = site / "rlc_cli"
    (pkg / "conf").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    shutil.copy(ROOT / "rlc_cli" / "compose.py", pkg / "compose.py")
    shutil.copy(ROOT / "conf" / "config.yaml", pkg / "conf" / "config.yaml")
    out = subprocess.run([sys.executable, "-S", "-c", "import rlc_cli.compose as c; print(c.conf_dir())"],
                         cwd=tmp_path, env={"PYTHONPATH": str(site)}, capture_output=True, text=True, check=True)
    assert Path(out.stdout.strip()) == (pkg / "conf").resolve()


def _minimize_tool():
    import importlib.util
    spec = importlib.util.spec_from_file_location("minimize_yaml", ROOT / "tools" / "minimize_yaml.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    return tool


@pytest.mark.parametrize(("group", "option"), [(g, o) for g, o in options() if g != "experiment"], ids=str)
def test_option_yaml_holds_only_what_differs(group, option):
    """A built-in option's YAML repeats no default of its class (the defaults come from the class through
    compose.register_defaults); `tools/minimize_yaml.py` drops any that do."""
    tool = _minimize_tool()
    path = conf_dir() / group / f"{option}.yaml"
    default = tool.default_for(path)
    if default is None:
        pytest.skip(f"{group}/{option} is not a built-in class (a plugin's YAML is whole)")
    text = path.read_text()
    assert tool.minimize(text, default) == text, f"{path}: keys that repeat a default (tools/minimize_yaml.py)"


def test_minimize_keeps_what_differs():
    tool = _minimize_tool()
    text = ("name: x\nhorizon: 20  # a comment\nlam: 0.6   # kept\nsolver:\n  eps: 1.0e-08\n  max_iter: 50\n"
            "flag: true\n")
    default = {"name": "x", "horizon": 20, "lam": "auto", "solver": {"eps": 1e-8, "max_iter": 200}, "flag": 1}
    assert tool.minimize(text, default) == "name: x\nlam: 0.6   # kept\nsolver:\n  max_iter: 50\nflag: true\n"


def test_every_default_key_can_be_overridden():
    """Keys a YAML leaves out are still in the composed config: plain `group.key=value` overrides work (no `+`)."""
    from rlc_cli.config import validate as _v
    with hydra_context():
        rc = _v(compose_data(["controller.horizon=7", "controller.solver.max_iter=33", "runner.cache_dir=null",
                              "uncertainty.lms.mu=0.5", "logging.rerun_tube_every=2"]))
    assert rc.controller.horizon == 7 and rc.controller.solver.max_iter == 33 and rc.runner.cache_dir is None
    assert rc.uncertainty.lms.mu == 0.5 and rc.logging.rerun_tube_every == 2
    with hydra_context():
        data = compose_data(["controller=flexible_tube"])
    assert data["controller"]["cost"] == "quadratic" and data["controller"]["lam"] == "auto"
