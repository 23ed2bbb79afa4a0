"""Dispatch strategies on hand-built floor views: MIWT's choice by hand, the batch assignment against brute force."""

from __future__ import annotations

import itertools

import numpy as np

from fleet_manager.dispatch.model import AgvView, FloorView, Task, due_date_s
from fleet_manager.dispatch.shop_floor import PAPER_SHOP_FLOOR as SHOP
from fleet_manager.dispatch.strategies import BatchAssignment, Miwt, NearestIdle

FULL_AS = SHOP.battery_capacity_as


def _agv(agv_id: int, position: int, busy_until_s: float, now_s: float, soc: float = 1.0) -> AgvView:
    left = max(0.0, busy_until_s - now_s)
    return AgvView(agv_id, position, busy_until_s, soc * FULL_AS, 0.0, 0.0, left, FULL_AS)


def _task(task_id: int, arrival_s: float, pick: int, drop: int) -> Task:
    return Task(task_id, arrival_s, pick, drop, 600.0, due_date_s(SHOP, arrival_s, pick, drop))


def _view(now_s: float, tasks: list[Task], agvs: list[AgvView]) -> FloorView:
    return FloorView(SHOP, now_s, tuple(tasks), tuple(agvs), ())


def test_miwt_takes_the_least_remaining_time_not_the_nearest() -> None:
    # Task from W1 (2, 4) to M1 (12, 4) at t = 100 s. AGV 0 stands at W1 but is busy for 200 s more; AGV 1 at
    # M10 (44, 20, 58 m away) is free in 50 s; AGV 2 in 120 s. Remaining times 200, 50, 120: MIWT picks AGV 1.
    now = 100.0
    task = _task(0, now, 0, 2)
    agvs = [_agv(0, 0, 300.0, now), _agv(1, 11, 150.0, now), _agv(2, 5, 220.0, now)]
    assert SHOP.distances_m[11][0] == 58.0
    chosen = Miwt().assign(_view(now, [task], agvs))
    assert [(a.task_id, a.agv_id, a.swap) for a in chosen] == [(0, 1, False)]
    assert NearestIdle().assign(_view(now, [task], agvs)) == []  # nobody idle: the task waits
    # Two idle vehicles: remaining 0 for both, argmin keeps the lowest id even though AGV 2 is nearer.
    idle = [_agv(0, 11, 0.0, now), _agv(1, 5, 120.0, now), _agv(2, 1, 90.0, now)]
    assert Miwt().assign(_view(now, [task], idle))[0].agv_id == 0
    assert NearestIdle().assign(_view(now, [task], idle))[0].agv_id == 2


def test_miwt_asks_for_a_swap_only_when_the_threshold_forces_it() -> None:
    now = 0.0
    task = _task(0, now, 0, 11)  # W1 -> M10: 58 m loaded, then 28 m to the swap station
    low = [_agv(0, SHOP.swap_index, 0.0, now, soc=0.06)]
    assert Miwt().assign(_view(now, [task], low))[0].swap
    assert not Miwt().assign(_view(now, [task], [_agv(0, SHOP.swap_index, 0.0, now, soc=0.5)]))[0].swap


def _brute_force(cost: np.ndarray) -> list[list[tuple[int, int]]]:
    """Every optimal matching of the rows (tasks, never more than the columns) to distinct columns."""
    n_rows, n_cols = cost.shape
    totals = {cols: float(sum(cost[r, c] for r, c in enumerate(cols)))
              for cols in itertools.permutations(range(n_cols), n_rows)}
    best = min(totals.values())
    return [list(enumerate(cols)) for cols, total in totals.items() if total <= best + 1e-6]


def test_batch_assignment_equals_brute_force() -> None:
    now = 1000.0
    unique_cases = 0
    for seed in range(60):
        rng = np.random.default_rng(seed)
        n_agvs, n_tasks = int(rng.integers(1, 5)), int(rng.integers(1, 7))
        agvs = [_agv(j, int(rng.integers(0, 13)), now + float(rng.choice([0.0, rng.uniform(1.0, 200.0)])), now)
                for j in range(n_agvs)]
        picks = rng.integers(0, 12, n_tasks)
        tasks = [_task(i, now - 10.0 * (n_tasks - i), int(p), int((p + rng.integers(1, 12)) % 12))
                 for i, p in enumerate(picks)]
        view = _view(now, tasks, agvs)
        considered = tuple(tasks[:n_agvs])  # the oldest, at most one per vehicle
        optima = _brute_force(BatchAssignment.cost_matrix_s(view, considered, view.agvs))
        idle_ids = {a.agv_id for a in view.idle()}
        got = {(a.task_id, a.agv_id) for a in BatchAssignment().assign(view)}
        # only pairs with an idle vehicle are committed; they are those of an optimal matching
        candidates = [{(considered[r].task_id, c) for r, c in pairs if c in idle_ids} for pairs in optima]
        assert got in candidates, (seed, got, candidates)
        unique_cases += len(optima) == 1 and bool(idle_ids)
    assert unique_cases >= 20  # 26 of the 60 have one optimum and an idle vehicle: there the comparison is strict
