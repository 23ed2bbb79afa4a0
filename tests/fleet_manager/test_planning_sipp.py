"""SIPP on a LaneGraph: optimal on an empty graph, waits for a crossing vehicle, never swaps on a lane."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_fleet_fixtures import grid_layout

from fleet_manager.graph import RoadGraph
from fleet_manager.planning.lane_graph import FOREVER, LaneGraph, TimeModel
from fleet_manager.planning.reservations import ReservationConflictError, ReservationTable, Step, TimedPath
from fleet_manager.planning.sipp import plan_path
from fleet_manager.planning.validate import find_conflicts

ONE_TICK_PER_M = TimeModel(tick_s=1.0, speed_m_s=1.0)


def test_optimal_on_an_empty_road_graph(tmp_path: Path) -> None:
    road = RoadGraph(grid_layout(tmp_path))  # 3 x 3, 2 m lanes
    graph = LaneGraph.from_road_graph(road, ONE_TICK_PER_M)
    path = plan_path(graph, ReservationTable(), "v1", "A1", "C3")
    assert path is not None
    assert path.arrival == 8  # 4 lanes of 2 m at 1 m/s: no wait
    assert path.wait_ticks() == 0
    assert road.path_length_m(path.nodes) == 8.0
    assert path.steps[-1].depart == FOREVER
    assert plan_path(graph, ReservationTable(), "v1", "B2", "B2") == TimedPath("v1", (Step("B2", 0, FOREVER),))


def test_weighted_lanes_pick_the_faster_route() -> None:
    # A-B-D is 2 + 2 m, A-C-D is 1 + 1 m: the short one wins, in ceil(length / speed / tick) ticks.
    graph = LaneGraph([("A", "B", 2.0), ("B", "D", 2.0), ("A", "C", 1.0), ("C", "D", 1.0)],
                      TimeModel(tick_s=0.5, speed_m_s=1.0))
    path = plan_path(graph, ReservationTable(), "v", "A", "D")
    assert path is not None and path.nodes == ["A", "C", "D"] and path.arrival == 4


def test_waits_for_a_vehicle_crossing() -> None:
    # A cross: W-M-E east-west, N-M-S north-south, unit lanes. v2 crosses M at tick 1 going north.
    lanes = [("W", "M", 1.0), ("M", "E", 1.0), ("S", "M", 1.0), ("M", "N", 1.0)]
    graph = LaneGraph(lanes, ONE_TICK_PER_M)
    table = ReservationTable()
    crossing = plan_path(graph, table, "v2", "S", "N")
    assert crossing is not None and [(s.node, s.arrive) for s in crossing.steps] == [("S", 0), ("M", 1), ("N", 2)]
    table.reserve(crossing)
    path = plan_path(graph, table, "v1", "W", "E")
    assert path is not None
    assert path.arrival == 3  # one tick later than alone: it waits at W
    assert path.steps[0] == Step("W", 0, 1)
    assert find_conflicts([crossing, path]) == []


def test_no_swap_in_a_corridor_one_gives_way_at_the_siding() -> None:
    # Corridor A-B-C-D with a siding S off B. v2 was planned first, D -> A; v1 stands on A (v2's goal)
    # and must get to D: it cannot swap with v2 on a lane, so it steps into the siding and lets v2 by.
    lanes = [("A", "B", 1.0), ("B", "C", 1.0), ("C", "D", 1.0), ("B", "S", 1.0)]
    for with_siding in (True, False):
        graph = LaneGraph(lanes if with_siding else lanes[:3], ONE_TICK_PER_M)
        table = ReservationTable()
        table.reserve(TimedPath("v1", (Step("A", 0, 0),)))  # v1 stands on A now
        first = plan_path(graph, table, "v2", "D", "A")
        assert first is not None and first.arrival == 3 and first.nodes == ["D", "C", "B", "A"]
        table.reserve(first)
        second = plan_path(graph, table, "v1", "A", "D")
        if not with_siding:
            assert second is None  # no way past: the planner says so instead of planning a swap
            continue
        assert second is not None
        assert second.nodes[:3] == ["A", "B", "S"] and second.goal == "D"
        assert second.arrival == 5  # S at 2 while v2 is on B; back on B at 3, when v2 has left it for A
        assert find_conflicts([first, second]) == []
        # The same pair planned with the swap forced through is refused by the table and the checker.
        swap = TimedPath("v1", (Step("A", 0, 0), Step("B", 1, 1), Step("C", 2, 2), Step("D", 3, FOREVER)))
        assert table.conflicts_of(swap)
        assert {c.kind for c in find_conflicts([first, swap])} == {"swap"}


def test_table_refuses_a_swap_and_a_shared_node() -> None:
    table = ReservationTable()
    table.reserve(TimedPath("v1", (Step("A", 0, 0), Step("B", 1, FOREVER))))
    with pytest.raises(ReservationConflictError, match=r"lane B-A over \[0, 1\) is held"):
        table.reserve(TimedPath("v2", (Step("B", 0, 0), Step("A", 1, FOREVER))))  # a swap, no shared node
    with pytest.raises(ReservationConflictError, match="node B"):
        table.reserve(TimedPath("v2", (Step("B", 3, FOREVER),)))
    assert table.safe_intervals("B", "v2") == [(0, 0)]
    assert table.safe_intervals("A", "v2") == [(1, FOREVER)]
    # A finished vehicle holds its goal for ever; a new plan frees it.
    table.reserve(TimedPath("v1", (Step("B", 5, 6), Step("C", 7, FOREVER))))
    assert table.safe_intervals("B", "v2") == [(0, 4), (7, FOREVER)]


def test_clearance_widens_holds() -> None:
    table = ReservationTable(node_clearance_ticks=2)
    table.reserve(TimedPath("v1", (Step("A", 5, 6), Step("B", 7, FOREVER))))
    assert table.safe_intervals("A", "v2") == [(0, 2), (9, FOREVER)]
