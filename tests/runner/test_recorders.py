"""Unit tests of rlc_cli/runner/recorders.py: the recorders with fake sinks (what `Parquet` and `Recording` hand
their sink per step, iteration and finish; a resumed recording's earlier segment kept aside and merged; a stopped
file writer turned into the recording's OSError, docs/outputs.md), `Fault`, and the geometry the recording draws
(`tube_pair`, `_tube_plane`, `_tube_support`: X0's projection and supports, from its vertices or from H_x).

A recorder that raises inside a real run (a named failed step): tests/test_guards_and_readers.py."""
import errno
import itertools
from types import SimpleNamespace

import numpy as np
import pytest

from rlc_cli.core.contracts import StepInfo
from rlc_cli.runner import recorders as R

# X0 = {H_x x <= 1} over the states (x, v, z): x in [-1, 2], v in [-0.5, 3], z in [-4, 1] and x + v <= 1.
H_X = np.array([[0.5, 0, 0], [-1, 0, 0], [0, 1 / 3, 0], [0, -2, 0], [0, 0, 1], [0, 0, -0.25], [1, 1, 0]], float)
STATES = ("x", "v", "z")


def _vertices(H: np.ndarray) -> np.ndarray:
    """{H x <= 1}'s vertices by brute force (every 3 rows that meet in one point inside), the tests' own oracle."""
    out = []
    for rows in itertools.combinations(range(len(H)), 3):
        A = H[list(rows)]
        if abs(np.linalg.det(A)) > 1e-12:
            x = np.linalg.solve(A, np.ones(3))
            if np.all(H @ x <= 1 + 1e-9) and not any(np.allclose(x, y) for y in out):
                out.append(x)
    return np.array(out)


def _area(P: np.ndarray) -> float:
    """The signed area of a polygon (positive: counter-clockwise)."""
    x, y = P[:, 0], P[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


# ----------------------------------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("setting, declared, names, want", [
    (None, ("z", "vz"), ("z", "vz"), None),  # the off switch, whatever the plant declares
    (["a", "b"], ("z", "vz"), ("z", "vz"), ("a", "b")),  # explicit: as given (the preflight checks the names)
    ("auto", ["z", "vz"], ("x", "z", "vz"), ("z", "vz")),  # the plant's declared pair
    ("auto", None, ("p", "q"), ("p", "q")),  # a 2-state model: both
    ("auto", None, ("p", "q", "r"), None),  # more states and nothing declared: none
])
def test_tube_pair_resolves_the_setting(setting, declared, names, want):
    assert R.tube_pair(setting, declared, names) == want


@pytest.mark.parametrize("with_vertices", [True, False])
def test_the_tube_plane_is_x0_projected_counter_clockwise(with_vertices):
    design = SimpleNamespace(H_x=H_X, vertices=_vertices(H_X) if with_vertices else None)
    idx, P = R._tube_plane(("x", "v"), design, STATES)
    assert idx == [0, 1]
    assert {tuple(np.round(p, 9)) for p in P} == {(-1.0, -0.5), (1.5, -0.5), (-1.0, 2.0)}
    assert _area(P) == pytest.approx(0.5 * 2.5 * 2.5)  # counter-clockwise, the triangle's area
    idx, P = R._tube_plane(("z", "x"), design, STATES)
    assert idx == [2, 0] and {tuple(np.round(p, 9)) for p in P} == {(-4, -1), (1, -1), (1, 1.5), (-4, 1.5)}
    assert R._tube_plane(None, design, STATES) is None and R._tube_plane(("x", "v"), None, STATES) is None


@pytest.mark.parametrize("with_vertices", [True, False])
def test_the_tube_support_is_x0s_extent_along_the_position_states(with_vertices):
    design = SimpleNamespace(H_x=H_X, vertices=_vertices(H_X) if with_vertices else np.zeros((0, 3)))
    sup = R._tube_support(design, STATES)
    assert sorted(sup) == [0, 2]  # x and z; v is no position
    assert sup[0] == pytest.approx((1.0, 1.5)) and sup[2] == pytest.approx((4.0, 1.0))  # (below, above)
    assert R._tube_support(None, STATES) == {}


def test_a_fault_names_its_kind_and_message():
    f = R.Fault("plant_error", "fake.simulate raised ValueError: bad")
    assert (f.kind, f.message, str(f)) == ("plant_error", "fake.simulate raised ValueError: bad",
                                           "plant_error: fake.simulate raised ValueError: bad")


# ------------------------------------------------------------------------------------------------ fake sinks
class _Sink:
    """Records every call a recorder makes on it, as (method, args)."""

    def __init__(self, *args, **kwargs):
        self.calls, self.args, self.kwargs, self.rec = [], args, kwargs, object()

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return lambda *a, **k: self.calls.append((name, a))

    def events(self):
        return [(a[0], a[1] if len(a) > 1 else None) for n, a in self.calls if n == "event"]


def test_parquet_writes_each_iteration_its_arrays_and_the_table_after_a_resume():
    p = object.__new__(R.Parquet)
    p.sink, p.replays = _Sink(), 0
    p.step(None, {"k": 1})
    p.iteration(0, {"cost": 1.0}, {}, None)  # no arrays: none written
    p.iteration(1, {"cost": 2.0}, {"sets": 3}, None)
    p.finish(None, {}, {}, 5)
    assert [c[0] for c in p.sink.calls] == ["step", "end_iteration", "end_iteration", "iteration_arrays"]
    assert p.sink.calls[3] == ("iteration_arrays", (1, {"sets": 3}))
    p.replayed({"cost": 0.5})
    p.replayed({"cost": 0.7})
    p.finish(None, {}, {}, 5)
    assert p.replays == 2 and [c[0] for c in p.sink.calls[4:]] == ["add_summary", "add_summary", "write_iterations"]


def _recording(**kw) -> R.Recording:
    rec = object.__new__(R.Recording)
    rec.sink, rec.path, rec.dt, rec.scenario_name = _Sink(), "rec.rrd", 0.1, "gusts"
    rec.scenario = SimpleNamespace(events=lambda t0, t1: [f"gust in ({t0:.1f}, {t1:.1f}]"])
    rec.__dict__.update(kw)
    return rec


def _step(rec, solved=True, in_set=True, sme=False, reinflated=False):
    info = StepInfo(theta_lo=np.array([1.0, 2.0]), theta_hi=np.array([3.0, 4.5]), sme_reinflated=reinflated)
    r = SimpleNamespace(iteration=1, step=4, gstep=9, t=0.5, x_model=0, u=0, info=info, x=0, wind=None)
    rec.step(r, {"solved": solved, "in_set": in_set, "sme_infeasible": sme, "solver_status": "primal_infeasible"})


def test_a_recorded_step_logs_its_failures_and_the_scenarios_events_in_its_interval():
    rec = _recording()
    _step(rec)
    assert rec.sink.calls[0] == ("set_time", (1, 9, 0.5)) and rec.sink.events() == [("gust in (0.4, 0.5]", "WARN")]
    rec = _recording()
    _step(rec, solved=False, in_set=False, sme=True, reinflated=True)
    assert rec.sink.events()[:3] == [
        ("QP primal_infeasible at iteration 1 step 4; fallback input", "WARN"),
        ("theta_true left Theta_k at iteration 1 step 4", "ERROR"),
        ("breach: set-membership update infeasible at iteration 1 step 4, the data falsify Theta_k (reinflated to "
         "[1, 2] .. [3, 4.5])", "ERROR")]
    rec = _recording()
    _step(rec, sme=True)
    assert rec.sink.events()[0][0].endswith("the data falsify Theta_k (set kept)")


def test_a_scenario_whose_events_raise_is_a_scenario_fault():
    def boom(t0, t1):
        raise ValueError("no wind table")
    rec = _recording(scenario=SimpleNamespace(events=boom))
    with pytest.raises(R.Fault) as e:
        _step(rec)
    assert e.value.kind == "scenario_error" and e.value.message == "gusts.events raised ValueError: no wind table"


def _run(tmp_path, design=None, pose=None, iterations=1, projected=False):
    rd = SimpleNamespace(path=tmp_path, recording=tmp_path / "recording.rrd",
                         recording_before_resume=tmp_path / "recording.before-resume.rrd")
    rc = SimpleNamespace(controller=SimpleNamespace(name="lambda_tube"), plant=SimpleNamespace(name="alt"),
                         scenario=SimpleNamespace(name="gusts"), seed=3, runner=SimpleNamespace(iterations=iterations),
                         logging=SimpleNamespace(rerun_horizon=True, rerun_tube_every=5, tube_states="auto"))
    model = SimpleNamespace(input_names=("a",), param_names=("th",), dt=0.1)
    problem = SimpleNamespace(x_bounds=(np.array([0.1, -10]), np.array([1.5, 10])), u_bounds=(0, 1),
                              x_ref=np.array([1.0, 0.0]), model=model)
    pv = SimpleNamespace(pose=pose, rotors=None, scene=None, truth_visuals=None, tube_states=None,
                         projected=projected, state_names=("x", "z", "z_dot") if projected else ("z", "z_dot"))
    return SimpleNamespace(rd=rd, rc=rc, problem=problem, plant=pv, model_state_names=("z", "z_dot"), run_id="r-1",
                           properties={}, ctl=SimpleNamespace(extra_columns={}, tube_horizon=None), design=design,
                           scenario=SimpleNamespace(events=lambda t0, t1: []), meta={})


@pytest.fixture
def fake_rerun(monkeypatch):
    """The Rerun sink and the merge of recordings replaced by fakes; returns the merges made, as (parts, into)."""
    import rlc_cli.sinks.rerun
    import rlc_cli.sinks.rrd
    merges = []
    monkeypatch.setattr(rlc_cli.sinks.rerun, "RerunSink", _Sink)
    monkeypatch.setattr(rlc_cli.sinks.rrd, "merge_recordings",
                        lambda parts, into: merges.append((list(parts), into)) or {"segments": len(parts)})
    return merges


def test_a_recording_hands_its_sink_the_runs_names_bounds_and_timeline(tmp_path, fake_rerun):
    rec = R.Recording(_run(tmp_path), resume=False)
    s = rec.sink
    assert s.args[:3] == (tmp_path / "recording.rrd", "r-1", ("z", "z_dot")) and s.args[3:5] == (("a",), ("th",))
    kw = s.kwargs
    assert kw["pred_axes"] == {2: 0} and kw["full_state_names"] is None and kw["timeline"] == "sim_time"
    assert kw["tube_plane"] is None and kw["tube_support"] == {}  # no tube design, no tube horizon
    assert kw["name"].startswith("lambda_tube") and fake_rerun == []
    assert [c[0] for c in s.calls] == ["set_time", "event"] and s.calls[0] == ("set_time", (0, 0, 0.0))
    assert s.events() == [("run r-1: lambda_tube on alt, scenario gusts", None)]
    kw = R.Recording(_run(tmp_path, iterations=3, projected=True), resume=False).sink.kwargs
    assert kw["timeline"] == "step" and kw["full_state_names"] == ("x", "z", "z_dot")


def test_a_posed_plant_gets_the_world_at_its_altitude_and_a_bad_design_its_warnings(tmp_path, fake_rerun):
    d = SimpleNamespace(s_stationary=0.9, a_f=0.5, terminal_lhs=0.7, terminal_invariant=False, eta_invariant=0.0123,
                        vertices=None, H_x=np.eye(2))
    s = R.Recording(_run(tmp_path, design=d, pose=lambda x: None), resume=False).sink
    assert ("static_world", (1.0, 0.1, 1.5)) in s.calls  # x_ref and the bounds of z
    ev = s.events()
    assert ev[1][0].startswith("stationary tube 0.900 >= terminal scaling a_f 0.500") and ev[1][1] == "WARN"
    assert ev[2] == ("terminal set not invariant at the prior (bound 0.700 > a_f 0.500); invariant once "
                     "eta <= 0.0123", "WARN")
    fine = SimpleNamespace(**{**vars(d), "s_stationary": 0.4, "terminal_lhs": np.inf})
    assert len(R.Recording(_run(tmp_path, design=fine), resume=False).sink.events()) == 1  # the run line only


def test_a_resumed_recording_keeps_the_earlier_segment_and_merges_it_at_the_end(tmp_path, fake_rerun):
    run = _run(tmp_path)
    run.rd.recording.write_bytes(b"first")
    rec = R.Recording(run, resume=True)
    assert run.rd.recording_before_resume.read_bytes() == b"first" and not run.rd.recording.exists()
    assert fake_rerun == []
    sink = rec.sink
    rec.finish(run, {"total_cost": 12.34567, "violations": 2}, {"iteration": 1.0, "t": 2.5}, 40)
    assert sink.calls[-3:] == [("set_time", (1, 40, 2.5)), ("event", ("run finished: cost 12.35, violations 2",)),
                               ("close", ())]
    assert rec.sink is None and fake_rerun == [([run.rd.recording_before_resume, run.rd.recording],
                                                run.rd.recording)]
    assert run.meta["recording_merge"] == {"segments": 2}
    rec.close()  # closed once only


def test_a_resume_after_a_failed_merge_merges_both_earlier_segments_first(tmp_path, fake_rerun):
    run = _run(tmp_path)
    run.rd.recording.write_bytes(b"second")
    run.rd.recording_before_resume.write_bytes(b"first")
    R.Recording(run, resume=True)
    assert fake_rerun == [([run.rd.recording_before_resume, run.rd.recording], run.rd.recording_before_resume)]
    assert run.rd.recording.read_bytes() == b"second"  # merged into the earlier segment, not moved over it


def test_a_run_without_an_earlier_segment_finishes_without_merging(tmp_path, fake_rerun):
    run = _run(tmp_path)
    rec = R.Recording(run, resume=False)
    rec.finish(run, {"total_cost": 1.0, "violations": 0}, {"iteration": 0, "t": 1.0}, 10)
    assert rec.sink is not None and fake_rerun == [] and "recording_merge" not in run.meta


# --------------------------------------------------------------------------------------- a stopped file writer
@pytest.mark.parametrize("free, code", [(0, errno.ENOSPC), (5, errno.EIO), (None, errno.EIO)])
def test_a_stopped_file_writer_is_the_recordings_oserror(monkeypatch, free, code):
    def statvfs(path):
        if free is None:
            raise OSError("no such file system")
        return SimpleNamespace(f_bavail=free)
    abandoned = []
    monkeypatch.setattr(R.os, "statvfs", statvfs)
    monkeypatch.setattr(R, "_abandon", abandoned.append)
    rec = _recording()
    broken = rec.sink
    with pytest.raises(OSError) as e:
        with rec._writing():
            raise RuntimeError("File-writer stopped")
    assert e.value.errno == code and e.value.filename == "rec.rrd" and "File-writer stopped" in str(e.value)
    assert rec.sink is None and abandoned == [broken.rec]  # never flushed again
    rec.close()  # nothing left to close


def test_another_runtime_error_of_the_recording_is_not_translated(monkeypatch):
    monkeypatch.setattr(R, "_abandon", lambda rec: pytest.fail("abandoned"))
    rec = _recording()
    with pytest.raises(RuntimeError, match="^some other failure$"):
        with rec._writing():
            raise RuntimeError("some other failure")
    assert rec.sink is not None


@pytest.mark.parametrize("names, drawn", [(("x", "y", "z", "vz"), (0.8, 0.1, 1.5)), (("p", "v"), None)])
def test_the_world_draws_the_altitude_only_for_a_state_named_z(names, drawn):
    """A posed plant's 3D view gets the altitude's reference point and limits from its state `z`; a posed plant with
    no state named z gets none (not its first state's, which need not be a height)."""
    rec = _recording()
    x_ref, lo, hi = (np.array(v, float)[:len(names)] for v in ([0.3, 0.2, 0.8, 0.0], [-1, -1, 0.1, -5], [1, 1, 1.5, 5]))
    run = SimpleNamespace(
        plant=SimpleNamespace(pose=lambda x: [0.0, 0.0, 0.0], truth_visuals=None), design=None, run_id="r",
        rc=SimpleNamespace(controller=SimpleNamespace(name="c"), plant=SimpleNamespace(name="p"),
                           scenario=SimpleNamespace(name="s")), problem=SimpleNamespace(x_ref=x_ref))
    rec._start(run, names, lo, hi)
    world = [a for name, a in rec.sink.calls if name == "static_world"]
    assert world == ([] if drawn is None else [drawn])
