"""Experiments at scale: launchers, rlc ls/diff/tag/resume/view/plot, named experiments."""
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import rerun as rr
from typer.testing import CliRunner

from rlc_cli.analysis import figures
from rlc_cli.analysis.runs import config_diff, find_runs, load_run, metric_deltas
from rlc_cli.cli import app

QUIET = ["logging.print_summary=false"]


def invoke(*args):
    return CliRunner().invoke(app, list(args))


def _rlc_cmd():
    rlc = Path(sys.executable).with_name("rlc")
    return [str(rlc)] if rlc.exists() else [sys.executable, "-c", "from rlc_cli.cli import main; main()"]


def test_submitit_local_sweep_and_ls(proj):
    """Two jobs (two controllers, seed 1): submitit's local executor starts one Python process per job (about 7 s
    CPU each, start-up and job, measured at load 5), and what is checked, jobs run through submitit and listed by
    `rlc ls` with their controller and seed, does not need more of them."""
    r = invoke("run", "-m", "hydra/launcher=submitit_local", "controller=nominal_mpc,lambda_tube", "seed=1",
               "runner.steps=15", *QUIET)
    assert r.exit_code == 0, r.output
    out = invoke("ls", "runs", "--plain")
    lines = [ln.split("\t") for ln in out.output.strip().splitlines()]
    assert lines[0][:3] == ["run", "status", "controller"]  # the header row
    lines = lines[1:]
    assert len(lines) == 2 and {ln[1] for ln in lines} == {"COMPLETED"}
    assert sorted((ln[2], ln[4]) for ln in lines) == [("lambda_tube", "1"), ("nominal_mpc", "1")]
    assert list((proj / "runs" / "multirun").glob("*/*/.submitit"))  # really went through submitit


BOOM = '''
import numpy as np
from pydantic import BaseModel, ConfigDict
from rlc_cli.core.contracts import Decision


class Boom:
    class Config(BaseModel):
        model_config = ConfigDict(extra="forbid")
        name: str = "boom"
        description: str = ""
        fail_at: int = -1

    def __init__(self, problem, cfg):
        self.pr, self.cfg = problem, cfg

    def reset(self, x0, iteration):
        pass

    def step(self, k, x):
        if k == self.cfg.fail_at:
            raise RuntimeError(f"boom at step {k}")
        th = 0.5 * (self.pr.theta_lo + self.pr.theta_hi)
        return Decision(u=self.pr.model.steady_input(th, self.pr.x_ref))

    def end_iteration(self, trace):
        pass
'''


def test_a_second_joblib_sweep_in_one_process_runs_in_its_own_setting(proj, monkeypatch):
    """Two joblib sweeps in one process, each checked in full.

    The first, in its own working directory: four jobs (two controllers x two seeds), each a job directory with a
    COMPLETED meta.json and a recording. The second, in another working directory with a plugin controller on
    sys.path and RLC_CONFIG_PATH: one of its four jobs fails, the other three are kept, COMPLETED and whole.

    Loky workers outlive a sweep and were reused by the next one in the same process (a test session) with the
    first sweep's sys.path, environment and working directory: the plugin controller of the second sweep did not
    import ("invalid config", no job ran). `rlc run` now stops the workers when its sweep ends.

    The four-job sweep had a test of its own in test_cli.py, and the failing-job sweep was flown a second time by a
    test of its own, in a process with no sweep before it (which a test session under xdist does not guarantee
    anyway): here the two sweeps check all three things, with two loky pools started instead of four."""
    first = proj / "first"
    first.mkdir()
    monkeypatch.chdir(first)
    r = invoke("run", "-m", "controller=nominal_mpc,lambda_tube", "seed=0,1", "hydra/launcher=joblib",
               "hydra.launcher.n_jobs=2", "runner.steps=12", *QUIET)
    assert r.exit_code == 0, r.output
    jobs = sorted((first / "runs" / "multirun").glob("*/*/*_*"))
    assert len(jobs) == 4, jobs
    metas = [json.loads((j / "meta.json").read_text()) for j in jobs]
    assert {m["status"] for m in metas} == {"COMPLETED"}
    assert sorted((m["controller"], m["seed"]) for m in metas) == [("lambda_tube", 0), ("lambda_tube", 1),
                                                                  ("nominal_mpc", 0), ("nominal_mpc", 1)]
    assert len({m["pid"] for m in metas}) >= 1
    assert all((j / "recording.rrd").is_file() for j in jobs)
    assert all(pq.read_table(j / "steps" / "iter-0000.parquet").num_rows == 12 for j in jobs)
    monkeypatch.chdir(proj)
    _boom_sweep(proj, monkeypatch)


def _boom_sweep(proj, monkeypatch):
    pkg = proj / "boom_pkg"
    (pkg / "conf" / "controller").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "ctl.py").write_text(BOOM)
    (pkg / "conf" / "controller" / "boom.yaml").write_text("_target_: boom_pkg.ctl.Boom\nname: boom\nfail_at: -1\n")
    monkeypatch.setenv("RLC_CONFIG_PATH", str(pkg / "conf"))
    monkeypatch.setenv("PYTHONPATH", str(proj) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.syspath_prepend(str(proj))
    r = invoke("run", "-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", "controller=boom",
               "controller.fail_at=-1,-2,-3,4", "runner.steps=10", "logging.rerun=false", *QUIET)
    assert r.exit_code != 0  # Hydra reports the failed job after the batch
    lines = [ln.split("\t") for ln in invoke("ls", "runs", "--plain").output.strip().splitlines()[1:]]
    assert sorted(ln[1] for ln in lines) == ["COMPLETED", "COMPLETED", "COMPLETED", "FAILED"]
    failed = invoke("ls", "runs", "--status", "failed", "--plain").output.strip().splitlines()[1:]
    assert len(failed) == 1 and "RuntimeError: boom at step 4" in failed[0]
    for ln in lines:
        if ln[1] == "COMPLETED":
            run = proj / "runs" / ln[0]
            assert pq.read_table(run / "steps" / "iter-0000.parquet").num_rows == 10


def test_a_sweep_jobs_errors_survive_the_process_pool():
    """A joblib job's failure comes back to the sweep pickled (Hydra keeps it as the job's return value): one that
    cannot be unpickled made loky declare the pool broken and kill the jobs still running (the flaky sweep test
    above lost a job that way under load)."""
    import pickle

    from rlc_cli.runner.rundir import RunDirLocked, RunDirUnwritable
    from rlc_cli.runner.task import SweepJobFailed
    e = pickle.loads(pickle.dumps(SweepJobFailed({"kind": "controller_error", "iteration": 0, "step": 4,
                                                  "message": "boom"}, {"iterations": 1, "total_cost": 2.0})))
    assert isinstance(e, SweepJobFailed) and e.failure["step"] == 4 and e.summary["total_cost"] == 2.0
    assert str(e) == "controller_error at iteration 0 step 4: boom"
    u = pickle.loads(pickle.dumps(RunDirUnwritable("/r", OSError(28, "No space left on device"), code=1,
                                                   what="runner.cache_dir")))
    assert (type(u), u.code, u.reason, str(u)) == (RunDirUnwritable, 1, "No space left on device",
                                                    "cannot write runner.cache_dir /r: No space left on device")
    locked = pickle.loads(pickle.dumps(RunDirLocked("run directory r is in use", code=2)))
    assert type(locked) is RunDirLocked and locked.code == 2


def test_resume_after_sigkill_matches_an_uninterrupted_run(proj):
    """A real `rlc run` process killed (SIGKILL) once two of its four iterations are written, resumed, equals the
    uninterrupted run column by column. 100 steps an iteration: the kill lands with two iterations (about a second)
    still to fly, and resuming replays and merges what is not a matter of length. The uninterrupted run is the
    reference only, so it runs in-process (no second interpreter's start-up)."""
    steps = 100
    common = ["runner.iterations=4", f"runner.steps={steps}", "seed=3", *QUIET]
    full = invoke("run", *common, "hydra.run.dir=runs/full")
    assert full.exit_code == 0, full.output[-2000:]
    p = subprocess.Popen(_rlc_cmd() + ["run", *common, "hydra.run.dir=runs/killed"], cwd=proj,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    meta_p = proj / "runs" / "killed" / "meta.json"
    deadline = time.time() + 120
    while time.time() < deadline:
        try:
            if json.loads(meta_p.read_text()).get("iterations_done", 0) >= 2:
                break
        except (OSError, ValueError):
            pass
        assert p.poll() is None, "finished before it could be killed"
        time.sleep(0.005)
    os.kill(p.pid, signal.SIGKILL)
    p.wait(timeout=30)
    assert load_run(proj / "runs" / "killed").status == "KILLED"
    r = invoke("resume", str(proj / "runs" / "killed"))
    assert r.exit_code == 0, r.output
    meta = json.loads(meta_p.read_text())
    assert meta["status"] == "COMPLETED" and meta["resumed"] and meta["recording_merge"] == "merged"
    for i in range(4):
        a = pq.read_table(proj / "runs" / "full" / "steps" / f"iter-{i:04d}.parquet")
        b = pq.read_table(proj / "runs" / "killed" / "steps" / f"iter-{i:04d}.parquet")
        assert a.schema.equals(b.schema, check_metadata=False)
        for col in a.column_names:
            if col in ("run_id", "solve_ms"):  # the run's own id; wall-clock timings
                continue
            assert a.column(col).to_pylist() == b.column(col).to_pylist(), (i, col)
    it_a = pq.read_table(proj / "runs" / "full" / "iterations.parquet").to_pydict()
    it_b = pq.read_table(proj / "runs" / "killed" / "iterations.parquet").to_pydict()
    assert it_a["cost"] == it_b["cost"]
    store = rr.chunk.RrdReader(str(proj / "runs" / "killed" / "recording.rrd")).stream().collect()
    df = store.reader(index="step", contents="/state/z").to_pandas()
    assert sorted(df["step"].unique().tolist()) == list(range(4 * steps))
    verify = subprocess.run([str(Path(sys.executable).with_name("rerun")), "rrd", "verify",
                             str(proj / "runs" / "killed" / "recording.rrd")], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr[-1000:]


def test_diff_tag_and_ls_filters(proj):
    for args in (["controller.horizon=15", "seed=1"], ["controller.horizon=25", "seed=2"]):
        assert invoke("run", *args, "runner.steps=20", "logging.rerun=false", *QUIET).exit_code == 0
    a, b = find_runs(proj / "runs")
    changes = {k: (va, vb) for k, va, vb in config_diff(a, b)}
    assert changes == {"controller.horizon": (15, 25), "seed": (1, 2)}
    deltas = {k: d for k, _, _, d in metric_deltas(a, b)}
    assert deltas["total_cost"] == pytest.approx(b.summary["total_cost"] - a.summary["total_cost"])
    out = invoke("diff", str(a.path), str(b.path)).output
    assert "controller.horizon" in out and "seed" in out and "total_cost" in out and "plant.mass" not in out
    assert invoke("tag", str(b.path), "baseline").exit_code == 0
    tagged = invoke("ls", "runs", "--tag", "baseline", "--plain").output.strip().splitlines()[1:]
    assert len(tagged) == 1 and "baseline" in tagged[0] and "seed=2" in tagged[0]
    where = invoke("ls", "runs", "--where", "controller.horizon=15", "--plain").output.strip().splitlines()[1:]
    assert len(where) == 1 and "seed=1" in where[0]
    assert json.loads((b.path / "meta.json").read_text())["tags"] == ["baseline"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _other_ip():
    try:
        out = subprocess.run(["hostname", "-I"], capture_output=True, text=True, timeout=5).stdout.split()
    except OSError:
        return None
    return next((ip for ip in out if not ip.startswith("127.") and ":" not in ip), None)


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    """One short run with a recording and no parquet files (all `rlc view` reads), for both viewer tests."""
    run = tmp_path_factory.mktemp("view") / "run"
    r = invoke("run", "runner.steps=5", "logging.parquet=false", f"hydra.run.dir={run}",
               f"runner.cache_dir={run.parent / 'cache'}", *QUIET)
    assert r.exit_code == 0, r.output
    assert (run / "recording.rrd").is_file() and not (run / "steps").exists()
    return run


def test_view_web_binds_loopback_only(proj, recorded_run):
    run = recorded_run
    port, grpc = _free_port(), _free_port()
    env = {**os.environ, "HOME": str(proj)}  # the viewer writes its analytics settings under HOME
    p = subprocess.Popen(_rlc_cmd() + ["view", str(run), "--web", "--port", str(port), "--grpc-port", str(grpc)],
                         cwd=proj, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        body, deadline = None, time.time() + 60
        while time.time() < deadline and body is None:
            try:
                body = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2).read()
            except OSError:
                time.sleep(0.3)
        assert body and b"<html" in body.lower()
        ip = _other_ip()
        if ip:
            with pytest.raises(OSError):
                urllib.request.urlopen(f"http://{ip}:{port}/", timeout=2)
    finally:
        p.terminate()
        p.wait(timeout=30)


def test_view_without_display_suggests_web(recorded_run, monkeypatch):
    run = recorded_run
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    r = invoke("view", str(run))
    assert r.exit_code == 1 and "--web" in r.output


def test_plot_data_matches_the_parquet(proj):
    assert invoke("run", "-m", "controller=lambda_tube,robust_tube", "runner.iterations=2", "runner.steps=30",
                  "logging.rerun=false", *QUIET).exit_code == 0
    sweep = next((proj / "runs" / "multirun").glob("*/*"))
    runs = find_runs(sweep)
    data = figures.load(runs)
    tabs = [d.steps for d in data]
    fig = figures.render("trajectory", data)
    ax_z = fig.axes[0]
    for line, t in zip(ax_z.get_lines()[:2], tabs):  # one method each: the line is the run's z over both iterations
        np.testing.assert_array_equal(line.get_ydata(), t["x_z"])
        assert np.all(np.diff(line.get_xdata()) > 0)
    assert sorted(ln.get_ydata()[0] for ln in ax_z.get_lines()[2:]) == [0.1, 0.8]  # z_min and the reference
    fig = figures.render("parameters", data)
    coll = fig.axes[0].collections[0]
    ys = np.concatenate([p.vertices[:, 1] for p in coll.get_paths()])
    assert ys.min() == pytest.approx(min(tabs[0]["theta_lo_inv_mass"]))
    assert ys.max() == pytest.approx(max(tabs[0]["theta_hi_inv_mass"]))
    fig = figures.render("cost", data)
    it = pq.read_table(runs[0].path / "iterations.parquet").to_pydict()
    np.testing.assert_allclose(fig.axes[0].get_lines()[0].get_ydata(), it["cost"])
    for kind in figures.KINDS:
        out = proj / f"{kind}.png"
        r = invoke("plot", str(sweep), "--kind", kind, "-o", str(out))
        if kind == "tube":  # no recording (logging.rerun=false): the message says how to record the tube
            assert r.exit_code == 1 and "logging.tube_states" in r.output, r.output
            continue
        assert r.exit_code == 0, r.output
        assert out.stat().st_size > 5000 and out.read_bytes()[:4] == b"\x89PNG"


def test_named_experiment(proj):
    r = invoke("run", "+experiment=thesis_mass", "runner.steps=20", "logging.rerun=false", *QUIET)
    assert r.exit_code == 0, r.output
    meta = json.loads(next((proj / "runs").glob("2*/*/meta.json")).read_text())
    assert meta["experiment"] == {"name": "thesis_mass", "version": 1,
                                  "description": meta["experiment"]["description"]}
    assert meta["controller"] == "lambda_tube"


def test_ray_launcher_where_installed(proj):
    pytest.importorskip("hydra_plugins.hydra_ray_launcher", reason="hydra-ray-launcher not installed (extra [ray])")
    r = invoke("run", "-m", "hydra/launcher=ray", "+hydra.launcher.ray.init.num_cpus=2", "seed=0,1",
               "runner.steps=10", *QUIET)
    assert r.exit_code == 0, r.output
    assert len(list((proj / "runs" / "multirun").glob("*/*/*/meta.json"))) == 2


@pytest.mark.parametrize("over,keep", [
    (["+experiment=raempc_brake", "seed=3", "runner.iterations=12"], 7),  # continuous: the state carries over
    (["+experiment=sqp_ilc_msd", "runner.iterations=6"], 3),  # multi-trial iterations (restoration in iteration 0)
    (["plant=quadrotor_decoupled", "scenario=rotor_failure", "scenario.at=2", "runner.steps=30",
      "runner.iterations=3"], 1),  # a projecting plant: x_ is the 12-state truth, y_ the measurement
])
def test_resume_reproduces_the_learning_and_quadrotor_runs(tmp_path, over, keep):
    import shutil

    import pandas as pd
    from rlc_cli.compose import compose_config
    from rlc_cli.runner import run_experiment
    rc = compose_config([*over, "logging.rerun=false", f"runner.cache_dir={tmp_path / 'cache'}"])
    a, b = tmp_path / "a", tmp_path / "b"
    run_experiment(rc, a, quiet=True)
    shutil.copytree(a, b)
    for f in sorted((b / "steps").glob("iter-*.parquet"))[keep:]:
        f.unlink()
    m = json.loads((b / "meta.json").read_text())
    (b / "meta.json").write_text(json.dumps({**m, "status": "RUNNING"}))
    run_experiment(rc, b, quiet=True, resume=True)
    fa, fb = sorted((a / "steps").glob("*.parquet")), sorted((b / "steps").glob("*.parquet"))
    assert len(fa) == len(fb)
    for x, y in zip(fa, fb):
        da, db = pd.read_parquet(x), pd.read_parquet(y)
        cols = [c for c in da.columns if c.startswith(("x_", "y_", "u_", "w_", "theta_", "c_")) or c == "stage_cost"]
        pd.testing.assert_frame_equal(da[cols], db[cols])
    assert len(pd.read_parquet(b / "iterations.parquet")) == len(pd.read_parquet(a / "iterations.parquet"))
    assert json.loads((b / "meta.json").read_text())["status"] == "COMPLETED"
