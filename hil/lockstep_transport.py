"""Deterministic delivery over real Zenoh sessions, for lockstep benches.

Every message really crosses Zenoh. What makes a run repeat bit for bit: each publication carries
(simulated send time, publisher id, sequence) as an attachment and is entered in the bench's ledger;
a subscription delivers at send time + a fixed simulated latency, in (delivery time, publisher,
sequence) order, and before it delivers at time T it waits (on the wall clock) until every ledger
entry due by T that matches its key expression has arrived. Liveliness tokens go through the same
ledger. A message that never arrives within `timeout_s` is a lost peer: `PeerLostError` is raised instead
of waiting forever. Messages from outside the bench (no attachment) are counted and dropped, so an
observer on `--zenoh-listen` cannot change a run.

The Zenoh put itself goes through the transport's `Sender` thread (interfaces/zenoh_transport.py): the
ledger entry is appended on the caller's thread at the simulated send time, so what is due when does not
depend on when the thread gets to the put; a subscription simply waits for the message as it waits for
any other.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass, field
from typing import Any

import zenoh

from hil.sim_clock import SimClock
from interfaces.transport import LivelinessEvent, Received
from interfaces.zenoh_transport import INBOX_CAPACITY, Sender

_ATTACHMENT = struct.Struct("<qII")  # sent_us, publisher id, sequence


class PeerLostError(RuntimeError):
    """A message the ledger says was sent never arrived: a peer or the Zenoh link is gone."""


@dataclass(frozen=True)
class _Entry:
    key: str
    sent_us: int
    publisher: int
    seq: int
    alive: bool | None = None  # liveliness entries: True declared, False undeclared


@dataclass
class LockstepLedger:
    clock: SimClock
    latency_us: int = 5_000
    timeout_s: float = 10.0
    entries: list[_Entry] = field(default_factory=list)
    liveliness: list[_Entry] = field(default_factory=list)
    foreign_messages: int = 0
    # When set, every payload published is kept here as (key, payload): for tests and recorders.
    captured: list[tuple[str, bytes]] | None = None
    _publishers: int = 0

    def new_publisher_id(self) -> int:
        self._publishers += 1
        return self._publishers


class _Matcher:
    """Caches whether concrete keys fall under one key expression."""

    def __init__(self, key_expr: str) -> None:
        self._expr = zenoh.KeyExpr(key_expr)
        self._cache: dict[str, bool] = {}

    def __call__(self, key: str) -> bool:
        hit = self._cache.get(key)
        if hit is None:
            hit = self._expr.intersects(zenoh.KeyExpr(key))
            self._cache[key] = hit
        return hit


class _LockstepOutlet:
    def __init__(self, session: zenoh.Session, key: str, ledger: LockstepLedger, sender: Sender) -> None:
        self._pub = session.declare_publisher(key)
        self._key = key
        self._ledger = ledger
        self._sender = sender
        self._id = ledger.new_publisher_id()
        self._seq = 0

    def put(self, payload: bytes) -> None:
        seq = self._seq + 1
        sent_us = self._ledger.clock.now_us()
        # Queued first: a message refused by a full queue (SendQueueFullError) is neither sent nor in the ledger.
        self._sender.submit(self._pub, payload, _ATTACHMENT.pack(sent_us, self._id, seq))
        self._seq = seq
        # The ledger now, on the bench's thread: it alone decides what is delivered when.
        self._ledger.entries.append(_Entry(self._key, sent_us, self._id, seq))
        if self._ledger.captured is not None:
            self._ledger.captured.append((self._key, payload))


class _LockstepInbox:
    def __init__(self, session: zenoh.Session, key_expr: str, ledger: LockstepLedger) -> None:
        self._sub = session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(INBOX_CAPACITY))
        self._key_expr = key_expr
        self._matches = _Matcher(key_expr)
        self._ledger = ledger
        # As with Zenoh itself, a subscription receives what is published after it was declared.
        self._cursor = len(ledger.entries)
        self._expected: set[tuple[int, int]] = set()
        self._arrived: dict[tuple[int, int], tuple[int, Received]] = {}

    def drain(self) -> list[Received]:
        ledger = self._ledger
        due_by = ledger.clock.now_us() - ledger.latency_us
        entries = ledger.entries
        while self._cursor < len(entries) and entries[self._cursor].sent_us <= due_by:
            e = entries[self._cursor]
            self._cursor += 1
            if self._matches(e.key):
                self._expected.add((e.publisher, e.seq))
        self._pull(block=bool(self._expected - self._arrived.keys()))
        ready = sorted(((self._arrived[k][0], k) for k in self._expected), key=lambda item: (item[0], item[1]))
        out = []
        for _, k in ready:
            out.append(self._arrived.pop(k)[1])
        self._expected.clear()
        return out

    def _pull(self, block: bool) -> None:
        deadline = time.monotonic() + self._ledger.timeout_s
        while True:
            sample = self._sub.try_recv()
            if sample is None:
                if not block or not (self._expected - self._arrived.keys()):
                    return
                if time.monotonic() > deadline:
                    missing = sorted(self._expected - self._arrived.keys())
                    raise PeerLostError(f"subscription {self._key_expr!r}: {len(missing)} message(s) sent but not "
                                   f"received after {self._ledger.timeout_s} s (first: publisher/seq {missing[0]})")
                time.sleep(0.0001)
                continue
            attachment = sample.attachment
            if attachment is None:
                self._ledger.foreign_messages += 1
                continue
            raw = attachment.to_bytes()
            if len(raw) != _ATTACHMENT.size:
                self._ledger.foreign_messages += 1
                continue
            sent_us, publisher, seq = _ATTACHMENT.unpack(raw)
            self._arrived[(publisher, seq)] = (sent_us, Received(str(sample.key_expr), sample.payload.to_bytes()))

    def undeclare(self) -> None:
        self._sub.undeclare()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub


class _LockstepToken:
    def __init__(self, session: zenoh.Session, key: str, ledger: LockstepLedger, sender: Sender) -> None:
        self._token: Any = session.liveliness().declare_token(key)
        self._key = key
        self._ledger = ledger
        self._sender = sender
        ledger.liveliness.append(_Entry(key, ledger.clock.now_us(), 0, 0, alive=True))

    def undeclare(self) -> None:
        self._ledger.liveliness.append(_Entry(self._key, self._ledger.clock.now_us(), 0, 0, alive=False))
        self._sender.flush()  # the messages sent before the token goes reach Zenoh first, as before the thread
        self._token.undeclare()


class _LockstepLiveliness:
    def __init__(self, session: zenoh.Session, key_expr: str, ledger: LockstepLedger) -> None:
        self._sub = session.liveliness().declare_subscriber(key_expr, zenoh.handlers.FifoChannel(INBOX_CAPACITY),
                                                            history=True)
        self._key_expr = key_expr
        self._matches = _Matcher(key_expr)
        self._ledger = ledger
        self._arrived: dict[tuple[str, bool], int] = {}  # every event seen from Zenoh
        self._available: dict[tuple[str, bool], int] = {}  # announced events seen, not yet delivered
        self._unexpected: list[LivelinessEvent] = []
        # Tokens alive now reach a new watcher as Zenoh's history: they are delivered first.
        alive: dict[str, bool] = {}
        for e in ledger.liveliness:
            alive[e.key] = bool(e.alive)
        self._history = [LivelinessEvent(k, True) for k, up in alive.items() if up and self._matches(k)]
        self._cursor = self._first = len(ledger.liveliness)
        self._history_events = {(h.key, True) for h in self._history}

    def drain(self) -> list[LivelinessEvent]:
        ledger = self._ledger
        due_by = ledger.clock.now_us() - ledger.latency_us
        out: list[LivelinessEvent] = []
        deadline = time.monotonic() + ledger.timeout_s
        pending = [(h.key, True) for h in self._history]
        self._history = []
        while self._cursor < len(ledger.liveliness) and ledger.liveliness[self._cursor].sent_us <= due_by:
            e = ledger.liveliness[self._cursor]
            self._cursor += 1
            if self._matches(e.key):
                pending.append((e.key, bool(e.alive)))
        for event in pending:
            while self._available.get(event, 0) == 0:
                if not self._receive_one():
                    if time.monotonic() > deadline:
                        raise PeerLostError(f"liveliness {self._key_expr!r}: token {event[0]} "
                                            f"{'declared' if event[1] else 'undeclared'} but never seen")
                    time.sleep(0.0001)
            self._available[event] -= 1
            out.append(LivelinessEvent(*event))
        while self._receive_one():
            pass
        # Events the ledger never announced come from sessions that vanished without undeclaring
        # (a crashed peer): not deterministic by nature, they are delivered as they come.
        out.extend(self._unexpected)
        self._unexpected = []
        return out

    def _receive_one(self) -> bool:
        sample = self._sub.try_recv()
        if sample is None:
            return False
        event = (str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
        self._arrived[event] = self._arrived.get(event, 0) + 1
        # What this watch can still receive: the history it started with plus what was declared since.
        announced = sum(1 for e in self._ledger.liveliness[self._first:] if (e.key, bool(e.alive)) == event)
        announced += 1 if event in self._history_events else 0
        if self._arrived[event] > announced:
            self._unexpected.append(LivelinessEvent(*event))
        else:
            self._available[event] = self._available.get(event, 0) + 1
        return True

    def undeclare(self) -> None:
        self._sub.undeclare()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub


class LockstepTransport:
    """The `Transport` of one bench component (one Zenoh session) under lockstep delivery."""

    def __init__(self, session: zenoh.Session, ledger: LockstepLedger, threaded_sends: bool = False) -> None:
        if ledger.latency_us < 1:
            raise ValueError("lockstep delivery needs a latency of at least 1 us: a message cannot be due "
                             "at the instant it is sent")
        self.session = session
        self.ledger = ledger
        self.sender = Sender(str(session.zid()), threaded=threaded_sends)  # inline by default: ZenohTransport
        self._outlets: dict[str, _LockstepOutlet] = {}
        self._subscriptions: list[_LockstepInbox | _LockstepLiveliness] = []

    def publisher(self, key: str) -> _LockstepOutlet:
        if key not in self._outlets:
            self._outlets[key] = _LockstepOutlet(self.session, key, self.ledger, self.sender)
        return self._outlets[key]

    def subscribe(self, key_expr: str) -> _LockstepInbox:
        inbox = _LockstepInbox(self.session, key_expr, self.ledger)
        self._subscriptions.append(inbox)
        return inbox

    def declare_token(self, key: str) -> _LockstepToken:
        return _LockstepToken(self.session, key, self.ledger, self.sender)

    def watch_liveliness(self, key_expr: str) -> _LockstepLiveliness:
        watch = _LockstepLiveliness(self.session, key_expr, self.ledger)
        self._subscriptions.append(watch)
        return watch

    def undeclare_subscriptions(self) -> None:
        """Drop every subscription of this transport (a component restarting on the same session)."""
        for sub in self._subscriptions:
            sub.undeclare()
        self._subscriptions = []

    def close(self) -> None:
        self.sender.close()  # what was put before close() reaches Zenoh
        self.session.close()  # type: ignore[no-untyped-call]  # zenoh's stub leaves close() untyped
