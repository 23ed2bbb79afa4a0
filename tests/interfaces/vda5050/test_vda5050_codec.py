"""encode / decode: the wire format, and that bad payloads are rejected with reasons and nothing else."""

from __future__ import annotations

import json
import pickle
import random
from collections.abc import Callable
from typing import Any

import pytest

from interfaces.vda5050 import (
    MAX_NESTING_DEPTH,
    MESSAGE_TYPES,
    Connection,
    ConnectionState,
    Message,
    MessageRejected,
    Order,
    Topic,
    Velocity,
    Visualization,
    decode,
    encode,
)

MakeMessage = dict[Topic, Callable[[], Message]]


def _order_payload(order: Order, change: Callable[[dict[str, Any]], object] | None = None) -> bytes:
    d = order.to_dict()
    if change is not None:
        change(d)
    return json.dumps(d).encode("utf-8")


def _reasons(topic: Topic, payload: bytes) -> list[str]:
    with pytest.raises(MessageRejected) as caught:
        decode(topic, payload)
    assert caught.value.topic is topic
    assert caught.value.reasons, "a rejection always says why"
    return caught.value.reasons


# --- encode -------------------------------------------------------------------------------------


def test_encode_is_compact_utf8_json_of_to_dict(full_order: Order) -> None:
    full_order.nodes[0].node_description = "Müller's aisle"
    payload = encode(full_order)
    assert json.loads(payload.decode("utf-8")) == full_order.to_dict()
    assert b'", "' not in payload and b'": ' not in payload
    assert "Müller".encode() in payload  # UTF-8, not \\u escapes


def test_encode_refuses_nan() -> None:
    vis = Visualization(0, "2026-01-01T00:00:00Z", "2.1.0", "m", "s", velocity=Velocity(vx=float("nan")))
    with pytest.raises(ValueError, match="JSON compliant"):
        encode(vis)


def test_decode_of_encode_is_identity(message: Message) -> None:
    decoded = decode(message.TOPIC, encode(message))
    assert type(decoded) is MESSAGE_TYPES[message.TOPIC]
    assert decoded == message


def test_decode_connection() -> None:
    payload = (
        b'{"headerId":3,"timestamp":"2026-01-01T00:00:00.000Z","version":"2.1.0",'
        b'"manufacturer":"acme","serialNumber":"s1","connectionState":"CONNECTIONBROKEN"}'
    )
    assert decode(Topic.CONNECTION, payload) == Connection(
        3, "2026-01-01T00:00:00.000Z", "2.1.0", "acme", "s1", ConnectionState.CONNECTIONBROKEN
    )


# --- rejections -----------------------------------------------------------------------------------


def test_reject_non_utf8() -> None:
    assert _reasons(Topic.ORDER, b'{"orderId": "\xff\xfe"}') == [
        "payload is not UTF-8: invalid start byte at byte 13"
    ]


@pytest.mark.parametrize("payload", [b"", b"{nodes", b'{"a": 1,}', b"{'a': 1}", b'\xef\xbb\xbf{"a": 1}'])
def test_reject_non_json(payload: bytes) -> None:
    (reason,) = _reasons(Topic.ORDER, payload)
    assert reason.startswith("payload is not JSON: ")


@pytest.mark.parametrize(
    ("payload", "kind"),
    [
        (b"[]", "an array"),
        (b'[{"headerId": 1}]', "an array"),
        (b'"order"', "a string"),
        (b"3.5", "a number"),
        (b"true", "a boolean"),
        (b"null", "null"),
    ],
)
def test_reject_a_top_level_that_is_not_an_object(payload: bytes, kind: str) -> None:
    assert _reasons(Topic.STATE, payload) == [f"top level: expected a JSON object, got {kind}"]


def test_reject_order_missing_nodes(full_order: Order) -> None:
    assert _reasons(Topic.ORDER, _order_payload(full_order, lambda d: d.pop("nodes"))) == [
        "'nodes' is a required property"
    ]


def test_reject_order_with_negative_sequence_id(full_order: Order) -> None:
    def change(d: dict[str, Any]) -> None:
        d["nodes"][0]["sequenceId"] = -1

    assert _reasons(Topic.ORDER, _order_payload(full_order, change)) == [
        "nodes[0].sequenceId: -1 is less than the minimum of 0"
    ]


@pytest.mark.parametrize(
    ("path", "value", "reason"),
    [
        (("headerId",), "7", "headerId: '7' is not of type 'integer'"),
        (("headerId",), 7.5, "headerId: 7.5 is not of type 'integer'"),
        (("orderUpdateId",), True, "orderUpdateId: True is not of type 'integer'"),
        (("orderId",), 12, "orderId: 12 is not of type 'string'"),
        (("nodes",), {}, "nodes: {} is not of type 'array'"),
        (("nodes", 1, "released"), "yes", "nodes[1].released: 'yes' is not of type 'boolean'"),
        (("nodes", 0, "nodePosition", "x"), "1.0", "nodes[0].nodePosition.x: '1.0' is not of type 'number'"),
        (
            ("edges", 0, "actions", 0, "actionParameters", 0, "value"),
            None,
            "edges[0].actions[0].actionParameters[0].value: "
            "None is not of type 'array', 'boolean', 'number', 'string', 'object'",
        ),
    ],
)
def test_reject_wrong_types_naming_the_field(
    full_order: Order, path: tuple[str | int, ...], value: object, reason: str
) -> None:
    def change(d: dict[str, Any]) -> None:
        target: Any = d
        for part in path[:-1]:
            target = target[part]
        target[path[-1]] = value

    assert _reasons(Topic.ORDER, _order_payload(full_order, change)) == [reason]


def test_reject_lists_every_violation(full_order: Order) -> None:
    def change(d: dict[str, Any]) -> None:
        d["headerId"] = "x"
        del d["edges"][1]["startNodeId"]

    assert _reasons(Topic.ORDER, _order_payload(full_order, change)) == [
        "headerId: 'x' is not of type 'integer'",
        "edges[1]: 'startNodeId' is a required property",
    ]


@pytest.mark.parametrize("literal", [b"NaN", b"Infinity", b"-Infinity", b"1e400", b"-2e308"])
def test_reject_nan_and_infinity(full_order: Order, literal: bytes) -> None:
    payload = encode(full_order).replace(b'"maxSpeed":0.5', b'"maxSpeed":' + literal)
    (reason,) = _reasons(Topic.ORDER, payload)
    assert reason.startswith("payload is not usable JSON: ")


def test_reject_an_integer_too_long_to_convert(full_order: Order) -> None:
    payload = encode(full_order).replace(b'"headerId":7', b'"headerId":' + b"9" * 5000)
    (reason,) = _reasons(Topic.ORDER, payload)
    assert reason.startswith("payload is not usable JSON: ")


def test_reject_a_lone_surrogate_naming_the_field(full_order: Order) -> None:
    payload = encode(full_order).replace(b'"nodeId":"B"', b'"nodeId":"B\\ud800"')
    assert _reasons(Topic.ORDER, payload) == ["nodes[1].nodeId: string holds a lone UTF-16 surrogate"]
    payload = encode(full_order).replace(b'"zoneSetId"', b'"zone\\udfffSetId"')
    assert _reasons(Topic.ORDER, payload) == ["zone\\udfffSetId: key holds a lone UTF-16 surrogate"]


def test_accept_a_surrogate_pair(full_order: Order) -> None:
    payload = encode(full_order).replace(b'"nodeId":"B"', b'"nodeId":"B\\ud83d\\ude9a"')
    assert decode(Topic.ORDER, payload).nodes[1].node_id == "B\U0001f69a"


def test_reject_nesting_deeper_than_the_limit(full_order: Order) -> None:
    def nest(depth: int) -> Callable[[dict[str, Any]], None]:
        def change(d: dict[str, Any]) -> None:
            value: Any = 1
            for _ in range(depth):
                value = [value]
            d["nodes"][0]["actions"][0]["actionParameters"][0]["value"] = value

        return change

    # the value sits 6 levels down: nodes, [0], actions, [0], actionParameters, [0], value
    decode(Topic.ORDER, _order_payload(full_order, nest(MAX_NESTING_DEPTH - 7)))
    (reason,) = _reasons(Topic.ORDER, _order_payload(full_order, nest(MAX_NESTING_DEPTH - 6)))
    assert reason.startswith("nodes[0].actions[0].actionParameters[0].value[0]")
    assert reason.endswith(f"nested deeper than {MAX_NESTING_DEPTH} levels")


def test_reject_nesting_beyond_the_parser() -> None:
    assert _reasons(Topic.ORDER, b"[" * 100_000) == ["payload is nested too deeply to parse"]


def test_reject_a_bad_timestamp(full_order: Order) -> None:
    def change(d: dict[str, Any]) -> None:
        d["timestamp"] = "2026-01-01T25:00:00Z"

    assert _reasons(Topic.ORDER, _order_payload(full_order, change)) == [
        "timestamp: '2026-01-01T25:00:00Z' is not a 'date-time'"
    ]


@pytest.mark.parametrize("topic", [Topic.VISUALIZATION, Topic.FACTSHEET])
def test_reject_a_missing_header_where_the_schema_allows_it(topic: Topic, make_message: MakeMessage) -> None:
    d = make_message[topic]().to_dict()
    del d["headerId"], d["timestamp"]
    assert _reasons(topic, json.dumps(d).encode()) == [
        "headerId: missing; agv-stack requires the full header on every topic",
        "timestamp: missing; agv-stack requires the full header on every topic",
    ]


def test_reject_a_message_of_another_topic(make_message: MakeMessage) -> None:
    payload = encode(make_message[Topic.STATE]())
    assert "'nodes' is a required property" in _reasons(Topic.ORDER, payload)


def test_message_rejected_is_a_value_error_that_lists_its_reasons_and_pickles() -> None:
    error = MessageRejected(Topic.ORDER, ["a: bad", "b: worse"])
    assert isinstance(error, ValueError)
    assert str(error) == "order message rejected: a: bad; b: worse"
    copy = pickle.loads(pickle.dumps(error))
    assert (copy.topic, copy.reasons) == (Topic.ORDER, ["a: bad", "b: worse"])


def test_message_rejected_str_stays_short_with_many_reasons() -> None:
    error = MessageRejected(Topic.STATE, [f"errors[{i}]: bad" for i in range(100)])
    assert str(error).endswith("errors[19]: bad; and 80 more")
    assert len(error.reasons) == 100


# --- fuzzing: whatever arrives, decode returns a message or raises MessageRejected -----------------


def _decode_or_reject(topic: Topic, payload: bytes) -> None:
    try:
        message = decode(topic, payload)
    except MessageRejected as rejected:
        assert rejected.reasons
        assert all(isinstance(r, str) and r for r in rejected.reasons)
        str(rejected).encode("utf-8")  # reasons can always be logged
    else:
        assert type(message) is MESSAGE_TYPES[topic]
        encode(message)  # and whatever is accepted can be sent on


def test_fuzz_random_bytes() -> None:
    rng = random.Random(5050)
    alphabet = b'{}[]":,0123456789.eE+-truefalsnl \\u'
    for i in range(3000):
        n = rng.randrange(0, 200)
        if i % 2:
            payload = bytes(rng.randrange(256) for _ in range(n))
        else:
            payload = bytes(rng.choice(alphabet) for _ in range(n))  # bytes that look like JSON
        _decode_or_reject(rng.choice(list(Topic)), payload)


def test_fuzz_mutated_valid_payloads(make_message: MakeMessage) -> None:
    rng = random.Random(2026)
    seeds = {topic: encode(make()) for topic, make in make_message.items()}
    for _ in range(3000):
        topic = rng.choice(list(Topic))
        payload = bytearray(seeds[topic])
        for _ in range(rng.randrange(1, 4)):
            at = rng.randrange(len(payload))
            mutation = rng.randrange(3)
            if mutation == 0:
                payload[at] = rng.randrange(256)
            elif mutation == 1:
                del payload[at]
            else:
                payload.insert(at, rng.choice(b'{}[]":,0-9.e\\'))
        _decode_or_reject(topic, bytes(payload))


def _random_json(rng: random.Random, depth: int = 0) -> Any:
    kind = rng.randrange(9 if depth < 3 else 6)
    if kind == 0:
        return None
    if kind == 1:
        return rng.choice([True, False])
    if kind == 2:
        return rng.choice([0, -1, 1, 2**31, 2**64, -(2**63)])
    if kind == 3:
        return rng.choice([0.5, -1.5, 1e308, -0.0, 3.0])
    if kind == 4:
        return rng.choice(["", "A", "NONE", "2026-01-01T00:00:00Z", "ü" * 3, "\U0001f69a"])
    if kind == 5:
        return rng.choice([[], {}])
    if kind in (6, 7):
        return [_random_json(rng, depth + 1) for _ in range(rng.randrange(3))]
    keys = ["x", "nodeId", "actions", "sequenceId", "released", "value"]
    return {rng.choice(keys): _random_json(rng, depth + 1) for _ in range(rng.randrange(3))}


def _replace_somewhere(rng: random.Random, document: Any, value: Any) -> Any:
    """`document` with one randomly chosen value (or the whole document) replaced by `value`."""
    if not isinstance(document, dict | list) or not document or rng.random() < 0.25:
        return value
    if isinstance(document, dict):
        key = rng.choice(list(document))
        if rng.random() < 0.1:
            del document[key]
        else:
            document[key] = _replace_somewhere(rng, document[key], value)
    else:
        i = rng.randrange(len(document))
        document[i] = _replace_somewhere(rng, document[i], value)
    return document


def test_fuzz_type_confusion(make_message: MakeMessage) -> None:
    rng = random.Random(42)
    for _ in range(2000):
        topic = rng.choice(list(Topic))
        document = _replace_somewhere(rng, make_message[topic]().to_dict(), _random_json(rng))
        _decode_or_reject(topic, json.dumps(document).encode("utf-8"))
