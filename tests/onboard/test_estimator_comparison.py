"""Shadow estimators for the localization benchmark: dead reckoning and the EKFs without floor codes."""

from __future__ import annotations

import math

import pytest

from onboard.ekf import EkfParams
from onboard.estimator_comparison import DeadReckoning, EstimatorComparison


def test_dead_reckoning_drives_a_quarter_circle_exactly_enough() -> None:
    pose = DeadReckoning(0.0, 0.0, 0.0)
    radius, speed = 2.0, 0.5
    steps = round((math.pi / 2) * radius / speed / 0.01)
    for _ in range(steps):
        pose.step(0.01, speed, 0.0, speed / radius)
    assert (pose.x_m, pose.y_m) == (pytest.approx(2.0, abs=2e-3), pytest.approx(2.0, abs=2e-3))
    assert pose.yaw_rad == pytest.approx(math.pi / 2, abs=2e-3)


def test_dead_reckoning_slides_sideways_as_a_mecanum_vehicle_does() -> None:
    pose = DeadReckoning(1.0, 1.0, math.pi / 2)
    for _ in range(100):
        pose.step(0.01, 0.0, 0.3, 0.0)  # 0.3 m/s to its left while facing north: westwards
    assert (pose.x_m, pose.y_m) == (pytest.approx(0.7), pytest.approx(1.0))


def test_the_comparison_holds_the_last_twist_between_odometry_samples() -> None:
    comparison = EstimatorComparison(EkfParams(), 0.0, 0.0, 0.0)
    comparison.step(0.01, (1.0, 0.0, 0.0), None)
    comparison.step(0.01, None, 0.0)  # no new odometry: the wheels still turn as last reported
    assert comparison.poses()["odometry_only"][0] == pytest.approx(0.02)
    assert set(comparison.poses()) == {"odometry_only", "ekf_odometry_gyro", "ekf_odometry_imu"}
