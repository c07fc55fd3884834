"""Where the configs live and how one job's config is composed outside `@hydra.main` (validation, tests, bench).

The repository's top-level `conf/` is the one copy of the built-in configs and the primary config directory
(`conf_dir()`): a source checkout or an editable install (`pip install -e .`) reads it in place; a wheel
(`pip install .`) ships it as `rlc_cli/conf` (pyproject.toml maps the package `rlc_cli.conf` to `conf/`), so `rlc`
works from any directory. `RLC_CONF_DIR` replaces it. Extra config directories (a user's own plants and controllers) are
added to Hydra's search path from
  * `RLC_CONFIG_PATH` (directories separated by the OS path separator),
  * installed packages that declare an entry point in the group `rlc_cli.plugins`; the entry point names an
    object that is a directory (str/Path), a callable returning one, or a module (its `conf/` directory),
  * `hydra.searchpath=[...]` on the command line (Hydra's own mechanism; merged with the above).
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path


PLUGIN_GROUP = "rlc_cli.plugins"


def plugin_dirs() -> list[tuple[str, Path]]:
    """(source, directory) for every extra config directory, in search order."""
    import importlib.metadata as md
    import types
    out: list[tuple[str, Path]] = []
    for d in filter(None, os.environ.get("RLC_CONFIG_PATH", "").split(os.pathsep)):
        out.append(("RLC_CONFIG_PATH", Path(d).expanduser().resolve()))
    for ep in md.entry_points(group=PLUGIN_GROUP):
        try:
            obj = ep.load()
        except Exception:  # noqa: BLE001 - a broken plugin must not break rlc
            continue
        if isinstance(obj, types.ModuleType):
            obj = Path(obj.__file__).parent / "conf"
        elif callable(obj):
            obj = obj()
        out.append((f"plugin {ep.name}", Path(obj).resolve()))
    seen, uniq = set(), []
    for s, d in out:
        if not d.is_dir():
            _warn_once(f"{s} names {d}, which is not a directory: its configs are ignored")
        elif d not in seen:
            seen.add(d)
            uniq.append((s, d))
    return uniq


_WARNED: set[str] = set()


def _warn_once(msg: str) -> None:
    """A warning on stderr, once per process (plugin_dirs runs at every composition)."""
    import sys
    if msg not in _WARNED:
        _WARNED.add(msg)
        print(f"rlc: warning: {msg}", file=sys.stderr)


def searchpath_override(user: list[str] | None = None) -> str | None:
    """The `hydra.searchpath=[...]` override for the plugin directories (plus the user's own entries)."""
    entries = list(user or []) + [f"file://{d}" for _, d in plugin_dirs()]
    if not entries:
        return None
    return "hydra.searchpath=[" + ",".join(entries) + "]"


def with_searchpath(overrides: list[str]) -> list[str]:
    """`overrides` with the plugin directories merged into (or appended as) a hydra.searchpath override."""
    user, rest = None, []
    for o in overrides:
        if o.startswith("hydra.searchpath="):
            from hydra.core.override_parser.overrides_parser import OverridesParser
            val = OverridesParser.create().parse_override(o).value()
            user = [str(v) for v in (val if isinstance(val, list) else [val])]
        else:
            rest.append(o)
    sp = searchpath_override(user)
    return rest + ([sp] if sp else [])


def conf_dir() -> Path:
    """The primary config directory: `RLC_CONF_DIR`, else the checkout's `conf/` (source tree, editable install),
    else the copy a wheel ships in the package (`rlc_cli/conf`)."""
    if env := os.environ.get("RLC_CONF_DIR"):
        return Path(env).resolve()
    pkg = Path(__file__).resolve().parent
    checkout = pkg.parent / "conf"  # rlc_cli/ next to conf/ and pyproject.toml: running from the repository
    if (checkout / "config.yaml").is_file() and (pkg.parent / "pyproject.toml").is_file():
        return checkout
    from importlib.resources import files
    shipped = Path(str(files(__package__) / "conf"))  # installed from a wheel
    if (shipped / "config.yaml").is_file():
        return shipped
    raise FileNotFoundError(f"rlc: no config directory: neither {checkout} (a source checkout) nor {shipped} "
                            "(an installed wheel) holds config.yaml; set RLC_CONF_DIR")


@contextmanager
def hydra_context():
    """A fresh Compose-API context on the config directory (GlobalHydra cleared before and after)."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    GlobalHydra.instance().clear()
    register_defaults()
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
    cfg = compose(config_name="config", overrides=with_searchpath(list(overrides)))
    with open_dict(cfg):
        if "out_dir" in cfg:
            del cfg["out_dir"]
    return OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)


def compose_config(overrides=()):
    """The defaults plus `overrides`, validated exactly as `rlc run` validates them."""
    from .config import validate
    with hydra_context():
        return validate(compose_data(overrides))


# ---------------------------------------------------------------------------------------------- defaults
SCHEMA_GROUP = "schema"


def default_node(model) -> dict:
    """The defaults of a pydantic config class as a plain (YAML-able) dict, by alias; fields without a default
    are left out (the option's YAML must give them)."""
    from pydantic import BaseModel
    from pydantic_core import to_jsonable_python
    out = {}
    for name, field in model.model_fields.items():
        if field.is_required():
            continue
        value = field.get_default(call_default_factory=True)
        if isinstance(value, BaseModel):
            value = value.model_dump(by_alias=True)
        out[field.alias or name] = to_jsonable_python(value)
    return out


def register_defaults() -> None:
    """Put every built-in's pydantic defaults into Hydra's ConfigStore as `schema/<group>/<name>`, and the runner
    and logging defaults as `schema/<group>/base`. conf/config.yaml merges the node of the chosen option under the
    option's YAML (`optional schema/<group>@<group>: ${<group>}`), so a YAML holds only what differs from the
    class's defaults, while `group.key=value` still overrides every key and `--cfg job` shows them all. The
    pydantic class stays the one place a default is written."""
    from hydra.core.config_store import ConfigStore

    from . import registry
    from .config import LoggingCfg, RunnerCfg
    cs = ConfigStore.instance()
    nodes = [(group, name, e.config) for group in registry.GROUPS for name, e in registry.builtins(group).items()]
    for group, name, model in nodes + [("runner", "base", RunnerCfg), ("logging", "base", LoggingCfg)]:
        _store_once(cs, f"{SCHEMA_GROUP}/{group}", name, default_node(model))


_STORED: dict[tuple[str, str], tuple[dict, object]] = {}  # (group, name) -> (the defaults, the ConfigStore entry)


def _store_once(cs, group: str, name: str, node: dict) -> None:
    """`cs.store(group, name, node)` unless the store still holds the entry this process stored there for the same
    defaults (`rlc run` registers them for its check and again where runner.task is imported; each store is an
    OmegaConf conversion, about 18 ms for all of them)."""
    kept = _STORED.get((group, name))
    if kept is not None and kept[0] == node and _entry(cs, group, name) is kept[1]:
        return
    cs.store(group=group, name=name, node=node)
    _STORED[(group, name)] = (node, _entry(cs, group, name))


def _entry(cs, group: str, name: str):
    """The ConfigStore's entry `group/name`, or None."""
    node = cs.repo
    for part in group.split("/"):
        node = node.get(part) if isinstance(node, dict) else None
    return node.get(f"{name}.yaml") if isinstance(node, dict) else None


# ---------------------------------------------------------------------------------------------- what is installed
def leaves(node, prefix: str = ""):
    """(dotted key, value) for every scalar of a nested config; a list's items under the list's own key."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from leaves(v, f"{prefix}{k}.")
    elif isinstance(node, (list, tuple)):
        for v in node:
            yield from leaves(v, prefix)
    else:
        yield prefix[:-1], node


def looks_importable(value) -> bool:
    """A string that `core.schema.load_target` would try to import (`pkg.module.Name` or `pkg.module:Name`)."""
    if not isinstance(value, str) or not value or any(c.isspace() for c in value):
        return False
    mod, _, attr = value.replace(":", ".").rpartition(".")
    return bool(mod) and bool(attr)


def _package(base: Path, f: Path, text: str) -> str:
    """The dotted package a config file's keys land in: its group path, or its `# @package` header."""
    rel = f.relative_to(base).with_suffix("")
    group = ".".join(rel.parts[:-1])
    for line in text.splitlines()[:5]:
        if line.startswith("# @package"):
            pkg = line.split("@package", 1)[1].strip()
            return "" if pkg == "_global_" else pkg.replace("_group_", group)
    return group


def installed_names() -> tuple[dict[str, set[str]], set[str]]:
    """What this installation itself names, from its files alone: ({dotted key: every string its config files
    (conf/ and the plugin directories) or its registry's defaults give that key}, {every `_target_` they name and
    every built-in class's dotted path}). `rlc resume` lets a received run name code to import or a directory
    outside the run only from these (cli/resume.py's _untrusted_config, docs/outputs.md)."""
    import yaml

    from . import registry
    from .config import LoggingCfg, RunnerCfg
    values: dict[str, set[str]] = {}

    def add(prefix: str, node) -> None:
        for k, v in leaves(node, prefix):
            if isinstance(v, str):
                values.setdefault(k, set()).add(v)
    for base in [conf_dir(), *(d for _, d in plugin_dirs())]:
        for f in sorted(base.rglob("*.yaml")):
            try:
                text = f.read_text()
                data = yaml.safe_load(text)
            except (OSError, ValueError, yaml.YAMLError):
                continue
            if isinstance(data, dict):
                data.pop("defaults", None)
                pkg = _package(base, f, text)
                add(f"{pkg}." if pkg else "", data)
    targets = {v for k, vs in values.items() if k == "_target_" or k.endswith("._target_") for v in vs}
    for group in registry.GROUPS:
        for e in registry.builtins(group).values():
            add(f"{group}.", default_node(e.config))
            targets.add(f"{e.cls.__module__}.{e.cls.__qualname__}")
    for group, model in (("runner", RunnerCfg), ("logging", LoggingCfg)):
        add(f"{group}.", default_node(model))
    return values, targets


def installed_searchpath() -> set[str]:
    """The `hydra.searchpath` entries this installation adds itself (its plugin directories)."""
    return {f"file://{d}" for _, d in plugin_dirs()}
