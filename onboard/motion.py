"""Jerk-limited body twist: ruckig in velocity control, one DOF each for vx, vy and yaw rate.

The translational acceleration and jerk limits apply per axis (vx and vy each), so a diagonal move
may accelerate up to sqrt(2) times max_accel_m_s2 in magnitude; the same holds for the speed clamp of
`set_target`. vx and vy are phase-synchronised where ruckig can (a change of translation then stays a
straight line in velocity space; ruckig falls back to time synchronisation otherwise); the yaw rate
is not synchronised with them, so turning never slows a translation and vice versa.
"""

from __future__ import annotations

import math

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


Vec3 = tuple[float, float, float]
_ZERO: Vec3 = (0.0, 0.0, 0.0)


class TwistProfile:
    # The state is kept as 3-tuples of plain floats, not numpy arrays: element by element the same IEEE
    # operations (np.clip as min/max of finite values), without numpy's per-call cost on 3 elements at
    # 100 Hz and in every wheel-loop cycle's `current` (issue 4).
    def __init__(self, limits: MotionLimits, dt_s: float) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        self.limits = limits
        self.dt_s = float(dt_s)
        self.ruckig_errors = 0
        lim = limits
        self._max_speed: Vec3 = (float(lim.max_speed_m_s), float(lim.max_speed_m_s), float(lim.max_yaw_rate_rad_s))
        self._max_accel: Vec3 = (float(lim.max_accel_m_s2), float(lim.max_accel_m_s2),
                                 float(lim.max_yaw_accel_rad_s2))
        self._otg = Ruckig(_DOFS, self.dt_s)
        self._output = OutputParameter(_DOFS)
        self._input = InputParameter(_DOFS)
        self._input.control_interface = ControlInterface.Velocity
        sync = Synchronization
        self._input.per_dof_synchronization = [sync.Phase, sync.Phase, sync.No]
        self._input.max_acceleration = list(self._max_accel)
        self._input.max_jerk = [lim.max_jerk_m_s3, lim.max_jerk_m_s3, lim.max_yaw_jerk_rad_s3]
        self._velocity: Vec3 = _ZERO
        self._accel: Vec3 = _ZERO
        self._target: Vec3 = _ZERO
        self._requested: Vec3 = _ZERO  # what set_target asked for, before the speed cap
        self.speed_cap_m_s = math.inf
        self._braked = False  # the last period was a protective brake
        self._write_state()
        self._input.target_velocity = [0.0] * _DOFS
        self._input.target_acceleration = [0.0] * _DOFS

    def set_target(self, vx_m_s: float, vy_m_s: float, yaw_rate_rad_s: float) -> None:
        """Twist to reach, clamped to ±max_speed per axis and ±max_yaw_rate."""
        target = (float(vx_m_s), float(vy_m_s), float(yaw_rate_rad_s))
        if not (math.isfinite(vx_m_s) and math.isfinite(vy_m_s) and math.isfinite(yaw_rate_rad_s)):
            raise ValueError(f"target twist must be finite, got {list(target)}")
        self._requested = target
        self._apply_target()

    def set_speed_cap(self, cap_m_s: float) -> None:
        """Limit the translational speed of the target (whatever set_target asks), keeping its direction;
        math.inf lifts the cap. A safety field sets it below the route follower."""
        if cap_m_s != self.speed_cap_m_s:
            self.speed_cap_m_s = cap_m_s
            self._apply_target()

    def _apply_target(self) -> None:
        (x, y, w), (mx, my, mw) = self._requested, self._max_speed
        x, y, w = min(max(x, -mx), mx), min(max(y, -my), my), min(max(w, -mw), mw)  # np.clip (finite values)
        speed = math.hypot(x, y)
        if speed > self.speed_cap_m_s:
            scale = self.speed_cap_m_s / speed
            x, y = x * scale, y * scale
        self._target = (x, y, w)
        self._input.target_velocity = [x, y, w]

    def step(self) -> tuple[float, float, float]:
        """Advance one dt_s and return the twist to command now."""
        if self._braked:
            # A brake ends as it began, without a jerk limit: ruckig starts from the speed it left, at
            # zero acceleration. Handed the stop deceleration (beyond max_accel), it wound that down at
            # the jerk limit and the speed ran on through zero into reverse.
            self._braked = False
            self._accel = _ZERO
            self._write_state()
        try:
            result = self._otg.update(self._input, self._output)
        except RuckigError:
            result = Result.Error
        if result in (Result.Working, Result.Finished):
            v, a = self._output.new_velocity, self._output.new_acceleration
            self._velocity = (float(v[0]), float(v[1]), float(v[2]))
            self._accel = (float(a[0]), float(a[1]), float(a[2]))
            # Passing the output on exactly keeps ruckig's input unchanged, so it does not recalculate.
            self._output.pass_to_input(self._input)
        else:
            self.ruckig_errors += 1
            self._acceleration_limited_step()
        return self._velocity

    def brake(self, decel_m_s2: float, yaw_decel_rad_s2: float) -> tuple[float, float, float]:
        """One step of a protective stop: the translation slows along its direction at `decel_m_s2`,
        the yaw rate at `yaw_decel_rad_s2` (no jerk limit: a stop distance is only as good as the
        deceleration it assumes). The state stays consistent for ruckig to take over afterwards."""
        vx, vy, vw = self._velocity
        dt = self.dt_s
        speed = math.hypot(vx, vy)
        scale = max(0.0, speed - decel_m_s2 * dt) / speed if speed > 0.0 else 0.0
        yaw = math.copysign(max(0.0, abs(vw) - yaw_decel_rad_s2 * dt), vw)
        new = (vx * scale, vy * scale, yaw)
        # Standing, the profile restarts from rest: a leftover deceleration would only jerk the start.
        moving = new[0] != 0.0 or new[1] != 0.0 or new[2] != 0.0  # np.any (a NaN counts)
        self._accel = ((new[0] - vx) / dt, (new[1] - vy) / dt, (new[2] - vw) / dt) if moving else _ZERO
        self._velocity = new
        self._braked = True
        self._write_state()
        return new

    def stop_immediately(self) -> None:
        """Zero the state and the target at once: in a fault the drives brake by themselves."""
        self._velocity = _ZERO
        self._accel = _ZERO
        self._target = _ZERO
        self._input.target_velocity = [0.0] * _DOFS
        self._write_state()

    @property
    def current(self) -> tuple[float, float, float]:
        """The present commanded twist (vx_m_s, vy_m_s, yaw_rate_rad_s)."""
        return self._velocity

    @property
    def accel(self) -> tuple[float, float, float]:
        """The present acceleration (m/s², m/s², rad/s²)."""
        return self._accel

    @property
    def target(self) -> tuple[float, float, float]:
        return self._target

    def _acceleration_limited_step(self) -> None:
        # Without jerk limiting, but never faster than the acceleration limits.
        dt = self.dt_s
        velocity, out, accel = self._velocity, [], []
        for t, v, a in zip(self._target, velocity, self._max_accel, strict=True):
            max_change = a * dt
            change = min(max(t - v, -max_change), max_change)  # np.clip
            out.append(v + change)
            accel.append(change / dt)
        self._velocity = (out[0], out[1], out[2])
        self._accel = (accel[0], accel[1], accel[2])
        self._write_state()

    def _write_state(self) -> None:
        self._input.current_velocity = list(self._velocity)
        self._input.current_acceleration = list(self._accel)


def jerk_limited_time_s(delta_v: float, max_accel: float, max_jerk: float) -> float:
    """Shortest time for a velocity change from rest to rest in acceleration (for checks and planning)."""
    delta_v = abs(delta_v)
    if delta_v >= max_accel**2 / max_jerk:  # the acceleration limit is reached: a trapezoid in accel
        return delta_v / max_accel + max_accel / max_jerk
    return 2.0 * math.sqrt(delta_v / max_jerk)  # a triangle in acceleration
