"""The plain route follower with stop-on-obstacle over a `NavBatch` (issue 5's baseline), and the hybrid's
base controller: `learning.train_nav` adds a learned residual to its twist, then the predictive guard and the
stop layer act (`hybrid_command`, the one pipeline of `ResidualBatch` in training and `HybridController` in
evaluation, as onboard/nav_node.py runs it; decisions 60, 64, 68).

Route law: onboard/route_follower.py's law (decision 36), re-implemented vectorised over the batch. Its
pieces are not separable: `RouteFollower` is one stateful object per vehicle around a ruckig progress
profile, so a batch of 100 would make 100 ruckig plans per step. The same documented law here:

    v = v_s t - k_e e n          (world frame, |v| <= max_speed_m_s)

t the unit tangent of the route leg (previous route node -> the goal node the batch observes), e the
signed cross-track error (left positive) off that leg, n the leg's left normal, k_e = 2/s. v_s is the
follower's speed envelope min(v_max, sqrt(2 a d)) with a = `FollowerParams.stop_decel_m_s2` (0.4) and d
the remaining route length shortened by one motion-layer lag (dt + a_max / 2 j, the follower's
`lead_s`, plus the batch's actuation delay), and, ahead of an interior node that turns, the corner
speed sqrt(a L/2 / tan(turn/2)) (L the follower's 0.4 m lookahead) braked into the same way. Where
ruckig smooths v_s onboard, the batch's own jerk-limited tracker does it here. The heading is the
follower's P law toward the final route node's orientation (yaw rate = heading_gain x error, on the
heading predicted one motion-layer lag on): a Mecanum vehicle need not turn to follow the route, and a
vehicle left askew by the episode's start (up to 0.5 rad) would sweep a wider lane between the shelves.

Stop layer (like onboard/protective_field.py's protective field, vectorised and without the warning field):
the lane the footprint grown by the safety margin sweeps along the direction of travel, as long as the
stopping distance v T + v^2 / (2 a) at the present speed (standing: at the start speed, min(|commanded|,
warning_speed_m_s)), raised by what the speed still gains while accelerating. A scan return in it commands a
zero twist, and it stays stopped until the lane has been clear for restart_delay_s. a is min(safety
stop_decel, the vehicle's max_accel) and T the reaction time plus the batch's delay and tracker lag: the
batch's dynamics brake no harder than max_accel (its tracker has no separate protective ramp), so the field
must be sized for that.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from interfaces.vehicle import VehicleSpec
from learning.nav_env import NavBatch, NavEnvConfig, StepResult
from onboard.nav_guard import GuardConfig, NavGuard, ScanTracker
from onboard.nav_policy import BEAM_COUNT, build_observations, build_residual_observations, residual_twist
from onboard.route_follower import FollowerParams
from onboard.static_map import StaticMap

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
# The guard's pieces live onboard (onboard/nav_guard.py); GuardConfig and ScanTracker are re-exported here.
__all__ = ["FollowerConfig", "FollowerController", "GuardConfig", "HybridController", "PredictiveGuard",
           "ResidualBatch", "ScanTracker", "hybrid_command", "ranges_from_observations"]
DEFAULT_GUARD = GuardConfig()  # frozen: one default shared safely


@dataclass(frozen=True)
class FollowerConfig:
    params: FollowerParams = field(default_factory=FollowerParams)  # onboard's gains, lookahead and deceleration
    stop_on_obstacle: bool = True  # False: the route law alone (what the residual is added to)


def _wrap(a: FloatArray) -> FloatArray:
    return np.asarray((a + math.pi) % (2 * math.pi) - math.pi)


class FollowerController:
    """`controller(batch) -> twists (n, 3)` (vx, vy m/s, yaw rate rad/s in the body frame), for
    `learning.train_nav.evaluate_controller`. A `NavEnvConfig` is accepted in place of the
    `FollowerConfig` (everything environment-side is read from the batch at each call). State per
    environment (the restart timer) is reset where the batch's episode is at step 0."""

    def __init__(self, config: FollowerConfig | NavEnvConfig | None = None) -> None:
        self.config = config if isinstance(config, FollowerConfig) else FollowerConfig()
        self._clear_s: FloatArray | None = None  # how long the lane has been clear since a stop
        self.allow_retreat = False  # True: a return inside the margin stops only motion toward it (decision 64)
        self._stopped: BoolArray | None = None

    def __call__(self, batch: NavBatch) -> FloatArray:
        twist = self.route_twist(batch)
        if not self.config.stop_on_obstacle:
            return twist
        return self.stop_layer(batch, twist, batch.scan_ranges_m())

    def _sync(self, batch: NavBatch) -> None:
        fresh = batch.steps == 0
        if self._clear_s is None or self._stopped is None or self._clear_s.shape != (batch.n,):
            self._clear_s = np.zeros(batch.n)
            self._stopped = np.zeros(batch.n, dtype=bool)
            return
        self._clear_s = np.where(fresh, 0.0, self._clear_s)
        self._stopped = np.where(fresh, False, self._stopped)

    def route_twist(self, batch: NavBatch) -> FloatArray:
        """The route law's body twist for every environment (no obstacle check)."""
        self._sync(batch)
        p = self.config.params
        lim = batch.vehicle.limits
        w = batch.world
        idx = np.arange(batch.n)
        goal_i = batch.route[idx, batch.route_idx]
        prev_i = batch.route[idx, batch.route_idx - 1]
        goal, prev = w.node_xy[goal_i], w.node_xy[prev_i]
        xy = batch.pose[:, 0:2]
        leg = goal - prev
        leg_len = np.maximum(np.hypot(leg[:, 0], leg[:, 1]), 1e-9)
        t = leg / leg_len[:, None]
        n = np.stack([-t[:, 1], t[:, 0]], axis=-1)
        rel = xy - prev
        e = (rel * n).sum(-1)  # cross-track error, left positive
        to_node = np.maximum(leg_len - (rel * t).sum(-1), 0.0)  # along the leg to the goal node
        # remaining route beyond the goal node, and the turn at it (interior nodes only)
        after = np.zeros(batch.n)
        corner_speed = np.full(batch.n, np.inf)
        for k in range(batch.route.shape[1] - 1):
            later = (k >= batch.route_idx) & (k + 1 < batch.route_len)
            a_xy, b_xy = w.node_xy[batch.route[:, k]], w.node_xy[batch.route[:, k + 1]]
            seg = np.hypot(*(b_xy - a_xy).T)
            after += np.where(later, seg, 0.0)
            at_goal = later & (k == batch.route_idx)
            if at_goal.any():
                nxt = (b_xy - a_xy) / np.maximum(seg, 1e-9)[:, None]
                cos_turn = np.clip((nxt * t).sum(-1), -1.0, 1.0)
                tan_half = np.tan(np.arccos(cos_turn) / 2.0)
                v_corner = np.sqrt(p.stop_decel_m_s2 * (p.lookahead_m / 2.0) / np.maximum(tan_half, 1e-9))
                corner_speed = np.where(at_goal & (tan_half > 1e-6), v_corner, corner_speed)
        lead_s = (batch.config.actuation_delay_steps + 1) * batch.config.dt_s + lim.max_accel_m_s2 / (
            2.0 * lim.max_jerk_m_s3)
        speed_now = np.hypot(batch.vel[:, 0], batch.vel[:, 1])
        slack = speed_now * lead_s  # distance covered before a new command takes hold
        v_goal = np.sqrt(2.0 * p.stop_decel_m_s2 * np.maximum(to_node + after - slack, 0.0))
        v_turn = np.sqrt(corner_speed**2 + 2.0 * p.stop_decel_m_s2 * np.maximum(to_node - slack, 0.0))
        v_s = np.minimum(np.minimum(lim.max_speed_m_s, v_goal), v_turn)
        v_world = v_s[:, None] * t - p.cross_track_gain * e[:, None] * n
        speed = np.hypot(v_world[:, 0], v_world[:, 1])
        v_world *= np.where(speed > lim.max_speed_m_s, lim.max_speed_m_s / np.maximum(speed, 1e-12), 1.0)[:, None]
        yaw = batch.pose[:, 2]
        c, s = np.cos(yaw), np.sin(yaw)
        twist = np.zeros((batch.n, 3))
        twist[:, 0] = c * v_world[:, 0] + s * v_world[:, 1]
        twist[:, 1] = -s * v_world[:, 0] + c * v_world[:, 1]
        final = batch.route[idx, batch.route_len - 1]
        yaw_ahead = yaw + batch.vel[:, 2] * (lead_s + lim.max_yaw_accel_rad_s2 / (2.0 * lim.max_yaw_jerk_rad_s3))
        twist[:, 2] = np.clip(p.heading_gain * _wrap(w.node_theta[final] - yaw_ahead), -lim.max_yaw_rate_rad_s,
                              lim.max_yaw_rate_rad_s)
        return twist

    def lane_blocked(self, batch: NavBatch, twist: FloatArray, ranges_m: FloatArray) -> BoolArray:
        """Whether a return lies in the protective lane of each environment for the commanded twist."""
        safety, lim = batch.vehicle.safety, batch.vehicle.limits
        decel = min(safety.stop_decel_m_s2, lim.max_accel_m_s2)
        reaction_s = safety.reaction_time_s + batch.config.actuation_delay_steps * batch.config.dt_s + (
            lim.max_accel_m_s2 / (2.0 * lim.max_jerk_m_s3))
        speed_now = np.hypot(batch.vel[:, 0], batch.vel[:, 1])
        cmd_speed = np.hypot(twist[:, 0], twist[:, 1])
        moving = speed_now >= 0.05
        # direction of travel: the present velocity when moving (Mecanum: any direction), else the command
        ux = np.where(moving, batch.vel[:, 0] / np.maximum(speed_now, 1e-9), twist[:, 0] / np.maximum(cmd_speed, 1e-9))
        uy = np.where(moving, batch.vel[:, 1] / np.maximum(speed_now, 1e-9), twist[:, 1] / np.maximum(cmd_speed, 1e-9))
        v = np.where(moving, speed_now, np.minimum(cmd_speed, safety.warning_speed_m_s))
        # still accelerating: the speed goes on rising through the delay and the jerk ramp down (a / j)
        accel_along = np.maximum(batch.acc[:, 0] * ux + batch.acc[:, 1] * uy, 0.0)
        v = v + accel_along * (batch.config.actuation_delay_steps * batch.config.dt_s + lim.max_accel_m_s2 / (
            lim.max_jerk_m_s3))
        stop_m = v * reaction_s + v * v / (2.0 * decel)
        hx, hy = batch.half_m
        m = safety.protective_margin_m
        r = np.asarray(ranges_m, dtype=np.float64)
        hit = np.isfinite(r)
        rr = np.where(hit, r, 0.0)
        px, py = rr * np.cos(batch.beam_angles)[None, :], rr * np.sin(batch.beam_angles)[None, :]
        along = px * ux[:, None] + py * uy[:, None]
        lateral = np.abs(-px * uy[:, None] + py * ux[:, None])
        front = (hx * np.abs(ux) + hy * np.abs(uy) + m)[:, None]
        side = (hx * np.abs(uy) + hy * np.abs(ux) + m)[:, None]
        in_lane = hit & (along > 0.0) & (along - front <= stop_m[:, None]) & (lateral <= side)
        in_box = hit & (np.abs(px) < hx + m) & (np.abs(py) < hy + m)  # something already inside the margin
        if self.allow_retreat:  # the hybrid's guard: moving away from what is inside the margin is let through
            in_box &= along > 0.0
        wants_to_move = (cmd_speed >= 0.05) | moving
        return np.asarray(wants_to_move & (in_lane.any(-1) | in_box.any(-1)))

    def stop_layer(self, batch: NavBatch, twist: FloatArray, ranges_m: FloatArray) -> FloatArray:
        """`twist` where the lane is clear; zero from a return in it until restart_delay_s clear. The
        supervisor's field on top of any twist: the follower's and the hybrid's (follower + residual)."""
        self._sync(batch)
        assert self._stopped is not None and self._clear_s is not None
        blocked = self.lane_blocked(batch, twist, ranges_m)
        dt = batch.config.dt_s
        self._clear_s = np.where(blocked, 0.0, self._clear_s + dt)
        self._stopped = blocked | (self._stopped & (self._clear_s < batch.vehicle.safety.restart_delay_s - 1e-9))
        return np.where(self._stopped[:, None], 0.0, twist)

    @property
    def stopped(self) -> BoolArray:
        """Where the last `stop_layer` call held the vehicle."""
        return np.zeros(0, dtype=bool) if self._stopped is None else self._stopped.copy()


def ranges_from_observations(obs: npt.NDArray[np.float32], range_max_m: float) -> FloatArray:
    """The scan inside observations (N, >= 24) back in metres, NaN without a return (1.0): what the hybrid
    acts on, in training as in `learning.eval_nav` (the same arithmetic as its function of this name)."""
    scaled = np.asarray(obs[:, :BEAM_COUNT], dtype=np.float64)
    return np.asarray(np.where(scaled >= 1.0, np.nan, scaled * range_max_m))


def hybrid_command(batch: NavBatch, follower: FollowerController, guard: PredictiveGuard | None,
                   base_twist: FloatArray, action_unit: FloatArray, ranges_m: FloatArray) -> FloatArray:
    """The hybrid's twists (N, 3) as onboard (onboard/nav_node.py): the follower's route twist plus the
    residual (`residual_twist`), then the predictive guard (None: none), then the follower's stop layer.
    One function for the training batch (`ResidualBatch`) and the evaluated controller (`HybridController`)."""
    twist = residual_twist(base_twist, np.asarray(action_unit, dtype=np.float64).reshape(batch.n, 3), batch.act)
    if guard is not None:
        twist = guard(batch, twist, ranges_m, lambda tw: follower.lane_blocked(batch, tw, ranges_m))
    return follower.stop_layer(batch, twist, ranges_m)


class ResidualBatch(NavBatch):
    """The hybrid as a training environment (residual policy learning, decisions 60 and 64): observations are
    the residual variant's 35 floats (the 32 of `NavBatch` plus the follower's route twist); a unit action is
    the residual, added to that twist (`onboard.nav_policy.residual_twist`), then the predictive guard
    (`guard`, default `GuardConfig()`; None: without it, the hybrid before decision 64) and the follower's
    stop layer act on the sum, as onboard: the residual cannot override either (`hybrid_command`). The guard
    and the stop layer read the scan inside the observation the policy saw (`ranges_from_observations`), as
    `learning.eval_nav`'s hybrid does, so that an evaluation on this batch is that table's hybrid row."""

    def __init__(self, config: NavEnvConfig, n: int = 1, seed: int | None = None,
                 vehicle: VehicleSpec | None = None, follower: FollowerConfig | None = None, *,
                 guard: GuardConfig | None = DEFAULT_GUARD) -> None:
        super().__init__(config, n, seed, vehicle)
        self.follower = FollowerController(replace(follower or FollowerConfig(), stop_on_obstacle=True))
        self.guard = PredictiveGuard(guard) if guard is not None else None
        self.follower.allow_retreat = guard is not None and guard.allow_retreat
        self._ranges_m = np.full((n, BEAM_COUNT), np.nan)
        self._base = np.zeros((n, 3))

    @property
    def last_ranges_m(self) -> FloatArray:
        """The scan of the last observation (N, 24), NaN without a return: what the guard and stop layer read."""
        return self._ranges_m.copy()

    @property
    def base_twist(self) -> FloatArray:
        """The follower's route twist at the last observation."""
        return self._base.copy()

    def observe(self) -> npt.NDArray[np.float32]:
        obs = build_observations(self.scan_ranges_m(), self.pose, self.vel, self.goal_xy(), self.prev_cmd,
                                 self.vehicle.scanner, self.act)
        self._ranges_m = ranges_from_observations(obs, self.vehicle.scanner.range_max_m)
        self._base = self.follower.route_twist(self)
        return build_residual_observations(obs, self._base, self.act)

    def reset_all(self) -> npt.NDArray[np.float32]:
        return self._keep_scan(super().reset_all())

    def _keep_scan(self, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        # NavBatch.step_twist observes twice where an episode ended (final, then the next episode's first):
        # the scan kept is the one in the observation returned, which the policy acts on next
        self._ranges_m = ranges_from_observations(obs, self.vehicle.scanner.range_max_m)
        return obs

    def hybrid_twist(self, action_unit: FloatArray) -> FloatArray:
        """Follower + residual, the guard, then the stop layer, from the last observation's scan and base twist."""
        return hybrid_command(self, self.follower, self.guard, self._base, action_unit, self._ranges_m)

    def step(self, action_unit: FloatArray) -> StepResult:
        a = np.asarray(action_unit, dtype=np.float64).reshape(self.n, 3)
        twist = self.hybrid_twist(a)
        cfg = self.config  # decision 76's terms (at 0, adding them leaves nav-env/4's reward bit for bit)
        res = self.step_twist(twist, -(cfg.k_residual * (a**2).sum(-1) + cfg.k_hold * self.follower.stopped))
        self._keep_scan(res.obs)
        return res


class PredictiveGuard:
    """The predictive guard (decision 64, `onboard.nav_guard.NavGuard`: the onboard node runs the same code)
    over a `NavBatch`: between the proposed twist (follower + residual) and the stop layer, per vehicle. It
    builds the site's map from the batch's layout, and starts a vehicle's tracks and watchdog afresh with
    each of its episodes."""

    def __init__(self, config: GuardConfig | None = None) -> None:
        self.config = config or GuardConfig()
        self.guard: NavGuard | None = None
        self._layout: object | None = None

    def _sync(self, batch: NavBatch) -> NavGuard:
        if self.guard is None or self.guard.n != batch.n or self._layout is not batch.world.layout:
            old = self.guard
            cfg = batch.config
            self.guard = NavGuard(self.config, StaticMap.from_layout(batch.world.layout), batch.beam_angles,
                                  batch.half_m, batch.vehicle.limits, batch.vehicle.safety, cfg.dt_s,
                                  cfg.actuation_delay_steps * cfg.dt_s, batch.n)
            if old is not None:  # the counters run on over a new layout
                self.guard.evasions, self.guard.warnings, self.guard.backoffs = old.evasions, old.warnings, old.backoffs
            self._layout = batch.world.layout
        self.guard.reset(batch.steps == 0)
        return self.guard

    def __call__(self, batch: NavBatch, proposal: FloatArray, ranges_m: FloatArray,
                 lane_blocked: Callable[[FloatArray], BoolArray] | None = None) -> FloatArray:
        """The guarded twists (N, 3); `lane_blocked` as `NavGuard`'s."""
        guard = self._sync(batch)
        return guard(batch.pose, batch.vel, batch.goal_xy(), batch.final_goal_xy(), proposal, ranges_m, lane_blocked)

    @property
    def evasions(self) -> int:
        return 0 if self.guard is None else self.guard.evasions

    @property
    def warnings(self) -> int:
        return 0 if self.guard is None else self.guard.warnings

    @property
    def backoffs(self) -> int:
        return 0 if self.guard is None else self.guard.backoffs

    @property
    def last_choice(self) -> npt.NDArray[np.int64]:
        return np.zeros(0, dtype=np.int64) if self.guard is None else self.guard.last_choice

    @property
    def last_ttc_s(self) -> FloatArray:
        return np.zeros(0) if self.guard is None else self.guard.last_ttc_s


class HybridController:
    """The hybrid onboard navigation as a `controller(batch) -> twists (n, 3)` for `evaluate_controller`:
    the follower's route twist, plus the residual policy's correction (`policy(obs (n, 35)) -> unit actions
    (n, 3)`, e.g. `onboard.nav_policy.NavPolicy.action`), then the predictive guard (`guard`, decision 64;
    None: without it, as before), under the follower's stop layer."""

    def __init__(self, policy: Callable[[npt.NDArray[np.float32]], FloatArray],
                 config: FollowerConfig | NavEnvConfig | None = None, *,
                 guard: GuardConfig | None = DEFAULT_GUARD) -> None:
        self.policy = policy
        self.follower = FollowerController(config)
        self.guard = PredictiveGuard(guard) if guard is not None else None
        self.follower.allow_retreat = guard is not None and guard.allow_retreat

    def __call__(self, batch: NavBatch) -> FloatArray:
        return self.act(batch)

    def act(self, batch: NavBatch, ranges_m: FloatArray | None = None) -> FloatArray:
        """Twists (n, 3) for the batch's present state; `ranges_m` (n, 24) the scan to use (default: a new
        one from the batch)."""
        ranges = batch.scan_ranges_m() if ranges_m is None else np.asarray(ranges_m, dtype=np.float64)
        obs = build_observations(ranges, batch.pose, batch.vel, batch.goal_xy(), batch.prev_cmd,
                                 batch.vehicle.scanner, batch.act)
        base = self.follower.route_twist(batch)
        action = self.policy(build_residual_observations(obs, base, batch.act))
        return hybrid_command(batch, self.follower, self.guard, base, action, ranges)
