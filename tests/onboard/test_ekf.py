"""Planar EKF: straight, arc and lateral drives, gyro bias learning, the gate, yaw wrapping."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from onboard import ekf as ekf_module
from onboard.ekf import EkfParams, PlanarEkf, gate_threshold

DT_S = 0.01  # the 100 Hz estimation group
PARAMS = EkfParams()

Twist = tuple[float, float, float]


def arc_pose(vx: float, vy: float, w: float, t_s: float, yaw0: float = 0.0) -> tuple[float, float, float]:
    """Exact pose after a constant body twist from the origin."""
    yaw = yaw0 + w * t_s
    if abs(w) < 1e-12:
        c, s = math.cos(yaw0), math.sin(yaw0)
        return (vx * c - vy * s) * t_s, (vx * s + vy * c) * t_s, yaw
    ds, dc = math.sin(yaw) - math.sin(yaw0), math.cos(yaw) - math.cos(yaw0)
    return (vx * ds + vy * dc) / w, (-vx * dc + vy * ds) / w, yaw


def run(ekf: PlanarEkf, twist_at: Callable[[float], Twist], duration_s: float, gyro: bool = True) -> None:
    """Predict, then fuse noiseless odometry (and gyro) of the true twist at each step's end."""
    for k in range(1, round(duration_s / DT_S) + 1):
        ekf.predict(DT_S)
        vx, vy, w = twist_at(k * DT_S)
        assert ekf.update_odometry(vx, vy, w)
        if gyro:
            assert ekf.update_gyro(w)


def test_straight_drive() -> None:
    ekf = PlanarEkf(PARAMS, vx_m_s=1.0)  # already cruising at 1 m/s
    run(ekf, lambda _t: (1.0, 0.0, 0.0), 10.0)
    assert math.hypot(ekf.x_m - 10.0, ekf.y_m) < 0.01
    assert ekf.rejected_odometry == 0


def test_straight_drive_from_rest_with_the_mx1_acceleration() -> None:
    ekf = PlanarEkf(PARAMS)
    run(ekf, lambda t: (min(0.5 * t, 1.0), 0.0, 0.0), 10.0)
    # 1 m/s reached after 2 s at 0.5 m/s²: 1 m of ramp, then 8 m at 1 m/s.
    assert math.hypot(ekf.x_m - 9.0, ekf.y_m) < 0.01
    assert ekf.rejected_odometry == 0


def test_an_impossible_velocity_step_is_gated_then_accepted() -> None:
    """0 -> 1 m/s within 10 ms is 14 sigma: rejected until the predicted variance has grown."""
    ekf = PlanarEkf(PARAMS)
    accepted = []
    for _ in range(100):
        ekf.predict(DT_S)
        accepted.append(ekf.update_odometry(1.0, 0.0, 0.0))
    assert 0 < ekf.rejected_odometry < 20
    assert all(accepted[ekf.rejected_odometry:])
    assert ekf.velocity_body[0] == pytest.approx(1.0, abs=1e-3)


def test_constant_turn_follows_the_arc() -> None:
    ekf = PlanarEkf(PARAMS, vx_m_s=0.5, yaw_rate_rad_s=0.2)
    run(ekf, lambda _t: (0.5, 0.0, 0.2), 10.0)
    x, y, yaw = arc_pose(0.5, 0.0, 0.2, 10.0)
    assert math.hypot(ekf.x_m - x, ekf.y_m - y) < 0.02
    assert abs(ekf.yaw_rad - yaw) < 0.01


def test_lateral_drive_is_tracked() -> None:
    ekf = PlanarEkf(PARAMS)
    run(ekf, lambda t: (0.0, min(0.5 * t, 0.5), 0.0), 10.0)
    # 0.25 m during the 1 s ramp, then 9 s at 0.5 m/s straight to the left.
    assert math.hypot(ekf.x_m, ekf.y_m - 4.75) < 0.01
    vx, vy, _ = ekf.velocity_body
    assert vx == pytest.approx(0.0, abs=1e-6)
    assert vy == pytest.approx(0.5, abs=1e-3)


def test_lateral_drive_while_turning() -> None:
    ekf = PlanarEkf(PARAMS, vy_m_s=0.3, yaw_rate_rad_s=-0.4)
    run(ekf, lambda _t: (0.0, 0.3, -0.4), 10.0)
    x, y, yaw = arc_pose(0.0, 0.3, -0.4, 10.0)
    assert math.hypot(ekf.x_m - x, ekf.y_m - y) < 0.02
    assert abs(ekf.yaw_rad - math.remainder(yaw, math.tau)) < 0.01


def test_gyro_bias_is_learned() -> None:
    rng = np.random.default_rng(2024)
    bias_rad_s = 0.02
    ekf = PlanarEkf(PARAMS)
    for k in range(1, round(60.0 / DT_S) + 1):
        t = k * DT_S
        vx, w = 0.5 * min(t, 1.0), 0.3 * math.sin(0.2 * t)
        ekf.predict(DT_S)
        ekf.update_odometry(
            vx + rng.normal(0.0, PARAMS.odometry_velocity_std_m_s),
            rng.normal(0.0, PARAMS.odometry_velocity_std_m_s),
            w + rng.normal(0.0, PARAMS.odometry_yaw_rate_std_rad_s),
        )
        ekf.update_gyro(w + bias_rad_s + rng.normal(0.0, PARAMS.gyro_std_rad_s))
    assert abs(ekf.gyro_bias_rad_s - bias_rad_s) < 0.003
    # The yaw rate estimate follows the precise (bias-corrected) gyro, not the noisy odometry.
    assert abs(ekf.velocity_body[2] - 0.3 * math.sin(0.2 * 60.0)) < 0.01
    assert ekf.rejected_odometry == 0 and ekf.rejected_gyro == 0


def test_outlier_odometry_is_rejected_and_counted() -> None:
    ekf = PlanarEkf(PARAMS, vx_m_s=1.0)
    run(ekf, lambda _t: (1.0, 0.0, 0.0), 2.0)
    ekf.predict(DT_S)
    assert not ekf.update_odometry(6.0, 0.0, 0.0)  # a wheel slipped: vx jumps by 5 m/s once
    assert ekf.rejected_odometry == 1
    assert ekf.update_gyro(0.0)
    run(ekf, lambda _t: (1.0, 0.0, 0.0), 1.0)
    assert ekf.rejected_odometry == 1
    assert ekf.velocity_body[0] == pytest.approx(1.0, abs=1e-3)
    assert ekf.x_m == pytest.approx(3.01, abs=0.005)


def test_outlier_gyro_is_rejected_and_counted() -> None:
    ekf = PlanarEkf(PARAMS)
    run(ekf, lambda _t: (0.0, 0.0, 0.0), 1.0)
    ekf.predict(DT_S)
    assert not ekf.update_gyro(3.0)
    assert ekf.rejected_gyro == 1


def test_yaw_stays_wrapped_through_pi() -> None:
    yaw0 = 3.0
    ekf = PlanarEkf(PARAMS, yaw_rad=yaw0, vx_m_s=0.2, yaw_rate_rad_s=1.0)
    for k in range(1, 1001):  # ten seconds at 1 rad/s: crosses ±pi twice
        ekf.predict(DT_S)
        ekf.update_odometry(0.2, 0.0, 1.0)
        ekf.update_gyro(1.0)
        assert -math.pi < ekf.state[2] <= math.pi  # wrapped in the state itself, not only on output
        expected = math.remainder(yaw0 + k * DT_S, math.tau)
        assert abs(math.remainder(ekf.yaw_rad - expected, math.tau)) < 0.01
    x, y, _ = arc_pose(0.2, 0.0, 1.0, 10.0, yaw0)
    assert math.hypot(ekf.x_m - x, ekf.y_m - y) < 0.02
    assert ekf.rejected_odometry == 0 and ekf.rejected_gyro == 0


def test_dead_reckoning_uncertainty_grows_and_covariance_is_a_copy() -> None:
    ekf = PlanarEkf(PARAMS)
    start_std = ekf.position_std_m
    assert start_std == pytest.approx(PARAMS.initial_position_std_m)
    for _ in range(100):
        ekf.predict(DT_S)
    assert ekf.position_std_m > 5 * start_std
    cov = ekf.covariance
    np.testing.assert_allclose(cov, cov.T, atol=1e-15)
    cov[0, 0] = 1e6
    assert ekf.covariance[0, 0] < 1.0


def test_reset_restores_pose_and_keeps_the_gyro_bias() -> None:
    ekf = PlanarEkf(PARAMS)
    for _ in range(3000):
        ekf.predict(DT_S)
        ekf.update_odometry(0.0, 0.0, 0.0)
        ekf.update_gyro(0.01)
    bias = ekf.gyro_bias_rad_s
    assert bias == pytest.approx(0.01, abs=0.002)
    ekf.reset(2.0, -1.0, 4.0)
    assert (ekf.x_m, ekf.y_m) == (2.0, -1.0)
    assert ekf.yaw_rad == pytest.approx(4.0 - math.tau)
    assert ekf.velocity_body == (0.0, 0.0, 0.0)
    assert ekf.gyro_bias_rad_s == bias
    assert ekf.position_std_m == pytest.approx(PARAMS.initial_position_std_m)


def test_gate_threshold() -> None:
    assert gate_threshold(5.0, 1) == 25.0
    assert gate_threshold(3.0, 1) == 9.0
    # Same tail probability in 3-D: above 25 (a 3-D distance is larger by chance), below 3 * 25.
    assert 25.0 < gate_threshold(5.0, 3) < 75.0


def test_bad_inputs() -> None:
    with pytest.raises(ValueError):
        PlanarEkf(PARAMS).predict(0.0)
    with pytest.raises(ValueError):
        EkfParams(gate_sigma=0.0)


def test_a_floor_code_fix_pulls_a_drifted_estimate_back() -> None:
    ekf = PlanarEkf(PARAMS, 1.0, 2.0, 0.0)
    for _ in range(500):  # 5 s standing still: the position uncertainty grows a little
        ekf.predict(0.01)
        ekf.update_odometry(0.0, 0.0, 0.0)
    before = ekf.position_std_m
    # the code says the vehicle stands 3 cm east of where the estimate has it, turned by 0.02 rad
    assert ekf.update_marker_fix(1.03, 2.0, 0.02)
    assert ekf.fused_marker == 1 and ekf.position_std_m < before
    assert 1.0 < ekf.x_m <= 1.03 and 0.0 < ekf.yaw_rad <= 0.02


def test_an_outlier_marker_fix_is_gated_out_and_counted() -> None:
    ekf = PlanarEkf(PARAMS, 1.0, 2.0, 0.0)
    assert not ekf.update_marker_fix(1.6, 2.0, 0.0)  # 0.6 m off against a 1 cm uncertainty
    assert (ekf.rejected_marker, ekf.fused_marker) == (1, 0)
    assert ekf.x_m == 1.0


def test_a_marker_yaw_across_the_wrap_is_the_short_way_round() -> None:
    ekf = PlanarEkf(PARAMS, 0.0, 0.0, math.pi - 0.005)
    assert ekf.update_marker_fix(0.0, 0.0, -math.pi + 0.005)  # 0.01 rad away, not 2 pi - 0.01
    assert abs(math.remainder(ekf.yaw_rad - math.pi, math.tau)) < 0.006


def test_codes_that_keep_disagreeing_mean_the_estimate_drifted_and_it_recovers() -> None:
    ekf = PlanarEkf(PARAMS, 1.0, 2.0, 0.0)  # sure of itself, but truly 0.25 m further east
    for _ in range(2):
        assert not ekf.update_marker_fix(1.25, 2.0, 0.0)
    assert ekf.marker_recoveries == 0 and ekf.x_m == 1.0
    assert ekf.update_marker_fix(1.25, 2.0, 0.0)  # the third in a row: the uncertainty widens, the fix is taken
    assert ekf.marker_recoveries == 1 and ekf.x_m == pytest.approx(1.25, abs=0.01)
    assert ekf.update_marker_fix(1.25, 2.0, 0.0) and ekf.marker_recoveries == 1


# -- the accelerometer in the prediction, and slip detection --------------------------------------------


def drive_with_imu(ekf: PlanarEkf, steps: int, true_v: Callable[[int], Twist], odometry_v: Callable[[int], Twist],
                   accel: Callable[[int], tuple[float, float]]) -> list[bool]:
    """Predict on the accelerometer, then fuse odometry and gyro; returns the slip flag after each step."""
    flags = []
    for k in range(1, steps + 1):
        ekf.predict(DT_S, accel(k))
        ekf.update_odometry(*odometry_v(k))
        ekf.update_gyro(true_v(k)[2])
        flags.append(ekf.slipping)
    return flags


def test_the_accelerometer_alone_carries_the_velocity() -> None:
    ekf = PlanarEkf(PARAMS)
    for _ in range(100):  # 1 s at 0.5 m/s^2 forward, no odometry at all
        ekf.predict(DT_S, (0.5, 0.0))
    assert ekf.velocity_body[0] == pytest.approx(0.5, abs=1e-6)
    assert ekf.x_m == pytest.approx(0.25, abs=0.01)


def test_a_turn_at_constant_body_velocity_reads_only_the_transport_term() -> None:
    """Driving a circle at vx = 0.5 m/s, w = 0.5 rad/s, the accelerometer reads the centripetal w vx to
    the left; the predicted body velocity must stay constant, and the wheels agree (no slip)."""
    vx, w = 0.5, 0.5
    ekf = PlanarEkf(PARAMS, vx_m_s=vx, yaw_rate_rad_s=w)
    flags = drive_with_imu(ekf, 1000, lambda _k: (vx, 0.0, w), lambda _k: (vx, 0.0, w), lambda _k: (0.0, w * vx))
    assert not any(flags)
    assert ekf.velocity_body[0] == pytest.approx(vx, abs=2e-3)
    assert ekf.velocity_body[1] == pytest.approx(0.0, abs=2e-3)
    x, y, _ = arc_pose(vx, 0.0, w, 10.0)
    assert math.hypot(ekf.x_m - x, ekf.y_m - y) < 0.02


def test_spinning_wheels_are_detected_and_the_imu_carries_the_estimate() -> None:
    """Cruising at 0.5 m/s onto oil: the wheels speed up to 0.8 m/s within 0.3 s while the vehicle does
    not (the accelerometer reads nothing). Slip within 0.1 s, the estimate stays at 0.5 m/s."""
    ekf = PlanarEkf(PARAMS, vx_m_s=0.5)
    cruise = drive_with_imu(ekf, 100, lambda _k: (0.5, 0.0, 0.0), lambda _k: (0.5, 0.0, 0.0), lambda _k: (0.0, 0.0))
    assert not any(cruise)
    x_before = ekf.x_m
    spin = drive_with_imu(ekf, 100, lambda _k: (0.5, 0.0, 0.0), lambda k: (0.5 + min(k, 30) * 0.01, 0.0, 0.0),
                          lambda _k: (0.0, 0.0))
    assert spin.index(True) < 10 and all(spin[10:])
    assert ekf.slip_events == 1
    assert ekf.velocity_body[0] == pytest.approx(0.5, abs=0.01)
    assert ekf.x_m - x_before == pytest.approx(0.5, abs=0.01)  # 1 s at 0.5 m/s, not at the wheels' 0.8
    # Grip again: the slip ends after the hold time and the odometry is fused as before.
    grip = drive_with_imu(ekf, 100, lambda _k: (0.5, 0.0, 0.0), lambda _k: (0.5, 0.0, 0.0), lambda _k: (0.0, 0.0))
    # (The wheels' drop back to 0.5 m/s is itself a change the accelerometer did not see, for one window.)
    end_steps = round((PARAMS.slip_window_s + PARAMS.slip_hold_s) / DT_S) + 2
    assert not any(grip[end_steps:]) and any(grip)
    assert ekf.slip_events == 1
    assert 1.0 + PARAMS.slip_hold_s <= ekf.slip_time_s <= 1.0 + end_steps * DT_S


def test_slow_creeping_slip_is_caught_by_the_differential_test() -> None:
    """Wheels that gain on the vehicle by 0.15 m/s per second never jump, but over 0.1 s their speed
    changes by 1.5 cm/s more than the accelerometer says."""
    ekf = PlanarEkf(PARAMS, vx_m_s=0.5)
    drive_with_imu(ekf, 100, lambda _k: (0.5, 0.0, 0.0), lambda _k: (0.5, 0.0, 0.0), lambda _k: (0.0, 0.0))
    flags = drive_with_imu(ekf, 100, lambda _k: (0.5, 0.0, 0.0), lambda k: (0.5 + 0.0015 * k, 0.0, 0.0),
                           lambda _k: (0.0, 0.0))
    assert any(flags[:25])
    assert ekf.velocity_body[0] == pytest.approx(0.5, abs=0.01)


def test_a_skid_on_standing_wheels_ends_when_the_vehicle_is_seen_at_rest() -> None:
    """A quick stop's skid: the wheels stand at once while the chassis slides to rest at 5 m/s^2, and the
    accelerometer's integral leaves the estimate 4 cm/s off. Standing wheels and a quiet accelerometer
    end the slip after slip_hold_s (not slip_max_s), and the wheels pull the velocity to zero."""
    ekf = PlanarEkf(PARAMS, vx_m_s=0.8)
    slide = 16  # 0.16 s at -5 m/s^2: 0.8 m/s to 0
    flags = drive_with_imu(ekf, slide, lambda k: (0.8 - 0.05 * k, 0.0, 0.0), lambda _k: (0.0, 0.0, 0.0),
                           lambda _k: (-4.75, 0.0))  # 5 % short: the estimate ends at 0.04 m/s
    assert all(flags[2:])  # the wheels stood while the chassis slid: slip, rightly
    flags = drive_with_imu(ekf, 100, lambda _k: (0.0, 0.0, 0.0), lambda _k: (0.0, 0.0, 0.0), lambda _k: (0.0, 0.0))
    ended = flags.index(False)
    assert ended * DT_S <= PARAMS.slip_hold_s + 0.05 and not any(flags[ended:])
    assert (ekf.rest_resets, ekf.slip_resets) == (1, 0)
    assert abs(ekf.velocity_body[0]) < 0.002


def test_wheels_that_spin_on_a_standing_chassis_are_not_taken_for_rest() -> None:
    """The rest rule needs standing wheels: wheels spinning at a steady 0.3 m/s on oil while the chassis
    stands (the accelerometer quiet) stay a slip until slip_max_s."""
    ekf = PlanarEkf(PARAMS)
    flags = drive_with_imu(ekf, round(2.0 / DT_S), lambda _k: (0.0, 0.0, 0.0), lambda k: (min(0.3, 0.03 * k), 0.0, 0.0),
                           lambda _k: (0.0, 0.0))
    assert all(flags[20:]) and ekf.rest_resets == 0
    assert abs(ekf.velocity_body[0]) < 0.1  # the IMU carries the estimate, not the wheels' 0.3 m/s


@pytest.mark.parametrize(("true_speed_m_s", "resets"), [(0.8, 0), (2.0, 1)])
def test_a_velocity_the_accelerometer_missed_is_taken_in_the_end(true_speed_m_s: float, resets: int) -> None:
    """An accelerometer that reads zero while the vehicle really sped up (a failing sensor) must not hold
    the estimate off the wheels for ever. A small gap is taken once the velocity's uncertainty (the
    accelerometer bias, integrated) has grown to explain it; one it never explains, after slip_max_s."""
    ekf = PlanarEkf(PARAMS, vx_m_s=0.5)
    steps = round((PARAMS.slip_max_s + 2.0) / DT_S)
    drive_with_imu(ekf, steps, lambda _k: (true_speed_m_s, 0.0, 0.0), lambda _k: (true_speed_m_s, 0.0, 0.0),
                   lambda _k: (0.0, 0.0))
    assert ekf.slip_resets == resets
    assert not ekf.slipping and ekf.slip_time_s <= PARAMS.slip_max_s + 0.5
    assert ekf.velocity_body[0] == pytest.approx(true_speed_m_s, abs=0.01)
    assert abs(ekf.state[7]) <= PARAMS.accel_bias_limit_m_s2  # held within the part's range throughout


def test_without_the_accelerometer_nothing_is_called_slip() -> None:
    ekf = PlanarEkf(PARAMS, vx_m_s=0.5)
    for k in range(1, 101):
        ekf.predict(DT_S)
        ekf.update_odometry(0.5 + min(k, 30) * 0.01, 0.0, 0.0)
        assert not ekf.slipping
    assert ekf.slip_events == 0
    assert ekf.velocity_body[0] == pytest.approx(0.8, abs=0.01)  # the wheels are all it has


def test_the_accelerometer_bias_is_learned_from_the_wheels() -> None:
    bias = (0.03, -0.02)
    ekf = PlanarEkf(PARAMS)
    drive_with_imu(ekf, 6000, lambda _k: (0.0, 0.0, 0.0), lambda _k: (0.0, 0.0, 0.0), lambda _k: bias)
    state = ekf.state
    assert state[7] == pytest.approx(bias[0], abs=0.003) and state[8] == pytest.approx(bias[1], abs=0.003)
    assert ekf.slip_events == 0


def test_odometry_and_gyro_in_one_update_equal_the_two_in_turn() -> None:
    """Both measurement models are linear with independent noise: one stacked update is the same
    estimate as two sequential ones (to rounding), and each is gated on its own."""
    rng = np.random.default_rng(7)
    one, two = PlanarEkf(PARAMS, vx_m_s=0.4), PlanarEkf(PARAMS, vx_m_s=0.4)
    for _ in range(300):
        accel = (float(rng.normal(0.0, 0.1)), float(rng.normal(0.0, 0.1)))
        odometry = (0.4 + float(rng.normal(0.0, 0.005)), float(rng.normal(0.0, 0.005)), 0.1)
        gyro = 0.1 + float(rng.normal(0.0, 0.003))
        for ekf in (one, two):
            ekf.predict(DT_S, accel)
        assert one.update_odometry_and_gyro(odometry, gyro) == (True, True)
        assert two.update_odometry(*odometry) and two.update_gyro(gyro)
    np.testing.assert_allclose(one.state, two.state, rtol=0.0, atol=1e-6)
    np.testing.assert_allclose(one.covariance, two.covariance, rtol=1e-6, atol=1e-12)
    one.predict(DT_S, (0.0, 0.0))
    assert one.update_odometry_and_gyro(None, 5.0) == (None, False)  # the outlier gyro alone is refused
    assert one.rejected_gyro == 1 and one.rejected_odometry == 0


def test_position_std_is_the_largest_eigenvalue_of_the_position_block() -> None:
    ekf = PlanarEkf(PARAMS, vx_m_s=1.0, yaw_rate_rad_s=0.3)
    for _ in range(500):
        ekf.predict(DT_S)  # uncertainty grows, correlated between x and y as the heading turns
    block = ekf.covariance[:2, :2]
    assert ekf.position_std_m == pytest.approx(math.sqrt(np.linalg.eigvalsh(block)[-1]), rel=1e-9)


def test_the_ekf_s_solve_is_numpy_s_bit_for_bit_and_still_refuses_a_singular_system() -> None:
    rng = np.random.default_rng(6)
    for n in (1, 3, 4):
        for _ in range(50):
            m = rng.normal(size=(n, n))
            s = m @ m.T + n * np.eye(n)  # symmetric positive definite, as an innovation covariance
            for b in (rng.normal(size=n), rng.normal(size=(n, 9)), rng.normal(size=(9, n)).T):
                assert ekf_module._solve(s, b).tobytes() == np.linalg.solve(s, b).tobytes()
    # The one difference: numpy's invalid-value warning from the first try comes before the same error.
    with pytest.warns(RuntimeWarning), pytest.raises(np.linalg.LinAlgError):
        ekf_module._solve(np.zeros((3, 3)), np.ones(3))


def test_the_innovations_on_plain_floats_give_the_matrix_update_bit_for_bit() -> None:
    """update_odometry_and_gyro computes z - H x element by element (H only selects, and adds two states
    for the gyro) and hands it to the update: x and P must be the bits of the textbook z - H x update."""
    rng = np.random.default_rng(8)
    ekf, reference = PlanarEkf(PARAMS, vx_m_s=0.3), PlanarEkf(PARAMS, vx_m_s=0.3)
    compared = 0
    for k in range(400):
        accel = (float(rng.normal(0.0, 0.01)), float(rng.normal(0.0, 0.01)))
        for e in (ekf, reference):
            e.predict(DT_S, accel)
        odometry = (0.3 + float(rng.normal(0.0, 0.002)), float(rng.normal(0.0, 0.002)), float(rng.normal(0.0, 0.02)))
        gyro = float(rng.normal(0.0, 0.005))
        measured = [(odometry, gyro), (odometry, None), (None, gyro)][k % 3]
        assert ekf.update_odometry_and_gyro(*measured) != (False, False)
        # The same measurements through the generic update of a whole z (the gate already passed above).
        z = [*(measured[0] or ()), *(() if measured[1] is None else (measured[1],))]
        H = {0: ekf_module._H_ODOMETRY_GYRO, 1: ekf_module._H_ODOMETRY, 2: ekf_module._H_GYRO}[k % 3]
        reference._slip_since_s, reference._time_s = ekf._slip_since_s, ekf._time_s  # slip state as the first's
        R = ekf._r_fused[(measured[0] is not None, measured[1] is not None)]
        if ekf.slipping and measured[0] is not None:
            break  # an inflated R would need the slip test too; the drive here has no slip
        reference._update(np.array(z, dtype=np.float64).reshape(-1, 1), H, R)
        assert ekf.state.tobytes() == reference.state.tobytes(), k
        assert ekf.covariance.tobytes() == reference.covariance.tobytes(), k
        compared += 1
    assert compared == 400  # no slip on this drive: every step was compared
