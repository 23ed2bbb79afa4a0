"""Soft Actor-Critic (Haarnoja et al. 2018, 2019) in torch, as seed 002 describes it: a squashed-Gaussian
actor (onboard.nav_policy.Actor, the network that ships), twin critics with Polyak-averaged targets,
automatic temperature against a target entropy of -|A|, a uniform replay buffer.

Defaults are the seed's Table 1: gamma 0.99, buffer 1e6, batch 256, learning rates 3e-4 (Q, pi, alpha),
tau 0.005, alpha0 0.2, 10k warm-up steps, one update per environment step; critics 2 x 256 ReLU with
orthogonal initialisation (gain sqrt 2).
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from onboard.nav_policy import HIDDEN_UNITS, Actor

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SacConfig:
    gamma: float = 0.99
    buffer_size: int = 1_000_000
    batch_size: int = 256
    lr_q: float = 3e-4
    lr_pi: float = 3e-4
    lr_alpha: float = 3e-4
    tau: float = 0.005
    alpha0: float = 0.2
    target_entropy: float | None = None  # None: -|A| (seed 002, after Haarnoja et al. 2019)
    warmup_steps: int = 10_000  # uniform random actions, no updates, until the buffer holds this many
    updates_per_step: float = 1.0  # gradient updates per environment transition
    hidden: int = HIDDEN_UNITS
    # Residual policy learning (decision 60): the actor's mean starts at exactly zero (the untrained
    # policy adds nothing to its base controller) and its log standard deviation at residual_log_std.
    zero_mean_init: bool = False
    residual_log_std: float = 0.0
    # Silver et al. 2018's burn-in: the first this many updates train the critics only, so a critic
    # still random does not pull a good (zero-residual) actor away before it has learned anything.
    critic_burn_in_updates: int = 0


class ReplayBuffer:
    """A ring buffer of transitions (obs, action, reward, next obs, done), float32 in numpy."""

    def __init__(self, obs_dim: int, act_dim: int, capacity: int, seed: int) -> None:
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.action = np.zeros((capacity, act_dim), dtype=np.float32)
        self.reward = np.zeros(capacity, dtype=np.float32)
        self.done = np.zeros(capacity, dtype=np.float32)  # 1 where the episode terminated (no bootstrap)
        self.size = 0
        self._next = 0
        self.rng = np.random.default_rng(seed)

    def add(self, obs: npt.NDArray[np.float32], action: npt.NDArray[np.float32], reward: FloatArray,
            next_obs: npt.NDArray[np.float32], done: npt.NDArray[np.bool_]) -> None:
        """Add a batch of transitions (leading dimension N). A truncated episode (timeout) is not done:
        its next observation bootstraps."""
        n = len(obs)
        idx = (self._next + np.arange(n)) % self.capacity
        self.obs[idx], self.action[idx], self.reward[idx] = obs, action, reward
        self.next_obs[idx], self.done[idx] = next_obs, done
        self._next = int((self._next + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int) -> dict[str, torch.Tensor]:
        idx = self.rng.integers(0, self.size, batch_size)
        return {k: torch.from_numpy(getattr(self, k)[idx]) for k in ("obs", "action", "reward", "next_obs", "done")}


class TwinCritic(nn.Module):
    """Two independent Q networks Q(s, a), 2 x 256 ReLU each."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int) -> None:
        super().__init__()
        self.q1 = self._net(obs_dim + act_dim, hidden)
        self.q2 = self._net(obs_dim + act_dim, hidden)

    @staticmethod
    def _net(inp: int, hidden: int) -> nn.Sequential:
        layers = [nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1)]
        for layer in layers:
            if isinstance(layer, nn.Linear):
                nn.init.orthogonal_(layer.weight, math.sqrt(2))
                nn.init.zeros_(layer.bias)
        return nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([obs, action], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


class Sac:
    """The agent: `act` to collect, `update` on a sampled batch, `save` / `load` checkpoints."""

    def __init__(self, obs_dim: int, act_dim: int, config: SacConfig | None = None, seed: int = 0) -> None:
        self.config = config or SacConfig()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.seed = seed
        torch.manual_seed(seed)
        self.actor = Actor(act_dim, obs_dim, self.config.hidden)
        if self.config.zero_mean_init:
            self.actor.zero_mean_output(self.config.residual_log_std)
        self.critic = TwinCritic(obs_dim, act_dim, self.config.hidden)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = torch.tensor(math.log(self.config.alpha0), requires_grad=True)
        self.target_entropy = (-float(act_dim) if self.config.target_entropy is None
                               else self.config.target_entropy)
        self.pi_opt = torch.optim.Adam(self.actor.parameters(), lr=self.config.lr_pi)
        self.q_opt = torch.optim.Adam(self.critic.parameters(), lr=self.config.lr_q)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=self.config.lr_alpha)
        self.updates = 0
        self.generator = torch.Generator().manual_seed(seed)

    @property
    def alpha(self) -> float:
        return self.log_alpha.detach().exp().item()

    def act(self, obs: npt.NDArray[np.float32], deterministic: bool = False) -> npt.NDArray[np.float32]:
        with torch.no_grad():
            o = torch.as_tensor(obs, dtype=torch.float32)
            if deterministic:
                a = self.actor.deterministic(o)
            else:
                a, _ = self.actor.sample(o)
        return np.asarray(a.numpy(), dtype=np.float32)

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        cfg = self.config
        obs, action, reward = batch["obs"], batch["action"], batch["reward"]
        next_obs, done = batch["next_obs"], batch["done"]
        alpha = self.log_alpha.exp().detach()

        # critics: y = r + gamma (1 - done) (min target Q(s', a') - alpha log pi(a'|s')), a' ~ pi(s')
        with torch.no_grad():
            next_a, next_logp = self.actor.sample(next_obs)
            tq1, tq2 = self.critic_target(next_obs, next_a)
            y = reward + cfg.gamma * (1.0 - done) * (torch.min(tq1, tq2) - alpha * next_logp)
        q1, q2 = self.critic(obs, action)
        q_loss = 0.5 * ((q1 - y) ** 2).mean() + 0.5 * ((q2 - y) ** 2).mean()
        self.q_opt.zero_grad(set_to_none=True)
        q_loss.backward()
        self.q_opt.step()

        if self.updates < cfg.critic_burn_in_updates:
            self._polyak()
            self.updates += 1
            return {"q_loss": q_loss.item(), "pi_loss": math.nan, "alpha": self.alpha, "entropy": math.nan}

        # actor: minimise alpha log pi(a|s) - min Q(s, a), a reparameterised (critics held fixed)
        self.critic.requires_grad_(False)
        a, logp = self.actor.sample(obs)
        pq1, pq2 = self.critic(obs, a)
        pi_loss = (alpha * logp - torch.min(pq1, pq2)).mean()
        self.pi_opt.zero_grad(set_to_none=True)
        pi_loss.backward()
        self.pi_opt.step()
        self.critic.requires_grad_(True)

        # temperature: J(alpha) = E[-alpha (log pi + H_target)], on log alpha
        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()  # type: ignore[no-untyped-call]
        self.alpha_opt.step()

        self._polyak()
        self.updates += 1
        return {"q_loss": q_loss.item(), "pi_loss": pi_loss.item(), "alpha": self.alpha,
                "entropy": -logp.detach().mean().item()}

    def _polyak(self) -> None:
        """Polyak averaging of the target critics."""
        with torch.no_grad():
            for p, tp in zip(self.critic.parameters(), self.critic_target.parameters(), strict=True):
                tp.mul_(1.0 - self.config.tau).add_(p, alpha=self.config.tau)

    # -- checkpoints --

    def state(self) -> dict[str, Any]:
        return {"config": asdict(self.config), "obs_dim": self.obs_dim, "act_dim": self.act_dim, "seed": self.seed,
                "updates": self.updates, "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "critic_target": self.critic_target.state_dict(), "log_alpha": self.log_alpha.detach().clone(),
                "pi_opt": self.pi_opt.state_dict(), "q_opt": self.q_opt.state_dict(),
                "alpha_opt": self.alpha_opt.state_dict(), "torch_rng": torch.get_rng_state()}

    def save(self, path: Path, extra: dict[str, Any] | None = None) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({**self.state(), "extra": extra or {}}, path)

    @classmethod
    def load(cls, path: Path) -> tuple[Sac, dict[str, Any]]:
        """A checkpoint written by `save`, to resume training (optimiser and RNG states included)."""
        s = torch.load(path, map_location="cpu", weights_only=False)  # our own checkpoint: configs are plain dicts
        agent = cls(s["obs_dim"], s["act_dim"], SacConfig(**s["config"]), s["seed"])
        agent.actor.load_state_dict(s["actor"])
        agent.critic.load_state_dict(s["critic"])
        agent.critic_target.load_state_dict(s["critic_target"])
        with torch.no_grad():
            agent.log_alpha.copy_(s["log_alpha"])
        agent.pi_opt.load_state_dict(s["pi_opt"])
        agent.q_opt.load_state_dict(s["q_opt"])
        agent.alpha_opt.load_state_dict(s["alpha_opt"])
        agent.updates = s["updates"]
        torch.set_rng_state(s["torch_rng"])
        return agent, dict(s.get("extra", {}))
