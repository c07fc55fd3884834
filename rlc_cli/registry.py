"""The built-in plants, controllers, uncertainty models and scenarios, found in their modules.

A built-in is a class in a module of `rlc_cli.plants`, `rlc_cli.controllers`, `rlc_cli.uncertainty` or
`rlc_cli.scenarios` that declares a string `name` and a pydantic `Config` (the same two attributes a plugin class
named by `_target_` declares), and a plant or controller its spec (`core.contracts.PlantSpec`/`ControllerSpec`,
an uncertainty model its UncertaintySpec, read here once; a scenario's Config answers core.contracts.ScenarioConfig).
Adding one is its module and its YAML in conf/<group>/ (docs/extending.md): the config
unions of `rlc_cli.config`, the runner's builders and the tube-method sets are all derived from this registry.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass
from functools import cache
from typing import Callable

from pydantic import BaseModel

from .core.contracts import (ControllerSpec, PlantConfig, PlantSpec, ScenarioConfig, UncertaintySpec, controller_spec,
                             missing_methods, plant_spec, uncertainty_spec)

GROUPS = {"plant": "rlc_cli.plants", "controller": "rlc_cli.controllers", "uncertainty": "rlc_cli.uncertainty",
          "scenario": "rlc_cli.scenarios"}


@dataclass(frozen=True)
class Entry:
    group: str
    name: str
    cls: type
    config: type[BaseModel]
    spec: PlantSpec | ControllerSpec | UncertaintySpec | None = None  # what the class declares (core.contracts)


def _declares(obj, module: str) -> bool:
    """A class of `module` that declares its own pydantic `Config` (in its body) and a string `name`."""
    if not (isinstance(obj, type) and obj.__module__ == module and "Config" in vars(obj)):
        return False
    if not (isinstance(obj.Config, type) and issubclass(obj.Config, BaseModel)):
        return False
    if not isinstance(vars(obj).get("name"), str):
        raise RuntimeError(f"{obj.__qualname__} ({module}) declares a Config but no string name beside it")
    return True


def _entry(group: str, cls: type) -> Entry:
    """The registry's entry of a built-in class, with its spec; a plant whose Config does not answer what the run
    config asks of it before the plant is built (`core.contracts.PlantConfig`) is named here."""
    spec = None
    if group == "plant":
        spec = plant_spec(cls)
        missing = missing_methods(cls.Config, PlantConfig)
        if missing:
            raise RuntimeError(f"plant {cls.name!r}: its Config {cls.Config.__name__} has no {', '.join(missing)} "
                               "(core.contracts.PlantConfig)")
    elif group == "controller":
        spec = controller_spec(cls)
    elif group == "uncertainty":
        spec = uncertainty_spec(cls)
    else:
        missing = missing_methods(cls.Config, ScenarioConfig)
        if missing:
            raise RuntimeError(f"scenario {cls.name!r}: its Config {cls.Config.__name__} has no {', '.join(missing)} "
                               "(core.contracts.ScenarioConfig; subclass scenarios.base.ScenarioCfg)")
    return Entry(group, cls.name, cls, cls.Config, spec)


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
                out[obj.name] = _entry(group, obj)
    return out


def entry(group: str, name: str) -> Entry:
    return builtins(group)[name]


def names(group: str, where: Callable[[Entry], bool]) -> set[str]:
    """Names of a group's built-ins whose entry satisfies `where` (e.g. `lambda e: e.spec.offline_design == "tube"`)."""
    return {n for n, e in builtins(group).items() if where(e)}


def all_names() -> set[str]:
    return {n for g in GROUPS for n in builtins(g)}
