"""The structured condensing of rlc_cli/core/condensed.py against the dense products it replaces, and the factored
working-set solve against DAQP on the whole QP."""
import numpy as np
import pytest

from rlc_cli.core.condensed import (INF, WorkingSetQP, affine_chain, chain_offset, chain_powers, condensed_hessian,
                                    gamma_of, simulate, toeplitz_mul, toeplitz_tmul)


def _spd(rng, k):
    L = rng.normal(size=(k, k))
    return L @ L.T + 0.1 * np.eye(k)


@pytest.mark.parametrize("N,n,m", [(1, 3, 1), (2, 3, 2), (7, 5, 2), (20, 12, 4), (33, 2, 1)])
def test_structured_condensing_equals_the_dense_products(N, n, m):
    """Powers, Gamma, offsets, Gam V, sum Gam' c and the cost Hessian (upper triangle, Fortran order) equal the
    dense prediction matrix's products (`affine_chain`), for random systems."""
    rng = np.random.default_rng(N * 100 + n)
    A, B, E, x0 = rng.normal(size=(n, n)) * 0.4, rng.normal(size=(n, m)), rng.normal(size=n), rng.normal(size=n)
    Pw, Pz = chain_powers(A, B, N)
    G, a = affine_chain(A, B, E, x0, N)
    np.testing.assert_allclose(gamma_of(Pz), G, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(chain_offset(Pw, E, x0), a, rtol=1e-12, atol=1e-12)
    V, C = rng.normal(size=(N, m)), rng.normal(size=(N + 1, n))
    np.testing.assert_allclose(toeplitz_mul(Pz, V), np.einsum("lnv,v->ln", G, V.ravel()), rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(simulate(A, B, E, x0, V), a + np.einsum("lnv,v->ln", G, V.ravel()), rtol=1e-11,
                               atol=1e-11)
    np.testing.assert_allclose(toeplitz_tmul(Pz, C).ravel(), np.einsum("lnv,ln->v", G[1:], C[1:]), rtol=1e-11,
                               atol=1e-11)
    Q, P, R, S = _spd(rng, n), _spd(rng, n), _spd(rng, m), rng.normal(size=(n, m))
    H = sum(G[l].T @ Q @ G[l] for l in range(N)) + G[N].T @ P @ G[N] + np.kron(np.eye(N), R)
    cross = np.zeros((N * m, N * m))
    for l in range(N):  # 2 x_l' S v_l with x_l = a_l + Gam_l V
        cross[:, l * m:(l + 1) * m] += G[l].T @ S
    H += cross + cross.T
    Hs = condensed_hessian(Pw, Pz, Q, S, R, P)
    assert Hs.flags["F_CONTIGUOUS"]
    np.testing.assert_allclose(np.triu(Hs), np.triu(H), rtol=1e-11, atol=1e-10 * np.abs(H).max())


def test_factored_working_set_solve_is_the_full_qp():
    """H passed by its Cholesky factor (and a diagonal block), rows generated from a dense family: the solution and
    objective of DAQP on the whole QP; infeasibility is reported as such."""
    import daqp
    from scipy.linalg.lapack import dpotrf
    rng = np.random.default_rng(5)
    for _ in range(15):
        n1, n2, r = int(rng.integers(3, 10)), int(rng.integers(1, 4)), int(rng.integers(20, 150))
        H1 = _spd(rng, n1)
        d = rng.uniform(0.5, 2.0, n2)
        H = np.zeros((n1 + n2, n1 + n2))
        H[:n1, :n1], H[n1:, n1:] = H1, np.diag(d ** 2)
        f = rng.normal(size=n1 + n2) * 5
        A = rng.normal(size=(r, n1 + n2))
        b = rng.uniform(0.1, 2.0, r)
        full = daqp.solve(H, f, A, b, np.full(r, -INF), np.zeros(r, dtype=np.int32))
        assert full[2] == 1
        U = dpotrf(np.asfortranarray(H1), lower=0)[0]
        ws = WorkingSetQP(r, tol=1e-10)
        for _ in range(2):  # cold, then warm from the last working set
            res = ws.solve_factored(U, d, f, A, b)
            assert res.solved
            np.testing.assert_allclose(res.z, full[0], atol=1e-7)
            assert res.objective == pytest.approx(full[1], rel=1e-8, abs=1e-10)
    A = np.vstack([rng.normal(size=(40, 3)), [[-1.0, 0, 0], [1.0, 0, 0]]])
    b = np.concatenate([np.full(40, 50.0), [-1.0, -1.0]])  # x_0 >= 1 and x_0 <= -1
    res = WorkingSetQP(42).solve_factored(np.eye(2, order="F"), np.ones(1), np.zeros(3), A, b)
    assert not res.solved and res.status == "primal_infeasible"
