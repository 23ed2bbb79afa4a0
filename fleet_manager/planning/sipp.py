"""Safe Interval Path Planning (Phillips and Likhachev, 2011) on a `LaneGraph` against a `ReservationTable`.

A search state is (node, safe interval of that node); its cost is the earliest tick the vehicle can
arrive there within that interval, having waited wherever that was needed. Waiting is only ever done
on a node, inside its safe interval; a lane is driven at the vehicle's speed in `travel_ticks(a, b)`.
A move a -> b from a state reached at tick t leaves at the first departure d >= t that (1) is still in
a's interval, (2) arrives (d + travel) inside the target interval of b, and (3) finds the lane free of
every other vehicle for [d, d + travel). The goal counts only in its last safe interval (the one that
lasts for ever), so a vehicle can stay there when it has arrived. With the exact travel-time heuristic
the first goal state popped is the earliest possible arrival.
"""

from __future__ import annotations

import heapq

from fleet_manager.planning.lane_graph import FOREVER, LaneGraph
from fleet_manager.planning.reservations import ReservationTable, Step, TimedPath

_State = tuple[str, int]  # (node, index of its safe interval)


def plan_path(
    graph: LaneGraph,
    table: ReservationTable,
    vehicle: str,
    start: str,
    goal: str,
    start_tick: int = 0,
    max_expansions: int = 200_000,
) -> TimedPath | None:
    """The earliest-arriving timed path from `start` (standing there at `start_tick`) to `goal` that
    conflicts with no other vehicle in `table`; None when there is none (or the search ran out).

    `vehicle`'s own holds in the table are ignored: the result is meant to replace them.
    """
    if not graph.has_node(start) or not graph.has_node(goal):
        raise ValueError(f"vehicle {vehicle}: start {start!r} or goal {goal!r} is not in the graph")
    h = graph.ticks_to(goal)
    if start not in h:
        return None
    intervals: dict[str, list[tuple[int, int]]] = {}

    def safe(node: str) -> list[tuple[int, int]]:
        got = intervals.get(node)
        if got is None:
            got = intervals[node] = table.safe_intervals(node, vehicle)
        return got

    first = next((i for i, (lo, hi) in enumerate(safe(start)) if lo <= start_tick <= hi), None)
    if first is None:
        return None  # somebody else holds the start now
    root: _State = (start, first)
    best: dict[_State, int] = {root: start_tick}
    parent: dict[_State, tuple[_State, int]] = {}  # state -> (previous state, departure tick from it)
    tie = 0
    frontier: list[tuple[int, int, int, _State]] = [(start_tick + h[start], h[start], tie, root)]
    expansions = 0
    closed: set[_State] = set()
    while frontier:
        _, _, _, state = heapq.heappop(frontier)
        if state in closed:
            continue  # a stale entry: the state was reached earlier since
        closed.add(state)
        node, index = state
        t = best[state]
        hi_u = safe(node)[index][1]
        if node == goal and hi_u >= FOREVER:
            return _unwind(vehicle, state, best, parent)
        expansions += 1
        if expansions > max_expansions:
            return None
        for nxt, travel in graph.moves(node):
            h_next = h.get(nxt)
            if h_next is None:
                continue
            earliest_arrival = t + travel
            latest_arrival = FOREVER if hi_u >= FOREVER else hi_u + travel
            for j, (lo_v, hi_v) in enumerate(safe(nxt)):
                if lo_v > latest_arrival:
                    break
                if hi_v < earliest_arrival:
                    continue
                depart = table.earliest_lane_departure(node, nxt, max(t, lo_v - travel), travel, vehicle)
                if depart > hi_u or depart + travel > hi_v:
                    continue
                arrival = depart + travel
                succ = (nxt, j)
                if succ not in closed and arrival < best.get(succ, FOREVER):
                    best[succ] = arrival
                    parent[succ] = (state, depart)
                    tie += 1
                    heapq.heappush(frontier, (arrival + h_next, h_next, tie, succ))
    return None


def _unwind(vehicle: str, goal_state: _State, best: dict[_State, int],
            parent: dict[_State, tuple[_State, int]]) -> TimedPath:
    steps = [Step(goal_state[0], best[goal_state], FOREVER)]
    state = goal_state
    while state in parent:
        prev, depart = parent[state]
        steps.append(Step(prev[0], best[prev], depart))
        state = prev
    steps.reverse()
    return TimedPath(vehicle, tuple(steps))
