"""`rlc plot`: every kind rendered for every plant family from short real runs (the altitude and linear tube runs,
the direct 12-state quadrotor, the raempc learning runs), and what can be checked of a paper figure: units in
brackets on every labelled axis, one legend entry per method (seeds pooled, n shown), no negative time, the data
drawn equal to the parquet files, the file format of the suffix. Runs in-process (no Hydra job), logging=minimal
except where the tube cross-sections are recorded."""
import re

import numpy as np
import pandas as pd
import pytest
import yaml
from matplotlib.colors import to_hex
from matplotlib.patches import Polygon, Rectangle
from typer.testing import CliRunner

from rlc_cli.analysis import figures as F
from rlc_cli.analysis.runs import find_runs
from rlc_cli.cli import app

QUIET = ["logging=minimal", "logging.print_summary=false", "runner.progress=never"]
TUBE = ["logging.rerun=true", "logging.rerun_tube_every=4"]
FAMILIES = {
    # the tube cross-sections as every default run records them (logging.tube_states=auto): the 2-state model's
    # pair, the direct plant's declared (z, vz); only the linear run names its pair
    "altitude": {"lt0": ["runner.steps=12", "seed=0", *TUBE],
                 "lt1": ["runner.steps=12", "seed=1", *TUBE],
                 "rt0": ["runner.steps=12", "controller=robust_tube", *TUBE],
                 "or0": ["runner.steps=12", "controller=nominal_mpc", "controller.oracle=true"]},
    "linear": {"lt0": ["runner.steps=8", "plant=linear", "scenario=none", *TUBE, "logging.tube_states=[x0,x1]"]},
    "direct": {"lt0": ["runner.steps=6", "plant=quadrotor", "scenario=wind", "controller.horizon=5", *TUBE]},
    "learning": {"ra0": ["+experiment=raempc_brake", "runner.iterations=2"],
                 "ra1": ["+experiment=raempc_brake", "runner.iterations=2", "seed=1"],
                 "or0": ["+experiment=raempc_brake", "controller=rempc", "controller.oracle=true",
                         "runner.iterations=2"]},
}
METHODS = {"altitude": 3, "linear": 1, "direct": 1, "learning": 2}
MAGIC = {".pdf": b"%PDF", ".png": b"\x89PNG", ".svg": b"<svg"}
UNIT = re.compile(r"\[[^\]]+\]")


def run(overrides: list[str], run_dir, cache) -> None:
    from rlc_cli.compose import compose_data, hydra_context
    from rlc_cli.config import validate
    from rlc_cli.runner import run_experiment
    ov = [*QUIET, f"runner.cache_dir={cache}", *overrides]
    with hydra_context():
        data = compose_data(ov)
    (run_dir / ".hydra").mkdir(parents=True)
    (run_dir / ".hydra" / "config.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    (run_dir / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(ov))
    run_experiment(validate(data), run_dir, {"overrides": ov, "mode": "RUN"}, quiet=True)


@pytest.fixture(scope="module")
def family(tmp_path_factory):
    """family name -> (its runs' directory, the loaded RunData); each family run once per module."""
    root, cache, done = tmp_path_factory.mktemp("figures"), tmp_path_factory.mktemp("cache"), {}

    def get(name):
        if name not in done:
            for job, ov in FAMILIES[name].items():
                run(ov, root / name / job, cache)
            done[name] = (root / name, F.load(find_runs(root / name)))
        return done[name]
    return get


def check(fig, n_methods: int) -> None:
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert axes
    for ax in axes:
        assert UNIT.search(ax.get_ylabel()), f"y label without a unit: {ax.get_ylabel()!r}"
        if ax.get_xlabel():
            assert UNIT.search(ax.get_xlabel()), f"x label without a unit: {ax.get_xlabel()!r}"
        if ax.get_xlabel().startswith("time"):
            for line in ax.get_lines():
                x = np.asarray(line.get_xdata(), float)
                if line.get_transform() == ax.transData and x.size > 1:
                    assert np.nanmin(x) >= 0, "negative time"
    legends = [lg for lg in fig.legends if lg.get_gid() == "methods"]
    assert len(legends) == 1 and 1 <= len(legends[0].get_texts()) <= n_methods


@pytest.mark.parametrize("name", sorted(FAMILIES))
@pytest.mark.parametrize("kind", sorted(F.KINDS))
def test_every_kind_for_every_family(family, name, kind, tmp_path):
    _, data = family(name)
    fig = F.render(kind, data)
    check(fig, METHODS[name])
    suffix = {"trajectory": ".pdf", "tube": ".svg"}.get(kind, ".png")
    out = F.save(fig, tmp_path / f"fig{suffix}")
    assert MAGIC[suffix] in out.read_bytes()[:400]


def test_trajectory_pools_seeds_labels_the_oracle_and_keeps_the_colour(family):
    _, data = family("altitude")
    fig = F.render("trajectory", data)
    labels = [t.get_text() for t in next(lg for lg in fig.legends if lg.get_gid() == "methods").get_texts()]
    assert labels == ["lambda_tube (n=2)", "nominal_mpc (oracle)", "robust_tube"]
    ax_z = fig.axes[0]
    assert ax_z.get_ylabel() == "z [m]" and fig.axes[1].get_ylabel() == "z_dot [m/s]"
    mean = np.mean([d.steps["x_z"].to_numpy() for d in data if d.method == "lambda_tube"], axis=0)
    line = next(ln for ln in ax_z.get_lines() if ln.get_label() == "lambda_tube (n=2)")
    np.testing.assert_allclose(line.get_ydata(), mean)
    band = ax_z.collections[0].get_paths()[0].vertices[:, 1]
    lts = [d.steps["x_z"].to_numpy() for d in data if d.method == "lambda_tube"]
    assert band.min() == pytest.approx(np.min(lts)) and band.max() == pytest.approx(np.max(lts))
    hlines = {round(ln.get_ydata()[0], 6) for ln in ax_z.get_lines() if ln.get_transform() != ax_z.transData}
    assert {0.1, 0.8} <= hlines  # z_min and the reference lie near the data; z_max 1.5 is farther than one span
    cost = F.render("cost", data)  # the same colour for the method in every figure
    err = cost.axes[0].containers[0]
    assert err.get_label() == "lambda_tube (n=2)" and to_hex(err.lines[0].get_color()) == to_hex(line.get_color())


def test_direct_quadrotor_grid_has_units_and_data_limits(family):
    _, data = family("direct")
    fig = F.render("trajectory", data)
    assert len(fig.axes) == 16  # 12 states in rows of 3, the 4 rotor thrusts in a row
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert labels[:3] == ["x [m]", "y [m]", "z [m]"] and labels[6] == "roll [rad]" and labels[-1] == "f4 [N]"
    vx = data[0].steps["x_vx"].to_numpy()
    lo, hi = fig.axes[3].get_ylim()
    assert lo <= vx.min() and hi >= vx.max() and hi - lo < 0.5 * np.ptp(vx) + 1.0  # not the +-10 m/s bounds
    sel = F.render("trajectory", data, states=["z", "vz"])
    assert [ax.get_ylabel() for ax in sel.axes] == ["z [m]", "vz [m/s]"]
    with pytest.raises(ValueError, match="--states: 'height'"):
        F.render("trajectory", data, states=["height"])


def test_tube_nominal_centres_and_sections_are_the_recorded_plan(family):
    _, data = family("altitude")
    d = next(x for x in data if x.method == "lambda_tube")
    from rlc_cli.analysis.figures.tube import read_sections
    secs = read_sections(d)
    assert [s["row"] for s in secs] == [0, 4, 8]  # logging.rerun_tube_every=4 over 12 steps
    for s in secs:  # s_0 = 0: the plan starts at the measured state
        np.testing.assert_allclose(s["centres"][0], d.steps[["x_z", "x_z_dot"]].iloc[s["row"]], atol=1e-5)
        assert len(s["polys"]) == len(s["s"]) == 21
    # each polygon is X0 projected on (z, z_dot) (from the design's vertices, not the recording) scaled by the step
    # file's s_{l|k}: its extent along each state is s_{l|k} times X0's
    from rlc_cli.analysis.figures.tube import plane_hull
    hull = plane_hull(d, ["z", "z_dot"])
    ext = hull.max(axis=0) - hull.min(axis=0)
    for s in secs:
        got = np.array([p.max(axis=0) - p.min(axis=0) for p in s["polys"]])
        np.testing.assert_allclose(got, s["s"][:, None] * ext[None], rtol=1e-6, atol=1e-9)
    fig = F.render("tube", data)
    polys = [p for p in fig.axes[0].patches if isinstance(p, Polygon)]
    assert len(polys) == 2 * 20  # one plan's cross-sections l = 1..N, a fill and an edge each
    over_time = F.render("tube", data, states=["z"])
    assert over_time.axes[0].get_ylabel() == "z [m]" and over_time.axes[0].get_xlabel() == "time [s]"
    with pytest.raises(ValueError, match="--states"):
        F.render("tube", data, states=["thrust"])


def test_tube_of_raempc_from_its_columns(family):
    _, data = family("learning")
    fig = F.render("tube", data)
    d = data[0]
    ax = fig.axes[0]
    band = ax.collections[0].get_paths()[0].vertices[:, 1]
    assert band.min() == pytest.approx(d.steps["c_tube_lo"].min()) and band.max() == pytest.approx(
        d.steps["c_tube_hi"].max())
    assert ax.get_title(loc="left") == "raempc, seed 0"
    assert fig.axes[1].get_title(loc="left") == "rempc (oracle), seed 0"


def test_cost_of_one_iteration_runs_is_a_point_with_the_seed_range(family):
    _, data = family("altitude")
    fig = F.render("cost", data)
    ax = fig.axes[0]
    totals = [d.iterations["cost"].sum() for d in data if d.method == "lambda_tube"]
    err = ax.containers[0]  # the errorbar of lambda_tube
    y = err.lines[0].get_ydata()
    assert y[0] == pytest.approx(np.mean(totals))
    seg = err.lines[2][0].get_segments()[0][:, 1]
    assert sorted(seg) == pytest.approx(sorted(totals))
    st = F.render("solve_time", data)
    assert st.axes[0].get_yscale() == "log" and st.axes[0].get_ylabel() == "solve time per step [ms]"


def test_parameters_one_band_two_as_boxes(family):
    _, data = family("learning")
    fig = F.render("parameters", data)
    assert fig.axes[0].get_ylabel() == "θ theta [-]"
    _, direct = family("direct")  # three parameters: a band each; two of them chosen: also their plane
    assert [ax.get_ylabel() for ax in F.render("parameters", direct).axes] == [
        "θ inv_mass [1/kg]", "θ wind_ax [m/s²]", "θ wind_ay [m/s²]"]
    d = direct[0]
    fig = F.render("parameters", direct, states=["inv_mass", "wind_ax"])
    plane = next(ax for ax in fig.axes if ax.patches)
    boxes = [p for p in plane.patches if isinstance(p, Rectangle)]
    assert len(boxes) == 4  # Theta_k at 4 instants
    for box, row in zip((boxes[0], boxes[-1]), (0, len(d.steps) - 1)):
        lo = [d.steps[f"theta_lo_{p}"].iloc[row] for p in ("inv_mass", "wind_ax")]
        hi = [d.steps[f"theta_hi_{p}"].iloc[row] for p in ("inv_mass", "wind_ax")]
        assert box.get_xy() == pytest.approx(lo) and box.get_width() == pytest.approx(hi[0] - lo[0])
        assert box.get_height() == pytest.approx(hi[1] - lo[1])
    assert plane.get_xlabel() == "θ inv_mass [1/kg]" and plane.get_ylabel() == "θ wind_ax [m/s²]"
    with pytest.raises(ValueError, match="--states: mass"):
        F.render("parameters", direct, states=["mass"])


def test_run_time_of_trials_never_runs_backwards():
    """SQP-ILC's t restarts with every trial (it ran from -320000 to 0 s when the step was taken from the
    smallest difference of t): the run time lays the trials end to end; the default draws the last trial."""
    t = np.tile(np.arange(80) * 0.0125, 3)
    df = pd.DataFrame({"iteration": np.repeat([0, 0, 1], 80), "trial": np.repeat([0, 1, 0], 80), "t": t})
    rt = F.run_time(df, 0.0125)
    assert rt.min() == 0 and np.all(np.diff(rt) > 0) and rt[-1] == pytest.approx(3 * 80 * 0.0125 - 0.0125)
    rows, tt, note = F.select(df, 0.0125, None)
    assert len(rows) == 80 and tt[0] == 0 and note == "iteration 1, trial 0"
    rows, tt, note = F.select(df, 0.0125, 0)
    assert note == "iteration 0, trial 1" and tt.min() == 0


def test_cli_plot_writes_the_format_of_the_suffix(family, tmp_path):
    root, _ = family("altitude")
    for suffix, extra in ((".pdf", ["--kind", "tube", "--states", "z"]), (".svg", ["--states", "z,thrust"]),
                          (".png", ["--kind", "parameters", "--iteration", "0"])):
        out = tmp_path / f"fig{suffix}"
        r = CliRunner().invoke(app, ["plot", str(root), *extra, "-o", str(out)])
        assert r.exit_code == 0, r.output
        assert MAGIC[suffix] in out.read_bytes()[:400]
    r = CliRunner().invoke(app, ["plot", str(root), "--states", "nope", "-o", str(tmp_path / "x.png")])
    assert r.exit_code == 2 and "--states" in r.output


@pytest.mark.slow
def test_sqp_ilc_trajectory_time_is_the_trial_time(tmp_path):
    run(["+experiment=sqp_ilc_msd", "runner.iterations=2"], tmp_path / "sqp", tmp_path / "cache")
    data = F.load(find_runs(tmp_path / "sqp"))
    fig = F.render("trajectory", data)
    check(fig, 1)
    x = fig.axes[0].get_lines()[0].get_xdata()
    assert x.min() == 0 and x.max() < 2.0  # one experiment of about a second


def test_figures_render_without_a_display_and_group_by_the_resolved_keys_that_differ():
    """Variants are named by the resolved config (as rlc compare groups), not by the override text: a scenario
    typed or taken by default is one configuration; a differing scenario reads `scenario=wind`; controller keys
    count within a method; ignored keys (seed, logging, hydra, the cache) never make a variant."""
    import matplotlib

    from rlc_cli.analysis.figures.data import variants
    from rlc_cli.analysis.runs import Run
    assert matplotlib.get_backend().lower() == "agg"

    def r(ctl="lambda_tube", horizon=10, seed=0, scenario="mass_drop", at=None, cache="a", oracle=False, *ov):
        cfg = {"seed": seed, "controller": {"name": ctl, "horizon": horizon, "oracle": oracle},
               "scenario": {"name": scenario, "at": at}, "plant": {"name": "quadrotor_altitude"},
               "runner": {"cache_dir": cache, "steps": 20}, "logging": {"rerun": seed == 0}}
        return Run(path=None, meta={}, summary=None, overrides=list(ov), _config=cfg)
    runs = [r(seed=0), r(seed=1, cache="b"), r(horizon=20), r("lambda_tube", 10, 2, "mass_drop", None, "a", False,
                                                              "scenario=mass_drop"),
            r("nominal_mpc", 20, oracle=True)]
    assert variants(runs) == [["controller.horizon=10"], ["controller.horizon=10"], ["controller.horizon=20"],
                               ["controller.horizon=10"], []]
    assert variants([r(), r(scenario="wind")]) == [["scenario=mass_drop"], ["scenario=wind"]]
    assert variants([r(), r(at=15.0)]) == [["scenario.at=None"], ["scenario.at=15"]]
    assert variants([r(horizon=h, seed=s) for h in (10, 20) for s in (0, 1)])[::2] == [["controller.horizon=10"],
                                                                                        ["controller.horizon=20"]]


def test_plot_refuses_duplicate_seeds_and_selects_a_sweep(family, tmp_path):
    """A folder holding one configuration twice with the same seed (a run copied, or two sweeps) is refused by
    `rlc plot` as by `rlc compare` (exit 2, the runs named); --allow-duplicates pools them; --where selects."""
    import shutil
    root, _ = family("altitude")
    both = tmp_path / "both"
    shutil.copytree(root, both / "a")
    shutil.copytree(root / "lt0", both / "b" / "lt0")
    out = tmp_path / "f.png"
    r = CliRunner().invoke(app, ["plot", str(both), "-o", str(out)])
    assert r.exit_code == 2 and "would be pooled" in r.output and "lambda_tube seed 0" in r.output, r.output
    assert str(both / "b" / "lt0") in " ".join(r.output.split()).replace(" ", "") or "b/lt0" in r.output
    assert not out.exists()
    r = CliRunner().invoke(app, ["plot", str(both), "-o", str(out), "--allow-duplicates"])
    assert r.exit_code == 0 and "(5 runs)" in r.output, r.output
    r = CliRunner().invoke(app, ["plot", str(both), "-o", str(out), "--where", "controller=robust_tube"])
    assert r.exit_code == 0 and "(1 run)" in r.output, r.output
