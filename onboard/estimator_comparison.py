"""Shadow estimators fed the same measurements as the vehicle's EKF, for a benchmark to compare
against ground truth in one run: wheel odometry alone (dead reckoning), the EKF on odometry and gyro
(constant-velocity prediction, no slip detection to speak of), and the EKF on odometry and the whole
IMU (the accelerometer predicts, slip is detected) without the floor codes. They never steer the
vehicle: the live EKF (odometry, IMU and floor codes) does.
"""

from __future__ import annotations

import math

from onboard.ekf import EkfParams, PlanarEkf
from onboard.kinematics import wrap_angle_rad


class DeadReckoning:
    """The pose integrated from the wheels' body twist only (what a vehicle without an IMU knows)."""

    def __init__(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        self.x_m, self.y_m, self.yaw_rad = x_m, y_m, yaw_rad

    def step(self, dt_s: float, vx_m_s: float, vy_m_s: float, yaw_rate_rad_s: float) -> None:
        mid = self.yaw_rad + 0.5 * yaw_rate_rad_s * dt_s  # midpoint heading: second order in dt
        c, s = math.cos(mid), math.sin(mid)
        self.x_m += (c * vx_m_s - s * vy_m_s) * dt_s
        self.y_m += (s * vx_m_s + c * vy_m_s) * dt_s
        self.yaw_rad = wrap_angle_rad(self.yaw_rad + yaw_rate_rad_s * dt_s)


class EstimatorComparison:
    def __init__(self, params: EkfParams, x_m: float, y_m: float, yaw_rad: float) -> None:
        self.odometry_only = DeadReckoning(x_m, y_m, yaw_rad)
        self.ekf_odometry_gyro = PlanarEkf(params, x_m, y_m, yaw_rad)
        self.ekf_odometry_imu = PlanarEkf(params, x_m, y_m, yaw_rad)
        self._last_twist = (0.0, 0.0, 0.0)

    def step(self, dt_s: float, odometry: tuple[float, float, float] | None, gyro_rad_s: float | None,
             accel_body_m_s2: tuple[float, float] | None = None) -> None:
        if odometry is not None:
            self._last_twist = odometry
        self.odometry_only.step(dt_s, *self._last_twist)  # the newest twist holds until the next
        for ekf, accel in ((self.ekf_odometry_gyro, None), (self.ekf_odometry_imu, accel_body_m_s2)):
            ekf.predict(dt_s, accel)
            ekf.update_odometry_and_gyro(odometry, gyro_rad_s)

    def poses(self) -> dict[str, tuple[float, float, float]]:
        d, g, i = self.odometry_only, self.ekf_odometry_gyro, self.ekf_odometry_imu
        return {"odometry_only": (d.x_m, d.y_m, d.yaw_rad), "ekf_odometry_gyro": (g.x_m, g.y_m, g.yaw_rad),
                "ekf_odometry_imu": (i.x_m, i.y_m, i.yaw_rad)}
