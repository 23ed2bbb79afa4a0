"""Deadlocks among vehicles that block each other, found on the wait-for graph, and their resolution.

The executor adds an edge waiter -> blocker whenever a vehicle cannot go on because of another one:
in execution, the vehicle that stands on (or is due first at) the node or lane it needs next; in
planning, the vehicles standing for ever on the nodes its route would have to pass (`blockers_of`).
A cycle is a deadlock: nobody in it moves unless one gives way. The resolution sends the cycle's
lowest-priority vehicle (it may pass to the next-lowest when it finds no way out) to a siding: the
nearest node that no other vehicle stands on or needs, planned with SIPP around everyone else's
reservations; once it has left, the others can plan through the node it held.
"""

from __future__ import annotations

import heapq
from collections.abc import Collection, Mapping
from dataclasses import dataclass

from fleet_manager.planning.lane_graph import FOREVER, LaneGraph
from fleet_manager.planning.reservations import ReservationTable, TimedPath
from fleet_manager.planning.sipp import plan_path

# A node somebody stands on for ever costs this much more to pass than its travel, so the route that
# `blockers_of` finds goes through as few of them as it can.
_BLOCKED_PENALTY_TICKS = 10**6


class WaitForGraph:
    def __init__(self) -> None:
        self._edges: dict[str, set[str]] = {}

    def add(self, waiter: str, blocker: str) -> None:
        self._edges.setdefault(waiter, set()).add(blocker)
        self._edges.setdefault(blocker, set())

    def clear(self) -> None:
        self._edges.clear()

    def blockers(self, waiter: str) -> set[str]:
        return set(self._edges.get(waiter, ()))

    def deadlocks(self) -> list[list[str]]:
        """The strongly connected groups of vehicles that wait on each other (Tarjan), each sorted;
        a vehicle waiting on itself is one too."""
        index: dict[str, int] = {}
        low: dict[str, int] = {}
        on_stack: set[str] = set()
        stack: list[str] = []
        groups: list[list[str]] = []
        counter = 0
        for root in sorted(self._edges):
            if root in index:
                continue
            # Iterative Tarjan: (vertex, iterator over its successors).
            work = [(root, iter(sorted(self._edges[root])))]
            index[root] = low[root] = counter
            counter += 1
            stack.append(root)
            on_stack.add(root)
            while work:
                v, successors = work[-1]
                advanced = False
                for w in successors:
                    if w not in index:
                        index[w] = low[w] = counter
                        counter += 1
                        stack.append(w)
                        on_stack.add(w)
                        work.append((w, iter(sorted(self._edges[w]))))
                        advanced = True
                        break
                    if w in on_stack:
                        low[v] = min(low[v], index[w])
                if advanced:
                    continue
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    group = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        group.append(w)
                        if w == v:
                            break
                    if len(group) > 1 or v in self._edges[v]:
                        groups.append(sorted(group))
        return sorted(groups)


def blockers_of(graph: LaneGraph, table: ReservationTable, vehicle: str, start: str, goal: str) -> list[str]:
    """The vehicles standing for ever on the route from `start` to `goal` that passes fewest of them:
    whom a vehicle that found no plan waits for."""
    holders = {n: v for n, v in table.forever_holders().items() if v != vehicle}
    cost = {start: 0}
    parent: dict[str, str] = {}
    frontier = [(0, start)]
    while frontier:
        c, node = heapq.heappop(frontier)
        if node == goal:
            break
        if c > cost[node]:
            continue
        for nxt, travel in graph.moves(node):
            nc = c + travel + (_BLOCKED_PENALTY_TICKS if nxt in holders else 0)
            if nc < cost.get(nxt, FOREVER):
                cost[nxt] = nc
                parent[nxt] = node
                heapq.heappush(frontier, (nc, nxt))
    if goal not in cost:
        return []
    route = [goal]
    while route[-1] in parent:
        route.append(parent[route[-1]])
    return sorted({holders[n] for n in route if n in holders})


@dataclass(frozen=True)
class Resolution:
    vehicle: str  # the one that gave way
    siding: str
    path: TimedPath


def resolve_deadlock(
    graph: LaneGraph,
    table: ReservationTable,
    cycle: Collection[str],
    priority: Mapping[str, int],
    positions: Mapping[str, str],
    start_tick: int,
    needed: Collection[str] = (),
    max_sidings: int = 12,
) -> Resolution | None:
    """Move one vehicle of `cycle` out of the way and reserve its path in `table`.

    `priority`: lower number = more important; the least important vehicle gives way first.
    `positions`: the node each vehicle of the cycle stands on now. `needed`: nodes a siding must not be
    (other vehicles' goals, the cycle's routes). Tries the `max_sidings` nearest candidates per vehicle;
    None when no vehicle of the cycle can get out of the way (the deadlock stays, and is reported).
    """
    forever = table.forever_holders()
    for vehicle in sorted(cycle, key=lambda v: (-priority.get(v, 0), v)):
        here = positions[vehicle]
        by_travel = sorted(graph.ticks_to(here).items(), key=lambda kv: (kv[1], kv[0]))
        tried = 0
        for node, _ in by_travel:
            if node == here or node in needed or (node in forever and forever[node] != vehicle):
                continue
            tried += 1
            path = plan_path(graph, table, vehicle, here, node, start_tick)
            if path is not None:
                table.reserve(path)
                return Resolution(vehicle, node, path)
            if tried >= max_sidings:
                break
    return None
