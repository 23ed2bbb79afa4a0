"""learning/train_nav.py, residual variant: the training batch steps the hybrid as it runs onboard and as
`agv eval nav` evaluates it (follower + residual, the predictive guard, the stop layer), step for step on
the same episodes, for a zero and a non-zero residual; a short residual training run has the onboard
guard in its loop and records which guard it was."""

from __future__ import annotations

from dataclasses import astuple, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
import torch

from learning import eval_nav
from learning.follower_controller import ResidualBatch
from learning.nav_env import evaluation_config
from learning.sac import SacConfig
from learning.train_nav import (
    EvalRow,
    TrainConfig,
    evaluate,
    guard_digest,
    load_train_config,
    run,
    validate,
    validation_score,
    zero_residual,
)
from onboard.nav_guard import NavGuard
from onboard.nav_policy import SLOT_BASE_TWIST, SLOT_GOAL_BEARING


def _steering(obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]:
    """A non-zero residual that depends on the observation: toward the goal's bearing, against the base's vy."""
    o = np.asarray(obs, dtype=np.float64)
    return np.stack([0.3 * np.cos(np.pi * o[:, SLOT_GOAL_BEARING]), -0.5 * o[:, SLOT_BASE_TWIST + 1],
                     0.4 * o[:, SLOT_GOAL_BEARING]], -1)


def test_training_batch_is_the_evaluated_hybrid_step_for_step() -> None:
    short = {"max_steps": 150}  # episodes cut short (timeouts): enough steps for the guard to act, in ~5 s
    for policy in (zero_residual, _steering):
        _, trained = evaluate(policy, replace(evaluation_config("C", "residual"), **short), episodes=10)
        _, evaluated, _ = eval_nav.run_episodes(eval_nav.hybrid_act(policy),
                                                replace(evaluation_config("C", "holonomic"), **short), 10)
        assert [(m.outcome, m.steps, m.episode_return, m.energy) for m in trained] == [
            (m.outcome, m.steps, m.episode_return, m.energy) for m in evaluated]
    # and the guard is what decides there: without it the same residual runs other episodes
    unguarded = ResidualBatch(evaluation_config("C", "residual"), 10, seed=eval_nav.EVAL_SEED, guard=None)
    guarded = ResidualBatch(evaluation_config("C", "residual"), 10, seed=eval_nav.EVAL_SEED)
    obs_u, obs_g = unguarded.reset_all(), guarded.reset_all()
    differ = 0
    for _ in range(60):
        tw_u, tw_g = unguarded.hybrid_twist(_steering(obs_u)), guarded.hybrid_twist(_steering(obs_g))
        differ += int(np.any(np.abs(tw_u - tw_g) > 1e-9))
        obs_u, obs_g = unguarded.step_twist(tw_u).obs, guarded.step_twist(tw_g).obs
    assert differ > 0
    assert guarded.guard is not None and isinstance(guarded.guard.guard, NavGuard)


def test_short_residual_training_runs_the_guard_in_its_loop(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    base = load_train_config(None, variant="residual")
    sac = SacConfig(batch_size=32, hidden=32, warmup_steps=100, updates_per_step=0.25, zero_mean_init=True,
                    residual_log_std=-1.0)
    cfg = TrainConfig(variant="residual", steps=400, num_envs=4, seed=1, log_every=200, checkpoint_every=400,
                      eval_episodes=4, eval_max_steps=80, max_wall_s=None, sac=sac, env=base.env)
    weights = tmp_path / "nav_sac_residual.pt"
    result, rows, card = run(cfg, weights, tmp_path / "curve.png", "agv train nav --variant residual", None,
                             progress=False)
    assert result.steps == 400 and result.updates == 76
    assert 0 < result.guard_replaced <= result.steps  # the guard changed some of the training's decisions
    assert [r.layout for r in rows] == ["A", "B", "C", "D"] and all(r.episodes == 4 for r in rows)
    text = card.read_text(encoding="utf-8")
    assert f"nav_guard.py sha256 {guard_digest()}" in text and "residual held at zero" in text
    # the reward as trained, decision 76's terms included (RESIDUAL_TRAIN's)
    assert base.env.k_time > 0 and base.env.k_residual > 0
    assert f"-{base.env.k_time:g} per step" in text and f"-{base.env.k_residual:g} |residual|^2" in text
    payload = torch.load(weights, weights_only=True)  # the loader wants the shipped width (256); this is 32
    assert payload["variant"] == "residual" and payload["meta"]["nav_guard_sha256"] == guard_digest()
    assert payload["meta"]["reward_k_time"] == base.env.k_time and "reward_k_hold" not in payload["meta"]


def test_validation_picks_the_actor_that_ships(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    base = load_train_config(None, variant="residual")
    assert base.validate_every is not None  # the shipped residual is chosen by validation
    sac = SacConfig(batch_size=32, hidden=32, warmup_steps=100, updates_per_step=0.5, zero_mean_init=True,
                    residual_log_std=-1.0)
    cfg = TrainConfig(variant="residual", steps=600, num_envs=4, seed=2, log_every=200, checkpoint_every=600,
                      eval_episodes=2, eval_max_steps=60, max_wall_s=None, validate_every=200, validation_episodes=3,
                      sac=sac, env=base.env)
    weights = tmp_path / "nav_sac_residual.pt"
    result, _, card = run(cfg, weights, tmp_path / "curve.png", "agv train nav --variant residual", None,
                          progress=False)
    assert [v.steps for v in result.validations] == [200, 400, 600]
    scores = [v.score for v in result.validations]
    best = result.validations[scores.index(max(scores))]  # the first of equal scores
    assert result.selected_steps == best.steps
    assert best.score == validation_score(best.rows)
    # the actor that ships is that validation's: run again on the same episodes, it gives the same rows
    np.testing.assert_equal([astuple(r) for r in validate(result.agent, cfg, 0).rows],  # NaN path: no success
                            [astuple(r) for r in best.rows])
    # which is not the last actor here (the scores tie; the first stays): the reload is what made them equal
    last = result.validations[-1]
    assert last is not best and [r.mean_return for r in last.rows] != [r.mean_return for r in best.rows]
    assert f"the actor at {best.steps} steps, the best of 3 validations" in card.read_text(encoding="utf-8")
    assert torch.load(weights, weights_only=True)["meta"]["selected_steps"] == best.steps


def test_the_validation_score_counts_a_collision_as_ten_failures() -> None:
    rows = [EvalRow(layout, 100, success, collision, 100.0 - success - collision, 0.0, 0.0, 0.0, 0.0)
            for layout, success, collision in (("A", 96.0, 1.0), ("B", 100.0, 0.0))]
    assert validation_score(rows) == pytest.approx(98.0 - 10.0 * 0.5)
