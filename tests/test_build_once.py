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


ASSEMBLIES: list[int] = []


def _blocks(prm):
    """A 4-variable QP: G's diagonal entry i is 2 + prm[i] (four parameters on disjoint entries), h_u[i] = 1 + 3
    prm[i], and q depends on prm[0] and prm[1] together in q[0] (so {0, 1} is disjoint in G but not in q)."""
    import numpy as np

    from rlc_cli.core.qp import QPData, SparseBuilder
    ASSEMBLIES.append(1)
    P, G = SparseBuilder((4, 4)), SparseBuilder((4, 4))
    P[0:4, 0:4] = np.eye(4)
    for i in range(4):
        G[i, i] = 2.0 + prm[i]
    G[0, 3] = 0.5  # a constant entry
    q = np.array([prm[0] - 2 * prm[1], 1.0, 0.0, -1.0])
    return QPData(P=P.tocsc(), q=q, A=SparseBuilder((0, 4)).tocsc(), b=np.zeros(0), G=G.tocsc(),
                  h_u=1.0 + 3 * prm, x_l=np.full(4, -np.inf), x_u=np.full(4, np.inf))


def test_a_group_of_disjoint_parameters_is_probed_with_two_assemblies_and_gives_the_same_maps():
    """AffineQP's `groups` (core.qp._split, the column grouping of Curtis, Powell and Reid): parameters that change
    disjoint entries are probed together, two assemblies per group; the maps equal the one-by-one probing's exactly.
    A group whose members share an entry (here q[0]) is detected and probed one by one, still exact."""
    import numpy as np

    from rlc_cli.core.qp import AffineQP
    ASSEMBLIES.clear()
    single = AffineQP(_blocks, 4)
    assert len(ASSEMBLIES) == 6  # the base, four unit vectors, the check
    ASSEMBLIES.clear()
    grouped = AffineQP(_blocks, 4, groups=[[2, 3]])
    assert len(ASSEMBLIES) == 6  # the base, prm[0], prm[1], the group twice, the check: 2 for 2 members
    ASSEMBLIES.clear()
    shared = AffineQP(_blocks, 4, groups=[[0, 1], [2, 3]])  # {0, 1} share q[0]: probed again one by one
    assert len(ASSEMBLIES) == 1 + 2 + 2 + 2 + 1
    rng = np.random.default_rng(3)
    for prm in rng.normal(size=(5, 4)):
        ref = _blocks(prm)
        for qp in (single, grouped, shared):
            d = qp.data(prm)
            np.testing.assert_allclose(d.G.toarray(), ref.G.toarray(), rtol=0, atol=1e-14)
            np.testing.assert_allclose(d.q, ref.q, rtol=0, atol=1e-14)
            np.testing.assert_allclose(d.h_u, ref.h_u, rtol=0, atol=1e-14)
    for name in ("P", "A", "G"):
        assert grouped._deps[name].tolist() == single._deps[name].tolist()
        np.testing.assert_array_equal(grouped._mat[name][2], single._mat[name][2])
    for name in ("q", "b", "h_u"):
        np.testing.assert_array_equal(grouped._vec[name][1], single._vec[name][1])


def test_the_efficient_homothetic_tube_builds_from_grouped_probes_with_the_same_qp(tmp_path):
    """EHT on the altitude loop with the wind (p = 2, 4 vertices): the grouped probing (vertex coordinates, beta)
    gives the QP of the one-by-one probing at random parameters, with fewer assemblies."""
    import numpy as np

    from rlc_cli.compose import compose_config
    from rlc_cli.core import qp as Q
    from rlc_cli.runner.build import build_controller, build_plant, control_problem
    rc = compose_config(["controller=efficient_homothetic", "scenario=wind", f"runner.cache_dir={tmp_path}"])
    plant, _ = build_plant(rc)
    problem = control_problem(rc, plant)
    ctl, _, _ = build_controller(rc, plant, problem, tmp_path)
    grouped = ctl.qp
    one_by_one = Q.AffineQP(ctl._assemble_all, ctl.n_params,
                            matrix_params=[*range(ctl.o_x), *range(ctl.o_extra, ctl.o_eh)])
    groups = ctl._param_groups()
    assert sum(len(g) for g in groups) > 2 * len(groups)  # the groups save assemblies
    rng = np.random.default_rng(0)
    for prm in rng.normal(size=(3, ctl.n_params)):
        a, b = grouped.data(prm), one_by_one.data(prm)
        for name in ("P", "A", "G"):
            np.testing.assert_allclose(getattr(a, name).toarray(), getattr(b, name).toarray(), rtol=0, atol=1e-10)
        for name in ("q", "b", "h_u"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-10)


def test_a_process_builds_each_qp_once_and_a_changed_input_builds_anew(monkeypatch):
    """AffineQP's `memo` (core.qp.memo_key): the second AffineQP of the same key assembles nothing and is the same
    QP with its own solver; another key assembles; the memo keeps at most MEMO_KEPT QPs."""
    import numpy as np
    import pytest

    from rlc_cli.core import qp as Q
    monkeypatch.setattr(Q, "_MEMO", type(Q._MEMO)())
    key = Q.memo_key("toy", np.eye(2), {"horizon": 20})
    assert key == Q.memo_key("toy", np.eye(2), {"horizon": 20})
    assert len({key, Q.memo_key("toy", np.eye(2), {"horizon": 21}), Q.memo_key("toy", 2 * np.eye(2), {"horizon": 20}),
                Q.memo_key("toy", np.eye(2).astype(np.float32), {"horizon": 20})}) == 4
    ASSEMBLIES.clear()
    first = Q.AffineQP(_blocks, 4, memo=key)
    built = len(ASSEMBLIES)
    again = Q.AffineQP(_blocks, 4, memo=key)
    assert built == 6 and len(ASSEMBLIES) == built  # nothing assembled the second time
    prm = np.array([0.3, -0.2, 0.5, 0.1])
    a, b = first.data(prm), again.data(prm)
    np.testing.assert_array_equal(a.G.toarray(), b.G.toarray())
    np.testing.assert_array_equal(a.h_u, b.h_u)
    assert first.solver is not again.solver
    z1 = first.solve(prm).z
    assert again.solve(2 * prm).z != pytest.approx(z1)  # solved apart: each instance its own holders and solver
    assert first.solve(prm).z == pytest.approx(z1, abs=1e-12)
    Q.AffineQP(_blocks, 4, memo=Q.memo_key("other"))
    assert len(ASSEMBLIES) == 2 * built
    for i in range(Q.MEMO_KEPT + 2):
        Q.AffineQP(_blocks, 4, memo=Q.memo_key("more", i))
    assert len(Q._MEMO) == Q.MEMO_KEPT and key not in Q._MEMO  # the least recently used dropped


def test_the_second_lambda_tube_of_a_process_takes_the_first_ones_qp(tmp_path, monkeypatch):
    """Two jobs of a sweep in one process (another seed): the second lambda_tube build assembles nothing, and flies
    the same first step; another horizon is another QP."""
    import numpy as np

    from rlc_cli.compose import compose_config
    from rlc_cli.controllers import lambda_tube as L
    from rlc_cli.core import qp as Q
    from rlc_cli.runner.build import build_controller, build_plant, control_problem
    monkeypatch.setattr(Q, "_MEMO", type(Q._MEMO)())  # none kept from other tests of this process
    calls = []
    orig = L.LambdaTube._assemble

    def counted(self, prm):
        calls.append(1)
        return orig(self, prm)
    L.LambdaTube._assemble = counted
    try:
        ctls = []
        for over in (["seed=0"], ["seed=1"], ["controller.horizon=7"]):
            rc = compose_config([*over, "controller.qp_form=sparse", f"runner.cache_dir={tmp_path}"])
            plant, _ = build_plant(rc)
            problem = control_problem(rc, plant)
            n0 = len(calls)
            ctls.append(build_controller(rc, plant, problem, tmp_path)[0])
            ctls[-1].qp  # noqa: B018 - the sparse QP is built on first use
            ctls[-1].made = len(calls) - n0
    finally:
        L.LambdaTube._assemble = orig
    assert ctls[0].made > 0 and ctls[1].made == 0 and ctls[2].made > 0
    x0 = np.array([0.4, 0.0])
    for c in ctls[:2]:
        c.reset(x0, 0)
    np.testing.assert_array_equal(ctls[0].step(0, x0).u, ctls[1].step(0, x0).u)
