"""PID: P, I against a simulated wheel, clamping anti-windup, derivative on measurement, limits."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from onboard.pid import PidController, PidGains, WheelPidBank

# MX-1 wheel (interfaces/data/vehicle_mx1.yaml), unloaded: J dω/dt = τ - b ω.
WHEEL_J_KG_M2 = 0.05
WHEEL_B_NM_S = 0.05
DT_S = 0.005  # the 200 Hz wheel loop
# Closed loop J s² + (b + kp) s + ki: natural frequency 20 rad/s, damping 0.8.
WHEEL_GAINS = PidGains(kp=1.55, ki=20.0, kd=0.0)


def simulate_wheel(
    controller: PidController,
    setpoint_rad_s: float,
    duration_s: float,
    load_torque_nm: float = 0.0,
    plant_torque_limit_nm: float = math.inf,
) -> np.ndarray:
    """Wheel speed after each control period; the torque is held over the period (zero-order hold)."""
    speed_rad_s = 0.0
    speeds = []
    decay = math.exp(-WHEEL_B_NM_S / WHEEL_J_KG_M2 * DT_S)
    for _ in range(round(duration_s / DT_S)):
        torque_nm = controller.update(setpoint_rad_s, speed_rad_s, DT_S)
        torque_nm = min(max(torque_nm, -plant_torque_limit_nm), plant_torque_limit_nm)
        # Exact step of the first-order plant under a constant net torque.
        steady_rad_s = (torque_nm - load_torque_nm) / WHEEL_B_NM_S
        speed_rad_s = steady_rad_s + (speed_rad_s - steady_rad_s) * decay
        speeds.append(speed_rad_s)
    return np.array(speeds)


def test_proportional_only() -> None:
    pid = PidController(PidGains(kp=2.0, ki=0.0, kd=0.0))
    assert pid.update(3.0, 1.0, 0.01) == pytest.approx(4.0)
    assert pid.update(3.0, 1.0, 0.01) == pytest.approx(4.0)
    assert pid.update(1.0, 3.0, 0.01) == pytest.approx(-4.0)


def test_feedforward_terms_add() -> None:
    pid = PidController(PidGains(kp=1.0, ki=0.0, kd=0.0, feedforward_gain=0.05))
    # e = 0: only feedforward_gain * setpoint (0.05 * 10) + the explicit feed-forward 0.3.
    assert pid.update(10.0, 10.0, 0.01, feedforward=0.3) == pytest.approx(0.8)


def test_integral_removes_steady_state_error() -> None:
    setpoint_rad_s, load_nm = 10.0, 0.5
    p_only = simulate_wheel(PidController(replace(WHEEL_GAINS, ki=0.0)), setpoint_rad_s, 3.0, load_nm)
    pi = simulate_wheel(PidController(WHEEL_GAINS), setpoint_rad_s, 3.0, load_nm)
    # P only settles where kp e = b ω + load: e = (b sp + load) / (kp + b) = 0.625 rad/s.
    assert setpoint_rad_s - p_only[-1] == pytest.approx(0.625, rel=1e-3)
    assert abs(setpoint_rad_s - pi[-1]) < 1e-3


def test_step_response_settles() -> None:
    speeds = simulate_wheel(PidController(WHEEL_GAINS), 10.0, 1.0)
    assert np.argmax(speeds >= 9.0) * DT_S <= 0.05  # 90 % rise: 40 ms here
    # Damping 0.8, but the PI zero (ki / kp = 13 rad/s) below the natural frequency adds overshoot: 17 %.
    assert speeds.max() < 10.0 * 1.2
    assert np.all(np.abs(speeds[round(0.3 / DT_S):] - 10.0) < 0.2)  # within 2 % after 0.3 s


def test_clamping_anti_windup_limits_recovery_overshoot() -> None:
    limit_nm, setpoint_rad_s = 2.0, 20.0
    clamped = simulate_wheel(PidController(replace(WHEEL_GAINS, output_limit=limit_nm)), setpoint_rad_s, 3.0)
    # The same loop without anti-windup: unlimited output, the torque limit applied by the plant only.
    wound = simulate_wheel(PidController(WHEEL_GAINS), setpoint_rad_s, 3.0, plant_torque_limit_nm=limit_nm)
    overshoot_clamped = clamped.max() - setpoint_rad_s
    overshoot_wound = wound.max() - setpoint_rad_s
    assert overshoot_wound > 5.0
    assert overshoot_clamped < 0.1 * overshoot_wound
    assert abs(clamped[-1] - setpoint_rad_s) < 0.01


def test_integrator_does_not_grow_while_saturated() -> None:
    pid = PidController(PidGains(kp=1.0, ki=10.0, kd=0.0, output_limit=1.0))
    for _ in range(1000):
        assert pid.update(100.0, 0.0, 0.01) == pytest.approx(1.0)
    assert pid.integral == 0.0
    # Once the measurement overshoots, the reversed error integrates at once (no stored windup to undo).
    pid.update(1.0, 1.5, 0.01)
    assert pid.integral == pytest.approx(-0.005)


def test_derivative_on_measurement_has_no_setpoint_kick() -> None:
    gains = PidGains(kp=1.0, ki=2.0, kd=0.5)
    pid = PidController(gains)
    pid.update(0.0, 0.0, DT_S)
    stepped = pid.update(10.0, 0.0, DT_S)
    # Only P and I: the D term on the error would have added kd * 10 / dt = 1000.
    assert stepped == pytest.approx(1.0 * 10.0 + 2.0 * 10.0 * DT_S)
    # A measurement change does drive the D term, against the motion.
    moved = pid.update(10.0, 0.1, DT_S)
    expected = 1.0 * 9.9 + 2.0 * (10.0 + 9.9) * DT_S - 0.5 * 0.1 / DT_S
    assert moved == pytest.approx(expected)


def test_derivative_filter_is_first_order() -> None:
    pid = PidController(PidGains(kp=0.0, ki=0.0, kd=1.0, derivative_filter_s=0.09))
    pid.update(0.0, 0.0, 0.01)
    # Raw derivative -100; alpha = dt / (tau + dt) = 0.1 per step.
    assert pid.update(0.0, 1.0, 0.01) == pytest.approx(-10.0)
    assert pid.update(0.0, 1.0, 0.01) == pytest.approx(-9.0)


def test_output_limits_hold() -> None:
    rng = np.random.default_rng(42)
    pid = PidController(PidGains(kp=5.0, ki=50.0, kd=0.1, feedforward_gain=1.0, output_limit=3.0))
    for setpoint, measurement, ff in rng.normal(0.0, 5.0, size=(2000, 3)):
        assert abs(pid.update(setpoint, measurement, DT_S, feedforward=ff)) <= 3.0


def test_bad_dt_and_reset() -> None:
    pid = PidController(WHEEL_GAINS)
    with pytest.raises(ValueError):
        pid.update(1.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        pid.update(1.0, 0.0, -0.01)
    pid.update(1.0, 0.0, 0.01)
    assert pid.integral != 0.0
    pid.reset()
    assert pid.integral == 0.0


def test_bad_gains_rejected() -> None:
    with pytest.raises(ValueError):
        PidGains(kp=1.0, ki=0.0, kd=0.0, output_limit=0.0)
    with pytest.raises(ValueError):
        PidGains(kp=1.0, ki=0.0, kd=0.0, derivative_filter_s=-1.0)


def test_wheel_bank_runs_four_independent_loops() -> None:
    bank = WheelPidBank(PidGains(kp=2.0, ki=1.0, kd=0.0, output_limit=10.0))
    torques = bank.update(
        np.array([1.0, 2.0, 3.0, 100.0]), np.zeros(4), 0.01, feedforward_nm=np.array([0.0, 0.1, 0.0, 0.0])
    )
    np.testing.assert_allclose(torques, [2.01, 4.12, 6.03, 10.0])
    assert bank.controllers[3].integral == 0.0  # the saturated wheel did not wind up
    assert bank.controllers[0].integral == pytest.approx(0.01)
    bank.reset()
    assert all(c.integral == 0.0 for c in bank.controllers)
    with pytest.raises(ValueError):
        bank.update(np.zeros(3), np.zeros(4), 0.01)
    with pytest.raises(ValueError):
        WheelPidBank([PidGains(1.0, 0.0, 0.0)] * 3)


def test_the_wheel_loop_s_plain_float_update_gives_the_array_update_bit_for_bit() -> None:
    gains = PidGains(kp=6.0, ki=60.0, kd=0.1, feedforward_gain=0.05, output_limit=20.0, derivative_filter_s=0.01)
    arrays, floats = WheelPidBank(gains), WheelPidBank(gains)
    rng = np.random.default_rng(3)
    for _ in range(400):  # through saturation (setpoints up to 30 rad/s) and back
        setpoints, measured, feedforward = rng.uniform(-30, 30, 4), rng.uniform(-30, 30, 4), rng.uniform(-1, 1, 4)
        expected = arrays.update(setpoints, measured, DT_S, feedforward)
        got = floats.update_floats(setpoints.tolist(), measured.tolist(), DT_S, feedforward.tolist())
        assert [v.hex() for v in got] == [float(v).hex() for v in expected]
    assert [c.integral for c in floats.controllers] == [c.integral for c in arrays.controllers]
    with pytest.raises(ValueError):
        floats.update_floats([0.0] * 3, [0.0] * 4, DT_S, [0.0] * 4)
