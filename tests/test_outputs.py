"""Run outputs: exact parquet contents, the Rerun recording read back, crash safety under SIGKILL."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import rerun as rr

from rlc_cli.runner import run_experiment

EXPECTED = {
    "run_id": pa.string(), "iteration": pa.int32(), "step": pa.int32(), "t": pa.float64(),
    "x_z": pa.float64(), "x_z_dot": pa.float64(), "u_thrust": pa.float64(), "u_applied_thrust": pa.float64(),
    "w_z": pa.float64(), "w_z_dot": pa.float64(),
    "theta_true_inv_mass": pa.float64(), "theta_hat_inv_mass": pa.float64(), "theta_lo_inv_mass": pa.float64(),
    "theta_hi_inv_mass": pa.float64(), "theta_width": pa.float64(), "stage_cost": pa.float64(),
    "min_constraint_margin": pa.float64(), "violated": pa.bool_(), "in_set": pa.bool_(), "solve_ms": pa.float64(),
    "solver_status": pa.dictionary(pa.int8(), pa.string()), "solved": pa.bool_(), "qp_iterations": pa.int32(),
    "fallback": pa.bool_(), "sme_infeasible": pa.bool_(), "objective": pa.float64(), "rho_t": pa.float64(),
    "tube_s_mean": pa.float64(), "tube_s_max": pa.float64(), "tube_s": pa.list_(pa.float64(), 21),
}


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    from rlc_cli.compose import compose_config
    d = tmp_path_factory.mktemp("run")
    rc = compose_config(["runner.iterations=2", "runner.steps=15", "seed=7",
                         f"runner.cache_dir={tmp_path_factory.mktemp('cache')}"])
    rows = []
    summary = run_experiment(rc, d, quiet=True, trace=rows)
    return d, rows, summary


def test_parquet_schema_rows_and_values(small_run):
    d, rows, summary = small_run
    files = sorted((d / "steps").glob("iter-*.parquet"))
    assert [f.name for f in files] == ["iter-0000.parquet", "iter-0001.parquet"]
    table = pa.concat_tables([pq.read_table(f) for f in files])
    assert table.num_rows == 2 * 15 == len(rows)
    assert {f.name: f.type for f in table.schema} == EXPECTED
    assert pq.read_schema(files[0]).metadata[b"rlc.schema_version"] == b"1"
    got = table.to_pylist()
    for a, b in zip(got, rows):
        for k, v in b.items():
            if k == "tube_s":
                np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(v))
            elif isinstance(v, float) and np.isnan(v):
                assert np.isnan(a[k])
            else:
                assert a[k] == v, k
    it = pq.read_table(d / "iterations.parquet").to_pylist()
    assert [r["iteration"] for r in it] == [0, 1]
    assert sum(r["cost"] for r in it) == pytest.approx(summary["total_cost"], rel=1e-12)
    assert sum(r["stage_cost"] for r in rows) == pytest.approx(summary["total_cost"], rel=1e-12)
    assert json.loads((d / "summary.json").read_text())["violations"] == summary["violations"]


def test_rrd_reads_back_with_expected_entities(small_run):
    d, rows, _ = small_run
    store = rr.chunk.RrdReader(str(d / "recording.rrd")).stream().collect()
    for contents, cols in (("/state/**", ["/state/z:Scalars:scalars", "/state/z_dot:Scalars:scalars",
                                          "/state/z/bounds:Scalars:scalars"]),
                           ("/input/**", ["/input/thrust:Scalars:scalars"]),
                           ("/parameter/**", [f"/parameter/inv_mass/{k}:Scalars:scalars"
                                              for k in ("true", "hat", "lower", "upper")]),
                           ("/solver/**", ["/solver/solve_ms:Scalars:scalars"]),
                           ("/tube/s_mean", ["/tube/s_mean:Scalars:scalars"])):
        df = store.reader(index="step", contents=contents).to_pandas()
        for c in cols:
            assert c in df.columns, (c, list(df.columns))
            assert df[c].notna().sum() == len(rows), c
    df = store.reader(index="step", contents="/state/**").to_pandas().sort_values("step")
    z = np.array([v[0] for v in df["/state/z:Scalars:scalars"]])
    np.testing.assert_allclose(z, [r["x_z"] for r in rows])
    assert sorted(df["step"].unique().tolist()) == list(range(30))
    world = store.reader(index="step", contents="/world/**").to_pandas()
    assert "/world/quadrotor:Transform3D:translation" in world.columns
    logs = store.reader(index="step", contents="/log").to_pandas()
    assert any("run finished" in str(t) for t in logs["/log:TextLog:text"])


def test_sigkill_in_iteration_2_keeps_iterations_0_and_1(tmp_path):
    """A real `rlc run` process killed (SIGKILL) once two iterations are written. 100 steps an iteration (a fraction
    of a second each): the kill lands with up to six iterations still to fly, and what is checked (the written
    iterations whole, the run not COMPLETED, the footerless recording readable) does not depend on their length."""
    steps = 100
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-c", "from rlc_cli.cli import main; main()", "run", "runner.iterations=8",
           f"runner.steps={steps}", "logging.print_summary=false", f"runner.cache_dir={tmp_path / 'cache'}"]
    p = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        meta_path = None
        while time.time() < deadline:
            metas = list((tmp_path / "runs").glob("2*/*/meta.json")) if (tmp_path / "runs").exists() else []
            if metas:
                meta_path = metas[0]
                try:
                    if json.loads(meta_path.read_text()).get("iterations_done", 0) >= 2:
                        break
                except json.JSONDecodeError:
                    pass
            if p.poll() is not None:
                pytest.fail("the run ended before it could be killed")
            time.sleep(0.005)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    run_dir = meta_path.parent
    meta = json.loads(meta_path.read_text())
    assert meta["status"] == "RUNNING" and meta["end"] is None  # not COMPLETED: the run did not finish
    assert meta["iterations_done"] >= 2
    for i in (0, 1):
        t = pq.read_table(run_dir / "steps" / f"iter-{i:04d}.parquet")
        assert t.num_rows == steps and set(t.column("iteration").to_pylist()) == {i}
    assert not (run_dir / "summary.json").exists()
    # the recording without a footer still yields every flushed iteration
    with pytest.warns(Warning, match="no footer"):
        store = rr.chunk.RrdReader(str(run_dir / "recording.rrd")).stream().collect()
    df = store.reader(index="step", contents="/state/z").to_pandas()
    assert df["/state/z:Scalars:scalars"].notna().sum() >= 2 * steps
