"""Prioritised planning: vehicles planned one after another with SIPP, each around those before it.

Classic prioritised planning: a vehicle not yet planned holds only its start at the start tick, so the
ones before it plan as if it were not there and it must get out of their way (SIPP gives its start a
safe interval that ends when the first of them comes by). When that fails, the same order is tried with
everyone not yet planned standing on its start for ever; if failures remain, they are moved to the front
of the order, the others shuffled (seeded), and all planned again, at most `max_attempts` times. If
failures are left, one last pass plans in the best order found with every vehicle not yet planned standing on its
start for ever: what that pass plans can be executed with the failures left where they are, so the
result is conflict-free even when it is partial, and it names the vehicles that have no plan.
"""

from __future__ import annotations

import random
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

from fleet_manager.planning.lane_graph import LaneGraph
from fleet_manager.planning.reservations import ReservationTable, Step, TimedPath
from fleet_manager.planning.sipp import plan_path


@dataclass(frozen=True)
class Request:
    vehicle: str
    start: str
    goal: str


@dataclass
class PlanResult:
    paths: dict[str, TimedPath]
    failed: list[str]  # vehicles without a plan: they stay on their start
    order: list[str]  # the priority order that produced this result, highest first
    attempts: int
    planning_s: float
    table: ReservationTable = field(repr=False)

    @property
    def ok(self) -> bool:
        return not self.failed

    def makespan_ticks(self) -> int:
        return max((p.arrival for p in self.paths.values()), default=0)


def default_order(graph: LaneGraph, requests: Sequence[Request]) -> list[str]:
    """Longest trip first (its route has the fewest alternatives left if planned last), then by id."""
    def trip(r: Request) -> int:
        return graph.ticks_to(r.goal).get(r.start, 0)

    return [r.vehicle for r in sorted(requests, key=lambda r: (-trip(r), r.vehicle))]


def plan_prioritized(
    graph: LaneGraph,
    requests: Sequence[Request],
    order: Sequence[str] | None = None,
    start_tick: int = 0,
    max_attempts: int = 5,
    base: ReservationTable | None = None,
    max_expansions: int = 200_000,
    seed: int = 0,
) -> PlanResult:
    """Plan every request, highest priority first; `base` holds vehicles outside the set (copied)."""
    by_vehicle = {r.vehicle: r for r in requests}
    if len(by_vehicle) != len(requests):
        raise ValueError("one request per vehicle")
    for what in ("start", "goal"):
        seen = [getattr(r, what) for r in requests]
        if len(set(seen)) != len(seen):
            raise ValueError(f"two vehicles share a {what} node")
    order = list(order) if order is not None else default_order(graph, requests)
    if sorted(order) != sorted(by_vehicle):
        raise ValueError("the order must name every requested vehicle once")
    t0 = time.perf_counter()
    best: PlanResult | None = None
    for attempt in range(1, max_attempts + 1):
        result = _one_pass(graph, by_vehicle, order, start_tick, base, max_expansions, park_for_ever=False)
        result.attempts = attempt
        if best is None or len(result.failed) < len(best.failed):
            best = result
        if not result.ok:
            # The same order with everyone unplanned standing still for ever: harder to plan, but what it
            # plans never runs over a vehicle; with no failure left it is a solution too.
            hard = _one_pass(graph, by_vehicle, order, start_tick, base, max_expansions, park_for_ever=True)
            if hard.ok:
                result = hard
        if result.ok:
            result.attempts = attempt
            result.planning_s = time.perf_counter() - t0
            return result
        failed = set(result.failed)
        rest = [v for v in order if v not in failed]
        random.Random(seed + attempt).shuffle(rest)  # a new order for the rest breaks the old pattern
        order = result.failed + rest
    assert best is not None
    final = _one_pass(graph, by_vehicle, best.order, start_tick, base, max_expansions, park_for_ever=True)
    final.attempts = max_attempts + 1
    final.planning_s = time.perf_counter() - t0
    return final


def _one_pass(
    graph: LaneGraph,
    by_vehicle: dict[str, Request],
    order: list[str],
    start_tick: int,
    base: ReservationTable | None,
    max_expansions: int,
    park_for_ever: bool,
) -> PlanResult:
    table = base.copy() if base is not None else ReservationTable()
    for r in by_vehicle.values():
        if park_for_ever:
            table.park(r.vehicle, r.start, start_tick)
        else:
            table.reserve(TimedPath(r.vehicle, (Step(r.start, start_tick, start_tick),)))
    paths: dict[str, TimedPath] = {}
    failed: list[str] = []
    for vehicle in order:
        r = by_vehicle[vehicle]
        path = plan_path(graph, table, vehicle, r.start, r.goal, start_tick, max_expansions)
        if path is None:
            failed.append(vehicle)
            if not park_for_ever:
                table.release(vehicle)  # it stays, unplanned: later vehicles need not avoid its start tick
        else:
            table.reserve(path)
            paths[vehicle] = path
    return PlanResult(paths, failed, list(order), 1, 0.0, table)
