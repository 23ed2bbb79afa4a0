"""The fast validator (fastjsonschema, draft-07) and the reference (jsonschema, Draft 2020-12) accept and
reject the same messages: the fully populated message of every topic, and each of them with every field
in turn (and every sub-tree, and the whole document) replaced by values of the wrong type, out of range,
at the boundaries, or removed."""

from __future__ import annotations

import copy
import json
import random
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from interfaces.vda5050 import Message, MessageRejected, Topic, decode, encode
from interfaces.vda5050.validation import compile_fast, fast_accepts, reference_reasons, schema, validate

MakeMessage = dict[Topic, Callable[[], Message]]

# Wrong types, the bool/int/float edges of JSON Schema's "integer" and "number", boundary values of the
# schemas' minimum/maximum, enum near-misses, timestamps valid and not.
_VALUES: tuple[Any, ...] = (
    None, True, False, 0, -1, 1, 1.0, 0.5, -0.0, 2**64, -(2**63), 1e308, "", "x", "NONE", "none",
    "2026-01-01T00:00:00Z", "2026-02-30T00:00:00Z", "2026-01-01 00:00:00", [], [1], {}, {"x": 1}, 100, 101, 6.3,
)


def _paths(document: Any, at: tuple[str | int, ...] = ()) -> Iterator[tuple[str | int, ...]]:
    yield at
    if isinstance(document, dict):
        for key, value in document.items():
            yield from _paths(value, (*at, key))
    elif isinstance(document, list):
        for i, value in enumerate(document):
            yield from _paths(value, (*at, i))


def _replaced(document: dict[str, Any], path: tuple[str | int, ...], value: Any, delete: bool) -> Any:
    out = copy.deepcopy(document)
    if not path:
        return value
    target: Any = out
    for part in path[:-1]:
        target = target[part]
    if delete:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return out


def _corpus(topic: Topic, document: dict[str, Any]) -> Iterator[Any]:
    """The valid document, then for every path: removed (keys only) and four values from `_VALUES`
    (a different four per path, so every value meets every kind of field across the corpus)."""
    yield document
    for n, path in enumerate(_paths(document)):
        if path and isinstance(path[-1], str):
            yield _replaced(document, path, None, delete=True)
        for k in range(4):
            yield _replaced(document, path, _VALUES[(4 * n + k + len(topic.value)) % len(_VALUES)], delete=False)


def _agree(topic: Topic, document: Any) -> bool:
    """Asserts the two validators agree on `document`; returns whether it is valid."""
    reasons = reference_reasons(topic, document)
    fast = fast_accepts(topic, document)
    assert fast == (not reasons), (topic, document, reasons)
    assert validate(topic, document) == reasons  # the public answer is the reference's, reasons included
    return fast


@pytest.mark.parametrize("topic", list(Topic), ids=[t.value for t in Topic])
def test_fast_and_reference_validators_accept_and_reject_the_same_messages(
    topic: Topic, make_message: MakeMessage
) -> None:
    document = json.loads(encode(make_message[topic]()))
    verdicts = [_agree(topic, d) for d in _corpus(topic, document)]
    # Both sides are exercised: the corpus holds valid variants (a value the schema allows) and many invalid.
    assert verdicts[0] is True
    assert sum(verdicts) >= (2 if len(verdicts) > 100 else 1)
    assert len(verdicts) - sum(verdicts) > len(verdicts) // 3


def test_validators_agree_on_randomly_mutated_payloads(make_message: MakeMessage) -> None:
    """Byte-level mutations of valid payloads that still parse: the same mutations as the codec's fuzz."""
    rng = random.Random(71)
    seeds = {topic: encode(make()) for topic, make in make_message.items()}
    checked = 0
    for _ in range(1500):
        topic = rng.choice(list(Topic))
        payload = bytearray(seeds[topic])
        for _ in range(rng.randrange(1, 4)):
            at = rng.randrange(len(payload))
            if rng.random() < 0.5:
                payload[at] = rng.choice(b'{}[]":,0123456789.e-')
            else:
                payload.insert(at, rng.choice(b'{}[]":,0123456789.e-'))
        try:
            document = json.loads(bytes(payload))
        except ValueError:
            continue
        _agree(topic, document)
        checked += 1
    assert checked > 100


def test_decode_gives_the_reference_reasons_for_an_invalid_message(make_message: MakeMessage) -> None:
    document = make_message[Topic.ORDER]().to_dict()
    document["nodes"][0]["sequenceId"] = -1
    document["headerId"] = 1.5
    with pytest.raises(MessageRejected) as rejected:
        decode(Topic.ORDER, json.dumps(document).encode())
    assert rejected.value.reasons == reference_reasons(Topic.ORDER, document)
    assert rejected.value.reasons == ["headerId: 1.5 is not of type 'integer'",
                                      "nodes[0].sequenceId: -1 is less than the minimum of 0"]


def test_the_fast_validator_never_writes_into_the_message(make_message: MakeMessage) -> None:
    for topic, make in make_message.items():
        document = json.loads(encode(make()))
        before = copy.deepcopy(document)
        assert fast_accepts(topic, document)
        assert document == before


@pytest.mark.parametrize("extra", [
    {"prefixItems": [{"type": "string"}]},
    {"unevaluatedProperties": False},
    {"dependentRequired": {"a": ["b"]}},
    {"items": [{"type": "string"}]},
    {"$defs": {"x": {"type": "string"}}},
    {"const": 1},
])
def test_the_fast_path_refuses_a_schema_that_uses_what_the_drafts_read_differently(extra: dict[str, Any]) -> None:
    definition = schema(Topic.ORDER)
    definition["properties"]["nodes"].update(extra)
    with pytest.raises(ValueError, match=r"fast path|prefixItems"):
        compile_fast(definition, "order")


def test_every_official_schema_compiles_for_the_fast_path() -> None:
    for topic in Topic:
        assert callable(compile_fast(schema(topic), topic.value))
