"""The direct plant's refusals name their measured reasons (docs/design-notes.md, "power_loss is refused on the
direct plant", "rotor_failure is not flown directly")."""
import pytest
from typer.testing import CliRunner

from rlc_cli.cli import app
from rlc_cli.compose import compose_config
from rlc_cli.runner import build_plant


def _hint(scenario):
    plant, _ = build_plant(compose_config(["plant=quadrotor", f"scenario={scenario}"]))
    return plant.block_coupling_hint


def test_each_failure_scenario_gets_its_own_reason():
    pl, rf = _hint("power_loss"), _hint("rotor_failure")
    assert "does not couple the blocks" in pl and "2.93" in pl and "17.6" in pl and "rotor failure" not in pl
    assert "mixes its thrust into the torques" in rf and "ellipsoidal" in rf and "3-10 times" in rf
    assert all("plant=quadrotor_decoupled" in h for h in (pl, rf))


@pytest.mark.slow
def test_power_loss_is_refused_with_the_measured_contraction(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["run", "plant=quadrotor", "scenario=power_loss", "controller=lambda_tube",
                                 "runner.cache_dir=null"])
    assert r.exit_code == 2, r.output
    assert "contracts only by 2.93" in r.output and "power_loss does not couple the blocks" in r.output
    assert not (tmp_path / "runs").exists()
