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
    assert "couples the plant's blocks" in rf and "couples the plant's blocks" not in pl  # no contradiction
    assert all("plant=quadrotor_decoupled" in h for h in (pl, rf))


@pytest.mark.slow
def test_power_loss_is_refused_with_the_measured_contraction(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["run", "plant=quadrotor", "scenario=power_loss", "controller=lambda_tube",
                                 "runner.cache_dir=null"])
    assert r.exit_code == 2, r.output
    assert "contracts only by 2.93" in r.output and "power_loss does not couple the blocks" in r.output
    assert not (tmp_path / "runs").exists()


def test_ht_is_refused_with_the_measured_vertex_count(tmp_path, monkeypatch):
    """HT's exact inclusion needs X0's vertices (refused on 12 states); EHT and FT do not (tests/test_direct_tubes.py
    flies them), and the refusal points to them."""
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["run", "plant=quadrotor", "scenario=wind", "controller=homothetic_tube"])
    assert r.exit_code == 2 and "needs the vertices of X0" in r.output, r.output
    assert "15,240,960 vertices" in r.output and "3.3e11 rows" in r.output
    assert "efficient_homothetic" in r.output and "flexible_tube" in r.output
    assert not (tmp_path / "runs").exists()
    from rlc_cli import registry
    assert all(not registry.entry("controller", c).spec.needs_x0_vertices
               for c in ("efficient_homothetic", "flexible_tube"))


@pytest.mark.slow
def test_the_measured_vertex_count_is_the_block_x0s(tmp_path):
    """Recount: the product X0's vertices are the product of its blocks' vertex counts (qhull per block)."""
    import numpy as np
    from scipy.spatial import HalfspaceIntersection

    from rlc_cli.runner import control_problem
    from rlc_cli.runner.design import tube_design
    rc = compose_config(["plant=quadrotor", "scenario=wind", "controller=lambda_tube", f"runner.cache_dir={tmp_path}"])
    plant, _ = build_plant(rc)
    d, _, _ = tube_design(rc, control_problem(rc, plant), tmp_path, None, plant)
    H, counts = d.H_x, []
    for idx, _ in plant.design_blocks()[0]:
        idx = list(idx)
        rows = [i for i in range(H.shape[0]) if np.all(np.abs(np.delete(H[i], idx)) < 1e-12)]
        Hb = H[np.ix_(rows, idx)]
        hs = HalfspaceIntersection(np.hstack([Hb, -np.ones((len(rows), 1))]), np.zeros(len(idx)))
        counts.append((len(rows), len(np.unique(np.round(hs.intersections, 9), axis=0))))
    assert counts == [(20, 20), (52, 252), (52, 252), (12, 12)] and H.shape[0] == 136
    assert int(np.prod([v for _, v in counts])) * 136 * 8 * 20 == pytest.approx(3.3e11, rel=0.01)
