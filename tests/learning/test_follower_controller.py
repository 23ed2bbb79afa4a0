"""learning/follower_controller.py: the route follower with stop-on-obstacle over a NavBatch reaches its
goals on an empty floor, stops short of an obstacle standing on its route, and drives on once it is gone;
the hybrid batch with a zero residual is the follower."""

from __future__ import annotations

import numpy as np

from learning.follower_controller import FollowerConfig, FollowerController, HybridController, ResidualBatch
from learning.nav_env import NavBatch, NavEnvConfig, boxes_overlap, evaluation_config
from learning.train_nav import evaluate_controller
from onboard.nav_policy import RESIDUAL_OBS_DIM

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
    follower, _ = evaluate_controller(FollowerController(), cfg, episodes=20)
    hybrid, _ = evaluate_controller(HybridController(zero), cfg, episodes=20)
    assert hybrid == follower
    # and the training batch's hybrid twist under a zero action is the follower's on the same scan
    batch = ResidualBatch(cfg, 8, seed=5)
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
