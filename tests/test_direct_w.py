"""W per second, not per step, on the direct plant (docs/design-notes.md, "W per second, not per step"): the rows on
the angles and body rates are the one-period effect |int_0^dt e'| <= bound * dt of per-second bounds, so they scale
linearly with the MPC period and the flight code's 10 Hz values come out at dt = 0.1."""
import numpy as np
from hypothesis import given, settings, strategies as st

from rlc_cli.compose import compose_config
from rlc_cli.plants.quadrotor_direct import rotational_w
from rlc_cli.runner import build_plant


def _w(*ovr):
    plant, _ = build_plant(compose_config(["plant=quadrotor", "scenario=mass_drop", *ovr]))
    return plant.w_max


def test_the_10_hz_rows_are_the_flight_code_values():
    w = _w()
    assert w[6:9].tolist() == [0.002] * 3 and w[9:12].tolist() == [0.05] * 3  # exactly: the golden runs hold


def test_at_50_hz_the_rotational_rows_are_the_10_hz_ones_times_dt_ratio():
    w10, w50 = _w(), _w("plant.dt=0.02")
    np.testing.assert_allclose(w50[6:12], w10[6:12] * 0.2, rtol=1e-12)
    np.testing.assert_allclose(w50[6:12], [4e-4] * 3 + [0.01] * 3, rtol=1e-12)
    # the translational rows stay the ZOH of the acceleration bound: |w_p| <= a dt^2/2, |w_v| <= a dt
    a = w10[3:6] / 0.1
    np.testing.assert_allclose(w50[3:6], a * 0.02, rtol=1e-12)
    np.testing.assert_allclose(w50[0:3], a * 0.02 ** 2 / 2, rtol=1e-12)


def test_the_per_second_bounds_are_config_fields():
    w = _w("plant.w_angle_rate=0.05", "plant.w_rate_accel=2.0", "plant.dt=0.05")
    np.testing.assert_allclose(w[6:12], [0.0025] * 3 + [0.1] * 3, rtol=1e-12)


@settings(max_examples=50, deadline=None)
@given(dt=st.floats(1e-3, 0.5), angle=st.floats(1e-6, 1.0), accel=st.floats(1e-6, 10.0))
def test_the_per_second_effect_does_not_depend_on_the_period(dt, angle, accel):
    w = rotational_w(angle, accel, dt)
    np.testing.assert_allclose(w / dt, [angle] * 3 + [accel] * 3, rtol=1e-12)
    # k periods of dt/k add up to one period of dt: the bound of the summed effect is the same
    np.testing.assert_allclose(3 * rotational_w(angle, accel, dt / 3), w, rtol=1e-12)
