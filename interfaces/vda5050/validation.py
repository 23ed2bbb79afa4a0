"""Validation of VDA 5050 messages against the official 2.1 JSON schemas shipped in `schemas/`.

Two validators, one answer. jsonschema (Draft 2020-12, what the schemas declare) is the reference and
writes every reason. fastjsonschema compiles each schema to Python and answers "valid" about 12 times
sooner, which is what the onboard cycle pays for on nearly every message (issue 4). It knows drafts up
to 07 only; the official schemas use nothing whose meaning changed since (type, properties, required,
items as one schema, enum, minimum, maximum, format date-time, $ref to definitions; checked when the
schemas are compiled). A message the fast path accepts is valid; anything else goes to jsonschema,
whose verdict and reasons stand (decision 65). tests/interfaces/vda5050/test_vda5050_validation.py
shows both accept and reject the same messages.
"""

from __future__ import annotations

import calendar
import json
import re
from collections.abc import Iterable
from functools import cache
from importlib import resources
from typing import Any

import fastjsonschema  # type: ignore[import-untyped]  # ships no type information
from jsonschema import Draft202012Validator, FormatChecker, ValidationError

from interfaces.vda5050.topics import Topic

# jsonschema checks "date-time" only when the optional rfc3339-validator package is installed, which
# this project does not depend on; the header timestamp is checked by our own RFC 3339 test instead.
_FORMAT_CHECKER = FormatChecker()
_RFC3339 = re.compile(
    r"(\d{4})-(\d{2})-(\d{2})[Tt](\d{2}):(\d{2}):(\d{2})(?:\.\d+)?(?:[Zz]|[+-](\d{2}):(\d{2}))",
    re.ASCII,
)

_DAYS_IN_MONTH = (31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31)

# A reason quotes the offending value; a long string or a whole sub-tree would flood a log line.
_MAX_REASON_CHARS = 240
# How many reasons str(MessageRejected) shows; `reasons` keeps all of them.
_MAX_REASONS_SHOWN = 20


def _is_rfc3339_date_time(instance: object) -> bool:
    if not isinstance(instance, str):
        return True  # the "type" keyword reports non-strings
    match = _RFC3339.fullmatch(instance)
    if match is None:
        return False
    year, month, day, hour, minute, second = (int(g) for g in match.groups()[:6])
    if not 1 <= month <= 12:
        return False
    days = _DAYS_IN_MONTH[month - 1] + (1 if month == 2 and calendar.isleap(year) else 0)
    if not (1 <= day <= days and hour <= 23 and minute <= 59 and second <= 60):  # 60: leap second
        return False
    offset_hour, offset_minute = match.group(7), match.group(8)
    return offset_hour is None or (int(offset_hour) <= 23 and int(offset_minute) <= 59)


_FORMAT_CHECKER.checks("date-time")(_is_rfc3339_date_time)


class MessageRejected(ValueError):  # noqa: N818 (the name is the contract other code catches)
    """A received message that cannot be used: not UTF-8, not JSON, not an object, or not valid for
    its topic. `reasons` names each problem with the field it is in."""

    def __init__(self, topic: Topic, reasons: list[str]) -> None:
        super().__init__(topic, reasons)  # args match __init__ so the exception pickles
        self.topic = topic
        self.reasons = list(reasons)

    def __str__(self) -> str:
        shown = "; ".join(self.reasons[:_MAX_REASONS_SHOWN])
        hidden = len(self.reasons) - _MAX_REASONS_SHOWN
        more = f"; and {hidden} more" if hidden > 0 else ""
        return f"{Topic(self.topic).value} message rejected: {shown}{more}"


def schema(topic: Topic) -> dict[str, Any]:
    """The official JSON schema of `topic`, parsed (a fresh copy, safe to modify)."""
    parsed: dict[str, Any] = json.loads(_schema_text(Topic(topic)))
    return parsed


@cache
def _schema_text(topic: Topic) -> str:
    return (
        resources.files("interfaces.vda5050")
        .joinpath("schemas", f"{topic.value}.schema")
        .read_text(encoding="utf-8")
    )


@cache
def _validator(topic: Topic) -> Draft202012Validator:
    return Draft202012Validator(schema(topic), format_checker=_FORMAT_CHECKER)


def field_path(parts: Iterable[str | int]) -> str:
    """`("nodes", 0, "sequenceId")` -> `"nodes[0].sequenceId"`, the spelling used in every reason."""
    out = ""
    for part in parts:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else part
    return out


def _reason(error: ValidationError) -> str:
    path = field_path(error.absolute_path)
    text = f"{path}: {error.message}" if path else error.message
    if len(text) > _MAX_REASON_CHARS:
        text = text[: _MAX_REASON_CHARS - 1] + "…"
    return text


# The keywords whose meaning is the same in draft-07 and 2020-12 (and so in both validators). A schema
# using any other is refused by the fast path at compile time instead of being checked by the wrong rules.
_FAST_KEYWORDS = frozenset({
    "$schema", "$ref", "definitions", "type", "properties", "required", "items", "enum", "minimum",
    "maximum", "format", "title", "description", "examples", "unit", "subtopic",  # the last four: annotations
})
_DRAFT_07 = "http://json-schema.org/draft-07/schema#"


def _fast_keywords(node: Any) -> set[str]:
    """Every keyword used in a schema (the names under `properties` and `definitions` are not keywords)."""
    found: set[str] = set()
    if isinstance(node, dict):
        for key, value in node.items():
            found.add(key)
            children = value.values() if key in ("properties", "definitions") and isinstance(value, dict) else [value]
            for child in children:
                found |= _fast_keywords(child)
    elif isinstance(node, list):
        for child in node:
            found |= _fast_keywords(child)
    return found


@cache
def _fast_validator(topic: Topic) -> Any:
    return compile_fast(schema(topic), topic.value)


def compile_fast(definition: dict[str, Any], name: str) -> Any:
    """The draft-07 fast validator of a 2020-12 schema, refused (ValueError) if the schema uses anything
    the two drafts read differently. Modifies `definition`."""
    unknown = _fast_keywords(definition) - _FAST_KEYWORDS
    if unknown:
        raise ValueError(f"{name} schema uses {sorted(unknown)}: not checked alike by the draft-07 fast path")
    if any(isinstance(n, list) for n in _items_values(definition)):
        raise ValueError(f"{name} schema has an array-form 'items' (prefixItems in 2020-12)")
    definition["$schema"] = _DRAFT_07
    # use_default=False: the validator never writes into the message; our date-time check, as jsonschema's.
    return fastjsonschema.compile(definition, use_default=False, formats={"date-time": _is_rfc3339_date_time},
                                  detailed_exceptions=False)


def _items_values(node: Any) -> list[Any]:
    if isinstance(node, dict):
        out = [node["items"]] if "items" in node else []
        for value in node.values():
            out += _items_values(value)
        return out
    if isinstance(node, list):
        return [v for child in node for v in _items_values(child)]
    return []


def fast_accepts(topic: Topic, message: dict[str, Any]) -> bool:
    """The fast path's verdict alone: True only when the compiled draft-07 validator finds no violation."""
    try:
        _fast_validator(Topic(topic))(message)
    except fastjsonschema.JsonSchemaValueException:
        return False
    except (TypeError, ValueError, RecursionError):
        return False  # whatever the fast path cannot decide, the reference decides
    return True


def reference_reasons(topic: Topic, message: dict[str, Any]) -> list[str]:
    """jsonschema's reasons alone (Draft 2020-12, the reference)."""
    return [_reason(error) for error in _validator(Topic(topic)).iter_errors(message)]


def validate(topic: Topic, message: dict[str, Any]) -> list[str]:
    """Every violation of `topic`'s official schema, e.g. "nodes[0].sequenceId: -1 is less than the
    minimum of 0"; empty when the message is valid."""
    if fast_accepts(topic, message):
        return []
    return reference_reasons(topic, message)
