"""Mecanum kinematics: the ros2_controllers sign conventions, round trips and saturation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from interfaces.vehicle import load_vehicle
from onboard.kinematics import MecanumKinematics

# r = 0.1 m, lx = 0.3 m, ly = 0.25 m: k = 0.55 m, numbers easy to check by hand.
KIN = MecanumKinematics(radius_m=0.1, half_wheelbase_m=0.3, half_track_m=0.25)


def test_pure_forward_drives_all_wheels_forward() -> None:
    # 0.5 m/s / 0.1 m = 5 rad/s on every wheel.
    np.testing.assert_allclose(KIN.inverse(0.5, 0.0, 0.0), [5.0, 5.0, 5.0, 5.0])


def test_pure_lateral_left_counter_rotates_the_diagonals() -> None:
    # Strafing left: FL and RR run backwards, FR and RL forwards, 5 rad/s each.
    np.testing.assert_allclose(KIN.inverse(0.0, 0.5, 0.0), [-5.0, 5.0, 5.0, -5.0])


def test_pure_rotation_counter_clockwise_runs_right_side_forward() -> None:
    # 1 rad/s CCW: k w / r = 0.55 / 0.1 = 5.5 rad/s; left wheels back, right wheels forward.
    np.testing.assert_allclose(KIN.inverse(0.0, 0.0, 1.0), [-5.5, 5.5, -5.5, 5.5])


def test_forward_recovers_the_hand_vectors() -> None:
    np.testing.assert_allclose(KIN.forward(np.array([5.0, 5.0, 5.0, 5.0])), (0.5, 0.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(KIN.forward(np.array([-5.0, 5.0, 5.0, -5.0])), (0.0, 0.5, 0.0), atol=1e-12)
    np.testing.assert_allclose(KIN.forward(np.array([-5.5, 5.5, -5.5, 5.5])), (0.0, 0.0, 1.0), atol=1e-12)


def test_round_trip_on_random_twists() -> None:
    kin = MecanumKinematics.from_spec(load_vehicle().wheels)
    rng = np.random.default_rng(1234)
    for vx, vy, w in rng.uniform(-2.0, 2.0, size=(500, 3)):
        np.testing.assert_allclose(kin.forward(kin.inverse(vx, vy, w)), (vx, vy, w), atol=1e-12)


def test_forward_is_the_least_squares_fit_of_inconsistent_speeds() -> None:
    rng = np.random.default_rng(7)
    r, k = KIN.radius_m, KIN.k_m
    jacobian = np.array([[1, -1, -k], [1, 1, k], [1, 1, -k], [1, -1, k]]) / r
    for _ in range(50):
        wheels = rng.normal(0.0, 10.0, size=4)
        expected, *_ = np.linalg.lstsq(jacobian, wheels, rcond=None)
        np.testing.assert_allclose(KIN.forward(wheels), expected, atol=1e-9)


def test_forward_rejects_wrong_shape() -> None:
    with pytest.raises(ValueError):
        KIN.forward(np.zeros(3))


def test_saturate_leaves_a_feasible_twist_alone() -> None:
    assert KIN.saturate(0.5, 0.1, 0.2, max_wheel_speed_rad_s=30.0) == (0.5, 0.1, 0.2)


def test_saturate_keeps_direction_and_puts_fastest_wheel_at_the_limit() -> None:
    rng = np.random.default_rng(99)
    limit_rad_s = 20.0
    for vx, vy, w in rng.uniform(-5.0, 5.0, size=(200, 3)):
        out = np.array(KIN.saturate(vx, vy, w, limit_rad_s))
        original = np.array([vx, vy, w])
        if np.max(np.abs(KIN.inverse(vx, vy, w))) <= limit_rad_s:
            np.testing.assert_array_equal(out, original)
            continue
        # Same direction: out is a positive multiple of the original.
        scale = float(out @ original / (original @ original))
        assert 0.0 < scale < 1.0
        np.testing.assert_allclose(out, scale * original, atol=1e-12)
        assert np.max(np.abs(KIN.inverse(*out))) == pytest.approx(limit_rad_s, rel=1e-12)


def test_saturation_and_forward_on_plain_floats_match_the_array_forms() -> None:
    rng = np.random.default_rng(5)
    for vx, vy, w in rng.uniform(-3.0, 3.0, (200, 3)).tolist():
        fastest = float(np.max(np.abs(KIN.inverse(vx, vy, w))))
        expected = (vx, vy, w) if fastest <= 12.0 else tuple(v * (12.0 / fastest) for v in (vx, vy, w))
        assert KIN.saturate(vx, vy, w, 12.0) == expected
        wheels = KIN.inverse(vx, vy, w)
        assert KIN.forward_speeds(*wheels.tolist()) == KIN.forward(wheels)
    # np.max kept a NaN, so the twist comes back NaN rather than unscaled
    assert all(math.isnan(v) for v in KIN.saturate(float("nan"), 0.0, 0.0, 12.0))


def test_inverse_on_plain_floats_gives_the_array_formula_bit_for_bit() -> None:
    # The motion group's wheel setpoints come from `inverse_list`: each speed must be the bits of the
    # array expression it replaced, (vx - vy - k w, ...) / r on a float64 array, signed zeros included.
    rng = np.random.default_rng(6)
    twists = [*rng.uniform(-3.0, 3.0, (300, 3)).tolist(), [0.0, -0.0, 0.0], [-0.0, 0.0, -0.0], [1.0, 1.0, 0.0]]
    for vx, vy, w in twists:
        kw = KIN.k_m * w
        expected = np.array([vx - vy - kw, vx + vy + kw, vx + vy - kw, vx - vy + kw], dtype=np.float64) / KIN.radius_m
        assert [v.hex() for v in KIN.inverse_list(vx, vy, w)] == [float(v).hex() for v in expected]
        assert KIN.inverse(vx, vy, w).tobytes() == expected.tobytes()
