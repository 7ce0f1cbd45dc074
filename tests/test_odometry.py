"""Odometry unwrapping: a continuous pose across any number of counter wraps, forward and backward."""
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from aria_link.profiles import EXACT_ANGLE_CONV, load_profile
from aria_link.protocol import OdometryTracker


@given(st.integers(0, 0x7FFF), st.integers(0, 0x7FFF), st.integers(0, 4095),
       st.lists(st.tuples(st.integers(-16000, 16000), st.integers(-16000, 16000), st.integers(-2000, 2000)),
                min_size=1, max_size=200))
def test_continuous_pose_across_wraps(x0, y0, th0, steps):
    odo = OdometryTracker(position_unit_m=0.001)
    odo.update(x0, y0, th0)
    x, y, th = x0, y0, th0
    for dx, dy, dth in steps:
        x, y, th = x + dx, y + dy, th + dth
        pose = odo.update(x % 32768, y % 32768, th % 4096)
    assert pose[0] == pytest.approx(x * 0.001, abs=1e-6)
    assert pose[1] == pytest.approx(y * 0.001, abs=1e-6)
    assert pose[2] == pytest.approx(th * EXACT_ANGLE_CONV, abs=1e-9)


def test_many_forward_and_backward_wraps():
    odo = OdometryTracker(load_profile("p3dx-sh"))
    x = 0
    odo.update(0, 0, 0)
    for _ in range(10 * 32768 // 3000):  # drive forward over ten wraps of the 15-bit counter
        x += 3000
        odo.update(x % 32768, 0, 0)
    for _ in range(20 * 32768 // 3000):  # and back twice as far
        x -= 3000
        odo.update(x % 32768, 0, 0)
    assert odo.x == pytest.approx(x / 1000.0)
    assert odo.x < -300


def test_reference_wrap_examples():
    odo = OdometryTracker(load_profile("p3dx-sh"))
    odo.update(0, 0x7FF0, 0)
    assert odo.update(0, 0x0010, 0)[1] == pytest.approx((0x7FF0 + 32) / 1000)  # +32 mm, not -32.7 m
    odo = OdometryTracker(load_profile("p3dx-sh"))
    odo.update(1000, 0, 0)
    assert odo.update(0xFFFF, 0, 0)[0] == pytest.approx(-0.001)  # two's complement -1 reads as -1 mm


def test_heading_crossing_zero_uses_the_exact_factor():
    odo = OdometryTracker(load_profile("p3dx-sh"))
    odo.update(0, 0, 4095)
    th = odo.update(0, 0, 5)[2]
    assert th == pytest.approx((4095 + 6) * 2 * math.pi / 4096)  # +0.53 deg, not ARIA's +1.46
    assert odo.update(0, 0, 4090)[2] == pytest.approx(4090 * 2 * math.pi / 4096)  # back across zero


def test_non_sh_position_units():
    odo = OdometryTracker(load_profile("p3dx"))  # 0.485 mm per unit
    odo.update(0, 0, 0)
    assert odo.update(1000, 0, 0)[0] == pytest.approx(0.485)


def test_reset_restarts_from_the_next_reading():
    odo = OdometryTracker(position_unit_m=0.001)
    odo.update(100, 0, 0)
    odo.reset()
    assert odo.update(30000, 0, 0)[0] == pytest.approx(30.0)
