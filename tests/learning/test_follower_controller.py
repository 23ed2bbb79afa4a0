"""learning/follower_controller.py: the route follower with stop-on-obstacle over a NavBatch reaches its
goals on an empty floor, stops short of an obstacle standing on its route, and drives on once it is gone;
the hybrid batch with a zero residual is the follower; the hybrid's scan tracker measures a walker's
velocity and leaves the map's structure still; its predictive guard avoids a crossing the follower runs
into, and its watchdog backs off when the route stays blocked."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from learning.follower_controller import (
    FollowerConfig,
    FollowerController,
    GuardConfig,
    HybridController,
    ResidualBatch,
    ScanTracker,
)
from learning.nav_env import NavBatch, NavEnvConfig, boxes_overlap, evaluation_config
from learning.train_nav import evaluate_controller
from onboard.nav_policy import RESIDUAL_OBS_DIM
from onboard.static_map import StaticMap

EMPTY = NavEnvConfig(layout="A", variant="holonomic", pedestrians=(0, 0), peer_agvs=(0, 0),
                     scanner_noise_m=(0.02, 0.02))


def test_reaches_its_goals_on_an_empty_floor() -> None:
    row, episodes = evaluate_controller(FollowerController(EMPTY), EMPTY, episodes=30, seed=1)
    assert row.success_pct == 100.0, [m.outcome for m in episodes]
    # it drives the route, not a detour: well inside the 500-step limit
    assert max(m.steps for m in episodes) < 300


def _one_leg_with_a_parked_peer() -> NavBatch:
    """One vehicle at the start of Layout A's longest lane, a stationary peer AGV 4 m along it."""
    batch = NavBatch(EMPTY, 1, seed=3)
    batch.reset_all()
    w = batch.world
    a, b = max(((e.node_a, e.node_b) for e in w.layout.edges),
               key=lambda e: float(np.hypot(*(w.node_xy[list(w.layout.nodes).index(e[0])]
                                              - w.node_xy[list(w.layout.nodes).index(e[1])]))))
    ids = list(w.layout.nodes)
    ia, ib = ids.index(a), ids.index(b)
    leg = w.node_xy[ib] - w.node_xy[ia]
    length = float(np.hypot(*leg))
    assert length > 6.0
    batch.route[0, :2] = [ia, ib]
    batch.route_len[0], batch.route_idx[0] = 2, 1
    batch.pose[0] = [*w.node_xy[ia], w.node_theta[ia]]
    batch.vel[:], batch.acc[:], batch.queue[:], batch.prev_cmd[:] = 0.0, 0.0, 0.0, 0.0
    batch.prev_dist[0] = length
    batch.peer_active[0] = [True] + [False] * (batch.max_peers - 1)
    batch.peer_pos[0, 0] = w.node_xy[ia] + leg / length * 4.0
    batch.peer_yaw[0, 0] = float(np.arctan2(leg[1], leg[0]))
    batch.peer_speed[0] = 0.0  # parked
    return batch


def test_stops_before_an_obstacle_on_its_route_and_resumes_once_it_is_gone() -> None:
    batch = _one_leg_with_a_parked_peer()
    controller = FollowerController()
    for _ in range(120):  # 12 s: long enough to reach the peer at full speed several times over
        res = batch.step_twist(controller(batch))
        assert not res.episodes, res.episodes  # neither a collision nor an arrival through the peer
    assert np.hypot(*batch.vel[0, 0:2]) < 0.01 and controller.stopped[0]
    gap_m = float(np.hypot(*(batch.peer_pos[0, 0] - batch.pose[0, 0:2])))
    # stopped short of it: the two half lengths (0.8 m) plus at least the 0.15 m margin, not metres back
    assert 0.95 < gap_m < 2.0
    assert not boxes_overlap(batch.pose[0, 0:2], batch.half_m, batch.pose[0, 2], batch.peer_pos[0, 0],
                             batch.half_m, batch.peer_yaw[0, 0])
    batch.peer_active[0] = False  # the peer drives off
    for _ in range(200):
        res = batch.step_twist(controller(batch))
        if res.episodes:
            break
    assert res.episodes and res.episodes[0].outcome == "success"  # within 0.3 m of the far node


def test_hybrid_with_a_zero_residual_is_the_follower() -> None:
    cfg = evaluation_config("A", "residual")
    def zero(obs: np.ndarray) -> np.ndarray:
        assert obs.shape[1] == RESIDUAL_OBS_DIM
        return np.zeros((len(obs), 3))
    follower, f_eps = evaluate_controller(FollowerController(), cfg, episodes=20)
    hybrid, h_eps = evaluate_controller(HybridController(zero, guard=None), cfg, episodes=20)
    # the same episodes, step for step (the speed cap of the sum may round by an ulp)
    assert [(m.outcome, m.steps) for m in h_eps] == [(m.outcome, m.steps) for m in f_eps]
    np.testing.assert_allclose([(m.energy, m.smoothness, m.path_length_m) for m in h_eps],
                               [(m.energy, m.smoothness, m.path_length_m) for m in f_eps], rtol=1e-9)
    assert hybrid.success_pct == follower.success_pct
    # and the unguarded training batch's hybrid twist under a zero action is the follower's on the same scan
    batch = ResidualBatch(cfg, 8, seed=5, guard=None)
    obs = batch.reset_all()
    ctrl = FollowerController(FollowerConfig())
    stops = 0
    for _ in range(80):
        twist = batch.hybrid_twist(np.zeros((8, 3)))
        expected = ctrl.stop_layer(batch, ctrl.route_twist(batch), batch.last_ranges_m)
        np.testing.assert_allclose(twist, expected, rtol=0, atol=1e-12)  # the speed cap may round by an ulp
        # the observation's last slots carry the base twist (the MX-1's limits are 1.0 m/s and 1.0 rad/s)
        np.testing.assert_allclose(obs[:, RESIDUAL_OBS_DIM - 3:], ctrl.route_twist(batch), atol=1e-6)
        stops += int(ctrl.stopped.sum())
        obs = batch.step_twist(twist).obs
    assert stops > 0  # the crowd made the stop layer act at least once


def test_the_residual_cost_is_its_squared_unit_action_and_nothing_else() -> None:
    cfg = evaluation_config("A", "residual")
    costed = replace(cfg, k_residual=0.4)
    action = np.array([[0.5, -0.5, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, -1.0]])
    plain, charged = ResidualBatch(cfg, 3, seed=2), ResidualBatch(costed, 3, seed=2)
    plain.reset_all()
    charged.reset_all()
    for _ in range(5):
        r_plain, r_charged = plain.step(action), charged.step(action)
        # the same episodes step for step: the cost is in the reward only, not in the dynamics
        np.testing.assert_array_equal(r_charged.obs, r_plain.obs)
        np.testing.assert_allclose(r_charged.reward, r_plain.reward - 0.4 * np.array([0.5, 0.0, 2.0]), atol=1e-12)


def test_the_hold_cost_charges_the_steps_the_stop_layer_holds() -> None:
    cfg = evaluation_config("A", "residual")
    plain, charged = ResidualBatch(cfg, 50, seed=3), ResidualBatch(replace(cfg, k_hold=0.5), 50, seed=3)
    plain.reset_all()
    charged.reset_all()
    held = 0
    for _ in range(60):
        r_plain, r_charged = plain.step(np.zeros((50, 3))), charged.step(np.zeros((50, 3)))
        stopped = charged.follower.stopped
        np.testing.assert_allclose(r_charged.reward, r_plain.reward - 0.5 * stopped, atol=1e-12)
        held += int(stopped.sum())
    assert held > 0  # the crowd made the stop layer hold some of them


def _zero(obs: np.ndarray) -> np.ndarray:
    return np.zeros((len(obs), 3))


def test_scan_tracker_measures_a_walker_and_leaves_the_shelves_still() -> None:
    batch = NavBatch(EMPTY, 1, seed=2)
    batch.reset_all()
    smap = StaticMap.from_layout(batch.world.layout)
    tracker = ScanTracker(GuardConfig(), smap, batch.beam_angles)
    # the vehicle stands in an aisle of Layout A; a person 2 m ahead walks across at 1.0 m/s (hand-made scan)
    pose = np.array([*batch.world.node_xy[0], 0.0])
    person = pose[0:2] + np.array([1.5, -0.6])
    velocity = np.array([0.0, 1.0])
    measured = []
    for k in range(12):
        batch.pose[0] = pose
        batch.ped_pos[0, 0], batch.ped_active[0] = person, [True] + [False] * (batch.max_peds - 1)
        batch.noise_m[0] = 0.0
        points, point_vel, moving = tracker.update(batch.scan_ranges_m()[0], pose, 0.1)
        person = person + velocity * 0.1
        assert moving.any() and not moving.all()  # the person's returns move, the shelves' and walls' do not
        assert np.all(point_vel[~moving] == 0.0)
        assert np.all(smap.explained(points[~moving, 0], points[~moving, 1]))
        assert len(tracker.pos) == 1  # one object, one track all along
        if k >= 2:
            measured.append(point_vel[moving].mean(0))
    # one step's centroid difference is quantised by the 15-degree beams (a person at 1.5 m reads 0.3-1.4 m/s),
    # averaged over the walk it is the person's velocity
    np.testing.assert_allclose(np.mean(measured, axis=0), velocity, atol=0.25)
    assert np.max(np.hypot(*np.array(measured).T)) <= GuardConfig().max_track_speed_m_s + 1e-9


def _crossing(lateral_m: float, ahead_m: float) -> NavBatch:
    """Layout D's longest lane from rest; a person blind to vehicles (as the plant's step-in fault) starts
    `lateral_m` to the left of the point `ahead_m` along it and walks straight across at 1.2 m/s."""
    cfg = NavEnvConfig(layout="D", variant="holonomic", pedestrians=(1, 1), peer_agvs=(0, 0),
                       scanner_noise_m=(0.02, 0.02), pedestrian_agv_strength_m_s2=0.0)
    batch = NavBatch(cfg, 1, seed=3)
    batch.reset_all()
    w = batch.world
    ids = list(w.layout.nodes)
    e = max(w.layout.edges, key=lambda e: float(np.hypot(*(w.node_xy[ids.index(e.node_a)]
                                                          - w.node_xy[ids.index(e.node_b)]))))
    ia, ib = ids.index(e.node_a), ids.index(e.node_b)
    leg = w.node_xy[ib] - w.node_xy[ia]
    length = float(np.hypot(*leg))
    t = leg / length
    n = np.array([-t[1], t[0]])
    batch.route[0, :2] = [ia, ib]
    batch.route_len[0], batch.route_idx[0] = 2, 1
    batch.pose[0] = [*w.node_xy[ia], np.arctan2(t[1], t[0])]
    batch.vel[:], batch.acc[:], batch.queue[:], batch.prev_cmd[:] = 0.0, 0.0, 0.0, 0.0
    batch.prev_dist[0] = length
    cross = w.node_xy[ia] + t * ahead_m
    batch.ped_pos[0, 0], batch.ped_vel[0, 0] = cross + n * lateral_m, 0.0
    batch.ped_target[0, 0], batch.ped_speed[0, 0] = ia, 1.2
    batch.ped_offset[0, 0] = cross - n * 4.0 - w.node_xy[ia]  # walking to 4 m right of the lane
    return batch


def _outcome(controller: FollowerController | HybridController, batch: NavBatch) -> str:
    for _ in range(200):
        res = batch.step_twist(controller(batch))
        if res.episodes:
            return res.episodes[0].outcome
    return "running"


def test_the_guard_avoids_a_crossing_the_follower_runs_into() -> None:
    for lateral_m, ahead_m in ((4.0, 3.0), (5.0, 4.0)):
        # the stop layer sees the person only inside its braking distance
        assert _outcome(FollowerController(), _crossing(lateral_m, ahead_m)) == "collision"
        hybrid = HybridController(_zero)
        assert _outcome(hybrid, _crossing(lateral_m, ahead_m)) == "success"
        assert hybrid.guard is not None and hybrid.guard.evasions > 0  # it slowed or stepped aside


def test_watchdog_backs_off_when_the_route_stays_blocked() -> None:
    batch = _one_leg_with_a_parked_peer()  # the peer never leaves
    hybrid = HybridController(_zero)
    for _ in range(150):
        res = batch.step_twist(hybrid(batch))
        assert not res.episodes, res.episodes
    assert hybrid.guard is not None and hybrid.guard.backoffs >= 1
    gap_m = float(np.hypot(*(batch.peer_pos[0, 0] - batch.pose[0, 0:2])))
    assert gap_m > 0.8 + 0.1  # never touched it
