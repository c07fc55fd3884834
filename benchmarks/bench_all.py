"""`make bench`: every benchmark of the project in one process, and one table of every figure with its baseline
measured in the same run (the ratio is the figure; absolute times vary with the load of a shared machine).

Parts (each also runs alone): the LC step against the condensed DAQP and the PIQP nominal (altitude, direct, N = 20
and 80: benchmarks/bench_step.py), FT and EHT on the 12-state direct plant against the PIQP nominal (N = 20:
benchmarks/bench_direct_tubes.py), every tube method on every built-in plant, step p95 / dt (bench_realtime.py), the
tube methods and the N / n_theta sweeps (tasks/bench.py), the EHT/FT/HT
assembled backends against their cvxpy oracles and the cost growth table (bench_methods.py --backends, --growth),
the learning chapters (bench_learning.py), the sweep throughput (bench_sweep.py), the set-membership update
(bench_sme.py), the compiled kernels against the numpy reference (bench_kernels.py), the logging overhead
(bench_logging.py), the controller builds
(bench_build.py), the CLI's start-up (bench_startup.py) and the overhead of a single run and of a sweep outside their
loops (bench_overhead.py). Writes
benchmarks/results/bench.json and bench.md (docs/performance.md explains the figures); with --only, bench-partial.json
and bench-partial.md instead (the README's table stays a full run's).
A part that fails is reported as a row with its error; the others still run."""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import traceback
from datetime import datetime
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_build  # noqa: E402
import bench_direct_tubes  # noqa: E402
import bench_kernels  # noqa: E402
import bench_logging  # noqa: E402
import bench_methods  # noqa: E402
import bench_overhead  # noqa: E402
import bench_realtime  # noqa: E402
import bench_sme  # noqa: E402
import bench_startup  # noqa: E402
import bench_step  # noqa: E402

from rlc_cli.tasks import bench as tb  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def _row(part, figure, value, baseline, unit, goal=None, ratio=None, met=None) -> dict:
    if ratio is None and baseline:
        ratio = value / baseline
    return {"part": part, "figure": figure, "value": value, "baseline": baseline, "unit": unit, "ratio": ratio,
            "goal": goal, "met": met}


def _step_rows(res: dict, plant: str) -> list[dict]:
    """bench_step.run: per horizon, LC / condensed DAQP nominal (the goal) and LC / PIQP nominal, CPU medians."""
    rows = []
    for c in res["cases"]:
        cpu, N = c["cpu_ms"], c["horizon"]
        own = c["daqp_own_ms"]["median"]
        rows.append(_row("LC step", f"{plant}: LC step ({c['lc_qp_form']}, median CPU) / condensed DAQP nominal "
                         f"(persistent workspace; DAQP's own solve {1e3 * own:.1f} us = "
                         f"{100 * c['daqp_own_share']:.0f} % of its step), N = {N}",
                         cpu["lc"]["median"], cpu["daqp_nominal"]["median"], "ms CPU",
                         f"ratio <= {c['goal_ratio_le']}" if c["goal_ratio_le"] else None, met=c["met"]))
        rows.append(_row("LC step", f"{plant}: LC step (median CPU) / PIQP nominal, N = {N}", cpu["lc"]["median"],
                         cpu["piqp_nominal"]["median"], "ms CPU"))
    return rows


def _direct_tubes_rows(res: dict) -> list[dict]:
    """bench_direct_tubes.run: per scenario, the EHT and FT step (median and p95 CPU) / the PIQP nominal's."""
    rows = []
    for c in res["cases"]:
        cpu, sc = c["cpu_ms"], c["overrides"][1].split("=", 1)[1]
        for k in ("eht", "ft"):
            t = c["targets"][k]
            rows.append(_row("direct tubes", f"direct {sc}: {k.upper()} step (median CPU) / PIQP nominal, "
                             f"N = {c['horizon']}", cpu[k]["median"], cpu["nominal"]["median"], "ms CPU",
                             f"ratio <= {t['ratio_le']}", met=t["met"]))
            rows.append(_row("direct tubes", f"direct {sc}: {k.upper()} step (p95 CPU) / PIQP nominal p95",
                             cpu[k]["p95"], cpu["nominal"]["p95"], "ms CPU"))
        if "daqp_nominal" in cpu:  # the fastest honest nominal beside the PIQP one the goals name
            for k in ("lc", "eht", "ft"):
                rows.append(_row("direct tubes", f"direct {sc}: {k.upper()} step / condensed DAQP nominal "
                                 "(persistent workspace), median CPU", cpu[k]["median"],
                                 cpu["daqp_nominal"]["median"], "ms CPU"))
        if "eht_qp" in cpu:
            rows.append(_row("direct tubes", f"direct {sc}: EHT step / EHT with the QP at every step "
                             f"(unconstrained_first=false), median CPU; {c['eht_shortcut_steps']} of {c['steps']} "
                             "steps took the unconstrained optimum", cpu["eht"]["median"], cpu["eht_qp"]["median"],
                             "ms CPU"))
        if "ft_sparse" in cpu:
            rows.append(_row("direct tubes", f"direct {sc}: FT condensed step / FT sparse QP step (PIQP, "
                             "backend=assembled), median CPU", cpu["ft"]["median"], cpu["ft_sparse"]["median"],
                             "ms CPU"))
        for k in ("lc", "eht", "ft"):
            r = c["p95_over_dt"][k]
            rows.append(_row("direct tubes", f"direct {sc}: {k.upper()} step p95 CPU / dt", cpu[k]["p95"],
                             1e3 * c["dt_s"], "ms CPU", f"ratio <= {bench_direct_tubes.REALTIME}", ratio=r,
                             met=bool(r <= bench_direct_tubes.REALTIME)))
    return rows


def _realtime_rows(res: dict) -> list[dict]:
    """bench_realtime.run: every tube method on every built-in plant that accepts it, step p95 / dt (goal <= 0.1),
    one row per pair and the worst; the refused pairs in one row."""
    rows = []
    for r in res["rows"]:
        if "refused" not in r:
            rows.append(_row("realtime", f"{r['plant']}, {r['controller']}: step p95 CPU / dt", r["cpu_ms"]["p95"],
                             1e3 * r["dt_s"], "ms CPU", f"ratio <= {res['goal_p95_over_dt']}", ratio=r["p95_over_dt"],
                             met=r["met"]))
    w = res["worst"]
    if w is not None:
        rows.append(_row("realtime", f"every tube method x built-in plant ({len(res['rows'])} pairs, "
                         f"{sum('refused' in r for r in res['rows'])} refused by the run's checks): worst step p95 / "
                         f"dt ({w['plant']}, {w['controller']})", w["cpu_ms"]["p95"], 1e3 * w["dt_s"], "ms CPU",
                         f"ratio <= {res['goal_p95_over_dt']}", ratio=w["p95_over_dt"], met=res["met"]))
    return rows


def _methods_rows(res: dict) -> list[dict]:
    rows = []
    for case in res["cases"]:
        base = case["nominal_mpc"].get("median")
        for name, v in case.items():
            if name in ("case", "nominal_mpc"):
                continue
            if "median" in v:
                rows.append(_row("methods", f"{case['case']}: {name}", v["median"], base, "ms"))
            else:
                rows.append(_row("methods", f"{case['case']}: {name} ({v.get('error', '')[:60]})", float("nan"),
                                 base, "ms"))
    return rows


def _backends_rows(res: dict) -> list[dict]:
    c, t = res["cpu_ms"], res["targets"]
    rows = []
    for k in ("eht", "ft", "ht"):
        goal = f"ratio <= {t[k]['ratio_le']}" + (f", <= {t[k]['ms_le']} ms" if "ms_le" in t[k] else "")
        rows.append(_row("tube backends", f"altitude: {k.upper()} assembled step (median CPU) / PIQP nominal, "
                         f"N = {res['horizon']}", c[k]["median"], c["nominal"]["median"], "ms CPU", goal,
                         met=t[k]["met"]))
        rows.append(_row("tube backends", f"altitude: {k.upper()} cvxpy oracle step / PIQP nominal",
                         c[f"{k}_cvxpy"]["median"], c["nominal"]["median"], "ms CPU"))
    if "ft_condensed" in c:  # FT's default backend (DAQP with exact cuts, flexible_tube.py)
        rows.append(_row("tube backends", f"altitude: FT condensed step (the default) / PIQP nominal, N = "
                         f"{res['horizon']}", c["ft_condensed"]["median"], c["nominal"]["median"], "ms CPU",
                         f"ratio <= {t['ft']['ratio_le']}", met=bool(c["ft_condensed"]["median"] <=
                                                                     t["ft"]["ratio_le"] * c["nominal"]["median"])))
    return rows


def _growth_rows(res: dict) -> list[dict]:
    rows = []
    for axis, label in (("horizon", "altitude N = {}"), ("n_theta", "linear n_theta = {}, N = 20")):
        for x, pt in res[axis].items():
            base = pt["nominal"]["cpu_ms"]["median"]
            for key, v in pt.items():
                if key != "nominal":
                    rows.append(_row("cost growth", f"{label.format(x)}: {key} step (median CPU) / nominal",
                                     v["cpu_ms"]["median"] if "cpu_ms" in v else float("nan"), base, "ms CPU"))
    for name, what in (("exponent_N", "fitted exponent of step time vs N (log-log slope)"),
                       ("exponent_n_theta", "fitted exponent of step time vs n_theta (log-log slope)"),
                       ("factor_per_theta", "fitted factor of step time per added parameter")):
        for key, slope in res.get(name, {}).items():
            rows.append(_row("cost growth", f"{key}: {what}", float("nan") if slope is None else slope, None,
                             "exponent" if name.startswith("exponent") else "factor"))
    return rows


def _learning_rows(res: dict) -> list[dict]:
    s, r = res["sqp_ilc"], res["raempc_qp"]
    rows = [_row("learning", "SQP-ILC iteration / one simulated trial", s["iteration_ms"]["median"],
                 s["trial_ms"]["median"], "ms"),
            _row("learning", "RAEMPC lifted QP: cvxpy+PIQP / PIQP direct", r["cvxpy_piqp_ms"]["median"],
                 r["piqp_direct_ms"]["median"], "ms")]
    for N, v in res.get("raeilc_nlp", {}).items():
        rows.append(_row("learning", f"RAEILC tube NLP N = {N}: hat basis / lookup solve", v["hat_ms"]["median"],
                         v["lookup_ms"]["median"], "ms"))
    return rows


def _startup_rows(res: dict) -> list[dict]:
    """bench_startup.run: each command's median CPU against `python -c pass` in the same run (goal: about 1 s)."""
    base = res["results"]["python -c pass"]
    rows = []
    for name, r in res["results"].items():
        if name == "python -c pass":
            continue
        goal = "about 1 s" if name != "rlc run --help" else None
        rows.append(_row("startup", f"{name} (median CPU; wall {r['wall_s']:.2f} s) / python -c pass", r["cpu_s"],
                         base["cpu_s"], "s CPU", goal, met=(r["cpu_s"] <= 1.1) if goal else None))
    return rows


def _overhead_rows(res: dict) -> list[dict]:
    """bench_overhead.run: `rlc run` wall - the run's in-loop time (its steps and simulations, measured in the same
    run), median of its runs; the CPU form beside it (the machine is shared: the load is in the figure)."""
    load = f"load {min(res['load_1min']):.1f}-{max(res['load_1min']):.1f}"
    rows = []
    for name, r in res["results"].items():
        rows.append(_row("overhead", f"{name}, default experiment: wall - in-loop time (steps x (step + "
                         f"simulation), {r['steps']} steps, {r['loop_wall_s']:.3f} s in the same run; {load})",
                         r["overhead_wall_s"], r["loop_wall_s"], "s", f"<= {res['goal_s']} s",
                         met=bool(r["overhead_wall_s"] <= res["goal_s"])))
        rows.append(_row("overhead", f"{name}: CPU - in-loop CPU (median of {r['runs']})", r["overhead_cpu_s"],
                         r["loop_cpu_s"], "s CPU"))
    return rows


def _sweep_overhead_rows(res: dict) -> list[dict]:
    """bench_overhead.run_sweep: (sweep wall x workers) / the jobs' in-loop CPU, and its CPU form."""
    rows = []
    for name, r in res["launchers"].items():
        rows.append(_row("sweep overhead", f"24 altitude jobs x {res['steps']} steps, {name}: sweep wall x "
                         f"{r['workers']} / the jobs' in-loop CPU (load {r['load_before']:.1f})",
                         r["wall_s"] * r["workers"], r["loop_cpu_s"], "s", f"ratio <= {res['goal']}" if
                         name == "joblib x2" else None, met=r["met"] if name == "joblib x2" else None))
        rows.append(_row("sweep overhead", f"{name}: CPU of the sweep's processes / the jobs' in-loop CPU "
                         f"({r['cpu_per_job_outside_loop_s']:.2f} s CPU per job outside its loop)", r["cpu_s"],
                         r["loop_cpu_s"], "s CPU"))
    return rows


def _sweep_rows(res: dict) -> list[dict]:
    return [_row("sweep", "24-run sweep: joblib x2 wall / (basic wall / 2) (parallel efficiency = 1 / ratio)",
                 res["joblib_2"]["wall_s"], res["basic"]["wall_s"] / 2, "s", "efficiency >= 0.8",
                 met=bool(res["parallel_efficiency"] >= 0.8)),
            _row("sweep", "24-run sweep: CPU of joblib x2 / CPU of basic (the work rlc adds in parallel)",
                 res["joblib_2"]["cpu_s"], res["basic"]["cpu_s"], "s CPU"),
            _row("sweep", "whole runs, logging on / off (CPU)", res["logging"]["on_s"], res["logging"]["off_s"], "s",
                 "ratio <= 1.10", met=bool(res["logging_overhead_ratio"] <= 1.10))]


def _build_rows(res: dict) -> list[dict]:
    """bench_build.main: a controller's build on the 12-state plant with the wind (its design cached, the process's
    QP memo emptied) / the nominal MPC's build in the same run; a second build in the same process beside it."""
    nominal = next(r["build_s"] for r in res["rows"] if r["controller"] == "nominal_mpc")
    rows = []
    for r in res["rows"]:
        if r["controller"] == "nominal_mpc":
            continue
        rows.append(_row("build", f"direct wind: {r['controller']} build (CPU, min of {res['repeat']}) / nominal_mpc "
                         "build", r["build_s"], nominal, "s CPU", f"<= {res['goal_s']} s",
                         met=bool(r["build_s"] <= res["goal_s"])))
        rows.append(_row("build", f"direct wind: {r['controller']} built again in the same process (QP maps kept) / "
                         "its first build", r["again_s"], r["build_s"], "s CPU"))
    return rows


def _sme_rows(res: dict) -> list[dict]:
    return [_row("set membership", f"update, n = {r['n']}, p = {r['p']} ({r['shape']}): numpy dual simplex / HiGHS LP",
                 r["auto_ms"], r["lp_ms"], "ms CPU", f"<= {res['goal_ms']} ms",
                 met=bool(r["auto_ms"] <= res["goal_ms"]))
            for r in res["rows"]]


def _kernels_rows(res: dict) -> list[dict]:
    """bench_kernels.main: the compiled set-membership update and LMS step / the numpy reference, same calls."""
    rows = []
    for r in res["rows"]:
        rows.append(_row("kernels", f"{r['case']} ({r['shape']}): set-membership update, compiled / numpy "
                         f"reference (max diff {r['sm_max_difference']:.0e})", r["sm_kernel_us"], r["sm_numpy_us"],
                         "us CPU", f"<= {res['goal_sm_us']:g} us", met=bool(r["sm_kernel_us"] <= res["goal_sm_us"])))
        rows.append(_row("kernels", f"{r['case']}: LMS step, compiled / numpy reference (max diff "
                         f"{r['lms_max_difference']:.0e})", r["lms_kernel_us"], r["lms_numpy_us"], "us CPU",
                         f"<= {res['goal_lms_us']:g} us", met=bool(r["lms_kernel_us"] <= res["goal_lms_us"])))
    return rows


def _logging_rows(res: dict) -> list[dict]:
    rows = []
    for r in res["rows"]:
        for mode in ("minimal", "default"):
            s, x = r["step_ms"][mode], r["recorder_ms"][mode]
            rows.append(_row("logging", f"{r['plant']}: step + recorders / step, logging={mode}", s + x, s, "ms CPU",
                             "ratio <= 1.10" if mode == "default" else None,
                             met=bool((s + x) / s <= 1.10) if mode == "default" else None))
        s = r["step_ms"]["default"]
        rows.append(_row("logging", f"{r['plant']}: default logging / default without the tube cross-sections",
                         s + r["recorder_ms"]["no_sections"] + r["sections_recorder_ms"],
                         s + r["recorder_ms"]["no_sections"], "ms CPU", None))
    return rows


PARTS = {
    "step_altitude": (lambda q: bench_step.run("altitude", (20, 80), steps=300 if q else 600, quiet=True,
                                               out_dir=RESULTS / "runs"), lambda r: _step_rows(r, "altitude")),
    "step_direct": (lambda q: bench_step.run("direct", (20, 80), steps=100 if q else 300, quiet=True,
                                             out_dir=RESULTS / "runs"), lambda r: _step_rows(r, "direct")),
    "direct_tubes": (lambda q: bench_direct_tubes.run(quick=q), _direct_tubes_rows),
    "realtime": (lambda q: bench_realtime.run(steps=20 if q else 60), _realtime_rows),
    "startup": (lambda q: bench_startup.run(repeat=3 if q else 5, quiet=True), _startup_rows),
    "overhead": (lambda q: bench_overhead.run(repeat=3 if q else 5, quiet=True), _overhead_rows),
    "sweep_overhead": (lambda q: bench_overhead.run_sweep(steps=150, repeat=1 if q else 2, quiet=True),
                       _sweep_overhead_rows),
    "build": (lambda q: bench_build.main(repeat=2 if q else 3, quiet=True), _build_rows),
    "sme": (lambda q: bench_sme.main(steps=100 if q else 200, quiet=True), _sme_rows),
    "kernels": (lambda q: bench_kernels.main(count=500 if q else 2000, quiet=True), _kernels_rows),
    "logging": (lambda q: bench_logging.main(steps=60 if q else 150, quiet=True), _logging_rows),
    "methods": (lambda q: tb.run_methods_bench(steps=30 if q else 60, quiet=True, out_dir=RESULTS / "runs"),
                _methods_rows),
    "backends": (lambda q: bench_methods.bench_backends(steps=100 if q else 300, quiet=True), _backends_rows),
    "growth": (lambda q: bench_methods.bench_growth(quick=q, quiet=True), _growth_rows),
    "learning": (lambda q: tb.run_learning_bench(quiet=True, out_dir=RESULTS / "runs"), _learning_rows),
    "sweep": (lambda q: tb.run_sweep_bench(steps=60 if q else 150, quiet=True, out_dir=RESULTS / "runs",
                                           repeats=1 if q else 2),
              _sweep_rows),
}


def markdown(rows: list[dict]) -> str:
    def num(v):
        return "" if v is None else f"{v:.3g}" if isinstance(v, float) else str(v)
    out = ["| part | figure | value | baseline (same run) | unit | ratio | goal | met |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        met = "" if r["met"] is None else ("yes" if r["met"] else "no")
        out.append(f"| {r['part']} | {r['figure']} | {num(r['value'])} | {num(r['baseline'])} | {r['unit']} | "
                   f"{num(r['ratio'])} | {r['goal'] or ''} | {met} |")
    return "\n".join(out) + "\n"


def main(parts, quick: bool = False, out_dir: Path = RESULTS) -> dict:
    rows, raw, t0 = [], {}, time.perf_counter()
    for name in parts:
        run, table = PARTS[name]
        try:
            raw[name] = run(quick)
            rows += table(raw[name])
        except Exception as e:  # noqa: BLE001 - one failing part is reported, the others still run
            raw[name] = {"error": traceback.format_exc()[-2000:]}
            rows.append(_row(name, f"FAILED: {type(e).__name__}: {str(e)[:100]}", float("nan"), None, ""))
        print(f"[bench] {name} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    res = {"when": datetime.now().isoformat(timespec="seconds"), "host": platform.node(),
           "python": platform.python_version(), "quick": quick, "rows": rows, "parts": raw}
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = "bench" if list(parts) == list(PARTS) else "bench-partial"  # --only never replaces the full table
    (out_dir / f"{stem}.json").write_text(json.dumps(res, indent=2, default=str))
    md = markdown(rows)
    (out_dir / f"{stem}.md").write_text(f"Measured {res['when']} on {res['host']} (Python {res['python']}); "
                                        f"ratios within the run.\n\n" + md)
    if stem != "bench":
        print(f"[bench] some parts only: {out_dir / stem}.md (bench.md, the README's table, is a full run's)")
    print(md)
    return res


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--only", nargs="+", choices=list(PARTS), default=list(PARTS))
    ap.add_argument("--quick", action="store_true", help="fewer steps everywhere (a smoke run, noisier figures)")
    a = ap.parse_args()
    main(a.only, a.quick)
