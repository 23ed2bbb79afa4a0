"""Space-time reservations over nodes and lanes, and the timed paths that make them.

Semantics (integer ticks, see `lane_graph.TimeModel`):
- a `Step` holds its node over the closed interval [arrive, depart]; the vehicle then drives the lane to
  the next step's node over the half-open interval [depart, next.arrive), next.arrive = depart + travel;
- a vertex conflict is two vehicles holding one node at one tick (widened by `node_clearance_ticks` on
  both sides, so that a vehicle's body has left before the next one comes);
- a lane holds one vehicle at a time, whatever the direction: two traversals of one lane whose
  intervals overlap are an edge conflict, a swap when they run in opposite directions;
- the last step of a path has depart = FOREVER: a vehicle that finished holds its goal for ever, or
  until it is given a new plan (which replaces the whole reservation of that vehicle).
"""

from __future__ import annotations

import bisect
import itertools
from dataclasses import dataclass

from fleet_manager.planning.lane_graph import FOREVER, lane_key


class ReservationConflictError(RuntimeError):
    """A reservation that would let two vehicles hold one node or one lane at the same time."""


@dataclass(frozen=True)
class Step:
    node: str
    arrive: int
    depart: int  # FOREVER on the last step


@dataclass(frozen=True)
class TimedPath:
    vehicle: str
    steps: tuple[Step, ...]

    def __post_init__(self) -> None:
        if not self.steps:
            raise ValueError(f"vehicle {self.vehicle}: a timed path needs at least one step")
        for a, b in itertools.pairwise(self.steps):
            if not a.arrive <= a.depart < b.arrive:
                raise ValueError(f"vehicle {self.vehicle}: steps {a} and {b} are out of order")

    @property
    def start(self) -> str:
        return self.steps[0].node

    @property
    def goal(self) -> str:
        return self.steps[-1].node

    @property
    def arrival(self) -> int:
        """The tick the vehicle reaches its goal."""
        return self.steps[-1].arrive

    @property
    def nodes(self) -> list[str]:
        return [s.node for s in self.steps]

    def traversals(self) -> list[tuple[str, str, int, int]]:
        """(from, to, depart, arrive) of every lane driven, in order."""
        return [(a.node, b.node, a.depart, b.arrive) for a, b in itertools.pairwise(self.steps)]

    def wait_ticks(self) -> int:
        """Ticks spent standing before the goal is reached."""
        return sum(s.depart - s.arrive for s in self.steps[:-1])


@dataclass(frozen=True)
class _NodeHold:
    start: int
    end: int  # inclusive
    vehicle: str


@dataclass(frozen=True)
class _LaneHold:
    start: int
    end: int  # exclusive
    vehicle: str
    from_node: str
    to_node: str


class ReservationTable:
    def __init__(self, node_clearance_ticks: int = 0) -> None:
        if node_clearance_ticks < 0:
            raise ValueError("node_clearance_ticks must be >= 0")
        self.node_clearance_ticks = node_clearance_ticks
        self._nodes: dict[str, list[_NodeHold]] = {}  # sorted by start
        self._lanes: dict[tuple[str, str], list[_LaneHold]] = {}  # sorted by start
        self._paths: dict[str, TimedPath] = {}

    def copy(self) -> ReservationTable:
        other = ReservationTable(self.node_clearance_ticks)
        other._nodes = {n: list(h) for n, h in self._nodes.items()}
        other._lanes = {k: list(h) for k, h in self._lanes.items()}
        other._paths = dict(self._paths)
        return other

    # --- making and dropping reservations -------------------------------------------------------

    def reserve(self, path: TimedPath) -> None:
        """Hold every node and lane of `path`, replacing what its vehicle held; refuses a conflict."""
        problems = self.conflicts_of(path)
        if problems:
            raise ReservationConflictError(f"vehicle {path.vehicle}: " + "; ".join(problems[:3]))
        self.release(path.vehicle)
        self._paths[path.vehicle] = path
        for s in path.steps:
            bisect.insort(self._nodes.setdefault(s.node, []), _NodeHold(s.arrive, s.depart, path.vehicle),
                          key=lambda h: h.start)
        for a, b, dep, arr in path.traversals():
            bisect.insort(self._lanes.setdefault(lane_key(a, b), []), _LaneHold(dep, arr, path.vehicle, a, b),
                          key=lambda h: h.start)

    def park(self, vehicle: str, node: str, from_tick: int) -> None:
        """The vehicle stands on `node` from `from_tick` for ever (until it gets a plan)."""
        self.reserve(TimedPath(vehicle, (Step(node, from_tick, FOREVER),)))

    def release(self, vehicle: str) -> None:
        path = self._paths.pop(vehicle, None)
        if path is None:
            return
        for node in set(path.nodes):
            self._nodes[node] = [h for h in self._nodes[node] if h.vehicle != vehicle]
        for a, b, _, _ in path.traversals():
            key = lane_key(a, b)
            self._lanes[key] = [h for h in self._lanes[key] if h.vehicle != vehicle]

    def prune(self, before_tick: int) -> None:
        """Forget holds that ended before `before_tick` (they can no longer constrain a plan)."""
        c = self.node_clearance_ticks
        for node, holds in self._nodes.items():
            self._nodes[node] = [h for h in holds if h.end + c >= before_tick]
        for key, lane_holds in self._lanes.items():
            self._lanes[key] = [h for h in lane_holds if h.end > before_tick]

    # --- queries --------------------------------------------------------------------------------

    def path_of(self, vehicle: str) -> TimedPath | None:
        return self._paths.get(vehicle)

    def vehicles(self) -> list[str]:
        return sorted(self._paths)

    def safe_intervals(self, node: str, vehicle: str) -> list[tuple[int, int]]:
        """Closed intervals of ticks in which `vehicle` may stand on `node`, in time order."""
        c = self.node_clearance_ticks
        safe: list[tuple[int, int]] = []
        free_from = 0
        for h in self._nodes.get(node, ()):
            if h.vehicle == vehicle:
                continue
            lo, hi = h.start - c, (FOREVER if h.end >= FOREVER else h.end + c)
            if lo > free_from:
                safe.append((free_from, lo - 1))
            free_from = max(free_from, hi + 1)
            if free_from >= FOREVER:
                return safe
        safe.append((free_from, FOREVER))
        return safe

    def earliest_lane_departure(self, a: str, b: str, earliest: int, travel: int, vehicle: str) -> int:
        """The first departure >= `earliest` at which `vehicle` has lane a-b to itself for `travel` ticks."""
        depart = earliest
        for h in self._lanes.get(lane_key(a, b), ()):
            if h.vehicle == vehicle or h.end <= depart:
                continue
            if h.start >= depart + travel:
                break  # holds are disjoint and sorted: none later can overlap
            depart = h.end
        return depart

    def holder_at(self, node: str, tick: int) -> str | None:
        for h in self._nodes.get(node, ()):
            if h.start <= tick <= h.end:
                return h.vehicle
        return None

    def forever_holders(self) -> dict[str, str]:
        """node -> vehicle of every vehicle's last step: where each one will stand for ever."""
        return {p.goal: v for v, p in self._paths.items() if p.steps[-1].depart >= FOREVER}

    def conflicts_of(self, path: TimedPath) -> list[str]:
        """What `path` would conflict with among the other vehicles' holds (empty: it can be reserved)."""
        problems = []
        for s in path.steps:
            if not any(lo <= s.arrive and s.depart <= hi for lo, hi in self.safe_intervals(s.node, path.vehicle)):
                problems.append(f"node {s.node} over [{s.arrive}, {s.depart}] is held")
        for a, b, dep, arr in path.traversals():
            if self.earliest_lane_departure(a, b, dep, arr - dep, path.vehicle) != dep:
                problems.append(f"lane {a}-{b} over [{dep}, {arr}) is held")
        return problems
