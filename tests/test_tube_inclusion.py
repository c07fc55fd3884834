"""Tube inclusion checked independently of the tube algebra: every vertex of x_bar_l (+) s_l X0, propagated with
u = K x + v_l under every vertex of Theta_k and of W, must land in x_bar_{l+1} (+) s_{l+1} X0. The map is bilinear
in (x, theta) and affine in w, so checking vertices is exact."""
import numpy as np
import pytest

from rlc_cli.compose import compose_config
from rlc_cli.core.polytope import box_vertices
from rlc_cli.runner import build_controller, build_plant, control_problem


def _setup(tmp_path, *ovr):
    rc = compose_config([f"runner.cache_dir={tmp_path}", *ovr])
    plant, _ = build_plant(rc)
    pr = control_problem(rc, plant)
    ctl, design, _ = build_controller(rc, plant, pr, tmp_path)
    return ctl, pr, design


@pytest.mark.parametrize("ovr", [[], ["controller.rowwise=true", "controller.rho_mode=kohler"],
                                 ["plant.discretization=euler"]])
def test_planned_tubes_contain_every_successor(tmp_path, ovr):
    ctl, pr, d = _setup(tmp_path, *ovr)
    mod = pr.model
    rng = np.random.default_rng(0)
    Wv = box_vertices(*pr.W.bounding_box())
    worst, worst_planned, solved = -np.inf, -np.inf, 0
    for case in range(40):
        w0 = (pr.theta_hi - pr.theta_lo)[0]
        eta = w0 * (1.0 if case % 4 == 0 else rng.uniform(0.02, 1.0))
        tb = np.array([rng.uniform(pr.theta_lo[0] + eta / 2, pr.theta_hi[0] - eta / 2)])
        th_hat = tb + rng.uniform(-0.5, 0.5) * eta
        x = np.array([rng.uniform(0.3, 1.3), rng.uniform(-1.5, 1.5)])
        prm = ctl.params_for(x, th_hat, tb, eta)
        res = ctl.qp.solve(prm)
        if not res.solved:
            continue
        solved += 1
        z = res.z
        XB = z[ctl.i_xb:ctl.i_v].reshape(ctl.N + 1, mod.n)
        V = z[ctl.i_v:ctl.i_s].reshape(ctl.N, mod.m)
        S_qp = z[ctl.i_s:]
        S_pl = ctl.planned_tube(z, prm[ctl.o_rho:ctl.o_rho + ctl.n_H], np.full(mod.p, eta))
        thetas = box_vertices(tb - eta / 2, tb + eta / 2)
        for S, kind in ((S_qp, "qp"), (S_pl, "planned")):
            for l in range(ctl.N):
                pts = XB[l] + S[l] * d.vertices  # vertices of the tube cross-section
                for th in thetas:
                    U = pts @ d.K.T + V[l]
                    nxt = pts @ mod.A_of(th).T + U @ mod.B_of(th).T + mod.E_of(th)
                    for w in Wv:
                        excess = np.max((nxt + w - XB[l + 1]) @ d.H_x.T) - S[l + 1]
                        if kind == "qp":
                            worst = max(worst, excess)
                        else:
                            worst_planned = max(worst_planned, excess)
                # the constraints hold on the whole cross-section
                assert np.max(pr.constraints.F @ pts.T + pr.constraints.G @ (pts @ d.K.T + V[l]).T
                              - pr.constraints.f[:, None]) <= 1e-7
            # terminal: the last cross-section lies in a_f X0 around the reference
            assert np.max((XB[-1] + S[-1] * d.vertices - pr.x_ref) @ d.H_x.T) <= d.a_f + 1e-7
    assert solved >= 30
    assert worst <= 1e-8, worst
    assert worst_planned <= 1e-8, worst_planned
