"""DWA (learning/dwa.py) on hand-built scenes: scans ray-cast against wall segments with the MX-1's
24-beam scanner, the vehicle moved by the commanded twist (ideal tracking: the window already limits
how fast the command changes)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from interfaces.vehicle import load_vehicle
from learning.dwa import DwaConfig, DwaLimits, DwaPlanner, dynamic_window, rollout_poses
from learning.nav_env import ray_segments_m

FloatArray = npt.NDArray[np.float64]
VEHICLE = load_vehicle()
HALF = np.array([VEHICLE.chassis.length_m / 2, VEHICLE.chassis.width_m / 2])


def planner(config: DwaConfig | None = None) -> DwaPlanner:
    return DwaPlanner.for_vehicle(VEHICLE, config)


def scan(pose: FloatArray, segments: FloatArray) -> FloatArray:
    """(1, 24) ranges from pose (x, y, yaw) against world segments (S, 4), NaN beyond range."""
    ang = pose[2] + np.asarray(VEHICLE.scanner.beam_angles_rad())
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=-1)[None]
    if len(segments) == 0:
        return np.full((1, len(ang)), np.nan)
    r = ray_segments_m(pose[None, 0:2], dirs, segments)
    return np.where(r > VEHICLE.scanner.range_max_m, np.nan, r)


def goal_body(pose: FloatArray, goal_xy: FloatArray) -> FloatArray:
    d = goal_xy - pose[0:2]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([[c * d[0] + s * d[1], -s * d[0] + c * d[1]]])


def footprint_corners(pose: FloatArray) -> FloatArray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * HALF
    return np.stack([pose[0] + c * local[:, 0] - s * local[:, 1], pose[1] + s * local[:, 0] + c * local[:, 1]], -1)


def drive(p: DwaPlanner, pose: FloatArray, goal_xy: FloatArray, segments: FloatArray, steps: int,
          stop_m: float = 0.3) -> tuple[FloatArray, list[FloatArray]]:
    """Closed loop: plan, move by the command for one period. Returns the final pose and the path."""
    cmd = np.zeros((1, 3))
    path = [pose.copy()]
    dt = p.cfg.control_period_s
    for _ in range(steps):
        cmd = p.plan(scan(pose, segments), goal_body(pose, goal_xy), cmd).twist
        step = rollout_poses(cmd, np.array([dt]))[0, 0]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        pose = pose + np.array([c * step[0] - s * step[1], s * step[0] + c * step[1], step[2]])
        path.append(pose.copy())
        if np.hypot(*(goal_xy - pose[0:2])) < stop_m:
            break
    return pose, path


def test_open_floor_moves_to_the_goal() -> None:
    p = planner()
    plan = p.plan(np.full((1, 24), np.nan), np.array([[5.0, 2.0]]), np.zeros((1, 3)))
    assert not plan.emergency[0]
    assert plan.twist[0, 0] > 0 and plan.twist[0, 1] > 0  # the first step already heads for the goal
    goal = np.array([4.0, -3.0])
    end, path = drive(p, np.array([1.0, 1.0, 0.3]), goal, np.zeros((0, 4)), 250)
    assert np.hypot(*(goal - end[0:2])) < 0.3, end
    dist = [np.hypot(*(goal - q[0:2])) for q in path]
    assert dist[-1] < dist[0] - 4.5
    assert max(np.diff(dist)) < 0.02  # it never backs away from the goal on an open floor


def test_picks_the_gap_instead_of_driving_into_the_wall() -> None:
    # a wall across the way at x = 2 with a 1.6 m gap at y 0.6 .. 2.2; the goal behind the wall, in line
    # with the vehicle (straight ahead is wall)
    wall_x = 2.0
    segments = np.array([[wall_x, -4.0, wall_x, 0.6], [wall_x, 2.2, wall_x, 6.0],
                         [wall_x, 0.6, wall_x + 0.3, 0.6], [wall_x, 2.2, wall_x + 0.3, 2.2],
                         [wall_x + 0.3, -4.0, wall_x + 0.3, 0.6], [wall_x + 0.3, 2.2, wall_x + 0.3, 6.0]])
    goal = np.array([4.5, 0.3])
    end, path = drive(planner(), np.array([0.0, 0.0, 0.0]), goal, segments, 400)
    assert np.hypot(*(goal - end[0:2])) < 0.3, end
    for q in path:  # the footprint never touches the wall: it went through the gap
        corners = footprint_corners(q)
        beside_gap = (corners[:, 1] < 0.6) | (corners[:, 1] > 2.2)
        inside_wall = (corners[:, 0] >= wall_x) & (corners[:, 0] <= wall_x + 0.3) & beside_gap
        assert not inside_wall.any(), q
    crossing = [q for q in path if wall_x - 0.1 < q[0] < wall_x + 0.4]
    assert crossing and all(0.6 + HALF[1] - 0.05 < q[1] < 2.2 - HALF[1] + 0.05 for q in crossing)


def test_never_selects_a_velocity_it_cannot_stop_from() -> None:
    """Random scenes with a wall across the way: a chosen (non-emergency) twist, held while braking
    starts and then braked at the limit, keeps the footprint off the wall (checked on the exact wall,
    not the scan); a fast approach to a near wall finds nothing admissible and brakes."""
    p = planner()
    lim = p.limits
    rng = np.random.default_rng(5)
    emergencies = 0
    for _ in range(120):
        wall_x = rng.uniform(0.55, 3.0)
        segments = np.array([[wall_x, -20.0, wall_x, 20.0]])
        inflight = np.array([[rng.uniform(0.0, 1.0), rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5)]])
        s = np.hypot(inflight[0, 0], inflight[0, 1])
        if s > lim.max_speed_m_s:
            inflight[0, 0:2] *= lim.max_speed_m_s / s
        plan = p.plan(scan(np.zeros(3), segments), np.array([[10.0, 0.0]]), inflight)
        if plan.emergency[0]:
            emergencies += 1
            assert np.allclose(plan.twist, np.clip(0.0, plan.window_lo, plan.window_hi))
            continue
        v = plan.twist[0]
        speed = float(np.hypot(v[0], v[1]))
        # held for the delay and the jerk ramp, then braked at a_max: its distance is covered by the
        # constant-velocity rollout up to delay + ramp + v / (2 a) (what admissibility checks)
        t_brake = p.cfg.actuation_delay_s + lim.brake_ramp_s + speed / (2 * lim.max_accel_m_s2)
        t_brake += abs(v[2]) / (2 * lim.max_yaw_accel_rad_s2)
        poses = rollout_poses(plan.twist, np.linspace(0.0, t_brake, 200))[0]
        front = max(footprint_corners(q)[:, 0].max() for q in poses)
        assert front < wall_x, (wall_x, v)
    assert 0 < emergencies < 120  # both kinds of scene occurred


def test_window_respects_the_acceleration_limits() -> None:
    lim = DwaLimits.from_motion(VEHICLE.limits)
    cfg = DwaConfig()
    p = planner(cfg)
    rng = np.random.default_rng(2)
    step = np.array([lim.max_accel_m_s2, lim.max_accel_m_s2, lim.max_yaw_accel_rad_s2]) * cfg.control_period_s
    for _ in range(50):
        v = np.array([[rng.uniform(-0.7, 0.7), rng.uniform(-0.7, 0.7), rng.uniform(-1.0, 1.0)]])
        lo, hi = dynamic_window(v, lim, cfg)
        assert np.all(hi - lo <= 2 * step + 1e-12) and np.all(lo <= v + 1e-12) and np.all(v <= hi + 1e-12)
        assert np.all(lo >= -np.array([lim.max_speed_m_s, lim.max_speed_m_s, lim.max_yaw_rate_rad_s]) - 1e-12)
        goal = rng.uniform(-5, 5, (1, 2))
        plan = p.plan(np.full((1, 24), np.nan), goal, v)
        assert np.all(plan.samples >= lo[:, None] - 1e-12) and np.all(plan.samples <= hi[:, None] + 1e-12)
        assert np.all(np.abs(plan.twist - v) <= step + 1e-12)
        assert np.hypot(plan.twist[0, 0], plan.twist[0, 1]) <= lim.max_speed_m_s + 1e-9
    # at full speed the window cannot go faster
    lo, hi = dynamic_window(np.array([[lim.max_speed_m_s, 0.0, 0.0]]), lim, cfg)
    assert hi[0, 0] == lim.max_speed_m_s and lo[0, 0] == lim.max_speed_m_s - step[0]
