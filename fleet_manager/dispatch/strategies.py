"""Dispatch strategies behind one interface. At every decision point (a task arrives, a vehicle falls idle
with tasks waiting) the simulator, or later the fleet manager, shows a strategy a FloorView and applies the
assignments it returns; it asks again until a strategy returns none, so a strategy may assign one task at a
time and see the result. A task left out stays pending. A learned dispatcher (ID3QN: vehicle and swap
together, the action a = {j, Y} of section 3.4.2) is one more class with the same `assign`."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from scipy.optimize import linear_sum_assignment

from fleet_manager.dispatch.model import AgvView, Assignment, FloorView, Task


class DispatchStrategy(Protocol):
    name: str

    def assign(self, view: FloorView) -> list[Assignment]: ...


def _with_needed_swap(view: FloorView, agv: AgvView, task: Task) -> Assignment:
    """The heuristics swap only when the threshold forces it (the paper's baselines carry no swap policy)."""
    return Assignment(task.task_id, agv.agv_id, view.needs_swap(agv, task))


class NearestIdle:
    """The oldest waiting task goes to the idle vehicle nearest (Manhattan) to its pick point; none idle: it waits."""

    name = "nearest"

    def assign(self, view: FloorView) -> list[Assignment]:
        idle = view.idle()
        if not view.pending or not idle:
            return []
        task = view.pending[0]
        dist = view.shop.distances_m
        agv = min(idle, key=lambda a: (dist[a.position][task.pick], a.agv_id))
        return [_with_needed_swap(view, agv, task)]


class Miwt:
    """Minimum waiting time, eq. (41): the vehicle with the least remaining loaded + unloaded + other time,
    busy or not (the task joins its list). Read literally: the travel to the pick point is not in it, and ties
    (several idle) go to the lowest id, as an argmin does. With ties broken by distance it would be NearestIdle
    exactly in this model (decision 'Dispatch model of seed 000')."""

    name = "miwt"

    def assign(self, view: FloorView) -> list[Assignment]:
        if not view.pending:
            return []
        task = view.pending[0]
        agv = min(view.agvs, key=lambda a: (a.remaining_s, a.agv_id))
        return [_with_needed_swap(view, agv, task)]


class BatchAssignment:
    """Rolling batch assignment: the oldest waiting tasks (at most one per vehicle) are matched to all vehicles,
    busy ones included, by linear_sum_assignment on the time until the vehicle stands at the pick point after
    its committed work. A swap the threshold forces is left out of the cost: every vehicle pays it sooner or
    later, and counting it made the matching shun low-SoC vehicles (5-11 s more mean tardiness, instance 0).
    Only the pairs whose vehicle is idle are committed; a task matched to a busy vehicle waits for the next
    decision point and is matched again then."""

    name = "batch"

    @staticmethod
    def cost_matrix_s(view: FloorView, tasks: tuple[Task, ...], agvs: tuple[AgvView, ...]) -> np.ndarray:
        cost = np.empty((len(tasks), len(agvs)))
        for i, task in enumerate(tasks):
            for j, agv in enumerate(agvs):
                cost[i, j] = view.preview(agv, task, swap=False).pick_arrival_s - view.now_s
        return cost

    def assign(self, view: FloorView) -> list[Assignment]:
        tasks = view.pending[: len(view.agvs)]
        if not tasks or not view.idle():
            return []
        rows, cols = linear_sum_assignment(self.cost_matrix_s(view, tasks, view.agvs))
        return [_with_needed_swap(view, view.agvs[c], tasks[r]) for r, c in zip(rows, cols, strict=True)
                if view.agvs[c].busy_until_s <= view.now_s]


STRATEGIES: dict[str, type[DispatchStrategy]] = {"nearest": NearestIdle, "miwt": Miwt, "batch": BatchAssignment}
