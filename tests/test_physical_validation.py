"""Physically impossible values and loose booleans are refused before anything runs (issue 27): every cross-field
physical condition (a mass after the package drop, weight sizes against the plant's states and inputs, set-points
and initial states inside the bounds) is an `rlc: invalid config:` that names the fields, exit 2, no directory
made; every boolean field takes only a real boolean (Hydra's `true`/`false`, YAML's), not `1`, `yes` or `'true'`."""

from __future__ import annotations

import pytest
from test_validation import invoke

from rlc_cli.compose import compose_data, hydra_context
from rlc_cli.config import validate

FAST = ("runner.steps=2", "logging=minimal", "logging.print_summary=false")


def refused(tmp_path, monkeypatch, *overrides) -> str:
    """`rlc run OVERRIDES` in an empty cwd: exit 2, `rlc: invalid config:`, nothing written; returns the output."""
    monkeypatch.chdir(tmp_path)
    r = invoke("run", *FAST, f"runner.cache_dir={tmp_path / 'cache'}", *overrides)
    assert r.exit_code == 2, r.output
    assert "rlc: invalid config:" in r.output and "Traceback" not in r.output, r.output
    assert not any(tmp_path.iterdir()), list(tmp_path.iterdir())
    return r.output


# ------------------------------------------------------------------------------ cross-field physical conditions
@pytest.mark.parametrize("overrides,fields", [
    # the package heavier than the vehicle: a negative mass after the release (was exit 0, "None step(s)")
    (("scenario.at=1", "scenario.package_mass=0.05"), ("scenario.package_mass", "plant.mass")),
    (("scenario.at=1", "scenario.package_mass=0.032"), ("scenario.package_mass", "plant.mass")),
    (("plant=quadrotor", "scenario.at=1", "scenario.package_mass=0.04"), ("scenario.package_mass", "plant.mass")),
    # weights of the wrong size (were cvxpy / numpy tracebacks)
    (("plant.cost.Q=[1]",), ("plant.cost.Q", "2 states")),
    (("plant.cost.R=[1,1]",), ("plant.cost.R", "1 input")),
    (("plant=quadrotor", "plant.cost.Q=[1]"), ("plant.cost.Q", "12 states")),
    (("plant=quadrotor", "plant.cost.R=[1]"), ("plant.cost.R", "4 inputs")),
    (("controller.Q=[1]",), ("controller.Q", "plant", "2 states")),
    (("controller.R=[1,1]",), ("controller.R", "plant", "1 input")),
    (("controller=nominal_mpc", "controller.Q=[1,1,1]"), ("controller.Q", "plant", "2 states")),
    (("plant=quadrotor", "controller.R=[1,1]"), ("controller.R", "plant", "4 inputs")),
    # set-points and initial states outside the bounds (ran: exit 0)
    (("+experiment=raempc_brake", "plant.x_ref=20"), ("plant.x_ref", "x_min", "x_max")),
    (("+experiment=raempc_brake", "plant.x_ref=[1,2,30,4,5]"), ("plant.x_ref", "x_min", "x_max")),
    (("plant=quadrotor", "plant.yaw0=3"), ("plant.yaw0", "angle_max")),
    (("plant=linear", "scenario=none", "plant.F=[[1,0]]", "plant.x0=[2,0]"), ("plant.x0", "row 0 of F")),
])
def test_physically_impossible_values_exit_2_naming_the_fields(tmp_path, monkeypatch, overrides, fields):
    out = refused(tmp_path, monkeypatch, *overrides)
    for f in fields:
        assert f in out, (f, out)


def test_the_limits_themselves_still_run(tmp_path, monkeypatch):
    """A package just lighter than the vehicle and weights of the right size validate."""
    with hydra_context():
        for ovr in (["scenario.at=1", "scenario.package_mass=0.031"], ["plant.cost.Q=[[1,0],[0,2]]"],
                    ["controller.Q=[1,1]", "controller.R=[2]"], ["plant=quadrotor", "controller.R=[1,1,1,1]"],
                    ["plant=quadrotor", "plant.yaw0=1.5"]):
            validate(compose_data(ovr))


# ------------------------------------------------------------------------------ strict booleans
@pytest.mark.parametrize("override,field", [
    ("logging.rerun=1", "logging.rerun"), ("logging.rerun=0", "logging.rerun"),
    ("runner.overwrite=yes", "runner.overwrite"), ("runner.overwrite='true'", "runner.overwrite"),
    ("logging.parquet=on", "logging.parquet"), ("controller.adapt=1", "controller.adapt"),
    ("plant=quadrotor_decoupled plant.noise=1", "plant.noise"),
    ("scenario=power_loss plant=quadrotor_decoupled scenario.mass_known=no", "scenario.mass_known"),
])
def test_booleans_are_strict(tmp_path, monkeypatch, override, field):
    out = refused(tmp_path, monkeypatch, *override.split())
    assert field in out and "boolean" in out, out


def test_real_booleans_from_hydra_and_yaml_still_work():
    """Hydra's `true`/`false` (any case) and YAML's true/false are booleans and validate."""
    with hydra_context():
        for ovr, key in ((["logging.rerun=true"], True), (["logging.rerun=false"], False),
                         (["logging.rerun=False"], False), (["logging.rerun=TRUE"], True)):
            data = compose_data(ovr)
            assert data["logging"]["rerun"] is key, ovr
            assert validate(data).logging.rerun is key
        assert validate(compose_data(["logging=minimal"])).logging.rerun is False  # YAML false
        assert validate(compose_data([])).logging.parquet is True  # YAML true
