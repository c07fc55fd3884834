"""The cost-growth bench's helpers (benchmarks/bench_methods.py): the fitted exponent and factor recover known power
and exponential laws, the linear n_theta family is the tests/test_extending.py family (the one tasks/bench.py sweeps)
for n_theta <= 3 and adds a fourth parameter, and the table prints every method at every point."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import bench_methods as bm  # noqa: E402

from rlc_cli.compose import compose_config  # noqa: E402
from rlc_cli.runner import build_plant, control_problem  # noqa: E402
from rlc_cli.tasks.bench import PARAM_PLANTS  # noqa: E402


def test_exponent_and_factor_recover_known_laws():
    N = np.array([10, 20, 40, 80])
    assert bm.exponent(N, 0.3 * N ** 1.5) == pytest.approx(1.5, abs=1e-12)
    assert bm.exponent(N, np.full(4, 2.0)) == pytest.approx(0.0, abs=1e-12)
    p = np.array([1, 2, 3, 4])
    assert bm.growth_factor(p, 0.7 * 2.0 ** p) == pytest.approx(2.0, rel=1e-12)


def _model(over):
    rc = compose_config(over)
    plant, _ = build_plant(rc)
    return control_problem(rc, plant).model


@pytest.mark.parametrize("p", [1, 2, 3])
def test_linear_family_is_the_swept_family(p):
    a, b = _model(bm.linear_family(p)), _model(PARAM_PLANTS[p])
    assert a.p == b.p == p
    for name in ("A0", "A", "B0", "B", "E0", "E"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_linear_family_has_four_parameters():
    m = _model(bm.linear_family(4))
    assert m.p == 4
    np.testing.assert_array_equal(m.A[3], [[0, 0], [-0.02, 0]])
    assert not np.any(m.B[3]) and not np.any(m.E[3])


def test_growth_table_lists_every_method_and_point():
    pt = {k: {"cpu_ms": {"median": 1.0 + i}} for i, (k, _) in enumerate(bm.GROWTH)}
    res = {"horizon": {str(N): pt for N in bm.HORIZONS}, "n_theta": {str(p): pt for p in bm.N_THETA},
           "exponent_N": {k: 0.5 for k, _ in bm.GROWTH}, "exponent_n_theta": {k: 1.0 for k, _ in bm.GROWTH},
           "factor_per_theta": {k: 2.0 for k, _ in bm.GROWTH}}
    md = bm.growth_markdown(res).splitlines()
    assert len(md) == 2 + len(bm.GROWTH)
    assert md[0].count("|") == md[2].count("|") == 2 + len(bm.HORIZONS) + len(bm.N_THETA) + 3
    assert md[-1].startswith("| ht | 5 | 5 | 5 | 5 | 0.50 |")
