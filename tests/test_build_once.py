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


WRITES: list[int] = []  # per assembly of _toy: the entries its builders recorded


def _toy(prm):
    """A 2-variable QP whose G depends on prm[0] and whose q, h depend on prm[1] and prm[2]."""
    import numpy as np

    from rlc_cli.core.qp import QPData, SparseBuilder
    P, G = SparseBuilder((2, 2)), SparseBuilder((2, 2))
    P[0:2, 0:2] = np.eye(2)
    G[0:2, 0:2] = np.array([[1.0 + prm[0], 0.0], [0.0, 1.0]])
    WRITES.append(len(P._r) + len(G._r))
    return QPData(P=P.tocsc(), q=np.array([prm[1], -1.0]), A=SparseBuilder((0, 2)).tocsc(), b=np.zeros(0),
                  G=G.tocsc(), h_u=np.array([1.0 + prm[2], 2.0]), x_l=np.full(2, -np.inf), x_u=np.full(2, np.inf))


def test_declared_matrix_parameters_give_the_same_qp_and_a_wrong_declaration_is_refused():
    """AffineQP's `matrix_params`: the assemblies for the other parameters skip the sparse writes (the build's cost),
    the QP is the same as without the declaration at any point, and a declaration that leaves out a parameter the
    matrices depend on is refused by the random-point check (never used)."""
    import numpy as np
    import pytest

    from rlc_cli.core.qp import AffineQP
    full = AffineQP(_toy, 3)
    assert WRITES == [2] * 5  # the base, the three unit vectors, the check
    WRITES.clear()
    declared = AffineQP(_toy, 3, matrix_params=(0,))
    assert WRITES == [2, 2, 0, 0, 2]  # the unit vectors of prm[1], prm[2]: vectors only, no sparse writes
    prm = np.array([0.3, -0.7, 0.2])
    a, b = full.data(prm), declared.data(prm)
    for name in ("P", "A", "G"):
        np.testing.assert_array_equal(getattr(a, name).toarray(), getattr(b, name).toarray())
    for name in ("q", "b", "h_u"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert full.solve(prm).z == pytest.approx(declared.solve(prm).z, abs=1e-9)
    with pytest.raises(ValueError, match="outside the declared matrix_params"):
        AffineQP(_toy, 3, matrix_params=(1, 2))
