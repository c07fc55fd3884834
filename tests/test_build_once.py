"""A run builds its controller once (issue 28 item 1): the CLI's preflight checks what can fail in the build (the
nominal MPC's DARE) without assembling the QP, and the job builds it. Before, `rlc run controller=nominal_mpc`
assembled the nominal QP twice (5.7 s each on the 12-state plant)."""
from typer.testing import CliRunner

from rlc_cli.cli import app
from rlc_cli.controllers import nominal_mpc


def test_a_nominal_run_builds_its_qp_once(tmp_path, monkeypatch):
    built = []
    init = nominal_mpc.NominalMPC.__init__

    def counting(self, *a, **k):
        built.append(1)
        init(self, *a, **k)
    monkeypatch.setattr(nominal_mpc.NominalMPC, "__init__", counting)
    r = CliRunner().invoke(app, ["run", "controller=nominal_mpc", "runner.steps=2", "logging.rerun=false",
                                 "logging.print_summary=false", f"hydra.run.dir={tmp_path / 'run'}"])
    assert r.exit_code == 0, r.output
    assert len(built) == 1


def test_an_unstabilisable_model_is_still_refused_before_the_run(tmp_path):
    """The preflight's check without the build keeps the refusal: (A, B) not stabilisable at the nominal theta is
    exit 2 naming the model, and no run directory is made."""
    r = CliRunner().invoke(app, ["run", "plant=linear", "controller=nominal_mpc", "plant.A0=[[1.5,0],[0,1.5]]",
                                 "plant.B0=[[0.0],[1.0]]", "plant.A=[]", "plant.B=[[[0.0],[0.05]]]",
                                 f"hydra.run.dir={tmp_path / 'run'}"])
    assert r.exit_code == 2, r.output
    assert "nominal_mpc cannot be built for this model" in r.output and "stabilisable" in r.output
    assert not (tmp_path / "run").exists()
