"""A discrete-event model of seed 000's shop floor. Events are task arrivals (a seeded Poisson process) and
vehicles falling idle while tasks wait; at each one the strategy is asked for assignments. A committed task
is planned in closed form (Manhattan legs at Vml, Lt to load and to unload, the swap station booked first-fit,
one vehicle at a time, Tr per swap), so every time and charge is exact when the decision is made. A decision
that would take a vehicle below the SoC threshold gets a swap first (counted as forced)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from fleet_manager.dispatch.model import AgvView, Assignment, FloorView, Plan, Segment, Task, due_date_s, plan_task
from fleet_manager.dispatch.shop_floor import ShopFloor
from fleet_manager.dispatch.strategies import DispatchStrategy

SEED_BASE = 6000  # issue 6; instance streams are derived from (SEED_BASE, lambda, instance[, q])


def generate_tasks(shop: ShopFloor, n_tasks: int, mean_interval_s: float,
                   seed: int | Sequence[int]) -> tuple[Task, ...]:
    """Section 5.1: intervals ~ Exp(mean lambda), pick and drop uniform over the stations and distinct, part
    weight uniform over the five classes, due date by eq. (41)."""
    rng = np.random.default_rng(seed)
    arrivals = np.cumsum(rng.exponential(mean_interval_s, n_tasks))
    m = len(shop.stations)
    picks = rng.integers(0, m, n_tasks)
    drops = (picks + rng.integers(1, m, n_tasks)) % m  # uniform over the other m - 1 stations
    weights = rng.choice(np.asarray(shop.part_weights_kg), n_tasks)
    return tuple(Task(i, float(at), int(p), int(d), float(w), due_date_s(shop, float(at), int(p), int(d)))
                 for i, (at, p, d, w) in enumerate(zip(arrivals, picks, drops, weights, strict=True)))


def instance(shop: ShopFloor, n_agvs: int, mean_interval_s: float, index: int,
             n_tasks: int, seed_base: int = SEED_BASE) -> tuple[tuple[Task, ...], tuple[float, ...]]:
    """Instance `index` of scenario (q, lambda): the tasks depend on (lambda, index) only, so the three fleet
    sizes see the same task streams; the initial SoC of each vehicle on q too. Another `seed_base` gives
    disjoint streams (training)."""
    tasks = generate_tasks(shop, n_tasks, mean_interval_s, (seed_base, round(mean_interval_s), index))
    lo, hi = shop.initial_soc_range
    soc = np.random.default_rng((seed_base, round(mean_interval_s), index, n_agvs)).uniform(lo, hi, n_agvs)
    return tasks, tuple(float(s) for s in soc)


@dataclass(slots=True)
class _Agv:
    agv_id: int
    position: int
    busy_until_s: float
    charge_as: float
    segments: list[Segment] = field(default_factory=list)

    def view(self, now_s: float, capacity_as: float) -> AgvView:
        self.segments = [s for s in self.segments if s.end_s > now_s]
        left = {"unloaded": 0.0, "loaded": 0.0, "other": 0.0}
        for s in self.segments:
            left[s.kind] += s.end_s - max(s.start_s, now_s)
        return AgvView(self.agv_id, self.position, self.busy_until_s, self.charge_as,
                       left["loaded"], left["unloaded"], left["other"], capacity_as)


@dataclass(frozen=True, slots=True)
class SimResult:
    plans: tuple[Plan, ...]  # in task order
    forced_swaps: int
    decisions: int
    min_charge_as: float

    @property
    def mean_tardiness_s(self) -> float:
        return sum(p.tardiness_s for p in self.plans) / len(self.plans)

    @property
    def mean_unloaded_as(self) -> float:
        """Table 7's figure: unloaded-travel energy per task (to the swap station and to the pick point)."""
        return sum(p.unloaded_as for p in self.plans) / len(self.plans)

    @property
    def swaps(self) -> int:
        return sum(p.swap for p in self.plans)


class Simulator:
    def __init__(self, shop: ShopFloor, tasks: Sequence[Task], initial_soc: Sequence[float]) -> None:
        if any(not shop.soc_threshold < s <= 1.0 for s in initial_soc):
            raise ValueError(f"initial SoC must lie in ({shop.soc_threshold}, 1]: {list(initial_soc)}")
        self.shop = shop
        self.tasks = tuple(sorted(tasks, key=lambda t: (t.arrival_s, t.task_id)))
        self.initial_soc = tuple(initial_soc)

    def run(self, strategy: DispatchStrategy) -> SimResult:
        shop, cap = self.shop, self.shop.battery_capacity_as
        agvs = [_Agv(j, shop.swap_index, 0.0, s * cap) for j, s in enumerate(self.initial_soc)]
        bookings: list[tuple[float, float]] = []
        pending: dict[int, Task] = {}  # insertion order = arrival order
        plans: dict[int, Plan] = {}
        forced = decisions = 0
        min_charge = min(a.charge_as for a in agvs)
        now, nxt = 0.0, 0
        while nxt < len(self.tasks) or pending:
            next_arrival = self.tasks[nxt].arrival_s if nxt < len(self.tasks) else math.inf
            next_idle = min((a.busy_until_s for a in agvs if a.busy_until_s > now), default=math.inf) \
                if pending else math.inf
            t = min(next_arrival, next_idle)
            if t == math.inf:
                raise RuntimeError(f"{strategy.name} leaves {len(pending)} tasks waiting with every vehicle idle")
            now = max(now, t)
            while nxt < len(self.tasks) and self.tasks[nxt].arrival_s <= now:
                pending[self.tasks[nxt].task_id] = self.tasks[nxt]
                nxt += 1
            bookings = [b for b in bookings if b[1] > now]
            while pending:
                view = FloorView(shop, now, tuple(pending.values()), tuple(a.view(now, cap) for a in agvs),
                                 tuple(bookings))
                chosen = strategy.assign(view)
                if not chosen:
                    break
                for a in chosen:
                    plan, was_forced = self._commit(a, pending, agvs, bookings, now)
                    plans[a.task_id] = plan
                    forced += was_forced
                    decisions += 1
                    min_charge = min(min_charge, plan.min_charge_as)
        return SimResult(tuple(plans[t.task_id] for t in self.tasks), forced, decisions, min_charge)

    def _commit(self, a: Assignment, pending: dict[int, Task], agvs: list[_Agv],
                bookings: list[tuple[float, float]], now: float) -> tuple[Plan, bool]:
        task = pending.pop(a.task_id, None)
        if task is None:
            raise ValueError(f"assignment of task {a.task_id}, which is not pending")
        if not 0 <= a.agv_id < len(agvs):
            raise ValueError(f"assignment to vehicle {a.agv_id}, which does not exist")
        agv = agvs[a.agv_id]
        view = agv.view(now, self.shop.battery_capacity_as)
        plan = plan_task(self.shop, view, task, a.swap, now, tuple(bookings))
        was_forced = not plan.feasible and not a.swap
        if was_forced:
            plan = plan_task(self.shop, view, task, True, now, tuple(bookings))
        if not plan.feasible:
            raise RuntimeError(f"task {task.task_id} cannot be done within the SoC threshold even after a swap")
        if plan.swap_start_s is not None:
            bookings.append((plan.swap_start_s, plan.swap_start_s + self.shop.swap_time_s))
            bookings.sort()
        agv.position, agv.busy_until_s, agv.charge_as = task.drop, plan.completion_s, plan.charge_after_as
        agv.segments.extend(plan.segments)
        return plan, was_forced
