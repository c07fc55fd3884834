"""Set operations: property tests against closed forms and known polytopes."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rlc_cli.core.polytope import Polytope, box_support_rows, box_vertices, unit_cube_vertices

floats = st.floats(min_value=-5, max_value=5, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(floats, st.floats(min_value=0.01, max_value=3)), min_size=1, max_size=4),
       st.lists(floats, min_size=4, max_size=4))
def test_box_support_lp_equals_closed_form(spec, d):
    lo = np.array([c - r for c, r in spec])
    hi = np.array([c + r for c, r in spec])
    n = lo.size
    direction = np.array(d[:n])
    P = Polytope.box(lo, hi)
    closed = box_support_rows(direction[None], 0.5 * (hi - lo), 0.5 * (hi + lo))[0]
    assert P.support(direction) == pytest.approx(closed, abs=1e-7)
    blo, bhi = P.bounding_box()
    np.testing.assert_allclose(blo, lo, atol=1e-8)
    np.testing.assert_allclose(bhi, hi, atol=1e-8)


def test_vertices_of_known_polytopes():
    sq = Polytope.box([-1, -2], [3, 2])
    V = sq.vertices()
    assert sorted(map(tuple, np.round(V, 9))) == [(-1, -2), (-1, 2), (3, -2), (3, 2)]
    tri = Polytope(np.array([[-1, 0], [0, -1], [1, 1]]), np.array([0, 0, 1]))
    assert sorted(map(tuple, np.round(tri.vertices(), 9))) == [(0, 0), (0, 1), (1, 0)]
    # a redundant row does not add a vertex
    tri2 = Polytope(np.vstack([tri.H, [1, 1]]), np.concatenate([tri.h, [5]]))
    assert tri2.vertices().shape == (3, 2)
    assert tri2.remove_redundant().H.shape[0] == 3
    assert len(box_vertices([0, 0, 0], [1, 1, 1])) == 8
    np.testing.assert_allclose(np.abs(unit_cube_vertices(2)), 0.5)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(floats, floats), min_size=3, max_size=8))
def test_remove_redundant_preserves_the_set(points):
    """The set {x : H x <= 1} with random extra rows: same support in every direction after simplification."""
    rng = np.random.default_rng(len(points))
    H = np.vstack([np.eye(2), -np.eye(2), np.array(points) * 0.3])
    P = Polytope(H, np.ones(H.shape[0]))
    R = P.remove_redundant()
    assert R.H.shape[0] <= P.H.shape[0]
    for d in rng.normal(size=(8, 2)):
        assert R.support(d) == pytest.approx(P.support(d), abs=1e-7)


def test_containment_and_emptiness():
    big, small = Polytope.box([-2, -2], [2, 2]), Polytope.box([-1, 0], [1, 1])
    assert big.contains_polytope(small) and not small.contains_polytope(big)
    assert big.contains([1.5, -1.9]) and not big.contains([2.1, 0])
    assert Polytope(np.array([[1.0], [-1.0]]), np.array([-1.0, -1.0])).is_empty()
    assert not big.is_empty()
