"""The layout's navigation graph as the fleet manager plans on it: undirected lanes, A* routes."""

from __future__ import annotations

import heapq
import itertools
import math

from interfaces.layout import GraphEdge, Layout

# Two path costs closer than this are a tie; ties are then broken by node id so that equal-length
# alternatives (common on grids) always give the same route, whatever the float summation order.
_COST_TIE_M = 1e-9


class RoadGraph:
    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self._adjacent: dict[str, dict[str, GraphEdge]] = {n: {} for n in sorted(layout.nodes)}
        for edge in layout.edges:
            self._adjacent[edge.node_a][edge.node_b] = edge
            self._adjacent[edge.node_b][edge.node_a] = edge
        self._neighbors = {n: sorted(adj) for n, adj in self._adjacent.items()}

    def has_node(self, node_id: str) -> bool:
        return node_id in self._adjacent

    def node_ids(self) -> list[str]:
        return list(self._adjacent)

    def _check(self, node_id: str) -> None:
        if node_id not in self._adjacent:
            raise ValueError(f"node {node_id!r} is not in layout {self.layout.name!r}")

    def neighbors(self, node_id: str) -> list[str]:
        self._check(node_id)
        return list(self._neighbors[node_id])

    def distance_m(self, a: str, b: str) -> float:
        """Straight-line distance between two nodes (the A* heuristic)."""
        self._check(a)
        self._check(b)
        na, nb = self.layout.nodes[a], self.layout.nodes[b]
        return math.hypot(nb.x_m - na.x_m, nb.y_m - na.y_m)

    def lane(self, a: str, b: str) -> GraphEdge:
        self._check(a)
        self._check(b)
        edge = self._adjacent[a].get(b)
        if edge is None:
            raise ValueError(f"no lane between nodes {a!r} and {b!r} in layout {self.layout.name!r}")
        return edge

    def lane_id(self, a: str, b: str) -> str:
        return self.lane(a, b).edge_id

    def lanes_of(self, path: list[str]) -> list[str]:
        """The lane ids between consecutive nodes of a path, in travel order."""
        return [self.lane_id(a, b) for a, b in itertools.pairwise(path)]

    def path_length_m(self, path: list[str]) -> float:
        for node_id in path:
            self._check(node_id)
        return sum(self.lane(a, b).length_m for a, b in itertools.pairwise(path))

    def shortest_path(
        self,
        start: str,
        goal: str,
        blocked_nodes: frozenset[str] = frozenset(),
        blocked_lanes: frozenset[str] = frozenset(),
    ) -> list[str] | None:
        """A* over lane lengths with the Euclidean heuristic; None when the blocked sets cut every route.

        A blocked start or goal means no route: a node held by another vehicle may not be entered, and a
        vehicle never stands on a node another one holds.
        """
        self._check(start)
        self._check(goal)
        if start in blocked_nodes or goal in blocked_nodes:
            return None
        if start == goal:
            return [start]
        cost_m: dict[str, float] = {start: 0.0}
        parent: dict[str, str] = {}
        closed: set[str] = set()
        # (estimate, node id): equal estimates pop in node-id order.
        frontier: list[tuple[float, str]] = [(self.distance_m(start, goal), start)]
        while frontier:
            _, node = heapq.heappop(frontier)
            if node in closed:
                continue
            if node == goal:
                return self._unwind(parent, goal)
            closed.add(node)
            for nxt in self._neighbors[node]:
                edge = self._adjacent[node][nxt]
                if nxt in closed or nxt in blocked_nodes or edge.edge_id in blocked_lanes:
                    continue
                new_cost = cost_m[node] + edge.length_m
                old_cost = cost_m.get(nxt)
                better = old_cost is None or new_cost < old_cost - _COST_TIE_M
                tied = old_cost is not None and abs(new_cost - old_cost) <= _COST_TIE_M
                tie_won = tied and node < parent[nxt]
                if better or tie_won:
                    cost_m[nxt] = new_cost
                    parent[nxt] = node
                    heapq.heappush(frontier, (new_cost + self.distance_m(nxt, goal), nxt))
        return None

    @staticmethod
    def _unwind(parent: dict[str, str], goal: str) -> list[str]:
        path = [goal]
        while path[-1] in parent:
            path.append(parent[path[-1]])
        path.reverse()
        return path
