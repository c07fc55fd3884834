"""Unit tests of rlc_cli/runner/build.py: the build views (`PlantView.of`, `ControllerView.of`: what the spec
declares is what the loop and the recorders get, never what the object happens to have), `varying_reference`,
`check_declared`, `control_problem` (its NamedModel refusal, the prior box, the default weights), a plugin
controller's build (`build_controller`: checked before and after it is built) and one named preflight refusal.

The classes here are fakes: the views and checks read their specs only. Every built-in through the build:
tests/test_declared_capabilities.py; the refusals through `rlc run`: tests/test_validation.py and the issue files."""
from types import SimpleNamespace

import numpy as np
import pytest

from rlc_cli.config import ConfigError, PluginCfg
from rlc_cli.core import contracts as C
from rlc_cli.runner import build as B


class _Plant:
    """Every required method of core.contracts.Plant and no spec; its set-point stays at x_ref = (1, 0)."""

    name = "fake"

    def problem(self):
        return SimpleNamespace(x_ref=np.array([1.0, 0.0]))

    def initial_state(self): ...

    def theta_true(self, t):
        return np.array([2.0 * t])

    def saturate(self, u): ...

    def simulate(self, x, u, t, rng): ...


class _Rich(_Plant):
    """Declares a projection, a measurement, a pose, a default tube pair and a set-point schedule; has a stage cost
    and rotors it does not declare (spec_errors refuses that at build time; the view must not pick them up)."""

    spec = C.PlantSpec(offers={"project", "measure", "pose", "tube_states", "reference"})
    full_state_names = ("x", "z", "vz")
    tube_states = ["z", "vz"]
    points = np.array([[1.0, 0.0], [1.5, 0.0]])

    def project(self, x):
        return x[1:]

    def measure(self, x, rng):
        return x + 1

    def pose(self, x): ...

    def reference(self, t):
        return self.points[int(t > 1)]

    def reference_points(self):
        return self.points

    def stage_cost(self, x, u, x_prev, t):
        return 99.0

    def rotors(self, x, u): ...


class _Model:
    state_names = ("z", "vz")

    def steady_input(self, th, x_ref):
        return np.array([3.0])


# ------------------------------------------------------------------------------------------------------ PlantView
def test_a_plant_view_binds_what_the_spec_declares_and_nothing_else():
    p, mod = _Rich(), _Model()
    pv = B.PlantView.of(p, mod)
    assert pv.projected and pv.state_names == ("x", "z", "vz")  # the truth's states, not the model's
    assert pv.project(np.array([5.0, 6.0, 7.0])).tolist() == [6.0, 7.0]
    assert pv.measure(np.zeros(2), None).tolist() == [1.0, 1.0]
    assert pv.pose == p.pose and pv.reference == p.reference and pv.tube_states == ("z", "vz")
    assert pv.steady_input(None, None).tolist() == [3.0]  # the model's SteadyInput
    assert pv.stage_cost is None and pv.rotors is None  # undeclared: never read
    assert (pv.terminal_cost, pv.duration, pv.audit_sets, pv.force, pv.scene, pv.truth_visuals) == (None,) * 6


def test_a_plant_without_a_spec_has_the_models_states_and_the_identity_projection():
    model = SimpleNamespace(state_names=["z", "vz"])  # no steady_input: u_ss = 0 (control-affine)
    pv = B.PlantView.of(_Plant(), model)
    x = np.array([1.0, 2.0])
    assert not pv.projected and pv.state_names == ("z", "vz") and pv.project(x) is x
    assert pv.measure is None and pv.reference is None and pv.tube_states is None and pv.steady_input is None


def test_a_declared_schedule_that_never_leaves_x_ref_is_no_varying_reference():
    class Still(_Rich):
        points = np.array([[1.0, 0.0], [1.0, 0.0]])

    class Empty(_Rich):
        points = np.zeros((0, 2))

    class Tiny(_Rich):
        points = np.array([[1.0, 0.0], [1.0, 1e-12]])  # compared exactly: any change varies
    assert B.varying_reference(_Rich()) and B.varying_reference(Tiny())
    assert not B.varying_reference(Still()) and not B.varying_reference(Empty())
    assert B.PlantView.of(Still(), _Model()).reference is None
    undeclared = type("Undeclared", (_Plant,), {"reference": _Rich.reference, "points": _Rich.points,
                                                "reference_points": _Rich.reference_points})
    assert not B.varying_reference(undeclared())  # has a schedule its spec does not declare: not read


# ------------------------------------------------------------------------------------------------- ControllerView
class _Ctl:
    name = "c"
    spec = C.ControllerSpec(offers={"tube_rows", "extra_columns", "iteration_info", "qp_size", "fallback"},
                            multi_trial=True)
    N, tube_rows = 7, None
    extra_columns = {"gap": "/ctl/gap", 3: 4}
    qp_size = (10, 20)

    def reset(self, x0, iteration): ...

    def step(self, k, x): ...

    def end_iteration(self, trace): ...

    def iteration_info(self):
        return {"width": 0.5}

    def fallback(self, k, x): ...

    def iteration_arrays(self):  # undeclared
        return {"sets": 1}

    def set_reference(self, x_ref): ...  # undeclared


def test_a_controller_view_binds_what_the_spec_declares_and_nothing_else():
    ctl = _Ctl()
    cv = B.ControllerView.of(ctl)
    assert cv.tube_horizon == 7 and cv.multi_trial and cv.qp_size == [10, 20]
    assert cv.extra_columns == {"gap": "/ctl/gap", "3": "4"}
    assert cv.iteration_info() == {"width": 0.5} and cv.fallback == ctl.fallback
    assert cv.iteration_arrays() is None and cv.set_reference is None  # undeclared: the defaults
    assert cv.iteration_visuals is None and cv.design_info is None


def test_a_controller_without_a_spec_gets_the_defaults_and_listed_columns_their_paths():
    class Listed(_Ctl):
        spec = C.ControllerSpec(offers={"extra_columns"})
        extra_columns = ("gap", "margin")
    cv = B.ControllerView.of(Listed())
    assert cv.extra_columns == {"gap": "/controller/gap", "margin": "/controller/margin"}
    assert cv.tube_horizon is None and cv.qp_size is None and not cv.multi_trial
    bare = B.ControllerView.of(type("Bare", (), {"N": 3})())
    assert bare.extra_columns == {} and bare.iteration_info() == {} and bare.fallback is None
    assert bare.tube_horizon is None  # an N without a declared tube report is no tube horizon

    class OneString(_Ctl):
        spec = C.ControllerSpec(offers={"extra_columns"})
        extra_columns = "gap"  # not the columns g, a and p
    with pytest.raises(ConfigError, match=r"OneString.extra_columns is the string 'gap'; give a list of names"):
        B.ControllerView.of(OneString())


# -------------------------------------------------------------------------------------------------- check_declared
def test_check_declared_refuses_with_one_line_per_error_under_the_section():
    class Broken(_Plant):
        simulate = None

        def pose(self, x): ...
    B.check_declared("plant", _Plant, C.PlantSpec())  # nothing wrong: no error
    with pytest.raises(ConfigError) as e:
        B.check_declared("plant", Broken, C.PlantSpec(offers={"measure"}))
    lines = str(e.value).splitlines()
    assert lines[0] == "invalid config:" and len(lines) == 4
    assert lines[1] == "  plant: Broken has no simulate(x, u, t, rng) (core.contracts.Plant)"
    assert lines[2].startswith("  plant: Broken declares 'measure' in its spec but has no measure")
    assert lines[3].startswith("  plant: Broken has pose (core.contracts.Posed) that its spec does not declare")


# ------------------------------------------------------------------------------------------------- control_problem
class _Named:
    state_names, input_names, param_names, units = ("z", "vz"), ("a",), ("th",), {}
    n, m, p = 2, 1, 1


def _problem(model, Q=None, R=None, lo=(0.0,), hi=(5.0,)):
    return C.ControlProblem(model=model, constraints=None, theta_lo=np.array(lo), theta_hi=np.array(hi), W=None,
                            x_ref=np.zeros(2), x_bounds=(None, None), u_bounds=(None, None), Q=Q, R=R)


def _rc(name="fake", **kw):
    return SimpleNamespace(plant=SimpleNamespace(name=name), uncertainty=SimpleNamespace(), **kw)


def test_a_model_without_names_and_units_is_refused_naming_what_it_lacks():
    class Unnamed:
        state_names, input_names = ("z",), ("a",)
    plant = _Plant()
    plant.problem = lambda: _problem(Unnamed())
    with pytest.raises(TypeError, match=r"plant 'nameless': its problem\(\).model \(Unnamed\) does not declare "
                                        r"param_names, units \(core.contracts.NamedModel\)"):
        B.control_problem(_rc("nameless"), plant)


def test_missing_weights_are_the_identity_and_given_ones_are_kept():
    plant = _Plant()
    plant.problem = lambda: _problem(_Named())
    pr = B.control_problem(_rc(), plant)
    assert np.array_equal(pr.Q, np.eye(2)) and np.array_equal(pr.R, np.eye(1))
    assert pr.theta_lo.tolist() == [0.0] and pr.theta_hi.tolist() == [5.0]  # no set-membership prior: the plant's
    Q = np.diag([4.0, 9.0])
    plant.problem = lambda: _problem(_Named(), Q=Q)
    pr = B.control_problem(_rc(), plant)
    assert pr.Q is Q and np.array_equal(pr.R, np.eye(1))


def test_a_configured_prior_box_replaces_the_plants(rc_factory):
    rc = rc_factory("uncertainty.prior.lower=[30.0]", "uncertainty.prior.upper=[35.0]")
    plant = _Plant()
    plant.problem = lambda: _problem(_Named(), lo=(27.0,), hi=(37.0,))
    pr = B.control_problem(rc, plant)
    assert pr.theta_lo.tolist() == [30.0] and pr.theta_hi.tolist() == [35.0]
    assert pr.theta_lo.dtype == float


# ----------------------------------------------------------------------------------------- a plugin controller
BUILT: list = []


class _BareCtl:
    """Every required method of core.contracts.Controller, no capability."""

    def reset(self, x0, iteration): ...

    def step(self, k, x): ...

    def end_iteration(self, trace): ...


class PluginCtl(_BareCtl):
    """Built as cls(problem, settings) (no `build`, docs/extending.md 3.3)."""

    spec = C.ControllerSpec(offers={"qp_size"})

    def __init__(self, problem, settings):
        BUILT.append(self)
        self.problem, self.settings = problem, settings
        if settings.description != "unsized":
            self.qp_size = (1, 2)


class NoReset:
    def __init__(self, problem, settings):
        BUILT.append(self)

    def step(self, k, x): ...

    def end_iteration(self, trace): ...


class BuildsCtl(_BareCtl):
    """A plugin with its own `build` (core.contracts.Builds)."""

    @classmethod
    def build(cls, problem, cfg, ctx):
        ctl = cls()
        ctl.args = (problem, cfg, ctx)
        return ctl


def _plugin(cls_name: str, **extra):
    return PluginCfg(**{"_target_": f"{__name__}.{cls_name}", "name": cls_name.lower(), **extra})


def test_a_plugin_controller_is_built_from_the_problem_and_its_settings():
    BUILT.clear()
    pr = _problem(_Named())
    ctl, design, info = B.build_controller(SimpleNamespace(controller=_plugin("PluginCtl")), _Plant(), pr, None)
    assert BUILT == [ctl] and ctl.problem is pr and ctl.settings.name == "pluginctl"
    assert design is None and info == {}


def test_a_plugin_class_is_checked_before_it_is_built_and_the_built_object_after():
    BUILT.clear()
    with pytest.raises(ConfigError, match=r"controller: NoReset has no reset\(x0, iteration\)"):
        B.build_controller(SimpleNamespace(controller=_plugin("NoReset")), _Plant(), _problem(_Named()), None)
    assert BUILT == []  # refused from its class: never built
    rc = SimpleNamespace(controller=_plugin("PluginCtl", description="unsized"))
    with pytest.raises(ConfigError, match=r"controller: PluginCtl declares 'qp_size' in its spec but has no qp_size"):
        B.build_controller(rc, _Plant(), _problem(_Named()), None)
    assert len(BUILT) == 1


def test_a_plugin_with_build_gets_the_problems_weights_and_the_truth():
    plant, pr = _Plant(), B.control_problem(_rc(), _plant_with(_Named()))
    rc = SimpleNamespace(controller=_plugin("BuildsCtl"), uncertainty=SimpleNamespace(shape="box"),
                         runner=SimpleNamespace(steps=7))
    ctl, design, _ = B.build_controller(rc, plant, pr, None)
    problem, cfg, ctx = ctl.args
    assert problem is pr and cfg.name == "buildsctl" and design is None and ctx.design is None
    assert ctx.uncertainty is rc.uncertainty and ctx.steps == 7  # the estimator's settings, never the plant's config
    assert ctx.Q is pr.Q and ctx.R is pr.R and ctx.truth(1.5).tolist() == [3.0]


def _plant_with(model):
    plant = _Plant()
    plant.problem = lambda: _problem(model)
    return plant


# ------------------------------------------------------------------------------------------------------ preflight
def test_a_tube_state_the_model_has_not_is_refused_naming_the_plants_states(rc_factory):
    rc = rc_factory("controller=nominal_mpc", "logging.tube_states=[z,vz]")
    with pytest.raises(ConfigError, match=r"^invalid config:\n  logging.tube_states: 'vz' is not a state of the "
                                          r"quadrotor_altitude plant \(its states: z, z_dot\)$"):
        B.preflight(rc)
