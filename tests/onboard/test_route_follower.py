"""Route follower in a kinematic simulation: body twist through a 50 ms first-order lag, at 20 Hz."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from interfaces.vehicle import MotionLimits
from onboard.motion import TwistProfile
from onboard.route_follower import FollowerParams, RouteFollower, Waypoint

# Fixed limits (the MX-1's of the first release): the expectations below are derived from them, so a
# retune of the vehicle file must not move them.
LIMITS = MotionLimits(max_speed_m_s=1.0, max_yaw_rate_rad_s=1.0, max_accel_m_s2=0.5, max_yaw_accel_rad_s2=1.0,
                      max_jerk_m_s3=1.0, max_yaw_jerk_rad_s3=2.0)
NAV_DT_S = 0.05  # the 20 Hz navigation group
LAG_S = 0.05
SUBSTEPS = 50  # 1 ms integration inside each navigation period


@dataclass
class Trace:
    poses: list[tuple[float, float, float]] = field(default_factory=list)
    commands: list[tuple[float, float, float]] = field(default_factory=list)
    speeds_m_s: list[float] = field(default_factory=list)
    cross_track_m: list[float] = field(default_factory=list)
    segments: list[int] = field(default_factory=list)
    remaining_m: list[float] = field(default_factory=list)
    passed: list[bool] = field(default_factory=list)  # passed_waypoint(watch_waypoint) after each command
    arrived_s: float | None = None

    @property
    def final(self) -> tuple[float, float, float]:
        return self.poses[-1]

    def command_speeds(self) -> np.ndarray:
        c = np.array(self.commands)
        speeds: np.ndarray = np.hypot(c[:, 0], c[:, 1])
        return speeds


def drive(
    follower: RouteFollower,
    pose: tuple[float, float, float],
    duration_s: float,
    speed_limit_m_s: float | None = None,
    watch_waypoint: int = 0,
) -> Trace:
    x, y, yaw = pose
    twist = np.zeros(3)  # the vehicle's actual body twist
    blend = 1.0 - math.exp(-NAV_DT_S / SUBSTEPS / LAG_S)
    trace = Trace()
    for k in range(round(duration_s / NAV_DT_S)):
        speed = float(np.hypot(twist[0], twist[1]))
        trace.poses.append((x, y, yaw))
        trace.speeds_m_s.append(speed)
        if follower.arrived(x, y, yaw, speed):
            trace.arrived_s = k * NAV_DT_S
            break
        command = np.array(follower.command(x, y, yaw, speed_limit_m_s))
        trace.commands.append((float(command[0]), float(command[1]), float(command[2])))
        trace.cross_track_m.append(follower.cross_track_error_m)
        trace.segments.append(follower.segment_index)
        trace.remaining_m.append(follower.remaining_m)
        trace.passed.append(follower.passed_waypoint(watch_waypoint))
        for _ in range(SUBSTEPS):
            twist += (command - twist) * blend
            h = NAV_DT_S / SUBSTEPS
            c, s = math.cos(yaw), math.sin(yaw)
            x += (twist[0] * c - twist[1] * s) * h
            y += (twist[0] * s + twist[1] * c) * h
            yaw += twist[2] * h
    return trace


L_PATH = [Waypoint(0.0, 0.0, None), Waypoint(4.0, 0.0, None), Waypoint(4.0, 4.0, None)]


def test_l_shaped_path_is_completed_within_tolerances() -> None:
    follower = RouteFollower(LIMITS)
    follower.set_path(L_PATH)
    assert follower.active and follower.remaining_m == pytest.approx(8.0)
    trace = drive(follower, (0.0, 0.0, 0.0), 40.0)
    assert trace.arrived_s is not None and trace.arrived_s < 16.0
    x, y, _ = trace.final
    assert math.hypot(x - 4.0, y - 4.0) < 0.05
    assert max(abs(e) for e in trace.cross_track_m) < 0.15
    assert np.max(trace.command_speeds()) <= LIMITS.max_speed_m_s + 1e-9
    assert max(trace.speeds_m_s) <= LIMITS.max_speed_m_s + 1e-9
    assert max(trace.speeds_m_s) > 0.95 * LIMITS.max_speed_m_s  # it did use the full speed on the legs
    assert trace.segments == sorted(trace.segments) and trace.segments[-1] == 1
    assert all(b <= a + 1e-3 for a, b in zip(trace.remaining_m, trace.remaining_m[1:], strict=False))


def test_start_off_the_path_converges() -> None:
    follower = RouteFollower(LIMITS)
    follower.set_path([Waypoint(0.0, 0.0, None), Waypoint(6.0, 0.0, None)])
    trace = drive(follower, (0.0, 0.3, 0.0), 30.0)
    assert trace.cross_track_m[0] == pytest.approx(0.3)
    # Lateral gain 2/s: the offset halves about every 0.35 s (plus the lag).
    after_2_s = trace.cross_track_m[round(2.0 / NAV_DT_S):]
    assert max(abs(e) for e in after_2_s) < 0.01
    assert trace.arrived_s is not None
    x, y, _ = trace.final
    assert math.hypot(x - 6.0, y) < 0.05
    assert max(trace.speeds_m_s) <= LIMITS.max_speed_m_s + 1e-9


def test_heading_holds_when_theta_is_none() -> None:
    follower = RouteFollower(LIMITS)
    follower.set_path(L_PATH)
    trace = drive(follower, (0.0, 0.0, 0.7), 40.0)
    assert trace.arrived_s is not None
    assert follower.target_heading_rad == pytest.approx(0.7)
    assert max(abs(yaw - 0.7) for _, _, yaw in trace.poses) < 1e-9  # translation only: no turning at all
    assert max(abs(e) for e in trace.cross_track_m) < 0.15


def test_final_heading_is_reached() -> None:
    follower = RouteFollower(LIMITS)
    follower.set_path([Waypoint(0.0, 0.0, None), Waypoint(3.0, 0.0, math.pi / 2)])
    trace = drive(follower, (0.0, 0.0, 0.0), 30.0)
    assert trace.arrived_s is not None
    x, y, yaw = trace.final
    assert math.hypot(x - 3.0, y) < 0.05
    assert abs(yaw - math.pi / 2) <= 0.05
    # The turn happens while driving: the path is still followed.
    assert max(abs(e) for e in trace.cross_track_m) < 0.05
    assert max(abs(c[2]) for c in trace.commands) <= LIMITS.max_yaw_rate_rad_s + 1e-12


def test_final_heading_through_pi_takes_the_short_way() -> None:
    follower = RouteFollower(LIMITS)
    follower.set_path([Waypoint(0.0, 0.0, None), Waypoint(2.0, 0.0, -3.0)])
    trace = drive(follower, (0.0, 0.0, 3.0), 30.0)
    assert trace.arrived_s is not None
    assert trace.commands[0][2] > 0.0  # 3.0 -> -3.0 is +0.28 rad through pi, not -6 rad
    assert abs(math.remainder(trace.final[2] + 3.0, math.tau)) <= 0.05


def test_speed_limit_is_respected() -> None:
    follower = RouteFollower(LIMITS)
    follower.set_path(L_PATH)
    trace = drive(follower, (0.0, 0.0, 0.0), 60.0, speed_limit_m_s=0.3)
    assert trace.arrived_s is not None
    assert np.max(trace.command_speeds()) <= 0.3 + 1e-9
    assert max(abs(e) for e in trace.cross_track_m) < 0.1


def test_progress_never_jumps_back_to_an_earlier_segment() -> None:
    # A hairpin whose last leg runs 0.6 m beside the first.
    hairpin = [Waypoint(0.0, 0.0, None), Waypoint(4.0, 0.0, None), Waypoint(4.0, 0.6, None),
               Waypoint(0.0, 0.6, None)]
    follower = RouteFollower(LIMITS)
    follower.set_path(hairpin)
    follower.command(2.0, 0.45, 0.0)  # nearer the last leg, but the search starts at the first
    assert follower.segment_index == 0
    trace = drive(follower, (0.0, 0.0, 0.0), 60.0)
    assert trace.arrived_s is not None
    assert trace.segments == sorted(trace.segments) and trace.segments[-1] == 2
    # On the last leg, a pose near the first leg does not pull it back.
    follower.command(2.0, 0.1, 0.0)
    assert follower.segment_index == 2
    assert follower.cross_track_error_m == pytest.approx(0.5)  # left of the westbound leg


def test_corner_is_rounded_and_slowed() -> None:
    follower = RouteFollower(LIMITS)
    follower.set_path(L_PATH)
    trace = drive(follower, (0.0, 0.0, 0.0), 40.0)
    poses = np.array(trace.poses)
    near_corner = np.hypot(poses[:, 0] - 4.0, poses[:, 1]) < 0.2
    speeds = np.array(trace.speeds_m_s)[near_corner]
    # 90 degrees, half lookahead 0.2 m, 0.4 m/s²: sqrt(0.4 * 0.2) = 0.28 m/s through the rounding.
    assert np.max(speeds) < math.sqrt(0.08) + 0.06
    assert np.min(speeds) > 0.15  # slowed, not stopped
    assert np.min(np.hypot(poses[:, 0] - 4.0, poses[:, 1])) > 0.01  # cut inside, not through the node
    inside = np.array(trace.cross_track_m)[near_corner[: len(trace.cross_track_m)]]
    assert np.all(inside > -0.01)  # the cut is on the inside (left) of this left turn


def test_overshoot_of_the_goal_is_driven_back() -> None:
    follower = RouteFollower(LIMITS)
    follower.set_path([Waypoint(0.0, 0.0, None), Waypoint(2.0, 0.0, None)])
    vx, vy, _ = follower.command(2.2, 0.0, 0.0)
    assert vx < 0.0 and vy == pytest.approx(0.0)
    assert follower.remaining_m == 0.0
    trace = drive(follower, (2.2, 0.0, 0.0), 10.0)
    assert trace.arrived_s is not None


def test_single_waypoint_drives_from_the_present_pose() -> None:
    follower = RouteFollower(LIMITS)
    follower.set_path([Waypoint(1.0, 2.0, 0.0)])
    trace = drive(follower, (-1.0, 0.5, 0.4), 30.0)
    assert trace.arrived_s is not None
    x, y, yaw = trace.final
    assert math.hypot(x - 1.0, y - 2.0) < 0.05 and abs(yaw) <= 0.05
    assert max(abs(e) for e in trace.cross_track_m) < 0.05  # a straight line from where it stood


def test_body_frame_command_for_a_rotated_vehicle() -> None:
    follower = RouteFollower(LIMITS)
    follower.set_path([Waypoint(0.0, 0.0, None), Waypoint(10.0, 0.0, None)])
    # Facing +y (north) while the path goes +x (east): the path lies to the vehicle's right (-y body).
    vx, vy, yaw_rate = follower.command(0.0, 0.0, math.pi / 2)
    assert vx == pytest.approx(0.0, abs=1e-12)
    assert vy < 0.0 and yaw_rate == 0.0


def is_active(follower: RouteFollower) -> bool:
    return follower.active  # read through a call: mypy would keep an asserted property narrowed


def test_clear_and_inactive() -> None:
    follower = RouteFollower(LIMITS, FollowerParams(lookahead_m=0.3))
    assert not is_active(follower)
    assert follower.command(0.0, 0.0, 0.0) == (0.0, 0.0, 0.0)
    assert not follower.arrived(0.0, 0.0, 0.0, 0.0)
    follower.set_path(L_PATH)
    assert is_active(follower)
    follower.clear()
    assert not is_active(follower)
    assert follower.command(1.0, 0.0, 0.0) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        follower.set_path([])
    with pytest.raises(ValueError):
        FollowerParams(lookahead_m=0.0)


def test_arrival_needs_position_speed_and_heading() -> None:
    follower = RouteFollower(LIMITS)
    follower.set_path([Waypoint(0.0, 0.0, None), Waypoint(1.0, 0.0, 0.5)])
    assert follower.arrived(1.02, 0.0, 0.5, 0.01)
    assert not follower.arrived(1.06, 0.0, 0.5, 0.01)  # too far
    assert not follower.arrived(1.0, 0.0, 0.5, 0.06)  # too fast
    assert not follower.arrived(1.0, 0.0, 0.56, 0.0)  # heading off by 0.06 rad


# --- with the jerk-limited motion layer in the loop, as on the vehicle ---------------------------------


def drive_with_motion(follower: RouteFollower, pose: tuple[float, float, float], duration_s: float,
                      speed_scale: float = 1.0) -> Trace:
    """Follower at 20 Hz -> TwistProfile at 100 Hz (jerk-limited) -> the 50 ms lag -> pose.

    speed_scale: the vehicle translates that much faster than commanded (a wheel radius or speed loop
    off by a few per cent), so it runs ahead of the follower's plan."""
    motion_dt_s = 0.01
    per_nav = round(NAV_DT_S / motion_dt_s)
    profile = TwistProfile(follower.limits, motion_dt_s)
    scale = np.array([speed_scale, speed_scale, 1.0])
    x, y, yaw = pose
    twist = np.zeros(3)
    blend = 1.0 - math.exp(-0.001 / LAG_S)
    trace = Trace()
    for k in range(round(duration_s / motion_dt_s)):
        speed = float(np.hypot(twist[0], twist[1]))
        if k % per_nav == 0:
            trace.poses.append((x, y, yaw))
            trace.speeds_m_s.append(speed)
            if follower.arrived(x, y, yaw, speed):
                trace.arrived_s = k * motion_dt_s
                break
            command = follower.command(x, y, yaw)
            profile.set_target(*command)
            trace.commands.append(command)
            trace.cross_track_m.append(follower.cross_track_error_m)
            trace.segments.append(follower.segment_index)
            trace.remaining_m.append(follower.remaining_m)
        target = np.array(profile.step()) * scale
        for _ in range(10):
            twist += (target - twist) * blend
            c, s = math.cos(yaw), math.sin(yaw)
            x += (twist[0] * c - twist[1] * s) * 0.001
            y += (twist[0] * s + twist[1] * c) * 0.001
            yaw += twist[2] * 0.001
    assert profile.ruckig_errors == 0
    return trace


def overshoot_m(trace: Trace, start: tuple[float, float], goal: tuple[float, float]) -> float:
    """Furthest progress past the goal, along the direction start -> goal."""
    direction = np.subtract(goal, start) / math.dist(start, goal)
    progress = [float(np.subtract((x, y), goal) @ direction) for x, y, _ in trace.poses]
    return max(progress)


@pytest.mark.parametrize("length_m", [0.3, 1.0, 2.0, 5.0])
def test_no_goal_overshoot_behind_the_jerk_limited_motion_layer(length_m: float) -> None:
    follower = RouteFollower(LIMITS)
    follower.set_path([Waypoint(0.0, 0.0, None), Waypoint(length_m, 0.0, None)])
    trace = drive_with_motion(follower, (0.0, 0.0, 0.0), 30.0)
    assert trace.arrived_s is not None
    # Time-optimal jerk-limited: 5 m takes 2.5 s up, 2.9 s down (0.4 m/s²) and 2.3 s at 1 m/s = 7.7 s.
    assert trace.arrived_s < 2.5 + 2.9 + max(length_m - 2.7, 0.0) + 1.5
    assert overshoot_m(trace, (0.0, 0.0), (length_m, 0.0)) < 0.01
    assert follower.profile_errors == 0
    # Forward, the jerk-limited profile stays inside the spec'd envelope sqrt(2 stop_decel remaining).
    envelope = np.sqrt(2.0 * FollowerParams().stop_decel_m_s2 * np.array(trace.remaining_m))
    forward = np.array(trace.commands)[:, 0]
    assert np.all(forward <= envelope + 1e-6)


def test_l_path_behind_the_motion_layer() -> None:
    follower = RouteFollower(LIMITS)
    follower.set_path(L_PATH)
    trace = drive_with_motion(follower, (0.0, 0.0, 0.0), 40.0)
    assert trace.arrived_s is not None
    x, y, _ = trace.final
    assert math.hypot(x - 4.0, y - 4.0) < 0.05
    assert max(abs(e) for e in trace.cross_track_m) < 0.08
    assert max(trace.speeds_m_s) <= LIMITS.max_speed_m_s * 1.01  # per-axis ruckig may round a corner wide


def test_turning_while_driving_behind_the_motion_layer() -> None:
    follower = RouteFollower(LIMITS)
    follower.set_path([Waypoint(0.0, 0.0, None), Waypoint(3.0, 0.0, math.pi / 2)])
    trace = drive_with_motion(follower, (0.0, 0.0, 0.0), 30.0)
    assert trace.arrived_s is not None
    assert abs(trace.final[2] - math.pi / 2) <= 0.05
    # The yaw rate is held to turning_accel_share * a / v while translating: the path is kept.
    assert max(abs(e) for e in trace.cross_track_m) < 0.08
    assert max(yaw for _, _, yaw in trace.poses) < math.pi / 2 + 0.05  # no heading overshoot


# The MX-1's jerk limit since the vehicle file's retune (2 m/s³); fixed here for the same reason as LIMITS.
MX1_LIMITS = MotionLimits(max_speed_m_s=1.0, max_yaw_rate_rad_s=1.0, max_accel_m_s2=0.5, max_yaw_accel_rad_s2=1.0,
                          max_jerk_m_s3=2.0, max_yaw_jerk_rad_s3=2.0)


@pytest.mark.parametrize("first_leg_m", [1.5, 2.25, 4.0])
def test_a_vehicle_ahead_of_its_plan_still_enters_the_corner_at_its_speed(first_leg_m: float) -> None:
    # 3 % fast: the SIL vehicle ran a centimetre ahead of the time-optimal plan into the corner at E0 of
    # warehouse A, which then stopped working; capped by the braking curve instead, the profile kept
    # accelerating and entered at 0.56 m/s (0.61 m/s here), swinging 15 cm (22 cm here) out of the corner.
    follower = RouteFollower(MX1_LIMITS)
    follower.set_path([Waypoint(0.0, 0.0, None), Waypoint(first_leg_m, 0.0, None), Waypoint(first_leg_m, 3.0, None)])
    trace = drive_with_motion(follower, (0.0, 0.0, 0.0), 30.0, speed_scale=1.03)
    assert trace.arrived_s is not None
    poses = np.array(trace.poses)
    in_zone = (poses[:, 0] > first_leg_m - 0.2) & (np.hypot(poses[:, 0] - first_leg_m, poses[:, 1]) < 0.2)
    zone_speed_m_s = math.sqrt(FollowerParams().stop_decel_m_s2 * FollowerParams().lookahead_m / 2.0)  # 90 deg
    assert np.max(np.array(trace.speeds_m_s)[in_zone]) < 1.15 * zone_speed_m_s
    assert max(abs(e) for e in trace.cross_track_m) < 0.05
    assert follower.profile_errors == 0


def test_a_waypoint_counts_as_passed_at_the_closest_approach() -> None:
    follower = RouteFollower(LIMITS)
    assert not follower.passed_waypoint(0)  # no path
    follower.set_path(L_PATH)
    trace = drive(follower, (0.0, 0.0, 0.0), 40.0, watch_waypoint=1)
    assert trace.arrived_s is not None and any(trace.passed)
    k = trace.passed.index(True)  # the first step that counts the corner as passed
    assert all(trace.passed[k:])
    poses = np.array(trace.poses)
    to_corner_m = np.hypot(poses[:, 0] - 4.0, poses[:, 1])
    closest = int(np.argmin(to_corner_m))
    # The step at which it flips is the one nearest the corner (the rounding is symmetric about it).
    assert abs(k - closest) <= 1
    assert to_corner_m[k] < to_corner_m[closest] + 0.02
    assert to_corner_m[k] < 0.1  # far inside the 0.3 m range an order gives a node driven through


def test_passed_waypoint_follows_the_waypoints_of_set_path() -> None:
    follower = RouteFollower(LIMITS)
    # The start and a duplicate of it merge into one path point; the indices stay those of the list given.
    follower.set_path([Waypoint(0.0, 0.0, None), Waypoint(0.0, 0.0, None), Waypoint(2.0, 0.0, None),
                       Waypoint(4.0, 0.0, None)])
    follower.command(1.0, 0.0, 0.0)
    assert follower.passed_waypoint(0) and follower.passed_waypoint(1)
    assert not follower.passed_waypoint(2) and not follower.passed_waypoint(3)
    follower.command(2.01, 0.05, 0.0)
    assert follower.passed_waypoint(2) and not follower.passed_waypoint(3)
    follower.command(4.02, 0.0, 0.0)  # past the goal: nothing of the path remains
    assert follower.passed_waypoint(3)
    assert not follower.passed_waypoint(4) and not follower.passed_waypoint(-1)


def test_a_single_waypoint_is_passed_only_on_arrival() -> None:
    follower = RouteFollower(LIMITS)
    follower.set_path([Waypoint(1.0, 0.0, None)])
    assert not follower.passed_waypoint(0)  # its path starts at the first command's pose
    follower.command(0.0, 0.0, 0.0)
    assert not follower.passed_waypoint(0)
    follower.command(1.0, 0.0, 0.0)
    assert follower.passed_waypoint(0)
