"""learning/nav_env.py: seeded determinism, the Gymnasium API, contact and success on constructed
cases, the scanner against a wall at a known distance, the actuation delay and acceleration limit, and
pedestrians that keep clear of the vehicles."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from learning.nav_env import (
    NavBatch,
    NavEnv,
    NavEnvConfig,
    NavVecEnv,
    boxes_overlap,
    evaluation_config,
    point_box_distance_m,
)

EMPTY = NavEnvConfig(layout="A", pedestrians=(0, 0), peer_agvs=(0, 0), scanner_noise_m=(0.0, 0.0))


def _run(seed: int, steps: int = 520) -> tuple[np.ndarray, np.ndarray, list[str]]:
    batch = NavBatch(NavEnvConfig(), 4, seed)
    obs = [batch.reset_all()]
    rewards, outcomes = [], []
    act = np.random.default_rng(99)
    for _ in range(steps):
        res = batch.step(act.uniform(-1, 1, (4, 3)))
        obs.append(res.obs)
        rewards.append(res.reward)
        outcomes += [m.outcome for m in res.episodes.values()]
    return np.array(obs), np.array(rewards), outcomes


def test_same_seed_same_episodes_other_seed_other_episodes() -> None:
    obs_a, rew_a, out_a = _run(7)
    obs_b, rew_b, out_b = _run(7)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    assert out_a == out_b and out_a  # episodes did end (random actions collide, or time out at 500 steps)
    obs_c, _, _ = _run(8)
    assert not np.array_equal(obs_a, obs_c)


@pytest.mark.parametrize("layout", ["A", "B", "C", "D"])
def test_every_layout_resets_clear_and_observes_in_range(layout: str) -> None:
    batch = NavBatch(evaluation_config(layout, "differential"), 16, seed=1)
    obs = batch.reset_all()
    assert obs.shape == (16, 32)
    assert np.all(np.abs(obs) <= 1.0)
    assert not batch.collisions().any()
    assert batch.ped_active.sum(1).tolist() == [5] * 16 and batch.peer_active.sum(1).tolist() == [3] * 16


def test_gymnasium_api() -> None:
    env = NavEnv(NavEnvConfig(layout="B"))
    check_env(env, skip_render_check=True)
    vec = NavVecEnv(NavEnvConfig(), num_envs=3, seed=0)
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (3, 32)
    obs, reward, terminated, truncated, info = vec.step(np.zeros((3, 3), dtype=np.float32))
    assert reward.shape == terminated.shape == truncated.shape == (3,)
    assert info["final_obs"].shape == (3, 32)


def _placed(x: float, y: float, yaw: float, config: NavEnvConfig = EMPTY) -> NavBatch:
    batch = NavBatch(config, 1, seed=0)
    batch.reset_all()
    batch.pose[0] = (x, y, yaw)
    return batch


def test_contact_with_shelf_wall_pedestrian_and_peer() -> None:
    # shelf S1 of Layout A: centre (3.0, 7.2), 3.0 x 0.8 m; the MX-1 is 0.8 x 0.6 m
    assert _placed(3.0, 7.2 - 0.4 - 0.3 + 0.01, 0.0).collisions()[0]  # its north face 1 cm into the shelf
    assert not _placed(3.0, 7.2 - 0.4 - 0.3 - 0.01, 0.0).collisions()[0]
    assert _placed(0.39, 5.0, 0.0).collisions()[0]  # its rear 1 cm through the west wall
    assert not _placed(0.41, 5.0, 0.0).collisions()[0]
    corner = 0.4 * math.cos(math.pi / 4) + 0.3 * math.sin(math.pi / 4)  # half extent along x at 45 degrees
    assert _placed(corner - 0.01, 5.0, math.pi / 4).collisions()[0]
    batch = _placed(10.0, 5.0, 0.0)
    batch.ped_active[0, 0] = True
    batch.ped_pos[0, 0] = (10.0 + 0.4 + 0.24, 5.0)  # a 0.25 m pedestrian 0.24 m ahead of the bumper
    assert batch.collisions()[0]
    batch.ped_pos[0, 0] = (10.0 + 0.4 + 0.26, 5.0)
    assert not batch.collisions()[0]
    batch.peer_active[0, 0] = True
    batch.peer_pos[0, 0] = (10.0, 5.0 + 0.6 - 0.01)  # a peer side by side, 1 cm overlapping
    batch.peer_yaw[0, 0] = 0.0
    assert batch.collisions()[0]
    batch.peer_pos[0, 0] = (10.0, 5.0 + 0.6 + 0.01)
    assert not batch.collisions()[0]


def test_boxes_overlap_rotated() -> None:
    half = np.array([0.5, 0.5])
    # two unit squares, one turned 45 degrees: its corner reaches 0.707 m from its centre
    assert boxes_overlap(np.array([0.0, 0.0]), half, np.array(0.0), np.array([1.2, 0.0]), half,
                         np.array(math.pi / 4))
    assert not boxes_overlap(np.array([0.0, 0.0]), half, np.array(0.0), np.array([1.25, 0.0]), half,
                             np.array(math.pi / 4))


def test_reaching_the_last_route_node_is_a_success() -> None:
    batch = _placed(10.0, 5.0, 0.0)
    batch.route_idx[0] = batch.route_len[0] - 1
    gx, gy = batch.goal_xy()[0]
    batch.pose[0] = (gx + 0.2, gy, 0.0)
    batch.prev_dist[0] = 0.2
    res = batch.step(np.zeros((1, 3)))
    assert res.terminated[0] and not res.truncated[0]
    assert res.episodes[0].outcome == "success"
    assert res.reward[0] == pytest.approx(100.0)  # standing still: no progress, no effort, no change


def test_driving_into_a_shelf_ends_in_a_collision() -> None:
    batch = _placed(3.0, 7.2 - 0.4 - 0.3 - 0.02, math.pi / 2)  # 2 cm south of S1, facing it
    outcome = None
    for _ in range(20):
        res = batch.step(np.array([[1.0, 0.0, 0.0]]))
        if 0 in res.episodes:
            outcome = res.episodes[0].outcome
            assert res.reward[0] < -99.0
            break
    assert outcome == "collision"


def test_scanner_sees_a_wall_at_its_distance() -> None:
    # at (15, 16) facing east, north of every shelf: the east wall 5 m ahead, the north wall 4 m to the
    # left, the west wall 15 m behind (beyond the 10 m range)
    batch = _placed(15.0, 16.0, 0.0)
    ranges = batch.scan_ranges_m()[0]
    angles = np.asarray(batch.vehicle.scanner.beam_angles_rad())
    ahead = int(np.argmin(np.abs(angles - math.radians(7.6))))  # the beam just left of straight ahead
    assert ranges[ahead] == pytest.approx(5.0 / math.cos(angles[ahead]), abs=1e-9)
    left = int(np.argmin(np.abs(angles - math.pi / 2)))
    assert ranges[left] == pytest.approx(4.0 / math.sin(angles[left]), abs=1e-9)
    assert np.isnan(ranges[0]) and np.isnan(ranges[-1])  # -175 and +175 degrees: nothing within 10 m


def test_one_step_delay_then_acceleration_limit() -> None:
    batch = _placed(10.0, 16.0, 0.0)
    speeds = []
    for _ in range(11):
        batch.step(np.array([[1.0, 0.0, 0.0]]))
        speeds.append(batch.vel[0, 0])
    assert speeds[0] == 0.0  # the command reaches the drives one control step later
    assert 0.0 < speeds[1] < 0.02  # the jerk limit (2 m/s^3) ramps the acceleration up
    accel = np.diff(speeds) / 0.1
    assert np.all(accel <= batch.vehicle.limits.max_accel_m_s2 + 1e-9)
    assert speeds[-1] == pytest.approx(0.45, abs=0.01)  # 0.5 m/s^2 once the ramp is done


def test_progress_is_rewarded() -> None:
    batch = _placed(10.0, 12.9, 0.0)  # on Layout A's central lane, 2.9 m north of the staging node ST
    ids = list(batch.world.layout.nodes)
    batch.route[0, :2] = [ids.index("C3"), ids.index("ST")]
    batch.route_len[0], batch.route_idx[0] = 2, 1
    np.testing.assert_allclose(batch.goal_xy()[0], (10.0, 10.0))
    batch.prev_dist[0] = 3.0  # as if it had been 3.0 m away one step ago
    res = batch.step(np.zeros((1, 3)))
    assert not res.terminated[0]
    assert res.reward[0] == pytest.approx(2.0 * (3.0 - 2.9), abs=1e-9)  # k_p (d_prev - d), standing still


def test_the_time_term_charges_every_step_and_defaults_to_none() -> None:
    assert NavEnvConfig().k_time == 0.0 and NavEnvConfig().k_residual == 0.0  # nav-env/4's reward as it was
    timed = replace(EMPTY, k_time=0.3)
    plain, charged = _placed(10.0, 12.9, 0.0), _placed(10.0, 12.9, 0.0, timed)
    for _ in range(3):
        r_plain = plain.step(np.zeros((1, 3))).reward[0]
        r_charged = charged.step(np.zeros((1, 3))).reward[0]
        assert r_charged == pytest.approx(r_plain - 0.3, abs=1e-12)  # standing still is no longer free
    assert charged.ret[0] == pytest.approx(plain.ret[0] - 0.9, abs=1e-12)  # and the episode's return says so


def _walker_toward_vehicle(strength_m_s2: float, vehicle_speed_m_s: float) -> float:
    """The closest a person heading for the node a vehicle stands on (or drives through, at
    `vehicle_speed_m_s` toward the person) comes to its footprint, centre to box, over 5 s."""
    cfg = NavEnvConfig(layout="D", pedestrians=(1, 1), peer_agvs=(0, 0), pedestrian_agv_strength_m_s2=strength_m_s2)
    batch = NavBatch(cfg, 1, seed=1)
    batch.reset_all()
    w = batch.world
    node, nb = 0, int(w.neighbours[0, 0])
    toward = w.node_xy[nb] - w.node_xy[node]
    batch.pose[0] = [*w.node_xy[node], math.atan2(toward[1], toward[0])]
    batch.vel[:], batch.acc[:] = 0.0, 0.0
    batch.vel[0, 0] = vehicle_speed_m_s
    batch.peer_active[0] = False
    batch.ped_pos[0, 0], batch.ped_vel[0, 0], batch.ped_offset[0, 0] = w.node_xy[nb], 0.0, 0.0
    batch.ped_target[0, 0], batch.ped_prev[0, 0], batch.ped_speed[0, 0] = node, nb, 1.6
    closest = math.inf
    for _ in range(100):
        batch._move_crowd(0.05)
        heading = np.array([math.cos(batch.pose[0, 2]), math.sin(batch.pose[0, 2])])
        batch.pose[0, 0:2] += batch.vel[0, 0] * 0.05 * heading
        d, _ = point_box_distance_m(batch.ped_pos[0], batch.pose[0, None, 0:2], batch.half_m, batch.pose[0, None, 2])
        closest = min(closest, float(d[0]))
    return closest


def test_pedestrians_keep_clear_of_a_standing_vehicle_and_of_a_moving_ones_path() -> None:
    r = NavEnvConfig().pedestrian_radius_m
    # decision 64: the seed's people are repelled by the vehicle (the plant's force and range)
    assert _walker_toward_vehicle(15.0, 0.0) > r + 0.4
    # anticipation: a vehicle driving at the person is given room too, not only where it stands now
    assert _walker_toward_vehicle(15.0, 0.5) > r
    # and without the repulsion the same person walks into it (what nav-env/2's weak push let happen)
    assert _walker_toward_vehicle(0.0, 0.0) < r


def test_peers_push_people_from_where_they_are_the_vehicle_from_where_it_will_be() -> None:
    """Decision 72: a peer patrols without braking for people, so its push is its present footprint's."""
    cfg = NavEnvConfig(layout="D", pedestrians=(1, 1), peer_agvs=(1, 1))
    batch = NavBatch(cfg, 1, seed=1)
    batch.reset_all()
    w = batch.world
    node, nb = 0, int(w.neighbours[0, 0])
    toward = w.node_xy[nb] - w.node_xy[node]
    u = toward / np.hypot(*toward)
    batch.peer_pos[0, 0], batch.peer_yaw[0, 0], batch.peer_target[0, 0] = w.node_xy[node], math.atan2(u[1], u[0]), nb
    batch.peer_blocked_s[0, 0] = 0.0
    batch.ped_pos[0, 0] = w.node_xy[node] + (batch.half_m[0] + 0.25 + 1.0) * u  # 1 m ahead of the peer's face
    moving = batch.peer_velocity()
    assert np.hypot(*moving[0, 0]) > 0.3  # the peer drives at the person
    from_present = batch._agv_repulsion(batch.peer_pos, np.zeros_like(moving), batch.peer_yaw, batch.peer_active)
    np.testing.assert_array_equal(batch.peer_repulsion(), from_present)
    anticipated = batch._agv_repulsion(batch.peer_pos, moving, batch.peer_yaw, batch.peer_active)
    assert float(anticipated[0, 0] @ u) > 3 * float(from_present[0, 0] @ u) > 0.0  # nav-env/3 carried them on
