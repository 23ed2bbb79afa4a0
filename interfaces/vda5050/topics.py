"""VDA 5050 topic names and the Zenoh key expressions that carry them.

Keys follow the MQTT topic levels suggested by VDA 5050 §6.3, `uagv/v2/<manufacturer>/<serialNumber>/
<topic>`, so a Zenoh-MQTT bridge can map them one to one.
"""

from __future__ import annotations

import re
from enum import StrEnum

INTERFACE_NAME = "uagv"
MAJOR_VERSION = "v2"
PROTOCOL_VERSION = "2.1.0"


class Topic(StrEnum):
    ORDER = "order"
    INSTANT_ACTIONS = "instantActions"
    STATE = "state"
    VISUALIZATION = "visualization"
    CONNECTION = "connection"
    FACTSHEET = "factsheet"


# VDA 5050 §6.1.2 / §6.3: the characters permitted in IDs and in the serial-number topic level. It
# also keeps out `/` (a level separator) and `*`, `$`, `?`, `#` (wildcards or reserved in Zenoh and
# MQTT), so a key built from these parts can never match more than one vehicle.
_TOPIC_LEVEL = re.compile(r"[A-Za-z0-9_.:-]+")


def _check_level(what: str, value: str) -> None:
    if not isinstance(value, str) or _TOPIC_LEVEL.fullmatch(value) is None:
        raise ValueError(
            f"{what} {value!r} must be a non-empty string of A-Z a-z 0-9 _ - . : (VDA 5050 §6.1.2)"
        )


def topic_key(manufacturer: str, serial_number: str, topic: Topic) -> str:
    """The key of one vehicle's topic, e.g. `uagv/v2/acme/mx1-007/state`."""
    _check_level("manufacturer", manufacturer)
    _check_level("serial number", serial_number)
    return f"{INTERFACE_NAME}/{MAJOR_VERSION}/{manufacturer}/{serial_number}/{Topic(topic).value}"


def all_vehicles_key(topic: Topic) -> str:
    """A Zenoh key expression matching `topic` of every vehicle of every manufacturer."""
    return f"{INTERFACE_NAME}/{MAJOR_VERSION}/*/*/{Topic(topic).value}"


def parse_topic_key(key: str) -> tuple[str, str, Topic]:
    """Split a concrete topic key into (manufacturer, serial number, topic).

    Raises ValueError for anything `topic_key` could not have produced, so a message that arrived on
    an unexpected key is never attributed to a vehicle.
    """
    parts = key.split("/")
    if len(parts) != 5:
        raise ValueError(
            f"topic key {key!r} must have 5 levels "
            f"({INTERFACE_NAME}/{MAJOR_VERSION}/<manufacturer>/<serialNumber>/<topic>)"
        )
    interface, version, manufacturer, serial_number, topic_name = parts
    if interface != INTERFACE_NAME or version != MAJOR_VERSION:
        raise ValueError(f"topic key {key!r} must start with {INTERFACE_NAME}/{MAJOR_VERSION}/")
    _check_level("manufacturer", manufacturer)
    _check_level("serial number", serial_number)
    try:
        topic = Topic(topic_name)
    except ValueError:
        known = ", ".join(t.value for t in Topic)
        raise ValueError(f"topic key {key!r}: unknown topic {topic_name!r} (one of {known})") from None
    return manufacturer, serial_number, topic
