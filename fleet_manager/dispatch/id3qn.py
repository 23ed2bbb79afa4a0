"""ID3QN, seed 000's learned dispatcher: a dueling double DQN with the SimHash count bonus that picks the vehicle
and the battery swap of a task together (the action a = {j, Y} of section 3.4.2), trained on the DES of `des`.

Decision (decision 51). At a decision point the pending tasks (oldest first, at most q) are each encoded with
their q x 2 actions (j, Y); the network scores every (task, vehicle, swap) triple, each (task, vehicle) pair
takes its better valid swap choice, and the tasks are matched to vehicles by linear_sum_assignment over those
learned Q-values (the largest sum): batch assignment's global view with a learned cost matrix. Pairs with an
idle vehicle are committed; a task matched to a busy vehicle *claims* it and waits (matched again at the next
decision point). Every matched pair is one policy step (state of its task, action (j, Y)).

State (what `encode` builds from the FloorView, all scaled to O(1)):
  global g (GLOBAL_DIM = 6): slack of the task to its due date / 300 s, its loaded distance / 50 m, payload /
  1000 kg, pending tasks / 10, the swap station's booked time from now / 120 s, q / MAX_AGVS;
  per action f (ACTION_DIM = 13, MAX_AGVS x 2 slots, slot 2 j + Y): present, idle, time-to-free / 100 s, SoC
  when free, Y, and from the exact plan preview of (j, Y): tardiness / 100 s, time to the pick point / 100 s,
  unloaded distance / 50 m, SoC after the task, time to completion / 300 s; then batch assignment's cost of
  (task, j) (time to the pick point without a swap) / 100 s, its excess over the task's cheapest vehicle, and
  whether batch assignment's matching at this decision point pairs the task with j.
Mask: a slot is valid when vehicle j exists (j < q) and, for Y = 0, the plan keeps the SoC threshold
(constraint 6); a swap is always valid. Masked actions are never matched, neither greedily nor exploring.

Network (dueling, one model for q = 3, 4, 5): the advantage of a slot is residual to batch assignment's cost,
A(s, a) = -base_scale x cost(a) + MLP([g, f_a]) + linear([g, f_a]), the learned terms zero at the start (so the
untrained matching is batch assignment's and training learns the correction); one scorer shared by all slots
(vehicles interchangeable, absent ones cost nothing); V(s) = MLP([g, mean of the valid f_a]); Q = V + A - mean
over valid a of A. All tasks of a decision point are matched, so the V terms add a constant to every matching.

Reward: the paper's per dispatch (+20 on time without swap, +10 with, 0 late without, -10 late with; the -20
case of a threshold breach is masked away), divided by 20, minus tardiness / 60 s and the wait until the pick
/ 300 s (`shaped_reward`; a swap the threshold forces is paid as the plan without it). It is paid as it becomes
known: a claim of a busy vehicle is paid the reward of the previewed plan on it, a later step on the same task
the difference, so the rewards of one task sum to the reward of the plan carried out. During training the
SimHash bonus beta / sqrt(n(phi(s))) is added, phi = sign(P s) with a fixed Gaussian P of HASH_BITS rows.

Learning: double DQN targets r + gamma Q_target(s', argmax_a' Q(s', a')), Huber loss, Adam, uniform replay,
epsilon-greedy per task (its row of the matching random with probability epsilon), target network copied
every `target_update` updates.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib.figure import Figure
from scipy.optimize import linear_sum_assignment
from torch import nn

from fleet_manager.dispatch.des import Simulator, instance
from fleet_manager.dispatch.model import Assignment, FloorView, Plan, Task
from fleet_manager.dispatch.shop_floor import PAPER_SHOP_FLOOR, SCENARIOS, ShopFloor
from fleet_manager.dispatch.strategies import BatchAssignment

MAX_AGVS = 5
N_ACTIONS = 2 * MAX_AGVS
GLOBAL_DIM = 6
ACTION_DIM = 13
HASH_BITS = 20
FORMAT_VERSION = 2  # 2: pair scores matched by linear_sum_assignment, batch cost and match among the features
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[2] / "models" / "id3qn_dispatch.pt"
TRAIN_SEED_BASE = 6100  # training and validation streams, disjoint from the evaluation's (des.SEED_BASE)
_UNMATCHABLE = 1e9  # cost of a (task, vehicle) pair with no valid swap choice: linear_sum_assignment needs finite


class WeightsError(ValueError):
    """The weights file is missing, unreadable or does not fit the network."""


@dataclass(frozen=True, slots=True)
class State:
    global_features: np.ndarray  # (GLOBAL_DIM,)
    action_features: np.ndarray  # (N_ACTIONS, ACTION_DIM)
    mask: np.ndarray  # (N_ACTIONS,) bool


def action_slot(agv_id: int, swap: bool) -> int:
    return 2 * agv_id + int(swap)


def slot_action(slot: int) -> tuple[int, bool]:
    return slot // 2, bool(slot % 2)


def batch_matching(view: FloorView, tasks: Sequence[Task]) -> dict[int, int]:
    """Batch assignment's matching of `tasks` to all vehicles (task id -> vehicle id): one of the pair features,
    so the network sees the heuristic's global choice and can learn where to depart from it."""
    if not tasks:
        return {}
    rows, cols = linear_sum_assignment(BatchAssignment.cost_matrix_s(view, tuple(tasks), view.agvs))
    return {tasks[r].task_id: view.agvs[c].agv_id for r, c in zip(rows, cols, strict=True)}


def encode(view: FloorView, task: Task, claimed: frozenset[int] = frozenset(),
           batch_match: dict[int, int] | None = None) -> tuple[State, dict[int, Plan]]:
    """The state of one task at a decision point (module docstring) and the previewed plan of every valid slot.
    `batch_match`: batch assignment's matching at this decision point (computed here when not given)."""
    shop, now = view.shop, view.now_s
    if len(view.agvs) > MAX_AGVS:
        raise ValueError(f"ID3QN is built for at most {MAX_AGVS} vehicles, the floor has {len(view.agvs)}")
    if batch_match is None:
        batch_match = batch_matching(view, view.pending[: len(view.agvs)])
    cap = shop.battery_capacity_as
    backlog_s = max((end for _, end in view.swap_bookings), default=now) - now
    g = np.array([(task.due_s - now) / 300.0, shop.distances_m[task.pick][task.drop] / 50.0,
                  task.payload_kg / 1000.0, min(len(view.pending), 50) / 10.0, max(backlog_s, 0.0) / 120.0,
                  len(view.agvs) / MAX_AGVS], dtype=np.float32)
    f = np.zeros((N_ACTIONS, ACTION_DIM), dtype=np.float32)
    mask = np.zeros(N_ACTIONS, dtype=bool)
    plans: dict[int, Plan] = {}
    previews = {(agv.agv_id, swap): view.preview(agv, task, swap) for agv in view.agvs for swap in (False, True)}
    batch_costs = [previews[(agv.agv_id, False)].pick_arrival_s - now for agv in view.agvs]
    best_cost = min(batch_costs)
    for agv, batch_cost in zip(view.agvs, batch_costs, strict=True):
        free_s = max(0.0, agv.busy_until_s - now)
        matched = float(batch_match.get(task.task_id) == agv.agv_id)
        for swap in (False, True):
            slot = action_slot(agv.agv_id, swap)
            p = previews[(agv.agv_id, swap)]
            f[slot] = (1.0, float(free_s == 0.0), free_s / 100.0, agv.soc, float(swap),
                       min(p.tardiness_s, 1000.0) / 100.0, (p.pick_arrival_s - now) / 100.0, p.unloaded_m / 50.0,
                       p.charge_after_as / cap, (p.completion_s - now) / 300.0,
                       batch_cost / 100.0, (batch_cost - best_cost) / 100.0, matched)
            if agv.agv_id not in claimed and p.feasible:
                mask[slot] = True
                plans[slot] = p
    return State(g, f, mask), plans


def match_q(q: np.ndarray, n_agvs: int) -> list[tuple[int, int]]:
    """The matching of the rows (tasks) of Q (T, N_ACTIONS; -inf masked) to vehicles that maximises the sum of
    the chosen Q-values, each pair taking its better valid swap choice: (row, slot) pairs, rows ascending. The
    assignment is linear_sum_assignment over the learned values, a learned cost matrix."""
    if q.shape[0] == 0:
        return []
    pair = q[:, : 2 * n_agvs].reshape(q.shape[0], n_agvs, 2)
    swap = np.argmax(pair, axis=2)
    best = np.take_along_axis(pair, swap[:, :, None], axis=2)[:, :, 0]
    cost = np.where(np.isfinite(best), -best, _UNMATCHABLE)
    rows, cols = linear_sum_assignment(cost)
    return [(int(r), action_slot(int(c), bool(swap[r, c]))) for r, c in zip(rows, cols, strict=True)
            if np.isfinite(best[r, c])]


def paper_reward(plan: Plan) -> float:
    """Seed 000's reward of a dispatch (the threshold case, -20, never reaches a plan: it is masked)."""
    on_time = plan.tardiness_s <= 0.0
    if not plan.feasible:
        return -20.0
    if plan.swap:
        return 10.0 if on_time else -10.0
    return 20.0 if on_time else 0.0


def shaped_reward(plan: Plan, task: Task, wait_scale_s: float = 0.0, direct_pick_s: float | None = None) -> float:
    """The paper's reward / 20, minus tardiness / 60 s, minus (wait_scale_s > 0) the task's waiting time until its
    pick / wait_scale_s: tardiness is a hinge of that wait, so the wait is its dense surrogate (and MIWT's
    objective), and the part of the wait spent driving empty is the paper's second objective, the energy.
    A swap the threshold forces (`direct_pick_s`: when the vehicle would have stood at the pick point without
    it) is paid as the plan without it: every vehicle pays that swap sooner or later, and charging it to the
    dispatch taught the network to leave low vehicles idle rather than send them (as counting it did to batch's
    cost, strategies.py). A swap chosen while not forced is paid in full, the paper's -10."""
    if direct_pick_s is None or not plan.feasible:
        tardiness_s, pick_s, paper = plan.tardiness_s, plan.pick_arrival_s, paper_reward(plan)
    else:
        pick_s = direct_pick_s
        tardiness_s = max(0.0, plan.completion_s - (plan.pick_arrival_s - direct_pick_s) - task.due_s)
        paper = 20.0 if tardiness_s <= 0.0 else 0.0
    r = paper / 20.0 - min(tardiness_s, 600.0) / 60.0
    if wait_scale_s > 0.0:
        r -= min(pick_s - task.arrival_s, 1200.0) / wait_scale_s
    return r


BATCH_COST_FEATURE = 10  # action feature: batch assignment's cost of the pair (time to the pick point, no swap)


class DuelingQNet(nn.Module):
    """Dueling Q over the action slots of one task. The advantage is residual to batch assignment's cost:
    A(s, a) = -base_scale x cost(a) + MLP(g, f_a) + linear(g, f_a), with the two learned terms zero at
    initialisation, so the untrained matching is batch assignment's and training learns the correction
    (swap timing, tardiness risk, waiting for a vehicle soon free). base_scale is fixed, not learned: 100 s of
    pick time is worth 1/3 of a reward unit, the waiting-time term of shaped_reward at wait_scale_s 300 s."""

    base_scale: torch.Tensor

    def __init__(self, hidden: int = 64, base_scale: float = 1.0 / 3.0) -> None:
        super().__init__()
        self.hidden = hidden
        self.advantage = nn.Sequential(nn.Linear(GLOBAL_DIM + ACTION_DIM, hidden), nn.ReLU(),
                                       nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))
        # wide-and-deep: a linear path beside the MLP
        self.advantage_linear = nn.Linear(GLOBAL_DIM + ACTION_DIM, 1)
        for layer in (self.advantage[-1], self.advantage_linear):
            assert isinstance(layer, nn.Linear)
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)
        self.value = nn.Sequential(nn.Linear(GLOBAL_DIM + ACTION_DIM, hidden), nn.ReLU(), nn.Linear(hidden, 1))
        self.register_buffer("base_scale", torch.tensor(float(base_scale)))

    def forward(self, g: torch.Tensor, f: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """g (B, G), f (B, N, F), mask (B, N) bool -> Q (B, N); masked entries are -inf."""
        n = f.shape[1]
        gx = g.unsqueeze(1).expand(-1, n, -1)
        x = torch.cat([gx, f], dim=2)
        adv = (self.advantage(x) + self.advantage_linear(x)).squeeze(2) - self.base_scale * f[:, :, BATCH_COST_FEATURE]
        m = mask.to(f.dtype)
        count = m.sum(dim=1, keepdim=True).clamp(min=1.0)
        pooled = (f * m.unsqueeze(2)).sum(dim=1) / count
        value = self.value(torch.cat([g, pooled], dim=1))
        adv_mean = (adv * m).sum(dim=1, keepdim=True) / count
        q: torch.Tensor = (value + adv - adv_mean).masked_fill(~mask, -math.inf)
        return q


def _batch(states: Sequence[State]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    return (torch.from_numpy(np.stack([s.global_features for s in states])),
            torch.from_numpy(np.stack([s.action_features for s in states])),
            torch.from_numpy(np.stack([s.mask for s in states])))


@dataclass(frozen=True, slots=True)
class Hyper:
    """Seed 000's ID3QN settings (REFERENCE.md), and ours where it gives none (marked)."""

    lr: float = 1e-4
    gamma: float = 0.9
    batch_size: int = 64
    buffer_size: int = 10_000
    target_update: int = 50
    simhash_beta: float = 0.01
    hash_bits: int = HASH_BITS
    hidden: int = 64  # ours
    eps_start: float = 0.2  # ours: linear decay over eps_decay_frac of the episodes (from batch's policy, not random)
    eps_end: float = 0.05
    eps_decay_frac: float = 0.3
    warmup_steps: int = 500  # ours: random steps before the first update
    update_every: int = 1
    wait_scale_s: float = 300.0  # ours: the waiting-time term of shaped_reward (0: off)
    base_scale: float = 1.0 / 3.0  # ours: weight of batch's cost in the advantage (DuelingQNet), per 100 s


class SimHash:
    """Count-based exploration (Tang et al. 2017): phi(s) = sign(P s) with fixed Gaussian P, counts per code."""

    def __init__(self, dim: int, bits: int, seed: int) -> None:
        self.projection = np.random.default_rng(seed).standard_normal((bits, dim)).astype(np.float32)
        self.weights = 1 << np.arange(bits, dtype=np.int64)
        self.counts: dict[int, int] = {}

    @staticmethod
    def flatten(state: State) -> np.ndarray:
        return np.concatenate([state.global_features, (state.action_features * state.mask[:, None]).ravel()])

    def code(self, state: State) -> int:
        return int(((self.projection @ self.flatten(state)) > 0.0).astype(np.int64) @ self.weights)

    def visit(self, state: State) -> int:
        """Count one visit of the state's code; returns the count after it."""
        key = self.code(state)
        n = self.counts.get(key, 0) + 1
        self.counts[key] = n
        return n

    def bonus(self, state: State, beta: float) -> float:
        return beta / math.sqrt(self.visit(state))


class ReplayBuffer:
    def __init__(self, capacity: int, seed: int) -> None:
        self.capacity = capacity
        self.g = np.zeros((capacity, GLOBAL_DIM), np.float32)
        self.f = np.zeros((capacity, N_ACTIONS, ACTION_DIM), np.float32)
        self.m = np.zeros((capacity, N_ACTIONS), bool)
        self.a = np.zeros(capacity, np.int64)
        self.r = np.zeros(capacity, np.float32)
        self.g2 = np.zeros_like(self.g)
        self.f2 = np.zeros_like(self.f)
        self.m2 = np.zeros_like(self.m)
        self.done = np.zeros(capacity, np.float32)
        self.size = self.pos = 0
        self.rng = np.random.default_rng(seed)

    def add(self, s: State, action: int, reward: float, s2: State | None) -> None:
        i = self.pos
        self.g[i], self.f[i], self.m[i], self.a[i], self.r[i] = (s.global_features, s.action_features, s.mask,
                                                                 action, reward)
        if s2 is None:  # terminal: any valid next mask keeps the target finite, done zeroes it
            self.g2[i], self.f2[i], self.m2[i], self.done[i] = 0.0, 0.0, False, 1.0
            self.m2[i, 0] = True
        else:
            self.g2[i], self.f2[i], self.m2[i], self.done[i] = s2.global_features, s2.action_features, s2.mask, 0.0
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, n: int) -> tuple[torch.Tensor, ...]:
        idx = self.rng.integers(0, self.size, n)
        return tuple(torch.from_numpy(x[idx]) for x in (self.g, self.f, self.m, self.a, self.r, self.g2, self.f2,
                                                        self.m2, self.done))


class Id3qnStrategy:
    """The learned dispatcher behind the DispatchStrategy protocol (greedy, torch inference on one thread)."""

    name = "id3qn"

    def __init__(self, weights: Path | str | None = None, net: DuelingQNet | None = None) -> None:
        torch.set_num_threads(1)
        self.net = net if net is not None else load_weights(Path(weights) if weights else DEFAULT_WEIGHTS)
        self.net.eval()
        self.now_s = 0.0  # of the decision point being answered

    def q_values(self, states: Sequence[State]) -> np.ndarray:
        """Q (T, N_ACTIONS) of the tasks' states, -inf where masked."""
        with torch.inference_mode():
            q: np.ndarray = self.net(*_batch(states)).numpy()
        return q

    def choose(self, state: State) -> int:
        """The best valid slot of one task alone (no matching)."""
        return int(np.argmax(self.q_values([state])[0]))

    def on_step(self, task: Task, slot: int, state: State, plan: Plan) -> None:
        """Training hook: every matched pair (the greedy strategy ignores it)."""

    def assign(self, view: FloorView) -> list[Assignment]:
        if not view.idle():
            return []  # nothing can be committed now; the tasks are asked again when a vehicle falls idle
        self.now_s = view.now_s
        tasks = view.pending[: len(view.agvs)]
        match = batch_matching(view, tasks)
        encoded = [encode(view, task, batch_match=match) for task in tasks]
        states = [e[0] for e in encoded]
        out = []
        for row, slot in match_q(self.q_values(states), len(view.agvs)):
            state, plans = encoded[row]
            if not state.mask[slot]:
                raise RuntimeError(f"ID3QN matched masked action {slot}")  # cannot happen: masked Q is -inf
            agv_id, swap = slot_action(slot)
            self.on_step(tasks[row], slot, state, plans[slot])
            if view.agvs[agv_id].busy_until_s <= view.now_s:
                out.append(Assignment(tasks[row].task_id, agv_id, swap))
        return out


def load_weights(path: Path) -> DuelingQNet:
    """The network in a weights file written by `save_weights`; WeightsError naming the file otherwise."""
    if not path.is_file():
        raise WeightsError(f"ID3QN weights file {path} does not exist (train one with `agv train dispatch`)")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises pickle, zip and runtime errors alike for a damaged file
        raise WeightsError(f"ID3QN weights file {path} is not a readable torch file: {exc}") from exc
    if not isinstance(blob, dict) or "state_dict" not in blob or blob.get("format") != FORMAT_VERSION:
        raise WeightsError(f"ID3QN weights file {path} is not an ID3QN checkpoint of format {FORMAT_VERSION}")
    net = DuelingQNet(int(blob.get("hidden", 64)))
    try:
        net.load_state_dict(blob["state_dict"])
    except (RuntimeError, KeyError, TypeError) as exc:
        raise WeightsError(f"ID3QN weights file {path} does not fit the network "
                           f"(global {GLOBAL_DIM}, action {ACTION_DIM} features): {exc}") from exc
    return net


def save_weights(net: DuelingQNet, path: Path, meta: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": FORMAT_VERSION, "hidden": net.hidden, "state_dict": net.state_dict(), "meta": meta}, path)


class _Learner(Id3qnStrategy):
    """Id3qnStrategy that explores, records transitions and learns while the simulator runs it."""

    def __init__(self, hyper: Hyper, seed: int) -> None:
        torch.manual_seed(seed)
        super().__init__(net=DuelingQNet(hyper.hidden, hyper.base_scale))
        self.net.train()
        self.target = DuelingQNet(hyper.hidden, hyper.base_scale)
        self.target.load_state_dict(self.net.state_dict())
        self.opt = torch.optim.Adam(self.net.parameters(), lr=hyper.lr)
        self.hyper = hyper
        self.rng = np.random.default_rng(seed)
        self.buffer = ReplayBuffer(hyper.buffer_size, seed + 1)
        self.simhash = SimHash(GLOBAL_DIM + N_ACTIONS * ACTION_DIM, hyper.hash_bits, seed + 2)
        self.epsilon = hyper.eps_start
        self.steps = self.updates = 0
        self.episode_return = 0.0
        self.paid: dict[int, float] = {}  # per task: reward paid so far (claims pay the preview)
        self._last: tuple[State, int, float] | None = None
        self.losses: list[float] = []

    def q_values(self, states: Sequence[State]) -> np.ndarray:
        """Epsilon-greedy per task: with probability epsilon a task's row is random valid values, so the
        matching explores other vehicles and swap choices for it while the rest stay greedy."""
        with torch.no_grad():
            q: np.ndarray = self.net(*_batch(states)).numpy()
        for i, state in enumerate(states):
            if self.rng.random() < self.epsilon:
                q[i] = np.where(state.mask, self.rng.random(N_ACTIONS) * 10.0 + 1e3, -np.inf)
        return q

    def on_step(self, task: Task, slot: int, state: State, plan: Plan) -> None:
        forced = plan.swap and not state.mask[slot - 1]  # the no-swap slot of the same vehicle is masked
        direct_pick_s = self.now_s + float(state.action_features[slot, BATCH_COST_FEATURE]) * 100.0
        r = shaped_reward(plan, task, self.hyper.wait_scale_s, direct_pick_s if forced else None)
        paid = self.paid.get(task.task_id, 0.0)
        self.paid[task.task_id] = r
        reward = r - paid
        self.episode_return += reward
        reward += self.simhash.bonus(state, self.hyper.simhash_beta)
        if self._last is not None:
            s, a, rr = self._last
            self.buffer.add(s, a, rr, state)
        self._last = (state, slot, reward)
        self.steps += 1
        if self.steps >= self.hyper.warmup_steps and self.steps % self.hyper.update_every == 0:
            self._update()

    def end_episode(self) -> None:
        if self._last is not None:
            s, a, rr = self._last
            self.buffer.add(s, a, rr, None)
        self._last = None
        self.paid.clear()

    def _update(self) -> None:
        h = self.hyper
        g, f, m, a, r, g2, f2, m2, done = self.buffer.sample(h.batch_size)
        q = self.net(g, f, m).gather(1, a.unsqueeze(1)).squeeze(1)
        with torch.no_grad():
            best = self.net(g2, f2, m2).argmax(dim=1, keepdim=True)
            q_next = self.target(g2, f2, m2).gather(1, best).squeeze(1)
            target = r + h.gamma * (1.0 - done) * q_next  # terminal rows hold a valid dummy next mask
        loss = nn.functional.smooth_l1_loss(q, target)
        self.opt.zero_grad()
        loss.backward()  # type: ignore[no-untyped-call]
        nn.utils.clip_grad_norm_(self.net.parameters(), 10.0)
        self.opt.step()
        self.updates += 1
        self.losses.append(float(loss.item()))
        if self.updates % h.target_update == 0:
            self.target.load_state_dict(self.net.state_dict())


def training_instance(shop: ShopFloor, q: int, mean_interval_s: float, index: int,
                      n_tasks: int) -> tuple[tuple[Task, ...], tuple[float, ...]]:
    """des.instance from TRAIN_SEED_BASE streams, so no evaluation instance is trained on."""
    return instance(shop, q, mean_interval_s, index, n_tasks, seed_base=TRAIN_SEED_BASE)


@dataclass(slots=True)
class EpisodeLog:
    episode: int
    q: int
    lambda_s: float
    episode_return: float
    mean_tardiness_s: float
    epsilon: float
    steps: int


@dataclass(slots=True)
class TrainResult:
    net: DuelingQNet
    episodes: list[EpisodeLog] = field(default_factory=list)
    validation: list[tuple[int, float]] = field(default_factory=list)  # (episode, mean tardiness s)
    best_episode: int = 0
    wall_s: float = 0.0
    steps: int = 0
    hyper: dict[str, Any] = field(default_factory=dict)


VALIDATION_INDEX = 100_000  # validation instances: TRAIN_SEED_BASE streams from this index on


def validate(net: DuelingQNet, n_tasks: int, shop: ShopFloor = PAPER_SHOP_FLOOR,
             scenarios: Sequence[tuple[int, float]] = SCENARIOS) -> float:
    """Mean tardiness of the greedy policy over one held-out instance per scenario."""
    was_training = net.training
    strategy = Id3qnStrategy(net=net)
    out = []
    for q, lam in scenarios:
        tasks, soc = training_instance(shop, q, lam, VALIDATION_INDEX, n_tasks)
        out.append(Simulator(shop, tasks, soc).run(strategy).mean_tardiness_s)
    net.train(was_training)
    return float(np.mean(out))


def train(episodes: int, seed: int, n_tasks: int = 500, hyper: Hyper = Hyper(),
          scenarios: Sequence[tuple[int, float]] = SCENARIOS, shop: ShopFloor = PAPER_SHOP_FLOOR,
          validate_every: int = 0, validation_tasks: int = 300,
          checkpoint: Callable[[int, DuelingQNet], None] | None = None,
          progress: Callable[[EpisodeLog], None] | None = None) -> TrainResult:
    """Episodes cycle through `scenarios` (one model for every q and lambda) on fresh training instances.
    With validate_every > 0 the greedy policy is validated then and the best one is returned."""
    t0 = time.perf_counter()
    learner = _Learner(hyper, seed)
    result = TrainResult(learner.net, hyper=asdict(hyper))
    best = (math.inf, 0, {k: v.clone() for k, v in learner.net.state_dict().items()})
    decay = max(1, round(episodes * hyper.eps_decay_frac))
    order = np.random.default_rng(seed).permutation(len(scenarios))
    for ep in range(episodes):
        q, lam = scenarios[int(order[ep % len(scenarios)])]
        learner.epsilon = max(hyper.eps_end, hyper.eps_start - (hyper.eps_start - hyper.eps_end) * ep / decay)
        tasks, soc = training_instance(shop, q, lam, seed * 10_000 + ep, n_tasks)
        learner.episode_return, steps0 = 0.0, learner.steps
        sim = Simulator(shop, tasks, soc).run(learner)
        learner.end_episode()
        log = EpisodeLog(ep + 1, q, lam, learner.episode_return, sim.mean_tardiness_s, learner.epsilon,
                         learner.steps - steps0)
        result.episodes.append(log)
        if progress:
            progress(log)
        if validate_every and ((ep + 1) % validate_every == 0 or ep + 1 == episodes):
            score = validate(learner.net, validation_tasks, shop, scenarios)
            result.validation.append((ep + 1, score))
            if score < best[0]:
                best = (score, ep + 1, {k: v.clone() for k, v in learner.net.state_dict().items()})
            if checkpoint:
                checkpoint(ep + 1, learner.net)
    if validate_every:
        learner.net.load_state_dict(best[2])
        result.best_episode = best[1]
    else:
        result.best_episode = episodes
    learner.net.eval()
    result.wall_s = time.perf_counter() - t0
    result.steps = learner.steps
    return result


def random_policy_return(view_tasks: tuple[Task, ...], soc: tuple[float, ...], seed: int,
                         shop: ShopFloor = PAPER_SHOP_FLOOR) -> float:
    """Return (shaped reward, no bonus) of a uniformly random valid policy on one instance: the baseline."""
    learner = _Learner(Hyper(eps_start=1.0, eps_end=1.0, warmup_steps=10**12, simhash_beta=0.0), seed)
    learner.epsilon = 1.0
    Simulator(shop, view_tasks, soc).run(learner)
    return learner.episode_return


def greedy_return(net: DuelingQNet, tasks: tuple[Task, ...], soc: tuple[float, ...],
                  shop: ShopFloor = PAPER_SHOP_FLOOR) -> float:
    """Return (shaped reward) of the greedy policy of `net` on one instance."""
    learner = _Learner(Hyper(eps_start=0.0, eps_end=0.0, warmup_steps=10**12, simhash_beta=0.0), 0)
    learner.net.load_state_dict(net.state_dict())
    learner.epsilon = 0.0
    Simulator(shop, tasks, soc).run(learner)
    return learner.episode_return


CARD_EVAL_BEGIN = "<!-- id3qn-eval:begin -->"
CARD_EVAL_END = "<!-- id3qn-eval:end -->"


def plot_learning_curve(result: TrainResult, path: Path) -> Path:
    eps = [e.episode for e in result.episodes]
    fig = Figure(figsize=(7.5, 5.5))  # no pyplot: no backend state, Agg via savefig
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(eps, [e.episode_return for e in result.episodes], ".", ms=3, label="episode return (shaped)")
    ax1.set_ylabel("return")
    ax1.legend(loc="lower right")
    ax2.plot(eps, [e.mean_tardiness_s for e in result.episodes], ".", ms=3, label="training episode (exploring)")
    if result.validation:
        ve, vs = zip(*result.validation, strict=True)
        ax2.plot(ve, vs, "o-", label="validation, greedy (9 held-out instances)")
    ax2.set_yscale("log")
    ax2.set_xlabel("episode")
    ax2.set_ylabel("mean tardiness, s")
    ax2.legend(loc="upper right")
    fig.suptitle("ID3QN dispatch training (agv train dispatch)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def write_card(path: Path, result: TrainResult, command: str, seed: int, episodes: int, n_tasks: int) -> Path:
    """The model card; its evaluation section is filled by `agv eval dispatch` (update_card_evaluation)."""
    h = result.hyper
    val = ", ".join(f"{e}: {s:.2f}" for e, s in result.validation)
    text = "\n".join([
        "# ID3QN dispatcher (`id3qn_dispatch.pt`)", "",
        "Dueling double DQN with the SimHash count bonus that picks vehicle and battery swap of a task together",
        "(seed 000, section 3.4; design in `fleet_manager/dispatch/id3qn.py`, decisions 43 and 51). It scores",
        "every (task, vehicle, swap) triple at a decision point; the pending tasks are matched to the vehicles by",
        "linear_sum_assignment over the learned Q-values, whose advantage is residual to batch assignment's cost",
        "(the untrained network matches as batch assignment does). One model for the nine scenarios (q = 3, 4, 5",
        "vehicles; lambda = 80, 100, 120 s).", "",
        "## Training", "",
        f"- Command: `.venv/bin/{command}`",
        f"- Environment: `fleet_manager/dispatch` DES (decision 38), weights format {FORMAT_VERSION}, "
        f"torch {torch.__version__}, {n_tasks} tasks per episode",
        f"- Episodes: {episodes} (scenarios cycled in a seeded order, fresh instances from stream "
        f"{TRAIN_SEED_BASE}, disjoint from the evaluation's), {result.steps} policy steps",
        f"- Seed: {seed}; wall time {result.wall_s:.0f} s on 2 CPU cores (one torch thread)",
        f"- Shipped: the greedy policy validated best (episode {result.best_episode}); validation mean "
        f"tardiness by episode (s): {val}",
        "- Hyper-parameters: " + ", ".join(f"{k} {v}" for k, v in h.items()),
        "- Learning curve: `docs/figures/id3qn_learning_curve.png`", "",
        "## Evaluation", "", CARD_EVAL_BEGIN, "(run `agv eval dispatch`)", CARD_EVAL_END, ""])
    path.write_text(text)
    return path


def update_card_evaluation(path: Path, body: str) -> bool:
    """Replace the card's evaluation section; False when there is no card with the markers."""
    if not path.is_file():
        return False
    text = path.read_text()
    if CARD_EVAL_BEGIN not in text or CARD_EVAL_END not in text:
        return False
    head, rest = text.split(CARD_EVAL_BEGIN, 1)
    _, tail = rest.split(CARD_EVAL_END, 1)
    path.write_text(f"{head}{CARD_EVAL_BEGIN}\n{body}\n{CARD_EVAL_END}{tail}")
    return True
