"""Hazardous loads: the overlap ratio of seed 001 and a route planner that keeps a separation from the others.

Overlap (the paper's "cover" count, section 5.2): at every step of the hazardous vehicle, the points within
two hops of its current point (its neighbours and their neighbours, which include the point itself) are
compared with the points the other vehicles stand on; each other vehicle standing there is one overlap
(two vehicles on one point are two). A step is one tick of the hazardous vehicle: a jump (the paper's
step), or a wait where waiting is allowed. A run's overlaps are summed over its steps 1..k (the start is
not a step). The overlap ratio is the total over runs divided by the total steps: the paper's 8.973 % and
5.860 % are exactly its mean overlaps over its mean steps (3.39 / 37.78, 2.45 / 41.81).

The separation is configurable: `hops` (the paper's two) or `metres` along the lanes; `separation_zones`
gives, for every node, the nodes closer than that. Both are symmetric, so "another vehicle's node is in
my zone" and "my node is in its zone" are the same test.

The planner (`plan_hazard_route`) is an A* search in space and time over (node, tick), one tick per move or
wait. A tick costs 1, plus `overlap_penalty_ticks` for every other vehicle predicted within the
separation; with `hard=True` such states are forbidden instead, and when no separated path exists within
the horizon (or the search runs past `max_expansions`; with `must_reach`, when no separated path reaches the
goal within it) it falls back to the penalised search. Predictions
come from the others' known timed routes (`RoutePrediction`: the fleet manager planned them) or, where
unknown, from their observed motion (`ConstantVelocityPrediction`). Predictions are not trusted past
`horizon_ticks`: a state at the horizon ends the search with the remaining free travel time as its cost,
so a short horizon gives a receding-horizon planner that is replanned every tick.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from fleet_manager.planning.lane_graph import FOREVER, LaneGraph
from fleet_manager.planning.reservations import Step, TimedPath

Zones = Mapping[str, frozenset[str]]


def separation_zones(graph: LaneGraph, hops: int | None = 2, metres: float | None = None) -> dict[str, frozenset[str]]:
    """For every node, the nodes within `hops` jumps (or, with `metres`, within that distance along the
    lanes, inclusive). Exactly one of the two must be given."""
    if (hops is None) == (metres is None):
        raise ValueError("give the separation in hops or in metres, not both")
    zones: dict[str, frozenset[str]] = {}
    for source in graph.nodes():
        dist: dict[str, float] = {source: 0.0}
        frontier = [(0.0, source)]
        limit = float(hops) if hops is not None else float(metres or 0.0)
        while frontier:
            d, node = heapq.heappop(frontier)
            if d > dist[node]:
                continue
            for nxt, _ in graph.moves(node):
                nd = d + (1.0 if hops is not None else graph.length_m(node, nxt))
                if nd <= limit + 1e-9 and nd < dist.get(nxt, math.inf):
                    dist[nxt] = nd
                    heapq.heappush(frontier, (nd, nxt))
        zones[source] = frozenset(dist)
    return zones


def overlaps_at(node: str, others: Sequence[str], zones: Zones) -> int:
    """How many of the other vehicles (their nodes) stand within the separation of `node`."""
    zone = zones[node]
    return sum(1 for o in others if o in zone)


def run_overlaps(hazard: Sequence[str], others: Sequence[Sequence[str]], zones: Zones) -> int:
    """Total overlaps of one run: `hazard[t]` is the hazardous vehicle's node at tick t (t = 0 the start),
    `others[v][t]` vehicle v's (its last node held after its end); steps 1..len(hazard)-1 count."""
    return sum(overlaps_at(hazard[t], [o[min(t, len(o) - 1)] for o in others], zones) for t in range(1, len(hazard)))


def overlap_ratio(runs: Sequence[tuple[int, int]]) -> float:
    """The paper's overlap ratio over runs given as (steps, overlaps): total overlaps / total steps."""
    steps = sum(s for s, _ in runs)
    return sum(o for _, o in runs) / steps if steps else 0.0


# --- predictions of the other vehicles ------------------------------------------------------------


class Prediction(Protocol):
    def nodes_at(self, tick: int) -> list[frozenset[str]]:
        """For each other vehicle, the nodes it may occupy at `tick` (empty: unknown, ignored)."""
        ...


class RoutePrediction:
    """The others' timed routes, known to the fleet manager. A vehicle on a lane at a tick may be at either
    end; before its first step it stands at its start, after the last at its goal."""

    def __init__(self, paths: Sequence[TimedPath]) -> None:
        self._paths = list(paths)

    @staticmethod
    def at(path: TimedPath, tick: int) -> frozenset[str]:
        steps = path.steps
        if tick <= steps[0].arrive:
            return frozenset((steps[0].node,))
        for a, b in itertools.pairwise(steps):
            if a.arrive <= tick <= a.depart:
                return frozenset((a.node,))
            if a.depart < tick < b.arrive:
                return frozenset((a.node, b.node))
        return frozenset((steps[-1].node,))

    def nodes_at(self, tick: int) -> list[frozenset[str]]:
        return [self.at(p, tick) for p in self._paths]


class TrajectoryPrediction:
    """The others' node at every tick, `positions[v][tick]` (the last one held after the end)."""

    def __init__(self, positions: Sequence[Sequence[str]]) -> None:
        self._positions = positions

    def nodes_at(self, tick: int) -> list[frozenset[str]]:
        return [frozenset((p[min(tick, len(p) - 1)],)) for p in self._positions]


class RouteSetPrediction:
    """Each other vehicle may be anywhere on its remaining route at any tick: a plan kept clear of it is
    clear of the whole route, whenever that vehicle gets where (the fleet manager's dispatch, which
    knows the others' routes but not when they will be held up)."""

    def __init__(self, routes: Sequence[Sequence[str]]) -> None:
        self._routes = [frozenset(r) for r in routes]

    def nodes_at(self, tick: int) -> list[frozenset[str]]:
        return list(self._routes)


class ConstantVelocityPrediction:
    """The others' motion extrapolated from what was observed up to `now`: each keeps its jump rate (jumps
    over the last `window_ticks`) and its heading; it goes straight on where the graph lets it and may take
    any branch but the one it came from where it cannot (a corner, the head of a T). A vehicle not seen to
    move is predicted to stand. `observed[v][t]` is vehicle v's node at tick t = 0..now."""

    def __init__(self, graph: LaneGraph, observed: Sequence[Sequence[str]], window_ticks: int = 10) -> None:
        self._graph = graph
        self._now = min(len(o) for o in observed) - 1 if observed else 0
        self._vehicles: list[tuple[str, str | None, float]] = []  # (node now, node before its last jump, rate)
        for track in observed:
            here = track[self._now]
            previous = next((track[t] for t in range(self._now - 1, -1, -1) if track[t] != here), None)
            lo = max(0, self._now - window_ticks)
            jumps = sum(1 for t in range(lo, self._now) if track[t] != track[t + 1])
            rate = jumps / (self._now - lo) if self._now > lo else 0.0
            self._vehicles.append((here, previous, rate))
        self._cache: dict[tuple[int, int], frozenset[str]] = {}
        self._frontiers = [[frozenset({(here, previous)})] for here, previous, _ in self._vehicles]

    def _ahead(self, v: int, jumps: int) -> frozenset[str]:
        """Vehicle v's possible nodes after `jumps` jumps; frontiers are kept, so each jump is expanded once."""
        frontiers = self._frontiers[v]
        while len(frontiers) <= jumps:
            last = frontiers[-1]
            grown: set[tuple[str, str | None]] = set()
            for node, came_from in last:
                for succ in self._successors(node, came_from):
                    grown.add((succ, node))
            frontiers.append(frozenset(grown) or last)
        return frozenset(n for n, _ in frontiers[jumps])

    def _successors(self, node: str, came_from: str | None) -> list[str]:
        options = [m for m, _ in self._graph.moves(node) if m != came_from]
        if came_from is None or not self._graph.positions_m:
            return options
        x, y = self._graph.positions_m[node]
        px, py = self._graph.positions_m[came_from]
        hx, hy = x - px, y - py
        norm = math.hypot(hx, hy) or 1.0
        straight = []
        for m in options:
            mx, my = self._graph.positions_m[m]
            d = math.hypot(mx - x, my - y) or 1.0
            if ((mx - x) * hx + (my - y) * hy) / (d * norm) > 0.9:
                straight.append(m)
        return straight or options

    def nodes_at(self, tick: int) -> list[frozenset[str]]:
        k = max(0, tick - self._now)
        out = []
        for v, (here, previous, rate) in enumerate(self._vehicles):
            jumps = int(rate * k + 0.5)
            key = (v, jumps)
            got = self._cache.get(key)
            if got is None:
                got = self._cache[key] = self._ahead(v, jumps) if previous is not None else frozenset((here,))
            out.append(got)
        return out


# --- the planner ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class HazardPlan:
    path: TimedPath
    reached_goal: bool  # False: the path ends at the horizon, on the way
    predicted_overlaps: int  # over the path's ticks, by the prediction it was planned with
    separated: bool  # no predicted overlap: the hard search found it
    fallback: bool  # the hard search found nothing and the penalised search planned it
    expansions: int = field(default=0, compare=False)


class _Exposure:
    """Per tick, how many other vehicles are predicted within the separation of each node."""

    def __init__(self, prediction: Prediction, zones: Zones) -> None:
        self._prediction = prediction
        self._zones = zones
        self._by_tick: dict[int, dict[str, int]] = {}

    def at(self, node: str, tick: int) -> int:
        counts = self._by_tick.get(tick)
        if counts is None:
            counts = {}
            for options in self._prediction.nodes_at(tick):
                near: set[str] = set()
                for n in options:
                    near |= self._zones[n]
                for n in near:
                    counts[n] = counts.get(n, 0) + 1
            self._by_tick[tick] = counts
        return counts.get(node, 0)


def plan_hazard_route(
    graph: LaneGraph,
    start: str,
    goal: str,
    prediction: Prediction,
    zones: Zones,
    start_tick: int = 0,
    horizon_ticks: int = 200,
    hard: bool = True,
    overlap_penalty_ticks: float = 10.0,
    allow_wait: bool = True,
    must_reach: bool = False,
    max_expansions: int = 100_000,
    vehicle: str = "hazard",
) -> HazardPlan:
    """The cheapest timed path from `start` (there at `start_tick`) to `goal`, or to the horizon on the way.

    See the module's docstring for the cost. With `must_reach` the horizon is a deadline: a separated plan
    that only gets to the horizon counts as none, and the penalised search plans one that reaches the goal
    (without it a separated plan to the horizon is taken: the receding-horizon use, replanned every tick).
    Raises ValueError if the goal cannot be reached at all.
    """
    h = graph.ticks_to(goal)
    if start not in h:
        raise ValueError(f"{goal!r} cannot be reached from {start!r}")
    exposure = _Exposure(prediction, zones)
    if hard:
        plan = _search(graph, start, goal, exposure, start_tick, horizon_ticks, None, allow_wait, max_expansions,
                       vehicle, h)
        if plan is not None and (plan.reached_goal or not must_reach):
            return plan
    plan = _search(graph, start, goal, exposure, start_tick, horizon_ticks, overlap_penalty_ticks, allow_wait,
                   max_expansions, vehicle, h)
    if plan is None:  # the penalised search only fails by running out of expansions: take the shortest path
        plan = _search(graph, start, goal, exposure, start_tick, horizon_ticks, 0.0, allow_wait, FOREVER, vehicle, h)
    if plan is None:
        raise AssertionError("a search without separation cannot fail on a connected pair")
    return HazardPlan(plan.path, plan.reached_goal, plan.predicted_overlaps, plan.predicted_overlaps == 0,
                      hard, plan.expansions)


def _search(
    graph: LaneGraph,
    start: str,
    goal: str,
    exposure: _Exposure,
    t0: int,
    horizon: int,
    penalty: float | None,  # None: overlaps forbidden
    allow_wait: bool,
    max_expansions: int,
    vehicle: str,
    h: Mapping[str, int],
) -> HazardPlan | None:
    end = t0 + horizon
    root = (start, t0)
    best: dict[tuple[str, int], float] = {root: 0.0}
    parent: dict[tuple[str, int], tuple[str, int]] = {}
    tie = 0
    frontier: list[tuple[float, int, int, tuple[str, int]]] = [(float(h[start]), h[start], tie, root)]
    closed: set[tuple[str, int]] = set()
    expansions = 0
    while frontier:
        _, _, _, state = heapq.heappop(frontier)
        if state in closed:
            continue
        closed.add(state)
        node, t = state
        if node == goal or t >= end:
            return _unwind(vehicle, state, parent, exposure, node == goal, expansions)
        expansions += 1
        if expansions > max_expansions:
            return None
        g = best[state]
        moves = list(graph.moves(node))
        if allow_wait:
            moves.append((node, 1))
        for nxt, travel in moves:
            if nxt not in h:
                continue
            cost = 0.0
            blocked = False
            for k in range(1, travel + 1):
                tick = t + k
                # On a lane a vehicle may be near either end: the worse one counts.
                e = exposure.at(nxt, tick) if k == travel else max(exposure.at(node, tick), exposure.at(nxt, tick))
                if e and penalty is None:
                    blocked = True
                    break
                cost += 1.0 + (penalty or 0.0) * e
            if blocked:
                continue
            succ = (nxt, t + travel)
            if succ in closed:
                continue
            ng = g + cost
            if ng < best.get(succ, math.inf):
                best[succ] = ng
                parent[succ] = state
                tie += 1
                hn = h[nxt]
                heapq.heappush(frontier, (ng + hn, hn, tie, succ))
    return None


def _unwind(vehicle: str, state: tuple[str, int], parent: Mapping[tuple[str, int], tuple[str, int]],
            exposure: _Exposure, reached: bool, expansions: int) -> HazardPlan:
    states = [state]
    while states[-1] in parent:
        states.append(parent[states[-1]])
    states.reverse()
    overlaps = sum(exposure.at(n, t) for n, t in states[1:])
    steps = [Step(states[0][0], states[0][1], FOREVER)]
    for (prev_node, prev_t), (n, t) in itertools.pairwise(states):
        if n != prev_node:  # a move; a wait only lengthens the step the vehicle stands on
            steps[-1] = Step(prev_node, steps[-1].arrive, prev_t)
            steps.append(Step(n, t, FOREVER))
    return HazardPlan(TimedPath(vehicle, tuple(steps)), reached, overlaps, overlaps == 0, False, expansions)


def ticks_path(path: TimedPath, until_tick: int) -> list[str]:
    """The node the vehicle is at on every tick from its first step to `until_tick` (a lane counts as its
    far end from the arrival tick on, its near end before: with one-tick lanes, a node every tick)."""
    out = []
    for tick in range(path.steps[0].arrive, until_tick + 1):
        where = RoutePrediction.at(path, tick)
        out.append(next(iter(where)) if len(where) == 1 else _near_end(path, tick))
    return out


def _near_end(path: TimedPath, tick: int) -> str:
    for a, b in itertools.pairwise(path.steps):
        if a.depart < tick < b.arrive:
            return a.node
    return path.steps[-1].node
