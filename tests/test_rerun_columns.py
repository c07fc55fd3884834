"""The Rerun sink's columnar sends hold what one log call per step held (rlc_cli/sinks/rerun.py): the tube bar chart
built as one TensorData column, and the planned tube boxes computed as arrays."""
import numpy as np
import rerun as rr

from rlc_cli.sinks.rerun import RerunSink, _bar_chart_column


def test_bar_chart_column_reads_back_like_one_bar_chart_per_step(tmp_path):
    f = tmp_path / "bars.rrd"
    rec = rr.RecordingStream("test-bars")
    rec.save(str(f))
    rng = np.random.default_rng(0)
    vals = [rng.uniform(0, 1, size=n) for n in (21, 20, 7)]  # a shrinking horizon changes the length
    steps = [0, 5, 10]
    col = _bar_chart_column(vals)
    assert col is not None
    rr.send_columns("/col", indexes=[rr.TimeColumn("step", sequence=steps)], columns=[col], recording=rec)
    for s, v in zip(steps, vals):
        rec.set_time("step", sequence=s)
        rec.log("/one", rr.BarChart(v))
    rec.flush()
    rec.disconnect()
    t = rr.chunk.RrdReader(str(f)).stream().collect().reader(index="step").to_arrow_table()
    a, b = t.column("/col:BarChart:values").to_pylist(), t.column("/one:BarChart:values").to_pylist()
    assert a == b
    got = [np.asarray(r[0]["buffer"]) for r in a]
    for g, v in zip(got, vals):
        np.testing.assert_array_equal(g, v)


def test_planned_boxes_match_the_per_step_formula(tmp_path):
    sink = RerunSink.__new__(RerunSink)  # only the geometry helper: no recording stream
    sink.pred_axes, sink.tube_support = {0: 0, 1: 1, 2: 2}, {0: (0.2, 0.3), 2: (0.1, 0.05)}
    rng = np.random.default_rng(3)
    L = 6
    xp, trans = rng.normal(size=(L, 3)), rng.normal(size=3)
    tube = rng.uniform(0.1, 1.0, size=L + 1)
    tube[2] = np.nan  # a non-finite entry keeps the default half size there
    plan, c, h = sink._planned_boxes(trans, xp, tube)
    for l in range(L):
        cc, hh = trans + np.array([0.05 * (l + 1), 0.0, 0.0]), np.full(3, 0.004)
        for ax, i in sink.pred_axes.items():
            cc[ax] = xp[l, i]
        np.testing.assert_allclose(plan[l], cc, rtol=1e-14, atol=1e-15)  # the plan itself, no tube offset
        for ax, i in sink.pred_axes.items():
            if i in sink.tube_support and np.isfinite(tube[l]):
                lo, hi = sink.tube_support[i]
                cc[ax] += 0.5 * tube[l] * (hi - lo)
                hh[ax] = max(0.5 * tube[l] * (hi + lo), 1e-4)
        np.testing.assert_allclose(c[l], cc, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(h[l], hh, rtol=1e-14, atol=1e-15)


def test_ready_scalar_columns_are_the_sdks_columns(tmp_path):
    """The flush's scalar columns (built as Arrow directly) equal rr.Scalars.columns, partitioned or not, and read
    back the same from a recording."""
    from rlc_cli.sinks.rerun import _scalars, _Sender
    v = np.array([0.5, np.nan, -1.25, 3.0])
    for width in (1, 2):
        mine = _scalars(v, width)[0]
        sdk = rr.Scalars.columns(scalars=v)
        sdk = next(iter(sdk.partition([width] * (v.size // width)) if width > 1 else sdk))
        a, b = mine.as_arrow_array(), sdk.as_arrow_array()
        assert a.type == b.type and a.offsets.equals(b.offsets) and a.null_count == b.null_count == 0
        np.testing.assert_array_equal(a.values.to_numpy(), b.values.to_numpy())  # NaN where NaN
        assert mine.component_descriptor() == sdk.component_descriptor()
    f = tmp_path / "s.rrd"
    rec = rr.RecordingStream("test-scalars")
    rec.save(str(f))
    its, steps, times = np.zeros(4, np.int64), np.arange(4, dtype=np.int64), 0.02 * np.arange(4)
    send = _Sender(rec, its, steps, times)
    send("/mine", _scalars(v))
    send("/mine_masked", _scalars(v[[0, 2]]), np.array([True, False, True, False]))
    idx = [rr.TimeColumn("iteration", sequence=its), rr.TimeColumn("step", sequence=steps),
           rr.TimeColumn("sim_time", duration=times)]
    rr.send_columns("/sdk", indexes=idx, columns=rr.Scalars.columns(scalars=v), recording=rec)
    rec.flush()
    rec.disconnect()
    t = rr.chunk.RrdReader(str(f)).stream().collect().reader(index="step").to_arrow_table()
    a, b = t.column("/mine:Scalars:scalars").to_pylist(), t.column("/sdk:Scalars:scalars").to_pylist()
    assert [x if x == x else "nan" for r in a for x in r] == [x if x == x else "nan" for r in b for x in r]
    assert t.column("/mine_masked:Scalars:scalars").to_pylist() == [[0.5], None, [-1.25], None]
