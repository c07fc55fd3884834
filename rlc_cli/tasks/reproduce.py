"""Named reproductions of the seed documents' reported numbers (`rlc reproduce NAME`).

A reproduction runs real experiments (run directories with parquet, meta.json, summary.json and the composed
config, under `runs/reproduce/<name>/<time>/`), recomputes every measured value from the parquet files, and returns
rows: quantity, paper value, measured value, tolerance, pass. Rows marked `required=False` are reported (e.g. the
printed reading that is known not to reproduce, with the reason), they do not decide the exit code.

Register a reproduction with `@register("name")`; its function takes (out_dir, seeds, jobs) and returns rows.
"""

from __future__ import annotations

import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from ..core import layout


@dataclass
class Row:
    quantity: str
    paper: str
    measured: float | str
    tolerance: str
    passed: bool | None
    required: bool = True
    note: str = ""

    def to_dict(self) -> dict:
        m = self.measured
        return {"quantity": self.quantity, "paper": self.paper,
                "measured": m if isinstance(m, str) else float(m), "tolerance": self.tolerance,
                "passed": self.passed, "required": self.required, "note": self.note}


@dataclass
class Reproduction:
    name: str
    fn: Callable
    description: str
    default_seeds: int
    notes: list[str] = field(default_factory=list)


REGISTRY: dict[str, Reproduction] = {}


def register(name: str, description: str, default_seeds: int = 1, notes: tuple[str, ...] = ()):
    def deco(fn):
        REGISTRY[name] = Reproduction(name, fn, description, default_seeds, list(notes))
        return fn
    return deco


# ---------------------------------------------------------------------------------------------- running
def _one(args) -> str:
    """Compose, validate and run one experiment into `run_dir` (a worker process or inline)."""
    overrides, run_dir = args
    import yaml

    from ..compose import compose_data, hydra_context
    from ..config import validate
    from ..runner import run_experiment
    with hydra_context():
        data = compose_data(overrides)
    rc = validate(data)
    run_dir = Path(run_dir)
    (run_dir / layout.HYDRA).mkdir(parents=True, exist_ok=True)
    (run_dir / layout.HYDRA / "config.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    (run_dir / layout.HYDRA / "overrides.yaml").write_text(yaml.safe_dump(list(overrides)))
    run_experiment(rc, run_dir, {"overrides": list(overrides), "mode": "REPRODUCE"}, quiet=True)
    return str(run_dir)


def run_all(jobs: list[tuple[list[str], Path]], n_jobs: int = 1) -> list[Path]:
    """Run the jobs (in `n_jobs` processes); with several jobs in one folder, a progress line on stderr (jobs done,
    running, ETA: runner/progress.py reads their meta.json)."""
    from contextlib import nullcontext

    from ..runner.progress import SweepProgress
    args = [(list(o), str(d)) for o, d in jobs]
    parents = {Path(d).parent for _, d in args}
    watch = SweepProgress(parents.pop(), len(args), what="reproduce") if len(args) > 1 and len(parents) == 1 \
        else nullcontext()
    with watch:
        if n_jobs > 1 and len(args) > 1:
            # forkserver, not fork: a child forked from a process whose solvers have started threads (PIQP's
            # multistage KKT) can deadlock on their locks; measured: the direct-wind jobs hung after such a solve
            ctx = multiprocessing.get_context("forkserver")
            with ProcessPoolExecutor(max_workers=n_jobs, mp_context=ctx) as ex:
                return [Path(p) for p in ex.map(_one, args)]
        return [Path(_one(a)) for a in args]


def steps_frame(run_dir: Path) -> pd.DataFrame:
    files = sorted((Path(run_dir) / layout.STEPS).glob(layout.ITER_GLOB))
    return pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)


def iterations_frame(run_dir: Path) -> pd.DataFrame:
    return pd.read_parquet(Path(run_dir) / layout.ITERATIONS)


def out_root(base: Path, name: str) -> Path:
    d = Path(base) / name / datetime.now().strftime("%Y-%m-%d_%H-%M-%S-%f")
    d.mkdir(parents=True, exist_ok=True)
    return d


def within(value: float, target: float, rel: float) -> bool:
    return bool(abs(value - target) <= rel * abs(target))


def reproduce(name: str, out_base: Path, seeds: int | None = None, jobs: int = 1) -> tuple[list[Row], Path]:
    rep = REGISTRY[name]
    root = out_root(out_base, name)
    rows = rep.fn(root, rep.default_seeds if seeds is None else seeds, jobs)
    (root / "reproduction.json").write_text(json.dumps({"name": name, "rows": [r.to_dict() for r in rows],
                                                        "notes": rep.notes}, indent=2))
    return rows, root


def all_required_pass(rows: list[Row]) -> bool:
    return all(r.passed for r in rows if r.required)


# ---------------------------------------------------------------------------------------------- ch. 3
_CH3_NOTE = ("fuel weight 0.1 (as printed): no controller can reach the reported ratio. REMPC sits on its tightened "
             "bound, so its cost fixes x_ref ~ 6.15; the best 5-periodic orbit of the TRUE plant (no noise, no tube) "
             "then costs ~45.9 per iteration, and an oracle MPC with the true theta averages ~48.4 (ratio ~0.675), "
             "above the 0.66 tolerance (docs/design-notes.md, \"Dissertation ch. 3\"). Weight 0.05 reproduces all "
             "four.")


def _ch3_metrics(run_dir: Path) -> dict:
    df, it = steps_frame(run_dir), iterations_frame(run_dir)
    z_cols = sorted(c for c in df.columns if c.startswith("c_z") and c[3:].isdigit())
    z = df[z_cols].to_numpy()
    return {"e2": float(np.mean((df["x_v"] - df["c_x_nominal"]) ** 2)), "pcost": float(it["cost"].mean()),
            "cost0": float(it["cost"].iloc[0]), "cost1": float(it["cost"].iloc[1]),
            "violations": int(df["violated"].sum()), "radius_breaches": int((~df["in_set"]).sum()),
            "z_increase": float(np.max(np.diff(z, axis=0))) if len(z) > 1 else 0.0,
            "u1u2": float(np.max(np.abs(df["u_brake"] * df["u_engine"]))),
            "x_abs_max": float(np.max(np.abs(df["x_v"]))), "fallbacks": int(df["fallback"].sum()),
            "z_final": float(np.max(z[-1]))}


@register("raempc", "Dissertation ch. 3: RAEMPC vs REMPC on the bilinear brake (sec. 3.6), 10 seeds, fuel weight "
          "0.05 (calibrated, must pass) and 0.1 (printed, reported)", default_seeds=10, notes=(_CH3_NOTE,))
def reproduce_raempc(root: Path, seeds: int, jobs: int) -> list[Row]:
    jobs_list, keys = [], []
    for fw in (0.05, 0.1):
        for ctl in ("rempc", "raempc", "oracle"):
            for s in range(seeds):
                label = f"w{fw}_{ctl}_seed{s}"
                sel = ["controller=rempc", "controller.oracle=true"] if ctl == "oracle" else [f"controller={ctl}"]
                jobs_list.append((["+experiment=raempc_brake", *sel, f"seed={s}", f"plant.fuel_weight={fw}",
                                   "logging.rerun=false", "logging.print_summary=false"], root / label))
                keys.append((fw, ctl, s))
    dirs = run_all(jobs_list, jobs)
    m = {k: _ch3_metrics(d) for k, d in zip(keys, dirs)}
    rows: list[Row] = []
    for fw in (0.05, 0.1):
        req = fw == 0.05
        tag = "w=0.05 calibrated" if req else "w=0.1 as printed"
        get = lambda ctl, key, fw=fw: np.array([m[(fw, ctl, s)][key] for s in range(seeds)])  # noqa: E731
        e2r, e2a = get("rempc", "e2").mean(), get("raempc", "e2").mean()
        cr, ca = get("rempc", "pcost").mean(), get("raempc", "pcost").mean()
        ratio = ca / cr
        rows += [Row(f"[{tag}] avg squared estimation error, REMPC", "0.44", e2r, "+-20 %", within(e2r, 0.44, 0.2),
                     req),
                 Row(f"[{tag}] avg squared estimation error, RAEMPC", "0.16", e2a, "+-40 %", within(e2a, 0.16, 0.4),
                     req),
                 Row(f"[{tag}] avg P-step cost, REMPC", "72.1", cr, "+-10 %", within(cr, 72.1, 0.1), req),
                 Row(f"[{tag}] avg P-step cost, RAEMPC", "40.3", ca, "+-10 %", within(ca, 40.3, 0.1), req,
                     "" if req else "see the lower bound below"),
                 Row(f"[{tag}] cost ratio RAEMPC / REMPC", "0.56", ratio, "+-0.10", bool(abs(ratio - 0.56) <= 0.10),
                     req, "" if req else "expected to fail: " + _CH3_NOTE)]
        d0 = max(abs(get("raempc", f"cost{i}") - get("rempc", f"cost{i}")).max() /
                 get("rempc", f"cost{i}").min() for i in (0, 1))
        rows.append(Row(f"[{tag}] iterations 0 and 1 similar (max rel. difference)", "similar", d0, "<= 5 %",
                        bool(d0 <= 0.05), req))
        for ctl in ("rempc", "raempc"):
            v = int(get(ctl, "violations").sum())
            rb = int(get(ctl, "radius_breaches").sum())
            zi = float(get(ctl, "z_increase").max())
            cc = float(get(ctl, "u1u2").max())
            rows += [Row(f"[{tag}] {ctl}: X and U violations ({seeds} seeds)", "0", float(v), "exact", v == 0),
                     Row(f"[{tag}] {ctl}: steps with |theta^i - c^i| > z^i", "0", float(rb), "exact", rb == 0),
                     Row(f"[{tag}] {ctl}: largest increase of a radius z^i", "<= 0", zi, "exact", zi <= 1e-12),
                     Row(f"[{tag}] {ctl}: max |u1 u2| of the applied inputs", "0", cc, "exact", cc == 0.0)]
        rows.append(Row(f"[{tag}] final z_max (RAEMPC, mean)", "not reported", get("raempc", "z_final").mean(), "-",
                        None, False, "calibration note: 1.637"))
        co = get("oracle", "pcost").mean()
        rows.append(Row(f"[{tag}] oracle MPC (true theta, z = 0): ratio to REMPC", "-", co / cr, "a lower bound",
                        None, False, f"oracle P-cost {co:.4g}: no adaptive controller should beat it"))
    return rows


# ---------------------------------------------------------------------------------------------- ch. 2
def _ch2_iterate(run_dir: Path, j: int) -> dict:
    """The experiment of iterate x_j from the files: iteration rows say which iteration produced it (its last
    trial is x_j's experiment: accepted, restoration or initial); rejected iterations leave x_j unchanged."""
    it = iterations_frame(run_dir)
    prod = it[it["kind"].isin(["initial", "accepted", "restoration", "converged"]) & (it["j"] <= j)]
    row = prod.iloc[-1]
    df = pd.read_parquet(layout.step_file(run_dir, int(row["iteration"])))
    df = df[df["trial"] == df["trial"].max()]
    tau, u = df["u_tau"].to_numpy(), df["u_u"].to_numpy()
    k1 = 40
    y40_steps = float(df["x_p2"].to_numpy()[k1]) if len(df) > k1 else float("nan")
    big = np.abs(u) >= 36.0
    return {"T": float(tau.sum()), "theta": float(row["theta"]), "y40": float(row["y_first"]),
            "y80": float(row["y_last"]), "y40_steps": y40_steps, "u_abs_max": float(np.max(np.abs(u))),
            "bang_share": float(tau[big].sum() / tau.sum()), "iteration": int(row["iteration"])}


@register("sqp_ilc", "Dissertation ch. 2: SQP-ILC on the mass-spring-damper, 100 iterations (sec. 2.5, Fig. 2.4-2.6)",
          default_seeds=1, notes=("T* is computed here (bang-bang switching-time optimisation on the true plant, "
                                  "checked by an exact LP on a fine grid), not assumed. The early infeasible dip "
                                  "(0.15 s at j = 20) is qualitative (docs/design-notes.md, \"Dissertation ch. "
                                  "2\"): reported, not judged.",))
def reproduce_sqp_ilc(root: Path, seeds: int, jobs: int) -> list[Row]:
    from ..plants.mass_spring import fine_grid_min_duration, time_optimal_reference
    ref = time_optimal_reference()
    grid = fine_grid_min_duration()
    (run_dir,) = run_all([(["+experiment=sqp_ilc_msd", "logging.print_summary=false"], root / "sqp_ilc_msd")], 1)
    it = iterations_frame(run_dir)
    last_j = int(it["j"].iloc[-1])
    x = _ch2_iterate(run_dir, last_j)
    T0 = float(pd.read_parquet(layout.step_file(run_dir, 0)).query("trial == 0")["u_tau"].sum())
    red, gap = 1 - x["T"] / T0, (x["T"] - ref.T) / ref.T
    early = it[(it["j"] <= 30) & (it["theta"] >= 0.01)]
    dip = float(early["T"].min()) if len(early) else float("nan")
    n_rest = int((it["kind"] == "restoration").sum())
    rows = [Row("computed time-optimal duration T* [s]", "0.3583 (pilot)", ref.T, "+-1 %", within(ref.T, 0.3583, 0.01),
                note=f"{ref.n_switches} switch(es), segments {[(round(a), round(b, 4)) for a, b in ref.segments]}"),
            Row("T* check: exact LP bound on a 200-sample grid [s]", "-", grid, ">= T*, within 0.1 %",
                bool(grid >= ref.T - 1e-6 and grid <= ref.T * 1.001)),
            Row(f"trial duration of x_{last_j} [s]", "0.36", x["T"], "0.349-0.371", bool(0.349 <= x["T"] <= 0.371)),
            Row(f"constraint violation theta(x_{last_j})", "< xi", x["theta"], "< 0.01", bool(x["theta"] < 0.01)),
            Row("waypoint y_40", "in [0.8, 1.2]", x["y40"], "+-0.2", bool(abs(x["y40"] - 1) <= 0.2 + 1e-9)),
            Row("waypoint y_80", "in [-0.2, 0.2]", x["y80"], "+-0.2", bool(abs(x["y80"]) <= 0.2 + 1e-9)),
            Row("y_40 in the step table equals the measured y_40", "-", abs(x["y40_steps"] - x["y40"]), "1e-12",
                bool(abs(x["y40_steps"] - x["y40"]) <= 1e-12)),
            Row("max |u| of the final input", "<= 40", x["u_abs_max"], "<= 40", bool(x["u_abs_max"] <= 40 + 1e-9)),
            Row("duration reduction from the 1 s trial", "64 %", red * 100, "61-66 %", bool(0.61 <= red <= 0.66)),
            Row("gap to the time-optimal duration T*", "1.6 %", gap * 100, "0-3 %", bool(-1e-6 <= gap <= 0.03)),
            Row("near bang-bang: duration share with |u| >= 36", "close to bang-bang", x["bang_share"] * 100,
                ">= 70 %", bool(x["bang_share"] >= 0.7)),
            Row("early infeasible dip: min T_j (j <= 30) with theta_j >= xi [s]", "0.15 at j = 20", dip,
                "qualitative: < T*", bool(dip < ref.T) if np.isfinite(dip) else False, False,
                "no pilot variant reproduced the dip either (docs/design-notes.md, ch. 2)"),
            Row("restorations", ">= 1 (after the dip)", float(n_rest), "qualitative: >= 1", n_rest >= 1, False,
                "here: from the infeasible 1 s start (theta = 0.8)" if n_rest else ""),
            Row("iterations with a violated theory property (flags)", "0", float((it["flags"] != "").sum()),
                "exact", bool((it["flags"] == "").all())),
            Row("deadlocked iterations (clamped rejection at Delta_min)", "-",
                float(it["deadlock"].sum()), "-", None, False, "the step repeats; the iterate no longer changes"),
            Row("experiments in total (trials incl. restoration line search)", "-", float(it["trials"].sum()), "-",
                None, False)]
    return rows


# ---------------------------------------------------------------------------------------------- ch. 4
_CH4_NOTE = ("Calibrated configuration (docs/design-notes.md, \"Dissertation ch. 4\"): metric on (phi, phi_dot, "
             "p_dot), LMI region |phi| <= 0.15, |phi_dot| <= 0.5 (a calibration, not a reading), regularised set "
             "function. The comparator runs untightened inputs (its calibrated configuration); RAEILC tightens "
             "inputs by 100 s_k, without which it loses feasibility from iteration 1-2 (docs/design-notes.md, "
             "\"Input headroom\"). RAEILC's iteration 0 is the comparator under that headroom (same sets, same "
             "noise). The q-tube grows at rho_q > 1 and is expected never to be selected beyond k = 1.")


def _ch4_metrics(run_dir: Path) -> dict:
    df, it = steps_frame(run_dir), iterations_frame(run_dir)
    sets = sorted((Path(run_dir) / layout.SETS).glob(layout.ITER_GLOB))
    tabs = [pd.read_parquet(f) for f in sets]
    z = np.array([(t["cell_hi"] - t["cell_lo"]).dropna().to_numpy() for t in tabs]) / 2
    mid = tabs[0]["cell_mid"].dropna().to_numpy()
    import yaml
    r0 = float(yaml.safe_load((Path(run_dir) / layout.HYDRA / "config.yaml").read_text())["plant"]["prior_radius"])
    red = r0 - z[-1]
    return {"J": it["cost"].to_numpy(), "disp": it["x_final_p"].to_numpy(), "violations": int(df["violated"].sum()),
            "u_max": float(np.max(np.abs(df["u_u"]))), "phi_max": float(np.max(np.abs(df["x_phi"]))),
            "losses": int(df["in_set"].eq(False).sum()), "audit": float(it["set_audit_margin"].min()),
            "fallbacks": int(it["fallbacks"].sum()), "failed": int(it["failed_solves"].sum()),
            "q_selected": int(it["q_selected"].sum()), "bench": int(it["benchmark_updated"].sum()),
            "rho_tot_max": float(it["rho_tot_next"].max()), "z_final": z[-1], "mid": mid, "reduction": red,
            "z_mean_final": float(z[-1].mean()), "prior_radius": r0}


@register("raeilc", "Dissertation ch. 4: RAEILC vs the shrinking-horizon adaptive MPC on the cart-pendulum "
          "(sec. 4.5), 10 iterations, 3 seeds, calibrated configuration", default_seeds=3, notes=(_CH4_NOTE,))
def reproduce_raeilc(root: Path, seeds: int, jobs: int, iterations: int = 10, comparator_iterations: int = 3
                     ) -> list[Row]:
    jobs_list, keys = [], []
    for ctl in ("raeilc", "adaptive_mpc_shrinking"):
        for s in range(1, seeds + 1):
            n_it = iterations if ctl == "raeilc" else min(iterations, comparator_iterations)
            jobs_list.append((["+experiment=raeilc_cartpole", f"controller={ctl}", f"seed={s}",
                               f"runner.iterations={n_it}", "logging.rerun=false",
                               "logging.print_summary=false"], root / f"{ctl}_seed{s}"))
            keys.append((ctl, s))
    dirs = run_all(jobs_list, jobs)
    m = {k: _ch4_metrics(d) for k, d in zip(keys, dirs)}
    ra = [m[("raeilc", s)] for s in range(1, seeds + 1)]
    co = [m[("adaptive_mpc_shrinking", s)] for s in range(1, seeds + 1)]
    J_ra = float(np.mean([r["J"].mean() for r in ra]))
    J_co = float(np.mean([c["J"].mean() for c in co]))
    J0 = float(np.mean([r["J"][0] for r in ra]))
    impr = float(np.mean([r["J"][0] - r["J"].mean() for r in ra]))
    growth = float(np.mean([r["disp"][-1] / r["disp"][0] - 1 for r in ra]))
    z_change = max(abs(c["z_mean_final"] - c["prior_radius"]) / c["prior_radius"] for c in co)
    red = np.mean([r["reduction"] for r in ra], axis=0)
    mid = ra[0]["mid"]
    i_best = int(np.argmax(red))
    cruise = (np.abs(mid) >= 1.0)
    n = f"{seeds} seeds x {iterations} iterations"
    rows = [
        Row("comparator: iteration-averaged cost (untightened inputs)", "-11.9", J_co, "+-0.6",
            bool(abs(J_co + 11.9) <= 0.6),
            note=f"{min(iterations, comparator_iterations)} iterations per seed (its set never changes, so every "
                 f"iteration is iteration 0 on new noise); per seed and iteration "
                 f"{[[round(float(v), 2) for v in c['J']] for c in co]}; violations "
                 f"{[c['violations'] for c in co]}"),
        Row("comparator: X and |u| <= 5 violations (untightened inputs)", "0", float(sum(c["violations"] for c in co)),
            "exact", all(c["violations"] == 0 for c in co)),
        Row("comparator: change of its radius after the last iteration", "none (z = 0.99)", z_change * 100, "< 1 %",
            bool(z_change < 0.01)),
        Row(f"RAEILC: X and |u| <= 5 violations ({n})", "0", float(sum(r["violations"] for r in ra)), "exact",
            all(r["violations"] == 0 for r in ra), note=f"max |u| {max(r['u_max'] for r in ra):.4f}, max |phi| "
                                                        f"{max(r['phi_max'] for r in ra):.4f}"),
        Row("RAEILC: steps with theta(x_t) outside Theta^j(x_t)", "0", float(sum(r["losses"] for r in ra)), "exact",
            all(r["losses"] == 0 for r in ra)),
        Row("RAEILC: min over iterations of z^j - |theta - c^j| on a 5001-point p_dot grid", ">= 0",
            min(r["audit"] for r in ra), ">= 0", all(r["audit"] >= 0 for r in ra)),
        Row("RAEILC: improvement of the mean cost over iteration 0", "0.9 (-12.8 vs -11.9)", impr, "0.9 +- 0.5",
            bool(abs(impr - 0.9) <= 0.5), note=f"per seed {[round(float(r['J'][0] - r['J'].mean()), 3) for r in ra]}"),
        Row("RAEILC: displacement growth, last vs first iteration", "+9.4 %", growth * 100, "5-15 %",
            bool(0.05 <= growth <= 0.15),
            note=f"per seed {[round(float(r['disp'][-1] / r['disp'][0] - 1) * 100, 2) for r in ra]} %"),
        Row("RAEILC: p_dot of the cell with the largest radius reduction", "cruise speeds (Fig. 4.4)",
            float(mid[i_best]), "|p_dot| >= 1 m/s", bool(abs(mid[i_best]) >= 1.0),
            note=f"mean reduction: cruise cells (|p_dot| >= 1) {red[cruise].mean():.3f}, others "
                 f"{red[~cruise].mean():.3f}"),
        Row("RAEILC: iteration-averaged cost (absolute)", "-12.8", J_ra, "reported", None, False,
            "the input headroom costs speed (calibration note 7: -11.93 / -11.90)"),
        Row("RAEILC: iteration 0 (= comparator with the same headroom)", "-", J0, "reported", None, False),
        Row("RAEILC minus comparator, iteration-averaged", "-0.9", J_ra - J_co, "reported", None, False,
            "different input readings: the comparator is untightened"),
        Row("RAEILC: failed solves / fallbacks applied", "not reported",
            f"{sum(r['failed'] for r in ra)} / {sum(r['fallbacks'] for r in ra)}", "reported", None, False,
            f"of {seeds * iterations * 200} steps"),
        Row("comparator: failed solves / fallbacks applied", "not reported",
            f"{sum(c['failed'] for c in co)} / {sum(c['fallbacks'] for c in co)}", "reported", None, False),
        Row("RAEILC: q-tube prefixes selected / benchmark updates", "-",
            f"{sum(r['q_selected'] for r in ra)} / {sum(r['bench'] for r in ra)}", "reported", None, False,
            "rho_q > 1: expected 0 / 0"),
        Row("RAEILC: max rho + L^j + rho_x^j", "< 1", max(r["rho_tot_max"] for r in ra), "< 1",
            bool(max(r["rho_tot_max"] for r in ra) < 1)),
    ]
    return rows


# ---------------------------------------------------------------------------------------------- rendering
def render(rows: list[Row], fmt: str = "terminal", title: str = "", caption: str | None = None,
           label: str | None = None, notes: tuple[str, ...] = ()) -> str:
    """The reproduction table: terminal (rich), markdown, csv, or latex (analysis.latex, with `notes` below it)."""
    def mtxt(v):
        return v if isinstance(v, str) else f"{v:.4g}"
    verdict = {True: "pass", False: "FAIL", None: "-"}
    if fmt == "csv":
        df = pd.DataFrame([r.to_dict() for r in rows])
        return df.to_csv(index=False)
    if fmt == "latex":
        from ..analysis import latex
        cells = [[r.quantity, r.paper, mtxt(r.measured), r.tolerance, verdict[r.passed] + ("" if r.required else
                                                                                            " (reported)")]
                 for r in rows]
        return latex.table(["quantity", "paper", "measured", "tolerance", "result"], cells, "lllll",
                           caption or f"{title}: paper vs measured, with the tolerance of each row (rows marked "
                           "reported are shown, not judged).", label or f"tab:{title.split()[-1] or 'reproduce'}",
                           notes)
    if fmt == "markdown":
        out = ["| quantity | paper | measured | tolerance | result |", "|---|---|---|---|---|"]
        cell = lambda v: str(v).replace("|", "\\|")  # noqa: E731 - "max |u|" must not split a cell
        for r in rows:
            res = verdict[r.passed] + ("" if r.required else " (reported)")
            out.append(f"| {cell(r.quantity)} | {cell(r.paper)} | {cell(mtxt(r.measured))} | {cell(r.tolerance)} | "
                       f"{res} |")
        return "\n".join(out)
    from io import StringIO

    from rich.console import Console
    from rich.table import Table
    t = Table(title=title)
    for c in ("quantity", "paper", "measured", "tolerance", "result"):
        t.add_column(c)
    from rich.markup import escape
    for r in rows:
        res = {True: "[green]pass[/green]", False: "[red]FAIL[/red]", None: "-"}[r.passed]
        if not r.required:
            res += " (reported)"
        t.add_row(escape(r.quantity), escape(r.paper), escape(mtxt(r.measured)), escape(r.tolerance), res)
    buf = StringIO()
    Console(file=buf, width=160, force_terminal=False).print(t)
    return buf.getvalue()
