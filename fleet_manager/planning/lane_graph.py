"""The graph the planners work on: undirected lanes between plain node ids, travel times in integer ticks."""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fleet_manager.graph import RoadGraph

# "Never ends": the end of a hold or a safe interval that lasts for ever (far beyond any run in ticks).
FOREVER = 2**62


@dataclass(frozen=True)
class TimeModel:
    """Time is an integer count of ticks; a lane takes ceil(length / speed / tick) ticks, at least one.

    Rounding up keeps a vehicle's plan on the slow side of the real drive: the daemon can hold it to the
    plan's times by waiting, never by hurrying.
    """

    tick_s: float = 0.1
    speed_m_s: float = 1.0

    def travel_ticks(self, length_m: float) -> int:
        if length_m < 0.0:
            raise ValueError(f"lane length {length_m} m is negative")
        return max(1, math.ceil(length_m / self.speed_m_s / self.tick_s - 1e-9))

    def seconds(self, ticks: int) -> float:
        return ticks * self.tick_s


def lane_key(a: str, b: str) -> tuple[str, str]:
    """A lane is undirected: both travel directions share one key."""
    return (a, b) if a <= b else (b, a)


class LaneGraph:
    def __init__(
        self,
        lanes: Iterable[tuple[str, str, float]],
        time: TimeModel | None = None,
        positions_m: dict[str, tuple[float, float]] | None = None,
        nodes: Iterable[str] = (),
    ) -> None:
        self.time = time or TimeModel()
        self.positions_m = dict(positions_m or {})
        adjacent: dict[str, dict[str, float]] = {n: {} for n in nodes}
        for a, b, length_m in lanes:
            if a == b:
                raise ValueError(f"lane {a}-{b} joins a node to itself")
            adjacent.setdefault(a, {})[b] = length_m
            adjacent.setdefault(b, {})[a] = length_m
        self._length_m = adjacent
        # Sorted neighbour lists with travel ticks: the planners' inner loop reads only these.
        self._moves: dict[str, list[tuple[str, int]]] = {
            n: [(m, self.time.travel_ticks(adj[m])) for m in sorted(adj)] for n, adj in adjacent.items()
        }
        self._ticks_to: dict[str, dict[str, int]] = {}

    @classmethod
    def from_road_graph(cls, road: RoadGraph, time: TimeModel | None = None) -> LaneGraph:
        layout = road.layout
        lanes = [(e.node_a, e.node_b, e.length_m) for e in layout.edges]
        positions = {n: (node.x_m, node.y_m) for n, node in layout.nodes.items()}
        return cls(lanes, time, positions, nodes=road.node_ids())

    def nodes(self) -> list[str]:
        return sorted(self._moves)

    def has_node(self, node: str) -> bool:
        return node in self._moves

    def moves(self, node: str) -> list[tuple[str, int]]:
        """(neighbour, travel ticks) in neighbour-id order."""
        return self._moves[node]

    def travel_ticks(self, a: str, b: str) -> int:
        return self.time.travel_ticks(self._length_m[a][b])

    def length_m(self, a: str, b: str) -> float:
        return self._length_m[a][b]

    def lane_count(self) -> int:
        return sum(len(adj) for adj in self._length_m.values()) // 2

    def ticks_to(self, goal: str) -> dict[str, int]:
        """Travel ticks from every node to `goal` with nobody else about (SIPP's heuristic, exact and
        admissible); cached per goal. Nodes that cannot reach the goal are absent."""
        cached = self._ticks_to.get(goal)
        if cached is not None:
            return cached
        if goal not in self._moves:
            raise ValueError(f"node {goal!r} is not in the graph")
        dist = {goal: 0}
        frontier = [(0, goal)]
        while frontier:
            d, node = heapq.heappop(frontier)
            if d > dist[node]:
                continue
            for nxt, ticks in self._moves[node]:
                nd = d + ticks
                if nd < dist.get(nxt, FOREVER):
                    dist[nxt] = nd
                    heapq.heappush(frontier, (nd, nxt))
        self._ticks_to[goal] = dist
        return dist

    def is_connected(self) -> bool:
        nodes = self.nodes()
        return not nodes or len(self.ticks_to(nodes[0])) == len(nodes)
