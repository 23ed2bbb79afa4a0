"""The seams through which onboard and the fleet manager see time and each other.

Both run unchanged in the lockstep bench (simulated clock, deterministic delivery over real Zenoh
sessions) and on a real site (wall clock, Zenoh as it comes): only the objects passed in differ.
"""

from __future__ import annotations

import datetime as dt
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

# The lockstep bench's simulated time starts at this UTC instant, so VDA 5050 timestamps of a
# simulated run are the same on every run.
SIM_EPOCH_UTC = dt.datetime(2026, 1, 1, tzinfo=dt.UTC)


class Clock(Protocol):
    def now_us(self) -> int:
        """Microseconds since the run started (monotonic)."""
        ...

    def utc(self) -> dt.datetime:
        """The present instant in UTC, for message timestamps."""
        ...


class WallClock:
    """Real time: monotonic for intervals, the system clock for timestamps."""

    def __init__(self) -> None:
        self._start_ns = time.monotonic_ns()

    def now_us(self) -> int:
        return (time.monotonic_ns() - self._start_ns) // 1000

    def utc(self) -> dt.datetime:
        return dt.datetime.now(dt.UTC)


def iso_timestamp(t: dt.datetime) -> str:
    """VDA 5050 timestamp format: ISO 8601 in UTC with milliseconds, e.g. 2026-01-01T00:00:01.250Z."""
    return t.astimezone(dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.") + f"{t.microsecond // 1000:03d}Z"


@dataclass(frozen=True)
class Received:
    key: str
    payload: bytes


@dataclass(frozen=True)
class LivelinessEvent:
    key: str
    alive: bool


class Inbox(Protocol):
    def drain(self) -> list[Received]:
        """Every message deliverable now, oldest first. Never blocks on a healthy peer."""
        ...


class LivelinessWatch(Protocol):
    def drain(self) -> list[LivelinessEvent]: ...


class Outlet(Protocol):
    def put(self, payload: bytes) -> None: ...


class Token(Protocol):
    def undeclare(self) -> None: ...


QueryHandler = Callable[[str, bytes], bytes]  # (key, request payload) -> reply payload


class Transport(Protocol):
    """Publish/subscribe with liveliness, as Zenoh offers it."""

    def publisher(self, key: str) -> Outlet: ...

    def subscribe(self, key_expr: str) -> Inbox: ...

    def declare_token(self, key: str) -> Token: ...

    def watch_liveliness(self, key_expr: str) -> LivelinessWatch: ...

    def close(self) -> None: ...
