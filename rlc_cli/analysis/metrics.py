"""Run metrics, defined once (docs/metrics.md), computed from the per-step rows (the same rows the parquet holds).

  cost                 sum of stage costs (x - x_ref)'Q(x - x_ref) + (u - u_ss(th*))'R(u - u_ss(th*)), plant weights,
                       u = the applied (saturated) input, u_ss at the true parameter
  violations           steps whose (x_k, u_k) leave Z by more than 1e-7 (normalised margin), a NaN margin included,
                       and every failed step (STEP_FAILURES: nothing certifies its constraints)
  consistency losses   steps with theta_true outside Theta_k
  infeasible           steps whose QP was not solved (fallback input applied)
  sme infeasible       set-membership updates whose data falsified the whole set (set kept, assumptions broken)
  tube size            mean over the horizon of the planned tube s_l (the tightest tube of the plan)
  solve ms             wall time of the QP update + solve (median, p95) over the steps that solved something
                       (solve_ms > 0: controllers that solve every P steps or once per trial log 0 in between)
"""

from __future__ import annotations

import numpy as np

# the named failures of a step (runner.loop._step; docs/outputs.md, "Failed steps"): the step's solver_status, the
# iteration's status in iterations.parquet and summary["failure"]["kind"]
STEP_FAILURES = ("nonfinite_state", "nonfinite_input", "nonfinite_parameter", "controller_error", "plant_error",
                 "scenario_error", "recorder_error")


def _col(rows, key) -> np.ndarray:
    return np.array([r[key] for r in rows])


def iteration_summary(rows: list[dict], param_names) -> dict:
    viol = _col(rows, "violated")
    in_set = _col(rows, "in_set")
    solved = _col(rows, "solved")
    ms = _solves(rows)
    tube = _col(rows, "tube_s_mean").astype(float)
    last = rows[-1]
    out = {"iteration": int(rows[0]["iteration"]), "status": "completed", "steps": len(rows),
           "cost": float(_col(rows, "stage_cost").sum()), "violations": int(viol.sum()),
           "consistency_losses": int((~in_set).sum()), "infeasible": int((~solved).sum()),
           "sme_infeasible": int(_col(rows, "sme_infeasible").sum()),
           "min_constraint_margin": float(_col(rows, "min_constraint_margin").min()),
           "solve_ms_median": float(np.median(ms)), "solve_ms_p95": float(np.percentile(ms, 95)),
           "tube_mean": float(np.nanmean(tube)) if np.any(np.isfinite(tube)) else float("nan"),
           "theta_width": float(last["theta_width"])}
    for p in param_names:
        out[f"theta_lo_{p}"] = float(last[f"theta_lo_{p}"])
        out[f"theta_hi_{p}"] = float(last[f"theta_hi_{p}"])
        out[f"theta_hat_{p}"] = float(last[f"theta_hat_{p}"])
    return out


def _solves(rows) -> np.ndarray:
    ms = _col(rows, "solve_ms").astype(float)
    nz = ms[ms > 0]
    return nz if nz.size else np.zeros(1)


def first_breach(rows: list[dict]) -> dict | None:
    for r in rows:
        kinds = [k for k, bad in ((r["solver_status"], r["solver_status"] in STEP_FAILURES),
                                  ("constraint violation", r["violated"]), ("theta_true outside Theta_k",
                                                                            not r["in_set"]),
                                  ("QP not solved", not r["solved"])) if bad]
        if kinds:
            return {"kind": ", ".join(kinds), "iteration": int(r["iteration"]), "step": int(r["step"]),
                    "t": float(r["t"]), "min_constraint_margin": float(r["min_constraint_margin"])}
    return None


def breaches(rows: list[dict], param_names, changes=None) -> list[dict]:
    """Every jump of the true parameter at a scenario's declared change time (`changes`, seconds; a periodic
    parameter such as the brake's changes every step by design and is no jump) with its detection and recovery:
    detected = the first step at or after the jump whose set update was infeasible (the data falsified Theta_k);
    consistent = the first step at or after the jump with theta_true in Theta_k again; relearned = the first step
    at or after detection whose set contains theta_true and is no wider than twice the set before the jump."""
    if not param_names or len(rows) < 2:
        return []
    th = np.array([[r[f"theta_true_{p}"] for p in param_names] for r in rows])
    out = []
    for k in range(1, len(rows)):
        if np.allclose(th[k], th[k - 1], rtol=1e-12, atol=0) or rows[k]["iteration"] != rows[k - 1]["iteration"]:
            continue
        if not any(float(rows[k - 1]["t"]) < at <= float(rows[k]["t"]) + 1e-9 for at in (changes or ())):
            continue
        det = next((j for j in range(k, len(rows)) if rows[j]["sme_infeasible"]), None)
        con = next((j for j in range(k, len(rows)) if rows[j]["in_set"]), None)
        w_before = float(rows[k - 1]["theta_width"])
        rel = None
        if det is not None:
            target = max(2 * w_before, 1e-12)
            rel = next((j for j in range(det, len(rows)) if rows[j]["theta_width"] <= target and rows[j]["in_set"]),
                       None)
        t = lambda j: None if j is None else float(rows[j]["t"])  # noqa: E731
        out.append({"step": k, "t": float(rows[k]["t"]), "theta_before": th[k - 1].tolist(),
                    "theta_after": th[k].tolist(), "detected_t": t(det),
                    "detection_delay_steps": None if det is None else det - k,
                    "consistent_again_t": t(con), "lost_steps": None if con is None else con - k,
                    "relearned_t": t(rel), "recovery_s": None if rel is None else float(rows[rel]["t"] - rows[k]["t"])})
    return out


def _ratio(prior_w: float, width: float):
    """prior width / final width; inf for a point set learned from a set, None for a point prior (JSON: null)."""
    return (prior_w / width) if width > 0 else (float("inf") if prior_w > 0 else None)


def learning(rows: list[dict], param_names, problem, units: dict) -> dict:
    """Per parameter, in its own unit (never a width over parameters of different units): the prior and final
    interval of Theta_k, their widths and ratio (prior / final: how many times narrower), and whether theta* stayed
    inside [theta_lo, theta_hi] at every step (`outside_steps`: the steps it did not, 1e-9 tolerance as `in_set`)."""
    out = {}
    last = rows[-1]
    for i, p in enumerate(param_names):
        lo0, hi0 = float(problem.theta_lo[i]), float(problem.theta_hi[i])
        lo, hi = float(last[f"theta_lo_{p}"]), float(last[f"theta_hi_{p}"])
        th, tlo, thi = (_col(rows, f"{k}_{p}").astype(float) for k in ("theta_true", "theta_lo", "theta_hi"))
        outside = int(np.sum(~((th >= tlo - 1e-9) & (th <= thi + 1e-9))))
        out[p] = {"unit": units.get(p, "-"), "prior": [lo0, hi0], "final": [lo, hi], "prior_width": hi0 - lo0,
                  "final_width": hi - lo, "width_ratio": _ratio(hi0 - lo0, hi - lo),
                  "theta_true_inside": outside == 0, "outside_steps": outside}
    return out


def run_summary(rows, iters, param_names, problem, design, qp_size, rc, changes=None, units=None) -> dict:
    ms = _solves(rows)
    tube = _col(rows, "tube_s_mean").astype(float)
    last = rows[-1]
    final = {p: [float(last[f"theta_lo_{p}"]), float(last[f"theta_hi_{p}"])] for p in param_names}
    units = dict(units or {})
    s = {"controller": rc.controller.name, "plant": rc.plant.name, "scenario": rc.scenario.name, "seed": rc.seed,
         "iterations": len(iters), "steps": len(rows), "total_cost": float(sum(i["cost"] for i in iters)),
         "cost_per_iteration": [i["cost"] for i in iters],
         "violations": int(sum(i["violations"] for i in iters)),
         "consistency_losses": int(sum(i["consistency_losses"] for i in iters)),
         "infeasible": int(sum(i["infeasible"] for i in iters)),
         "sme_infeasible": int(sum(i["sme_infeasible"] for i in iters)),
         "min_constraint_margin": float(min(i["min_constraint_margin"] for i in iters)),
         "first_breach": first_breach(rows), "breaches": breaches(rows, param_names, changes),
         "prior_interval": {p: [float(problem.theta_lo[i]), float(problem.theta_hi[i])]
                            for i, p in enumerate(param_names)},
         "final_interval": final, "final_theta_hat": {p: float(last[f"theta_hat_{p}"]) for p in param_names},
         "theta_true": {p: float(last[f"theta_true_{p}"]) for p in param_names},
         "units": units, "learning": learning(rows, param_names, problem, units),
         "tube_mean": float(np.nanmean(tube)) if np.any(np.isfinite(tube)) else None,
         "solve_ms_median": float(np.median(ms)), "solve_ms_p95": float(np.percentile(ms, 95)),
         "qp_size": qp_size}
    if "trial" in rows[0]:
        s["trials"] = int(sum(i.get("trials", 1) for i in iters))
    base = set(iteration_summary(rows[:1], param_names)) | {"trials"}
    s["final_iteration"] = {k: v for k, v in iters[-1].items() if k not in base and isinstance(v, (int, float, str))}
    if design is not None:
        s["design"] = {"n_facets_X0": int(design.H_x.shape[0]), "n_vertices_X0": int(design.vertices.shape[0]),
                       "lambda": design.lam, "w_bar": design.w_bar, "L_B": design.L_B, "a_f": design.a_f,
                       "terminal_lhs_at_prior": design.terminal_lhs,
                       "terminal_invariant_at_prior": (design.terminal_invariant if np.isfinite(design.terminal_lhs)
                                                       else None),
                       "eta_terminal_invariant": design.eta_invariant, "s_stationary_at_prior": design.s_stationary,
                       "K": design.K.tolist()}
    return s


def _g(v, spec: str = ".5g") -> str:
    """A number as `spec`; "-" for a missing one (JSON writes inf and NaN as null, docs/outputs.md)."""
    return format(v, spec) if isinstance(v, (int, float)) and not isinstance(v, bool) else "-"


def print_summary(run_dir, s: dict) -> None:
    from rich.console import Console
    from rich.table import Table
    from .runs import markup
    con = Console()
    con.print(f"run directory: {markup(run_dir)}", soft_wrap=True)
    t = Table(title=markup(f"rlc run: {s['controller']} on {s['plant']} ({s['scenario']}, seed {s['seed']})"),
              show_header=False)

    def add(key, value):  # stored strings are text, never markup (runs.markup)
        t.add_row(markup(key), markup(value))
    t.add_column(style="bold")
    t.add_column()
    if s.get("failure"):
        add("iterations, steps", f"{s['iterations'] - 1} finished and 1 failed iteration(s), {s['steps']} steps")
    elif s.get("trials"):
        add("iterations, trials", f"{s['iterations']} iterations, {s['trials']} trials of "
                                        f"{s['steps'] // max(s['trials'], 1)} steps")
    else:
        add("iterations x steps", f"{s['iterations']} x {s['steps'] // max(s['iterations'], 1)}")
    if s.get("failure"):
        f = s["failure"]
        t.add_row("[red]run failed[/red]", markup(f"{f.get('kind')} at iteration {f.get('iteration')} step "
                                                  f"{f.get('step')}: {f.get('message')} ({s['iterations']} "
                                                  "iteration(s) kept, the failed one up to that step)"))
    add("total cost", _g(s["total_cost"], ".6g"))
    add("constraint violations", str(s["violations"]))
    add("theta_true outside Theta_k", str(s["consistency_losses"]))
    add("infeasible QPs", str(s["infeasible"]))
    if s.get("sme_infeasible"):
        add("falsified set updates", str(s["sme_infeasible"]))
    learned = s.get("learning") or {}  # per parameter, in its unit (older runs: recomputed from the intervals)
    for p, (lo, hi) in s["final_interval"].items():
        plo, phi = s["prior_interval"][p]
        ratio = ((phi - plo) / (hi - lo) if hi > lo else float("inf")) if None not in (lo, hi, plo, phi) else None
        rec = learned.get(p) or {}
        ratio = rec.get("width_ratio", ratio)
        unit = f" [{rec['unit']}]" if rec.get("unit") else ""
        inside = {True: "", False: f"; outside Theta_k at {rec.get('outside_steps')} step(s)"}.get(
            rec.get("theta_true_inside"), "")
        add(f"Theta_k ({p}){unit}", f"[{_g(lo)}, {_g(hi)}]  (prior [{_g(plo)}, {_g(phi)}], "
                                    f"{_g(ratio, '.3g')}x narrower; true {_g(s['theta_true'][p])}{inside})")
    if s.get("tube_mean") is not None:
        add("mean tube size", f"{s['tube_mean']:.4g}")
    add("solve time", f"median {_g(s['solve_ms_median'], '.3f')} ms, p95 {_g(s['solve_ms_p95'], '.3f')} ms")
    if s.get("qp_size"):
        add("QP size", f"{s['qp_size'][0]} variables x {s['qp_size'][1]} rows")
    d = s.get("design")
    if d:
        eta_inv = d["eta_terminal_invariant"]
        inv = d["terminal_invariant_at_prior"]  # None (not checked) read back from JSON: eta_inv is None too
        inv = ("yes" if inv is True else "not checked (no X0 vertices)" if inv is None
               else "no (eta unknown)" if eta_inv is None or not np.isfinite(eta_inv)
               else "no (not even for a point set)" if eta_inv < 0 else f"no (invariant once eta <= {eta_inv:.4g})")
        add("tube design", f"X0 {d['n_facets_X0']} facets, lambda {d['lambda']:.3g}, w_bar {d['w_bar']:.4g}, "
                                 f"stationary tube {d['s_stationary_at_prior']:.3g} (a_f {d['a_f']:.3g}), "
                                 f"terminal set invariant at the prior: {inv}")
        if d["s_stationary_at_prior"] is not None and d["s_stationary_at_prior"] >= d["a_f"]:
            t.add_row(*stationary_hint(s))
    for b in s.get("breaches") or []:
        det = ("not detected" if b["detected_t"] is None else
               f"detected after {b['detection_delay_steps']} step(s)")
        rec = "not relearned" if b["recovery_s"] is None else f"relearned in {b['recovery_s']:.2f} s"
        add("parameter jump", f"t={b['t']:.2f} s: {b['theta_before']} -> {b['theta_after']}, {det}, "
                                    f"theta_true outside Theta_k for {b['lost_steps']} step(s), {rec}")
    fin = s.get("final_iteration") or {}
    if fin:
        shown = ", ".join(f"{k}={v:.5g}" if isinstance(v, float) else f"{k}={v}" for k, v in list(fin.items())[:12]
                          if v != "")
        add("last iteration", shown)
    if s.get("first_breach"):
        b = s["first_breach"]
        add("first breach", f"{b['kind']} at iteration {b['iteration']} step {b['step']} (t={_g(b['t'], '.2f')} s)")
    con.print(t)


def stationary_hint(s: dict) -> tuple[str, str]:
    """The summary's row for a stationary tube above the terminal scaling at the prior, saying what happened: the
    QPs that were infeasible (each a fallback input) or that none was (the planned tubes fitted after all)."""
    n, steps = s.get("infeasible") or 0, (s.get("steps") or 0) * (s.get("iterations") or 1)
    if not n:
        return ("note", "the stationary tube exceeds the terminal set at the prior, yet every QP of this run was "
                        "feasible: the planned tubes stayed small enough")
    return ("[red]hint[/red]", f"{n} of {steps} QPs infeasible (fallback inputs); the stationary tube exceeds the "
                               "terminal set at the prior, so near the reference a grown tube no longer fits "
                               "(try another controller.lam)")
