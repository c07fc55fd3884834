"""Issue 29 item 2: the rules between plants, scenarios, uncertainty models and controllers are declared by the
classes they concern (core.contracts: ScenarioEffects, PlantSpec.parameter / paired_only / reset, ControllerSpec
.pairs_with / reset, UncertaintySpec, a scenario Config's `refusal`) and read by the run config's checks, never written
as lists of built-in names: the answers of every built-in scenario, a plant that reads only those answers, and each
rule followed when a spec changes (the rule moves with the declaration)."""

from __future__ import annotations

import ast
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hydra.errors import ConfigCompositionException

from rlc_cli import registry
from rlc_cli.config import ConfigError
from rlc_cli.core.contracts import NO_EFFECTS, ScenarioEffects
from rlc_cli.plants.quadrotor_altitude import QuadrotorAltitude, QuadrotorAltitudeCfg
from rlc_cli.plants.quadrotor_direct import QuadrotorCfg, direct_kind
from rlc_cli.scenarios.base import Scenario


def _scenario(name: str, **kw):
    return registry.entry("scenario", name).config(name=name, **kw)


@pytest.mark.parametrize("name, kw, want", [
    ("none", {}, NO_EFFECTS),
    ("mass_drop", {}, NO_EFFECTS),  # no release: nothing changes
    ("mass_drop", {"at": 3.0, "package_mass": 0.004}, ScenarioEffects(mass_loss=0.004)),
    ("rotor_failure", {"rotor": 3, "eps_prior_min": 0.5, "efficiency": 0.6},
     ScenarioEffects(rotors="one", rotor=3, eps_prior_min=0.5, mass_known=True)),
    ("power_loss", {"mass_known": False}, ScenarioEffects(rotors="all", eps_prior_min=0.6, mass_known=False)),
    ("wind", {}, ScenarioEffects(wind="parameter", wind_default=(0.01, 0.005), wind_accel_prior=0.5,
                                 manoeuvre=(0.2, 0.4))),
    ("wind", {"manoeuvre": "hover", "force": (0.02, 0.0, -0.01)},
     ScenarioEffects(wind="parameter", wind_force=(0.02, 0.0, -0.01), wind_default=(0.01, 0.005),
                     wind_accel_prior=0.5)),
    ("wind", {"mode": "disturbance", "gust": 0.3}, ScenarioEffects(wind="disturbance", wind_default=(0.01, 0.005),
                                                                   gust=0.3)),
])
def test_every_builtin_scenario_answers_its_effects(name, kw, want):
    cfg = _scenario(name, **kw)
    assert cfg.effects() == want
    assert Scenario(cfg).effects == want  # the built scenario carries the same record


def test_the_wind_vector_is_the_configured_force_or_the_default_with_the_plants_vertical_part():
    fx = _scenario("wind").effects()
    assert fx.wind_vector(-0.01).tolist() == [0.01, 0.005, -0.01]
    assert _scenario("wind", force=(0.1, 0.2, 0.3)).effects().wind_vector(-0.01).tolist() == [0.1, 0.2, 0.3]


def test_a_plant_reads_the_effects_not_the_scenario_name():
    """A scenario of a name no plant knows, whose effects are a power loss to 0.5 with the mass known, gives the
    altitude plant the power-loss prior eps/m in [0.5/m, 1/m]; a one-rotor failure (3 + 0.5)/4 / m; the wind in
    parameter mode appends |wind_az| <= accel_prior and makes th*(0) carry fz/m."""
    pc = QuadrotorAltitudeCfg(name="quadrotor_altitude")
    m = pc.mass
    lo, hi = pc.default_prior(ScenarioEffects(rotors="all", eps_prior_min=0.5, mass_known=True))
    assert np.allclose(lo, [0.5 / m]) and np.allclose(hi, [1.0 / m])
    lo, hi = pc.default_prior(ScenarioEffects(rotors="one", eps_prior_min=0.5, mass_known=True))
    assert np.allclose(lo, [(3 + 0.5) / 4 / m]) and np.allclose(hi, [1.0 / m])
    lo, hi = pc.default_prior(ScenarioEffects(rotors="all", eps_prior_min=0.5, mass_known=False))
    assert np.allclose(lo, [0.5 / pc.mass_prior[1]]) and np.allclose(hi, [1.0 / pc.mass_prior[0]])
    fx = ScenarioEffects(wind="parameter", wind_force=(0.0, 0.0, 0.0064), wind_accel_prior=0.7)
    lo, hi = pc.default_prior(fx)
    assert np.allclose(lo[1:], [-0.7]) and np.allclose(hi[1:], [0.7]) and pc.n_params(fx) == 2
    assert np.allclose(pc.theta_true0(fx), [1 / m, 0.0064 / m])
    assert pc.n_params(NO_EFFECTS) == 1

    class Brownout(Scenario):  # a scenario module the plant has never heard of
        name = "brownout"

        def __init__(self):
            self.cfg, self.effects = None, ScenarioEffects(rotors="all", eps_prior_min=0.5, mass_known=True)

        def efficiencies(self, t):
            return np.full(4, 0.8)

    plant = QuadrotorAltitude(pc, Brownout())
    assert np.allclose(plant.problem().theta_lo, [0.5 / m]) and plant.param_names == ("eps_over_mass",)
    assert np.allclose(plant.theta_true(1.0), [0.8 / m])


@pytest.mark.parametrize("fx, kind, p", [
    (NO_EFFECTS, "mass", 1), (ScenarioEffects(wind="disturbance", gust=0.5), "mass", 1),
    (ScenarioEffects(wind="parameter", wind_accel_prior=0.5), "wind", 3),
    (ScenarioEffects(rotors="one", rotor=1), "rotor_failure", 1), (ScenarioEffects(rotors="all"), "power_loss", 2)])
def test_the_direct_models_parameterisation_follows_the_effects(fx, kind, p):
    assert direct_kind(fx) == kind and QuadrotorCfg(name="quadrotor").n_params(fx) == p


def _refused(rc_factory, *overrides) -> str:
    """The message of a refused composition: Hydra's for a key the group's schema lacks, else the validation's."""
    with pytest.raises((ConfigError, ConfigCompositionException)) as e:
        rc_factory(*overrides)
    return str(e.value)


@pytest.mark.parametrize("overrides, message", [
    (["plant=linear", "scenario=wind"], "scenario: wind changes a quadrotor (rotors, wind); the linear plant has none"),
    (["plant=linear", "scenario.at=3"], "scenario.at: mass_drop releases a package; the linear plant has no mass"),
    (["plant=cart_pendulum", "controller=raeilc"], "uncertainty: raeilc needs uncertainty=partitioned (got "
                                                   "set_membership)"),  # ControllerSpec.pairs_with
    (["plant=cart_pendulum"], "uncertainty: uncertainty=set_membership is for a plant with a constant parameter (a "
                              "set Theta_0); the cart_pendulum plant has a state-dependent parameter (learned per "
                              "partition) (use uncertainty=partitioned)"),
    (["plant=brake", "uncertainty=periodic"], "controller: the brake plant is control-affine with a periodic "
                                              "parameter; use controller=raempc or rempc (got lambda_tube)"),
    (["+experiment=raeilc_cartpole", "runner.reset=continuous"],
     "runner.reset: the cart_pendulum plant restarts every iteration from x_0 (use runner.reset=reset)"),
    (["+experiment=raempc_brake", "runner.reset=reset"],
     "runner.reset: raempc runs one continuous trajectory (iterations are P-step cycles) (use "
     "runner.reset=continuous)"),
    (["+experiment=sqp_ilc_msd", "runner.steps=10"],
     "runner.steps: one trial has plant.n_samples=80 samples (got 10)"),
    (["+experiment=raempc_brake", "uncertainty.radius=0.1"], "uncertainty.radius: B("),
    (["scenario.at=1", "scenario.package_mass=0.04"], "scenario.package_mass: the package (0.04 kg) must be lighter"),
])
def test_the_declared_rules_refuse_with_the_field_named(rc_factory, overrides, message):
    assert message in _refused(rc_factory, *overrides)


def test_the_experiments_of_the_learning_chapters_validate(rc_factory):
    for exp in ("raeilc_cartpole", "raempc_brake", "sqp_ilc_msd"):
        rc_factory(f"+experiment={exp}")


def _respec(monkeypatch, group: str, name: str, **changes):
    entries = registry.builtins(group)
    e = entries[name]
    monkeypatch.setitem(entries, name, replace(e, spec=replace(e.spec, **changes)))


def test_a_rule_moves_with_its_declaration(rc_factory, monkeypatch):
    """Each refusal above comes from a spec: changing the spec (not the checks) changes the outcome."""
    _respec(monkeypatch, "plant", "brake", paired_only="")  # the brake no longer reserved for its own methods
    rc_factory("plant=brake", "uncertainty=periodic", "controller=nominal_mpc", "scenario=none")
    _respec(monkeypatch, "controller", "raempc", reset=None)
    rc_factory("+experiment=raempc_brake", "runner.reset=reset")
    _respec(monkeypatch, "uncertainty", "periodic", parameter="constant")  # now it claims a constant parameter
    msg = _refused(rc_factory, "+experiment=raempc_brake")
    assert "uncertainty: uncertainty=periodic is for a plant with a constant parameter" in msg
    _respec(monkeypatch, "plant", "linear", vehicle="quadrotor")  # a linear "vehicle" may fly the wind
    rc_factory("plant=linear", "scenario=wind")
    _respec(monkeypatch, "plant", "mass_spring_damper", offers=frozenset({"stage_cost", "duration"}))
    rc_factory("+experiment=sqp_ilc_msd", "runner.steps=10")  # its own check_run, undeclared, is not called


def _name_literal_comparisons(root: Path) -> list[str]:
    """`x.name == "lambda_tube"`, `cfg.name in ("a", "b")`, ...: a comparison of a `.name` with string literals."""
    def literal(node) -> bool:
        if isinstance(node, ast.Constant):
            return isinstance(node.value, str)
        return isinstance(node, (ast.Tuple, ast.List, ast.Set)) and bool(node.elts) and all(
            isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts)
    out = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if rel.startswith("cli/"):  # the command line names its commands and options
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Compare):
                sides = [node.left, *node.comparators]
                if any(isinstance(s, ast.Attribute) and s.attr == "name" for s in sides) and any(map(literal, sides)):
                    out.append(f"{rel}:{node.lineno}")
    return out


def test_no_rule_is_written_as_a_name_list():
    """Outside the command line, no module compares a `.name` with built-in names (issue 29: 38 such comparisons
    when it was filed, 23 at the start of this work): a rule is declared by the class it concerns."""
    root = Path(__file__).resolve().parents[1] / "rlc_cli"
    assert _name_literal_comparisons(root) == []
    probe = Path(__file__).with_name("_probe_pkg")  # the check itself finds one
    try:
        probe.mkdir()
        (probe / "m.py").write_text('def f(cfg):\n    return cfg.name in ("lambda_tube", "robust_tube")\n')
        assert _name_literal_comparisons(probe) == ["m.py:2"]
    finally:
        shutil.rmtree(probe, ignore_errors=True)


@pytest.mark.parametrize("overrides, field", [
    (["controller=lambda_tube", "controller.cost=minmax"], "controller.cost"),  # the flexible tube's option
    (["controller=lambda_tube", "+controller.cost=minmax"], "controller.cost"),  # appended: the Config refuses it
    (["controller=lambda_tube", "controller.form=dual"], "controller.form"),  # the homothetic tube's
    (["controller=flexible_tube", "controller.qp_form=condensed"], "controller.qp_form"),  # the lambda tube's
    (["controller=homothetic_tube", "controller.hover_input=relinearised"], "controller.hover_input"),
    (["controller=flexible_tube", "controller.beta=offline"], "controller.beta"),  # EHT's
    (["controller=robust_tube", "controller.adapt=true"], "controller.adapt"),
    (["controller=lambda_tube", "controller.lam=0.5", "controller.sdp_rate=0.6"], "controller.sdp_rate"),  # shared
])
def test_each_tube_method_has_its_own_options_over_the_shared_design_settings(rc_factory, overrides, field):
    assert field in _refused(rc_factory, *overrides)


def test_the_tube_configs_share_the_design_settings_and_no_base_names_a_method():
    from rlc_cli.core.schema import TubeDesignCfg
    tubes = registry.names("controller", lambda e: e.spec.offline_design == "tube")
    assert tubes == {"lambda_tube", "robust_tube", "homothetic_tube", "efficient_homothetic", "flexible_tube"}
    design = {"lam", "sdp_rate", "max_facets", "design", "block_pole", "block_shares"}  # what runner/design.py reads
    for name in tubes:
        cfg = registry.entry("controller", name).config
        assert issubclass(cfg, TubeDesignCfg) and design <= set(cfg.model_fields)
    own = {n: set(registry.entry("controller", n).config.model_fields) - set(TubeDesignCfg.model_fields)
           for n in tubes}
    assert own["lambda_tube"] == {"hover_input", "qp_form"}
    assert own["homothetic_tube"] == {"hover_input", "qp_form", "form", "backend"}
    assert own["efficient_homothetic"] == {"hover_input", "qp_form", "beta", "reading", "backend",
                                           "unconstrained_first"}
    assert own["flexible_tube"] == {"hover_input", "qp_form", "cost", "backend"}
