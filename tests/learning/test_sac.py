"""learning/sac.py and learning/train_nav.py: Polyak targets, the temperature update, checkpoints, the
replay buffer, and a short training run that learns to drive to a goal (beats random and untrained)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from interfaces.vehicle import load_vehicle
from learning.nav_env import NavEnvConfig
from learning.sac import ReplayBuffer, Sac, SacConfig
from learning.train_nav import TrainConfig, agent_policy, evaluate, evaluate_controller, load_train_config, train
from onboard.nav_policy import OBS_DIM, RESIDUAL_OBS_DIM

OPEN_FLOOR = """layout:
  name: open_test
  floor: {size_m: [12.0, 12.0]}
  walls: {thickness_m: 0.5, height_m: 1.0}
  nodes:
    - {id: A, position: [4.5, 4.5]}
    - {id: B, position: [7.5, 4.5]}
    - {id: C, position: [7.5, 7.5]}
    - {id: D, position: [4.5, 7.5]}
  edges:
    - {from: A, to: B}
    - {from: B, to: C}
    - {from: C, to: D}
    - {from: D, to: A}
"""


def _filled_buffer(n: int = 512, act_dim: int = 3) -> ReplayBuffer:
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(OBS_DIM, act_dim, 1000, seed=0)
    buf.add(rng.uniform(-1, 1, (n, OBS_DIM)).astype(np.float32), rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
            rng.normal(size=n), rng.uniform(-1, 1, (n, OBS_DIM)).astype(np.float32), rng.uniform(size=n) < 0.1)
    return buf


def test_update_moves_targets_by_tau_and_lowers_alpha_above_the_target_entropy() -> None:
    agent = Sac(OBS_DIM, 3, SacConfig(hidden=32, batch_size=64), seed=1)
    before = [p.detach().clone() for p in agent.critic_target.parameters()]
    alpha0 = agent.alpha
    info = agent.update(_filled_buffer().sample(64))
    tau = agent.config.tau
    for old, new, target in zip(before, agent.critic.parameters(), agent.critic_target.parameters(), strict=True):
        torch.testing.assert_close(target, (1 - tau) * old + tau * new.detach())
    # a fresh actor is near uniform on [-1, 1]^3: its entropy is far above -|A| = -3, so alpha falls
    assert info["entropy"] > -3.0
    assert agent.alpha < alpha0 == pytest.approx(0.2)


def test_same_seed_same_agent_and_checkpoint_round_trip(tmp_path: Path) -> None:
    a, b = Sac(OBS_DIM, 2, seed=5), Sac(OBS_DIM, 2, seed=5)
    for pa, pb in zip(a.actor.parameters(), b.actor.parameters(), strict=True):
        torch.testing.assert_close(pa, pb)
    a.update(_filled_buffer(act_dim=2).sample(32))
    a.save(tmp_path / "ck.pt", {"steps": 7})
    loaded, extra = Sac.load(tmp_path / "ck.pt")
    assert extra == {"steps": 7} and loaded.updates == 1
    obs = np.random.default_rng(1).uniform(-1, 1, (4, OBS_DIM)).astype(np.float32)
    np.testing.assert_array_equal(a.act(obs, deterministic=True), loaded.act(obs, deterministic=True))
    batch = _filled_buffer(act_dim=2).sample(32)
    torch.manual_seed(11)
    qa = a.update(batch)["q_loss"]
    torch.manual_seed(11)
    qb = loaded.update(batch)["q_loss"]
    assert qa == pytest.approx(qb, rel=1e-6)  # optimiser moments restored too


def test_replay_buffer_wraps_around() -> None:
    buf = ReplayBuffer(2, 1, capacity=5, seed=0)
    for i in range(7):
        buf.add(np.full((1, 2), i, np.float32), np.zeros((1, 1), np.float32), np.array([float(i)]),
                np.zeros((1, 2), np.float32), np.array([False]))
    assert buf.size == 5
    assert sorted(buf.reward.tolist()) == [2.0, 3.0, 4.0, 5.0, 6.0]
    assert buf.sample(8)["obs"].shape == (8, 2)


def test_a_twist_controller_runs_the_same_episodes() -> None:
    # a controller that stands still times out every episode, with no energy and no path
    cfg = NavEnvConfig(max_steps=20)
    row, ms = evaluate_controller(lambda b: np.zeros((b.n, 3)), cfg, episodes=6, seed=3)
    assert row.timeout_pct == 100.0 and all(m.steps == 20 and m.energy == 0.0 for m in ms)
    # the same episodes as a unit-action policy sees: a zero action is a zero twist
    row_policy, _ = evaluate(lambda o: np.zeros((len(o), 3)), cfg, episodes=6, seed=3)
    assert row_policy.mean_return == pytest.approx(row.mean_return)


def test_train_config_file_overrides(tmp_path: Path) -> None:
    path = tmp_path / "nav.yaml"
    path.write_text("steps: 1234\nsac: {batch_size: 32}\nenv: {pedestrians: [1, 2]}\n", encoding="utf-8")
    cfg = load_train_config(path, variant="differential", seed=None)
    assert (cfg.steps, cfg.sac.batch_size, cfg.env.pedestrians, cfg.variant, cfg.env.variant) == (
        1234, 32, (1, 2), "differential", "differential")
    path.write_text("stepz: 1\n", encoding="utf-8")
    with pytest.raises(ValueError, match="unknown keys"):
        load_train_config(path)


def test_short_training_drives_to_the_goal_better_than_random_and_untrained(tmp_path: Path) -> None:
    # An open floor with one-hop routes and an agile vehicle (10x the MX-1's acceleration, no delay): a
    # task SAC learns in ~1500 updates, so the test shows the learner works, in ~12 s of CPU. The MX-1's
    # own 0.5 m/s^2 and jerk limit need far more updates (docs/decisions.md).
    layout = tmp_path / "open.yaml"
    layout.write_text(OPEN_FLOOR, encoding="utf-8")
    mx1 = load_vehicle()
    agile = replace(mx1, limits=replace(mx1.limits, max_accel_m_s2=5.0, max_yaw_accel_rad_s2=5.0, max_jerk_m_s3=100.0,
                                        max_yaw_jerk_rad_s3=100.0))
    env = NavEnvConfig(layout=str(layout), pedestrians=(0, 0), peer_agvs=(0, 0), route_hops=(1, 1), max_steps=60,
                       actuation_delay_steps=0)
    sac = SacConfig(batch_size=64, hidden=64, warmup_steps=500, updates_per_step=1.0, lr_q=1e-3, lr_pi=1e-3,
                    lr_alpha=1e-3)
    torch.set_num_threads(1)
    result = train(TrainConfig(steps=2000, num_envs=4, seed=0, log_every=500, max_wall_s=None, env=env, sac=sac),
                   progress=False, vehicle=agile)
    assert result.updates == 1504 and result.steps == 2000
    rng = np.random.default_rng(0)
    random_row, _ = evaluate(lambda o: rng.uniform(-1, 1, (len(o), 3)), env, 40, seed=5, vehicle=agile)
    untrained_row, _ = evaluate(agent_policy(Sac(OBS_DIM, 3, sac, seed=0)), env, 40, seed=5, vehicle=agile)
    learned_row, _ = evaluate(agent_policy(result.agent), env, 40, seed=5, vehicle=agile)
    assert random_row.mean_return < -5.0  # random twists pay the energy and smoothness penalties
    assert abs(untrained_row.mean_return) < 1.0  # the untrained mean action is ~0: it stands still
    assert learned_row.mean_return > untrained_row.mean_return + 5.0
    assert learned_row.success_pct > 0.0 and learned_row.collision_pct == 0.0


def test_residual_variant_trains_from_the_follower() -> None:
    cfg = load_train_config(None, variant="residual")
    assert cfg.variant == cfg.env.variant == "residual" and cfg.sac.zero_mean_init
    agent = Sac(RESIDUAL_OBS_DIM, 3, cfg.sac, cfg.seed)
    obs = np.random.default_rng(0).uniform(-1, 1, (16, RESIDUAL_OBS_DIM)).astype(np.float32)
    assert np.all(agent.act(obs, deterministic=True) == 0.0)  # the untrained hybrid is the follower
    assert not load_train_config(None, variant="holonomic").sac.zero_mean_init  # the other variants unchanged


def test_critic_burn_in_leaves_the_actor_alone() -> None:
    agent = Sac(OBS_DIM, 3, SacConfig(batch_size=16, critic_burn_in_updates=2), seed=1)
    buffer = ReplayBuffer(OBS_DIM, 3, 64, seed=2)
    rng = np.random.default_rng(3)
    buffer.add(rng.uniform(-1, 1, (64, OBS_DIM)).astype(np.float32), rng.uniform(-1, 1, (64, 3)).astype(np.float32),
               rng.normal(size=64), rng.uniform(-1, 1, (64, OBS_DIM)).astype(np.float32), np.zeros(64, dtype=bool))
    actor0 = [p.detach().clone() for p in agent.actor.parameters()]
    critic0 = [p.detach().clone() for p in agent.critic.parameters()]
    for _ in range(2):
        agent.update(buffer.sample(16))
    assert all(torch.equal(a, b) for a, b in zip(actor0, agent.actor.parameters(), strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(critic0, agent.critic.parameters(), strict=True))
    agent.update(buffer.sample(16))  # burn-in over: the actor learns
    assert not all(torch.equal(a, b) for a, b in zip(actor0, agent.actor.parameters(), strict=True))
