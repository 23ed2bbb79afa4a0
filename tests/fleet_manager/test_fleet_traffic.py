"""ReservationTable: the foundation traffic rule."""

from __future__ import annotations

import pytest

from fleet_manager.traffic import ReservationConflictError, ReservationTable


def test_reserve_and_release_passed() -> None:
    table = ReservationTable()
    table.reserve_route("agv1", ["A1", "A2", "A3", "B3"], ["A1-A2", "A2-A3", "A3-B3"])
    assert table.nodes_of("agv1") == {"A1", "A2", "A3", "B3"}
    assert table.holder_of_node("A2") == "agv1"

    table.release_passed("agv1", "A3")
    assert table.nodes_of("agv1") == {"A3", "B3"}  # keeps the node it stands on
    assert table.lanes_of("agv1") == {"A3-B3"}
    assert table.holder_of_node("A1") is None

    table.release_passed("agv1", "A1")  # behind the vehicle: a stale report releases nothing
    assert table.nodes_of("agv1") == {"A3", "B3"}


def test_route_visiting_a_node_twice_keeps_it_until_the_last_visit() -> None:
    table = ReservationTable()
    table.reserve_route("agv1", ["A1", "A2", "A1", "B1"], ["A1-A2", "A1-A2", "A1-B1"])
    table.release_passed("agv1", "A2")
    assert table.nodes_of("agv1") == {"A1", "A2", "B1"}  # A1 and its lane are needed again
    assert table.lanes_of("agv1") == {"A1-A2", "A1-B1"}
    table.release_passed("agv1", "B1")
    assert table.nodes_of("agv1") == {"B1"}
    assert table.lanes_of("agv1") == frozenset()


def test_parked_vehicles_and_blocked_for() -> None:
    table = ReservationTable()
    table.set_parked("agv2", "C1")
    table.reserve_route("agv1", ["A1", "B1"], ["A1-B1"])
    nodes, lanes = table.blocked_for("agv1")
    assert (nodes, lanes) == (frozenset({"C1"}), frozenset())
    nodes, lanes = table.blocked_for("agv2")
    assert (nodes, lanes) == (frozenset({"A1", "B1"}), frozenset({"A1-B1"}))
    assert table.blocked_for("agv3") == (frozenset({"A1", "B1", "C1"}), frozenset({"A1-B1"}))

    table.release_all("agv1", keep_node="B1")
    assert table.nodes_of("agv1") == {"B1"}
    assert table.parked_node("agv1") == "B1"
    assert not table.has_route("agv1")
    table.release_all("agv1", keep_node=None)
    assert table.nodes_of("agv1") == frozenset()

    table.set_parked("agv2", "C2")  # moved: the old node is free
    assert table.holder_of_node("C1") is None
    assert table.holder_of_node("C2") == "agv2"


def test_conflicting_reservations_raise() -> None:
    table = ReservationTable()
    table.reserve_route("agv1", ["A1", "A2"], ["A1-A2"])
    table.set_parked("agv2", "C1")
    with pytest.raises(ReservationConflictError, match="node A1 is held by vehicle agv1"):
        table.reserve_route("agv2", ["C1", "B1", "A1", "A2"], ["B1-C1", "A1-B1", "A1-A2"])
    with pytest.raises(ReservationConflictError, match="lane A1-A2"):
        table.reserve_route("agv2", ["C1", "X", "Y"], ["B1-C1", "A1-A2"])
    with pytest.raises(ReservationConflictError, match="node C1 is held by vehicle agv2"):
        table.set_parked("agv1", "C1")
    # a refused reservation leaves everything as it was
    assert table.nodes_of("agv2") == {"C1"}
    assert table.nodes_of("agv1") == {"A1", "A2"}
    with pytest.raises(ValueError, match="lane"):
        table.reserve_route("agv3", ["B2", "B3"], [])
