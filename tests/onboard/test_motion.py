"""Jerk-limited twist profile: limits hold, timing, retargeting, independent yaw, stop, fallback."""

from __future__ import annotations

import numpy as np
import pytest
from ruckig import Result, RuckigError

from interfaces.vehicle import MotionLimits
from onboard.motion import TwistProfile, jerk_limited_time_s

# Fixed limits (the MX-1's of the first release): the expectations below are derived from them, so a
# retune of the vehicle file must not move them.
LIMITS = MotionLimits(max_speed_m_s=1.0, max_yaw_rate_rad_s=1.0, max_accel_m_s2=0.5, max_yaw_accel_rad_s2=1.0,
                      max_jerk_m_s3=1.0, max_yaw_jerk_rad_s3=2.0)
DT_S = 0.01  # the 100 Hz motion group
TOL = 1e-9


def run(profile: TwistProfile, steps: int) -> tuple[np.ndarray, np.ndarray]:
    twists, accels = [], []
    for _ in range(steps):
        twists.append(profile.step())
        accels.append(profile.accel)
    return np.array(twists), np.array(accels)


def assert_within_limits(twists: np.ndarray, accels: np.ndarray) -> None:
    max_accel = np.array([LIMITS.max_accel_m_s2, LIMITS.max_accel_m_s2, LIMITS.max_yaw_accel_rad_s2])
    max_jerk = np.array([LIMITS.max_jerk_m_s3, LIMITS.max_jerk_m_s3, LIMITS.max_yaw_jerk_rad_s3])
    max_speed = np.array([LIMITS.max_speed_m_s, LIMITS.max_speed_m_s, LIMITS.max_yaw_rate_rad_s])
    assert np.all(np.abs(twists) <= max_speed + TOL)
    assert np.all(np.abs(accels) <= max_accel + TOL)
    jerk = np.diff(np.vstack([np.zeros(3), accels]), axis=0) / DT_S
    assert np.all(np.abs(jerk) <= max_jerk * (1 + 1e-6))
    # The commanded velocity is the integral of the reported acceleration (consistent outputs).
    np.testing.assert_allclose(np.diff(twists, axis=0), (accels[1:] + accels[:-1]) / 2 * DT_S, atol=1e-6)


def test_step_to_full_speed_respects_limits_and_time() -> None:
    profile = TwistProfile(LIMITS, DT_S)
    profile.set_target(1.0, 0.0, 0.0)
    twists, accels = run(profile, 400)
    assert_within_limits(twists, accels)
    reached_s = (int(np.argmax(twists[:, 0] >= 1.0 - 1e-9)) + 1) * DT_S
    # 1 m/s at 0.5 m/s² and 1 m/s³: 1 / 0.5 + 0.5 / 1 = 2.5 s.
    expected_s = jerk_limited_time_s(1.0, LIMITS.max_accel_m_s2, LIMITS.max_jerk_m_s3)
    assert expected_s == pytest.approx(2.5)
    assert reached_s == pytest.approx(expected_s, abs=2 * DT_S)
    assert np.max(accels[:, 0]) == pytest.approx(LIMITS.max_accel_m_s2)  # time-optimal: uses the limit
    assert profile.current == pytest.approx((1.0, 0.0, 0.0), abs=1e-9)
    assert profile.accel == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert profile.ruckig_errors == 0


def test_small_step_is_a_jerk_triangle() -> None:
    profile = TwistProfile(LIMITS, DT_S)
    profile.set_target(0.16, 0.0, 0.0)  # below a²/j = 0.25 m/s: the acceleration limit is not reached
    twists, accels = run(profile, 200)
    assert_within_limits(twists, accels)
    reached_s = (int(np.argmax(twists[:, 0] >= 0.16 - 1e-9)) + 1) * DT_S
    assert reached_s == pytest.approx(2 * np.sqrt(0.16 / LIMITS.max_jerk_m_s3), abs=2 * DT_S)  # 0.8 s
    assert np.max(accels[:, 0]) < LIMITS.max_accel_m_s2


def test_changing_the_target_midway() -> None:
    profile = TwistProfile(LIMITS, DT_S)
    profile.set_target(1.0, 0.0, 0.0)
    first, first_acc = run(profile, 100)
    assert 0.2 < first[-1, 0] < 0.9
    profile.set_target(-0.5, 0.0, 0.0)  # reverse while still accelerating forward
    second, second_acc = run(profile, 600)
    assert_within_limits(np.vstack([first, second]), np.vstack([first_acc, second_acc]))
    assert profile.current[0] == pytest.approx(-0.5, abs=1e-9)
    # It first keeps going up while the acceleration ramps down: no acceleration jump.
    assert second[0, 0] > first[-1, 0]
    assert profile.ruckig_errors == 0


def test_yaw_channel_is_independent() -> None:
    alone = TwistProfile(LIMITS, DT_S)
    alone.set_target(1.0, 0.0, 0.0)
    alone_twists, _ = run(alone, 300)
    both = TwistProfile(LIMITS, DT_S)
    both.set_target(1.0, 0.0, 0.0)
    first, first_acc = run(both, 50)
    both.set_target(1.0, 0.0, -0.8)  # start turning during the translation ramp
    second, second_acc = run(both, 250)
    twists, accels = np.vstack([first, second]), np.vstack([first_acc, second_acc])
    assert_within_limits(twists, accels)
    np.testing.assert_allclose(twists[:, 0], alone_twists[:, 0], atol=1e-9)  # vx unaffected by the turn
    # The yaw rate has its own profile: 0.8 rad/s at 1 rad/s² and 2 rad/s³ takes 0.8 + 0.5 = 1.3 s.
    reached = 50 + int(np.argmax(second[:, 2] <= -0.8 + 1e-9)) + 1
    assert reached * DT_S == pytest.approx(0.5 + 1.3, abs=2 * DT_S)


def test_translation_keeps_its_direction_from_rest() -> None:
    profile = TwistProfile(LIMITS, DT_S)
    profile.set_target(0.8, 0.4, 0.0)
    twists, accels = run(profile, 300)
    assert_within_limits(twists, accels)
    moving = twists[:, 0] > 1e-6
    np.testing.assert_allclose(twists[moving, 1], 0.5 * twists[moving, 0], atol=1e-9)  # a straight line
    assert profile.current == pytest.approx((0.8, 0.4, 0.0), abs=1e-9)


def test_targets_are_clamped_per_axis() -> None:
    profile = TwistProfile(LIMITS, DT_S)
    profile.set_target(5.0, -3.0, 2.0)
    assert profile.target == (1.0, -1.0, 1.0)
    with pytest.raises(ValueError):
        profile.set_target(float("nan"), 0.0, 0.0)


def test_stop_immediately_zeroes_state_and_target() -> None:
    profile = TwistProfile(LIMITS, DT_S)
    profile.set_target(1.0, -0.5, 0.5)
    run(profile, 150)
    assert profile.current[0] > 0.5
    profile.stop_immediately()
    assert profile.current == (0.0, 0.0, 0.0)
    assert profile.accel == (0.0, 0.0, 0.0)
    assert profile.target == (0.0, 0.0, 0.0)
    twists, _ = run(profile, 10)
    np.testing.assert_array_equal(twists, 0.0)
    # It starts again from rest, smoothly.
    profile.set_target(1.0, 0.0, 0.0)
    twists, accels = run(profile, 300)
    assert_within_limits(twists, accels)
    assert profile.ruckig_errors == 0


class _FailingRuckig:
    def __init__(self, raise_error: bool) -> None:
        self.raise_error = raise_error

    def update(self, *_args: object) -> Result:
        if self.raise_error:
            raise RuckigError("forced")
        return Result.ErrorInvalidInput


@pytest.mark.parametrize("raise_error", [True, False])
def test_ruckig_error_falls_back_to_acceleration_limited_step(
    monkeypatch: pytest.MonkeyPatch, raise_error: bool
) -> None:
    profile = TwistProfile(LIMITS, DT_S)
    monkeypatch.setattr(profile, "_otg", _FailingRuckig(raise_error))
    profile.set_target(0.1, -0.1, 1.0)
    twists, accels = run(profile, 30)
    assert profile.ruckig_errors == 30
    # 0.5 m/s² * 0.01 s = 5 mm/s per step; the yaw rate 0.01 rad/s per step.
    np.testing.assert_allclose(twists[0], [0.005, -0.005, 0.01])
    np.testing.assert_allclose(twists[-1], [0.1, -0.1, 0.3])
    assert np.all(np.abs(accels[:, :2]) <= LIMITS.max_accel_m_s2 + TOL)


def test_jerk_limited_time() -> None:
    assert jerk_limited_time_s(1.0, 0.5, 1.0) == pytest.approx(2.5)
    assert jerk_limited_time_s(-0.16, 0.5, 1.0) == pytest.approx(0.8)
    assert jerk_limited_time_s(0.25, 0.5, 1.0) == pytest.approx(1.0)


def test_bad_dt() -> None:
    with pytest.raises(ValueError):
        TwistProfile(LIMITS, 0.0)


def test_a_speed_cap_scales_the_translation_and_keeps_its_direction() -> None:
    profile = TwistProfile(LIMITS, DT_S)
    profile.set_target(0.8, 0.6, 0.5)
    profile.set_speed_cap(0.3)
    assert profile.target == pytest.approx((0.24, 0.18, 0.5))
    twists, accels = run(profile, 400)
    assert np.hypot(twists[-1, 0], twists[-1, 1]) == pytest.approx(0.3, abs=1e-6)
    assert_within_limits(twists, accels)
    profile.set_speed_cap(float("inf"))  # lifted: the request as it was
    assert profile.target == pytest.approx((0.8, 0.6, 0.5))


def test_brake_slows_at_the_given_deceleration_along_the_direction_of_travel() -> None:
    profile = TwistProfile(LIMITS, DT_S)
    profile.set_target(0.6, 0.8, 0.4)
    run(profile, 600)
    assert profile.current == pytest.approx((0.6, 0.8, 0.4), abs=1e-6)
    steps = 0
    while any(profile.current):
        vx, vy, _ = profile.brake(2.0, 1.0)
        steps += 1
        assert vy == pytest.approx(vx * 0.8 / 0.6, abs=1e-9)  # same direction all the way down
    assert steps == pytest.approx(1.0 / (2.0 * DT_S), abs=1)  # 1 m/s at 2 m/s^2: 0.5 s
    assert profile.accel == (0.0, 0.0, 0.0)
    twists, accels = run(profile, 300)  # ruckig takes over from rest toward the target again
    assert np.all(np.abs(accels[:, :2]) <= LIMITS.max_accel_m_s2 + TOL)
    jerk = np.diff(np.vstack([np.zeros(3), accels]), axis=0) / DT_S
    assert np.all(np.abs(jerk[:, :2]) <= LIMITS.max_jerk_m_s3 * (1 + 1e-6))
    assert twists[0] == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)  # from rest: no leftover deceleration


def test_after_braking_to_a_speed_cap_ruckig_holds_it_without_undershoot_or_reverse() -> None:
    """The warning field brakes at the stop deceleration (beyond max_accel) down to its cap, then ruckig
    takes over: from the braked speed at zero acceleration, so the limits hold and the speed stays
    at the cap (handed the stop deceleration it ran on through zero into reverse)."""
    profile = TwistProfile(LIMITS, DT_S)
    profile.set_target(1.0, 0.0, 0.0)
    run(profile, 600)
    profile.set_speed_cap(0.3)
    while profile.current[0] > 0.3:
        profile.brake(1.5, 1.0)
    assert profile.accel[0] == pytest.approx(-1.5)  # the brake's own deceleration, for observers
    braked_to = profile.current[0]
    twists, accels = run(profile, 300)
    assert np.all(np.abs(accels) <= np.array([LIMITS.max_accel_m_s2] * 2 + [LIMITS.max_yaw_accel_rad_s2]) + TOL)
    jerk = np.diff(accels, axis=0) / DT_S
    assert np.all(np.abs(jerk[:, :2]) <= LIMITS.max_jerk_m_s3 * (1 + 1e-6))
    assert twists[:, 0].min() >= braked_to - 1e-9  # no undershoot below where the brake left it
    assert twists[-1, 0] == pytest.approx(0.3, abs=1e-6)
