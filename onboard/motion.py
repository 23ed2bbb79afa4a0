"""Jerk-limited body twist: ruckig in velocity control, one DOF each for vx, vy and yaw rate.

The translational acceleration and jerk limits apply per axis (vx and vy each), so a diagonal move
may accelerate up to sqrt(2) times max_accel_m_s2 in magnitude; the same holds for the speed clamp of
`set_target`. vx and vy are phase-synchronised where ruckig can (a change of translation then stays a
straight line in velocity space; ruckig falls back to time synchronisation otherwise); the yaw rate
is not synchronised with them, so turning never slows a translation and vice versa.
"""

from __future__ import annotations

import math

import numpy as np
from ruckig import (
    ControlInterface,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
)

from interfaces.vehicle import MotionLimits

_DOFS = 3


class TwistProfile:
    def __init__(self, limits: MotionLimits, dt_s: float) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        self.limits = limits
        self.dt_s = float(dt_s)
        self.ruckig_errors = 0
        lim = limits
        self._max_speed = np.array([lim.max_speed_m_s, lim.max_speed_m_s, lim.max_yaw_rate_rad_s])
        self._max_accel = np.array([lim.max_accel_m_s2, lim.max_accel_m_s2, lim.max_yaw_accel_rad_s2])
        self._otg = Ruckig(_DOFS, self.dt_s)
        self._output = OutputParameter(_DOFS)
        self._input = InputParameter(_DOFS)
        self._input.control_interface = ControlInterface.Velocity
        sync = Synchronization
        self._input.per_dof_synchronization = [sync.Phase, sync.Phase, sync.No]
        self._input.max_acceleration = self._max_accel.tolist()
        self._input.max_jerk = [lim.max_jerk_m_s3, lim.max_jerk_m_s3, lim.max_yaw_jerk_rad_s3]
        self._velocity = np.zeros(_DOFS)
        self._accel = np.zeros(_DOFS)
        self._target = np.zeros(_DOFS)
        self._requested = np.zeros(_DOFS)  # what set_target asked for, before the speed cap
        self.speed_cap_m_s = math.inf
        self._braked = False  # the last period was a protective brake
        self._write_state()
        self._input.target_velocity = [0.0] * _DOFS
        self._input.target_acceleration = [0.0] * _DOFS

    def set_target(self, vx_m_s: float, vy_m_s: float, yaw_rate_rad_s: float) -> None:
        """Twist to reach, clamped to ±max_speed per axis and ±max_yaw_rate."""
        target = np.array([vx_m_s, vy_m_s, yaw_rate_rad_s], dtype=np.float64)
        if not (math.isfinite(vx_m_s) and math.isfinite(vy_m_s) and math.isfinite(yaw_rate_rad_s)):
            raise ValueError(f"target twist must be finite, got {target.tolist()}")
        self._requested = target
        self._apply_target()

    def set_speed_cap(self, cap_m_s: float) -> None:
        """Limit the translational speed of the target (whatever set_target asks), keeping its direction;
        math.inf lifts the cap. A safety field sets it below the route follower."""
        if cap_m_s != self.speed_cap_m_s:
            self.speed_cap_m_s = cap_m_s
            self._apply_target()

    def _apply_target(self) -> None:
        target = np.clip(self._requested, -self._max_speed, self._max_speed)
        speed = math.hypot(target[0], target[1])
        if speed > self.speed_cap_m_s:
            target[:2] *= self.speed_cap_m_s / speed
        self._target = target
        self._input.target_velocity = self._target.tolist()

    def step(self) -> tuple[float, float, float]:
        """Advance one dt_s and return the twist to command now."""
        if self._braked:
            # A brake ends as it began, without a jerk limit: ruckig starts from the speed it left, at
            # zero acceleration. Handed the stop deceleration (beyond max_accel), it wound that down at
            # the jerk limit and the speed ran on through zero into reverse.
            self._braked = False
            self._accel = np.zeros(_DOFS)
            self._write_state()
        try:
            result = self._otg.update(self._input, self._output)
        except RuckigError:
            result = Result.Error
        if result in (Result.Working, Result.Finished):
            self._velocity = np.array(self._output.new_velocity, dtype=np.float64)
            self._accel = np.array(self._output.new_acceleration, dtype=np.float64)
            # Passing the output on exactly keeps ruckig's input unchanged, so it does not recalculate.
            self._output.pass_to_input(self._input)
        else:
            self.ruckig_errors += 1
            self._acceleration_limited_step()
        return self.current

    def brake(self, decel_m_s2: float, yaw_decel_rad_s2: float) -> tuple[float, float, float]:
        """One step of a protective stop: the translation slows along its direction at `decel_m_s2`,
        the yaw rate at `yaw_decel_rad_s2` (no jerk limit: a stop distance is only as good as the
        deceleration it assumes). The state stays consistent for ruckig to take over afterwards."""
        v = self._velocity
        speed = math.hypot(v[0], v[1])
        scale = max(0.0, speed - decel_m_s2 * self.dt_s) / speed if speed > 0.0 else 0.0
        yaw = math.copysign(max(0.0, abs(v[2]) - yaw_decel_rad_s2 * self.dt_s), v[2])
        new = np.array([v[0] * scale, v[1] * scale, yaw])
        # Standing, the profile restarts from rest: a leftover deceleration would only jerk the start.
        self._accel = (new - v) / self.dt_s if new.any() else np.zeros(_DOFS)
        self._velocity = new
        self._braked = True
        self._write_state()
        return self.current

    def stop_immediately(self) -> None:
        """Zero the state and the target at once: in a fault the drives brake by themselves."""
        self._velocity = np.zeros(_DOFS)
        self._accel = np.zeros(_DOFS)
        self._target = np.zeros(_DOFS)
        self._input.target_velocity = [0.0] * _DOFS
        self._write_state()

    @property
    def current(self) -> tuple[float, float, float]:
        """The present commanded twist (vx_m_s, vy_m_s, yaw_rate_rad_s)."""
        return float(self._velocity[0]), float(self._velocity[1]), float(self._velocity[2])

    @property
    def accel(self) -> tuple[float, float, float]:
        """The present acceleration (m/s², m/s², rad/s²)."""
        return float(self._accel[0]), float(self._accel[1]), float(self._accel[2])

    @property
    def target(self) -> tuple[float, float, float]:
        return float(self._target[0]), float(self._target[1]), float(self._target[2])

    def _acceleration_limited_step(self) -> None:
        # Without jerk limiting, but never faster than the acceleration limits.
        max_change = self._max_accel * self.dt_s
        change = np.clip(self._target - self._velocity, -max_change, max_change)
        self._velocity = self._velocity + change
        self._accel = change / self.dt_s
        self._write_state()

    def _write_state(self) -> None:
        self._input.current_velocity = self._velocity.tolist()
        self._input.current_acceleration = self._accel.tolist()


def jerk_limited_time_s(delta_v: float, max_accel: float, max_jerk: float) -> float:
    """Shortest time for a velocity change from rest to rest in acceleration (for checks and planning)."""
    delta_v = abs(delta_v)
    if delta_v >= max_accel**2 / max_jerk:  # the acceleration limit is reached: a trapezoid in accel
        return delta_v / max_accel + max_accel / max_jerk
    return 2.0 * math.sqrt(delta_v / max_jerk)  # a triangle in acceleration
