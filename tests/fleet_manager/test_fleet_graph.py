"""RoadGraph: A* over lane lengths, blocked nodes and lanes, deterministic ties."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from test_fleet_fixtures import grid_layout

from fleet_manager.graph import RoadGraph
from interfaces.config_loading import Fields
from interfaces.layout import layout_from_fields


@pytest.fixture
def graph(tmp_path: Path) -> RoadGraph:
    return RoadGraph(grid_layout(tmp_path))


def test_neighbors_sorted_and_distances(graph: RoadGraph) -> None:
    assert graph.neighbors("B2") == ["A2", "B1", "B3", "C2"]
    assert graph.neighbors("A1") == ["A2", "B1"]
    assert graph.distance_m("A1", "C3") == pytest.approx(math.hypot(4.0, 4.0))
    assert graph.lane_id("A2", "A1") == graph.lane_id("A1", "A2") == "A1-A2"
    with pytest.raises(ValueError, match="no lane"):
        graph.lane_id("A1", "B2")
    with pytest.raises(ValueError, match="'Z9'"):
        graph.neighbors("Z9")


def test_shortest_path_on_grid(graph: RoadGraph) -> None:
    path = graph.shortest_path("A1", "A3")
    assert path == ["A1", "A2", "A3"]
    assert graph.path_length_m(path) == pytest.approx(4.0)
    assert graph.shortest_path("B2", "B2") == ["B2"]
    assert graph.path_length_m(["B2"]) == 0.0


def test_blocked_node_makes_a_detour(graph: RoadGraph) -> None:
    path = graph.shortest_path("A1", "A3", blocked_nodes=frozenset({"A2"}))
    assert path is not None
    assert "A2" not in path
    assert path[0] == "A1" and path[-1] == "A3"
    assert graph.path_length_m(path) == pytest.approx(8.0)  # A1 B1 B2 B3 A3 (or via C is longer)
    assert path == ["A1", "B1", "B2", "B3", "A3"]


def test_blocked_lane_makes_a_detour(graph: RoadGraph) -> None:
    path = graph.shortest_path("A1", "A2", blocked_lanes=frozenset({"A1-A2"}))
    assert path == ["A1", "B1", "B2", "A2"]


def test_no_path_returns_none(graph: RoadGraph) -> None:
    # A1's only lanes are A1-A2 and A1-B1
    assert graph.shortest_path("A1", "C3", blocked_lanes=frozenset({"A1-A2", "A1-B1"})) is None
    assert graph.shortest_path("A1", "C3", blocked_nodes=frozenset({"A2", "B1"})) is None
    assert graph.shortest_path("A1", "C3", blocked_nodes=frozenset({"C3"})) is None  # goal held


def test_equal_length_routes_break_ties_the_same_way(tmp_path: Path, graph: RoadGraph) -> None:
    # A1 -> C3 has six routes of 8 m; the choice must never depend on build or call order.
    first = graph.shortest_path("A1", "C3")
    assert first is not None and graph.path_length_m(first) == pytest.approx(8.0)
    for _ in range(5):
        assert RoadGraph(grid_layout(tmp_path)).shortest_path("A1", "C3") == first
    assert graph.shortest_path("C3", "A1") is not None


def test_tie_break_does_not_depend_on_edge_declaration_order(tmp_path: Path) -> None:
    def diamond(edges: list[tuple[str, str]]) -> RoadGraph:
        data = {
            "name": "diamond",
            "floor": {"size_m": [10.0, 10.0]},
            "nodes": [
                {"id": "S", "position": [1.0, 5.0]},
                {"id": "N", "position": [5.0, 9.0]},
                {"id": "M", "position": [5.0, 1.0]},
                {"id": "G", "position": [9.0, 5.0]},
            ],
            "edges": [{"from": a, "to": b} for a, b in edges],
        }
        return RoadGraph(layout_from_fields(Fields(data, "diamond.yaml", "layout")))

    edges = [("S", "N"), ("N", "G"), ("S", "M"), ("M", "G")]
    forward = diamond(edges).shortest_path("S", "G")
    backward = diamond(list(reversed(edges))).shortest_path("S", "G")
    assert forward == backward == ["S", "M", "G"]  # equal lengths: the smaller node id wins
