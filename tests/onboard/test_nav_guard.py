"""onboard/nav_guard.py: the scan tracker's velocities, the guard's time-to-collision choice (keep, slow, stop or
sidestep), the warning cap next to a moving object, and the progress watchdog, on hand-made scans of the MX-1's
24 beams (pure geometry: no simulator)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from interfaces.vehicle import load_vehicle
from onboard.nav_guard import (
    CHOICE_PROPOSAL,
    CHOICE_STOP,
    GuardConfig,
    NavGuard,
    ScanTracker,
    box_distance_m,
)
from onboard.static_map import StaticMap

SPEC = load_vehicle()
BEAMS = np.asarray(SPEC.scanner.beam_angles_rad())
HALF = np.array([SPEC.chassis.length_m / 2, SPEC.chassis.width_m / 2])
FLOOR = (20.0, 20.0)
SHELF = (10.0, 13.0, 3.0, 0.5, 0.0)  # a mapped shelf 3 m to the vehicle's left (centre x, y, half sizes, yaw)
FloatArray = npt.NDArray[np.float64]


def ray_circle(origin: FloatArray, yaw: float, centre: FloatArray, radius: float) -> FloatArray:
    """Ranges of the 24 beams to a circle (NaN: missed)."""
    d = np.stack([np.cos(yaw + BEAMS), np.sin(yaw + BEAMS)], -1)
    w = origin - centre
    b = d @ w
    disc = b * b - (w @ w - radius * radius)
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    return np.where((disc >= 0.0) & (t > 0.0), t, np.nan)


def ray_box(origin: FloatArray, yaw: float, box: tuple[float, float, float, float, float]) -> FloatArray:
    """Ranges of the 24 beams to an axis-aligned box (slab test; NaN: missed)."""
    cx, cy, hx, hy, _ = box
    d = np.stack([np.cos(yaw + BEAMS), np.sin(yaw + BEAMS)], -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (np.array([cx - hx, cy - hy]) - origin) / d
        t2 = (np.array([cx + hx, cy + hy]) - origin) / d
    near = np.nanmax(np.minimum(t1, t2), -1)
    far = np.nanmin(np.maximum(t1, t2), -1)
    return np.where((near <= far) & (near > 0.0), near, np.nan)


def scene(pose: FloatArray, people: list[FloatArray], shelf: bool = True) -> FloatArray:
    r = np.full(len(BEAMS), np.nan)
    for p in people:
        r = np.fmin(r, ray_circle(pose[0:2], float(pose[2]), p, 0.25))
    if shelf:
        r = np.fmin(r, ray_box(pose[0:2], float(pose[2]), SHELF))
    return r


def site() -> StaticMap:
    return StaticMap([SHELF], FLOOR)


def guard(config: GuardConfig | None = None) -> NavGuard:
    return NavGuard(config or GuardConfig(), site(), BEAMS, HALF, SPEC.limits, SPEC.safety, 0.1, 0.1)


POSE = np.array([10.0, 10.0, 0.0])  # facing +x, the shelf 2.5 m to the left
GOAL = np.array([16.0, 10.0])


def test_the_tracker_measures_a_walker_and_leaves_the_shelf_still() -> None:
    tracker = ScanTracker(GuardConfig(), site(), BEAMS)
    person, velocity = POSE[0:2] + np.array([1.5, -0.6]), np.array([0.0, 1.0])  # crosses 1.5 m ahead
    measured = []
    for k in range(12):
        points, point_vel, moving = tracker.update(scene(POSE, [person]), POSE, 0.1)
        person = person + velocity * 0.1
        assert moving.any() and not moving.all()  # the person's returns move, the shelf's do not
        assert np.all(point_vel[~moving] == 0.0)
        assert np.all(site().explained(points[~moving, 0], points[~moving, 1]))
        assert len(tracker.pos) == 1  # one object, one track all along
        if k >= 2:
            measured.append(point_vel[moving].mean(0))
    # one step's centroid difference is quantised by the 15-degree beams; over the walk it is the velocity
    np.testing.assert_allclose(np.mean(measured, axis=0), velocity, atol=0.25)
    assert np.max(np.hypot(*np.array(measured).T)) <= GuardConfig().max_track_speed_m_s + 1e-9


def test_the_tracker_keeps_a_lost_track_only_a_few_steps() -> None:
    cfg = GuardConfig()
    tracker = ScanTracker(cfg, site(), BEAMS)
    person = POSE[0:2] + np.array([2.0, -1.0])
    for _ in range(3):
        tracker.update(scene(POSE, [person]), POSE, 0.1)
        person = person + np.array([0.0, 0.1])
    counts = [len(tracker.update(scene(POSE, []), POSE, 0.1)[0]) for _ in range(cfg.coast_steps + 2)]
    shelf_points = int(np.isfinite(scene(POSE, [])).sum())
    # coasting: the predicted centroid is a point of the scan for coast_steps steps, then it is dropped
    assert counts[:cfg.coast_steps] == [shelf_points + 1] * cfg.coast_steps
    assert counts[-1] == shelf_points and len(tracker.pos) == 0


def test_a_clear_scan_keeps_the_proposal_bit_for_bit() -> None:
    g = guard()
    proposal = np.array([[0.8, 0.05, 0.1]])
    out = g(POSE[None], np.array([[0.8, 0.0, 0.0]]), GOAL[None], GOAL[None], proposal, scene(POSE, [])[None])
    np.testing.assert_array_equal(out, proposal)
    assert g.last_kept[0] and g.last_choice[0] == CHOICE_PROPOSAL and g.evasions == 0 and math.isinf(g.last_ttc_s[0])


def test_an_object_in_the_way_slows_then_stops_or_steps_aside() -> None:
    g = guard()
    vel = np.array([[1.0, 0.0, 0.0]])
    proposal = np.array([[1.0, 0.0, 0.0]])
    person = POSE[0:2] + np.array([1.3, 0.0])  # standing 1.3 m ahead: at 1 m/s the stop needs ~1.9 s
    out = g(POSE[None], vel, GOAL[None], GOAL[None], proposal, scene(POSE, [person])[None])
    assert not g.last_kept[0] and g.evasions == 1
    assert g.last_choice[0] != CHOICE_PROPOSAL
    # whatever it chose keeps more than its stopping time before contact: slower, or not straight at it
    assert out[0, 0] < 0.6 + 1e-9 or abs(out[0, 1]) > 0.1
    assert g.last_ttc_s[0] > g.lag_s + math.hypot(out[0, 0], out[0, 1]) / SPEC.limits.max_accel_m_s2
    assert out[0, 2] == proposal[0, 2]  # the yaw rate is the proposal's
    # the same object far ahead (past the warning field) and the speed moderate: the proposal passes
    g2 = guard()
    far = POSE[0:2] + np.array([6.0, 0.0])
    slow = np.array([[0.5, 0.0, 0.0]])
    kept = g2(POSE[None], slow, GOAL[None], GOAL[None], slow, scene(POSE, [far])[None])
    np.testing.assert_array_equal(kept, slow)


def test_a_blocked_lane_makes_the_guard_stop_rather_than_drive_into_it() -> None:
    g = guard()
    proposal = np.array([[0.5, 0.0, 0.0]])
    out = g(POSE[None], np.zeros((1, 3)), GOAL[None], GOAL[None], proposal, scene(POSE, [])[None],
            lane_blocked=lambda tw: np.hypot(tw[:, 0], tw[:, 1]) > 0.05)  # every moving candidate is stopped
    assert g.last_choice[0] == CHOICE_STOP
    np.testing.assert_allclose(out[0, 0:2], 0.0, atol=1e-12)


def test_a_moving_object_ahead_caps_the_speed_at_the_warning_speed() -> None:
    g = guard()
    person = POSE[0:2] + np.array([2.5, -1.3])  # ahead and to the side, in the warning field, not the path
    vel = proposal = np.array([[1.0, 0.0, 0.0]])
    out = np.zeros((1, 3))
    for _ in range(3):
        out = g(POSE[None], vel, GOAL[None], GOAL[None], proposal, scene(POSE, [person])[None])
    assert g.last_warned[0] and g.warnings == 3
    assert math.hypot(out[0, 0], out[0, 1]) <= SPEC.safety.warning_speed_m_s + 1e-9
    # the mapped shelf alone, as close, does not slow the vehicle
    g2 = guard()
    g2(POSE[None], vel, GOAL[None], GOAL[None], proposal, scene(POSE, [])[None])
    assert not g2.last_warned[0]


def test_the_watchdog_backs_off_after_no_progress_then_resumes() -> None:
    cfg = GuardConfig()
    g = guard(cfg)
    person = POSE[0:2] + np.array([1.0, 0.0])  # in the way, standing
    proposal = np.array([[0.0, 0.0, 0.0]])
    steps = round(cfg.stuck_window_s / 0.1) + 2
    outs = [g(POSE[None], np.zeros((1, 3)), GOAL[None], GOAL[None], proposal, scene(POSE, [person])[None])
            for _ in range(steps)]
    assert g.backoffs == 1 and g.last_backing[0]
    back = outs[-1][0]
    assert back[0] < 0.0  # away from the person ahead
    assert math.hypot(back[0], back[1]) <= cfg.backoff_speed_m_s + 1e-9
    more = round(cfg.backoff_s / 0.1) + 1
    for _ in range(more):
        g(POSE[None], np.zeros((1, 3)), GOAL[None], GOAL[None], proposal, scene(POSE, [person])[None])
    assert not g.last_backing[0] and g.backoffs == 1  # over after backoff_s, and the window starts again
    g.reset()
    assert len(g.trackers[0].pos) == 0


def test_box_distance_is_zero_inside_and_euclidean_outside() -> None:
    centre, yaw = np.array([1.0, 2.0]), np.array(math.pi / 2)  # rotated: the length along world y
    pts = np.array([[1.0, 2.0], [1.0 + HALF[1] + 0.5, 2.0], [1.0, 2.0 + HALF[0] + 0.25],
                    [1.0 + HALF[1] + 0.3, 2.0 + HALF[0] + 0.4]])
    d = box_distance_m(pts, centre, HALF, yaw)
    np.testing.assert_allclose(d, [0.0, 0.5, 0.25, 0.5], atol=1e-12)
