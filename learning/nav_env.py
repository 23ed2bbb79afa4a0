"""A fast training environment for the learned local planner (issue 5, after seed 002), numpy only and
vectorised over N vehicles (`NavBatch`), with the Gymnasium API on top (`NavEnv`, `NavVecEnv`).

What it reproduces, and where each fact comes from:
- geometry: the layout files hil/layouts/warehouse_{a..d}.yaml read through interfaces.layout (floor,
  walls outside the floor rectangle, shelves and stations as rotated boxes, the navigation graph);
- episodes: start on a route node, the goal the last node of a shortest route 1..3 hops on; the
  observed goal is the next route node of that route (as the hybrid planner hands it over), advanced
  when the vehicle is within `waypoint_tolerance_m`; success within 0.3 m of the last node (seed);
- the scanner of interfaces/vehicle.py (24 beams over 350 degrees, 10 m, from the chassis centre),
  Gaussian range noise; no return beyond range_max_m (NaN here, None on the CAN side);
- pedestrians: discs of 0.25 m (the plant's), a social force model (goal attraction with a 0.5 s
  relaxation, exponential repulsion from each other, and from the vehicle and peer AGVs where they will be
  at closest approach, as the plant's crowd does: decision 64) walking from node to node along the lanes,
  desired speed N(1.2, 0.2) clipped to [0.8, 1.6] m/s (seed);
- peer AGVs: MX-1 boxes patrolling node to node at the node heading (Mecanum, they never turn), stopping
  when the vehicle is in their lane ahead, turning back after 3 s blocked;
- the vehicle: the MX-1 footprint, one control step of actuation delay (seed), then a jerk-limited
  tracker per axis with the acceleration and jerk limits of interfaces/vehicle.py (what ruckig does
  onboard), integrated at `substeps` per 100 ms control step;
- reward (seed): +100 at the goal, -100 on contact, 2.0 x progress, -0.1 (|v|^2 + w^2),
  -0.05 (|dv| + |dw|) on the commanded twist; 500 steps at 10 Hz then a timeout (truncation); two terms
  of our own, off by default: a cost per step (`k_time`) and, for the hybrid's residual, a cost of its
  squared unit action (`k_residual`) and a cost per step the stop layer holds it (`k_hold`), both charged
  by `learning.follower_controller.ResidualBatch` (decision 76);
- domain randomisation per episode (seed): scanner noise U(0.01, 0.05) m, 2..5 pedestrians, their
  speeds, 1..3 peer AGVs. `evaluation_config` fixes the seed's maximum density (5 pedestrians, 3 AGVs).

Episode metrics (`EpisodeMetrics`, for SAC, DWA and any controller evaluated here): outcome (success,
collision, timeout), return, steps, path length (m, the vehicle's travelled distance), energy (sum over
steps of |v|^2 + w^2 of the commanded twist, the seed's energy measure) and smoothness (sum over steps of
|dvx| + |dvy| + |dw| between consecutive commands, the seed's smoothness penalty without its weight).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from gymnasium.vector import AutoresetMode

from interfaces.layout import Layout, load_layout
from interfaces.vehicle import VehicleSpec, load_vehicle
from onboard.nav_policy import ActionLimits, Variant, action_limits, build_observations, scale_action

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

ENV_VERSION = "nav-env/4"  # bump when dynamics, reward or observation change: the model card records it
# Read as data only; from this file, not from `interfaces.__file__`: a test folder named `interfaces` on
# sys.path can make that a namespace package without a file.
LAYOUT_DIR = Path(__file__).resolve().parents[1] / "hil" / "layouts"
LAYOUT_FILES = {k: LAYOUT_DIR / f"warehouse_{k.lower()}.yaml" for k in "ABCD"}

Outcome = Literal["success", "collision", "timeout"]


@dataclass(frozen=True)
class NavEnvConfig:
    layout: str = "A"  # A..D, or a path to a layout file
    variant: Variant = "holonomic"
    control_hz: float = 10.0  # seed: 10 Hz, the scanner rate
    substeps: int = 2  # dynamics and crowd integrated at control_hz * substeps
    max_steps: int = 500  # seed: 500 steps, then a timeout
    route_hops: tuple[int, int] = (1, 3)  # the episode's route: this many graph hops, inclusive
    goal_tolerance_m: float = 0.3  # seed
    waypoint_tolerance_m: float = 0.5  # an intermediate route node counts as passed this close
    actuation_delay_steps: int = 1  # seed: one control step
    pedestrians: tuple[int, int] = (2, 5)  # seed: U{2..5} in training, 5 at evaluation
    peer_agvs: tuple[int, int] = (1, 3)  # seed: U{1..3} in training, 3 at evaluation
    scanner_noise_m: tuple[float, float] = (0.01, 0.05)  # seed: sigma ~ U(0.01, 0.05) m per episode
    pedestrian_speed_mean_m_s: float = 1.2
    pedestrian_speed_std_m_s: float = 0.2
    pedestrian_speed_range_m_s: tuple[float, float] = (0.8, 1.6)
    pedestrian_radius_m: float = 0.25  # firmware_sim/pedestrians.py
    pedestrian_lane_offset_m: float = 0.2  # how far off the lane centre a pedestrian walks, at most
    # people's repulsion from the vehicle and the peers (decision 64, the plant's values): A exp(-gap / B)
    pedestrian_agv_strength_m_s2: float = 15.0
    pedestrian_agv_range_m: float = 0.4
    pedestrian_agv_anticipation_s: float = 1.5
    peer_speed_m_s: tuple[float, float] = (0.4, 0.8)
    spawn_clearance_m: float = 2.5  # pedestrians and peers start at least this far from the vehicle
    reward_goal: float = 100.0
    reward_collision: float = -100.0
    k_progress: float = 2.0
    k_energy: float = 0.1
    k_smooth: float = 0.05
    # Not in the seed (default 0: nav-env/4's reward as it was). A cost per control step, so waiting is not
    # free; and, for the residual variant, a cost of the squared unit residual (sum over its 3 axes), so the
    # correction departs from the follower only where that pays (decision 76).
    k_time: float = 0.0
    k_residual: float = 0.0
    # residual variant: a cost per step in which the stop layer holds the vehicle (the shield's
    # intervention, as shielded RL charges a replaced action), so the residual learns not to steer into holds
    k_hold: float = 0.0

    @property
    def dt_s(self) -> float:
        return 1.0 / self.control_hz


def evaluation_config(layout: str, variant: Variant) -> NavEnvConfig:
    """The seed's evaluation condition: maximum density, nominal scanner noise."""
    return NavEnvConfig(layout=layout, variant=variant, pedestrians=(5, 5), peer_agvs=(3, 3),
                        scanner_noise_m=(0.02, 0.02))


@dataclass
class EpisodeMetrics:
    outcome: Outcome
    episode_return: float
    steps: int
    path_length_m: float
    energy: float
    smoothness: float


def load_layout_by_name(name: str) -> Layout:
    path = LAYOUT_FILES.get(name.upper(), Path(name))
    return load_layout(path)


# -- geometry ---------------------------------------------------------------------------------------------

def _box_corners(center: FloatArray, half: FloatArray, yaw: FloatArray) -> FloatArray:
    """Corners (..., 4, 2) of rotated boxes, counter-clockwise."""
    signs = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
    local = signs * half[..., None, :]
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return np.stack([x, y], axis=-1) + center[..., None, :]


def _box_edges(corners: FloatArray) -> FloatArray:
    """Edges (..., 4, 4) as x0, y0, x1, y1 from corners (..., 4, 2)."""
    return np.concatenate([corners, np.roll(corners, -1, axis=-2)], axis=-1)


def boxes_overlap(ca: FloatArray, ha: FloatArray, ya: FloatArray, cb: FloatArray, hb: FloatArray,
                  yb: FloatArray) -> BoolArray:
    """Separating-axis test of rotated boxes, broadcast over leading dimensions (centres (..., 2),
    half extents (..., 2), yaws (...))."""
    ua = np.stack([np.stack([np.cos(ya), np.sin(ya)], -1), np.stack([-np.sin(ya), np.cos(ya)], -1)], -2)
    ub = np.stack([np.stack([np.cos(yb), np.sin(yb)], -1), np.stack([-np.sin(yb), np.cos(yb)], -1)], -2)
    ua, ub = np.broadcast_arrays(ua, ub)
    axes = np.concatenate([ua, ub], axis=-2)  # (..., 4, 2)
    d = (cb - ca)[..., None, :]
    dist = np.abs((d * axes).sum(-1))
    ra = (ha[..., None, 0] * np.abs((axes * ua[..., None, 0, :]).sum(-1))
          + ha[..., None, 1] * np.abs((axes * ua[..., None, 1, :]).sum(-1)))
    rb = (hb[..., None, 0] * np.abs((axes * ub[..., None, 0, :]).sum(-1))
          + hb[..., None, 1] * np.abs((axes * ub[..., None, 1, :]).sum(-1)))
    return np.asarray(np.all(dist <= ra + rb, axis=-1))


def point_box_distance_m(p: FloatArray, center: FloatArray, half: FloatArray, yaw: FloatArray) -> tuple[
        FloatArray, FloatArray]:
    """Distance from points to rotated boxes (0 inside) and the unit vector from the box to the point
    (world frame), broadcast over leading dimensions."""
    c, s = np.cos(yaw), np.sin(yaw)
    d = p - center
    lx, ly = c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]
    ex = np.sign(lx) * np.maximum(np.abs(lx) - half[..., 0], 0.0)
    ey = np.sign(ly) * np.maximum(np.abs(ly) - half[..., 1], 0.0)
    dist = np.hypot(ex, ey)
    # inside (or on) the box: push straight out from its centre
    nx_l = np.where(dist > 1e-9, ex / np.maximum(dist, 1e-9), lx / np.maximum(np.hypot(lx, ly), 1e-9))
    ny_l = np.where(dist > 1e-9, ey / np.maximum(dist, 1e-9), ly / np.maximum(np.hypot(lx, ly), 1e-9))
    n = np.stack([c * nx_l - s * ny_l, s * nx_l + c * ny_l], axis=-1)
    return dist, n


def ray_segments_m(origin: FloatArray, directions: FloatArray, segments: FloatArray) -> FloatArray:
    """Range along each ray to the nearest segment (inf without a hit). origin (N, 2), directions
    (N, R, 2), segments (N, S, 4) or (S, 4)."""
    if segments.ndim == 2:
        segments = np.broadcast_to(segments, (origin.shape[0], *segments.shape))
    p = segments[:, None, :, 0:2]  # (N, 1, S, 2)
    e = segments[:, None, :, 2:4] - p
    u = directions[:, :, None, :]  # (N, R, 1, 2)
    w = p - origin[:, None, None, :]
    denom = u[..., 0] * e[..., 1] - u[..., 1] * e[..., 0]
    safe = np.where(np.abs(denom) < 1e-12, np.nan, denom)
    t = (w[..., 0] * e[..., 1] - w[..., 1] * e[..., 0]) / safe
    s = (w[..., 0] * u[..., 1] - w[..., 1] * u[..., 0]) / safe
    hit = (t > 0) & (s >= 0) & (s <= 1)
    return np.asarray(np.where(hit, t, np.inf).min(axis=-1, initial=np.inf))


def ray_circles_m(origin: FloatArray, directions: FloatArray, centers: FloatArray, radius_m: float,
                  active: BoolArray) -> FloatArray:
    """Range along each ray to the nearest active disc (inf without a hit). centers (N, P, 2)."""
    w = centers[:, None, :, :] - origin[:, None, None, :]  # (N, 1, P, 2)
    proj = (w * directions[:, :, None, :]).sum(-1)  # (N, R, P)
    perp2 = (w * w).sum(-1) - proj**2
    disc = radius_m**2 - perp2
    t = proj - np.sqrt(np.maximum(disc, 0.0))
    hit = (disc >= 0) & (t > 0) & active[:, None, :]
    return np.asarray(np.where(hit, t, np.inf).min(axis=-1, initial=np.inf))


@dataclass
class _World:
    """A layout's static geometry and graph as arrays."""

    layout: Layout
    size_m: FloatArray
    box_center: FloatArray  # (B, 2)
    box_half: FloatArray  # (B, 2)
    box_yaw: FloatArray  # (B,)
    segments: FloatArray  # (S, 4): box edges and the floor boundary (the inner wall faces)
    node_xy: FloatArray  # (M, 2)
    node_theta: FloatArray  # (M,)
    neighbours: IntArray  # (M, max degree), -1 padded
    degree: IntArray  # (M,)
    hops: IntArray  # (M, M) graph hop distance
    next_hop: IntArray  # (M, M) first node on a shortest (hop) route from i to j

    @classmethod
    def from_layout(cls, layout: Layout) -> _World:
        boxes = [*layout.shelves, *layout.stations]
        center = np.array([b.center_xy_m for b in boxes], dtype=np.float64).reshape(-1, 2)
        half = np.array([b.size_xy_m for b in boxes], dtype=np.float64).reshape(-1, 2) / 2
        yaw = np.array([b.yaw_rad for b in boxes], dtype=np.float64)
        w, h = layout.floor_size_m
        walls = np.array([[0, 0, w, 0], [w, 0, w, h], [w, h, 0, h], [0, h, 0, 0]], dtype=np.float64)
        edges = _box_edges(_box_corners(center, half, yaw)).reshape(-1, 4) if boxes else np.zeros((0, 4))
        ids = list(layout.nodes)
        index = {nid: i for i, nid in enumerate(ids)}
        adj: list[list[int]] = [[] for _ in ids]
        for e in layout.edges:
            adj[index[e.node_a]].append(index[e.node_b])
            adj[index[e.node_b]].append(index[e.node_a])
        m = len(ids)
        neighbours = np.full((m, max(len(a) for a in adj)), -1, dtype=np.int64)
        for i, a in enumerate(adj):
            neighbours[i, :len(a)] = sorted(a)
        hops = np.full((m, m), -1, dtype=np.int64)
        next_hop = np.full((m, m), -1, dtype=np.int64)
        for src in range(m):  # BFS from every node; the graph has tens of nodes
            hops[src, src] = 0
            first = {src: src}
            queue = deque([src])
            while queue:
                i = queue.popleft()
                for j in sorted(adj[i]):
                    if hops[src, j] < 0:
                        hops[src, j] = hops[src, i] + 1
                        first[j] = j if i == src else first[i]
                        next_hop[src, j] = first[j]
                        queue.append(j)
        nodes = list(layout.nodes.values())
        return cls(layout, np.array([w, h]), center, half, yaw, np.concatenate([edges, walls]),
                   np.array([[n.x_m, n.y_m] for n in nodes]), np.array([n.theta_rad for n in nodes]),
                   neighbours, np.array([len(a) for a in adj], dtype=np.int64), hops, next_hop)

    def route(self, start: int, goal: int) -> list[int]:
        nodes = [start]
        while nodes[-1] != goal:
            nodes.append(int(self.next_hop[nodes[-1], goal]))
        return nodes


# -- the batch of environments -------------------------------------------------------------------------

@dataclass
class StepResult:
    obs: npt.NDArray[np.float32]  # after automatic reset where an episode ended
    reward: FloatArray
    terminated: BoolArray
    truncated: BoolArray
    final_obs: npt.NDArray[np.float32]  # the last observation of each env (before any reset)
    episodes: dict[int, EpisodeMetrics] = field(default_factory=dict)  # the episodes that ended this step


class NavBatch:
    """N independent episodes stepped together; an episode that ends is reset at once (its last
    observation in `StepResult.final_obs`). Deterministic for a given (config, n, seed)."""

    def __init__(self, config: NavEnvConfig, n: int = 1, seed: int | None = None,
                 vehicle: VehicleSpec | None = None) -> None:
        self.config = config
        self.n = n
        self.vehicle = vehicle or load_vehicle()
        self.act: ActionLimits = action_limits(config.variant, self.vehicle.limits)
        self.world = _World.from_layout(load_layout_by_name(config.layout))
        c = self.vehicle.chassis
        self.half_m = np.array([c.length_m / 2, c.width_m / 2])
        self.beam_angles = np.asarray(self.vehicle.scanner.beam_angles_rad())
        self.max_peds = max(config.pedestrians[1], 1)
        self.max_peers = max(config.peer_agvs[1], 1)
        self.rng = np.random.default_rng(seed)
        z3 = np.zeros((n, 3))
        self.pose, self.vel, self.acc = z3.copy(), z3.copy(), z3.copy()  # vel and acc in the body frame
        self.queue = np.zeros((n, max(config.actuation_delay_steps, 0) + 1, 3))  # commanded twists in flight
        self.prev_cmd = z3.copy()
        self.route = np.zeros((n, config.route_hops[1] + 1), dtype=np.int64)
        self.route_len = np.ones(n, dtype=np.int64)
        self.route_idx = np.ones(n, dtype=np.int64)
        self.prev_dist = np.zeros(n)
        self.noise_m = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self.ret, self.path_m, self.energy, self.smooth = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        p, a = self.max_peds, self.max_peers
        self.ped_pos, self.ped_vel = np.zeros((n, p, 2)), np.zeros((n, p, 2))
        self.ped_offset, self.ped_speed = np.zeros((n, p, 2)), np.ones((n, p))
        self.ped_target, self.ped_prev = np.zeros((n, p), dtype=np.int64), np.zeros((n, p), dtype=np.int64)
        self.ped_active = np.zeros((n, p), dtype=bool)
        self.peer_pos, self.peer_yaw = np.zeros((n, a, 2)), np.zeros((n, a))
        self.peer_target, self.peer_prev = np.zeros((n, a), dtype=np.int64), np.zeros((n, a), dtype=np.int64)
        self.peer_speed, self.peer_blocked_s = np.zeros((n, a)), np.zeros((n, a))
        self.peer_active = np.zeros((n, a), dtype=bool)

    # -- episodes --

    def reset_all(self) -> npt.NDArray[np.float32]:
        for i in range(self.n):
            self._reset_one(i)
        return self.observe()

    def _reset_one(self, i: int) -> None:
        cfg, w, rng = self.config, self.world, self.rng
        m = len(w.node_xy)
        for _ in range(100):
            start = int(rng.integers(m))
            lo, hi = cfg.route_hops
            candidates = np.flatnonzero((w.hops[start] >= lo) & (w.hops[start] <= hi))
            if len(candidates) == 0:
                continue
            goal = int(rng.choice(candidates))
            xy = w.node_xy[start] + rng.uniform(-0.1, 0.1, 2)
            if cfg.variant == "differential":
                yaw = rng.uniform(-math.pi, math.pi)
            else:
                yaw = w.node_theta[start] + rng.uniform(-0.5, 0.5)
            if not self._collides_static(xy[None], np.array([yaw]))[0]:
                break
        route = w.route(start, goal)
        self.route[i, :len(route)] = route
        self.route_len[i] = len(route)
        self.route_idx[i] = 1
        self.pose[i] = (xy[0], xy[1], _wrap(yaw))
        self.vel[i] = self.acc[i] = self.prev_cmd[i] = 0.0
        self.queue[i] = 0.0
        self.prev_dist[i] = float(np.hypot(*(w.node_xy[route[1]] - xy)))
        self.noise_m[i] = rng.uniform(*cfg.scanner_noise_m)
        self.steps[i] = 0
        self.ret[i] = self.path_m[i] = self.energy[i] = self.smooth[i] = 0.0
        # people and peers start on nodes away from the vehicle, heading for a neighbouring node
        far = np.flatnonzero(np.hypot(*(w.node_xy - xy).T) > cfg.spawn_clearance_m)
        far = far if len(far) else np.arange(m)
        n_ped = int(rng.integers(cfg.pedestrians[0], cfg.pedestrians[1] + 1))
        self.ped_active[i] = np.arange(self.max_peds) < n_ped
        starts = rng.choice(far, self.max_peds)
        self.ped_prev[i] = starts
        self.ped_target[i] = self._random_neighbour(starts, starts)
        off = cfg.pedestrian_lane_offset_m
        self.ped_offset[i] = rng.uniform(-off, off, (self.max_peds, 2))
        frac = rng.uniform(0, 1, (self.max_peds, 1))  # somewhere along the first lane, unless that is near the vehicle
        pos = w.node_xy[starts] * (1 - frac) + w.node_xy[self.ped_target[i]] * frac + self.ped_offset[i]
        near = np.hypot(*(pos - xy).T) < cfg.spawn_clearance_m
        self.ped_pos[i] = np.where(near[:, None], w.node_xy[starts] + self.ped_offset[i], pos)
        lo_s, hi_s = cfg.pedestrian_speed_range_m_s
        self.ped_speed[i] = np.clip(rng.normal(cfg.pedestrian_speed_mean_m_s, cfg.pedestrian_speed_std_m_s,
                                               self.max_peds), lo_s, hi_s)
        self.ped_vel[i] = 0.0
        n_peer = int(rng.integers(cfg.peer_agvs[0], cfg.peer_agvs[1] + 1))
        self.peer_active[i] = np.arange(self.max_peers) < n_peer
        starts = rng.choice(far, self.max_peers, replace=len(far) < self.max_peers)
        self.peer_prev[i] = starts
        self.peer_target[i] = self._random_neighbour(starts, starts)
        self.peer_pos[i] = w.node_xy[starts]
        self.peer_yaw[i] = w.node_theta[starts]
        self.peer_speed[i] = rng.uniform(*cfg.peer_speed_m_s, self.max_peers)
        self.peer_blocked_s[i] = 0.0

    def _random_neighbour(self, node: IntArray, avoid: IntArray) -> IntArray:
        """A random neighbour of each node, other than `avoid` where the node has another one."""
        deg = self.world.degree[node]
        pick = self.world.neighbours[node, (self.rng.uniform(0, 1, node.shape) * deg).astype(np.int64)]
        again = (pick == avoid) & (deg > 1)
        if again.any():
            alt = self.world.neighbours[node, (self.rng.uniform(0, 1, node.shape) * deg).astype(np.int64)]
            pick = np.where(again, alt, pick)  # a second draw; a rare repeat back is a pedestrian turning round
        return pick

    # -- one control step --

    def goal_xy(self) -> FloatArray:
        return self.world.node_xy[self.route[np.arange(self.n), self.route_idx]]

    def final_goal_xy(self) -> FloatArray:
        return self.world.node_xy[self.route[np.arange(self.n), self.route_len - 1]]

    def step(self, action_unit: FloatArray) -> StepResult:
        """Advance every episode by one control step with unit actions (N, act_dim)."""
        cmd = scale_action(np.asarray(action_unit, dtype=np.float64).reshape(self.n, self.act.act_dim), self.act)
        return self.step_twist(cmd)

    def step_twist(self, cmd: FloatArray, reward_extra: FloatArray | None = None) -> StepResult:
        """Advance with commanded body twists (N, 3) (vx m/s, vy m/s, yaw rate rad/s): the entry point of a
        controller that is not a unit-action policy (DWA, the route follower). The twist is not clipped
        to the variant's limits here beyond the vehicle's own. `reward_extra` (N,) is added to this step's
        reward (a subclass's own term, such as the residual's cost)."""
        cfg = self.config
        lim = self.vehicle.limits
        cmd = np.asarray(cmd, dtype=np.float64).reshape(self.n, 3)
        self.queue = np.concatenate([self.queue[:, 1:], cmd[:, None, :]], axis=1)
        target = self.queue[:, 0].copy()  # what the drives see after the delay
        target[:, 0:2] = np.clip(target[:, 0:2], -lim.max_speed_m_s, lim.max_speed_m_s)
        target[:, 2] = np.clip(target[:, 2], -lim.max_yaw_rate_rad_s, lim.max_yaw_rate_rad_s)
        dt = cfg.dt_s / cfg.substeps
        start_xy = self.pose[:, 0:2].copy()
        a_max = np.array([lim.max_accel_m_s2, lim.max_accel_m_s2, lim.max_yaw_accel_rad_s2])
        j_max = np.array([lim.max_jerk_m_s3, lim.max_jerk_m_s3, lim.max_yaw_jerk_rad_s3])
        for _ in range(cfg.substeps):
            self._track(target, a_max, j_max, dt)
            c, s = np.cos(self.pose[:, 2]), np.sin(self.pose[:, 2])
            self.pose[:, 0] += (c * self.vel[:, 0] - s * self.vel[:, 1]) * dt
            self.pose[:, 1] += (s * self.vel[:, 0] + c * self.vel[:, 1]) * dt
            self.pose[:, 2] = _wrap(self.pose[:, 2] + self.vel[:, 2] * dt)
            self._move_crowd(dt)
        self.steps += 1
        self.path_m += np.hypot(*(self.pose[:, 0:2] - start_xy).T)

        collided = self.collisions()
        idx = np.arange(self.n)
        d = np.hypot(*(self.goal_xy() - self.pose[:, 0:2]).T)
        final = self.route_idx == self.route_len - 1
        success = final & (d < cfg.goal_tolerance_m) & ~collided
        dv = np.abs(cmd - self.prev_cmd).sum(-1)
        effort = (cmd[:, 0:2] ** 2).sum(-1) + cmd[:, 2] ** 2
        reward = cfg.k_progress * (self.prev_dist - d) - cfg.k_energy * effort - cfg.k_smooth * dv - cfg.k_time
        if reward_extra is not None:
            reward = reward + np.asarray(reward_extra, dtype=np.float64)
        reward = reward + np.where(success, cfg.reward_goal, 0.0) + np.where(collided, cfg.reward_collision, 0.0)
        self.energy += effort
        self.smooth += dv
        self.prev_cmd = cmd
        # an intermediate route node passed: the next one becomes the goal
        passed = ~final & (d < cfg.waypoint_tolerance_m)
        self.route_idx = np.where(passed, self.route_idx + 1, self.route_idx)
        new_goal = self.goal_xy() - self.pose[:, 0:2]
        self.prev_dist = np.where(passed, np.hypot(new_goal[:, 0], new_goal[:, 1]), d).astype(np.float64)
        self.ret += reward
        terminated = success | collided
        truncated = ~terminated & (self.steps >= cfg.max_steps)
        final_obs = self.observe()
        obs = final_obs.copy()
        episodes: dict[int, EpisodeMetrics] = {}
        for i in idx[terminated | truncated]:
            outcome: Outcome = "success" if success[i] else "collision" if collided[i] else "timeout"
            episodes[int(i)] = EpisodeMetrics(outcome, float(self.ret[i]), int(self.steps[i]), float(self.path_m[i]),
                                              float(self.energy[i]), float(self.smooth[i]))
            self._reset_one(int(i))
        if episodes:
            obs[list(episodes)] = self.observe()[list(episodes)]
        return StepResult(obs, reward, terminated, truncated, final_obs, episodes)

    def _track(self, target: FloatArray, a_max: FloatArray, j_max: FloatArray, dt: float) -> None:
        """Jerk-limited velocity tracking per axis: the acceleration that still lets the velocity land
        on the target with the acceleration ramped to zero, reached at the jerk limit."""
        err = target - self.vel
        # braking from acceleration a at jerk j closes a^2 / (2 j) of velocity error
        a_want = np.sign(err) * np.minimum(a_max, np.sqrt(2.0 * j_max * np.abs(err)))
        self.acc += np.clip(a_want - self.acc, -j_max * dt, j_max * dt)
        step = self.acc * dt
        # landing on the target within this substep: stop there (no overshoot, no ringing)
        over = (np.abs(step) >= np.abs(err)) & (np.sign(step) == np.sign(err))
        self.vel = np.where(over, target, self.vel + step)
        self.acc = np.where(over, 0.0, self.acc)

    def _move_crowd(self, dt: float) -> None:
        cfg, w = self.config, self.world
        r = cfg.pedestrian_radius_m
        tgt_xy = w.node_xy[self.ped_target] + self.ped_offset
        e = tgt_xy - self.ped_pos
        dist = np.maximum(np.hypot(e[..., 0], e[..., 1]), 1e-9)
        desired = e / dist[..., None] * self.ped_speed[..., None]
        force = (desired - self.ped_vel) / 0.5  # relaxation time 0.5 s
        # pedestrians repel each other
        diff = self.ped_pos[:, :, None, :] - self.ped_pos[:, None, :, :]
        dd = np.maximum(np.hypot(diff[..., 0], diff[..., 1]), 1e-6)
        mask = self.ped_active[:, :, None] & self.ped_active[:, None, :] & ~np.eye(self.max_peds, dtype=bool)
        mag = np.where(mask, 2.0 * np.exp((2 * r - dd) / 0.3), 0.0)
        force += (mag[..., None] * diff / dd[..., None]).sum(2)
        # and keep clear of the vehicle where it will be (decision 64: the plant's model,
        # firmware_sim/pedestrians.py): its footprint moved on along its velocity to the time of closest
        # approach, at most `pedestrian_agv_anticipation_s` ahead; and of the peers where they are (decision 72)
        c, s = np.cos(self.pose[:, 2]), np.sin(self.pose[:, 2])
        v_agv = np.stack([c * self.vel[:, 0] - s * self.vel[:, 1], s * self.vel[:, 0] + c * self.vel[:, 1]], -1)
        force += self._agv_repulsion(self.pose[:, None, 0:2], v_agv[:, None, :], self.pose[:, None, 2],
                                     np.ones((self.n, 1), dtype=bool))
        force += self.peer_repulsion()
        self.ped_vel += force * dt
        speed = np.hypot(self.ped_vel[..., 0], self.ped_vel[..., 1])
        cap = 1.3 * self.ped_speed
        self.ped_vel *= np.where(speed > cap, cap / np.maximum(speed, 1e-9), 1.0)[..., None]
        self.ped_pos += self.ped_vel * dt
        arrived = dist < 0.5
        if arrived.any():
            nxt = self._random_neighbour(self.ped_target, self.ped_prev)
            self.ped_prev = np.where(arrived, self.ped_target, self.ped_prev)
            self.ped_target = np.where(arrived, nxt, self.ped_target)

        # peers: straight to their next node, stopping while the vehicle stands in their lane ahead
        tgt = w.node_xy[self.peer_target]
        e = tgt - self.peer_pos
        dist = np.hypot(e[..., 0], e[..., 1])
        u = e / np.maximum(dist, 1e-9)[..., None]
        rel = self.pose[:, None, 0:2] - self.peer_pos
        ahead = (rel * u).sum(-1)
        side = np.abs(rel[..., 0] * u[..., 1] - rel[..., 1] * u[..., 0])
        blocked = (ahead > 0) & (ahead < 2.0) & (side < 1.1)
        self.peer_blocked_s = np.where(blocked, self.peer_blocked_s + dt, 0.0)
        v = np.where(blocked, 0.0, self.peer_speed)
        step = np.minimum(v * dt, dist)
        self.peer_pos += u * step[..., None]
        arrived = dist < 0.05
        turn_back = self.peer_blocked_s > 3.0
        if arrived.any() or turn_back.any():
            nxt = self._random_neighbour(self.peer_target, self.peer_prev)
            new_target = np.where(arrived, nxt, np.where(turn_back, self.peer_prev, self.peer_target))
            self.peer_prev = np.where(arrived | turn_back, self.peer_target, self.peer_prev)
            self.peer_target = new_target
            self.peer_yaw = w.node_theta[self.peer_target]
            self.peer_blocked_s = np.where(turn_back, 0.0, self.peer_blocked_s)

    def peer_velocity(self) -> FloatArray:
        """Peers' world velocities (N, A, 2) as they move now: toward their target node unless blocked."""
        e = self.world.node_xy[self.peer_target] - self.peer_pos
        dist = np.hypot(e[..., 0], e[..., 1])
        moving = ~(self.peer_blocked_s > 0.0) & (dist > 0.05) & self.peer_active
        u = e / np.maximum(dist, 1e-9)[..., None]
        return np.asarray(np.where(moving[..., None], u * self.peer_speed[..., None], 0.0))

    def peer_repulsion(self) -> FloatArray:
        """The peers' push on each pedestrian (N, P, 2), from their present footprints (decision 72): the
        peers patrol without braking for people, and a footprint moved on ahead of such a box pushed a person
        in its lane along with it (9-24 m/s^2, nav-env/3) where a person would step aside."""
        return self._agv_repulsion(self.peer_pos, np.zeros_like(self.peer_pos), self.peer_yaw, self.peer_active)

    def _agv_repulsion(self, centre: FloatArray, velocity: FloatArray, yaw: FloatArray,
                       active: BoolArray) -> FloatArray:
        """Sum over boxes (N, K) of A exp(-gap / B) on each pedestrian (N, P, 2), gap to the footprint at the
        time of closest approach along the box's velocity (N, K, 2)."""
        cfg = self.config
        rel = self.ped_pos[:, :, None, :] - centre[:, None, :, :]  # (N, P, K, 2)
        v = velocity[:, None, :, :]
        speed2 = (v * v).sum(-1)
        t = np.clip(np.where(speed2 > 1e-6, (rel * v).sum(-1) / np.maximum(speed2, 1e-12), 0.0), 0.0,
                    cfg.pedestrian_agv_anticipation_s)
        future = centre[:, None, :, :] + t[..., None] * v
        dist, normal = point_box_distance_m(self.ped_pos[:, :, None, :], future, self.half_m, yaw[:, None, :])
        gap = np.maximum(dist - cfg.pedestrian_radius_m, -cfg.pedestrian_radius_m)
        mag = np.where(active[:, None, :], cfg.pedestrian_agv_strength_m_s2 * np.exp(-gap / cfg.pedestrian_agv_range_m),
                       0.0)
        return np.asarray((mag[..., None] * normal).sum(2))

    # -- sensing and contact --

    def _collides_static(self, xy: FloatArray, yaw: FloatArray) -> BoolArray:
        corners = _box_corners(xy, self.half_m, yaw)
        w, h = self.world.size_m
        out = ((corners < 0) | (corners > np.array([w, h]))).any(axis=(-1, -2))
        if len(self.world.box_center):
            hit = boxes_overlap(xy[:, None, :], self.half_m, yaw[:, None], self.world.box_center[None],
                                self.world.box_half[None], self.world.box_yaw[None]).any(-1)
            out = out | hit
        return np.asarray(out)

    def collisions(self) -> BoolArray:
        """Contact of each vehicle with a wall, a shelf or station, a pedestrian or a peer AGV."""
        xy, yaw = self.pose[:, 0:2], self.pose[:, 2]
        hit = self._collides_static(xy, yaw)
        dist, _ = point_box_distance_m(self.ped_pos, xy[:, None, :], self.half_m, yaw[:, None])
        hit |= ((dist < self.config.pedestrian_radius_m) & self.ped_active).any(-1)
        peers = boxes_overlap(xy[:, None, :], self.half_m, yaw[:, None], self.peer_pos, self.half_m, self.peer_yaw)
        return np.asarray(hit | (peers & self.peer_active).any(-1))

    def scan_ranges_m(self) -> FloatArray:
        """(N, 24) ranges from the scanner origin (the chassis centre), NaN without a return."""
        spec = self.vehicle.scanner
        xy, yaw = self.pose[:, 0:2], self.pose[:, 2]
        ang = yaw[:, None] + self.beam_angles[None, :]
        dirs = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
        rng_static = ray_segments_m(xy, dirs, self.world.segments)
        peer_edges = _box_edges(_box_corners(self.peer_pos, np.broadcast_to(self.half_m, self.peer_pos.shape),
                                             self.peer_yaw))
        peer_edges = np.where(self.peer_active[:, :, None, None], peer_edges, 1e6)  # inactive: far away
        rng_peer = ray_segments_m(xy, dirs, peer_edges.reshape(self.n, -1, 4))
        rng_ped = ray_circles_m(xy, dirs, self.ped_pos, self.config.pedestrian_radius_m, self.ped_active)
        r = np.minimum(np.minimum(rng_static, rng_peer), rng_ped)
        r = r + self.rng.standard_normal(r.shape) * self.noise_m[:, None]
        return np.where(r > spec.range_max_m, np.nan, r)

    def observe(self) -> npt.NDArray[np.float32]:
        return build_observations(self.scan_ranges_m(), self.pose, self.vel, self.goal_xy(), self.prev_cmd,
                                  self.vehicle.scanner, self.act)


def _wrap(a: Any) -> Any:
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


# -- Gymnasium faces ----------------------------------------------------------------------------------------

def _spaces(act: ActionLimits) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    obs = gym.spaces.Box(low=-1.0, high=1.0, shape=(act.obs_dim,), dtype=np.float32)
    action = gym.spaces.Box(low=-1.0, high=1.0, shape=(act.act_dim,), dtype=np.float32)
    return obs, action


class NavEnv(gym.Env[npt.NDArray[np.float32], npt.NDArray[np.float32]]):
    """One episode at a time (the Gymnasium single-env API). info at the end of an episode carries
    "episode": EpisodeMetrics."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 (gymnasium's own attribute)

    def __init__(self, config: NavEnvConfig | None = None) -> None:
        self.config = config or NavEnvConfig()
        self._batch = NavBatch(self.config, 1)
        self.observation_space, self.action_space = _spaces(self._batch.act)

    @property
    def batch(self) -> NavBatch:
        return self._batch

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[
            npt.NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self._batch.rng = np.random.default_rng(seed)
        return self._batch.reset_all()[0], {}

    def step(self, action: npt.NDArray[np.float32]) -> tuple[npt.NDArray[np.float32], float, bool, bool,
                                                            dict[str, Any]]:
        res = self._batch.step(np.asarray(action, dtype=np.float64)[None])
        info: dict[str, Any] = {}
        if 0 in res.episodes:
            info["episode"] = res.episodes[0]
        # the batch has reset itself already; the Gymnasium contract wants the last observation here
        return res.final_obs[0], float(res.reward[0]), bool(res.terminated[0]), bool(res.truncated[0]), info


class NavVecEnv(gym.vector.VectorEnv[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[Any]]):
    """N episodes in one numpy batch, same-step autoreset: where an episode ended the returned
    observation is the next episode's first, info["final_obs"][i] the last one (mask
    info["_final_obs"]) and info["episodes"] maps env index -> EpisodeMetrics."""

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.SAME_STEP}  # noqa: RUF012

    def __init__(self, config: NavEnvConfig | None = None, num_envs: int = 8, seed: int | None = None,
                 vehicle: VehicleSpec | None = None, batch: NavBatch | None = None) -> None:
        """`batch`, when given, is stepped instead of a new `NavBatch` (learning.follower_controller.
        ResidualBatch: the hybrid); config, num_envs, seed and vehicle are then its own."""
        self.batch = batch if batch is not None else NavBatch(config or NavEnvConfig(), num_envs, seed, vehicle)
        self.config = self.batch.config
        self.num_envs = self.batch.n
        self.single_observation_space, self.single_action_space = _spaces(self.batch.act)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None) -> tuple[
            npt.NDArray[np.float32], dict[str, Any]]:
        if isinstance(seed, int):
            self.batch.rng = np.random.default_rng(seed)
        return self.batch.reset_all(), {}

    def step(self, actions: npt.NDArray[np.float32]) -> tuple[npt.NDArray[np.float32], npt.NDArray[Any],
                                                              npt.NDArray[Any], npt.NDArray[Any], dict[str, Any]]:
        res = self.batch.step(np.asarray(actions, dtype=np.float64))
        done = res.terminated | res.truncated
        info: dict[str, Any] = {"final_obs": res.final_obs, "_final_obs": done, "episodes": res.episodes}
        return res.obs, res.reward, res.terminated, res.truncated, info


def with_layout(config: NavEnvConfig, layout: str) -> NavEnvConfig:
    return replace(config, layout=layout)
