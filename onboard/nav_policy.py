"""The learned local navigation policy (issue 5, after seed 002): the one place for its observation
layout, its action scaling and its actor network, shared by training (`learning/`) and the onboard node.

Observation (`OBS_DIM` = 32 floats, float32), built by `build_observations` only:

| slots  | content (units before normalising) | normalised |
| ------ | ---------------------------------- | ---------- |
| 0..23  | scanner ranges (m, from the scanner origin), in `ScannerSpec.beam_angles_rad` order | r / range_max_m |
| 24     | distance to the goal (m) | d / `GOAL_DISTANCE_REF_M` (20 m, the seed's), clipped to [0, 1] |
| 25     | bearing of the goal in the body frame (rad; 0 ahead, + to the left) | atan2(y_b, x_b) / pi in [-1, 1] |
| 26     | body velocity forward vx (m/s) | vx / the variant's linear limit, clipped to [-1, 1] |
| 27     | body velocity left vy (m/s; 0 for the differential variant) | vy / the variant's linear limit, clipped |
| 28     | yaw rate (rad/s) | w / the variant's yaw-rate limit, clipped |
| 29..31 | the previous command (vx, vy m/s, yaw rate rad/s), the twist sent one step ago | as 26..28 |

Residual variant (`RESIDUAL_OBS_DIM` = 35 floats, `build_residual_observations`): the 32 above, then

| slots  | content | normalised |
| ------ | ------- | ---------- |
| 32..34 | the base controller's twist (vx, vy m/s, yaw rate rad/s; learning/follower_controller.py) | as 26..28 |

Ranges: the first beam at -175 deg, counter-clockwise, 15.2 deg apart; normalised into [0, 1]; no
return reads 1.0, a reading below range_min_m (a blinded window reads 0 m) reads 0.0.

The seed's observation is slots 0..26 and 28 (it has no vy); we keep one layout for both variants so a
single builder serves both, the differential variant reading 0 in slots 27 and 30. Slots 29..31 are
ours: the drives see a command one control step late (the seed's delay) and the motion layer's jerk
limit hides the acceleration, so the command in flight is part of the state (decision in docs/decisions.md).

Action: the actor outputs a point of [-1, 1]^k (tanh-squashed Gaussian; the mean at inference);
`scale_action` turns it into a body twist (vx m/s, vy m/s, yaw rate rad/s):
- holonomic (k = 3, our Mecanum MX-1): vx, vy in [-max_speed_m_s, max_speed_m_s] with the planar speed
  capped at max_speed_m_s, yaw rate in [-max_yaw_rate_rad_s, +] (interfaces/vehicle.py limits);
- differential (k = 2, the seed's like-for-like variant): v in [-0.5, 0.5] m/s, omega in [-1, 1] rad/s
  (the seed's v_max, omega_max), vy = 0;
- residual (k = 3, residual policy learning after Silver et al. 2018 and Johannink et al. 2019): a
  correction of at most `RESIDUAL_SCALE` (0.5) of the holonomic limits, added to the base controller's
  twist (`residual_twist`; the sum capped at the limits). The protective stop acts on the sum (decision 60).

Weights file (`save_policy` / `load_policy`): a torch.save'd dict {"format", "variant", "obs_dim",
"act_dim", "hidden", "state_dict", "meta"} of tensors and plain values (loaded with weights_only=True).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from interfaces.vehicle import MotionLimits, ScannerSpec

FloatArray = npt.NDArray[np.float64]
Variant = Literal["holonomic", "differential", "residual"]
VARIANTS: tuple[Variant, ...] = ("holonomic", "differential", "residual")

BEAM_COUNT = 24
GOAL_DISTANCE_REF_M = 20.0  # seed 002: goal distance normalised by 20 m
OBS_DIM = BEAM_COUNT + 8
SLOT_GOAL_DISTANCE = BEAM_COUNT
SLOT_GOAL_BEARING = BEAM_COUNT + 1
SLOT_VX = BEAM_COUNT + 2
SLOT_VY = BEAM_COUNT + 3
SLOT_YAW_RATE = BEAM_COUNT + 4
SLOT_PREVIOUS_COMMAND = BEAM_COUNT + 5  # three slots: vx, vy, yaw rate
SLOT_BASE_TWIST = OBS_DIM  # residual variant only: three slots, the base controller's twist
RESIDUAL_OBS_DIM = OBS_DIM + 3
RESIDUAL_SCALE = 0.5  # the residual's correction, as a share of the holonomic limits per axis
HIDDEN_UNITS = 256  # seed 002: two hidden layers of 256 with LayerNorm
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0  # seed 002 clips the log standard deviation to [-5, 2]
WEIGHTS_FORMAT = "agv-nav-sac/2"

# The seed's differential-drive bounds (v_max 0.5 m/s, omega_max 1.0 rad/s).
DIFFERENTIAL_MAX_SPEED_M_S = 0.5
DIFFERENTIAL_MAX_YAW_RATE_RAD_S = 1.0


@dataclass(frozen=True)
class ActionLimits:
    """The twist a unit action maps to, for one variant."""

    variant: Variant
    max_speed_m_s: float  # per linear axis, and the cap on the planar speed
    max_yaw_rate_rad_s: float

    @property
    def act_dim(self) -> int:
        return 2 if self.variant == "differential" else 3

    @property
    def obs_dim(self) -> int:
        return obs_dim(self.variant)


def obs_dim(variant: Variant) -> int:
    """The observation length of a variant: the residual one also sees the base controller's twist."""
    return RESIDUAL_OBS_DIM if variant == "residual" else OBS_DIM


def action_limits(variant: Variant, limits: MotionLimits) -> ActionLimits:
    if variant in ("holonomic", "residual"):
        return ActionLimits(variant, limits.max_speed_m_s, limits.max_yaw_rate_rad_s)
    if variant == "differential":
        return ActionLimits("differential", DIFFERENTIAL_MAX_SPEED_M_S, DIFFERENTIAL_MAX_YAW_RATE_RAD_S)
    raise ValueError(f"unknown navigation policy variant {variant!r}: expected one of {VARIANTS}")


def build_observations(ranges_m: FloatArray, pose_xy_yaw: FloatArray, velocity_body: FloatArray,
                       goal_xy_m: FloatArray, previous_command: FloatArray, scanner: ScannerSpec,
                       act: ActionLimits) -> npt.NDArray[np.float32]:
    """The observation of N vehicles at once (the layout is in the module docstring).

    ranges_m (N, 24): ranges from the scanner origin, NaN where the beam had no return; pose_xy_yaw
    (N, 3): x, y (m), yaw (rad) in the world frame; velocity_body (N, 3): vx, vy (m/s), yaw rate
    (rad/s) in the body frame; goal_xy_m (N, 2) in the world frame; previous_command (N, 3): the body
    twist commanded at the previous control step (vx, vy m/s, yaw rate rad/s; zeros at the start)."""
    ranges = np.asarray(ranges_m, dtype=np.float64)
    if ranges.ndim != 2 or ranges.shape[1] != BEAM_COUNT:
        raise ValueError(f"ranges_m must have shape (N, {BEAM_COUNT}), got {ranges.shape}")
    pose = np.asarray(pose_xy_yaw, dtype=np.float64)
    vel = np.asarray(velocity_body, dtype=np.float64)
    goal = np.asarray(goal_xy_m, dtype=np.float64)
    n = ranges.shape[0]
    obs = np.empty((n, OBS_DIM), dtype=np.float32)
    scaled = np.where(np.isnan(ranges), 1.0, ranges / scanner.range_max_m)
    scaled = np.where(ranges < scanner.range_min_m, 0.0, scaled)  # NaN compares False: stays 1.0
    obs[:, :BEAM_COUNT] = np.clip(scaled, 0.0, 1.0)
    dx, dy = goal[:, 0] - pose[:, 0], goal[:, 1] - pose[:, 1]
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    xb, yb = c * dx + s * dy, -s * dx + c * dy
    obs[:, SLOT_GOAL_DISTANCE] = np.clip(np.hypot(dx, dy) / GOAL_DISTANCE_REF_M, 0.0, 1.0)
    obs[:, SLOT_GOAL_BEARING] = np.arctan2(yb, xb) / math.pi
    obs[:, SLOT_VX] = np.clip(vel[:, 0] / act.max_speed_m_s, -1.0, 1.0)
    obs[:, SLOT_VY] = np.clip(vel[:, 1] / act.max_speed_m_s, -1.0, 1.0)
    obs[:, SLOT_YAW_RATE] = np.clip(vel[:, 2] / act.max_yaw_rate_rad_s, -1.0, 1.0)
    cmd = np.asarray(previous_command, dtype=np.float64)
    obs[:, SLOT_PREVIOUS_COMMAND:SLOT_PREVIOUS_COMMAND + 2] = np.clip(cmd[:, 0:2] / act.max_speed_m_s, -1.0, 1.0)
    obs[:, SLOT_PREVIOUS_COMMAND + 2] = np.clip(cmd[:, 2] / act.max_yaw_rate_rad_s, -1.0, 1.0)
    return obs


def build_observation(ranges_m: Sequence[float | None], pose_xy_yaw: tuple[float, float, float],
                      velocity_body: tuple[float, float, float], goal_xy_m: tuple[float, float],
                      previous_command: tuple[float, float, float], scanner: ScannerSpec,
                      act: ActionLimits) -> npt.NDArray[np.float32]:
    """One vehicle's observation from a scan as `onboard.sensor_frames.Scan` holds it (None: no return),
    the EKF's pose and body velocity, the goal (the next route node) and the twist this policy
    commanded at the previous step."""
    ranges = np.array([[math.nan if r is None else r for r in ranges_m]], dtype=np.float64)
    obs = build_observations(ranges, np.array([pose_xy_yaw]), np.array([velocity_body]), np.array([goal_xy_m]),
                             np.array([previous_command]), scanner, act)
    return np.asarray(obs[0], dtype=np.float32)


def build_residual_observations(obs: npt.NDArray[np.float32], base_twist: FloatArray,
                                act: ActionLimits) -> npt.NDArray[np.float32]:
    """The residual variant's observations (N, 35): `build_observations`' (N, 32), then the base
    controller's proposed body twists (N, 3), normalised as the velocity slots."""
    base = np.asarray(base_twist, dtype=np.float64).reshape(-1, 3)
    o = np.asarray(obs, dtype=np.float32).reshape(-1, OBS_DIM)
    if len(base) != len(o):
        raise ValueError(f"{len(o)} observations but {len(base)} base twists")
    out = np.empty((len(o), RESIDUAL_OBS_DIM), dtype=np.float32)
    out[:, :OBS_DIM] = o
    out[:, SLOT_BASE_TWIST:SLOT_BASE_TWIST + 2] = np.clip(base[:, 0:2] / act.max_speed_m_s, -1.0, 1.0)
    out[:, SLOT_BASE_TWIST + 2] = np.clip(base[:, 2] / act.max_yaw_rate_rad_s, -1.0, 1.0)
    return out


def residual_twist(base_twist: FloatArray, action_unit: FloatArray, act: ActionLimits) -> FloatArray:
    """Base twists (..., 3) plus the residual unit actions (..., 3) scaled to RESIDUAL_SCALE of the limits;
    the sum capped at the limits (planar speed, yaw rate)."""
    twist = np.asarray(base_twist, dtype=np.float64) + RESIDUAL_SCALE * scale_action(action_unit, act)
    speed = np.hypot(twist[..., 0], twist[..., 1])
    factor = np.where(speed > act.max_speed_m_s, act.max_speed_m_s / np.maximum(speed, 1e-12), 1.0)
    twist[..., 0:2] *= factor[..., None]
    twist[..., 2] = np.clip(twist[..., 2], -act.max_yaw_rate_rad_s, act.max_yaw_rate_rad_s)
    return twist


def base_twist_from_observation(obs: npt.NDArray[np.float32], act: ActionLimits) -> FloatArray:
    """The base controller's twist (..., 3) read back from residual observations (..., 35)."""
    o = np.asarray(obs, dtype=np.float64)
    twist = np.empty((*o.shape[:-1], 3))
    twist[..., 0:2] = o[..., SLOT_BASE_TWIST:SLOT_BASE_TWIST + 2] * act.max_speed_m_s
    twist[..., 2] = o[..., SLOT_BASE_TWIST + 2] * act.max_yaw_rate_rad_s
    return twist


def scale_action(action_unit: FloatArray, act: ActionLimits) -> FloatArray:
    """Unit actions (..., act_dim) in [-1, 1] -> body twists (..., 3): vx m/s, vy m/s, yaw rate rad/s."""
    a = np.clip(np.asarray(action_unit, dtype=np.float64), -1.0, 1.0)
    if a.shape[-1] != act.act_dim:
        raise ValueError(f"a {act.variant} action has {act.act_dim} components, got shape {a.shape}")
    twist = np.zeros((*a.shape[:-1], 3))
    if act.variant != "differential":
        twist[..., 0:2] = a[..., 0:2] * act.max_speed_m_s
        twist[..., 2] = a[..., 2] * act.max_yaw_rate_rad_s
        # the planar speed limit holds in every direction, not per axis (a diagonal would reach 1.41 v_max)
        speed = np.hypot(twist[..., 0], twist[..., 1])
        factor = np.where(speed > act.max_speed_m_s, act.max_speed_m_s / np.maximum(speed, 1e-12), 1.0)
        twist[..., 0:2] *= factor[..., None]
    else:
        twist[..., 0] = a[..., 0] * act.max_speed_m_s
        twist[..., 2] = a[..., 1] * act.max_yaw_rate_rad_s
    return twist


def _orthogonal(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class Actor(nn.Module):
    """SAC squashed-Gaussian actor (seed 002): 2 x 256 Linear + LayerNorm + ReLU, orthogonal init
    (gain sqrt 2, output 0.01), outputs the mean and the log standard deviation of the pre-tanh action."""

    def __init__(self, act_dim: int, obs_dim: int = OBS_DIM, hidden: int = HIDDEN_UNITS) -> None:
        super().__init__()
        self.act_dim = act_dim
        self.body = nn.Sequential(
            _orthogonal(nn.Linear(obs_dim, hidden), math.sqrt(2)), nn.LayerNorm(hidden), nn.ReLU(),
            _orthogonal(nn.Linear(hidden, hidden), math.sqrt(2)), nn.LayerNorm(hidden), nn.ReLU(),
        )
        self.head = _orthogonal(nn.Linear(hidden, 2 * act_dim), 0.01)

    def zero_mean_output(self, log_std: float = 0.0) -> None:
        """Make the mean output exactly zero for every observation (the residual variant: the untrained
        policy adds nothing to its base controller) and the log standard deviation `log_std`."""
        with torch.no_grad():
            self.head.weight.zero_()
            self.head.bias[:self.act_dim] = 0.0
            self.head.bias[self.act_dim:] = log_std

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.head(self.body(obs)).chunk(2, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised action in [-1, 1]^k and its log-probability (tanh Jacobian included)."""
        mean, log_std = self(obs)
        std = log_std.exp()
        u = mean + std * torch.randn_like(mean)
        a = torch.tanh(u)
        log_prob = (-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        # log(1 - tanh(u)^2) in a stable form: 2 (log 2 - u - softplus(-2u))
        log_prob = log_prob - (2 * (math.log(2.0) - u - nn.functional.softplus(-2 * u))).sum(-1)
        return a, log_prob

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self(obs)[0])


class PolicyLoadError(ValueError):
    """A navigation weights file that cannot be used: missing, corrupt, wrong shape or wrong variant."""


@dataclass
class NavPolicy:
    """A loaded actor ready for inference (the mean action)."""

    actor: Actor
    act: ActionLimits
    source: str
    meta: dict[str, Any]

    def action(self, obs: npt.NDArray[np.float32]) -> FloatArray:
        """Unit action(s) for one observation (OBS_DIM,) or a batch (N, OBS_DIM)."""
        with torch.inference_mode():
            out = self.actor.deterministic(torch.as_tensor(obs, dtype=torch.float32))
        return out.numpy().astype(np.float64)

    def twist(self, obs: npt.NDArray[np.float32]) -> FloatArray:
        """Body twist(s) (vx m/s, vy m/s, yaw rate rad/s) for the observation(s); for the residual
        variant the base twist in the observation plus the correction (before the protective stop)."""
        if self.act.variant == "residual":
            return residual_twist(base_twist_from_observation(obs, self.act), self.action(obs), self.act)
        return scale_action(self.action(obs), self.act)


def save_policy(path: Path, actor: Actor, act: ActionLimits, meta: Mapping[str, str | int | float]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if actor.act_dim != act.act_dim:
        raise ValueError(f"an actor of {actor.act_dim} actions for the {act.variant} variant ({act.act_dim})")
    payload = {"format": WEIGHTS_FORMAT, "variant": act.variant, "obs_dim": act.obs_dim, "act_dim": act.act_dim,
               "hidden": HIDDEN_UNITS, "state_dict": {k: v.detach().clone() for k, v in actor.state_dict().items()},
               "meta": dict(meta)}
    torch.save(payload, path)


def load_policy(path: Path, limits: MotionLimits, variant: Variant | None = None) -> NavPolicy:
    """Load a weights file written by `save_policy`. `variant`, when given, must match the file's.
    Every problem is a `PolicyLoadError` naming the file and what was expected."""
    where = str(path)
    if not path.is_file():
        raise PolicyLoadError(f"navigation policy weights {where}: no such file (expected a {WEIGHTS_FORMAT} "
                              f"file written by `agv train nav`)")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        # torch raises many types for a damaged archive (pickle, zip, EOF, unpickling); all mean the same here
        raise PolicyLoadError(f"navigation policy weights {where}: corrupt or not a torch file "
                              f"({type(exc).__name__}: {exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != WEIGHTS_FORMAT:
        got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise PolicyLoadError(f"navigation policy weights {where}: expected format {WEIGHTS_FORMAT!r}, got {got!r}")
    file_variant = payload.get("variant")
    if file_variant not in VARIANTS:
        raise PolicyLoadError(f"navigation policy weights {where}: variant {file_variant!r} is not one of {VARIANTS}")
    if variant is not None and file_variant != variant:
        raise PolicyLoadError(f"navigation policy weights {where}: trained for the {file_variant} variant, "
                              f"expected {variant}")
    act = action_limits(file_variant, limits)
    if payload.get("obs_dim") != act.obs_dim:  # the residual variant sees 3 floats more than the others
        raise PolicyLoadError(f"navigation policy weights {where}: obs_dim {payload.get('obs_dim')!r}; the "
                              f"{file_variant} variant needs obs {act.obs_dim}")
    actor = Actor(act.act_dim, act.obs_dim)
    expected = actor.state_dict()
    state = payload.get("state_dict")
    if not isinstance(state, dict):
        raise PolicyLoadError(f"navigation policy weights {where}: no state_dict in the file")
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise PolicyLoadError(f"navigation policy weights {where}: tensors missing {missing}, unexpected "
                              f"{unexpected} (expected the {file_variant} actor, obs {act.obs_dim}, "
                              f"hidden {HIDDEN_UNITS})")
    for key, tensor in expected.items():
        got_shape = tuple(state[key].shape) if isinstance(state[key], torch.Tensor) else None
        if got_shape != tuple(tensor.shape):
            raise PolicyLoadError(f"navigation policy weights {where}: {key} has shape {got_shape}, expected "
                                  f"{tuple(tensor.shape)} (the {file_variant} actor: obs {act.obs_dim}, "
                                  f"actions {act.act_dim}, hidden {HIDDEN_UNITS})")
    actor.load_state_dict(state)
    actor.eval()
    if not all(torch.isfinite(p).all() for p in actor.parameters()):
        raise PolicyLoadError(f"navigation policy weights {where}: non-finite values in the weights")
    meta = payload.get("meta")
    return NavPolicy(actor, act, where, dict(meta) if isinstance(meta, dict) else {})
