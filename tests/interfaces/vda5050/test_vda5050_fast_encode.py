"""`encode`'s generated per-class encoders write the same bytes as `encode_reference` (json.dumps of
to_dict), whatever the values: exact classes, the subclasses and stand-ins that take json.dumps's path,
left-out optional fields, the key filters of NodeState and Visualization."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import numpy as np
import pytest

from interfaces.vda5050 import (
    AgvPosition,
    ErrorReference,
    Information,
    Message,
    NodePosition,
    NodeState,
    State,
    Topic,
    Velocity,
    Visualization,
    encode,
    validate,
)
from interfaces.vda5050.codec import encode_reference


def _same(message: Message) -> bytes:
    fast = encode(message)
    assert fast == encode_reference(message)
    return fast


def test_every_fully_populated_message_encodes_as_the_reference(message: Message) -> None:
    payload = _same(message)
    assert validate(message.TOPIC, json.loads(payload)) == []  # what we send stays valid for the schema


def test_full_state_with_every_optional_field_set_is_byte_identical(full_state: State) -> None:
    state = full_state
    # A node position with the order-only fields too, which NodeState.to_dict leaves out.
    state.node_states[0].node_position = NodePosition(1.0, 2.0, "floor1", theta=0.1, allowed_deviation_xy=0.1,
                                                      allowed_deviation_theta=0.2, map_description="ground")
    assert all(getattr(state, f.name) is not None for f in dataclasses.fields(state))
    assert all(getattr(state.node_states[0], f.name) is not None for f in dataclasses.fields(NodeState))
    payload = _same(state)
    document = json.loads(payload)
    assert "allowedDeviationXY" not in document["nodeStates"][0]["nodePosition"]  # NodeState's filter
    assert validate(Topic.STATE, document) == []


@pytest.mark.parametrize("name", [f.name for f in dataclasses.fields(State)])
def test_state_with_one_field_left_out_is_byte_identical(full_state: State, name: str) -> None:
    state = full_state
    setattr(state, name, None)  # required fields too: to_dict skips every None
    _same(state)


class _Shouting(str):  # a str subclass whose str() is not its content (as a (str, Enum)): json.dumps's path
    __slots__ = ()

    def __str__(self) -> str:
        return str.__str__(self).upper()


class _MyPosition(NodePosition):  # another class where NodePosition is declared: its own to_dict
    __slots__ = ()

    def to_dict(self) -> dict[str, Any]:
        return {**super(NodePosition, self).to_dict(), "mapDescription": "overridden"}


def test_values_off_the_fast_path_are_byte_identical(full_state: State) -> None:
    state = full_state
    state.header_id = True  # bool in an int field
    state.order_update_id = 3.0  # type: ignore[assignment]  # a float in an int field
    state.last_node_id = _Shouting("loud")
    state.order_id = "ünïcode \"quoted\" \\ \n\t\u2028 \x00"
    state.battery_state.battery_charge = 80  # an int in a float field
    state.battery_state.battery_voltage = np.float64(47.123456789)
    state.distance_since_last_node = -0.0
    assert state.agv_position is not None
    state.agv_position.x = 1e-320  # subnormal
    state.agv_position.y = 1.7976931348623157e308
    state.node_states[0].node_position = _MyPosition(1.0, 2.0, "m", theta=0.5, map_description="x")
    state.node_states.append(NodeState("n", 2, True))  # no position
    state.edge_states[0].trajectory = {"degree": 1, "knotVector": (0.0, 1.0), "controlPoints": []}
    state.maps = [{"mapId": "a", 1: "integer key"}]
    state.information = [Information("t", "INFO", info_references=[ErrorReference(_Shouting("loud"), "v")])]
    _same(state)


def test_visualization_leaves_out_map_description_as_the_reference(full_state: State) -> None:
    assert full_state.agv_position is not None and full_state.agv_position.map_description is not None
    vis = Visualization(1, "2026-01-01T00:00:00.000Z", "2.1.0", "m", "s", agv_position=full_state.agv_position,
                        velocity=full_state.velocity)
    payload = _same(vis)
    assert b"mapDescription" not in payload
    empty = Visualization(1, "2026-01-01T00:00:00.000Z", "2.1.0", "m", "s")
    assert _same(empty) == encode_reference(empty)
    sub = Visualization(1, "t", "2.1.0", "m", "s", agv_position=AgvPosition(0.0, 0.0, 0.0, "m", True),
                        velocity=Velocity())
    assert json.loads(_same(sub))["velocity"] == {}


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), np.float64("nan")])
def test_nan_and_infinity_raise_as_the_reference(bad: float) -> None:
    vis = Visualization(1, "t", "2.1.0", "m", "s", velocity=Velocity(vx=bad))
    with pytest.raises(ValueError, match="not JSON compliant") as fast:
        encode(vis)
    with pytest.raises(ValueError) as reference:
        encode_reference(vis)
    assert str(fast.value) == str(reference.value)
