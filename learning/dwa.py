"""The Dynamic Window Approach (Fox, Burgard, Thrun 1997) for the holonomic MX-1: issue 5's classical
baseline, vectorised over N vehicles with numpy.

At each control step, per vehicle:

1. The dynamic window: the body velocities (vx, vy, yaw rate) reachable within one control period from
   the velocity the drives are tracking (the command in flight: the measured velocity lags it by the
   actuation delay and the jerk ramp, and a window around the measured velocity restarts the jerk ramp
   at every step, so the vehicle could never brake at its limit) at the vehicle's acceleration limits
   (|dv| <= a_max dt per linear axis, |dw| <= alpha_max dt), cut to the speed limits (the planar speed
   cap included). It is sampled on a regular grid (odd counts: the window's centre is always a sample).
2. Each sample is held constant over `horizon_s` (the seed's ROS DWA used 1.5 s; longer where the
   longest stop takes longer, for admissibility only) and its poses computed in closed form at
   `rollout_dt_s` intervals.
3. Obstacles are the scan's returns (body frame, the scanner sits at the chassis centre), plus points
   on the segment between neighbouring returns closer than `join_gap_m` (24 beams are 15 degrees apart:
   at 3 m a shelf face between two beams would otherwise be a gap 0.8 m wide), and beside a return whose
   neighbour is not joined, a point half a beam spacing toward it (an unseen edge). Clearance at a pose is the
   distance from the nearest point to the footprint rectangle at that pose.
4. Admissible (Fox's V_a): the vehicle can stop before the first pose that comes within
   `safety_margin_m` of a point: t_hit >= delay + a / j + v / (2 a) + |w| / (2 alpha) + one rollout step
   (the constant-velocity rollout covers v t_hit; braking from v covers about v (delay + a / j)
   + v^2 / (2 a), the motion layer's jerk limit j ramping the deceleration in). A sample
   that never comes that close within the horizon is admissible. The others are rejected.
5. Score (Fox's G = alpha heading + beta dist + gamma vel, with goal progress added as the holonomic
   vehicle's main term): progress toward the goal (the closest the rollout comes, over v_max horizon),
   heading (the end pose facing the goal), clearance (the rollout's smallest, capped at
   `clearance_cap_m`) and planar speed, each in [0, 1] (progress in [-1, 1]), weighted by `DwaConfig`.
6. The best admissible sample is commanded; where none is admissible, the window's velocity closest to
   standstill (the hardest braking the window allows).

It sees what the policy sees: `plan_from_observations` reads the scan, the goal and the velocity from the
observation vector of onboard/nav_policy.py, so a batch's random stream (scanner noise) is not drawn
twice. Pedestrians and peers are points at their present position: DWA has no model of their motion
(the seed's point about it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from interfaces.vehicle import MotionLimits, ScannerSpec, VehicleSpec
from learning.nav_env import NavBatch
from onboard.nav_policy import (
    BEAM_COUNT,
    GOAL_DISTANCE_REF_M,
    SLOT_GOAL_BEARING,
    SLOT_GOAL_DISTANCE,
    SLOT_PREVIOUS_COMMAND,
)

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class DwaConfig:
    """DWA parameters (docs/decisions.md, the DWA entry). Weights are relative: each term is normalised."""

    control_period_s: float = 0.1  # the window spans one control period (10 Hz, the scanner rate)
    horizon_s: float = 1.5  # the seed's DWA: a 1.5 s planning horizon
    rollout_dt_s: float = 0.1875  # rollout pose spacing: 8 poses over the horizon
    samples_vx: int = 5  # window grid (odd: the present velocity is a sample): 75 samples
    samples_vy: int = 5
    samples_yaw: int = 3
    weight_progress: float = 1.0  # goal progress (holonomic DWA's "target heading")
    weight_heading: float = 0.1  # Fox's heading: the end pose faces the goal
    weight_clearance: float = 0.4  # Fox's dist
    weight_speed: float = 0.2  # Fox's vel
    clearance_cap_m: float = 1.0  # clearance beyond this scores the same
    safety_margin_m: float = 0.1  # the footprint grown by this for admissibility
    actuation_delay_s: float = 0.1  # one control step before a command reaches the drives (nav_env's)
    join_gap_m: float = 1.0  # neighbouring returns closer than this are one surface
    join_points: int = 2  # points inserted between two joined returns
    nearest_points: int = 32  # only the nearest points are checked (the cost is linear in them)


@dataclass(frozen=True)
class DwaLimits:
    """The vehicle's limits DWA plans with (interfaces/vehicle.py)."""

    max_speed_m_s: float  # per linear axis and the planar speed cap
    max_yaw_rate_rad_s: float
    max_accel_m_s2: float
    max_yaw_accel_rad_s2: float
    max_jerk_m_s3: float = math.inf  # the motion layer's jerk limit: braking ramps in over a_max / j_max
    max_yaw_jerk_rad_s3: float = math.inf

    @classmethod
    def from_motion(cls, limits: MotionLimits) -> DwaLimits:
        return cls(limits.max_speed_m_s, limits.max_yaw_rate_rad_s, limits.max_accel_m_s2, limits.max_yaw_accel_rad_s2,
                   limits.max_jerk_m_s3, limits.max_yaw_jerk_rad_s3)

    @property
    def brake_ramp_s(self) -> float:
        """Time for the jerk-limited deceleration to build up (from full acceleration, the worst case)."""
        return max(self.max_accel_m_s2 / self.max_jerk_m_s3, self.max_yaw_accel_rad_s2 / self.max_yaw_jerk_rad_s3)


@dataclass
class DwaPlan:
    """One step's plan for N vehicles: the command and what it was chosen from (for tests and plots)."""

    twist: FloatArray  # (N, 3) body vx, vy m/s, yaw rate rad/s
    window_lo: FloatArray  # (N, 3) the dynamic window's lower corner
    window_hi: FloatArray  # (N, 3) and upper corner
    samples: FloatArray  # (N, K, 3) the sampled velocities
    admissible: BoolArray  # (N, K)
    score: FloatArray  # (N, K), -inf where inadmissible
    time_to_hit_s: FloatArray  # (N, K) first rollout time within the margin of an obstacle, inf if none
    emergency: BoolArray  # (N,) no admissible sample: braking


def scan_points_body(ranges_m: FloatArray, beam_angles_rad: FloatArray, cfg: DwaConfig) -> FloatArray:
    """Obstacle points (N, P, 2) in the body frame from ranges (N, B), NaN without a return; missing points
    are placed far away (1e3 m) so that every vehicle has the same P. Besides each return: points on the
    segment to a neighbouring return closer than `join_gap_m` (one surface), and where the neighbour is not
    joined, a flank point at the same range half a beam spacing toward it (an edge between two beams, a
    shelf's corner, may reach that far unseen)."""
    r = np.asarray(ranges_m, dtype=np.float64)
    ang = np.asarray(beam_angles_rad, dtype=np.float64)
    pts = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=-1)  # (N, B, 2), NaN rows without a return
    nxt = np.roll(pts, -1, axis=1)
    gap = np.hypot(*(nxt - pts).transpose(2, 0, 1))
    joined = np.isfinite(gap) & (gap < cfg.join_gap_m)  # beam i with beam i + 1
    fracs = np.arange(1, cfg.join_points + 1) / (cfg.join_points + 1)
    mid = pts[:, :, None, :] + (nxt - pts)[:, :, None, :] * fracs[None, None, :, None]  # (N, B, J, 2)
    mid = np.where(joined[:, :, None, None], mid, np.nan).reshape(r.shape[0], -1, 2)
    half = np.abs(np.diff(ang)).min() / 2 if len(ang) > 1 else 0.0
    flanks = []
    for sign, lone in ((1.0, ~joined), (-1.0, ~np.roll(joined, 1, axis=1))):
        a = ang + sign * half
        f = np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)
        flanks.append(np.where(lone[..., None], f, np.nan))
    allp = np.concatenate([pts, mid, *flanks], axis=1)
    allp = np.where(np.isfinite(allp), allp, 1e3)
    if cfg.nearest_points < allp.shape[1]:
        # beyond the nearest few, points lie farther than the horizon reaches (or behind nearer ones)
        near = np.argpartition(np.hypot(allp[..., 0], allp[..., 1]), cfg.nearest_points - 1, axis=1)
        allp = np.take_along_axis(allp, near[:, :cfg.nearest_points, None], axis=1)
    return np.asarray(allp)


def dynamic_window(velocity_body: FloatArray, limits: DwaLimits, cfg: DwaConfig) -> tuple[FloatArray, FloatArray]:
    """Lower and upper corners (N, 3) of the velocities reachable within one control period."""
    v = np.asarray(velocity_body, dtype=np.float64)
    dt = cfg.control_period_s
    step = np.array([limits.max_accel_m_s2, limits.max_accel_m_s2, limits.max_yaw_accel_rad_s2]) * dt
    cap = np.array([limits.max_speed_m_s, limits.max_speed_m_s, limits.max_yaw_rate_rad_s])
    # a measured velocity slightly beyond a limit (tracking overshoot, noise) keeps a non-empty window
    lo = np.maximum(v - step, np.minimum(-cap, v))
    hi = np.minimum(v + step, np.maximum(cap, v))
    return lo, hi


def rollout_poses(samples: FloatArray, times_s: FloatArray) -> FloatArray:
    """Poses (..., H, 3) (x, y, yaw in the start body frame) of constant body twists (..., 3) at times (H,)."""
    vx, vy, w = (samples[..., i, None] for i in range(3))
    t = times_s
    th = w * t
    small = np.abs(w) < 1e-6
    ws = np.where(small, 1.0, w)
    sin_t, cos_t = np.sin(th), np.cos(th)
    # integral of R(w s) (vx, vy) ds over [0, t]; its limit t (vx, vy) as w -> 0
    x = np.where(small, vx * t, (vx * sin_t + vy * (cos_t - 1.0)) / ws)
    y = np.where(small, vy * t, (vx * (1.0 - cos_t) + vy * sin_t) / ws)
    return np.stack([x, y, th], axis=-1)


def footprint_distance_m(points: FloatArray, poses: FloatArray, half_m: FloatArray) -> FloatArray:
    """Distance (N, K, H) from the nearest of points (N, P, 2) to the footprint rectangle (half extents
    (2,)) at poses (N, K, H, 3), all in one body frame; 0 for a point on or inside the footprint. float32
    inside (a millimetre is plenty; the arrays are N K H P large)."""
    pts = points.astype(np.float32)
    ps = poses.astype(np.float32)
    dx = pts[:, None, None, :, 0] - ps[..., 0, None]  # (N, K, H, P)
    dy = pts[:, None, None, :, 1] - ps[..., 1, None]
    c, s = np.cos(ps[..., 2])[..., None], np.sin(ps[..., 2])[..., None]
    lx = np.maximum(np.abs(c * dx + s * dy) - np.float32(half_m[0]), np.float32(0.0))
    ly = np.maximum(np.abs(c * dy - s * dx) - np.float32(half_m[1]), np.float32(0.0))
    d2 = (lx * lx + ly * ly).min(axis=-1)
    return np.asarray(np.sqrt(d2), dtype=np.float64)


class DwaPlanner:
    """DWA for N vehicles at once (see the module docstring)."""

    def __init__(self, limits: DwaLimits, half_extents_m: tuple[float, float], beam_angles_rad: FloatArray,
                 config: DwaConfig | None = None) -> None:
        self.limits = limits
        self.cfg = config or DwaConfig()
        self.half_m = np.asarray(half_extents_m, dtype=np.float64)
        self.beam_angles = np.asarray(beam_angles_rad, dtype=np.float64)
        h = max(1, round(self.cfg.horizon_s / self.cfg.rollout_dt_s))
        dt = self.cfg.horizon_s / h
        # admissibility looks as far as the longest stop takes (it may exceed the scoring horizon)
        t_stop_max = (self.cfg.actuation_delay_s + limits.brake_ramp_s + dt
                      + limits.max_speed_m_s / (2 * limits.max_accel_m_s2)
                      + limits.max_yaw_rate_rad_s / (2 * limits.max_yaw_accel_rad_s2))
        self.score_poses = h
        self.times_s: FloatArray = np.arange(1, max(h, math.ceil(t_stop_max / dt)) + 1, dtype=np.float64) * dt
        grid = [np.linspace(-1.0, 1.0, n) if n > 1 else np.zeros(1)
                for n in (self.cfg.samples_vx, self.cfg.samples_vy, self.cfg.samples_yaw)]
        self.unit_grid = np.stack(np.meshgrid(*grid, indexing="ij"), axis=-1).reshape(-1, 3)  # (K, 3) in [-1, 1]

    @classmethod
    def for_vehicle(cls, vehicle: VehicleSpec, config: DwaConfig | None = None) -> DwaPlanner:
        c = vehicle.chassis
        return cls(DwaLimits.from_motion(vehicle.limits), (c.length_m / 2, c.width_m / 2),
                   np.asarray(vehicle.scanner.beam_angles_rad()), config)

    def plan(self, ranges_m: FloatArray, goal_body_m: FloatArray, velocity_body: FloatArray) -> DwaPlan:
        """ranges_m (N, B) NaN without a return; goal_body_m (N, 2) the goal in the body frame; velocity_body
        (N, 3) the body twist the window is centred on (the command in flight)."""
        cfg, lim = self.cfg, self.limits
        vel = np.asarray(velocity_body, dtype=np.float64)
        goal = np.asarray(goal_body_m, dtype=np.float64)
        lo, hi = dynamic_window(vel, lim, cfg)
        samples = (lo + hi)[:, None, :] / 2 + (hi - lo)[:, None, :] / 2 * self.unit_grid[None]  # (N, K, 3)
        # the present velocity exactly (the grid centre lands on it only where the window is symmetric)
        samples[:, len(self.unit_grid) // 2] = np.clip(vel, lo, hi)
        speed = np.hypot(samples[..., 0], samples[..., 1])
        within_cap = speed <= lim.max_speed_m_s + 1e-9

        points = scan_points_body(ranges_m, self.beam_angles, cfg)
        poses = rollout_poses(samples, self.times_s)  # (N, K, H, 3)
        dist = footprint_distance_m(points, poses, self.half_m)  # (N, K, H)
        now = footprint_distance_m(points, np.zeros((len(vel), 1, 1, 3)), self.half_m)[:, 0, 0]
        # something already inside the margin: the margin shrinks so that moving away stays admissible
        margin = np.minimum(cfg.safety_margin_m, 0.5 * now)[:, None, None]
        close = dist <= margin
        hit_idx = np.argmax(close, axis=-1)
        t_hit = np.where(close.any(-1), self.times_s[hit_idx], np.inf)
        t_stop = (cfg.actuation_delay_s + lim.brake_ramp_s + speed / (2.0 * lim.max_accel_m_s2)
                  + np.abs(samples[..., 2]) / (2.0 * lim.max_yaw_accel_rad_s2) + cfg.rollout_dt_s)
        admissible = within_cap & (t_hit >= t_stop)

        vmax_t = lim.max_speed_m_s * cfg.horizon_s
        d0 = np.hypot(goal[:, 0], goal[:, 1])[:, None]
        dg = np.hypot(goal[:, None, None, 0] - poses[..., 0], goal[:, None, None, 1] - poses[..., 1])  # (N, K, H)
        h = self.score_poses
        progress = np.clip((d0 - dg[..., :h].min(-1)) / vmax_t, -1.0, 1.0)
        end = poses[:, :, h - 1]
        bearing = np.arctan2(goal[:, None, 1] - end[..., 1], goal[:, None, 0] - end[..., 0]) - end[..., 2]
        heading = 1.0 - np.abs((bearing + math.pi) % (2 * math.pi) - math.pi) / math.pi
        clearance = np.minimum(np.maximum(dist[..., :h].min(-1) - cfg.safety_margin_m, 0.0), cfg.clearance_cap_m)
        clearance = clearance / cfg.clearance_cap_m
        score = (cfg.weight_progress * progress + cfg.weight_heading * heading + cfg.weight_clearance * clearance
                 + cfg.weight_speed * speed / lim.max_speed_m_s)
        score = np.where(admissible, score, -np.inf)
        best = np.argmax(score, axis=-1)
        idx = np.arange(len(vel))
        emergency: BoolArray = np.asarray(~admissible.any(-1))
        brake = np.clip(0.0, lo, hi)  # the window's velocity closest to standstill, per axis
        twist = np.where(emergency[:, None], brake, samples[idx, best])
        return DwaPlan(twist, lo, hi, samples, admissible, score, t_hit, emergency)

    def plan_from_observations(self, obs: npt.NDArray[np.float32], scanner: ScannerSpec, max_speed_m_s: float,
                               max_yaw_rate_rad_s: float) -> DwaPlan:
        """Plan from observations (N, OBS_DIM) of onboard/nav_policy.py: ranges (1.0: no return), goal distance
        and bearing, the previous command (the window's centre); `max_speed_m_s` / `max_yaw_rate_rad_s` the
        observation's scaling."""
        o = np.asarray(obs, dtype=np.float64)
        scaled = o[:, :BEAM_COUNT]
        ranges = np.where(scaled >= 1.0, np.nan, scaled * scanner.range_max_m)
        d = o[:, SLOT_GOAL_DISTANCE] * GOAL_DISTANCE_REF_M
        b = o[:, SLOT_GOAL_BEARING] * math.pi
        goal = np.stack([d * np.cos(b), d * np.sin(b)], axis=-1)
        scale = np.array([max_speed_m_s, max_speed_m_s, max_yaw_rate_rad_s])
        vel = o[:, SLOT_PREVIOUS_COMMAND:SLOT_PREVIOUS_COMMAND + 3] * scale
        return self.plan(ranges, goal, vel)


class DwaController:
    """DWA as a controller over a `NavBatch`: `act(batch, obs)` plans from the batch's last observation
    (no second scan drawn); `controller(batch)` (for `learning.train_nav.evaluate_controller`) observes
    the batch itself."""

    def __init__(self, config: DwaConfig | None = None) -> None:
        self.config = config or DwaConfig()
        self._planner: DwaPlanner | None = None

    def planner(self, batch: NavBatch) -> DwaPlanner:
        if self._planner is None:
            self._planner = DwaPlanner.for_vehicle(batch.vehicle, self.config)
        return self._planner

    def act(self, batch: NavBatch, obs: npt.NDArray[np.float32]) -> FloatArray:
        plan = self.planner(batch).plan_from_observations(obs, batch.vehicle.scanner, batch.act.max_speed_m_s,
                                                          batch.act.max_yaw_rate_rad_s)
        return plan.twist

    def __call__(self, batch: NavBatch) -> FloatArray:
        return self.act(batch, batch.observe())
