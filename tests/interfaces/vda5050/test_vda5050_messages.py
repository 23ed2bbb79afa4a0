"""Message dataclasses: round trips, JSON spelling against the official schemas, schema validity."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import pytest
from jsonschema import Draft202012Validator

from interfaces.vda5050 import (
    Action,
    AgvPosition,
    BlockingType,
    Envelope2d,
    Factsheet,
    Message,
    Node,
    NodePosition,
    NodeState,
    Order,
    State,
    Topic,
    Velocity,
    Visualization,
    json_key,
    schema,
    validate,
)

# Optional fields the examples leave unset on purpose, with the reason.
_UNSET_ON_PURPOSE = {
    ("AgvAction", "blocking_types"),  # the official factsheet.schema rejects every value
    ("AgvPosition", "map_description"),  # set in the state example, not in visualization's schema
    # the state schema's nodePosition has x, y, theta and mapId only
    ("NodePosition", "allowed_deviation_xy"),
    ("NodePosition", "allowed_deviation_theta"),
    ("NodePosition", "map_description"),
}


def _resolve(node: dict[str, Any], root: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in node:
        ref = node["$ref"]
        assert ref.startswith("#/"), ref
        target: Any = root
        for part in ref[2:].split("/"):
            target = target[part]
        node = target
    return node


def _unknown_keys(value: Any, node: dict[str, Any], root: dict[str, Any], path: str) -> list[str]:
    """Every object key in `value` that its schema node does not declare, recursively."""
    node = _resolve(node, root)
    unknown: list[str] = []
    if isinstance(value, dict) and "properties" in node:
        for key, item in value.items():
            if key not in node["properties"]:
                unknown.append(f"{path}.{key}")
            else:
                unknown += _unknown_keys(item, node["properties"][key], root, f"{path}.{key}")
    elif isinstance(value, list) and isinstance(node.get("items"), dict):
        for i, item in enumerate(value):
            unknown += _unknown_keys(item, node["items"], root, f"{path}[{i}]")
    return unknown


def _fields_set(obj: Any, seen: dict[tuple[str, str], bool]) -> None:
    """For each (class, field) met anywhere in `obj`: whether any instance has it set (not None, not [])."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            key = (type(obj).__name__, f.name)
            seen[key] = seen.get(key, False) or (value is not None and value != [])
            _fields_set(value, seen)
    elif isinstance(obj, list):
        for item in obj:
            _fields_set(item, seen)


def test_examples_are_fully_populated(message: Message) -> None:
    seen: dict[tuple[str, str], bool] = {}
    _fields_set(message, seen)
    never_set = {key for key, is_set in seen.items() if not is_set}
    assert never_set <= _UNSET_ON_PURPOSE


def test_round_trip_through_dict(message: Message) -> None:
    d = message.to_dict()
    assert type(message).from_dict(d) == message
    assert type(message).from_dict(d).to_dict() == d


def test_round_trip_through_json_text(message: Message) -> None:
    d = json.loads(json.dumps(message.to_dict()))
    assert type(message).from_dict(d) == message


def test_every_key_is_a_property_of_the_schema(message: Message) -> None:
    root = schema(message.TOPIC)
    d = message.to_dict()
    assert _unknown_keys(d, root, root, "") == []
    assert set(d) <= set(root["properties"])


def test_unknown_key_check_catches_a_misspelling(full_order: Order) -> None:
    root = schema(Topic.ORDER)
    d = full_order.to_dict()
    d["nodes"][1]["actions"][0]["actionParameters"][0]["Key"] = "x"
    d["edges"][0]["maxspeed"] = 1.0
    assert _unknown_keys(d, root, root, "") == [
        ".nodes[1].actions[0].actionParameters[0].Key",
        ".edges[0].maxspeed",
    ]


def test_order_keys_recursively_camel_case_as_in_schema(full_order: Order) -> None:
    root = schema(Topic.ORDER)
    d = full_order.to_dict()
    assert list(d) == [
        "headerId",
        "timestamp",
        "version",
        "manufacturer",
        "serialNumber",
        "orderId",
        "orderUpdateId",
        "nodes",
        "edges",
        "zoneSetId",
    ]
    node_schema = root["properties"]["nodes"]["items"]
    edge_schema = root["properties"]["edges"]["items"]
    action_schema = root["definitions"]["action"]
    for node in d["nodes"]:
        assert set(node) <= set(node_schema["properties"])
        assert set(node["nodePosition"]) == set(node_schema["properties"]["nodePosition"]["properties"])
        for action in node["actions"]:
            assert set(action) == set(action_schema["properties"])
    for edge in d["edges"]:
        assert set(edge) == set(edge_schema["properties"])
        for action in edge["actions"]:
            assert set(action) == set(action_schema["properties"])


def test_examples_validate_against_the_official_schema(message: Message) -> None:
    assert validate(message.TOPIC, message.to_dict()) == []


@pytest.mark.parametrize("topic", list(Topic))
def test_shipped_schemas_are_valid_draft_2020_12(topic: Topic) -> None:
    Draft202012Validator.check_schema(schema(topic))


def test_schema_returns_a_fresh_copy() -> None:
    schema(Topic.ORDER)["required"].clear()
    assert "nodes" in schema(Topic.ORDER)["required"]


@pytest.mark.parametrize(
    ("attribute", "key"),
    [
        ("serial_number", "serialNumber"),
        ("allowed_deviation_xy", "allowedDeviationXY"),
        ("allowed_deviation_theta", "allowedDeviationTheta"),
        ("e_stop", "eStop"),
        ("envelopes2d", "envelopes2d"),
        ("value_data_type", "valueDataType"),
        ("x", "x"),
    ],
)
def test_json_key(attribute: str, key: str) -> None:
    assert json_key(attribute) == key


def test_optional_fields_are_left_out_when_none_and_default_lists_written() -> None:
    node = Node("A", 0, True, [Action("pick", "a1", BlockingType.HARD)])
    assert node.to_dict() == {
        "nodeId": "A",
        "sequenceId": 0,
        "released": True,
        "actions": [{"actionType": "pick", "actionId": "a1", "blockingType": "HARD", "actionParameters": []}],
    }
    assert Velocity().to_dict() == {}


def test_enum_values_are_written_as_plain_strings() -> None:
    d = Action("pick", "a1", BlockingType.SOFT).to_dict()
    assert d["blockingType"] == "SOFT"
    assert type(d["blockingType"]) is str


def test_from_dict_turns_integral_floats_into_ints() -> None:
    node = Node.from_dict({"nodeId": "A", "sequenceId": 2.0, "released": True, "actions": []})
    assert node.sequence_id == 2
    assert type(node.sequence_id) is int


def test_from_dict_names_a_missing_required_field() -> None:
    with pytest.raises(KeyError, match="actions"):
        Node.from_dict({"nodeId": "A", "sequenceId": 0, "released": True})


def test_from_dict_rejects_an_object_where_an_array_belongs() -> None:
    with pytest.raises(TypeError, match="actions"):
        Node.from_dict({"nodeId": "A", "sequenceId": 0, "released": True, "actions": {}})


def test_to_dict_does_not_share_lists_with_the_message(full_order: Order, full_factsheet: Factsheet) -> None:
    full_order.to_dict()["nodes"].clear()
    assert len(full_order.nodes) == 3
    factsheet = full_factsheet
    factsheet.to_dict()["typeSpecification"]["localizationTypes"].clear()
    assert factsheet.type_specification.localization_types == ["NATURAL", "DMC"]


def test_node_state_writes_only_the_state_schemas_position_fields() -> None:
    position = NodePosition(1.0, 2.0, "floor1", 0.5, 0.1, 0.2, "ground floor")
    state_node = NodeState("A", 0, True, node_position=position)
    assert state_node.to_dict()["nodePosition"] == {"x": 1.0, "y": 2.0, "theta": 0.5, "mapId": "floor1"}
    from_node = NodeState.from_node(Node("A", 0, True, [], node_position=position))
    assert from_node.node_position == NodePosition(1.0, 2.0, "floor1", theta=0.5)


def test_state_node_and_edge_states_follow_the_order(full_state: State, full_order: Order) -> None:
    state, order = full_state, full_order
    assert [n.node_id for n in state.node_states] == ["B", "C"]
    assert [(e.edge_id, e.sequence_id) for e in state.edge_states] == [("A-B", 1), ("B-C", 3)]
    assert state.edge_states[0].trajectory == order.edges[0].trajectory


def test_visualization_leaves_out_map_description() -> None:
    position = AgvPosition(1.0, 2.0, 0.0, "floor1", True, map_description="ground floor")
    vis = Visualization(0, "2026-01-01T00:00:00.000Z", "2.1.0", "acme", "s1", agv_position=position)
    assert "mapDescription" not in vis.to_dict()["agvPosition"]
    assert position.map_description == "ground floor"  # the message itself is not changed


def test_envelope_set_name_alias() -> None:
    envelope = Envelope2d("DEFAULT", [{"x": 0.0, "y": 0.0}])
    assert envelope.set_name == "DEFAULT"
    assert envelope.to_dict()["set"] == "DEFAULT"


def test_official_factsheet_schema_rejects_any_blocking_types(full_factsheet: Factsheet) -> None:
    # Documents a defect of the shipped 2.1 schema (enum on the array, not on its items): if a fixed
    # schema is dropped in, this test fails and AgvAction.blocking_types can be used again.
    factsheet = full_factsheet
    factsheet.protocol_features.agv_actions[0].blocking_types = ["HARD"]
    reasons = validate(Topic.FACTSHEET, factsheet.to_dict())
    assert len(reasons) == 1
    assert reasons[0].startswith("protocolFeatures.agvActions[0].blockingTypes: ")


@pytest.mark.parametrize(
    "timestamp",
    [
        "2026-01-01T00:00:00Z",
        "2026-01-01T00:00:01.250Z",
        "2024-02-29T23:59:59.9+01:00",
        "2016-12-31T23:59:60Z",  # a leap second
    ],
)
def test_valid_timestamps(timestamp: str, full_order: Order) -> None:
    order = full_order
    order.timestamp = timestamp
    assert validate(Topic.ORDER, order.to_dict()) == []


@pytest.mark.parametrize(
    "timestamp",
    [
        "yesterday",
        "2026-01-01",
        "2026-01-01 00:00:00Z",
        "2026-01-01T00:00:00",
        "2026-13-01T00:00:00Z",
        "2025-02-29T00:00:00Z",
        "2026-01-01T24:00:00Z",
        "2026-01-01T00:00:00+25:00",
        "٢٠٢٦-01-01T00:00:00Z",
    ],
)
def test_invalid_timestamps_are_reported(timestamp: str, full_order: Order) -> None:
    order = full_order
    order.timestamp = timestamp
    assert validate(Topic.ORDER, order.to_dict()) == [f"timestamp: {timestamp!r} is not a 'date-time'"]


def test_validate_reports_the_field_path(full_order: Order) -> None:
    d = full_order.to_dict()
    d["nodes"][0]["sequenceId"] = -1
    d["edges"][1]["actions"] = [{"actionId": "x", "actionType": "beep", "blockingType": "LOUD"}]
    assert validate(Topic.ORDER, d) == [
        "nodes[0].sequenceId: -1 is less than the minimum of 0",
        "edges[1].actions[0].blockingType: 'LOUD' is not one of ['NONE', 'SOFT', 'HARD']",
    ]


def test_validate_shortens_reasons_that_quote_long_values(full_order: Order) -> None:
    d = full_order.to_dict()
    d["orderId"] = ["x" * 10_000]
    (reason,) = validate(Topic.ORDER, d)
    assert reason.startswith("orderId: ['xxx")
    assert len(reason) <= 240


def test_order_dataclass_signature_matches_the_contract() -> None:
    # Positional header first, then the order's own fields, as other code constructs it.
    order = Order(1, "2026-01-01T00:00:00Z", "2.1.0", "m", "s", "o", 0, [], [])
    assert (order.header_id, order.serial_number, order.order_id, order.zone_set_id) == (1, "s", "o", None)
    assert Order.TOPIC is Topic.ORDER
