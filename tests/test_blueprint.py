"""The viewer's layout per plant (rlc_cli/sinks/rerun.py `blueprint`, docs/outputs.md): read back from the blueprint
store of real recordings (a 3-step `rlc run`; a direct run shared with other modules), a 3D view that tracks the
vehicle, tabs of at most MAX_PANELS panels, and each recording's name (controller / scenario / seed) for
`rlc view RUN_A RUN_B`."""

from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np
import pytest
import rerun.blueprint as rrb
import rerun.chunk as rc
from typer.testing import CliRunner

from rlc_cli.cli import app
from rlc_cli.sinks.rerun import MAX_PANELS, RerunSink, blueprint

# ContainerBlueprint:container_kind as stored (rerun.blueprint.components.ContainerKind)
KIND = {1: "tabs", 2: "horizontal", 3: "vertical", 4: "grid"}


def _run(d: Path, *overrides: str) -> Path:
    r = CliRunner().invoke(app, ["run", "runner.steps=3", "logging.print_summary=false", f"hydra.run.dir={d}",
                                 f"runner.cache_dir={d.parent / 'cache'}", *overrides])
    assert r.exit_code == 0, r.output
    return d / "recording.rrd"


def _tree(path: Path) -> dict:
    """The last blueprint of a recording as a nested dict: containers {kind, name, children}, views {view, name,
    origin, tracking}."""
    reader = rc.RrdReader(str(path))
    stores = []  # the layout is sent again when a controller's geometry arrives: the viewer shows the last one sent
    for entry in reader.blueprints():
        rows: dict = {}
        for ch in reader.store(store=entry).stream():
            rb = ch.to_record_batch()
            rows.setdefault(ch.entity_path.strip("/"), {}).update(
                {n.split(":")[-1]: rb.column(n).to_pylist()[-1] for n in rb.schema.names})
        stores.append(rows)
    rows = max(stores, key=lambda r: r["viewport"]["rerun.controls.RowId"])  # row ids grow with logging time
    root = "container/" + str(uuid.UUID(bytes=bytes(rows["viewport"]["root_container"][0])))

    def node(key):
        r = rows[key]
        name = (r.get("display_name") or [None])[0]
        if key.startswith("container/"):
            return {"kind": KIND[r["container_kind"][0]], "name": name,
                    "children": [node(c) for c in r["contents"]]}
        eye = rows.get(f"{key}/EyeControls3D", {})
        return {"view": r["class_identifier"][0], "name": name, "origin": r["space_origin"][0],
                "tracking": (eye.get("tracking_entity") or [None])[0],
                "contents": rows.get(f"{key}/ViewContents", {}).get("query")}
    return node(root)


def _recording_name(path: Path) -> str | None:
    reader = rc.RrdReader(str(path))
    for ch in reader.store(store=reader.recordings()[0]).stream():
        rb = ch.to_record_batch()
        if ch.entity_path == "/__properties" and "RecordingInfo:name" in rb.schema.names:
            return rb.column("RecordingInfo:name").to_pylist()[-1][0]
    return None


def _views(n: dict) -> list[dict]:
    return [n] if "view" in n else [v for c in n["children"] for v in _views(c)]


def _tabs(tree: dict) -> dict:
    """Tab title -> the views of that tab (the one Tabs container of the layout)."""
    found = [n for n in _containers(tree) if n["kind"] == "tabs"]
    assert len(found) == 1
    return {t["name"]: _views(t) for t in found[0]["children"]}


def _containers(n: dict) -> list[dict]:
    return [] if "view" in n else [n] + [c for ch in n["children"] for c in _containers(ch)]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory, shared_direct_mass_drop) -> dict:
    """The decoupled plant's 3-step recording through `rlc run`; the direct plant's is LC's in tests/conftest.py's
    shared_direct_mass_drop (lambda_tube, mass_drop, seed 0, 40 steps through run_experiment: the layout depends
    on the plant and the controller only, and building the direct controller is most of a direct run's cost)."""
    base = tmp_path_factory.mktemp("blueprint")
    return {"direct": shared_direct_mass_drop.runs["lambda_tube"] / "recording.rrd",
            "decoupled": _run(base / "decoupled", "plant=quadrotor_decoupled", "scenario=wind", "seed=3")}


def _sink(path: Path, sn, un, pn, **kw) -> RerunSink:
    """A recording written by the sink alone (the layout does not depend on the run; the runs above check the
    wiring)."""
    n, m = len(sn), len(un)
    return RerunSink(path, "0123456789abcdef", sn, un, pn, (-np.ones(n), np.ones(n)), (np.zeros(m), np.ones(m)),
                     np.zeros(n), {"plant": "test"}, **kw)


def _check_tabs(tabs: dict) -> None:
    for title, views in tabs.items():
        assert 1 <= len(views) <= MAX_PANELS, (title, len(views))


def test_direct_plant_tracks_the_vehicle_and_groups_the_twelve_states(recordings):
    tree = _tree(recordings["direct"])
    assert tree["kind"] == "horizontal"
    (v3d,) = [v for v in _views(tree) if v["view"] == "3D"]
    assert v3d["origin"] == "/world" and v3d["tracking"] == "/world/quadrotor"
    tabs = _tabs(tree)
    _check_tabs(tabs)
    assert [v["origin"] for v in tabs["position"]] == ["/state/x", "/state/y", "/state/z"]
    assert [v["origin"] for v in tabs["attitude"]] == ["/state/roll", "/state/pitch", "/state/yaw"]
    assert [v["origin"] for v in tabs["rates"]] == ["/state/p", "/state/q", "/state/r"]
    assert [v["origin"] for v in tabs["inputs"]] == [f"/input/f{i}" for i in range(1, 5)]
    assert {"velocity", "Theta_k", "tube", "solver"} <= set(tabs)
    # every state, input and parameter is in exactly one panel
    origins = [v["origin"] for vs in tabs.values() for v in vs]
    assert len([o for o in origins if o.startswith("/state/")]) == 12
    assert len(origins) == len(set(origins))
    assert all(v["origin"].startswith("/parameter/") for v in tabs["Theta_k"])


def test_decoupled_plant_shows_the_truth_in_groups_and_is_named(recordings):
    tree = _tree(recordings["decoupled"])
    (v3d,) = [v for v in _views(tree) if v["view"] == "3D"]
    assert v3d["tracking"] == "/world/quadrotor"
    tabs = _tabs(tree)
    _check_tabs(tabs)
    assert [v["origin"] for v in tabs["states"]] == ["/state/z", "/state/z_dot"]
    assert [v["origin"] for v in tabs["position (truth)"]] == ["/truth/x", "/truth/y", "/truth/z"]
    assert [v["origin"] for v in tabs["attitude (truth)"]] == ["/truth/roll", "/truth/pitch", "/truth/yaw"]
    assert _recording_name(recordings["decoupled"]) == "lambda_tube / wind / seed 3"


def test_altitude_plant_has_fewer_tabs(tmp_path):
    f = tmp_path / "altitude.rrd"
    _sink(f, ["z", "z_dot"], ["thrust"], ["inv_mass"], pose=lambda x: [0.0, 0.0, float(x[0])],
          name="lambda_tube / mass_drop / seed 0").close()
    tree = _tree(f)
    tabs = _tabs(tree)
    _check_tabs(tabs)
    assert list(tabs) == ["states", "inputs", "Theta_k", "tube", "solver"]
    assert [v["origin"] for v in tabs["states"]] == ["/state/z", "/state/z_dot"]
    (v3d,) = [v for v in _views(tree) if v["view"] == "3D"]
    assert v3d["tracking"] == "/world/quadrotor"
    assert _recording_name(f) == "lambda_tube / mass_drop / seed 0"


def _obj_tree(n) -> dict:
    """The Blueprint object before it is sent, in the shape of `_tree`."""
    if isinstance(n, rrb.Blueprint):
        return _obj_tree(n.root_container)
    if isinstance(n, rrb.Container):
        kind = {rrb.Tabs: "tabs", rrb.Horizontal: "horizontal", rrb.Vertical: "vertical", rrb.Grid: "grid"}[type(n)]
        return {"kind": kind, "name": n.name, "children": [_obj_tree(c) for c in n.contents]}
    return {"view": n.class_identifier, "name": n.name, "origin": n.origin}


def test_learning_plant_gets_the_controller_and_geometry_tabs_once_its_geometry_arrives(tmp_path):
    """A learning controller on a plant with a scene (raeilc on the cart-pendulum: its extra columns /tube and
    /solver, the plant's geometry /drag at step 0): the layout is sent again with the geometry tab and the last one
    sent is shown; the scene's 3D view has no vehicle to follow; the controller's /tube series replace the tube
    tab."""
    f = tmp_path / "learning.rrd"
    sink = _sink(f, ["phi", "phi_dot", "p", "p_dot"], ["u"], ["theta"],
                 extra_paths={"tube_s": "/tube/s", "nlp_ms": "/solver/nlp_ms"},
                 scene=lambda x, u: {"/world/cart": ("points", np.zeros((1, 3)))})
    sink.set_time(0, 0, 0.0)
    sink.visuals({"/drag/truth": ("line", np.zeros((3, 2)))})
    sink.close()
    assert len(rc.RrdReader(str(f)).blueprints()) == 2
    tree = _tree(f)
    tabs = _tabs(tree)
    _check_tabs(tabs)
    assert list(tabs) == ["states", "inputs", "Theta_k", "controller", "geometry", "solver"]
    assert [v["origin"] for v in tabs["controller"]] == ["/tube"]
    assert [(v["view"], v["origin"]) for v in tabs["geometry"]] == [("2D", "/drag")]
    (v3d,) = [v for v in _views(tree) if v["view"] == "3D"]
    assert v3d["tracking"] is None


def test_learning_plant_without_3d_gets_the_full_width_and_controller_tabs():
    """A learning controller's own series (extra paths) replace the tube tab; many states split into tabs of at most
    MAX_PANELS; no 3D scene: the tabs over the log."""
    tree = _obj_tree(blueprint([f"x{i}" for i in range(9)], ["u"], ["a", "b"],
                               extra_paths={"J": "/ilc/J", "step": "/ilc/step", "lam": "/dual/lam",
                                            "ms": "/solver/nlp_ms"},
                               vis_roots=["/filter"]))
    assert tree["kind"] == "vertical" and tree["children"][1]["view"] == "TextLog"
    tabs = _tabs(tree)
    _check_tabs(tabs)
    assert list(tabs) == ["states 1-4", "states 5-8", "states 9", "inputs", "Theta_k", "controller", "geometry",
                          "solver"]
    assert [v["origin"] for v in tabs["controller"]] == ["/dual", "/ilc"]  # /solver: in the solver tab only
    assert [v["origin"] for v in tabs["solver"]] == ["/solver", "/iteration"]
    assert not any(v["view"] == "3D" for v in _views(tree))
    grid = [c for c in _containers(tree) if c["kind"] == "grid"]
    assert [len(g["children"]) for g in grid] == [MAX_PANELS, MAX_PANELS]


def _static_names(path: Path, entity: str) -> list:
    """The series names of `entity` as the viewer shows them (the last static SeriesLines write)."""
    reader = rc.RrdReader(str(path))
    names = None
    for ch in reader.store(store=reader.recordings()[0]).stream():
        rb = ch.to_record_batch()
        if ch.entity_path == entity and ch.is_static and "SeriesLines:names" in rb.schema.names:
            names = rb.column("SeriesLines:names").to_pylist()[-1]
    return names


def _series(path: Path, entity: str) -> list:
    t = rc.RrdReader(str(path)).stream().collect().reader(index="step").to_arrow_table()
    return [v for v in t.column(f"{entity}:Scalars:scalars").to_pylist() if v is not None]


def test_view_of_two_runs_overlays_them_on_one_timeline(recordings, monkeypatch, tmp_path):
    """`rlc view A B`: one recording with run k under /run<k>, the same step values, the series named by run, one
    panel per series holding both runs, the 3D view following the first run's vehicle."""
    import os
    a, b = recordings["direct"], recordings["decoupled"]
    called = {}

    def execv(exe, cmd):
        called["cmd"] = cmd
        raise SystemExit(0)
    monkeypatch.setattr(os, "execv", execv)
    monkeypatch.setenv("DISPLAY", ":99")
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    r = CliRunner().invoke(app, ["view", str(a.parent), str(b.parent)])
    assert r.exit_code == 0, r.output
    assert "/run0: lambda_tube / mass_drop / seed 0" in r.output
    assert "/run1: lambda_tube / wind / seed 3" in r.output
    (out,) = called["cmd"][1:]
    assert Path(out).parent.parent == tmp_path
    assert _series(Path(out), "/run0/state/z") == _series(a, "/state/z") != []
    assert _series(Path(out), "/run1/state/z") == _series(b, "/state/z") != []
    assert _static_names(Path(out), "/run1/state/z") == ["lambda_tube / wind / seed 3: z"]
    assert _recording_name(Path(out)) == "lambda_tube / mass_drop / seed 0 | lambda_tube / wind / seed 3"
    tree = _tree(Path(out))
    (v3d,) = [v for v in _views(tree) if v["view"] == "3D"]
    assert v3d["tracking"] == "/run0/world/quadrotor"
    tabs = _tabs(tree)
    _check_tabs(tabs)
    assert [v["contents"] for v in tabs["position"]] == [[f"/run0/state/{s}/**", f"/run1/state/{s}/**"]
                                                         for s in ("x", "y", "z")]
    assert [v["contents"] for v in tabs["states"]] == [["/run0/state/z_dot/**", "/run1/state/z_dot/**"]]
    # the order each run logged its names in (the direct run, recorded first, then the decoupled run's thrust)
    assert [v["contents"][0] for v in tabs["inputs 1-4"] + tabs["inputs 5"]] == \
        [f"/run0/input/{u}/**" for u in ("f1", "f2", "f3", "f4", "thrust")]
    assert "position (truth)" in tabs  # the decoupled run's truth, which the direct run lacks

    r = CliRunner().invoke(app, ["view", "--separate", str(a.parent), str(b.parent)])
    assert r.exit_code == 0, r.output
    assert called["cmd"][1:] == [str(a), str(b)]


def test_runs_with_the_same_name_get_their_folder(recordings, tmp_path, monkeypatch):
    import tempfile

    from rlc_cli.cli.view import _overlay
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    a = recordings["decoupled"]
    copy = tmp_path / "again" / "recording.rrd"
    copy.parent.mkdir()
    copy.write_bytes(a.read_bytes())
    (out,) = _overlay([str(a), str(copy)])
    assert _recording_name(Path(out)) == "lambda_tube / wind / seed 3 | lambda_tube / wind / seed 3 (again)"


def test_view_of_two_runs_without_a_display_writes_nothing(recordings, monkeypatch, tmp_path):
    import tempfile
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    r = CliRunner().invoke(app, ["view", str(recordings["decoupled"].parent), str(recordings["direct"].parent)])
    assert r.exit_code == 1 and "--web" in r.output
    assert not (tmp_path / "rlc-view").exists()


def test_runs_that_cannot_be_overlaid_open_separately(recordings, tmp_path, monkeypatch):
    """A recording whose header is fine but whose contents are not (rlc_cli/cli/view.py checks the header only)."""
    import tempfile

    from rlc_cli.cli.view import _overlay
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    bad = tmp_path / "bad" / "recording.rrd"
    bad.parent.mkdir()
    bad.write_bytes(b"RRF2" + b"\x00" * 16)
    good = str(recordings["decoupled"])
    assert _overlay([good, str(bad)]) == [good, str(bad)]


def _hidden_and_timeline(path: Path) -> tuple[dict[str, set[str]], str]:
    """The last blueprint's per-view hidden entities ({view id: {entity}}) and the time panel's timeline."""
    reader = rc.RrdReader(str(path))
    hidden: dict[str, set[str]] = {}
    timeline = None
    for entry in reader.blueprints():
        hidden, timeline = {}, None  # the last layout sent is the one shown
        for ch in reader.store(store=entry).stream():
            ep, rb = ch.entity_path, ch.to_record_batch()
            if "/ViewContents/overrides/" in ep and "EntityBehavior:visible" in rb.schema.names:
                view, ent = ep.split("/ViewContents/overrides/")
                if rb.column("EntityBehavior:visible").to_pylist()[-1] == [False]:
                    hidden.setdefault(view, set()).add("/" + ent.removesuffix("/visualizers"))
            elif ep == "/time_panel" and "TimePanelBlueprint:timeline" in rb.schema.names:
                timeline = rb.column("TimePanelBlueprint:timeline").to_pylist()[-1][0]
    return hidden, timeline


def test_direct_scene_opens_readable_in_seconds(recordings):
    """Issue 30: the 12-state scene opens with the axes fitted to the data (every state's and input's constraint
    bounds hidden, toggled in the blueprint panel), the tube along the horizon hidden in the 3D view (its next-step
    box shown), and the time panel on sim_time (seconds)."""
    hidden, timeline = _hidden_and_timeline(recordings["direct"])
    assert timeline == "sim_time"
    flat = set().union(*hidden.values())
    names = ["x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r"]
    assert {f"/state/{s}/bounds" for s in names} | {f"/input/f{i}/bounds" for i in range(1, 5)} | \
        {"/world/tube"} == flat
    assert all(len(v) == 1 for v in hidden.values())  # each in its own view only


def test_direct_tube_plan_and_next_box_are_drawn_at_the_same_steps(recordings):
    """The 3D tube, its next-step box and the plan they belong to are logged at the same steps (they pointed in
    different directions when the plan was logged every step and the tube every 5th)."""
    import rerun as rr
    store = rr.chunk.RrdReader(str(recordings["direct"])).stream().collect()

    def steps(path, col):
        df = store.reader(index="step", contents=path).to_pandas()
        return df.dropna(subset=[col]).sort_values("step")
    tube = steps("/world/tube", "/world/tube:Boxes3D:centers")
    nxt = steps("/world/tube_next", "/world/tube_next:Boxes3D:centers")
    plan = steps("/world/prediction", "/world/prediction:LineStrips3D:strips")
    assert len(tube) >= 5 and list(tube["step"]) == list(nxt["step"]) == list(plan["step"])
    assert all(s % 5 == 0 for s in tube["step"])
    for (_, t), (_, n), (_, p) in zip(tube.iterrows(), nxt.iterrows(), plan.iterrows()):
        centres = np.array([np.asarray(c, float) for c in t["/world/tube:Boxes3D:centers"]])
        halves = np.array([np.asarray(h, float) for h in t["/world/tube:Boxes3D:half_sizes"]])
        np.testing.assert_allclose(np.asarray(n["/world/tube_next:Boxes3D:centers"][0], float), centres[1])
        np.testing.assert_allclose(np.asarray(n["/world/tube_next:Boxes3D:half_sizes"][0], float), halves[1])
        strip = np.asarray([np.asarray(q, float) for q in p["/world/prediction:LineStrips3D:strips"][0]])
        assert strip.shape == centres.shape  # the plan drawn lies in the tube drawn at its step, box by box
        assert np.all(np.abs(strip - centres) <= halves + 1e-12)
