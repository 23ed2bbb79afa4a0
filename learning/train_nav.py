"""`agv train nav`: SAC on the fast navigation environment (Layout A, domain randomised), then the
evaluation table over layouts A-D at maximum density, the weights (models/nav_sac_<variant>.pt), the
model card beside them and the learning curve (docs/figures/nav_sac_<variant>_curve.png).

The training budget is a session on a 2-core machine, not the seed's 1e6 steps (docs/decisions.md):
`TrainConfig` defaults are what the shipped models were trained with; `--config FILE` (YAML, keys of
`TrainConfig`, `sac:` and `env:` sub-mappings with keys of `SacConfig` and `NavEnvConfig`) overrides them.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime as dt
import hashlib
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt
import torch
import yaml
from tqdm import tqdm  # type: ignore[import-untyped]

from interfaces.vehicle import VehicleSpec
from learning.follower_controller import ResidualBatch
from learning.nav_env import ENV_VERSION, EpisodeMetrics, NavBatch, NavEnvConfig, NavVecEnv, evaluation_config
from learning.sac import ReplayBuffer, Sac, SacConfig
from onboard import nav_guard
from onboard.nav_policy import RESIDUAL_SCALE as RESIDUAL_SHARE
from onboard.nav_policy import Variant, action_limits, obs_dim, save_policy

PolicyFn = Callable[[npt.NDArray[np.float32]], npt.NDArray[np.float64]]  # observations (N, obs dim) -> unit actions
BatchFactory = Callable[[NavEnvConfig, int, int | None, VehicleSpec | None], NavBatch]
EVAL_LAYOUTS = ("A", "B", "C", "D")
EVAL_SEED = 20_261_215  # evaluation episodes are drawn from their own stream, apart from training's
VALIDATION_SEED = 20_261_216  # checkpoint selection's episodes: apart from both, so Table 3 stays held out
# A validation's score: success % less this many times collision % (the goal's two bars, >= 95 % success and
# <= 0.5 % collisions, put one collision at ten failures).
VALIDATION_COLLISION_WEIGHT = 10.0


@dataclass(frozen=True)
class TrainConfig:
    variant: Variant = "holonomic"
    steps: int = 240_000  # environment transitions (all envs together)
    seed: int = 0
    num_envs: int = 4
    log_every: int = 4_000  # transitions between learning-curve points
    checkpoint_every: int = 40_000
    eval_episodes: int = 100  # per layout, at the end
    eval_max_steps: int | None = None  # the end-of-training episodes' length (None: the seed's 500; a test's knob)
    max_wall_s: float | None = 1140.0  # stop collecting here if the steps take longer (the card says where)
    # Every this many transitions the deterministic policy runs `validation_episodes` per layout from
    # VALIDATION_SEED; the best-scoring one is what ships (None: the last one ships).
    validate_every: int | None = None
    validation_episodes: int = 25
    sac: SacConfig = field(default_factory=lambda: SacConfig(warmup_steps=5_000, updates_per_step=0.25))
    env: NavEnvConfig = field(default_factory=NavEnvConfig)


# The residual variant (decisions 60, 68): the actor's mean starts at zero (the hybrid starts as the follower
# and guard) with a small exploration spread, a short warm-up (the follower already drives), 8,000 critic-only
# updates (Silver et al. 2018) and a slower actor, so the mean moves only once the critic has seen the guarded
# hybrid, and a 25 min collection budget (the guard in the loop costs ~2 ms a step). With the guard in the
# loop the burn-in and slower actor did better than without them (decision 68); on nav-env/2 without the
# guard a burn-in alone did worse.
# The reward's own terms (decision 76): a cost per step, so waiting behind the guard is not free, and a cost of
# the squared residual, so it departs from the follower only where that pays; 50 validation episodes per layout.
RESIDUAL_TRAIN = TrainConfig(variant="residual", max_wall_s=1500.0, validate_every=40_000, validation_episodes=50,
                             sac=SacConfig(warmup_steps=2_000, updates_per_step=0.25, zero_mean_init=True,
                                           residual_log_std=-1.0, critic_burn_in_updates=8_000, lr_pi=1e-4),
                             env=NavEnvConfig(variant="residual", k_time=0.2, k_residual=1.5))


def load_train_config(path: Path | None, **overrides: Any) -> TrainConfig:
    """Defaults (the variant's: `RESIDUAL_TRAIN` for the residual one), then the YAML file, then the command
    line's overrides (None: not given)."""
    raw = (yaml.safe_load(path.read_text(encoding="utf-8")) or {}) if path is not None else {}
    cfg = RESIDUAL_TRAIN if (overrides.get("variant") or raw.get("variant")) == "residual" else TrainConfig()
    if path is not None:
        known = {f.name for f in dataclasses.fields(TrainConfig)}
        unknown = set(raw) - known
        if unknown:
            raise ValueError(f"{path}: unknown keys {sorted(unknown)} (expected some of {sorted(known)})")
        sac = replace(cfg.sac, **raw.pop("sac", {}))
        env_raw = raw.pop("env", {})
        for key in ("route_hops", "pedestrians", "peer_agvs", "scanner_noise_m", "pedestrian_speed_range_m_s",
                    "peer_speed_m_s"):
            if key in env_raw:
                env_raw[key] = tuple(env_raw[key])
        cfg = replace(cfg, sac=sac, env=replace(cfg.env, **env_raw), **raw)
    cfg = replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
    return replace(cfg, env=replace(cfg.env, variant=cfg.variant))


@dataclass
class CurvePoint:
    steps: int
    wall_s: float
    mean_return: float  # over the last 100 training episodes (stochastic policy)
    success_rate: float
    collision_rate: float
    alpha: float


@dataclass
class Validation:
    steps: int
    rows: list[EvalRow]  # layouts A-D, `validation_episodes` each, from VALIDATION_SEED
    score: float  # validation_score(rows)
    wall_s: float  # what it took (not counted against the collection's wall cap)


@dataclass
class TrainResult:
    agent: Sac  # with the shipped actor: the best validation's where validations ran, else the last
    config: TrainConfig
    curve: list[CurvePoint]
    wall_s: float
    episodes: int
    updates: int
    steps: int  # transitions collected: cfg.steps unless max_wall_s cut the run short
    guard_replaced: int = 0  # residual variant: vehicle-steps where the predictive guard replaced the proposal
    validations: list[Validation] = field(default_factory=list)
    selected_steps: int | None = None  # the validation whose actor ships (None: no validation, the last ships)


def validation_score(rows: Sequence[EvalRow]) -> float:
    """Mean success % less VALIDATION_COLLISION_WEIGHT times mean collision %, over the layouts."""
    return float(np.mean([r.success_pct for r in rows])
                 - VALIDATION_COLLISION_WEIGHT * np.mean([r.collision_pct for r in rows]))


def train(cfg: TrainConfig, checkpoint_dir: Path | None = None, progress: bool = True,
          vehicle: VehicleSpec | None = None) -> TrainResult:
    """Collect with the stochastic policy from `num_envs` episodes at once; one gradient update per
    1 / updates_per_step transitions after the warm-up (uniform random actions until then). `vehicle`
    replaces the MX-1 of interfaces/data (a test's agile vehicle)."""
    start = time.perf_counter()
    batch = _batch_factory(cfg.variant)(cfg.env, cfg.num_envs, cfg.seed, vehicle)
    env = NavVecEnv(batch=batch)
    act_dim, n_obs = env.batch.act.act_dim, obs_dim(cfg.variant)
    agent = Sac(n_obs, act_dim, cfg.sac, cfg.seed)
    buffer = ReplayBuffer(n_obs, act_dim, min(cfg.sac.buffer_size, cfg.steps), cfg.seed + 1)
    explore = np.random.default_rng(cfg.seed + 2)
    obs, _ = env.reset(seed=cfg.seed)
    recent: deque[EpisodeMetrics] = deque(maxlen=100)
    curve: list[CurvePoint] = []
    episodes, credit, steps, next_log = 0, 0.0, 0, cfg.log_every
    validations: list[Validation] = []
    best: tuple[float, int, dict[str, torch.Tensor]] | None = None  # score, steps, actor weights
    validation_s = 0.0
    next_validation = cfg.validate_every
    bar = tqdm(total=cfg.steps, disable=not progress, unit="step", desc=f"SAC {cfg.variant}", mininterval=2.0)
    while steps < cfg.steps and (cfg.max_wall_s is None
                                 or time.perf_counter() - start - validation_s < cfg.max_wall_s):
        if steps < cfg.sac.warmup_steps:
            action = explore.uniform(-1, 1, (cfg.num_envs, act_dim)).astype(np.float32)
        else:
            action = agent.act(obs)
        next_obs, reward, terminated, _truncated, info = env.step(action)
        # the transition's true next observation: the last one where the episode ended (same-step reset)
        real_next = np.where(info["_final_obs"][:, None], info["final_obs"], next_obs)
        buffer.add(obs, action, reward, real_next, terminated)
        obs = next_obs
        steps += cfg.num_envs
        bar.update(cfg.num_envs)
        for metrics in info["episodes"].values():
            recent.append(metrics)
            episodes += 1
        if steps >= cfg.sac.warmup_steps:
            credit += cfg.sac.updates_per_step * cfg.num_envs
            while credit >= 1.0:
                agent.update(buffer.sample(cfg.sac.batch_size))
                credit -= 1.0
        if steps >= next_log and recent:
            point = _curve_point(steps, time.perf_counter() - start, recent, agent.alpha)
            curve.append(point)
            bar.set_postfix(ret=f"{point.mean_return:.1f}", succ=f"{point.success_rate:.2f}",
                            coll=f"{point.collision_rate:.2f}", alpha=f"{point.alpha:.3f}")
            next_log += cfg.log_every
        if checkpoint_dir is not None and steps % cfg.checkpoint_every < cfg.num_envs:
            agent.save(checkpoint_dir / "checkpoint.pt", {"steps": steps, "episodes": episodes})
        if next_validation is not None and steps >= next_validation:
            v = validate(agent, cfg, steps)
            validations.append(v)
            validation_s += v.wall_s
            next_validation += cfg.validate_every or 0
            bar.write(f"validation at {steps} steps: score {v.score:.1f} ("
                      + ", ".join(f"{r.layout} {r.success_pct:.0f}/{r.collision_pct:.0f}" for r in v.rows) + ")")
            if best is None or v.score > best[0]:  # ties: the earlier, less trained one stays
                best = (v.score, steps, copy.deepcopy(agent.actor.state_dict()))
    bar.close()
    if best is not None:
        agent.actor.load_state_dict(best[2])
    guard = getattr(batch, "guard", None)  # ResidualBatch's PredictiveGuard (None: no guard, or not the hybrid)
    return TrainResult(agent, cfg, curve, time.perf_counter() - start, episodes, agent.updates, steps,
                       guard.evasions if guard is not None else 0, validations, None if best is None else best[1])


def validate(agent: Sac, cfg: TrainConfig, steps: int) -> Validation:
    """The agent's mean action on the validation episodes (`cfg.validation_episodes` per layout A-D)."""
    t0 = time.perf_counter()
    rows = evaluation_table(agent_policy(agent), cfg.variant, cfg.validation_episodes, cfg.eval_max_steps,
                            seed=VALIDATION_SEED)
    return Validation(steps, rows, validation_score(rows), time.perf_counter() - t0)


def _curve_point(steps: int, wall_s: float, recent: deque[EpisodeMetrics], alpha: float) -> CurvePoint:
    n = len(recent)
    return CurvePoint(steps, wall_s, float(np.mean([m.episode_return for m in recent])),
                      sum(m.outcome == "success" for m in recent) / n,
                      sum(m.outcome == "collision" for m in recent) / n, alpha)


# -- evaluation ---------------------------------------------------------------------------------------------

@dataclass
class EvalRow:
    layout: str
    episodes: int
    success_pct: float
    collision_pct: float
    timeout_pct: float
    mean_return: float
    path_length_m: float  # mean over successful episodes (the seed's path length), NaN without one
    energy: float  # means over all episodes
    smoothness: float


def _batch_factory(variant: Variant) -> BatchFactory:
    """The residual variant steps the hybrid as onboard (follower + residual, the predictive guard, the stop
    layer: `ResidualBatch`)."""
    return ResidualBatch if variant == "residual" else NavBatch


def evaluate(policy: PolicyFn, config: NavEnvConfig, episodes: int = 100, seed: int = EVAL_SEED,
             vehicle: VehicleSpec | None = None) -> tuple[EvalRow, list[EpisodeMetrics]]:
    """The first episode of each of `episodes` parallel environments, all stepped together (for the
    residual variant, the hybrid: the same episodes as `evaluate_controller`'s)."""
    batch = _batch_factory(config.variant)(config, episodes, seed, vehicle)
    obs = batch.reset_all()
    done: dict[int, EpisodeMetrics] = {}
    while len(done) < episodes:
        res = batch.step(policy(obs))
        for i, m in res.episodes.items():
            done.setdefault(i, m)
        obs = res.obs
    ms = [done[i] for i in range(episodes)]
    return summarise(config.layout, ms), ms


def evaluate_controller(controller: Callable[[NavBatch], npt.NDArray[np.float64]], config: NavEnvConfig,
                        episodes: int = 100, seed: int = EVAL_SEED, vehicle: VehicleSpec | None = None) -> tuple[
        EvalRow, list[EpisodeMetrics]]:
    """As `evaluate`, for a controller that reads the batch (pose, velocity, goal, scan, world geometry) and
    returns body twists (N, 3), such as DWA or the route follower: the same episodes as the policies'."""
    batch = NavBatch(config, episodes, seed, vehicle)
    batch.reset_all()
    done: dict[int, EpisodeMetrics] = {}
    while len(done) < episodes:
        res = batch.step_twist(controller(batch))
        for i, m in res.episodes.items():
            done.setdefault(i, m)
    ms = [done[i] for i in range(episodes)]
    return summarise(config.layout, ms), ms


def summarise(layout: str, ms: list[EpisodeMetrics]) -> EvalRow:
    n = len(ms)
    ok = [m.path_length_m for m in ms if m.outcome == "success"]
    return EvalRow(layout, n, 100.0 * sum(m.outcome == "success" for m in ms) / n,
                   100.0 * sum(m.outcome == "collision" for m in ms) / n,
                   100.0 * sum(m.outcome == "timeout" for m in ms) / n,
                   float(np.mean([m.episode_return for m in ms])), float(np.mean(ok)) if ok else float("nan"),
                   float(np.mean([m.energy for m in ms])), float(np.mean([m.smoothness for m in ms])))


def evaluation_table(policy: PolicyFn, variant: Variant, episodes: int = 100,
                     max_steps: int | None = None, seed: int = EVAL_SEED) -> list[EvalRow]:
    """Layouts A-D at the seed's maximum density; `max_steps` shortens the episodes (None: the seed's 500)."""
    configs = [evaluation_config(layout, variant) for layout in EVAL_LAYOUTS]
    if max_steps is not None:
        configs = [replace(c, max_steps=max_steps) for c in configs]
    return [evaluate(policy, c, episodes, seed)[0] for c in configs]


def format_table(rows: list[EvalRow]) -> str:
    lines = ["| layout | episodes | success % | collision % | timeout % | mean return | path m (successes) | energy "
             "| smoothness |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    lines += [f"| {r.layout} | {r.episodes} | {r.success_pct:.1f} | {r.collision_pct:.1f} | {r.timeout_pct:.1f} | "
              f"{r.mean_return:.2f} | {r.path_length_m:.2f} | {r.energy:.2f} | {r.smoothness:.2f} |" for r in rows]
    return "\n".join(lines)


def zero_residual(obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]:
    """The residual that corrects nothing: the hybrid is the follower and the guard (the evaluation's baseline)."""
    return np.zeros((len(obs), 3))


# onboard/nav_guard.py as imported (what the training loop runs), whatever the file holds by the run's end
_GUARD_SHA256 = hashlib.sha256(Path(nav_guard.__file__).read_bytes()).hexdigest()[:12]


def guard_digest() -> str:
    """The first 12 hex digits of the sha256 of onboard/nav_guard.py as imported: which guard a residual was
    trained with."""
    return _GUARD_SHA256


def agent_policy(agent: Sac) -> PolicyFn:
    def policy(obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]:
        return agent.act(obs, deterministic=True).astype(np.float64)
    return policy


# -- outputs ------------------------------------------------------------------------------------------------

def plot_curve(result: TrainResult, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    steps = [p.steps for p in result.curve]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    ax1.plot(steps, [p.mean_return for p in result.curve])
    ax1.set_ylabel("mean return (last 100 episodes)")
    ax1.set_title(f"SAC {result.config.variant}, Layout A, seed {result.config.seed} ({ENV_VERSION})")
    ax1.grid(alpha=0.3)
    ax2.plot(steps, [100 * p.success_rate for p in result.curve], label="success")
    ax2.plot(steps, [100 * p.collision_rate for p in result.curve], label="collision")
    if result.validations:
        v_steps = [v.steps for v in result.validations]
        ax2.plot(v_steps, [np.mean([r.success_pct for r in v.rows]) for v in result.validations], "o",
                 label="validation success (mean action)")
        if result.selected_steps is not None:
            ax2.axvline(result.selected_steps, color="grey", ls="--", lw=1, label="shipped")
    ax2.set_ylabel("% of the last 100 episodes")
    ax2.set_xlabel("environment steps")
    ax2.legend()
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_card(path: Path, result: TrainResult, rows: list[EvalRow], command: str, figure: Path,
               eval_wall_s: float, baseline: list[EvalRow] | None = None) -> Path:
    cfg = result.config
    weights = path.with_suffix(".pt").name
    body = f"""# SAC navigation policy, {cfg.variant} variant (`{weights}`)

Local planner between route nodes (issue 5, after seed 002): the actor of `onboard/nav_policy.py`
(observation layout, action scaling and loader there), trained by `learning/train_nav.py`.

## Training

- Command: `{command}`
- Environment: `learning/nav_env.py` {ENV_VERSION}, Layout A (`hil/layouts/warehouse_a.yaml`), domain randomised
  (scanner noise U{cfg.env.scanner_noise_m} m, pedestrians {cfg.env.pedestrians[0]}..{cfg.env.pedestrians[1]},
  peer AGVs {cfg.env.peer_agvs[0]}..{cfg.env.peer_agvs[1]}), routes of {cfg.env.route_hops[0]}..{cfg.env.route_hops[1]}
  graph hops, {cfg.env.max_steps} steps at {cfg.env.control_hz:.0f} Hz, torch {torch.__version__}
- Reward: {_reward_text(cfg.env)}
- Steps: {result.steps} environment transitions (asked {cfg.steps}, wall cap {cfg.max_wall_s} s;
  {cfg.num_envs} environments), {result.updates} gradient updates, {result.episodes} training episodes
  (the seed trains 1e6 steps: docs/decisions.md)
- Seed: {cfg.seed}; wall time {result.wall_s:.0f} s on the shared 2-core machine (one torch thread)
- SAC: {", ".join(f"{k} {v}" for k, v in dataclasses.asdict(cfg.sac).items())}
- Learning curve: `{figure.as_posix()}`
- Trained {dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")}
{_selection_text(result)}
## Evaluation

Deterministic policy (the mean action), {cfg.eval_episodes} episodes per layout at the seed's maximum density (5
pedestrians, 3 peer AGVs, scanner noise 0.02 m), episodes from seed {EVAL_SEED} (wall time {eval_wall_s:.0f} s); the
returns are the seed's reward, without the training's own terms:

{format_table(rows)}

Seed 002's SAC (differential drive, 1e6 steps): A 78/3/19, B 80/1/19, C 80/1/19, D 66/1/33 (success /
collision / timeout %), path 15.2-15.7 m over routes to its five goal points. Our episodes are shorter
(1-3 route hops toward the next route node, as the hybrid planner uses the policy), so path, energy and
smoothness are not comparable one to one.
"""
    if baseline is not None:
        share = 100.0 * result.guard_replaced / max(result.steps, 1)
        body += f"""
## Hybrid with this residual against the residual at zero

The rows above are the hybrid as onboard (`learning/follower_controller.py` `hybrid_command`, trained and
evaluated in `ResidualBatch`: the route follower's twist plus this residual, at most {RESIDUAL_SHARE} of the
limits, then the predictive guard of `onboard/nav_guard.py` with `GuardConfig()` defaults, then the stop
layer; decisions 60, 64, 68), the same as `agv eval nav`'s hybrid row step for step. The guard was in the
training loop (nav_guard.py sha256 {guard_digest()}); it replaced the proposal in {share:.0f} % of the
training's vehicle-steps. The same hybrid with the residual held at zero (follower + guard + stop layer,
`agv eval nav`'s hybrid row), the same episodes:

{format_table(baseline)}
"""
    path.write_text(body, encoding="utf-8")
    return path


def _reward_text(env: NavEnvConfig) -> str:
    """The reward's terms as trained: the seed's, and the time and residual costs where they are on."""
    text = (f"+{env.reward_goal:g} at the goal, {env.reward_collision:g} on contact, {env.k_progress:g} x progress, "
            f"-{env.k_energy:g} (|v|^2 + w^2), -{env.k_smooth:g} (|dv| + |dw|)")
    if env.k_time:
        text += f", -{env.k_time:g} per step"
    if env.k_residual:
        text += f", -{env.k_residual:g} |residual|^2 (unit action, summed over its axes)"
    if env.k_hold:
        text += f", -{env.k_hold:g} per step the stop layer holds the vehicle"
    return text


def _selection_text(result: TrainResult) -> str:
    """The card's account of which actor ships (empty without validations)."""
    if not result.validations:
        return ""
    cfg = result.config
    lines = [f"- Shipped: the actor at {result.selected_steps} steps, the best of {len(result.validations)} "
             f"validations (every {cfg.validate_every} steps: the mean action, {cfg.validation_episodes} episodes "
             f"per layout A-D from seed {VALIDATION_SEED}, not the evaluation's; score success % - "
             f"{VALIDATION_COLLISION_WEIGHT:g} x collision %, means over the layouts):", "",
             "| steps | score | " + " | ".join(f"{r.layout} success / collision %" for r in result.validations[0].rows)
             + " |", "| ---: | ---: | " + " | ".join("---:" for _ in result.validations[0].rows) + " |"]
    lines += [f"| {v.steps} | {v.score:.1f} | " + " | ".join(f"{r.success_pct:.0f} / {r.collision_pct:.0f}"
                                                              for r in v.rows) + " |" for v in result.validations]
    return "\n".join(lines) + "\n"


def run(cfg: TrainConfig, weights: Path, figure: Path, command: str, checkpoint_dir: Path | None,
        progress: bool = True) -> tuple[TrainResult, list[EvalRow], Path]:
    torch.set_num_threads(1)  # the shared 2-core machine: one core per training run
    result = train(cfg, checkpoint_dir, progress)
    meta: dict[str, str | int | float] = {"env_version": ENV_VERSION, "steps": result.steps, "seed": cfg.seed,
                                          "wall_s": round(result.wall_s, 1), "command": command}
    if result.selected_steps is not None:
        meta["selected_steps"] = result.selected_steps
    if cfg.variant == "residual":
        meta["nav_guard_sha256"] = guard_digest()
    for term in ("k_time", "k_residual", "k_hold"):  # the reward's own terms (decision 76), where they are on
        if getattr(cfg.env, term):
            meta[f"reward_{term}"] = getattr(cfg.env, term)
    save_policy(weights, result.agent.actor, action_limits(cfg.variant, NavBatch(cfg.env, 1).vehicle.limits), meta)
    t0 = time.perf_counter()
    rows = evaluation_table(agent_policy(result.agent), cfg.variant, cfg.eval_episodes, cfg.eval_max_steps)
    eval_wall_s = time.perf_counter() - t0
    baseline: list[EvalRow] | None = None
    if cfg.variant == "residual":  # the residual at zero on the same episodes: what the residual adds
        baseline = evaluation_table(zero_residual, "residual", cfg.eval_episodes, cfg.eval_max_steps)
    plot_curve(result, figure)
    card = write_card(weights.with_suffix(".md"), result, rows, command, figure, eval_wall_s, baseline)
    return result, rows, card
