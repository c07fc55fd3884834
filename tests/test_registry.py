"""Unit tests of rlc_cli/registry.py: which classes of a group's package are built-ins (`_declares`), their entries
and specs, the module order, the refusal of two built-ins of one name, `names`, `entry` and `all_names`.

The packages read here are written to tmp_path and put in `registry.GROUPS` under group names of their own, so the
built-ins the suite reads (cached by group) are never touched. Every real built-in against its spec:
tests/test_declared_capabilities.py."""
import textwrap

import pytest
from pydantic import BaseModel

from rlc_cli import registry
from rlc_cli.core import contracts as C

# The fake groups' Configs subclass `Cfg` (module _cfg of each package), a pydantic model that also gives the two
# answers of a scenario's Config (scenarios/base.py ScenarioCfg): built-ins whichever group's rules apply to them.
_CFG = """
from pydantic import BaseModel


class Cfg(BaseModel):
    def effects(self):
        return None

    def refusal(self, plant, vehicle):
        return None
"""

_MODULES = {
    "b_second": '''
        from ._cfg import Cfg
        from .a_first import Alpha  # imported, not declared here: listed once, under a_first


        class Zeta:
            name = "zeta"

            class Config(Cfg):
                gain: float = 2.0


        class Helper:  # no Config: no built-in
            name = "helper"
        ''',
    "a_first": '''
        from ._cfg import Cfg


        class Alpha:
            name = "alpha"

            class Config(Cfg):
                pass


        class Beta(Alpha):  # inherits Alpha's Config and name, declares neither: no built-in
            pass


        class Gamma:
            name = "gamma"

            class Config(Cfg):
                pass
        ''',
}


def _declaring(cls: str, name) -> str:
    return f"from ._cfg import Cfg\n\n\nclass {cls}:\n    name = {name!r}\n\n    class Config(Cfg):\n        pass\n"


def _package(tmp_path, monkeypatch, group: str, modules: dict[str, str]) -> str:
    """A package of `modules` under tmp_path, registered as the config group `group`; returns its name."""
    pkg = f"reg_{group}"
    root = tmp_path / pkg
    root.mkdir()
    (root / "__init__.py").write_text("")
    (root / "_cfg.py").write_text(_CFG)
    for mod, src in modules.items():
        (root / f"{mod}.py").write_text(textwrap.dedent(src))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(registry.GROUPS, group, pkg)
    return pkg


def test_a_builtin_is_a_class_declaring_its_own_config_and_name_listed_in_module_order(tmp_path, monkeypatch):
    pkg = _package(tmp_path, monkeypatch, "t_order", _MODULES)
    found = registry.builtins("t_order")
    assert list(found) == ["alpha", "gamma", "zeta"]  # a_first before b_second, then the order of definition
    z = found["zeta"]
    assert (z.group, z.name, z.cls.__module__, z.config.__name__) == ("t_order", "zeta", f"{pkg}.b_second", "Config")
    assert z.config().gain == 2.0
    assert registry.entry("t_order", "gamma").cls.__name__ == "Gamma"
    with pytest.raises(KeyError):
        registry.entry("t_order", "helper")
    assert registry.builtins("t_order") is found  # read once per group


def test_names_filters_the_entries(tmp_path, monkeypatch):
    _package(tmp_path, monkeypatch, "t_names", _MODULES)
    assert registry.names("t_names", lambda e: e.name < "h") == {"alpha", "gamma"}
    assert registry.names("t_names", lambda e: e.cls.__module__.endswith("b_second")) == {"zeta"}


def test_all_names_is_the_union_over_the_groups(tmp_path, monkeypatch):
    _package(tmp_path, monkeypatch, "t_all", _MODULES)
    one = {"t_all": registry.GROUPS["t_all"]}
    monkeypatch.setattr(registry, "GROUPS", one)
    assert registry.all_names() == {"alpha", "gamma", "zeta"}


def test_two_builtins_of_one_name_are_refused_naming_both(tmp_path, monkeypatch):
    _package(tmp_path, monkeypatch, "t_dup", {"one": _declaring("First", "twin"), "two": _declaring("Second", "twin")})
    with pytest.raises(RuntimeError, match=r"two built-in t_dups are named 'twin': <class 'reg_t_dup.one.First'> and "
                                           r"<class 'reg_t_dup.two.Second'>"):
        registry.builtins("t_dup")


def test_a_config_without_a_string_name_is_named(tmp_path, monkeypatch):
    _package(tmp_path, monkeypatch, "t_noname", {"m": _declaring("Nameless", 3)})
    with pytest.raises(RuntimeError, match=r"Nameless \(reg_t_noname.m\) declares a Config but no string name beside"):
        registry.builtins("t_noname")


def test_a_config_that_is_no_pydantic_model_is_no_builtin():
    class Plain:
        name = "plain"

        class Config:  # e.g. an old-style settings holder
            pass
    assert not registry._declares(Plain, __name__)

    class Model:
        name = "model"

        class Config(BaseModel):
            pass
    assert registry._declares(Model, __name__) and not registry._declares(Model, "elsewhere")  # another module's


def _plant_cfg():
    class Cfg(BaseModel):
        def n_params(self, *a): ...

        def theta_true0(self, *a): ...

        def default_prior(self, *a): ...

        def sizes(self): ...
    return Cfg


def test_plant_and_controller_entries_carry_the_spec_their_class_declares():
    class P:
        name, Config = "p", _plant_cfg()
        spec = C.PlantSpec(offers={"pose"})

    class Ctl:
        name = "c"

        class Config(BaseModel):
            pass
        spec = C.ControllerSpec(offers={"fallback"}, multi_trial=True)

    class Bare:
        name, Config = "bare", _plant_cfg()
    assert registry._entry("plant", P).spec is P.spec
    assert registry._entry("controller", Ctl).spec is Ctl.spec
    assert registry._entry("plant", Bare).spec == C.PlantSpec()  # no spec: no optional capability
    assert registry._entry("controller", Bare).spec == C.ControllerSpec()


def test_a_plant_config_missing_one_method_is_named_and_only_it():
    class Cfg(BaseModel):
        def n_params(self, *a): ...

        def theta_true0(self, *a): ...

        def default_prior(self, *a): ...

    class P:
        name, Config = "halfcfg", Cfg
    with pytest.raises(RuntimeError, match=r"plant 'halfcfg': its Config Cfg has no sizes\(\) "
                                           r"\(core.contracts.PlantConfig\)$"):
        registry._entry("plant", P)
    registry._entry("controller", P)  # a controller's Config answers nothing of the kind


@pytest.mark.parametrize("group", sorted(registry.GROUPS))
def test_every_builtin_is_its_class_name_and_config(group):
    found = registry.builtins(group)
    assert found, group
    for n, e in found.items():
        assert (e.group, e.name, e.config) == (group, n, e.cls.Config)
        assert e.cls.__module__.startswith(registry.GROUPS[group] + ".")
        if group in ("plant", "controller"):
            assert isinstance(e.spec, C.PlantSpec if group == "plant" else C.ControllerSpec), n
