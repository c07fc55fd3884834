"""The quadrotor in its four scenarios: the decoupled 12-state plant under the altitude RAMPC, the direct plant,
scenario timing in the parquet, breach detection and recovery, noise-robust set membership, the 3D recording."""
import numpy as np
import pandas as pd
import pytest
import rerun as rr
from typer.testing import CliRunner

from rlc_cli.tasks.reproduce import run_all, steps_frame
from rlc_cli.cli import app
from rlc_cli.compose import compose_config
from rlc_cli.runner import run_experiment

DEC = ["plant=quadrotor_decoupled", "controller=lambda_tube", "logging.print_summary=false"]
# the events fall after the climb to the reference (about 3 s from x0) and leave 10 s to detect and relearn
AT = {"mass_drop": 6.0, "wind": 3.0, "rotor_failure": 6.0, "power_loss": 10.0}
SCEN = {name: [f"scenario={name}", f"scenario.at={at}"] for name, at in AT.items()}
STEPS = 200  # 20 s


@pytest.fixture(scope="module", params=[2, pytest.param(5, marks=pytest.mark.slow)], ids=lambda n: f"{n}seeds")
def decoupled_runs(tmp_path_factory, request):
    """Every scenario over seeds 0..n-1: 2 in the default suite, 5 in make test-slow (the same checks). The default
    suite's 8 jobs run in this process: a process pool's two workers import the package again (measured about 2.8 s
    CPU each) for jobs of about 1.4 s, and xdist keeps the cores busy meanwhile; make test-slow's 20 jobs in 2
    processes."""
    root = tmp_path_factory.mktemp("dec")
    cache = root / "cache"
    jobs, keys = [], []
    for name, over in SCEN.items():
        for s in range(request.param):
            jobs.append(([*DEC, *over, f"seed={s}", f"runner.steps={STEPS}", f"runner.cache_dir={cache}",
                          "logging.rerun=false"], root / f"{name}{s}"))
            keys.append((name, s))
    dirs = run_all(jobs, 1 if request.param <= 2 else 2)
    return {k: d for k, d in zip(keys, dirs)}, dirs


def _summary(d):
    import json
    return json.loads((d / "summary.json").read_text())


def test_decoupled_four_scenarios_every_seed_no_violations_breach_detected(decoupled_runs):
    runs, _ = decoupled_runs
    for (name, s), d in runs.items():
        sm = _summary(d)
        assert sm["violations"] == 0, (name, s)
        if name == "wind":  # the onset is a jump of the learned wind_az (0 -> -0.3125): inside Theta_k, never lost
            assert all(b["lost_steps"] == 0 for b in sm["breaches"]) and sm["consistency_losses"] == 0, (name, s)
            continue
        (b,) = sm["breaches"]
        assert b["detection_delay_steps"] is not None and b["detection_delay_steps"] <= 1, (name, s, b)
        assert b["lost_steps"] <= 1 and b["relearned_t"] is not None, (name, s, b)
        assert sm["consistency_losses"] == b["lost_steps"]  # theta* outside Theta_k only until the breach
        df = steps_frame(d)
        after = df[df["t"] >= b["t"] + 0.15]
        assert after["in_set"].all()  # reinflated: theta* is back in the set and stays there


def test_scenarios_change_the_truth_at_the_configured_time(decoupled_runs):
    runs, _ = decoupled_runs
    th = {"mass_drop": ("theta_true_inv_mass", 1 / 0.032, 1 / 0.027, AT["mass_drop"]),
          "rotor_failure": ("theta_true_eps_over_mass", 1 / 0.032, 3.7 / 4 / 0.032, AT["rotor_failure"]),
          "power_loss": ("theta_true_eps_over_mass", 1 / 0.032, 0.7 / 0.032, AT["power_loss"])}
    for name, (col, before, after, at) in th.items():
        df = steps_frame(runs[(name, 0)])
        np.testing.assert_allclose(df.loc[df["t"] < at - 1e-9, col], before, rtol=1e-12)
        np.testing.assert_allclose(df.loc[df["t"] >= at - 1e-9, col], after, rtol=1e-12)
    # the wind pushes the drone: the x/y LQR holds it near the reference, with a steady offset along the force
    df = steps_frame(runs[("wind", 0)])
    late = df[df["t"] > AT["wind"] + 9]
    assert late["x_x"].mean() > 0.002 and np.abs(late[["x_x", "x_y"]]).max().max() < 0.2
    # the full 12-state truth, the measured altitude state and the effective disturbance are logged
    for c in ("x_x", "x_y", "x_z", "x_roll", "x_pitch", "x_yaw", "y_z", "y_z_dot", "w_z", "w_z_dot"):
        assert c in df.columns


def test_effective_disturbance_stays_in_W(decoupled_runs):
    """The decoupling's model error plus the drawn disturbance is covered by the controller's W (else the set
    membership would be falsified without a parameter jump)."""
    runs, _ = decoupled_runs
    dt, a = 0.1, 0.384 + 0.05
    for s in sorted({s for _, s in runs}):
        df = steps_frame(runs[("wind", s)])
        assert np.abs(df["w_z"]).max() <= a * dt ** 2 / 2 + 1e-9
        assert np.abs(df["w_z_dot"]).max() <= a * dt + 1e-9


@pytest.mark.parametrize("seeds", [5, pytest.param(20, marks=pytest.mark.slow)])
def test_noise_on_set_membership_keeps_theta_true_for_20_seeds(tmp_path, seeds):
    """20 seeds in make test-slow, 5 in the default suite (in this process: 5 jobs of 60 steps cost 5.2 s CPU here,
    7.3 s with the last 4 in a 2-process pool, whose workers import the package again)."""
    jobs = [([*DEC, "scenario=mass_drop", "plant.noise=true", f"seed={s}", "runner.steps=60",
              f"runner.cache_dir={tmp_path / 'cache'}", "logging.rerun=false", "logging.parquet=true"],
             tmp_path / f"n{s}") for s in range(seeds)]
    if seeds <= 5:
        run_all(jobs, 1)
    else:
        run_all(jobs[:1], 1)
        run_all(jobs[1:], 2)
    widths = []
    for _, d in jobs:
        sm = _summary(d)
        assert sm["consistency_losses"] == 0 and sm["sme_infeasible"] == 0 and sm["violations"] == 0
        df = steps_frame(d)
        assert (df["y_z"] != df["x_z"]).all()  # the controller saw noisy measurements
        assert np.abs(df["y_z"] - df["x_z"]).max() <= 0.01 + 1e-12
        widths.append(sm["learning"]["inv_mass"]["final_width"])
    assert max(widths) < 0.5 * (1 / 0.027 - 1 / 0.037)  # and still learns


@pytest.mark.parametrize("seeds", [1, pytest.param(5, marks=pytest.mark.slow)])
def test_direct_architecture_flies_wind_with_the_lambda_tube(tmp_path, seeds):
    """Direct (12 states, 4 rotor thrusts) under wind, theta = (1/m, wind_ax, wind_ay) learned: lambda_tube with the
    block design (product X0, controller.design=auto -> block). At the prior the stationary tube (1.9) exceeds
    a_f = 1, so the first QP is infeasible (the shifted-plan fallback flies that step); after one set update every
    QP solves."""
    cache = tmp_path / "cache"
    jobs = [(["plant=quadrotor", "controller=lambda_tube", "scenario=wind", f"seed={s}", "runner.steps=150",
              f"runner.cache_dir={cache}", f"logging.rerun={'true' if s == 0 else 'false'}",
              "logging.print_summary=false"], tmp_path / f"w{s}") for s in range(seeds)]
    dirs = run_all(jobs, 2)
    store = rr.chunk.RrdReader(str(dirs[0] / "recording.rrd")).stream().collect()  # seed 0 is recorded
    half = store.reader(index="step", contents="/world/tube").to_pandas()["/world/tube:Boxes3D:half_sizes"].dropna()
    assert len(half) >= 25  # every 5th step from step 5 on (step 0 has no plan)
    h = np.array([np.asarray(list(v), float) for v in half.iloc[-1]])  # (N + 1, 3) along the horizon
    assert h[0].max() < 1e-3 < h[1].min() and np.all(np.diff(h[:, 2]) >= -1e-9)  # s_0 = 0, then it grows
    for path in ("/world/quadrotor", "/world/rotors", "/world/wind", "/world/path"):
        assert len(store.reader(index="step", contents=path).to_pandas()) > 0, path
    for d in dirs:
        sm = _summary(d)
        assert sm["violations"] == 0 and sm["consistency_losses"] == 0, d
        df = steps_frame(d)
        assert not df["solved"].iloc[0] and df["solved"].iloc[1:].all(), d  # only the prior step is infeasible
        for name in ("inv_mass", "wind_ax", "wind_ay"):  # theta* in Theta_k at every step
            th = df[f"theta_true_{name}"]
            assert ((df[f"theta_lo_{name}"] <= th + 1e-12) & (th <= df[f"theta_hi_{name}"] + 1e-12)).all()
        assert sm["learning"]["inv_mass"]["width_ratio"] > 5  # and it learns (1/m: prior width 10)
        assert np.abs(df[["x_roll", "x_pitch"]]).max().max() < 0.3
        assert abs(df["x_z"].iloc[-1] - 0.8) < 0.05 and np.abs(df[["x_x", "x_y"]].iloc[-1]).max() < 0.1
        np.testing.assert_allclose(df["theta_true_wind_ax"], 0.01 / 0.032, rtol=1e-12)
        des = __import__("json").loads((d / "design.json").read_text())
        assert des["H_x"].__len__() < 200 and des["lam"] <= 0.8 + 1e-9  # the product X0: 136 facets


def test_direct_nominal_mpc_flies_wind(tmp_path):
    d = tmp_path / "nom"
    run_experiment(compose_config(["plant=quadrotor", "controller=nominal_mpc", "scenario=wind", "runner.steps=100",
                                   "logging.rerun=false", "logging.print_summary=false"]), d, quiet=True)
    sm = _summary(d)
    assert sm["violations"] == 0 and sm["infeasible"] == 0


def test_direct_rotor_failure_at_10_hz_breaks_the_rate_bound_for_any_controller():
    """Why the direct architecture does not fly rotor_failure at the code's 10 Hz: a 30 % drop of rotor 2 under the
    hover thrusts spins the body past the +-pi/2 rad/s rate bound within one MPC period (no input of that period can
    react); at 50 Hz the same drop stays inside it."""
    from rlc_cli.plants import quadrotor as qd
    p = qd.CrazyflieParams(m=0.032)
    x0, f = qd.hover_state((0.0, 0.0, 0.8)), qd.trim_thrusts(p)
    eps = np.array([1.0, 0.7, 1.0, 1.0])
    x10, _ = qd.simulate_hold(x0, f, 0.1, p, m=0.032, eps=eps, a_ext=np.zeros(3), h=0.001)
    x50, _ = qd.simulate_hold(x0, f, 0.02, p, m=0.032, eps=eps, a_ext=np.zeros(3), h=0.001)
    assert np.abs(x10[qd.IP:qd.IQ + 1]).min() > 4.0 > np.pi / 2  # |p|, |q| = 4.6 rad/s
    assert np.abs(x50[qd.IP:qd.IR + 1]).max() < 1.0 < np.pi / 2


def test_direct_tube_designs_are_refused_with_a_named_error(tmp_path, monkeypatch):
    """The SDP design with lam=auto is refused at once (intractable in 12-D); the block design of a rotor failure
    fails with the coupling named (eps_r mixes rotor r's thrust into the torques: X0 contracts only by ~3)."""
    monkeypatch.chdir(tmp_path)
    import time
    t0 = time.time()
    for ctl in ("robust_tube", "lambda_tube"):
        r = CliRunner().invoke(app, ["run", "plant=quadrotor", "scenario=rotor_failure", f"controller={ctl}",
                                     "controller.design=sdp", "runner.cache_dir=null"])
        assert r.exit_code == 2, r.output
        assert "controller.lam" in r.output and "intractable" in r.output
    assert time.time() - t0 < 30  # refused at once, never a hang
    r = CliRunner().invoke(app, ["run", "plant=quadrotor", "scenario=rotor_failure", "controller=lambda_tube",
                                 "controller.lam=0.9", "runner.cache_dir=null"])
    assert r.exit_code == 2, r.output
    assert "contracts only by" in r.output and "couples the plant's blocks" in r.output
    assert "plant=quadrotor_decoupled" in r.output
    for ctl in ("homothetic_tube",):  # built on X0's vertices (n <= 4); EHT and FT fly it (test_direct_tubes.py)
        r = CliRunner().invoke(app, ["run", "plant=quadrotor", "scenario=wind", f"controller={ctl}"])
        assert r.exit_code == 2 and "needs the vertices of X0" in r.output, r.output
    r = CliRunner().invoke(app, ["run", "plant=quadrotor_decoupled", "controller=lambda_tube",
                                 "controller.design=block", "runner.cache_dir=null"])
    assert r.exit_code == 2 and "controller.design" in r.output, r.output
    assert not (tmp_path / "runs").exists()


def test_block_design_is_block_diagonal_admissible_and_contractive():
    """core.design.block_design on the direct wind model: K is block diagonal in the virtual inputs v = T f, X0 is
    a product (no facet mixes blocks), lies in the constraints (c_r <= the margin at hover) and contracts by lambda at
    every vertex of Theta_0 (the LP check of design_tube, and sampled points of X0 mapped by A_cl(theta))."""
    from rlc_cli.core.design import block_design, design_tube
    from rlc_cli.core.polytope import Polytope
    from rlc_cli.runner import build_plant, control_problem, weights
    rc = compose_config(["plant=quadrotor", "scenario=wind", "controller=lambda_tube"])
    plant, _ = build_plant(rc)
    pr = control_problem(rc, plant)
    Q, R = weights(rc, pr)
    blocks, T, shares = plant.design_blocks()
    th = 0.5 * (pr.theta_lo + pr.theta_hi)
    K, P, H = block_design(pr.model, pr.constraints, pr.theta_vertices, pr.x_ref, th, blocks, T, Q, R, 0.8, 0.7,
                           shares, pr.x_bounds, pr.u_bounds)
    Kv = T @ K
    for S, j in blocks:
        other = [i for i in range(12) if i not in S]
        assert np.abs(Kv[j, other]).max() < 1e-9 * np.abs(Kv[j]).max()
    owner = [{b for b, (S, _) in enumerate(blocks) if np.any(np.abs(row[list(S)]) > 0)} for row in H]
    assert all(len(o) == 1 for o in owner)
    d = design_tube(pr.model, pr.constraints, pr.theta_vertices, pr.W, Q, R, pr.x_ref, th, 0.8, 10.0, K=K, P=P,
                    H_x=H)
    assert d.lam <= 0.8 + 1e-7
    u_d = pr.model.steady_input(th, pr.x_ref)
    margin = pr.constraints.f - pr.constraints.F @ pr.x_ref - pr.constraints.G @ u_d
    assert np.all(d.c <= margin + 1e-9)
    from scipy.optimize import linprog
    rng = np.random.default_rng(0)
    assert Polytope(H, np.ones(H.shape[0])).is_bounded()
    for tv in pr.theta_vertices:  # boundary points of X0 (LP maximisers in random directions) land in lam X0
        Acl = pr.model.A_of(tv) + pr.model.B_of(tv) @ K
        for _ in range(20):
            direc = rng.normal(size=12)
            res = linprog(-direc, A_ub=H, b_ub=np.ones(H.shape[0]), bounds=(None, None), method="highs")
            assert res.status == 0
            assert np.max(H @ Acl @ res.x) <= 0.8 + 1e-7
    for tv in pr.theta_vertices:  # the terminal weight decreases at every vertex
        Acl = pr.model.A_of(tv) + pr.model.B_of(tv) @ K
        assert np.linalg.eigvalsh(Acl.T @ P @ Acl - P + Q + K.T @ R @ K).max() <= 1e-6 * np.abs(P).max()


def test_direct_disturbance_axes_set_w_and_the_truth():
    from rlc_cli.runner import build_plant
    for axes, xy in (("z", 0.0), ("xyz", 0.384)):
        plant, _ = build_plant(compose_config(["plant=quadrotor", "scenario=wind", f"plant.disturbance_axes={axes}"]))
        np.testing.assert_allclose(plant.a_true, [xy, xy, 0.384])
        np.testing.assert_allclose(plant.w_max[3:6], (np.array([xy, xy, 0.384]) + 0.1) * 0.1)
        a = np.array([plant.disturbance_accel(np.random.default_rng(s)) for s in range(50)])
        assert np.all(np.abs(a) <= plant.a_true + 1e-15) and (xy == 0.0) == bool(np.all(a[:, :2] == 0))


def test_recording_has_pose_rotors_path_events_and_tube(tmp_path):
    rc = compose_config([*DEC, *SCEN["rotor_failure"], "scenario.at=2.0", "runner.steps=40",
                         f"runner.cache_dir={tmp_path / 'cache'}"])
    run_experiment(rc, tmp_path / "run", quiet=True)
    store = rr.chunk.RrdReader(str(tmp_path / "run" / "recording.rrd")).stream().collect()
    world = store.reader(index="step", contents="/world/**").to_pandas()
    cols = set(world.columns)
    for c in ("/world/quadrotor:Transform3D:translation", "/world/quadrotor:Transform3D:quaternion",
              "/world/rotors:Arrows3D:vectors", "/world/rotors:Arrows3D:origins", "/world/path:LineStrips3D:strips",
              "/world/tube:Boxes3D:half_sizes", "/world/wind:Arrows3D:vectors",
              "/world/prediction:LineStrips3D:strips"):
        assert c in cols, c
    tr = world.dropna(subset=["/world/quadrotor:Transform3D:translation"]).sort_values("step")
    assert len(tr) == 40
    df = steps_frame(tmp_path / "run")
    xyz = np.array([np.asarray(v[0]) for v in tr["/world/quadrotor:Transform3D:translation"]])
    np.testing.assert_allclose(xyz, df[["x_x", "x_y", "x_z"]].to_numpy(), atol=1e-6)
    rot = world.dropna(subset=["/world/rotors:Arrows3D:vectors"]).sort_values("step")
    vec = [np.stack([np.asarray(a, float) for a in v]) for v in rot["/world/rotors:Arrows3D:vectors"]]
    assert all(v.shape == (4, 3) for v in vec)
    late = vec[-1]  # rotor 2 at 70 %: its arrow is shorter than the others
    norms = np.linalg.norm(late, axis=1)
    assert norms[1] == pytest.approx(0.7 * norms[0], rel=1e-6)
    logs = store.reader(index="step", contents="/log").to_pandas()
    text = " ".join(str(t) for t in logs["/log:TextLog:text"])
    assert "rotor 2 at 70 %" in text and "breach" in text
    truth = store.reader(index="step", contents="/truth/**").to_pandas()
    assert "/truth/yaw:Scalars:scalars" in truth.columns


def test_scenarios_refuse_plants_without_rotors(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for sc in ("wind", "rotor_failure", "power_loss"):
        r = CliRunner().invoke(app, ["run", "plant=linear", f"scenario={sc}"])
        assert r.exit_code == 2 and "scenario" in r.output, r.output
    r = CliRunner().invoke(app, ["run", "plant=quadrotor_decoupled", "scenario=rotor_failure", "scenario.rotor=5"])
    assert r.exit_code == 2 and "scenario.rotor" in r.output
    assert not (tmp_path / "runs").exists()


def test_sweep_over_scenarios_on_the_default_plant(tmp_path, monkeypatch):
    """The issue's sweep (default altitude plant, all four scenarios, three controllers) validates and runs; a tube
    that cannot be feasible at the prior (robust_tube under power_loss) is a warning and a counted result."""
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["run", "-m", "scenario=mass_drop,wind,rotor_failure,power_loss",
                                 "controller=nominal_mpc,robust_tube,lambda_tube", "runner.steps=15",
                                 "logging.rerun=false", "logging.print_summary=false"])
    assert r.exit_code == 0, r.output
    sums = [pd.read_json(p, typ="series") for p in (tmp_path / "runs" / "multirun").glob("*/*/*/summary.json")]
    assert len(sums) == 12
    assert {(s["scenario"], s["controller"]) for s in sums} == {
        (a, b) for a in ("mass_drop", "wind", "rotor_failure", "power_loss")
        for b in ("nominal_mpc", "robust_tube", "lambda_tube")}
    assert all(s["violations"] == 0 for s in sums)
    rob = next(s for s in sums if s["scenario"] == "power_loss" and s["controller"] == "robust_tube")
    assert rob["infeasible"] == 15  # infeasible at every step near the reference: reported, not hidden


def test_relinearised_hover_input_shrinks_the_tube_and_is_otherwise_the_same_qp(tmp_path):
    """Fix 2 (the flight code) takes the hover-thrust uncertainty out of the tube; at the reference, with
    the same set, its planned tube is smaller, and with eta = 0 both readings are the same QP."""
    from rlc_cli.runner import build_controller, build_plant, control_problem
    outs = {}
    for h in ("rigorous", "relinearised"):
        rc = compose_config(["scenario=power_loss", "controller.lam=0.6", f"controller.hover_input={h}",
                             f"runner.cache_dir={tmp_path / 'cache'}"])
        plant, _ = build_plant(rc)
        pr = control_problem(rc, plant)
        ctl, _, _ = build_controller(rc, plant, pr, tmp_path / "cache")
        tb = 0.5 * (pr.theta_lo + pr.theta_hi)
        for eta in (0.0, 2.0):
            prm = ctl.params_for(pr.x_ref, tb, tb, np.full(1, eta))
            res = ctl.qp.solve(prm)
            assert res.solved, (h, eta, res.status)
            outs[(h, eta)] = (res.z[ctl.i_v], ctl.planned_tube(res.z, prm[ctl.o_rho:ctl.o_rho + ctl.n_H],
                                                                np.full(1, eta), prm[ctl.o_eu0:]))
    assert outs[("rigorous", 0.0)][0] == pytest.approx(outs[("relinearised", 0.0)][0], abs=1e-7)
    np.testing.assert_allclose(outs[("rigorous", 0.0)][1], outs[("relinearised", 0.0)][1], atol=1e-9)
    assert np.all(outs[("relinearised", 2.0)][1] <= outs[("rigorous", 2.0)][1] + 1e-9)
    assert outs[("relinearised", 2.0)][1][-1] < 0.8 * outs[("rigorous", 2.0)][1][-1]


def test_direct_bench_writes_ratios_from_the_same_run(tmp_path):
    """`rlc bench --plant direct` in miniature: both controllers timed in lock-step, the ratios computed from the
    medians of this run, the result file written; a wrong --plant exits 2."""
    import json
    from rlc_cli.tasks.bench import run_direct_bench
    res = run_direct_bench(steps=8, warmup=1, out_dir=tmp_path, quiet=True)
    saved = json.loads((tmp_path / next(p.name for p in tmp_path.glob("bench-direct-*.json"))).read_text())
    assert saved["qp_size"] == {"lc": [80, 776], "nominal": [332, 892]} and saved["design"]["facets"] == 136
    assert saved["lc_qp_form"] == "condensed"
    w = saved["wall_ms"]
    assert saved["ratio_median_wall"] == pytest.approx(w["lc"]["median"] / w["nominal"]["median"])
    assert w["lc"]["n"] == w["nominal"]["n"] == 8 and saved["solved"]["nominal"] == 8
    assert saved["solved"]["lc"] >= 7  # an episode's first step (the prior) is infeasible
    assert saved["target"]["ratio_median_le"] == 2.0 and saved["target"]["met"] == (res["ratio_median_wall"] <= 2)
    r = CliRunner().invoke(app, ["bench", "--plant", "decoupled"])
    assert r.exit_code == 2 and "--plant" in r.output
