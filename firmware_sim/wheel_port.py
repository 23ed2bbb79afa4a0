"""The electrical-mechanical interface between a drive's firmware and its wheel in the plant."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class WheelPort:
    # written by the plant every physics step
    angle_rad: float = 0.0
    speed_rad_s: float = 0.0
    state_time_us: int = 0  # the instant angle and speed refer to (the plant steps at its own rate)
    # written by the drive firmware
    motor_torque_nm: float = 0.0
    brake_engaged: bool = True  # spring-applied holding brake: engaged whenever the power stage is off

    def angle_at(self, now_us: int) -> float:
        """The shaft angle at `now_us`: an encoder is continuous, the plant is stepped."""
        return self.angle_rad + self.speed_rad_s * (now_us - self.state_time_us) * 1e-6
