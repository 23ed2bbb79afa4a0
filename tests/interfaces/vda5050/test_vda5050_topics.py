"""Topic keys and header ids."""

from __future__ import annotations

import pytest

from interfaces.vda5050 import (
    INTERFACE_NAME,
    MAJOR_VERSION,
    PROTOCOL_VERSION,
    HeaderIds,
    Topic,
    all_vehicles_key,
    parse_topic_key,
    topic_key,
)


def test_constants() -> None:
    assert (INTERFACE_NAME, MAJOR_VERSION, PROTOCOL_VERSION) == ("uagv", "v2", "2.1.0")
    assert [t.value for t in Topic] == [
        "order",
        "instantActions",
        "state",
        "visualization",
        "connection",
        "factsheet",
    ]


def test_topic_key_shape() -> None:
    assert topic_key("acme", "mx1-007", Topic.STATE) == "uagv/v2/acme/mx1-007/state"
    assert topic_key("acme", "0001", Topic.INSTANT_ACTIONS) == "uagv/v2/acme/0001/instantActions"


@pytest.mark.parametrize("topic", list(Topic))
@pytest.mark.parametrize(
    ("manufacturer", "serial"), [("acme", "mx1-007"), ("KIT", "0001"), ("a.b_c", "x:y-z.9_Q")]
)
def test_topic_key_round_trip(manufacturer: str, serial: str, topic: Topic) -> None:
    parsed = parse_topic_key(topic_key(manufacturer, serial, topic))
    assert parsed == (manufacturer, serial, topic)
    assert parsed[2] is topic


@pytest.mark.parametrize(
    "bad", ["", "a/b", "a*", "*", "**", "a b", "$sys", "a$", "ä", "a#", "a?", "a\n", "a+b", "a\\b"]
)
def test_topic_key_rejects_bad_characters(bad: str) -> None:
    with pytest.raises(ValueError, match="manufacturer"):
        topic_key(bad, "s1", Topic.ORDER)
    with pytest.raises(ValueError, match="serial number"):
        topic_key("acme", bad, Topic.ORDER)


def test_topic_key_rejects_an_unknown_topic() -> None:
    with pytest.raises(ValueError):
        topic_key("acme", "s1", "orders")  # type: ignore[arg-type]


def test_all_vehicles_key() -> None:
    assert all_vehicles_key(Topic.ORDER) == "uagv/v2/*/*/order"
    assert all_vehicles_key(Topic.CONNECTION) == "uagv/v2/*/*/connection"


@pytest.mark.parametrize(
    "key",
    [
        "",
        "uagv/v2/acme/s1",
        "uagv/v2/acme/s1/state/extra",
        "uagv/v2/acme/s1/state/",
        "/uagv/v2/acme/s1/state",
        "mqtt/v2/acme/s1/state",
        "uagv/v1/acme/s1/state",
        "uagv/v2/acme/s1/States",
        "uagv/v2/acme/s1/orders",
        "uagv/v2/*/*/state",
        "uagv/v2/acme//state",
        "uagv/v2/ac me/s1/state",
        "uagv/v2/acme/s$1/state",
    ],
)
def test_parse_topic_key_rejects_malformed_keys(key: str) -> None:
    with pytest.raises(ValueError):
        parse_topic_key(key)


def test_keys_are_valid_zenoh_key_expressions() -> None:
    zenoh = pytest.importorskip("zenoh")
    key = topic_key("a.b_c", "x:y-z.9_Q", Topic.STATE)
    assert str(zenoh.KeyExpr(key)) == key
    assert zenoh.KeyExpr(all_vehicles_key(Topic.STATE)).intersects(zenoh.KeyExpr(key))
    assert not zenoh.KeyExpr(all_vehicles_key(Topic.ORDER)).intersects(zenoh.KeyExpr(key))


def test_header_ids_count_per_topic_from_zero() -> None:
    ids = HeaderIds()
    assert [ids.next(Topic.ORDER) for _ in range(3)] == [0, 1, 2]
    assert ids.next(Topic.STATE) == 0
    assert ids.next(Topic.ORDER) == 3
    assert [ids.next(Topic.STATE), ids.next(Topic.VISUALIZATION), ids.next(Topic.STATE)] == [1, 0, 2]


def test_header_ids_of_two_senders_are_independent() -> None:
    first, second = HeaderIds(), HeaderIds()
    first.next(Topic.STATE)
    first.next(Topic.STATE)
    assert second.next(Topic.STATE) == 0
    assert first.next(Topic.STATE) == 2


def test_header_ids_accept_the_topic_name() -> None:
    ids = HeaderIds()
    ids.next(Topic.CONNECTION)
    assert ids.next("connection") == 1  # type: ignore[arg-type]
