"""Holonomic route follower: drives a Mecanum vehicle along a polyline of nodes and stops on the last.

Control law (not pure pursuit: a Mecanum vehicle need not steer toward a carrot). At each call the pose
is projected on the path (arc length s, signed cross-track error e, left positive), and the world-frame
velocity command is

    v = v_s(s) t(s + v_s T) - k_e e n,        k_e = cross_track_gain (2/s), |v| <= speed cap

a feed-forward along the (rounded) path tangent t at the speed of a jerk-limited progress profile v_s,
plus proportional feedback along the path normal n. The lateral error then decays as de/dt = -k_e e
(time constant 0.5 s) behind the motion layer's lag; on a straight the tangent term adds no lateral
speed, so the error there is set by what disturbs the vehicle (slip, the estimate's noise), not by the
law. The heading is controlled on its own, toward the final node's orientation (P law, yaw rate
heading_gain * error, on the heading predicted one motion-layer lag on), so the vehicle need not turn
to follow the path. The command is rotated into the body frame at the heading the vehicle will have
when the motion layer has caught up.

Speed along the path: the envelope min(v_max, speed limit, sqrt(2 stop_decel remaining)) is realised
as a jerk-limited, time-optimal progress profile (ruckig, position interface), replanned at every call
from the measured progress, that enters each rounded corner at its speed. Fed the raw envelope, the
jerk-limited motion layer (`onboard.motion.TwistProfile`) overshot the goal by 0.1-0.3 m on legs up to
2 m. The profile stays under the envelope: braking at no more than stop_decel keeps v <= sqrt(2 a d).
A time-optimal plan into a corner runs on its limits, so a vehicle a centimetre ahead of it can no
longer make the corner's speed by the plan: it then brakes to that speed at once (velocity interface).

The motion layer trails its target by about dt + a / (2 j) (0.3 s for the MX-1). Speed, path direction
and heading are therefore taken that far ahead, so the vehicle behind it stays on the path.

Corners are rounded by taking the path direction as the chord over one lookahead length centred on the
projected point; the speed through each rounding holds its lateral acceleration to stop_decel. A 90
degree corner is driven at sqrt(stop_decel L/2) = 0.28 m/s and cut by up to (sqrt 2 - 1) L/2 / sqrt 2 =
6 cm on the inside (4-5 cm measured in the SIL, bench/route_tracking.py); `passed_waypoint` tells when
the vehicle is abreast of a node, for the order executor's node traversal.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, fields

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, RuckigError, Trajectory

from interfaces.rates import RATES
from interfaces.vehicle import MotionLimits
from onboard.kinematics import wrap_angle_rad

NAVIGATION_PERIOD_S = RATES["navigation"].period_us / 1e6
_MIN_SEGMENT_M = 1e-6  # consecutive nodes closer than this are one node
_MIN_PLANNED_SPEED_M_S = 1e-3  # ruckig needs a positive speed limit; the output cap still applies


@dataclass(frozen=True)
class FollowerParams:
    lookahead_m: float = 0.4  # corner rounding: the path direction is the chord over this length
    cross_track_gain: float = 2.0  # 1/s: lateral correction speed per metre off the path
    heading_gain: float = 1.5  # 1/s: yaw rate per radian of heading error
    arrival_tolerance_m: float = 0.05
    arrival_speed_m_s: float = 0.05
    stop_decel_m_s2: float = 0.4  # braking along the path, and the lateral budget in rounded corners
    arrival_heading_tolerance_rad: float = 0.05
    # Turning at w while translating at v rotates the body-frame velocity at v w (m/s²), which the motion
    # layer must follow within its acceleration limit; the yaw rate is held so that v w stays within
    # this share of max_accel_m_s2, or the path is lost while the vehicle turns.
    turning_accel_share: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"FollowerParams.{f.name} must be positive and finite, got {value}")


@dataclass(frozen=True)
class Waypoint:
    x_m: float
    y_m: float
    theta_rad: float | None  # heading to hold on arrival; None: keep the heading at the start


class _ProgressProfile:
    """Jerk-limited progress along the path (1 DOF). Its speed and acceleration carry over between
    calls; its position is the measured progress each time, so every plan starts where the vehicle is."""

    def __init__(self, limits: MotionLimits, stop_decel_m_s2: float, dt_s: float) -> None:
        self._otg = Ruckig(1, dt_s)
        self._dt_s = dt_s
        # The motion layer reaches each new target speed with zero acceleration, so on a ramp it trails
        # its target by about a / (2 j) (0.25 s for the MX-1): the command is taken that much ahead.
        self.lead_s = dt_s + limits.max_accel_m_s2 / (2.0 * limits.max_jerk_m_s3)
        self._input = InputParameter(1)
        self._input.max_acceleration = [limits.max_accel_m_s2]
        self._input.min_acceleration = [-stop_decel_m_s2]
        self._input.max_jerk = [limits.max_jerk_m_s3]
        self._speed_input = InputParameter(1)
        self._speed_input.control_interface = ControlInterface.Velocity
        self._speed_input.current_position = [0.0]  # unused: only the speed is planned
        self._speed_input.max_acceleration = [limits.max_accel_m_s2]
        self._speed_input.min_acceleration = [-stop_decel_m_s2]
        self._speed_input.max_jerk = [limits.max_jerk_m_s3]
        self._speed_input.max_velocity = [limits.max_speed_m_s]  # ruckig checks the target against it
        self.errors = 0
        self.reset()

    def reset(self) -> None:
        self.speed_m_s = 0.0  # the profile's own state one period on
        self.accel_m_s2 = 0.0
        self.command_m_s = 0.0  # its speed one lead time on: what the motion layer is asked for

    def plan(
        self, progress_m: float, target_m: float, target_speed_m_s: float, max_speed_m_s: float
    ) -> Trajectory | None:
        """Time-optimal trajectory from the present state to (target_m, target_speed_m_s); None on error."""
        max_speed_m_s = max(max_speed_m_s, _MIN_PLANNED_SPEED_M_S)
        inp = self._input
        inp.current_position = [progress_m]
        inp.current_velocity = [self.speed_m_s]
        inp.current_acceleration = [self.accel_m_s2]
        inp.target_position = [target_m]
        inp.target_velocity = [min(target_speed_m_s, max_speed_m_s)]
        inp.max_velocity = [max_speed_m_s]
        trajectory = Trajectory(1)
        try:
            result = self._otg.calculate(inp, trajectory)
        except RuckigError:
            return None
        return trajectory if result in (Result.Working, Result.Finished) else None

    def plan_speed(self, target_speed_m_s: float) -> Trajectory | None:
        """Time-optimal trajectory from the present state to the speed target_speed_m_s (velocity
        interface: wherever that happens); None on error."""
        inp = self._speed_input
        inp.current_velocity = [self.speed_m_s]
        inp.current_acceleration = [self.accel_m_s2]
        inp.target_velocity = [target_speed_m_s]
        trajectory = Trajectory(1)
        try:
            result = self._otg.calculate(inp, trajectory)
        except RuckigError:
            return None
        return trajectory if result in (Result.Working, Result.Finished) else None

    def advance(self, trajectory: Trajectory) -> None:
        _, velocity, acceleration = trajectory.at_time(min(self._dt_s, trajectory.duration))
        self.speed_m_s, self.accel_m_s2 = float(velocity[0]), float(acceleration[0])
        _, velocity, _ = trajectory.at_time(min(self.lead_s, trajectory.duration))
        self.command_m_s = float(velocity[0])


class RouteFollower:
    _goal: Waypoint | None
    _points_xy: list[list[float]]  # plain-float copies of the path's arrays (see _build_geometry)
    _directions_xy: list[list[float]]
    _starts_list: list[float]
    _waypoint_points: list[int]  # the path point each waypoint of `set_path` became (close ones merge)
    _target_heading_rad: float | None

    def __init__(
        self,
        limits: MotionLimits,
        params: FollowerParams = FollowerParams(),
        dt_s: float = NAVIGATION_PERIOD_S,
    ) -> None:
        """dt_s: the period at which `command` is called (the navigation rate group by default)."""
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        self.limits = limits
        self.params = params
        self._profile = _ProgressProfile(limits, params.stop_decel_m_s2, dt_s)
        self._yaw_lead_s = dt_s / 2.0 + limits.max_yaw_accel_rad_s2 / (2.0 * limits.max_yaw_jerk_rad_s3)
        self.clear()

    # --- path ---------------------------------------------------------------------------------------

    def set_path(self, waypoints: list[Waypoint]) -> None:
        """Follow waypoints[0] -> waypoints[1] -> ... and stop on the last.

        With a single waypoint the path runs from the pose of the next `command` call to it. The heading
        target is the last waypoint's theta, or else the heading at the next `command` call. A new path
        while one is active keeps the present speed along the path (an order update while driving).
        """
        if not waypoints:
            raise ValueError("a path needs at least one waypoint")
        points: list[tuple[float, float]] = []
        waypoint_points: list[int] = []
        for w in waypoints:
            if not (math.isfinite(w.x_m) and math.isfinite(w.y_m)):
                raise ValueError(f"waypoint not finite: {w}")
            if not points or math.dist(points[-1], (w.x_m, w.y_m)) > _MIN_SEGMENT_M:
                points.append((w.x_m, w.y_m))
            waypoint_points.append(len(points) - 1)
        self._waypoint_points = waypoint_points
        if not self.active:
            self._profile.reset()
        self._goal = waypoints[-1]
        theta = self._goal.theta_rad
        self._target_heading_rad = None if theta is None else wrap_angle_rad(theta)
        self._active = True
        self._segment_index = 0
        self._cross_track_m = 0.0
        self._points = np.array(points, dtype=np.float64)
        if len(points) >= 2:
            self._build_geometry()
        else:
            self._remaining_m = 0.0  # not known until the start pose is: see command()

    def clear(self) -> None:
        self._active = False
        self._goal = None
        self._target_heading_rad = None
        self._points = np.zeros((0, 2))
        self._points_xy = []
        self._directions_xy = []
        self._starts_list = []
        self._waypoint_points = []
        self._segment_index = 0
        self._cross_track_m = 0.0
        self._remaining_m = 0.0
        self._last_yaw_rate = 0.0
        self._zone_speed_m_s: float | None = None  # speed of the rounding zone the vehicle is in
        self._profile.reset()

    def _build_geometry(self) -> None:
        p = self.params
        deltas = np.diff(self._points, axis=0)
        self._lengths = np.hypot(deltas[:, 0], deltas[:, 1])
        self._directions = deltas / self._lengths[:, None]
        self._starts_m = np.concatenate([[0.0], np.cumsum(self._lengths)[:-1]])  # arc length of each node
        # Plain-float copies for the per-call geometry of `command` (on 2-vectors numpy's call overhead
        # was most of the navigation group's time; element-wise, the results are the same bits).
        self._points_xy = self._points.tolist()
        self._directions_xy = self._directions.tolist()
        self._starts_list = self._starts_m.tolist()
        self._total_m = float(np.sum(self._lengths))
        self._remaining_m = self._total_m
        # Each interior node that turns gets a rounding zone of one lookahead centred on it. A circular
        # arc tangent to both legs half a lookahead from the node has radius (L/2) / tan(turn/2); the
        # speed in the zone holds v²/R to stop_decel.
        half_l = p.lookahead_m / 2.0
        zones: list[tuple[float, float]] = []  # (start of the zone along the path, speed in it)
        for j in range(1, len(self._points) - 1):
            cos_turn = float(np.clip(self._directions[j - 1] @ self._directions[j], -1.0, 1.0))
            tan_half = math.tan(math.acos(cos_turn) / 2.0)
            speed = math.sqrt(p.stop_decel_m_s2 * half_l / tan_half) if tan_half > 0.0 else math.inf
            if speed < self.limits.max_speed_m_s:
                zones.append((float(self._starts_m[j]) - half_l, speed))
        # Backward pass: the entry speed of each zone must still allow braking into every later zone
        # and to rest on the goal (jerk included, as the profile brakes).
        self._zones: list[tuple[float, float, float]] = []  # (start, speed inside, allowed entry speed)
        next_start_m, next_speed = self._total_m, 0.0
        for start_m, speed in reversed(zones):
            allowed = min(speed, self._braking_speed(max(next_start_m - start_m, 0.0), next_speed))
            self._zones.insert(0, (start_m, speed, allowed))
            next_start_m, next_speed = start_m, allowed

    # --- control ------------------------------------------------------------------------------------

    def command(
        self, x_m: float, y_m: float, yaw_rad: float, speed_limit_m_s: float | None = None
    ) -> tuple[float, float, float]:
        """Body-frame twist (vx_m_s, vy_m_s, yaw_rate_rad_s) toward and along the path."""
        if not self._active:
            return 0.0, 0.0, 0.0
        if self._target_heading_rad is None:
            self._target_heading_rad = wrap_angle_rad(yaw_rad)
        if len(self._points) == 1:
            self._points = np.vstack([[x_m, y_m], self._points])
            self._waypoint_points = [1]
            if math.dist(self._points[0], self._points[1]) <= _MIN_SEGMENT_M:
                self._points[0, 0] -= 2 * _MIN_SEGMENT_M  # already there: a tiny segment ending on it
            self._build_geometry()

        position = np.array([x_m, y_m], dtype=np.float64)
        i, along_m, cross_m = self._project(position)
        s_m = float(self._starts_m[i]) + along_m
        self._remaining_m = max(self._total_m - s_m, 0.0)
        self._cross_track_m = cross_m

        p, lim = self.params, self.limits
        cap_m_s = lim.max_speed_m_s if speed_limit_m_s is None else min(lim.max_speed_m_s, speed_limit_m_s)
        cap_m_s = max(cap_m_s, 0.0)
        dx, dy = self._directions_xy[i]
        normal_x, normal_y = -dy, dx  # left of the path
        # min/max as np.clip on a scalar (the same value, a NaN kept, x itself on a tie), at a tenth of its cost.
        correction_m_s = float(min(max(-p.cross_track_gain * cross_m, -cap_m_s), cap_m_s))
        along_cap_m_s = math.sqrt(max(cap_m_s**2 - correction_m_s**2, 0.0))
        along_m_s = self._along_speed(s_m, along_cap_m_s)
        # The direction is taken where the vehicle will be once the motion layer has caught up, so
        # that it starts into a rounded corner in time.
        tangent_x, tangent_y = self._tangent(s_m + along_m_s * self._profile.lead_s, i)
        velocity_x = along_m_s * tangent_x + correction_m_s * normal_x
        velocity_y = along_m_s * tangent_y + correction_m_s * normal_y
        speed = float(np.hypot(velocity_x, velocity_y))
        if speed > cap_m_s:  # the rounded tangent is not normal to the correction near corners
            scale = cap_m_s / speed
            velocity_x, velocity_y = velocity_x * scale, velocity_y * scale
            speed = cap_m_s

        # While braking the vehicle is still faster than its command: the profile's own speed is closer.
        speed_estimate = max(speed, abs(self._profile.speed_m_s))
        turning_budget = p.turning_accel_share * lim.max_accel_m_s2
        if self._zone_speed_m_s is not None:  # a rounding already uses v²/R of the acceleration
            lateral = p.stop_decel_m_s2 * (speed_estimate / self._zone_speed_m_s) ** 2
            turning_budget = min(turning_budget, max(lim.max_accel_m_s2 - lateral, 0.1 * lim.max_accel_m_s2))
        max_yaw_rate = lim.max_yaw_rate_rad_s
        if speed_estimate > 1e-9:
            max_yaw_rate = min(max_yaw_rate, turning_budget / speed_estimate)
        # Heading error from the heading predicted one motion-layer lag on (with the last command, which
        # the vehicle is still catching up with): without it the P law overshoots through that lag.
        predicted_yaw = yaw_rad + self._last_yaw_rate * self._yaw_lead_s
        heading_error = wrap_angle_rad(self._target_heading_rad - predicted_yaw)
        yaw_rate = float(min(max(p.heading_gain * heading_error, -max_yaw_rate), max_yaw_rate))
        self._last_yaw_rate = yaw_rate
        # The body frame is taken at the heading the vehicle will have when the motion layer has caught
        # up with this command, so that a turning vehicle still translates along the world direction.
        frame_yaw = yaw_rad + yaw_rate * self._yaw_lead_s
        c, s = math.cos(frame_yaw), math.sin(frame_yaw)
        vx_m_s = c * velocity_x + s * velocity_y
        vy_m_s = -s * velocity_x + c * velocity_y
        return float(vx_m_s), float(vy_m_s), yaw_rate

    def _along_speed(self, s_m: float, cap_m_s: float) -> float:
        """Signed speed along the path (negative: back toward a goal already passed).

        The profile aims at the start of the next rounding zone, to enter it at the zone's speed, and
        otherwise at rest on the goal. A zone is only aimed at when the plan runs forward all the way.
        Too fast for it (ruckig would pass the entry and come back), the profile brakes to the zone's
        speed at once. Too close and too slow (ruckig would back up for a run-up), the goal is aimed
        at, with the speed limited to the braking curve into each zone ahead.
        """
        goal_cap_m_s = cap_m_s
        zone_target: tuple[float, float] | None = None
        self._zone_speed_m_s = None
        for start_m, speed, allowed in self._zones:
            if s_m < start_m:
                zone_target = zone_target or (start_m, allowed)
                goal_cap_m_s = min(goal_cap_m_s, self._braking_speed(start_m - s_m, allowed))
            elif s_m < start_m + self.params.lookahead_m:  # inside the rounding
                cap_m_s = min(cap_m_s, speed)
                goal_cap_m_s = min(goal_cap_m_s, speed)
                self._zone_speed_m_s = speed
        trajectory = None
        if zone_target is not None:
            trajectory = self._profile.plan(s_m, zone_target[0], zone_target[1], cap_m_s)
            if trajectory is not None:
                extent = trajectory.position_extrema[0]
                if extent.max > zone_target[0] + 1e-6:
                    # Too fast to enter at the zone's speed (a time-optimal plan runs on its limits, so
                    # a vehicle a centimetre ahead of it already is): brake to that speed now, at
                    # stop_decel. Capping the goal plan by the braking curve instead let the profile
                    # keep accelerating until the cap came down on it, and it entered at twice the speed.
                    trajectory = self._profile.plan_speed(min(zone_target[1], cap_m_s))
                elif extent.min < s_m - 1e-6:
                    trajectory = None  # too slow, too close: it would back up for a run-up
        if trajectory is None:
            trajectory = self._profile.plan(s_m, self._total_m, 0.0, goal_cap_m_s)
        if trajectory is not None:
            self._profile.advance(trajectory)
            return min(max(self._profile.command_m_s, -cap_m_s), cap_m_s)
        # Ruckig failed (counted in `profile_errors`): the plain envelope, restarted from it next time.
        self._profile.errors += 1
        remaining_m = self._total_m - s_m
        speed = min(goal_cap_m_s, math.sqrt(2.0 * self.params.stop_decel_m_s2 * abs(remaining_m)))
        speed = math.copysign(speed, remaining_m)
        self._profile.speed_m_s = self._profile.command_m_s = speed
        self._profile.accel_m_s2 = 0.0
        return speed

    def _braking_speed(self, distance_m: float, final_speed_m_s: float) -> float:
        """Highest speed that still brakes to final_speed within distance_m, jerk included.

        Braking at deceleration a whose onset is limited by jerk j covers v²/(2a) + v a/(2j) (exact for
        a trapezoid in acceleration, an over-estimate for shorter stops); solved here for v.
        """
        a = self.params.stop_decel_m_s2
        b = a**2 / self.limits.max_jerk_m_s3  # a/(2j) = b/(2a)
        budget_m = distance_m + (final_speed_m_s**2 + b * final_speed_m_s) / (2.0 * a)
        return (math.sqrt(b**2 + 8.0 * a * budget_m) - b) / 2.0

    def arrived(self, x_m: float, y_m: float, yaw_rad: float, speed_m_s: float) -> bool:
        if not self._active or self._goal is None:
            return False
        if math.hypot(x_m - self._goal.x_m, y_m - self._goal.y_m) > self.params.arrival_tolerance_m:
            return False
        if abs(speed_m_s) >= self.params.arrival_speed_m_s:
            return False
        target = self._target_heading_rad
        tolerance = self.params.arrival_heading_tolerance_rad
        return target is None or abs(wrap_angle_rad(target - yaw_rad)) <= tolerance

    # --- geometry -----------------------------------------------------------------------------------

    def _project(self, position: np.ndarray) -> tuple[int, float, float]:
        """Segment, distance along it and signed cross-track distance (left positive).

        The search only moves forward: from the present segment to the next while the next is at least as
        close, so a path that passes near itself never pulls the vehicle back to an earlier segment.
        """
        last = len(self._lengths) - 1
        i = self._segment_index
        distance = self._distance_to_segment
        while i < last and distance(position, i + 1) <= distance(position, i):
            i += 1
        self._segment_index = i
        offset = position - self._points[i]
        u = self._directions[i]
        along_m = float(offset @ u)
        # Before the first node and past the last one the line is extended, so a vehicle that starts
        # behind the path or overshoots the goal sees its real along-track distance.
        low = -math.inf if i == 0 else 0.0
        high = math.inf if i == last else float(self._lengths[i])
        along_m = min(max(along_m, low), high)
        cross_m = float(u[0] * offset[1] - u[1] * offset[0])
        return i, along_m, cross_m

    def _distance_to_segment(self, position: np.ndarray, i: int) -> float:
        offset = position - self._points[i]
        along_m = min(max(float(offset @ self._directions[i]), 0.0), float(self._lengths[i]))
        return float(np.hypot(*(offset - along_m * self._directions[i])))

    def _point_at(self, s_m: float) -> tuple[float, float]:
        s_m = min(max(s_m, 0.0), self._total_m)
        starts = self._starts_list
        j = bisect.bisect_right(starts, s_m) - 1  # np.searchsorted(side="right"), a NaN last as there
        (x, y), (dx, dy) = self._points_xy[j], self._directions_xy[j]
        along_m = s_m - starts[j]
        return x + along_m * dx, y + along_m * dy

    def _tangent(self, s_m: float, i: int) -> tuple[float, float]:
        half_l = self.params.lookahead_m / 2.0
        ahead_x, ahead_y = self._point_at(s_m + half_l)
        behind_x, behind_y = self._point_at(s_m - half_l)
        chord_x, chord_y = ahead_x - behind_x, ahead_y - behind_y
        length = float(np.hypot(chord_x, chord_y))  # numpy's hypot, not math.hypot: another algorithm
        # Straight through and at the path's ends the chord is the segment; it vanishes at a reversal.
        if length < 0.5 * half_l:
            dx, dy = self._directions_xy[i]
            return dx, dy
        return chord_x / length, chord_y / length

    # --- state --------------------------------------------------------------------------------------

    @property
    def remaining_m(self) -> float:
        """Path length left to the final waypoint at the last command (0 once past it)."""
        return self._remaining_m

    @property
    def cross_track_error_m(self) -> float:
        """Signed distance from the path at the last command, positive to the left of the path."""
        return self._cross_track_m

    @property
    def segment_index(self) -> int:
        return self._segment_index

    def passed_waypoint(self, index: int) -> bool:
        """Whether the vehicle had come abreast of waypoints[index] (of the last `set_path`) at the last
        command: the segment it follows starts there or later. The segment changes where the next one is
        as close as the present one, which is at the node on a straight and on the bisector of a rounded
        corner: where the vehicle passes closest to that waypoint. The last one counts once nothing of
        the path remains."""
        if not self._active or len(self._points) < 2 or not 0 <= index < len(self._waypoint_points):
            return False  # (a single waypoint's path begins at the pose of the first command)
        point = self._waypoint_points[index]
        if point >= len(self._points) - 1:
            return self._remaining_m <= 0.0
        return self._segment_index >= point

    @property
    def active(self) -> bool:
        return self._active

    @property
    def target_heading_rad(self) -> float | None:
        return self._target_heading_rad

    @property
    def profile_errors(self) -> int:
        """Calls on which ruckig failed and the plain speed envelope was used instead."""
        return self._profile.errors
