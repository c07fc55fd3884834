"""Unit tests of rlc_cli/core/contracts.py: `missing_methods`, `spec_errors` (both ways: what a spec declares and the
object lacks, what the object has and its spec does not declare), the specs (`PlantSpec`, `ControllerSpec`, looked
up by `plant_spec` / `controller_spec` along the MRO) and `ControlProblem.theta_vertices`.

The refusals these feed at build time are in tests/runner/test_build.py; every built-in checked against its spec,
and the refusals through `rlc run`, in tests/test_declared_capabilities.py."""
import dataclasses

import numpy as np
import pytest

from rlc_cli.core import contracts as C


class _Plant:
    """A plant with every required method of `core.contracts.Plant` and no spec."""

    name = "fake"

    def problem(self): ...

    def initial_state(self): ...

    def theta_true(self, t): ...

    def saturate(self, u): ...

    def simulate(self, x, u, t, rng): ...


class _Controller:
    name = "fake"

    def reset(self, x0, iteration): ...

    def step(self, k, x): ...

    def end_iteration(self, trace): ...


# ------------------------------------------------------------------------------------------------ missing_methods
def test_missing_methods_names_each_absent_method_with_its_arguments_in_protocol_order():
    class Half:
        def problem(self): ...

        def saturate(self, u): ...
    want = ["initial_state()", "theta_true(t)", "simulate(x, u, t, rng)"]
    assert C.missing_methods(Half, C.Plant) == want
    assert C.missing_methods(Half(), C.Plant) == want
    assert C.missing_methods(_Plant, C.Plant) == [] and C.missing_methods(_Plant(), C.Plant) == []


def test_a_member_of_a_method_name_that_is_not_callable_is_missing():
    class NotCallable(_Plant):
        simulate = None
    assert C.missing_methods(NotCallable, C.Plant) == ["simulate(x, u, t, rng)"]


def test_a_classmethod_of_a_protocol_is_named_without_cls():
    class WithBuild:
        @classmethod
        def build(cls, problem, cfg, ctx): ...
    assert C.missing_methods(object, C.Builds) == ["build(problem, cfg, ctx)"]
    assert C.missing_methods(WithBuild, C.Builds) == []


def test_data_members_of_a_protocol_are_no_methods():
    assert C.missing_methods(object, C.TubeReporting) == []  # N, tube_rows: checked on the built object (spec_errors)
    assert C.missing_methods(object, C.ReferenceSchedule) == ["reference(t)", "reference_points()"]


# ---------------------------------------------------------------------------------------------------- spec_errors
def test_a_complete_plant_without_a_spec_has_no_errors_and_the_spec_kind_picks_the_protocol():
    assert C.spec_errors(_Plant, C.PlantSpec()) == []
    assert C.spec_errors(_Plant(), C.PlantSpec()) == []
    assert C.spec_errors(_Plant, C.ControllerSpec()) == [  # a ControllerSpec: checked against Controller
        "_Plant has no reset(x0, iteration) (core.contracts.Controller)",
        "_Plant has no step(k, x) (core.contracts.Controller)",
        "_Plant has no end_iteration(trace) (core.contracts.Controller)"]
    assert C.spec_errors(_Controller(), C.ControllerSpec()) == []


def test_undeclared_capabilities_are_each_named_in_the_table_order():
    class Undeclared(_Plant):
        def pose(self, x): ...

        def measure(self, x, rng): ...
        tube_states = ("z", "vz")  # a data capability (TubeStates) counts too
    hint = "that its spec does not declare: add {!r} to `spec = PlantSpec(offers={{...}})` (docs/extending.md)"
    assert C.spec_errors(Undeclared, C.PlantSpec()) == [
        "Undeclared has measure (core.contracts.Measured) " + hint.format("measure"),
        "Undeclared has pose (core.contracts.Posed) " + hint.format("pose"),
        "Undeclared has tube_states (core.contracts.TubeStates) " + hint.format("tube_states")]
    assert C.spec_errors(Undeclared, C.PlantSpec(offers={"pose", "measure", "tube_states"})) == []


def test_a_declared_capability_names_every_member_it_lacks():
    class HalfSchedule(_Plant):
        def reference(self, t): ...
    assert C.spec_errors(HalfSchedule, C.PlantSpec(offers={"reference"})) == [
        "HalfSchedule declares 'reference' in its spec but has no reference_points (core.contracts.ReferenceSchedule)"]
    assert C.spec_errors(_Plant, C.PlantSpec(offers={"reference"})) == [
        "_Plant declares 'reference' in its spec but has no reference, reference_points "
        "(core.contracts.ReferenceSchedule)"]


def test_data_members_are_checked_on_the_built_object_only():
    class Proj(_Plant):
        def project(self, x):
            return x[:2]
    spec = C.PlantSpec(offers={"project"})
    assert C.spec_errors(Proj, spec) == []  # a class: full_state_names is set when it is built
    assert C.spec_errors(Proj(), spec) == [
        "Proj declares 'project' in its spec but has no full_state_names (core.contracts.Projected)"]
    built = Proj()
    built.full_state_names = ("x", "v", "z")
    assert C.spec_errors(built, spec) == []


def test_a_controller_is_checked_against_its_capability_table():
    class Sized(_Controller):
        def fallback(self, k, x): ...
    spec = C.ControllerSpec(offers={"qp_size", "fallback"})
    assert C.spec_errors(Sized, spec) == []
    assert C.spec_errors(Sized(), spec) == [
        "Sized declares 'qp_size' in its spec but has no qp_size (core.contracts.QPSized)"]
    assert C.spec_errors(Sized, C.ControllerSpec()) == [
        "Sized has fallback (core.contracts.Fallback) that its spec does not declare: add 'fallback' to "
        "`spec = ControllerSpec(offers={...})` (docs/extending.md)"]


@pytest.mark.parametrize("table", [C.PLANT_CAPABILITIES, C.CONTROLLER_CAPABILITIES])
def test_each_capability_is_named_by_a_member_of_its_protocol(table):
    """spec_errors finds an undeclared capability by the member that names it: a key that is no member of its
    protocol would never be found."""
    for name, proto in table.items():
        assert name in set(vars(proto)) | set(getattr(proto, "__annotations__", {})), (name, proto)


# ----------------------------------------------------------------------------------------------------------- specs
def test_offers_become_a_frozenset_and_equal_specs_compare_equal():
    spec = C.PlantSpec(offers=["pose", "pose", "measure"])
    assert type(spec.offers) is frozenset and spec.offers == {"pose", "measure"}
    assert spec == C.PlantSpec(offers={"measure", "pose"}) and hash(spec) == hash(C.PlantSpec(offers={"measure",
                                                                                                      "pose"}))
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.offers = frozenset()


def test_unknown_capabilities_are_listed_sorted_and_only_they():
    with pytest.raises(TypeError, match=r"PlantSpec: unknown capabilities \['aa', 'zz'\] \(known: project, measure"):
        C.PlantSpec(offers={"zz", "pose", "aa"})
    with pytest.raises(TypeError, match=r"ControllerSpec: unknown capabilities \['pose'\]"):
        C.ControllerSpec(offers={"pose", "fallback"})  # a plant's capability is no controller's


def test_the_nearest_spec_along_the_mro_is_the_class_spec():
    class A:
        spec = C.PlantSpec(offers={"pose"})

    class B(A):
        pass

    class Own(B):
        spec = C.PlantSpec(offers={"measure"})

    class Below(Own):
        pass

    class Mixin:
        spec = C.PlantSpec(offers={"force"})

    class Mixed(Mixin, A):
        pass
    assert C.plant_spec(B) is A.spec and C.plant_spec(Below) is Own.spec and C.plant_spec(Mixed) is Mixin.spec
    with pytest.raises(TypeError, match=r"B.spec is a PlantSpec, not a ControllerSpec"):
        C.controller_spec(B)  # the inherited spec is checked too


# ----------------------------------------------------------------------------------------------------- the problem
def test_theta_vertices_are_the_corners_of_the_prior_box():
    pr = C.ControlProblem(model=None, constraints=None, theta_lo=np.array([1.0, -2.0]),
                          theta_hi=np.array([3.0, 5.0]), W=None, x_ref=np.zeros(1), x_bounds=(None, None),
                          u_bounds=(None, None))
    V = pr.theta_vertices
    assert V.shape == (4, 2)
    assert {tuple(v) for v in V} == {(1.0, -2.0), (1.0, 5.0), (3.0, -2.0), (3.0, 5.0)}


# ------------------------------------------------------------------------------------- Decision.info (StepInfo)
def test_a_decisions_info_is_a_typed_record_and_a_misspelt_key_is_named():
    from rlc_cli.core.contracts import Decision, StepInfo
    d = Decision(u=np.zeros(1), info={"solved": False, "status": "max_iter", "extra": {"gap": 0.5}})
    assert isinstance(d.info, StepInfo) and d.info.solved is False and d.info.status == "max_iter"
    assert d.info.extra == {"gap": 0.5} and d.info.solve_ms == 0.0 and np.isnan(d.info.objective)
    assert Decision(u=np.zeros(1)).info == StepInfo()  # every field has its default
    with pytest.raises(TypeError, match=r"Decision.info: unknown 'solvd' \(core.contracts.StepInfo has solved, "):
        Decision(u=np.zeros(1), info={"solvd": True})
    with pytest.raises(TypeError, match="StepInfo has no field 'tube'"):
        d.info.update(tube=np.zeros(3))
    d.info.update(fallback=True, solve_ms=1.5)
    assert d.info.fallback and d.info.solve_ms == 1.5


def test_the_runner_fills_the_prior_where_a_controller_reports_no_set():
    from rlc_cli.core.contracts import StepInfo
    lo, hi = np.array([0.0, 2.0]), np.array([1.0, 6.0])
    got = StepInfo(solved=False).with_prior(lo, hi)
    assert got.theta_hat.tolist() == [0.5, 4.0] and got.theta_lo is lo and got.theta_hi is hi and not got.solved
    own = StepInfo(theta_hat=np.array([0.9, 2.5]), theta_lo=np.array([0.8, 2.0])).with_prior(lo, hi)
    assert own.theta_hat.tolist() == [0.9, 2.5] and own.theta_lo.tolist() == [0.8, 2.0] and own.theta_hi is hi
