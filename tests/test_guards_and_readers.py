"""One failure guard for everything the loop calls, readers that take only regular files of bounded depth and size,
and SIGTERM handled as Ctrl-C (issue 27 items 6 and 7, the signals finding; docs/outputs.md, "Guards, readers and
signals").

- A plant that raises, or returns a state or disturbance of the wrong shape, a scenario that raises, and a recorder
  that raises are each a named failed step (`plant_error`, `scenario_error`, `recorder_error`) with summary.json,
  meta.json FAILED, `rlc run` exit 1 and no traceback, exactly like a controller's exception (`controller_error`).
- A meta.json or summary.json nested past the readers' depth bound, larger than their size bound, a FIFO, a
  directory or a symbolic link in place of a run's file is DAMAGED: `rlc ls` lists the run (and every other one),
  `compare` and `plot` go on with the other runs and never wait on a FIFO.
- SIGTERM ends a run INTERRUPTED with the resume hint, and `rlc resume` finishes it.
"""
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from rlc_cli.cli import app
from rlc_cli.compose import compose_config
from rlc_cli.plants.quadrotor_altitude import QuadrotorAltitude
from rlc_cli.runner import run_experiment
from rlc_cli.runner.loop import RunFailed
from rlc_cli.runner.recorders import Parquet

ENV = {"COLUMNS": "250"}
STEPS = 3


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args], env=ENV)


def _no_traceback(r):
    assert "Traceback" not in r.output and (r.exception is None or isinstance(r.exception, SystemExit)), r.output


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


def _overrides(cache, iterations=2, *extra):
    return ["controller=nominal_mpc", f"runner.steps={STEPS}", f"runner.iterations={iterations}", "logging=minimal",
            "logging.print_summary=false", "runner.progress=never", f"runner.cache_dir={cache}", *extra]


def _files(d):
    return json.loads((d / "meta.json").read_text()), json.loads((d / "summary.json").read_text())


def _patch_at(monkeypatch, cls, name, gstep, replace):
    """`cls.name` calls `replace(orig, self, *args)` at its `gstep`-th call (from 0), the original otherwise."""
    orig = getattr(cls, name)
    count = {"n": -1}

    def method(self, *args):
        count["n"] += 1
        return replace(orig, self, *args) if count["n"] == gstep else orig(self, *args)
    monkeypatch.setattr(cls, name, method)


def _raise(exc):
    def replace(orig, self, *args):
        raise exc
    return replace


def _failed_at(d, kind, it, step, message):
    meta, summary = _files(d)
    assert meta["status"] == "FAILED" and meta["failure"]["kind"] == kind, meta
    assert summary["status"] == "FAILED" and summary["failure"]["kind"] == kind
    assert (summary["failure"]["iteration"], summary["failure"]["step"]) == (it, step)
    assert message in summary["failure"]["message"], summary["failure"]
    assert summary["first_breach"]["kind"].startswith(kind)
    iters = pq.read_table(d / "iterations.parquet").to_pydict()
    assert iters["status"][-1] == kind and len(iters["status"]) == it + 1
    last = pq.read_table(d / "steps" / f"iter-{it:04d}.parquet").to_pydict()
    assert last["solver_status"][-1] == kind and len(last["step"]) == step + 1 and last["violated"][-1]
    return meta, summary


# ----------------------------------------------------------------------------------------------- item 6: guards

def test_a_plant_whose_simulate_raises_is_a_named_failed_step(cache, tmp_path, monkeypatch):
    _patch_at(monkeypatch, QuadrotorAltitude, "simulate", STEPS + 1, _raise(ValueError("rotor model diverged")))
    d = tmp_path / "run"
    with pytest.raises(RunFailed, match=r"plant_error at iteration 1 step 1: quadrotor_altitude.simulate raised "
                                        r"ValueError: rotor model diverged"):
        run_experiment(compose_config(_overrides(cache)), d, quiet=True)
    meta, _ = _failed_at(d, "plant_error", 1, 1, "rotor model diverged")
    assert meta["iterations_done"] == 1


@pytest.mark.parametrize("cls_name, method, replace, kind, said", [
    ("plant", "reference", _raise(RuntimeError("schedule lost")), "plant_error",
     "quadrotor_altitude.reference raised RuntimeError: schedule lost"),
    ("plant", "reference", lambda orig, self, t: orig(self, t)[:1], "plant_error",
     "quadrotor_altitude.reference returned a set-point of shape (1,), expected (2,)"),
    ("controller", "set_reference", _raise(ValueError("no such set-point")), "controller_error",
     "nominal_mpc.set_reference raised ValueError: no such set-point"),
])
def test_a_reference_schedule_or_set_reference_that_fails_is_a_named_failed_step(cache, tmp_path, monkeypatch,
                                                                                   cls_name, method, replace, kind,
                                                                                   said):
    """A varying set-point (plant.reference: 0.5 m until 0.1 s, then 0.7 m) that raises or has the wrong size, or a
    controller whose set_reference raises when it changes at step 1, is a named failed step (issue 27 principle
    6), not a traceback."""
    from rlc_cli.controllers.nominal_mpc import NominalMPC
    cls = QuadrotorAltitude if cls_name == "plant" else NominalMPC
    _patch_at(monkeypatch, cls, method, 1, replace)
    d = tmp_path / "run"
    with pytest.raises(RunFailed, match=rf"{kind} at iteration 0 step 1"):
        run_experiment(compose_config(_overrides(cache, 1, "scenario=none", "plant.reference=[[0.0,0.5],[0.1,0.7]]")),
                       d, quiet=True)
    _failed_at(d, kind, 0, 1, said)


@pytest.mark.parametrize("bad, said", [
    (lambda x, w: (x[:1], w), "simulate returned a state of shape (1,), expected (2,)"),
    (lambda x, w: (np.append(x, 0.0), w), "simulate returned a state of shape (3,), expected (2,)"),
    (lambda x, w: (x, w[:1]), "simulate returned a disturbance of shape (1,), expected (2,)"),
    (lambda x, w: x, "simulate returned"),  # not a (state, disturbance) pair
    (lambda x, w: (np.array(["a", "b"]), w), "simulate returned a state that is not numeric"),
])
def test_a_plant_that_returns_the_wrong_shape_is_a_named_failed_step(cache, tmp_path, monkeypatch, bad, said):
    _patch_at(monkeypatch, QuadrotorAltitude, "simulate", 1, lambda orig, self, *a: bad(*orig(self, *a)))
    d = tmp_path / "run"
    with pytest.raises(RunFailed, match=r"plant_error at iteration 0 step 1"):
        run_experiment(compose_config(_overrides(cache)), d, quiet=True)
    _failed_at(d, "plant_error", 0, 1, said)


def test_a_plant_whose_theta_true_or_saturate_raises_is_a_named_failed_step(cache, tmp_path, monkeypatch):
    _patch_at(monkeypatch, QuadrotorAltitude, "theta_true", 0, _raise(KeyError("mass")))
    with pytest.raises(RunFailed, match=r"plant_error at iteration 0 step 0: quadrotor_altitude.theta_true raised "
                                        r"KeyError"):
        run_experiment(compose_config(_overrides(cache)), tmp_path / "a", quiet=True)
    _failed_at(tmp_path / "a", "plant_error", 0, 0, "theta_true raised KeyError")
    monkeypatch.undo()
    # the loop's call at step 1 (the plant calls saturate in simulate too: step 0 made calls 0 and 1)
    _patch_at(monkeypatch, QuadrotorAltitude, "saturate", 2, lambda orig, self, u: np.zeros(3))
    with pytest.raises(RunFailed, match=r"plant_error at iteration 0 step 1: quadrotor_altitude.saturate returned "
                                        r"an input of shape \(3,\), expected \(1,\)"):
        run_experiment(compose_config(_overrides(cache)), tmp_path / "b", quiet=True)
    _failed_at(tmp_path / "b", "plant_error", 0, 1, "saturate returned")


def test_rlc_run_with_a_raising_plant_exits_1_without_a_traceback(cache, tmp_path, monkeypatch):
    _patch_at(monkeypatch, QuadrotorAltitude, "simulate", 1, _raise(RuntimeError("boom")))
    d = tmp_path / "run"
    r = invoke("run", *_overrides(cache, 1), "logging.print_summary=true", f"hydra.run.dir={d}")
    _no_traceback(r)
    assert r.exit_code == 1, r.output
    assert "rlc: run FAILED: plant_error at iteration 0 step 1: quadrotor_altitude.simulate raised RuntimeError: " \
           "boom" in r.stderr, r.stderr
    assert (d / "summary.json").is_file() and _files(d)[0]["status"] == "FAILED"


@pytest.mark.parametrize("who, method, it, kind, reset", [
    ("plant", "initial_state", 0, "plant_error", "continuous"),  # the run's first call of the plant
    ("plant", "initial_state", 1, "plant_error", "reset"),  # every iteration starts from it under runner.reset=reset
    ("controller", "reset", 0, "controller_error", "continuous"),
    ("controller", "reset", 1, "controller_error", "continuous"),
])
def test_a_plant_initial_state_or_a_controller_reset_that_raises_is_a_named_failure(cache, tmp_path, monkeypatch,
                                                                                    who, method, it, kind, reset):
    """A plant raising in `initial_state` and a controller raising in `reset` were tracebacks with no summary.json:
    now the iteration's step 0 is the failed step (nothing of it simulated), summary.json and meta.json say FAILED,
    `rlc run` exits 1 without a traceback."""
    from rlc_cli.controllers.nominal_mpc import NominalMPC
    cls = QuadrotorAltitude if who == "plant" else NominalMPC
    owner = "quadrotor_altitude" if who == "plant" else "nominal_mpc"
    _patch_at(monkeypatch, cls, method, it, _raise(ArithmeticError("no start")))
    d = tmp_path / "run"
    r = invoke("run", *_overrides(cache, 2, f"runner.reset={reset}"), f"hydra.run.dir={d}")
    _no_traceback(r)
    assert r.exit_code == 1, r.output
    said = f"{owner}.{method} raised ArithmeticError: no start"
    assert f"rlc: run FAILED: {kind} at iteration {it} step 0: {said}" in r.stderr, r.stderr
    meta, summary = _failed_at(d, kind, it, 0, said)
    assert meta["iterations_done"] == it and meta["error"].startswith(f"RunFailed: {kind} at iteration {it} step 0")
    last = pq.read_table(d / "steps" / f"iter-{it:04d}.parquet").to_pydict()
    assert np.isnan(last["u_thrust"][0]) and np.isnan(last["stage_cost"][0])  # nothing of the step was decided


def test_a_scenario_that_raises_is_a_named_failed_step(cache, tmp_path, monkeypatch):
    from rlc_cli.scenarios.base import Scenario
    _patch_at(monkeypatch, Scenario, "events", 1, _raise(ZeroDivisionError("division by zero")))
    d = tmp_path / "run"
    with pytest.raises(RunFailed, match=r"scenario_error at iteration 0 step 1: mass_drop.events raised "
                                        r"ZeroDivisionError: division by zero"):
        run_experiment(compose_config(_overrides(cache, 2, "logging.rerun=true")), d, quiet=True)
    _failed_at(d, "scenario_error", 0, 1, "ZeroDivisionError")
    assert (d / "recording.rrd").is_file()


@pytest.mark.parametrize("method, it, step", [("step", 0, 1), ("iteration", 0, STEPS - 1)])
def test_a_recorder_that_raises_is_a_named_failed_step(cache, tmp_path, monkeypatch, method, it, step):
    from rlc_cli.runner.recorders import Recording
    _patch_at(monkeypatch, Recording, method, 1 if method == "step" else 0, _raise(TypeError("bad entity")))
    d = tmp_path / "run"
    with pytest.raises(RunFailed, match=rf"recorder_error at iteration {it} step {step}: Recording.{method} raised "
                                        r"TypeError: bad entity"):
        run_experiment(compose_config(_overrides(cache, 2, "logging.rerun=true")), d, quiet=True)
    _failed_at(d, "recorder_error", it, step, "bad entity")


def test_the_parquet_recorder_failing_still_leaves_summary_json(cache, tmp_path, monkeypatch):
    _patch_at(monkeypatch, Parquet, "iteration", 1, _raise(ValueError("schema mismatch")))
    d = tmp_path / "run"
    with pytest.raises(RunFailed, match=r"recorder_error at iteration 1 step 2: Parquet.iteration raised ValueError"):
        run_experiment(compose_config(_overrides(cache)), d, quiet=True)
    meta, summary = _files(d)
    assert meta["status"] == "FAILED" and summary["failure"]["kind"] == "recorder_error"
    assert summary["failure"]["iteration"] == 1


# ---------------------------------------------------------------------------------------------- item 7: readers

@pytest.fixture(scope="module")
def source(tmp_path_factory, cache):
    root = tmp_path_factory.mktemp("src")
    d = root / "run"
    r = invoke("run", *_overrides(cache), f"hydra.run.dir={d}")
    assert r.exit_code == 0, r.output
    return d


def _pair(source, tmp_path):
    """A folder with the intact run (`good`) and a copy (`bad`) to damage."""
    shutil.copytree(source, tmp_path / "good")
    shutil.copytree(source, tmp_path / "bad")
    return tmp_path, tmp_path / "bad"


def _ls(root):
    r = invoke("ls", root, "--plain")
    _no_traceback(r)
    assert r.exit_code == 0, r.output
    rows = [line.split("\t") for line in r.stdout.splitlines()[1:]]
    return {row[0]: row for row in rows}, r


def _nested(depth: int) -> str:
    return '{"run_id": "x", "status": "COMPLETED", "deep": ' + "[" * depth + "]" * depth + "}"


@pytest.mark.parametrize("name", ["meta.json", "summary.json"])
@pytest.mark.parametrize("depth", [200, 100_000])
def test_a_deeply_nested_json_is_damaged_and_ls_lists_every_run(source, tmp_path, name, depth):
    root, bad = _pair(source, tmp_path)
    (bad / name).write_text(_nested(depth))
    rows, r = _ls(root)
    assert rows["good"][1] == "COMPLETED" and rows["bad"][1] == "DAMAGED", r.output
    assert f"{name} is damaged: nested deeper than" in r.stdout, r.stdout


def test_a_json_past_the_size_bound_is_damaged(source, tmp_path):
    root, bad = _pair(source, tmp_path)
    with open(bad / "meta.json", "r+b") as fh:  # sparse: no disk used
        fh.truncate(200 * 2**20)
    rows, r = _ls(root)
    assert rows["bad"][1] == "DAMAGED" and "meta.json is damaged: larger than" in r.stdout, r.output


def _mkfifo(p: Path):
    p.unlink() if p.is_file() else shutil.rmtree(p, ignore_errors=True)
    os.mkfifo(p)


def _within(seconds, fn, fifos):
    """fn() in a thread; if it is still running after `seconds` it waits on a FIFO: open each for writing (which
    lets the reader return) and fail."""
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("r", fn()), daemon=True)
    th.start()
    th.join(seconds)
    if th.is_alive():
        for f in fifos:
            try:
                os.close(os.open(f, os.O_WRONLY | os.O_NONBLOCK))
            except OSError:
                pass
        th.join(30)
        pytest.fail(f"hung on a FIFO ({', '.join(map(str, fifos))})")
    return out["r"]


@pytest.mark.parametrize("name", ["meta.json", "summary.json", "steps/iter-0001.parquet", "iterations.parquet",
                                  ".hydra/config.yaml", ".hydra/overrides.yaml"])
def test_a_fifo_in_place_of_a_run_file_is_damaged_and_nothing_waits(source, tmp_path, name):
    root, bad = _pair(source, tmp_path)
    _mkfifo(bad / name)
    rows, r = _within(60, lambda: _ls(root), [bad / name])
    assert rows["good"][1] == "COMPLETED" and rows["bad"][1] == "DAMAGED", r.output
    assert f"{name} is damaged: not a regular file" in r.stdout, r.stdout
    r = _within(60, lambda: invoke("compare", root, "--format", "csv"), [bad / name])
    _no_traceback(r)
    assert r.exit_code == 0 and r.stdout.strip().splitlines()[1].split(",")[3] == "1", r.output
    assert f"{bad}: {name} is damaged: not a regular file" in r.stderr, r.stderr
    out = tmp_path / "cost.png"
    r = _within(60, lambda: invoke("plot", root, "--kind", "cost", "-o", out), [bad / name])
    _no_traceback(r)
    assert r.exit_code == 0 and "(1 run)" in r.stdout and out.stat().st_size > 0, r.output
    r = _within(60, lambda: invoke("resume", bad), [bad / name])
    _no_traceback(r)
    assert r.exit_code == 1 and "is damaged: not a regular file" in r.stderr, r.output


@pytest.mark.parametrize("make", ["directory", "fifo", "symlink", "dangling"])
def test_a_meta_json_that_is_no_regular_file_keeps_the_run_in_ls(source, tmp_path, make):
    root, bad = _pair(source, tmp_path)
    meta = bad / "meta.json"
    outside = tmp_path / "outside.json"
    outside.write_text((source / "meta.json").read_text())
    meta.unlink()
    if make == "directory":
        meta.mkdir()
    elif make == "fifo":
        os.mkfifo(meta)
    else:
        meta.symlink_to(outside if make == "symlink" else tmp_path / "nowhere")
    rows, r = _within(60, lambda: _ls(root), [meta])
    assert rows["good"][1] == "COMPLETED" and rows.get("bad", [None, None])[1] == "DAMAGED", r.output
    assert "meta.json is damaged: not a regular file" in r.stdout, r.stdout
    r = _within(60, lambda: invoke("show", bad), [meta])
    _no_traceback(r)
    assert r.exit_code == 1 and "meta.json is damaged: not a regular file" in r.output, r.output


def test_a_directory_as_a_step_file_is_damaged(source, tmp_path):
    root, bad = _pair(source, tmp_path)
    f = bad / "steps" / "iter-0000.parquet"
    f.unlink()
    f.mkdir()
    rows, r = _ls(root)
    assert rows["bad"][1] == "DAMAGED" and "steps/iter-0000.parquet is damaged: not a regular file" in r.stdout, \
        r.stdout


# ----------------------------------------------------------------------------------------------- signals

def _rlc_cmd():
    rlc = Path(sys.executable).with_name("rlc")
    return [str(rlc)] if rlc.exists() else [sys.executable, "-c", "from rlc_cli.cli import main; main()"]


def _wait_meta(meta_p: Path, p, done: int, timeout: float = 120):
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            if json.loads(meta_p.read_text()).get("iterations_done", 0) >= done:
                return
        except (OSError, ValueError):
            pass
        assert p.poll() is None, "finished before the signal"
        time.sleep(0.005)
    pytest.fail("no iteration written in time")


def test_sigterm_interrupts_the_run_with_the_resume_hint(proj):
    common = [o for o in _overrides(None, 6, "runner.steps=60") if not o.startswith("runner.cache_dir")]
    d = proj / "runs" / "term"
    p = subprocess.Popen(_rlc_cmd() + ["run", *common, f"hydra.run.dir={d}"], cwd=proj, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    _wait_meta(d / "meta.json", p, 1)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=60)
    assert "Traceback" not in err, err
    meta = json.loads((d / "meta.json").read_text())
    assert meta["status"] == "INTERRUPTED" and meta["end"] is not None, meta
    assert f"continue with: rlc resume {d}" in err, err
    assert p.returncode == 128 + signal.SIGTERM, (p.returncode, err)  # 143, as a shell reports a SIGTERM
    assert not (d / ".rlc.lock").exists()
    done = json.loads((d / "meta.json").read_text())["iterations_done"]
    if done < 4:  # a resume stopped by SIGTERM says so the same way (it was "Aborted!", exit 1)
        p = subprocess.Popen(_rlc_cmd() + ["resume", str(d)], cwd=proj, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        _wait_meta(d / "meta.json", p, done + 1)
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=60)
        assert p.returncode == 143 and "Traceback" not in err, (p.returncode, err)
        assert f"continue with: rlc resume {d}" in err, err
        assert json.loads((d / "meta.json").read_text())["status"] == "INTERRUPTED"
    r = invoke("resume", d)
    assert r.exit_code == 0, r.output
    assert json.loads((d / "meta.json").read_text())["status"] == "COMPLETED"


# ------------------------------------------------------------------------------------------ item 8: the soak test

# A fresh single-threaded process that forks each run or resume on request (a fork of the test process itself can
# deadlock in the child on a lock that another thread, e.g. pytest-xdist's, held at the fork). Protocol: a line
# "<run dir>\t<0|1: resume>" in; "<pid>" out when the child started, "<exit status>" out when it ended.
ZYGOTE = r"""
import os, sys, json, tempfile
from rlc_cli.compose import compose_config
from rlc_cli.runner import run_experiment
rc = compose_config(json.loads(sys.argv[1]))
run_experiment(rc, tempfile.mkdtemp(), quiet=True)  # the run's lazy imports (PIQP, pyarrow, ...) done before a fork
for line in sys.stdin:
    d, resume = line.rstrip("\n").split("\t")
    pid = os.fork()
    if pid == 0:
        code = 0
        try:
            run_experiment(rc, d, quiet=True, resume=resume == "1")
        except KeyboardInterrupt:
            code = 130
        except BaseException:
            import traceback
            traceback.print_exc()
            code = 1
        os._exit(code)
    print(pid, flush=True)
    _, status = os.waitpid(pid, 0)
    print(os.waitstatus_to_exitcode(status), flush=True)
"""


class _Zygote:
    def __init__(self, overrides):
        self.p = subprocess.Popen([sys.executable, "-c", ZYGOTE, json.dumps(overrides)], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})

    def _line(self, timeout: float) -> str | None:
        import select
        ready, _, _ = select.select([self.p.stdout], [], [], timeout)
        return self.p.stdout.readline().strip() if ready else None

    def attempt(self, d: Path, delay: float, sig: int) -> tuple[bool, int, int]:
        """One run or resume of `d` (a fresh one if `d` holds no meta.json yet), sent `sig` after `delay` s unless
        it ended first; (whether the signal reached a live run, its exit status, its pid). A child that a handled
        signal does not end within 30 s is SIGKILLed (and counts as killed)."""
        self.p.stdin.write(f"{d}\t{int((d / 'meta.json').exists())}\n")
        self.p.stdin.flush()
        pid = int(self._line(120))
        code = self._line(delay)
        if code is not None:
            return False, int(code), pid
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            pass
        code = self._line(30)
        if code is None:
            os.kill(pid, signal.SIGKILL)
            code = self._line(30)
        code = int(code)
        return code != 0, code, pid

    def close(self):
        self.p.stdin.close()
        self.p.wait(timeout=60)


def _identical(a: Path, b: Path):
    fa, fb = sorted((a / "steps").glob("iter-*.parquet")), sorted((b / "steps").glob("iter-*.parquet"))
    assert [f.name for f in fa] == [f.name for f in fb], (fa, fb)
    for x, y in zip(fa, fb):
        ta, tb = pq.read_table(x), pq.read_table(y)
        assert ta.schema.equals(tb.schema, check_metadata=False)
        for col in ta.column_names:
            if col not in ("run_id", "solve_ms"):  # the run's own id; wall-clock timings (repr: exact, NaN too)
                assert repr(ta.column(col).to_pylist()) == repr(tb.column(col).to_pylist()), (y, col)
    ia, ib = pq.read_table(a / "iterations.parquet"), pq.read_table(b / "iterations.parquet")
    for col in ia.column_names:
        if "_ms_" not in col:
            assert repr(ia.column(col).to_pylist()) == repr(ib.column(col).to_pylist()), (b, col)
    sa, sb = (json.loads((p / "summary.json").read_text()) for p in (a, b))
    drop = lambda s: {k: v for k, v in s.items() if "ms" not in k}  # noqa: E731
    assert repr(drop(sa)) == repr(drop(sb))


def _soak(tmp_path, cache, seed: int, kills: int, runs: int, budget_s: float):
    """Random SIGKILL/SIGTERM/SIGINT moments over `runs` runs and their resumes until `kills` signals reached a
    live run (or the time budget ends); then each run is resumed to the end and compared with the uninterrupted
    one, bit for bit (timings aside)."""
    rng = np.random.default_rng(seed)
    overrides = _overrides(cache, 6, "runner.steps=40")
    rc = compose_config(overrides)
    ref = tmp_path / "ref"
    run_experiment(rc, tmp_path / "warm", quiet=True)  # the design cached, the imports warm
    t0 = time.monotonic()
    run_experiment(rc, ref, quiet=True)
    full_s = max(time.monotonic() - t0, 0.02)
    dirs = [tmp_path / f"soak{i}" for i in range(runs)]
    start = time.monotonic()
    signals = [signal.SIGKILL, signal.SIGTERM, signal.SIGINT]
    zygote = _Zygote(overrides)
    try:
        hits, tally, completed = _kill_loop(zygote, rng, ref, dirs, full_s, kills, budget_s, signals, start)
    finally:
        zygote.close()
    assert hits >= kills, f"only {hits} kills landed in {budget_s} s ({tally})"
    for d in dirs:  # every run resumable to the uninterrupted one
        if not (d / "meta.json").exists() or json.loads((d / "meta.json").read_text())["status"] != "COMPLETED":
            run_experiment(rc, d, quiet=True, resume=(d / "meta.json").exists())
        assert json.loads((d / "meta.json").read_text())["status"] == "COMPLETED"
        assert not (d / ".rlc.lock").exists() and not list(d.rglob(".*.tmp"))
        _identical(ref, d)
    return tally


def _kill_loop(zygote, rng, ref, dirs, full_s, kills, budget_s, signals, start):
    hits, tally, completed, runs = 0, {}, 0, len(dirs)
    while hits < kills and time.monotonic() - start < budget_s:
        d = dirs[int(rng.integers(runs))]
        if (d / "meta.json").exists() and json.loads((d / "meta.json").read_text())["status"] == "COMPLETED":
            _identical(ref, d)  # finished through its kills: as the uninterrupted run; then it starts again
            shutil.rmtree(d)
            completed += 1
        sig = signals[int(rng.integers(3))]
        hit, code, pid = zygote.attempt(d, float(rng.uniform(0.0, 1.3 * full_s)), sig)
        assert code in (0, 130, -signal.SIGKILL, -signal.SIGTERM, -signal.SIGINT), (d, sig, code)
        if hit:
            hits += 1
            tally[sig.name] = tally.get(sig.name, 0) + 1
            meta = json.loads((d / "meta.json").read_text()) if (d / "meta.json").exists() else {}
            if sig != signal.SIGKILL and code == 130 and meta.get("pid") == pid:  # handled: the run says so
                assert meta["status"] == "INTERRUPTED" and meta["end"], (d, sig, meta["status"])
    return hits, tally, completed


def test_soak_random_kills_over_runs_and_resumes_end_bit_identical(tmp_path, cache):
    tally = _soak(tmp_path, cache, seed=27, kills=20, runs=3, budget_s=60)
    assert len(tally) >= 2, tally  # the seed draws more than one kind of signal


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(3))
def test_soak_long(tmp_path, cache, seed):
    _soak(tmp_path, cache, seed=seed, kills=200, runs=6, budget_s=600)
