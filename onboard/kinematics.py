"""Mecanum wheel kinematics (ros2_controllers signs, see `interfaces/vehicle.py`) and planar angles."""

from __future__ import annotations

import math

import numpy as np

from interfaces.vehicle import WheelSpec


class MecanumKinematics:
    """Body twist (vx, vy, yaw rate) to and from the four wheel speeds, in the order FL, FR, RL, RR."""

    def __init__(self, radius_m: float, half_wheelbase_m: float, half_track_m: float) -> None:
        if radius_m <= 0.0 or half_wheelbase_m <= 0.0 or half_track_m <= 0.0:
            raise ValueError("wheel radius, half wheelbase and half track must be positive")
        self.radius_m = float(radius_m)
        self.half_wheelbase_m = float(half_wheelbase_m)
        self.half_track_m = float(half_track_m)
        self.k_m = self.half_wheelbase_m + self.half_track_m

    @classmethod
    def from_spec(cls, wheels: WheelSpec) -> MecanumKinematics:
        return cls(wheels.radius_m, wheels.half_wheelbase_m, wheels.half_track_m)

    def inverse(self, vx_m_s: float, vy_m_s: float, yaw_rate_rad_s: float) -> np.ndarray:
        """Wheel speeds (rad/s) that produce the body twist."""
        return np.array(self.inverse_list(vx_m_s, vy_m_s, yaw_rate_rad_s), dtype=np.float64)

    def inverse_list(self, vx_m_s: float, vy_m_s: float, yaw_rate_rad_s: float) -> list[float]:
        """`inverse` as four plain floats: each speed is (the sum) / r, the IEEE operations the array code
        did element by element, so the same bits with one numpy call instead of two."""
        kw = self.k_m * yaw_rate_rad_s
        r = self.radius_m
        return [(vx_m_s - vy_m_s - kw) / r, (vx_m_s + vy_m_s + kw) / r, (vx_m_s + vy_m_s - kw) / r,
                (vx_m_s - vy_m_s + kw) / r]

    def forward(self, wheel_speeds_rad_s: np.ndarray) -> tuple[float, float, float]:
        """Body twist from wheel speeds: the least-squares fit, exact when the four speeds agree."""
        w = np.asarray(wheel_speeds_rad_s, dtype=np.float64)
        if w.shape != (4,):
            raise ValueError(f"expected 4 wheel speeds (FL, FR, RL, RR), got shape {w.shape}")
        fl, fr, rl, rr = (float(v) for v in w)
        return self.forward_speeds(fl, fr, rl, rr)

    def forward_speeds(self, fl: float, fr: float, rl: float, rr: float) -> tuple[float, float, float]:
        """`forward` on four plain floats (the wheel loop's, without an array)."""
        quarter_r = self.radius_m / 4.0
        vx_m_s = quarter_r * (fl + fr + rl + rr)
        vy_m_s = quarter_r * (-fl + fr + rl - rr)
        yaw_rate_rad_s = quarter_r / self.k_m * (-fl + fr - rl + rr)
        return vx_m_s, vy_m_s, yaw_rate_rad_s

    def saturate(
        self, vx_m_s: float, vy_m_s: float, yaw_rate_rad_s: float, max_wheel_speed_rad_s: float
    ) -> tuple[float, float, float]:
        """Scale the whole twist by one factor so no wheel exceeds the limit.

        One common factor keeps the direction of travel and the ratio of turning to translation, which
        clipping single wheels would not.
        """
        if max_wheel_speed_rad_s <= 0.0:
            raise ValueError("max_wheel_speed_rad_s must be positive")
        # The wheel speeds of `inverse`, on plain floats (the same operations, so the same bits).
        r, kw = self.radius_m, self.k_m * yaw_rate_rad_s
        speeds = (abs((vx_m_s - vy_m_s - kw) / r), abs((vx_m_s + vy_m_s + kw) / r),
                  abs((vx_m_s + vy_m_s - kw) / r), abs((vx_m_s - vy_m_s + kw) / r))
        # np.max propagated a NaN; max() need not.
        fastest_rad_s = math.nan if math.isnan(sum(speeds)) else max(speeds)
        if fastest_rad_s <= max_wheel_speed_rad_s:
            return vx_m_s, vy_m_s, yaw_rate_rad_s
        scale = max_wheel_speed_rad_s / fastest_rad_s
        return vx_m_s * scale, vy_m_s * scale, yaw_rate_rad_s * scale


def wrap_angle_rad(angle_rad: float) -> float:
    """The same angle in (-pi, pi]."""
    wrapped = math.remainder(angle_rad, math.tau)  # [-pi, pi]; -pi is moved to +pi below
    return math.pi if wrapped <= -math.pi else wrapped
