"""onboard/nav_policy.py: the observation layout against a hand-computed case, action scaling, the
squashed-Gaussian log-probability, and every way loading a weights file can fail."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from interfaces.vehicle import ScannerSpec, load_vehicle
from learning.sac import Sac, SacConfig
from onboard.nav_policy import (
    OBS_DIM,
    RESIDUAL_OBS_DIM,
    RESIDUAL_SCALE,
    Actor,
    PolicyLoadError,
    action_limits,
    build_observation,
    build_residual_observations,
    load_policy,
    residual_twist,
    save_policy,
    scale_action,
)

LIMITS = load_vehicle().limits
SCANNER = ScannerSpec()


def test_observation_matches_a_hand_computed_case() -> None:
    ranges: list[float | None] = [10.0] * 24
    ranges[0] = None  # no return
    ranges[1] = 0.02  # below range_min_m (0.05)
    ranges[2] = 5.0
    ranges[3] = 2.5
    # facing north at (2, 3); the goal at (-1, 7) is 3 m west and 4 m north: 4 m ahead, 3 m to the left
    obs = build_observation(ranges, (2.0, 3.0, math.pi / 2), (0.5, -0.25, 0.5), (-1.0, 7.0), (0.8, 0.1, -0.2),
                            SCANNER, action_limits("holonomic", LIMITS))
    assert obs.shape == (OBS_DIM,) and obs.dtype == np.float32
    expected = np.ones(OBS_DIM)
    expected[0:4] = [1.0, 0.0, 0.5, 0.25]
    expected[24] = 5.0 / 20.0
    expected[25] = math.atan2(3.0, 4.0) / math.pi  # 0.2048
    expected[26:29] = [0.5, -0.25, 0.5]  # the MX-1's 1.0 m/s and 1.0 rad/s limits
    expected[29:32] = [0.8, 0.1, -0.2]
    np.testing.assert_allclose(obs, expected, atol=1e-6)
    # the differential variant normalises by the seed's v_max 0.5 m/s
    diff = build_observation(ranges, (2.0, 3.0, math.pi / 2), (0.5, -0.25, 0.5), (-1.0, 7.0), (0.8, 0.0, -0.2),
                             SCANNER, action_limits("differential", LIMITS))
    np.testing.assert_allclose(diff[26:32], [1.0, -0.5, 0.5, 1.0, 0.0, -0.2], atol=1e-6)  # 0.8 clipped to 1


def test_goal_behind_and_right_reads_negative_bearing() -> None:
    obs = build_observation([None] * 24, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (-1.0, -1.0), (0.0, 0.0, 0.0),
                            SCANNER, action_limits("holonomic", LIMITS))
    assert obs[25] == pytest.approx(-0.75)
    assert obs[24] == pytest.approx(math.sqrt(2) / 20)


def test_action_scaling_caps_the_planar_speed() -> None:
    hol = action_limits("holonomic", LIMITS)
    np.testing.assert_allclose(scale_action(np.array([1.0, 1.0, 0.0]), hol), [math.sqrt(0.5), math.sqrt(0.5), 0.0])
    np.testing.assert_allclose(scale_action(np.array([0.5, 0.0, -1.0]), hol), [0.5, 0.0, -1.0])
    diff = action_limits("differential", LIMITS)
    np.testing.assert_allclose(scale_action(np.array([[1.0, -0.5]]), diff), [[0.5, 0.0, -0.5]])
    with pytest.raises(ValueError, match="3 components"):
        scale_action(np.array([1.0, 0.0]), hol)


def test_squashed_gaussian_log_prob_matches_torch_distributions() -> None:
    torch.manual_seed(3)
    actor = Actor(3)
    obs = torch.randn(64, OBS_DIM)
    torch.manual_seed(4)
    a, logp = actor.sample(obs)
    mean, log_std = actor(obs)
    dist = torch.distributions.TransformedDistribution(
        torch.distributions.Independent(torch.distributions.Normal(mean, log_std.exp()), 1),
        [torch.distributions.TanhTransform(cache_size=1)])
    a_clamped = a.clamp(-1 + 1e-6, 1 - 1e-6)
    torch.testing.assert_close(logp, dist.log_prob(a_clamped), atol=2e-3, rtol=1e-3)
    assert bool((actor.deterministic(obs).abs() <= 1).all())


def _saved(tmp_path: Path, variant: str = "holonomic", name: str = "policy.pt") -> tuple[Path, Actor]:
    act = action_limits(variant, LIMITS)  # type: ignore[arg-type]
    torch.manual_seed(0)
    actor = Actor(act.act_dim, act.obs_dim)
    path = tmp_path / name
    save_policy(path, actor, act, {"steps": 1})
    return path, actor


def test_round_trip_gives_the_same_actions(tmp_path: Path) -> None:
    path, actor = _saved(tmp_path)
    policy = load_policy(path, LIMITS, "holonomic")
    obs = np.random.default_rng(0).uniform(-1, 1, (5, OBS_DIM)).astype(np.float32)
    with torch.no_grad():
        expected = actor.deterministic(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(policy.action(obs), expected, atol=1e-6)
    assert policy.twist(obs).shape == (5, 3)
    assert policy.meta["steps"] == 1


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(PolicyLoadError, match=r"absent\.pt: no such file"):
        load_policy(tmp_path / "absent.pt", LIMITS)


def test_corrupt_file_is_a_clear_error(tmp_path: Path) -> None:
    path, _ = _saved(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # a truncated copy
    with pytest.raises(PolicyLoadError, match=r"policy\.pt: corrupt"):
        load_policy(path, LIMITS)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file at all")
    with pytest.raises(PolicyLoadError, match=r"junk\.pt: corrupt"):
        load_policy(junk, LIMITS)


def test_a_bare_state_dict_is_not_our_format(tmp_path: Path) -> None:
    path = tmp_path / "bare.pt"
    torch.save(Actor(3).state_dict(), path)
    with pytest.raises(PolicyLoadError, match="expected format 'agv-nav-sac/2'"):
        load_policy(path, LIMITS)


def test_wrong_shape_is_a_clear_error(tmp_path: Path) -> None:
    path, _ = _saved(tmp_path)
    payload = torch.load(path, weights_only=True)
    payload["state_dict"]["body.0.weight"] = torch.zeros(256, 28)  # the seed's 28-float observation
    torch.save(payload, path)
    with pytest.raises(PolicyLoadError, match=r"body\.0\.weight has shape \(256, 28\), expected \(256, 32\)"):
        load_policy(path, LIMITS)
    del payload["state_dict"]["head.bias"]
    torch.save(payload, path)
    with pytest.raises(PolicyLoadError, match=r"missing \['head.bias'\]"):
        load_policy(path, LIMITS)


def test_wrong_variant_is_a_clear_error(tmp_path: Path) -> None:
    path, _ = _saved(tmp_path, "differential")
    with pytest.raises(PolicyLoadError, match="trained for the differential variant, expected holonomic"):
        load_policy(path, LIMITS, "holonomic")
    # a file whose label says holonomic but holds a 2-action head is caught by the shapes
    payload = torch.load(path, weights_only=True)
    payload["variant"] = "holonomic"
    torch.save(payload, path)
    with pytest.raises(PolicyLoadError, match=r"head\.weight has shape \(4, 256\), expected \(6, 256\)"):
        load_policy(path, LIMITS)


def test_non_finite_weights_are_refused(tmp_path: Path) -> None:
    path, _ = _saved(tmp_path)
    payload = torch.load(path, weights_only=True)
    payload["state_dict"]["head.bias"][0] = float("nan")
    torch.save(payload, path)
    with pytest.raises(PolicyLoadError, match="non-finite"):
        load_policy(path, LIMITS)


@pytest.mark.parametrize("variant", ["holonomic", "differential", "residual"])
def test_shipped_weights_load_as_their_variant(variant: str) -> None:
    path = Path(__file__).resolve().parents[2] / "models" / f"nav_sac_{variant}.pt"
    policy = load_policy(path, LIMITS, variant)  # type: ignore[arg-type]
    assert policy.act.variant == variant and policy.meta["steps"] > 0
    twist = policy.twist(np.zeros(policy.act.obs_dim, dtype=np.float32))
    assert twist.shape == (3,) and np.all(np.isfinite(twist))


def test_residual_observation_appends_the_base_twist() -> None:
    act = action_limits("residual", LIMITS)
    assert act.act_dim == 3 and act.obs_dim == RESIDUAL_OBS_DIM == OBS_DIM + 3
    base_obs = np.random.default_rng(1).uniform(-1, 1, (2, OBS_DIM)).astype(np.float32)
    base = np.array([[0.6, -0.2, 0.5], [2.0, 0.0, -3.0]])  # the second beyond the MX-1's 1.0 limits: clipped
    obs = build_residual_observations(base_obs, base, act)
    assert obs.shape == (2, RESIDUAL_OBS_DIM) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs[:, :OBS_DIM], base_obs)
    np.testing.assert_allclose(obs[:, OBS_DIM:], [[0.6, -0.2, 0.5], [1.0, 0.0, -1.0]], atol=1e-7)
    with pytest.raises(ValueError, match="2 observations but 1 base twists"):
        build_residual_observations(base_obs, base[:1], act)


def test_residual_twist_is_bounded_and_capped() -> None:
    act = action_limits("residual", LIMITS)
    base = np.array([[0.5, 0.0, 0.0], [0.9, 0.0, 0.9]])
    out = residual_twist(base, np.array([[1.0, -1.0, 1.0], [1.0, 0.0, 1.0]]), act)
    # the correction is at most RESIDUAL_SCALE of the limits, its planar part capped as a twist
    corr = RESIDUAL_SCALE * LIMITS.max_speed_m_s / math.sqrt(2)
    np.testing.assert_allclose(out[0], [0.5 + corr, -corr, RESIDUAL_SCALE * LIMITS.max_yaw_rate_rad_s])
    np.testing.assert_allclose(out[1], [LIMITS.max_speed_m_s, 0.0, LIMITS.max_yaw_rate_rad_s])  # the sum capped


def test_zero_initialised_residual_policy_is_its_base_controller(tmp_path: Path) -> None:
    agent = Sac(RESIDUAL_OBS_DIM, 3, SacConfig(zero_mean_init=True, residual_log_std=-1.0), seed=3)
    obs = np.random.default_rng(2).uniform(-1, 1, (64, RESIDUAL_OBS_DIM)).astype(np.float32)
    np.testing.assert_array_equal(agent.act(obs, deterministic=True), np.zeros((64, 3)))
    with torch.no_grad():
        _, log_std = agent.actor(torch.from_numpy(obs))
    np.testing.assert_allclose(log_std.numpy(), -1.0)
    act = action_limits("residual", LIMITS)
    path = tmp_path / "residual.pt"
    save_policy(path, agent.actor, act, {"steps": 0})
    policy = load_policy(path, LIMITS, "residual")
    # the loaded policy's twist is the base twist carried in the observation, unchanged
    base = np.array([[0.4, -0.3, 0.2]] * 64)
    obs[:, OBS_DIM:] = base
    np.testing.assert_allclose(policy.twist(obs), base, atol=1e-7)
    # an ordinary initialisation is not zero (the test above could not pass by accident)
    assert np.abs(Sac(RESIDUAL_OBS_DIM, 3, SacConfig(), seed=3).act(obs, deterministic=True)).max() > 0


def test_residual_loading_errors(tmp_path: Path) -> None:
    path, _ = _saved(tmp_path, "residual")
    assert load_policy(path, LIMITS, "residual").act.obs_dim == RESIDUAL_OBS_DIM
    with pytest.raises(PolicyLoadError, match="trained for the residual variant, expected holonomic"):
        load_policy(path, LIMITS, "holonomic")
    # a holonomic (32-float) actor relabelled residual: the header says what is wrong
    hol, _ = _saved(tmp_path, "holonomic", "hol.pt")
    payload = torch.load(hol, weights_only=True)
    payload["variant"] = "residual"
    torch.save(payload, hol)
    with pytest.raises(PolicyLoadError, match="obs_dim 32; the residual variant needs obs 35"):
        load_policy(hol, LIMITS, "residual")
    # ... and with the header forged too, the first layer's shape
    payload["obs_dim"] = RESIDUAL_OBS_DIM
    torch.save(payload, hol)
    with pytest.raises(PolicyLoadError, match=r"body\.0\.weight has shape \(256, 32\), expected \(256, 35\)"):
        load_policy(hol, LIMITS, "residual")
