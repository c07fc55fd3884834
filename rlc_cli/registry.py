"""The built-in plants, controllers, uncertainty models and scenarios, found in their modules.

A built-in is a class in a module of `rlc_cli.plants`, `rlc_cli.controllers`, `rlc_cli.uncertainty` or
`rlc_cli.scenarios` that declares a string `name` and a pydantic `Config` (the same two attributes a plugin class
named by `_target_` declares). Adding one is its module and its YAML in conf/<group>/ (docs/extending.md): the config
unions of `rlc_cli.config`, the runner's builders and the tube-method sets are all derived from this registry.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass
from functools import cache

from pydantic import BaseModel

GROUPS = {"plant": "rlc_cli.plants", "controller": "rlc_cli.controllers", "uncertainty": "rlc_cli.uncertainty",
          "scenario": "rlc_cli.scenarios"}


@dataclass(frozen=True)
class Entry:
    group: str
    name: str
    cls: type
    config: type[BaseModel]


def _declares(obj, module: str) -> bool:
    return (isinstance(obj, type) and obj.__module__ == module and isinstance(getattr(obj, "name", None), str)
            and isinstance(getattr(obj, "Config", None), type) and issubclass(obj.Config, BaseModel)
            and "Config" in vars(obj))


@cache
def builtins(group: str) -> dict[str, Entry]:
    """name -> Entry for every built-in of a config group, in module order."""
    pkg = importlib.import_module(GROUPS[group])
    out: dict[str, Entry] = {}
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        mod = importlib.import_module(f"{pkg.__name__}.{info.name}")
        for obj in vars(mod).values():
            if _declares(obj, mod.__name__):
                if obj.name in out:
                    raise RuntimeError(f"two built-in {group}s are named {obj.name!r}: {out[obj.name].cls} and {obj}")
                out[obj.name] = Entry(group, obj.name, obj, obj.Config)
    return out


def entry(group: str, name: str) -> Entry:
    return builtins(group)[name]


def names(group: str, **where) -> set[str]:
    """Names of a group's built-ins whose class attributes match `where` (e.g. offline_design="tube")."""
    return {n for n, e in builtins(group).items()
            if all(getattr(e.cls, k, None) == v for k, v in where.items())}


def all_names() -> set[str]:
    return {n for g in GROUPS for n in builtins(g)}
