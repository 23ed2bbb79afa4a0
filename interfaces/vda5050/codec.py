"""Payload bytes <-> VDA 5050 messages, and the order rules the JSON schema cannot express.

`decode` is the only door for messages from the network: whatever the bytes, it returns a message that
is valid for its topic's official schema or raises MessageRejected, whose reasons go into the
`validationError` / `orderError` the vehicle reports (VDA 5050 §6.6.4).
"""

from __future__ import annotations

import json
import math
import types
import typing
from collections.abc import Callable
from json.encoder import encode_basestring
from typing import Any, Literal, overload

from interfaces.vda5050.messages import (
    _STATE_NODE_POSITION_KEYS,
    MESSAGE_TYPES,
    BlockingType,
    Connection,
    Edge,
    Factsheet,
    InstantActions,
    Message,
    Node,
    NodeState,
    Order,
    State,
    Visualization,
    _field_codecs,
    _Json,
    _plain,
)
from interfaces.vda5050.topics import Topic
from interfaces.vda5050.validation import MessageRejected, field_path, validate

# Deeper than any VDA 5050 message needs (an action parameter's value is the only open-ended part).
# The limit keeps recursive code downstream (schema validation, json.dumps) far from the recursion
# limit whatever a sender nests.
MAX_NESTING_DEPTH = 64

_HEADER_KEYS = ("headerId", "timestamp", "version", "manufacturer", "serialNumber")
_BLOCKING_TYPES = frozenset(b.value for b in BlockingType)


def encode(message: Message) -> bytes:
    """Compact UTF-8 JSON of `message.to_dict()`. NaN and infinity raise ValueError (§6.1.4).

    Written by a generated per-class encoder (`_fast_encoder`) that gives the same bytes as
    `encode_reference` without building the dict: the state is sent on the fleet link's cycle, which
    coincides with every other onboard group (issue 4's p99, decision 59)."""
    return _fast_encoder(type(message))(message).encode("utf-8")


def encode_reference(message: Message) -> bytes:
    """The definition of the wire format `encode` writes: json.dumps of `to_dict()`, compact."""
    text = json.dumps(message.to_dict(), separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    return text.encode("utf-8")


# ---------------------------------------------------------------------------------------------------
# Generated encoders. One function per class, written from its field codecs, adds ',"key":value' for
# each field that is not None, in field order, as `to_dict` and json.dumps do. A value is written by
# the json module's own C routines (encode_basestring, float.__repr__, int.__repr__: what json.dumps
# calls) when its class is the one the field declares (a StrEnum and numpy.float64 count); anything
# else (an int in a float field, a raw JSON dict, a str subclass with its own __str__, a nested object
# of another class) goes through `_plain` and json.dumps with `encode`'s options, which writes a value
# the same alone as inside the document. The key filters of NodeState.to_dict and
# Visualization.to_dict are repeated in _KEPT_KEYS; a class with any other to_dict of its own is
# written by it. tests/interfaces/vda5050/test_vda5050_fast_encode.py compares the bytes with
# `encode_reference` for every message type with every optional field set, and off the fast paths.

_dumps = json.JSONEncoder(separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode
_Encoder = Callable[[Any], str]
# (class, JSON key) -> the keys of that nested object the class's own to_dict keeps, as it filters them.
_KEPT_KEYS: dict[tuple[type[Any], str], Callable[[str], bool]] = {
    (NodeState, "nodePosition"): _STATE_NODE_POSITION_KEYS.__contains__,
    (Visualization, "agvPosition"): lambda key: key != "mapDescription",
}
_FILTERING_CLASSES = frozenset(cls for cls, _ in _KEPT_KEYS)
_ENCODERS: dict[tuple[type[Any], Callable[[str], bool] | None], _Encoder] = {}


def _plain_dumps(value: Any) -> str:
    # As to_dict: its _plain first (str() of a str subclass, copies of dict and list), then json.dumps.
    return _dumps(_plain(value))


def _dumps_dict(obj: Any) -> str:
    return _dumps(obj.to_dict())


def _fast_encoder(cls: type[Any], kept: Callable[[str], bool] | None = None) -> _Encoder:
    encoder = _ENCODERS.get((cls, kept))
    if encoder is None:
        if cls.to_dict is not _Json.to_dict and cls not in _FILTERING_CLASSES:
            # A to_dict this generator does not know: use it.
            encoder = _dumps_dict if kept is None else _filtered_dumps(kept)
        else:
            encoder = _generate(cls, kept)
        _ENCODERS[(cls, kept)] = encoder
    return encoder


def _scalar_expression(base: Any) -> str:
    """Python source that writes the field's value `v`, exact for the declared class, else json.dumps."""
    if base is str:
        # A StrEnum's str() is its content, which encode_basestring writes; another str subclass's may not be.
        return "_str(v) if v.__class__ is str or (isinstance(v, str) and v.__class__.__str__ is _str_str) " \
            "else _plain(v)"
    if base is float:  # json.dumps writes float.__repr__ of any float (numpy.float64 too) and refuses NaN, inf
        return "_float(v) if isinstance(v, float) and _finite(v) else _plain(v)"
    if base is bool:
        return "('true' if v else 'false') if v.__class__ is bool else _plain(v)"
    if base is int:
        return "_int(v) if v.__class__ is int else _plain(v)"
    return "_plain(v)"


def _generate(cls: type[Any], kept: Callable[[str], bool] | None) -> _Encoder:
    hints = typing.get_type_hints(cls)
    env: dict[str, Any] = {"_str": encode_basestring, "_float": float.__repr__, "_int": int.__repr__,
                           "_plain": _plain_dumps, "_dict": _dumps_dict, "_str_str": str.__str__,
                           "_finite": math.isfinite}
    # Each field adds ',"key":value' to one string (in-place concatenation, no list to join); the
    # leading comma goes at the end.
    lines = [f"def encode_{cls.__name__}(o):", "    s = ''"]
    for i, codec in enumerate(_field_codecs(cls)):
        if kept is not None and not kept(codec.key):
            continue
        key = "," + json.dumps(codec.key) + ":"
        lines += [f"    v = o.{codec.attribute}", "    if v is not None:"]
        if codec.nested is None:
            hint = hints[codec.attribute]
            options = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
            base = next(option for option in options if option is not type(None))
            lines.append(f"        s += {key!r} + ({_scalar_expression(base)})")
            continue
        env[f"_cls{i}"] = codec.nested
        env[f"_enc{i}"] = _fast_encoder(codec.nested, _KEPT_KEYS.get((cls, codec.key)))
        # A nested object of another class: its own to_dict (filtered where this class filters), as
        # the reference does.
        filtered = _KEPT_KEYS.get((cls, codec.key))
        env[f"_other{i}"] = _dumps_dict if filtered is None else _filtered_dumps(filtered)
        if codec.is_list:
            item = f"_enc{i}(x) if x.__class__ is _cls{i} else _other{i}(x)"
            lines.append(f"        s += {key!r} + '[' + ','.join([{item} for x in v]) + ']'")
        else:
            lines.append(f"        s += {key!r} + (_enc{i}(v) if v.__class__ is _cls{i} else _other{i}(v))")
    lines.append("    return '{' + s[1:] + '}'")
    # Source built from the field codecs above, no outside input.
    exec(compile("\n".join(lines), f"<vda5050 encoder {cls.__name__}>", "exec"), env)
    encoder: _Encoder = env[f"encode_{cls.__name__}"]
    return encoder


def _filtered_dumps(kept: Callable[[str], bool]) -> _Encoder:
    def dumps(obj: Any) -> str:
        return _dumps({k: v for k, v in obj.to_dict().items() if kept(k)})
    return dumps


# Generated at import (18 ms measured, loaded machine), not in the first fleet-link cycle that sends.
for _cls in MESSAGE_TYPES.values():
    _fast_encoder(_cls)


@overload
def decode(topic: Literal[Topic.ORDER], payload: bytes) -> Order: ...
@overload
def decode(topic: Literal[Topic.INSTANT_ACTIONS], payload: bytes) -> InstantActions: ...
@overload
def decode(topic: Literal[Topic.STATE], payload: bytes) -> State: ...
@overload
def decode(topic: Literal[Topic.VISUALIZATION], payload: bytes) -> Visualization: ...
@overload
def decode(topic: Literal[Topic.CONNECTION], payload: bytes) -> Connection: ...
@overload
def decode(topic: Literal[Topic.FACTSHEET], payload: bytes) -> Factsheet: ...
@overload
def decode(topic: Topic, payload: bytes) -> Message: ...
def decode(topic: Topic, payload: bytes) -> Message:
    """The message of `topic` carried by `payload`.

    Raises MessageRejected, and nothing else, for a payload that is not UTF-8, not JSON (NaN and
    infinity included), not a JSON object, nested deeper than MAX_NESTING_DEPTH, holds a string that is
    not valid Unicode, or violates the topic's schema. The header is required on every topic, also
    where the schema leaves it optional (factsheet, visualization): the project always sends it.
    """
    topic = Topic(topic)
    document = _parse(topic, payload)
    # In this order: the structure check keeps the schema validator's recursion shallow.
    reasons = _structure_reasons(document) or validate(topic, document) or _header_reasons(document)
    if reasons:
        raise MessageRejected(topic, reasons)
    cls = MESSAGE_TYPES[topic]
    try:
        return cls.from_dict(document)
    except (KeyError, TypeError, ValueError) as exc:  # a schema-valid shape from_dict cannot hold
        raise MessageRejected(topic, [f"cannot be read as {cls.__name__}: {exc!r}"]) from exc


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a JSON number (VDA 5050 §6.1.4 excludes NaN and infinity)")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"number {text[:40]} is out of the float64 range")
    return value


def _parse(topic: Topic, payload: bytes) -> dict[str, Any]:
    try:
        text = bytes(payload).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MessageRejected(topic, [f"payload is not UTF-8: {exc.reason} at byte {exc.start}"]) from None
    try:
        document = json.loads(text, parse_constant=_reject_constant, parse_float=_finite_float)
    except json.JSONDecodeError as exc:
        reason = f"payload is not JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
        raise MessageRejected(topic, [reason]) from None
    except ValueError as exc:  # from the hooks above, or an integer too long to convert
        raise MessageRejected(topic, [f"payload is not usable JSON: {exc}"]) from None
    except RecursionError:
        raise MessageRejected(topic, ["payload is nested too deeply to parse"]) from None
    if not isinstance(document, dict):
        kind = {list: "an array", str: "a string", bool: "a boolean", type(None): "null"}.get(
            type(document), "a number"
        )
        raise MessageRejected(topic, [f"top level: expected a JSON object, got {kind}"])
    return document


def _printable(text: str) -> str:
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def _is_valid_unicode(text: str) -> bool:
    # JSON escapes can spell lone UTF-16 surrogates ("\ud800"), which no UTF-8 encoder accepts.
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _structure_reasons(document: dict[str, Any]) -> list[str]:
    """Nesting depth and string validity, walked without recursion so no input can exhaust the stack."""
    reasons: list[str] = []
    stack: list[tuple[Any, tuple[str | int, ...]]] = [(document, ())]
    while stack:
        value, path = stack.pop()
        if len(path) > MAX_NESTING_DEPTH:
            return [_printable(f"{field_path(path)}: nested deeper than {MAX_NESTING_DEPTH} levels")]
        if isinstance(value, str):
            if not _is_valid_unicode(value):
                reasons.append(_printable(f"{field_path(path)}: string holds a lone UTF-16 surrogate"))
        elif isinstance(value, dict):
            for key, item in reversed(value.items()):
                if not _is_valid_unicode(key):
                    where = field_path((*path, key))
                    reasons.append(_printable(f"{where}: key holds a lone UTF-16 surrogate"))
                stack.append((item, (*path, key)))
        elif isinstance(value, list):
            stack.extend((item, (*path, i)) for i, item in reversed(list(enumerate(value))))
    return reasons


def _header_reasons(document: dict[str, Any]) -> list[str]:
    return [
        f"{key}: missing; agv-stack requires the full header on every topic"
        for key in _HEADER_KEYS
        if key not in document
    ]


# ---------------------------------------------------------------------------------------------------
# Order semantics (VDA 5050 2.1 §6.6)


def _in_sequence(order: Order) -> list[tuple[str, Node | Edge]]:
    """Nodes and edges in traversal order (n0, e0, n1, e1, ...) with their field paths."""
    out: list[tuple[str, Node | Edge]] = []
    for i in range(max(len(order.nodes), len(order.edges))):
        if i < len(order.nodes):
            out.append((f"nodes[{i}]", order.nodes[i]))
        if i < len(order.edges):
            out.append((f"edges[{i}]", order.edges[i]))
    return out


def check_order(order: Order) -> list[str]:
    """The rules of §6.6 beyond the schema: at least one node and one edge fewer than nodes; node
    sequenceIds even and rising by 2, each edge's the odd one between its nodes; edge i leads from
    node i to node i+1; the released base precedes the horizon and ends on a node; actionIds unique in
    the order; blockingType one of NONE, SOFT, HARD. Returns one reason per violation, empty when
    the order is fine."""
    return [
        *_count_reasons(order.nodes, order.edges),
        *_sequence_id_reasons(order.nodes, order.edges),
        *_connection_reasons(order.nodes, order.edges),
        *_release_reasons(_in_sequence(order)),
        *_action_reasons(_in_sequence(order)),
    ]


def _count_reasons(nodes: list[Node], edges: list[Edge]) -> list[str]:
    if not nodes:
        return ["nodes: an order needs at least one node"]
    if len(edges) != len(nodes) - 1:
        return [f"edges: {len(nodes)} nodes need {len(nodes) - 1} edges, got {len(edges)}"]
    return []


def _sequence_id_reasons(nodes: list[Node], edges: list[Edge]) -> list[str]:
    # Expected values count from the first node (an order update starts at the stitching node's
    # sequenceId), so one wrong id gives one reason instead of shifting everything after it.
    if not nodes:
        return []
    first = nodes[0].sequence_id
    reasons: list[str] = []
    if first % 2 != 0:
        reasons.append(f"nodes[0].sequenceId: {first} is odd; nodes take even sequenceIds")
    for i, node in enumerate(nodes[1:], start=1):
        if node.sequence_id != first + 2 * i:
            reasons.append(
                f"nodes[{i}].sequenceId: {node.sequence_id}, expected {first + 2 * i} (nodes[0] + {2 * i})"
            )
    for i, edge in enumerate(edges):
        if edge.sequence_id % 2 == 0:
            reasons.append(f"edges[{i}].sequenceId: {edge.sequence_id} is even; edges take odd sequenceIds")
        elif edge.sequence_id != first + 2 * i + 1:
            reasons.append(
                f"edges[{i}].sequenceId: {edge.sequence_id}, expected {first + 2 * i + 1} "
                f"(between nodes[{i}] and nodes[{i + 1}])"
            )
    return reasons


def _connection_reasons(nodes: list[Node], edges: list[Edge]) -> list[str]:
    reasons: list[str] = []
    for i, edge in enumerate(edges):
        if i < len(nodes) and edge.start_node_id != nodes[i].node_id:
            reasons.append(
                f"edges[{i}].startNodeId: {edge.start_node_id!r}, expected {nodes[i].node_id!r} "
                f"(nodes[{i}].nodeId)"
            )
        if i + 1 < len(nodes) and edge.end_node_id != nodes[i + 1].node_id:
            reasons.append(
                f"edges[{i}].endNodeId: {edge.end_node_id!r}, expected {nodes[i + 1].node_id!r} "
                f"(nodes[{i + 1}].nodeId)"
            )
    return reasons


def _release_reasons(sequence: list[tuple[str, Node | Edge]]) -> list[str]:
    reasons: list[str] = []
    first_unreleased: str | None = None
    for where, item in sequence:
        if not item.released:
            first_unreleased = first_unreleased or where
        elif first_unreleased is not None:
            reasons.append(
                f"{where}.released: released after the unreleased {first_unreleased}; "
                "the base must precede the horizon"
            )
            break
    released = [(where, item) for where, item in sequence if item.released]
    if released and isinstance(released[-1][1], Edge):
        reasons.append(
            f"{released[-1][0]}.released: the base ends on this edge; it must end on a node "
            "(an edge is released only with both its nodes)"
        )
    return reasons


def _action_reasons(sequence: list[tuple[str, Node | Edge]]) -> list[str]:
    reasons: list[str] = []
    first_use: dict[str, str] = {}
    for where, item in sequence:
        for j, action in enumerate(item.actions):
            at = f"{where}.actions[{j}]"
            if action.blocking_type not in _BLOCKING_TYPES:
                reasons.append(f"{at}.blockingType: {action.blocking_type!r} is not one of NONE, SOFT, HARD")
            if action.action_id in first_use:
                reasons.append(
                    f"{at}.actionId: {action.action_id!r} is already used by {first_use[action.action_id]}; "
                    "actionIds are unique within an order"
                )
            else:
                first_use[action.action_id] = at
    return reasons
