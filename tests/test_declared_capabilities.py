"""Declared, not probed (issue 29 item 1): what the runner reads of a plant or controller is what its class declares
(`spec = PlantSpec(...)` / `ControllerSpec(...)`, core.contracts; docs/extending.md 0 and 4), checked once at build
time both ways, and a plant or controller missing a required method is refused naming it (exit 2).

The AST check: no `getattr`/`hasattr` with a literal attribute name in rlc_cli/runner/, rlc_cli/config.py or
rlc_cli/registry.py except the few below, none of which reads a capability or a spec."""
import ast
import textwrap
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rlc_cli import registry
from rlc_cli.core import contracts as C

PKG = Path(__file__).resolve().parents[1] / "rlc_cli"
SCANNED = sorted((PKG / "runner").glob("*.py")) + [PKG / "config.py", PKG / "registry.py"]

# (file, attribute) -> why it is no capability probe
ALLOWED = {
    ("config.py", "Config"): "a plugin class's optional pydantic settings model (docs/extending.md 3.2)",
    ("runner/design.py", "Q"): "a pydantic field of the MPC configs, or a plugin's own weights setting (its yaml)",
    ("runner/design.py", "R"): "a pydantic field of the MPC configs, or a plugin's own weights setting (its yaml)",
    ("runner/design.py", "design"): "a pydantic field of the tube configs (a plugin's own settings may lack it)",
    ("runner/build.py", "reference"): "a pydantic field: the altitude plants' set-point schedule (plant.reference)",
    ("runner/progress.py", "isatty"): "a text stream's own method (io), not a plant's or a controller's",
    ("runner/task.py", "_executor"): "joblib's loky executor, present once one was started",
}


def _literal_probes(files=SCANNED, root=PKG):
    """(file, attribute, line) of every getattr/hasattr call with a string literal attribute name."""
    for path in files:
        rel = path.relative_to(root).as_posix()
        for node in ast.walk(ast.parse(path.read_text(), rel)):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and \
                    node.func.id in ("getattr", "hasattr") and len(node.args) >= 2 and \
                    isinstance(node.args[1], ast.Constant) and isinstance(node.args[1].value, str):
                yield rel, node.args[1].value, node.lineno


def test_no_literal_probes_outside_the_allowlist():
    found = list(_literal_probes())
    bad = [f"{f}:{line} probes {a!r}" for f, a, line in found if (f, a) not in ALLOWED]
    assert not bad, "declare it in the class's spec (core.contracts) instead:\n" + "\n".join(bad)
    stale = sorted(set(ALLOWED) - {(f, a) for f, a, _ in found})
    assert not stale, f"allowlist entries no longer used: {stale}"


def test_the_check_finds_a_probe(tmp_path):
    src = tmp_path / "runner" / "x.py"
    src.parent.mkdir()
    src.write_text("def f(p, a):\n    return getattr(p, 'pose', None), hasattr(p, 'scene'), getattr(p, a)\n")
    assert [(f, a) for f, a, _ in _literal_probes([src], tmp_path)] == [("runner/x.py", "pose"),
                                                                         ("runner/x.py", "scene")]


@pytest.mark.parametrize("group", ["plant", "controller"])
def test_every_builtin_class_matches_its_spec(group):
    for name, e in registry.builtins(group).items():
        assert isinstance(e.spec, C.PlantSpec if group == "plant" else C.ControllerSpec), name
        assert C.spec_errors(e.cls, e.spec) == [], name


@pytest.mark.parametrize("overrides", [
    ["scenario=none"], ["plant=quadrotor_decoupled", "scenario=wind"], ["plant=quadrotor", "scenario=wind"],
    ["plant=linear", "scenario=none"], ["+experiment=raeilc_cartpole"], ["+experiment=raempc_brake"],
    ["+experiment=sqp_ilc_msd"]])
def test_every_builtin_plant_built_matches_its_spec(overrides):
    from rlc_cli.compose import compose_config
    from rlc_cli.runner import build_plant
    plant, _ = build_plant(compose_config(overrides))  # build_plant checks it; checked here once more
    assert C.spec_errors(plant, C.plant_spec(type(plant))) == []


def test_a_spec_names_known_capabilities_only():
    with pytest.raises(TypeError, match=r"unknown capabilities \['poses'\]"):
        C.PlantSpec(offers={"poses"})
    with pytest.raises(TypeError, match=r"unknown capabilities \['set_ref'\]"):
        C.ControllerSpec(offers={"set_ref"})


def test_a_spec_of_the_wrong_kind_is_named():
    class P:
        spec = C.ControllerSpec()
    with pytest.raises(TypeError, match=r"P.spec is a ControllerSpec, not a PlantSpec"):
        C.plant_spec(P)
    assert C.controller_spec(object) == C.ControllerSpec()  # no spec: no optional capability


def test_an_instance_is_checked_for_its_data_members():
    class Tube:  # declares the tube report but sets no N or tube_rows when built
        spec = C.ControllerSpec(offers={"tube_rows"})

        def reset(self, x0, iteration): ...

        def step(self, k, x): ...

        def end_iteration(self, trace): ...
    assert C.spec_errors(Tube, Tube.spec) == []  # a class: its data members are set when it is built
    assert C.spec_errors(Tube(), Tube.spec) == [
        "Tube declares 'tube_rows' in its spec but has no N, tube_rows (core.contracts.TubeReporting)"]


def test_a_builtin_plant_config_without_the_plant_config_methods_is_named():
    from pydantic import BaseModel

    class BareCfg(BaseModel):
        name: str = "bare"

    class Bare:
        name, Config = "bare", BareCfg
    with pytest.raises(RuntimeError, match=r"plant 'bare': its Config BareCfg has no n_params\(effects\), "
                                           r"theta_true0\(effects\), default_prior\(effects\), sizes\(\) "
                                           r"\(core.contracts.PlantConfig\)"):
        registry._entry("plant", Bare)


PLANTS = '''
import numpy as np
from rlc_cli.core.contracts import PlantSpec


class Base:
    def __init__(self, settings, scenario):
        pass

    def problem(self): ...

    def initial_state(self): ...

    def theta_true(self, t):
        return np.zeros(1)

    def saturate(self, u): ...


class NoSimulate(Base):
    pass


class UndeclaredPose(Base):
    def simulate(self, x, u, t, rng): ...

    def pose(self, x): ...


class DeclaredMeasure(Base):
    spec = PlantSpec(offers={"measure"})

    def simulate(self, x, u, t, rng): ...
'''

CONTROLLERS = '''
from rlc_cli.core.contracts import ControllerSpec


class NoReset:
    def __init__(self, problem, settings):
        pass

    def step(self, k, x): ...

    def end_iteration(self, trace): ...


class UndeclaredFallback(NoReset):
    def reset(self, x0, iteration): ...

    def fallback(self, k, x): ...


class DeclaredReference(NoReset):
    spec = ControllerSpec(offers={"set_reference"})

    def reset(self, x0, iteration): ...
'''


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    """A plugin package: the plants and controllers above, each a yaml option under my/."""
    pkg = tmp_path / "spec_pkg"
    (pkg / "conf" / "plant" / "my").mkdir(parents=True)
    (pkg / "conf" / "controller" / "my").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "plants.py").write_text(textwrap.dedent(PLANTS))
    (pkg / "ctls.py").write_text(textwrap.dedent(CONTROLLERS))
    for group, mod, names in (("plant", "plants", ("NoSimulate", "UndeclaredPose", "DeclaredMeasure")),
                              ("controller", "ctls", ("NoReset", "UndeclaredFallback", "DeclaredReference"))):
        for n in names:
            (pkg / "conf" / group / "my" / f"{n.lower()}.yaml").write_text(
                f"_target_: spec_pkg.{mod}.{n}\nname: {n.lower()}\n")
    monkeypatch.setenv("RLC_CONFIG_PATH", str(pkg / "conf"))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _run(*args):
    from rlc_cli.cli import app
    return CliRunner().invoke(app, ["run", "runner.steps=2", "logging.rerun=false", "runner.progress=never", *args])


@pytest.mark.parametrize("args, message", [
    (["plant=my/nosimulate"],
     "rlc: invalid config:\n  plant: NoSimulate has no simulate(x, u, t, rng) (core.contracts.Plant)"),
    (["plant=my/undeclaredpose"],
     "  plant: UndeclaredPose has pose (core.contracts.Posed) that its spec does not declare: add 'pose' to "
     "`spec = PlantSpec(offers={...})`"),
    (["plant=my/declaredmeasure"],
     "  plant: DeclaredMeasure declares 'measure' in its spec but has no measure (core.contracts.Measured)"),
    (["scenario=none", "controller=my/noreset"],
     "rlc: invalid config:\n  controller: NoReset has no reset(x0, iteration) (core.contracts.Controller)"),
    (["scenario=none", "controller=my/undeclaredfallback"],
     "  controller: UndeclaredFallback has fallback (core.contracts.Fallback) that its spec does not declare: add "
     "'fallback' to `spec = ControllerSpec(offers={...})`"),
    (["scenario=none", "controller=my/declaredreference"],
     "  controller: DeclaredReference declares 'set_reference' in its spec but has no set_reference "
     "(core.contracts.ReferenceTracking)"),
])
def test_a_plant_or_controller_that_does_not_match_its_contract_is_refused(plugins, args, message):
    r = _run(*args)
    assert r.exit_code == 2 and message in r.output, r.output
    assert not (plugins / "runs").exists()  # refused before any run directory
