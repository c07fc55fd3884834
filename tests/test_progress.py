"""Feedback on long work: a sweep's progress (jobs done/N, failures, ETA), its closing table, and Ctrl-C."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from typer.testing import CliRunner

from rlc_cli.cli import app
from rlc_cli.runner.progress import SweepProgress, job_statuses, progress_line


def _meta(d: Path, status: str) -> None:
    d.mkdir(parents=True, exist_ok=True)
    (d / "meta.json").write_text(json.dumps({"status": status}))


def test_progress_line_counts_and_eta(tmp_path):
    for name, st in (("0_a", "COMPLETED"), ("1_b", "FAILED"), ("2_c", "RUNNING")):
        _meta(tmp_path / name, st)
    (tmp_path / "3_d").mkdir()
    (tmp_path / "3_d" / "meta.json").write_text("{trunc")  # being written or damaged: counted as running
    st = job_statuses(tmp_path)
    assert st == {"0_a": "COMPLETED", "1_b": "FAILED", "2_c": "RUNNING", "3_d": "?"}
    line = progress_line(st, total=6, elapsed=100.0)
    # 2 done in 100 s: 4 left at 50 s each
    assert line == "rlc: sweep 2/6 jobs done, 2 running, 1 failed, 1m40s elapsed, ETA 3m20s"
    assert "ETA" not in progress_line({"a": "COMPLETED"}, total=1, elapsed=5.0)


def test_watcher_reports_each_change_once_in_a_log(tmp_path):
    out = io.StringIO()
    with SweepProgress(tmp_path, total=2, every=0.05, stream=out):
        _meta(tmp_path / "0_x", "RUNNING")
        time.sleep(0.3)
        _meta(tmp_path / "0_x", "COMPLETED")
        time.sleep(0.3)
        _meta(tmp_path / "1_y", "COMPLETED")
        time.sleep(0.3)
    lines = out.getvalue().splitlines()
    heads = [ln.split(" elapsed")[0].rsplit(",", 1)[0] for ln in lines]
    assert all(a != b for a, b in zip(heads, heads[1:])), lines  # a line per change, none repeated
    assert heads[0] == "rlc: sweep 0/2 jobs done, 1 running, 0 failed", lines
    assert "rlc: sweep 1/2 jobs done, 0 running, 0 failed" in heads, lines
    assert heads[-1] == "rlc: sweep 2/2 jobs done, 0 running, 0 failed" and "ETA" not in lines[-1]


def test_sweep_prints_progress_one_line_per_job_and_a_closing_table(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    sweep = tmp_path / "sweep"
    r = CliRunner().invoke(app, ["run", "-m", "controller=nominal_mpc", "seed=0,1", "runner.steps=3",
                                 "logging=minimal", f"hydra.sweep.dir={sweep}", "runner.cache_dir=null"])
    assert r.exit_code == 0, r.output
    out = r.output
    assert "rlc: checking 2 jobs before any runs" in out and "rlc: 2 jobs valid" in out
    assert "rlc: sweep 2/2 jobs done, 0 running, 0 failed" in out
    assert out.count("rlc: job ") == 2 and "tube design" not in out  # no per-job summary tables
    table = out[out.index(f"2 jobs in {sweep}"):]
    assert table.count("COMPLETED") == 2 and "nominal_mpc" in table
    assert f"next: rlc compare {sweep}" in out


def test_ctrl_c_says_what_was_kept_and_how_to_resume(tmp_path):
    d = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    p = subprocess.Popen([sys.executable, "-m", "rlc_cli.cli", "run", "controller=nominal_mpc", "runner.iterations=500",
                          "runner.steps=2", "logging=minimal", "logging.print_summary=false", "runner.cache_dir=null",
                          f"hydra.run.dir={d}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                         # a shell's background job (or a test worker) may run with SIGINT ignored, which the child
                         # would inherit (Python then never raises KeyboardInterrupt): give it the default, as a
                         # terminal does
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 120
    while not (d / "steps" / "iter-0001.parquet").is_file() and time.time() < deadline and p.poll() is None:
        time.sleep(0.2)
    assert p.poll() is None, p.communicate()
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130, (out, err)
    assert json.loads((d / "meta.json").read_text())["status"] == "INTERRUPTED"
    kept = len(list((d / "steps").glob("iter-*.parquet")))
    assert kept >= 2
    assert f"rlc: interrupted: {d} keeps its {kept} finished iteration(s); continue with: rlc resume {d}" in err
    assert "Traceback" not in err


def test_reproduce_runs_show_progress(tmp_path, capsys):
    from rlc_cli.tasks.reproduce import run_all
    small = ["controller=nominal_mpc", "runner.steps=2", "logging=minimal", "runner.cache_dir=null"]
    dirs = run_all([([*small, "seed=0"], tmp_path / "a"), ([*small, "seed=1"], tmp_path / "b")])
    assert [d.name for d in dirs] == ["a", "b"] and all((d / "summary.json").is_file() for d in dirs)
    assert "rlc: reproduce 2/2 jobs done, 0 running, 0 failed" in capsys.readouterr().err


def test_a_single_run_reports_progress_in_a_log(tmp_path):
    """Not a terminal: a line every `every` seconds with steps k/N and an ETA, and a closing count; a run shorter
    than `every` prints nothing."""
    from rlc_cli.runner.progress import RunProgress, run_line
    assert run_line("x", 30, 120, 15.0) == "rlc: run x 30/120 steps (25 %), 0m15s elapsed, ETA 0m45s"
    out = io.StringIO()
    p = RunProgress("lambda_tube (quadrotor, wind, seed 0)", total=40, tty=False, every=0.02, stream=out)
    for _ in range(40):
        p.advance()
        time.sleep(0.002)
    p.stop()
    lines = out.getvalue().splitlines()
    assert len(lines) >= 2 and all(ln.startswith("rlc: run lambda_tube (quadrotor, wind, seed 0) ") for ln in lines)
    counts = [int(ln.split(") ")[1].split("/")[0]) for ln in lines]
    assert counts == sorted(counts) and counts[-1] == 40 and "40/40 steps (100 %)" in lines[-1]
    assert all("ETA" in ln for ln in lines[:-1]) and "ETA" not in lines[-1]
    quiet = io.StringIO()
    q = RunProgress("x", total=5, tty=False, every=60.0, stream=quiet)
    for _ in range(5):
        q.advance()
    q.stop()
    assert quiet.getvalue() == ""

