"""ReservationTable: incremental reservations (base and horizon), conflicts, hazard separation, and the
order messages cut from a route (first order and stitched updates, accepted by the vehicle's executor)."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
from test_fleet_fixtures import grid_layout

from fleet_manager.graph import RoadGraph
from fleet_manager.order_builder import build_order, release_slice
from fleet_manager.planning.deadlock import WaitForGraph
from fleet_manager.planning.hazard import separation_zones
from fleet_manager.planning.lane_graph import LaneGraph
from fleet_manager.traffic import Blocker, ReservationConflictError, ReservationTable
from interfaces.vda5050 import check_order
from onboard.order_executor import OrderExecutor


def _lanes(path: list[str]) -> list[str]:
    return [f"{a}-{b}" if a <= b else f"{b}-{a}" for a, b in itertools.pairwise(path)]


def _start(table: ReservationTable, vehicle: str, path: list[str], ahead: int) -> int:
    return table.start_route(vehicle, path, _lanes(path), ahead)


def test_a_route_holds_its_base_only_and_extends_as_the_vehicle_advances() -> None:
    table = ReservationTable()
    path = ["A1", "A2", "A3", "B3", "C3", "C2"]
    assert _start(table, "agv1", path, 2) == 2  # its node and two ahead
    assert table.nodes_of("agv1") == {"A1", "A2", "A3"}
    assert table.lanes_of("agv1") == {"A1-A2", "A2-A3"}
    assert table.extend("agv1", 2) == 2  # nothing new while it stands

    table.advance("agv1", 1)  # reported A2: A1 and its lane are free again
    assert table.nodes_of("agv1") == {"A2", "A3"} and table.holder_of_node("A1") is None
    assert table.extend("agv1", 2) == 3
    assert table.nodes_of("agv1") == {"A2", "A3", "B3"}
    table.advance("agv1", 5)  # a report past the base is not believed
    assert table.route("agv1") is not None and table.route("agv1").index == 1  # type: ignore[union-attr]
    table.advance("agv1", 3)
    assert table.extend("agv1", 2) == 5 and table.route("agv1").complete  # type: ignore[union-attr]


def test_a_node_another_vehicle_holds_is_not_reserved_and_the_waiter_names_it() -> None:
    table = ReservationTable()
    table.set_parked("agv2", "A3")
    assert _start(table, "agv1", ["A1", "A2", "A3", "B3"], 3) == 1  # stops short of agv2
    route = table.route("agv1")
    assert route is not None and route.waiting_on == "agv2"
    assert table.blocker("agv1", "A3", "A2-A3") == Blocker("agv2", "node")
    table.release_all("agv2", None)  # agv2 left
    assert table.extend("agv1", 3) == 3 and route.waiting_on is None
    with pytest.raises(ReservationConflictError, match="A2 is held by vehicle agv1"):
        table.set_parked("agv3", "A2")
    with pytest.raises(ReservationConflictError):
        _start(table, "agv3", ["B3", "C3"], 1)  # its first node is agv1's


def test_edge_swap_two_vehicles_head_on_each_wait_for_the_other() -> None:
    table = ReservationTable()
    assert _start(table, "agv1", ["A1", "B1", "C1"], 1) == 1
    assert _start(table, "agv2", ["C1", "B1", "A1"], 1) == 0  # B1 is agv1's
    table.advance("agv1", 1)
    assert table.extend("agv1", 1) == 1  # C1 is agv2's: the two would swap over lane B1-C1
    assert table.lanes_of("agv1") == frozenset() and table.lanes_of("agv2") == frozenset()
    # A lane is one resource in both directions: held by agv1, refused to agv2 even with its end free.
    table.forget("agv2")
    assert table.extend("agv1", 1) == 2 and table.lanes_of("agv1") == {"B1-C1"}
    assert table.blocker("agv2", "X9", "B1-C1") == Blocker("agv1", "lane")

    waits = WaitForGraph()
    table2 = ReservationTable()
    table2.set_parked("agv2", "C1")
    _start(table2, "agv1", ["B1", "C1"], 1)  # neighbours facing each other
    _start(table2, "agv2", ["C1", "B1"], 1)
    for vehicle in ("agv1", "agv2"):
        route = table2.route(vehicle)
        assert route is not None and route.waiting_on is not None
        waits.add(vehicle, route.waiting_on)
    assert waits.deadlocks() == [["agv1", "agv2"]]


def test_no_two_vehicles_ever_hold_one_node_and_overlaps_finds_none() -> None:
    table = ReservationTable()
    _start(table, "agv1", ["A1", "A2", "A3"], 3)
    _start(table, "agv2", ["C1", "B1", "A1"], 3)
    table.set_parked("agv3", "C3")
    held = [table.nodes_of(v) for v in ("agv1", "agv2", "agv3")]
    assert not (held[0] & held[1]) and not (held[1] & held[2]) and not (held[0] & held[2])
    assert table.overlaps() == []


def test_a_new_horizon_must_start_at_the_decision_point() -> None:
    table = ReservationTable()
    _start(table, "agv1", ["A1", "A2", "A3", "B3"], 1)
    table.replace_horizon("agv1", ["A2", "B2", "B3"], _lanes(["A2", "B2", "B3"]))
    route = table.route("agv1")
    assert route is not None and route.path == ["A1", "A2", "B2", "B3"]
    with pytest.raises(ValueError, match="decision point"):
        table.replace_horizon("agv1", ["A1", "B1"], _lanes(["A1", "B1"]))


def test_hazardous_vehicle_keeps_routed_vehicles_out_of_its_separation_zone(tmp_path: Path) -> None:
    graph = LaneGraph.from_road_graph(RoadGraph(grid_layout(tmp_path)))
    zones = separation_zones(graph, hops=1)
    table = ReservationTable(zones)
    _start(table, "haz", ["A1", "A2"], 1)
    table.set_hazardous("haz", True)
    assert table.separation_of("haz") == zones["A1"] | zones["A2"]  # A1, A2, A3, B1, B2
    # agv2 at C2 may not enter B2 (one hop from A2) while haz holds A2; C3 is fine.
    assert _start(table, "agv2", ["C2", "B2", "B1"], 2) == 0
    assert table.route("agv2").waiting_on == "haz"  # type: ignore[union-attr]
    assert table.blocker("agv2", "B2", "B2-C2") == Blocker("haz", "separation")
    # The rule holds both ways: haz may not move next to a routed vehicle either.
    table.forget("agv2")
    _start(table, "agv3", ["B3", "C3"], 1)
    table.advance("haz", 1)
    assert table.extend("haz", 1) == 1  # haz's route ends at A2 anyway; check a step toward B3's zone:
    assert table.blocker("haz", "A3", "A2-A3") == Blocker("agv3", "separation")
    # Not hazardous (load dropped): only the node itself counts.
    table.set_hazardous("haz", False)
    assert table.blocker("haz", "A3", "A2-A3") is None
    # A parked vehicle keeps no separation and is not kept from.
    table.set_hazardous("haz", True)
    table.forget("agv3")
    table.set_parked("agv3", "B3")
    assert table.blocker("haz", "A3", "A2-A3") is None


def test_hazard_separation_in_metres_reaches_further_on_short_lanes(tmp_path: Path) -> None:
    graph = LaneGraph.from_road_graph(RoadGraph(grid_layout(tmp_path)))  # lanes of 2 m
    assert separation_zones(graph, hops=None, metres=4.0)["A1"] == separation_zones(graph, hops=2)["A1"]
    table = ReservationTable(separation_zones(graph, hops=None, metres=4.0))
    _start(table, "haz", ["A1"], 1)
    table.set_hazardous("haz", True)
    assert _start(table, "agv2", ["C2", "B2", "C2"], 1) == 0  # B2 is 4 m from A1


def test_order_update_stitches_on_the_last_base_node_and_the_vehicle_accepts_it(tmp_path: Path) -> None:
    layout = grid_layout(tmp_path)
    path = ["A1", "B1", "B2", "B3", "C3"]
    full = build_order(0, "", "acme", "agv1", "T1-0", 0, path, layout, pick_node="B1", drop_node="C3",
                       max_speed_m_s=1.0)
    first = release_slice(full, 0, 2, 0, 7, "2026-01-01T00:00:00.000Z")
    assert check_order(first) == []
    assert [(n.node_id, n.sequence_id, n.released) for n in first.nodes] == [
        ("A1", 0, True), ("B1", 2, True), ("B2", 4, True), ("B3", 6, False), ("C3", 8, False)]
    assert [e.released for e in first.edges] == [True, True, False, False]
    update = release_slice(full, 2, 4, 1, 8, "2026-01-01T00:00:01.000Z")
    assert check_order(update) == []
    assert (update.order_id, update.order_update_id, update.header_id) == ("T1-0", 1, 8)
    base = [n for n in first.nodes if n.released]
    assert (update.nodes[0].node_id, update.nodes[0].sequence_id) == (base[-1].node_id, base[-1].sequence_id)
    assert all(n.released for n in update.nodes) and [a.action_type for a in update.nodes[-1].actions] == ["drop"]

    # The vehicle's own executor: the first order leaves it at the decision point, the update goes on.
    x, y = layout.nodes["A1"].x_m, layout.nodes["A1"].y_m
    executor = OrderExecutor(layout.map_id, last_node_id="A1")
    assert executor.receive_order(first, x, y, 0.0, 0)
    assert [n.node_id for n in executor.route_to_next_stop()] == ["B1"]  # the pick stops it first
    executor.traverse(executor.nodes[0], 1)  # B1
    executor.step(10_000_000)  # pick done
    assert [n.node_id for n in executor.route_to_next_stop()] == ["B2"]  # the decision point
    assert executor.receive_order(update, x, y, 0.0, 2)
    assert [n.node_id for n in executor.route_to_next_stop()] == ["B2", "B3", "C3"]
    # An update that does not stitch on the decision point is refused.
    wrong = release_slice(full, 3, 4, 2, 9, "2026-01-01T00:00:02.000Z")
    assert not executor.receive_order(wrong, x, y, 0.0, 3)
    assert executor.order_errors[0].error_type == "orderUpdateError"
