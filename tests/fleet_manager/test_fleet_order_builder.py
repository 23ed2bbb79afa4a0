"""build_order: a VDA 5050 order valid for the official schema and for check_order."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_fleet_fixtures import grid_layout

from fleet_manager.order_builder import build_cancel_order, build_order
from interfaces.layout import Layout
from interfaces.vda5050 import Order, Topic, check_order, decode, encode, validate


@pytest.fixture
def layout(tmp_path: Path) -> Layout:
    return grid_layout(tmp_path)


def _order(layout: Layout, path: list[str], pick: str, drop: str) -> Order:
    return build_order(
        7,
        "2026-01-01T00:00:01.250Z",
        "acme",
        "agv1",
        "T0001-0",
        0,
        path,
        layout,
        pick_node=pick,
        drop_node=drop,
        max_speed_m_s=0.8,
    )


def test_order_is_valid_for_schema_and_order_rules(layout: Layout) -> None:
    order = _order(layout, ["A1", "A2", "B2", "C2"], pick="A2", drop="C2")
    document = json.loads(encode(order))
    assert validate(Topic.ORDER, document) == []
    assert check_order(order) == []
    assert decode(Topic.ORDER, encode(order)) == order  # round trip through the codec
    assert (document["headerId"], document["version"], document["orderUpdateId"]) == (7, "2.1.0", 0)


def test_sequence_ids_edges_and_positions(layout: Layout) -> None:
    order = _order(layout, ["A1", "A2", "B2", "C2"], pick="A2", drop="C2")
    assert [n.sequence_id for n in order.nodes] == [0, 2, 4, 6]
    assert [e.sequence_id for e in order.edges] == [1, 3, 5]
    assert all(n.released for n in order.nodes) and all(e.released for e in order.edges)
    assert [(e.edge_id, e.start_node_id, e.end_node_id) for e in order.edges] == [
        ("A1-A2", "A1", "A2"),
        ("A2-B2", "A2", "B2"),
        ("B2-C2", "B2", "C2"),
    ]
    assert all(e.length == pytest.approx(2.0) and e.max_speed == 0.8 for e in order.edges)
    # B2 is driven through: no heading to hold and the wide deviation range
    b2 = order.nodes[2].node_position
    assert b2 is not None
    assert (b2.x, b2.y, b2.theta, b2.map_id) == (3.0, 3.0, None, "test_grid_map")
    assert (b2.allowed_deviation_xy, b2.allowed_deviation_theta) == (0.3, None)
    # the pick node (A2) and the drop node (C2) are stops: heading and the tight range
    for stop in (order.nodes[1], order.nodes[3]):
        p = stop.node_position
        assert p is not None
        assert (p.theta, p.allowed_deviation_xy, p.allowed_deviation_theta) == (0.0, 0.05, 0.1)


def test_pick_on_first_visit_and_drop_at_the_end(layout: Layout) -> None:
    # the route passes the pick node twice (there and back); pick happens on the first visit
    order = _order(layout, ["A1", "A2", "A3", "A2", "B2"], pick="A2", drop="B2")
    actions = [[(a.action_type, a.action_id, a.blocking_type) for a in n.actions] for n in order.nodes]
    assert actions == [
        [],
        [("pick", "T0001-0-pick", "HARD")],
        [],
        [],
        [("drop", "T0001-0-drop", "HARD")],
    ]
    pick = order.nodes[1].actions[0]
    params = {p.key: p.value for p in pick.action_parameters}
    assert params["duration"] == 2.0
    assert {"stationType", "loadType"} <= params.keys()
    assert check_order(order) == []


def test_vehicle_already_at_pick_and_one_node_order(layout: Layout) -> None:
    order = _order(layout, ["B2", "C2"], pick="B2", drop="C2")
    assert [a.action_type for a in order.nodes[0].actions] == ["pick"]
    single = _order(layout, ["B2"], pick="B2", drop="B2")
    assert [a.action_type for a in single.nodes[0].actions] == ["pick", "drop"]
    assert single.edges == []
    assert check_order(single) == [] and validate(Topic.ORDER, single.to_dict()) == []


def test_bad_paths_are_refused(layout: Layout) -> None:
    with pytest.raises(ValueError, match="not at the drop node"):
        _order(layout, ["A1", "A2"], pick="A1", drop="A3")
    with pytest.raises(ValueError, match="pick node 'C3' is not on the path"):
        _order(layout, ["A1", "A2"], pick="C3", drop="A2")
    with pytest.raises(ValueError, match="no lane between 'A1' and 'B2'"):
        _order(layout, ["A1", "B2"], pick="A1", drop="B2")


def test_cancel_order_is_valid() -> None:
    message = build_cancel_order(3, "2026-01-01T00:00:01.000Z", "acme", "agv1", "T0001-0")
    assert validate(Topic.INSTANT_ACTIONS, message.to_dict()) == []
    assert [(a.action_type, a.action_id) for a in message.actions] == [("cancelOrder", "T0001-0-cancel")]
