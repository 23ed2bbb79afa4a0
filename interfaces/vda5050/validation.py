"""Validation of VDA 5050 messages against the official 2.1 JSON schemas shipped in `schemas/`."""

from __future__ import annotations

import calendar
import json
import re
from collections.abc import Iterable
from functools import cache
from importlib import resources
from typing import Any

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


def validate(topic: Topic, message: dict[str, Any]) -> list[str]:
    """Every violation of `topic`'s official schema, e.g. "nodes[0].sequenceId: -1 is less than the
    minimum of 0"; empty when the message is valid."""
    return [_reason(error) for error in _validator(Topic(topic)).iter_errors(message)]
