"""The hybrid navigator's predictive guard (issue 5, decision 64), in one place for the fast environment
(`learning.follower_controller.HybridController`) and the onboard navigation node (`onboard/nav_node.py`):
pure numpy over N vehicles, with no simulator in it, so that both run the same code.

Between the proposed twist (follower + residual) and the stop layer, each 10 Hz control step:

- `ScanTracker`: returns the site's map does not explain (`onboard.static_map.StaticMap`) are clustered
  by beam neighbourhood, associated to tracks by nearest neighbour, and each track's world velocity is
  alpha-beta filtered from its centroid's displacement (constant-velocity prediction, coasting a few steps).
- `NavGuard`: candidate planar velocities (the proposal at 1, 0.6, 0.3 and 0 of its speed; sidesteps at
  +-45 and +-90 degrees to it; a back-off) are rolled out over `horizon_s` (the actuation lag, then a ramp
  at max_accel toward the candidate) against every return moved on at its track's velocity; a candidate's
  time to collision (the first time the footprint comes within `margin_m`) must exceed its stopping time
  (lag + v / a) plus `slack_s`. The admissible candidate making the most progress along the proposal is
  commanded (the proposal itself where admissible: slow, then stop, then evade); with none admissible, the
  one that touches latest. A moving object's return in the warning field caps the speed (0.3 m/s), and the
  watchdog backs off from the nearest return for `backoff_s` when the vehicle came less than
  `stuck_progress_m` closer to its final goal in `stuck_window_s`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from interfaces.vehicle import MotionLimits, SafetySpec
from onboard.static_map import StaticMap

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

# Indices into the candidate list (`NavGuard.last_choice`): what the guard did.
CHOICE_PROPOSAL = 0
CHOICE_SLOW = (1, 2)  # 0.6 and 0.3 of the proposal's speed
CHOICE_STOP = 3
CHOICE_SIDESTEP = (4, 5, 6, 7)  # +-45, +-90 degrees
CHOICE_BACK = 8
CANDIDATE_COUNT = 9
GUARD_CHOICES = ("proposal", "slow", "stop", "sidestep", "back")  # what a decision's guard did, for telemetry


def choice_name(choice: int, kept: bool, warned: bool, backing: bool) -> str:
    """One of GUARD_CHOICES for a vehicle's last step (`NavGuard.last_*`): "slow" covers the warning cap."""
    if kept:
        return "proposal"
    if backing or choice == CHOICE_BACK:
        return "back"
    if choice == CHOICE_STOP:
        return "stop"
    if choice in CHOICE_SIDESTEP:
        return "sidestep"
    return "slow" if choice in CHOICE_SLOW or warned else "proposal"


@dataclass(frozen=True)
class GuardConfig:
    """The hybrid's predictive guard (decision 64): scan tracking, constant-velocity prediction, a time-to-
    collision speed choice with sidesteps, and a progress watchdog."""

    cluster_gap_m: float = 0.6  # neighbouring unexplained returns closer than this are one object
    gate_m: float = 0.8  # a track takes the nearest cluster within this (a person covers 0.16 m a step)
    velocity_gain: float = 0.5  # alpha-beta gain on each track's velocity
    max_track_speed_m_s: float = 2.0  # faster is a bad association, not a person
    coast_steps: int = 3  # a track unseen this many steps (between beams) is kept, predicted on
    horizon_s: float = 3.0  # prediction horizon
    rollout_dt_s: float = 0.2
    margin_m: float = 0.15  # clearance kept from every predicted return (beams are 15 degrees apart)
    slack_s: float = 0.6  # a candidate's time to collision must exceed its stopping time by this
    sidestep_speed_m_s: float = 0.4
    backoff_speed_m_s: float = 0.3
    stuck_window_s: float = 5.0  # the watchdog: less than stuck_progress_m closer to the goal in this long
    stuck_progress_m: float = 0.2
    backoff_s: float = 1.5  # then this long backing off from the nearest return
    warning_speed_m_s: float | None = None  # the warning field's speed cap (None: the vehicle file's)
    allow_retreat: bool = False  # True: the stop layer lets the vehicle move away from a return inside its margin


def box_distance_m(p: FloatArray, center: FloatArray, half: FloatArray, yaw: FloatArray) -> FloatArray:
    """Distance from points to rotated boxes (0 inside), broadcast over leading dimensions (the distance part
    of `learning.nav_env.point_box_distance_m`, the same arithmetic, so both environments agree to the bit)."""
    c, s = np.cos(yaw), np.sin(yaw)
    d = p - center
    lx, ly = c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]
    ex = np.sign(lx) * np.maximum(np.abs(lx) - half[..., 0], 0.0)
    ey = np.sign(ly) * np.maximum(np.abs(ly) - half[..., 1], 0.0)
    return np.asarray(np.hypot(ex, ey))


class ScanTracker:
    """One vehicle's moving objects from its scanner. `update` returns every return as a point with a
    velocity (mapped structure: zero; a tracked object's return: its track's), plus the coasting tracks'
    predicted centroids."""

    def __init__(self, config: GuardConfig, static_map: StaticMap, beam_angles_rad: FloatArray) -> None:
        self.config = config
        self.static_map = static_map
        self.beam_angles = np.asarray(beam_angles_rad, dtype=np.float64)
        self.reset()

    def reset(self) -> None:
        self.pos = np.zeros((0, 2))
        self.vel = np.zeros((0, 2))
        self.seen = np.zeros(0, dtype=np.int64)  # sightings
        self.missed = np.zeros(0, dtype=np.int64)  # steps unseen in a row

    def update(self, ranges_m: FloatArray, pose: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray, BoolArray]:
        """Points (K, 2), their world velocities (K, 2) and whether each is a moving object's (not mapped
        structure) from one scan (one range per beam, NaN: no return) taken at `pose` (x, y, yaw of the
        scanner's origin)."""
        cfg = self.config
        r = np.asarray(ranges_m, dtype=np.float64)
        hit = np.isfinite(r)
        ang = pose[2] + self.beam_angles
        pts = np.stack([pose[0] + np.where(hit, r, 0.0) * np.cos(ang), pose[1] + np.where(hit, r, 0.0) * np.sin(ang)],
                       -1)[hit]
        vel = np.zeros_like(pts)
        dynamic = ~self.static_map.explained(pts[:, 0], pts[:, 1])
        labels = np.full(len(pts), -1)
        centroids: list[FloatArray] = []
        idx = np.flatnonzero(dynamic)
        for j, k in enumerate(idx):  # beam order: neighbours in the scan and close in space are one object
            if j > 0 and np.hypot(*(pts[k] - pts[idx[j - 1]])) < cfg.cluster_gap_m:
                labels[k] = labels[idx[j - 1]]
            else:
                labels[k] = len(centroids)
                centroids.append(np.zeros(2))
        if len(idx) > 1 and labels[idx[-1]] != labels[idx[0]] and np.hypot(*(pts[idx[-1]] - pts[idx[0]])) < (
                cfg.cluster_gap_m):  # the cluster that wraps round the scan's start
            labels[labels == labels[idx[-1]]] = labels[idx[0]]
        ids = np.unique(labels[idx]) if len(idx) else np.zeros(0, dtype=np.int64)
        cents = np.array([pts[labels == c].mean(0) for c in ids]).reshape(-1, 2)
        # predict the tracks, then associate greedily by distance
        self.pos = self.pos + self.vel * dt_s
        matched_track = np.full(len(cents), -1)
        if len(self.pos) and len(cents):
            d = np.hypot(*(cents[:, None, :] - self.pos[None, :, :]).transpose(2, 0, 1))
            for _ in range(min(d.shape)):
                ci, ti = np.unravel_index(np.argmin(d), d.shape)
                if d[ci, ti] > cfg.gate_m:
                    break
                matched_track[ci] = ti
                d[ci, :] = np.inf
                d[:, ti] = np.inf
        new_pos: list[FloatArray] = []
        new_vel: list[FloatArray] = []
        new_seen: list[int] = []
        new_missed: list[int] = []
        for c, t in enumerate(matched_track):
            if t >= 0:
                measured = (cents[c] - (self.pos[t] - self.vel[t] * dt_s)) / dt_s
                gain = 1.0 if self.seen[t] == 1 else cfg.velocity_gain  # the second sighting sets it
                v = self.vel[t] + gain * (measured - self.vel[t])
                speed = float(np.hypot(*v))
                v = v * min(1.0, cfg.max_track_speed_m_s / max(speed, 1e-9))
                new_vel.append(v)
                new_seen.append(int(self.seen[t]) + 1)
            else:
                new_vel.append(np.zeros(2))
                new_seen.append(1)
            new_pos.append(cents[c])
            new_missed.append(0)
            vel[labels == ids[c]] = new_vel[-1]
        coast = np.setdiff1d(np.arange(len(self.pos)), matched_track[matched_track >= 0])
        coast = coast[(self.missed[coast] < cfg.coast_steps) & (self.seen[coast] > 1)]
        coast_pts = self.pos[coast]
        coast_vel = self.vel[coast]
        self.pos = np.array([*new_pos, *coast_pts]).reshape(-1, 2)
        self.vel = np.array([*new_vel, *coast_vel]).reshape(-1, 2)
        self.seen = np.array([*new_seen, *self.seen[coast]], dtype=np.int64)
        self.missed = np.array([*new_missed, *(self.missed[coast] + 1)], dtype=np.int64)
        return (np.concatenate([pts, coast_pts]), np.concatenate([vel, coast_vel]),
                np.concatenate([dynamic, np.ones(len(coast_pts), dtype=bool)]))


def _rot(v: FloatArray, a: float) -> FloatArray:
    ca, sa = math.cos(a), math.sin(a)
    return np.stack([ca * v[:, 0] - sa * v[:, 1], sa * v[:, 0] + ca * v[:, 1]], -1)


class NavGuard:
    """The guard for `n` vehicles of one site. dt_s: the control period (both environments: 0.1 s);
    actuation_delay_s: how long a command takes to start acting (the fast environment's delay steps x dt);
    the jerk lag a_max / 2 j is added to it. half_m: the footprint's half length and half width."""

    def __init__(self, config: GuardConfig, static_map: StaticMap, beam_angles_rad: FloatArray,
                 half_m: FloatArray, limits: MotionLimits, safety: SafetySpec, dt_s: float,
                 actuation_delay_s: float, n: int = 1) -> None:
        self.config = config
        self.n = n
        self.half_m = np.asarray(half_m, dtype=np.float64)
        self.limits = limits
        self.safety = safety
        self.dt_s = dt_s
        self.lag_s = actuation_delay_s + limits.max_accel_m_s2 / (2.0 * limits.max_jerk_m_s3)
        self.trackers = [ScanTracker(config, static_map, beam_angles_rad) for _ in range(n)]
        self._best_m: FloatArray = np.full(n, np.inf)
        self._since_s: FloatArray = np.zeros(n)
        self._backoff_s: FloatArray = np.zeros(n)
        self.last_choice: IntArray = np.zeros(n, dtype=np.int64)  # candidate index per vehicle (CHOICE_*)
        self.last_ttc_s: FloatArray = np.full(n, np.inf)  # its time to collision (inf: none within the horizon)
        self.last_replaced: BoolArray = np.zeros(n, dtype=bool)
        self.last_warned: BoolArray = np.zeros(n, dtype=bool)
        self.last_backing: BoolArray = np.zeros(n, dtype=bool)
        self.last_kept: BoolArray = np.ones(n, dtype=bool)  # the proposal passed (up to rounding)
        self.evasions = 0  # vehicle-steps where the proposal was replaced
        self.warnings = 0  # vehicle-steps under the warning speed
        self.backoffs = 0  # watchdog triggers

    def reset(self, which: BoolArray | None = None) -> None:
        """Forget the tracks and the watchdog's progress (a new episode, a new leg from rest); which: the
        vehicles (default: all). The counters run on."""
        for i in np.flatnonzero(np.ones(self.n, dtype=bool) if which is None else which):
            self.trackers[i].reset()
            self._best_m[i], self._since_s[i], self._backoff_s[i] = np.inf, 0.0, 0.0

    def __call__(self, pose: FloatArray, vel_body: FloatArray, goal_xy_m: FloatArray, final_goal_xy_m: FloatArray,
                 proposal: FloatArray, ranges_m: FloatArray,
                 lane_blocked: Callable[[FloatArray], BoolArray] | None = None,
                 scan_pose: FloatArray | None = None) -> FloatArray:
        """The guarded body twists (N, 3). pose (N, 3) x, y, yaw; vel_body (N, 3) the body twist in flight;
        goal_xy_m (N, 2) the next route node; final_goal_xy_m (N, 2) the last (the watchdog's); proposal
        (N, 3); ranges_m (N, beams) NaN without a return; scan_pose (N, 3): the scanner's origin (default:
        pose). `lane_blocked(twists (N, 3)) -> (N,)`, where given, is the stop layer's lane test: a
        candidate it would stop is not admissible (it would stand the vehicle still)."""
        cfg, lim, safety = self.config, self.limits, self.safety
        dt = self.dt_s
        n = self.n
        pose = np.asarray(pose, dtype=np.float64).reshape(n, 3)
        vel_body = np.asarray(vel_body, dtype=np.float64).reshape(n, 3)
        proposal = np.asarray(proposal, dtype=np.float64).reshape(n, 3)
        ranges = np.asarray(ranges_m, dtype=np.float64).reshape(n, -1)
        origin = pose if scan_pose is None else np.asarray(scan_pose, dtype=np.float64).reshape(n, 3)
        yaw = pose[:, 2]
        c, s = np.cos(yaw), np.sin(yaw)
        tracked = [self.trackers[i].update(ranges[i], origin[i], dt) for i in range(n)]
        k_max = max(1, *(len(p) for p, _, _ in tracked))
        pw = np.full((n, k_max, 2), 1e6)  # padding: far away
        vw = np.zeros((n, k_max, 2))
        moving = np.zeros((n, k_max), dtype=bool)
        for i, (p, v, m) in enumerate(tracked):
            pw[i, :len(p)], vw[i, :len(p)], moving[i, :len(p)] = p, v, m
        # the watchdog on the distance to the final route node
        d_goal = np.hypot(*(np.asarray(final_goal_xy_m, dtype=np.float64).reshape(n, 2) - pose[:, 0:2]).T)
        better = d_goal < self._best_m - cfg.stuck_progress_m
        self._best_m = np.where(better, d_goal, self._best_m)
        self._since_s = np.where(better, 0.0, self._since_s + dt)
        stuck = (self._since_s > cfg.stuck_window_s) & (self._backoff_s <= 0.0)
        self._backoff_s = np.where(stuck, cfg.backoff_s, np.maximum(self._backoff_s - dt, 0.0))
        self._since_s = np.where(stuck, 0.0, self._since_s)
        self._best_m = np.where(stuck, d_goal, self._best_m)
        self.backoffs += int(stuck.sum())
        # candidates in the world frame (N, C, 2)
        prop_w = np.stack([c * proposal[:, 0] - s * proposal[:, 1], s * proposal[:, 0] + c * proposal[:, 1]], -1)
        speed = np.hypot(prop_w[:, 0], prop_w[:, 1])
        goal_dir = np.asarray(goal_xy_m, dtype=np.float64).reshape(n, 2) - pose[:, 0:2]
        goal_dir /= np.maximum(np.hypot(goal_dir[:, 0], goal_dir[:, 1]), 1e-9)[:, None]
        u = np.where((speed > 0.05)[:, None], prop_w / np.maximum(speed, 1e-9)[:, None], goal_dir)
        rel = pw - pose[:, None, 0:2]
        # backing off: away from the nearest moving object (the nearest return where none is seen)
        dist = np.hypot(rel[..., 0], rel[..., 1])
        near = np.argmin(np.where(moving.any(1, keepdims=True), np.where(moving, dist, np.inf), dist), axis=1)
        away = -rel[np.arange(n), near]
        away /= np.maximum(np.hypot(away[:, 0], away[:, 1]), 1e-9)[:, None]
        backing = self._backoff_s > 0.0
        u = np.where(backing[:, None], away, u)
        speed = np.where(backing, cfg.backoff_speed_m_s, speed)
        # the warning field (onboard/protective_field.py): a moving object's return ahead within the stopping
        # distance at full speed plus warning_time_s, up to warning_lateral_m past the lane -> warning speed
        hx, hy = self.half_m
        ub = np.stack([c * u[:, 0] + s * u[:, 1], -s * u[:, 0] + c * u[:, 1]], -1)  # body frame
        reach = (lim.max_speed_m_s * (safety.reaction_time_s + safety.warning_time_s)
                 + lim.max_speed_m_s**2 / (2.0 * min(safety.stop_decel_m_s2, lim.max_accel_m_s2)))
        rb = np.stack([c[:, None] * rel[..., 0] + s[:, None] * rel[..., 1],
                       -s[:, None] * rel[..., 0] + c[:, None] * rel[..., 1]], -1)
        along = rb[..., 0] * ub[:, None, 0] + rb[..., 1] * ub[:, None, 1]
        lateral = np.abs(-rb[..., 0] * ub[:, None, 1] + rb[..., 1] * ub[:, None, 0])
        front = (hx * np.abs(ub[:, 0]) + hy * np.abs(ub[:, 1]) + safety.protective_margin_m)[:, None]
        wide = (hx * np.abs(ub[:, 1]) + hy * np.abs(ub[:, 0]) + safety.protective_margin_m
                + safety.warning_lateral_m)[:, None]
        warned = (moving & (along > 0.0) & (along - front <= reach) & (lateral <= wide)).any(1)
        cap = cfg.warning_speed_m_s if cfg.warning_speed_m_s is not None else safety.warning_speed_m_s
        speed = np.where(warned, np.minimum(speed, cap), speed)
        self.warnings += int(warned.sum())

        cands = [u * (speed * f)[:, None] for f in (1.0, 0.6, 0.3, 0.0)]
        cands += [_rot(u, a) * cfg.sidestep_speed_m_s for a in (math.pi / 4, -math.pi / 4, math.pi / 2, -math.pi / 2)]
        cands.append(-u * cfg.backoff_speed_m_s)
        cand = np.stack(cands, 1)  # (N, C, 2)
        # the rollout: the velocity in flight holds through the delay and the jerk lag, then ramps at a_max
        v0 = np.stack([c * vel_body[:, 0] - s * vel_body[:, 1], s * vel_body[:, 0] + c * vel_body[:, 1]], -1)
        lag_s = self.lag_s
        a = lim.max_accel_m_s2
        t = np.arange(1, round(cfg.horizon_s / cfg.rollout_dt_s) + 1) * cfg.rollout_dt_s  # (T,)
        dv = cand - v0[:, None, :]
        ramp_s = np.maximum(np.hypot(dv[..., 0], dv[..., 1]) / a, 1e-9)  # (N, C)
        # displacement: v0 t + dv * integral of clip((t - lag) / ramp, 0, 1)
        tau = np.maximum(t[None, None, :] - lag_s, 0.0)  # (1, 1, T)
        frac_int = np.where(tau < ramp_s[..., None], tau**2 / (2.0 * ramp_s[..., None]), tau - ramp_s[..., None] / 2.0)
        disp = v0[:, None, None, :] * t[None, None, :, None] + dv[:, :, None, :] * frac_int[..., None]  # (N, C, T, 2)
        veh = pose[:, None, None, 0:2] + disp
        future_pts = pw[:, None, :, :] + t[None, :, None, None] * vw[:, None, :, :]  # (N, T, K, 2)
        d = box_distance_m(future_pts[:, None], veh[:, :, :, None, :], self.half_m, yaw[:, None, None, None])
        clearance = d.min(-1)  # (N, C, T)
        hit = clearance < cfg.margin_m
        ttc = np.where(hit.any(-1), t[np.argmax(hit, axis=-1)], np.inf)  # (N, C)
        touch = clearance < 0.02
        ttc_contact = np.where(touch.any(-1), t[np.argmax(touch, axis=-1)], cfg.horizon_s + 1.0)
        cspeed = np.hypot(cand[..., 0], cand[..., 1])
        need = lag_s + cspeed / a + cfg.slack_s
        ok = ttc >= need
        if lane_blocked is not None:
            for k in range(cand.shape[1]):
                tw = np.stack([c * cand[:, k, 0] + s * cand[:, k, 1], -s * cand[:, k, 0] + c * cand[:, k, 1],
                               proposal[:, 2]], -1)
                ok[:, k] &= ~lane_blocked(tw) | (cspeed[:, k] < 0.05)
        progress = (cand * u[:, None, :]).sum(-1)
        score = np.where(ok, progress, -np.inf)
        score[:, 0] += 1e-6  # the proposal wins ties
        best = np.argmax(score, axis=1)
        none_ok = ~ok.any(1)
        # none admissible: the candidate that touches latest, then the one that keeps most room over 1 s
        room = clearance[..., :max(1, round(1.0 / cfg.rollout_dt_s))].min(-1)
        best = np.where(none_ok, np.argmax(ttc_contact + 0.5 * np.clip(room, 0.0, 1.0) - 1e-3 * cspeed, axis=1), best)
        chosen = cand[np.arange(n), best]
        self.last_choice, self.last_ttc_s = best, ttc[np.arange(n), best]  # what the guard did, for inspection
        replaced = (best != 0) | backing | warned
        self.last_replaced, self.last_warned, self.last_backing = replaced, warned, backing
        self.last_kept = ~replaced  # the proposal's own direction and speed (none admissible: it touches latest)
        self.evasions += int(replaced.sum())
        out = proposal.copy()
        out[:, 0] = c * chosen[:, 0] + s * chosen[:, 1]
        out[:, 1] = -s * chosen[:, 0] + c * chosen[:, 1]
        return np.asarray(np.where((replaced | ~ok[:, 0])[:, None], out, proposal))
