"""Zenoh sessions configured the one way this project uses them, and the real-time `Transport`.

Peer mode, multicast scouting off, explicit tcp endpoints: sessions find each other only through the
endpoints they are given (gossip then lets a late observer reach every peer it learns of).
"""

from __future__ import annotations

import json
import socket
from collections.abc import Sequence
from typing import Any

import zenoh

from interfaces.transport import LivelinessEvent, Received

LOOPBACK = "127.0.0.1"
INBOX_CAPACITY = 10_000  # messages held per subscription before Zenoh drops the oldest


def free_loopback_endpoint() -> str:
    """A tcp endpoint on a loopback port that is free now, so several runs can go at once."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        port = s.getsockname()[1]
    return f"tcp/{LOOPBACK}:{port}"


def check_endpoint(endpoint: str) -> str:
    """Accept only tcp/<host>:<port> locators; reject anything that would turn on scouting."""
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    if proto != "tcp" or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"Zenoh endpoint {endpoint!r}: expected tcp/<host>:<port>, e.g. tcp/127.0.0.1:7447")
    return endpoint


def session_config(listen: Sequence[str] = (), connect: Sequence[str] = (), mode: str = "peer") -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([check_endpoint(e) for e in listen]))
    conf.insert_json5("connect/endpoints", json.dumps([check_endpoint(e) for e in connect]))
    return conf


def open_session(listen: Sequence[str] = (), connect: Sequence[str] = (), mode: str = "peer") -> zenoh.Session:
    return zenoh.open(session_config(listen, connect, mode))


class _ZenohInbox:
    def __init__(self, session: zenoh.Session, key_expr: str) -> None:
        self._sub = session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(INBOX_CAPACITY))

    def drain(self) -> list[Received]:
        out: list[Received] = []
        while (sample := self._sub.try_recv()) is not None:
            out.append(Received(str(sample.key_expr), sample.payload.to_bytes()))
        return out


class _ZenohLiveliness:
    def __init__(self, session: zenoh.Session, key_expr: str) -> None:
        self._sub = session.liveliness().declare_subscriber(
            key_expr, zenoh.handlers.FifoChannel(INBOX_CAPACITY), history=True
        )

    def drain(self) -> list[LivelinessEvent]:
        out: list[LivelinessEvent] = []
        while (sample := self._sub.try_recv()) is not None:
            out.append(LivelinessEvent(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))
        return out


class _ZenohOutlet:
    def __init__(self, session: zenoh.Session, key: str) -> None:
        self._pub = session.declare_publisher(key)

    def put(self, payload: bytes) -> None:
        self._pub.put(payload)


class ZenohTransport:
    """The real-time `Transport`: messages are delivered as they arrive."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._outlets: dict[str, _ZenohOutlet] = {}

    def publisher(self, key: str) -> _ZenohOutlet:
        if key not in self._outlets:
            self._outlets[key] = _ZenohOutlet(self.session, key)
        return self._outlets[key]

    def subscribe(self, key_expr: str) -> _ZenohInbox:
        return _ZenohInbox(self.session, key_expr)

    def declare_token(self, key: str) -> Any:
        return self.session.liveliness().declare_token(key)

    def watch_liveliness(self, key_expr: str) -> _ZenohLiveliness:
        return _ZenohLiveliness(self.session, key_expr)

    def close(self) -> None:
        self.session.close()  # type: ignore[no-untyped-call]  # zenoh's stub leaves close() untyped
