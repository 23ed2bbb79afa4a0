"""Zenoh sessions configured the one way this project uses them, and the real-time `Transport`.

Peer mode, multicast scouting off, explicit tcp endpoints: sessions find each other only through the
endpoints they are given (gossip then lets a late observer reach every peer it learns of).

Publishing goes through a `Sender`, one thread per transport: the caller's `put` queues the payload and
returns, the thread does the Zenoh put. A put on the onboard cycle cost 227 us p50 / 1.6 ms p99 of wall
clock while Zenoh's own threads competed for the cores (issue 4, decision 65).
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections import deque
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import zenoh

from interfaces.transport import LivelinessEvent, Received

LOOPBACK = "127.0.0.1"
INBOX_CAPACITY = 10_000  # messages held per subscription before Zenoh drops the oldest
SEND_QUEUE_CAPACITY = 1_000  # messages waiting for the sender thread: minutes of a vehicle's ~2 a second
SENDER_IDLE_S = 30.0  # the sender thread ends after this long with nothing to send (a new put starts another):
# far above the 1 s between a vehicle's messages: starting a thread costs the caller ~100 us and waits for it
FLUSH_TIMEOUT_S = 5.0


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


# zenoh-python charges one put per process ~5 ms of CPU on the caller's thread: about the second put of a
# new payload of 3.5 kB or more that goes out to a remote subscriber (bench/zenoh_large_put.py; below that
# size, or to no subscriber, or through a local one, nothing). A real-time process pays it here, before
# its deadlines, over a throwaway pair of loopback sessions that no peer of its own ever sees.
WARM_UP_PAYLOAD_B = 8_000
WARM_UP_PUTS = 3
WARM_UP_SUBSCRIBE_S = 0.2  # the subscription reaches the publisher's routing
WARM_UP_GAP_S = 0.03  # back-to-back puts do not all take the slow path: spaced as a vehicle's messages are


@contextmanager
def loopback_pair() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """Two peer sessions on a free loopback port, (listening, connected to it), closed on exit."""
    endpoint = free_loopback_endpoint()
    listening = open_session(listen=[endpoint])
    try:
        connected = open_session(connect=[endpoint])
        try:
            yield listening, connected
        finally:
            connected.close()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub
    finally:
        listening.close()  # type: ignore[no-untyped-call]


def warm_up_large_puts() -> float:
    """Pay zenoh-python's one-off large-put cost now (see WARM_UP_PAYLOAD_B). Returns the seconds taken."""
    start = time.perf_counter()
    with loopback_pair() as (sender, receiver):
        receiver.declare_subscriber("agv-stack/warm-up", lambda _sample: None)
        publisher = sender.declare_publisher("agv-stack/warm-up")
        time.sleep(WARM_UP_SUBSCRIBE_S)
        for i in range(WARM_UP_PUTS):
            publisher.put(bytes([i]) * WARM_UP_PAYLOAD_B)  # a new object each time: one put again does not
            time.sleep(WARM_UP_GAP_S)
    return time.perf_counter() - start


class SendQueueFullError(RuntimeError):
    """More messages waiting for the sender thread than `SEND_QUEUE_CAPACITY`: Zenoh has not taken a
    message for a long time (a stalled link or a flood of puts); the message was not queued."""


@dataclass
class SenderStats:
    queued: int = 0  # accepted by `submit`
    sent: int = 0  # handed to Zenoh
    failed: int = 0  # Zenoh's put raised (a closed session): counted, the first error kept in `first_error`
    overflows: int = 0  # refused by `submit` with SendQueueFullError
    threads_started: int = 0


class Sender:
    """The Zenoh puts of one transport, on its own thread, in the order they were submitted.

    `submit` never waits for Zenoh: it queues and returns, or raises `SendQueueFullError` when
    `capacity` messages are already waiting. `flush` waits until everything queued has been put. The
    thread starts with the first message and ends after `SENDER_IDLE_S` without one, so a transport
    whose session was closed without `close()` leaves no thread behind."""

    def __init__(self, name: str, capacity: int = SEND_QUEUE_CAPACITY, idle_s: float = SENDER_IDLE_S,
                 threaded: bool = True) -> None:
        self.name = name
        # threaded=False puts on the caller's thread, in submit, with the same counting and close rules.
        self.threaded = threaded
        self.capacity = capacity
        self.idle_s = idle_s
        self.stats = SenderStats()
        self.first_error: BaseException | None = None
        self._pending: deque[tuple[zenoh.Publisher, bytes, bytes | None]] = deque()
        self._in_flight = 0
        self._cv = threading.Condition()
        self._thread: threading.Thread | None = None
        self._closed = False
        self._paused = False

    def submit(self, publisher: zenoh.Publisher, payload: bytes, attachment: bytes | None = None) -> None:
        with self._cv:
            if self._closed:
                raise RuntimeError(f"sender {self.name!r} is closed")
            if not self.threaded:
                self.stats.queued += 1
                try:
                    publisher.put(payload, attachment=attachment)
                    self.stats.sent += 1
                except zenoh.ZError as error:  # the session was closed: counted, as on the thread
                    self.stats.failed += 1
                    if self.first_error is None:
                        self.first_error = error
                return
            if len(self._pending) >= self.capacity:
                self.stats.overflows += 1
                raise SendQueueFullError(
                    f"sender {self.name!r}: {len(self._pending)} messages already wait for Zenoh (capacity "
                    f"{self.capacity}); message for {publisher.key_expr} not sent")
            self._pending.append((publisher, payload, attachment))
            self.stats.queued += 1
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name=f"zenoh-sender-{self.name}", daemon=True)
                self.stats.threads_started += 1
                self._thread.start()
            else:
                self._cv.notify()

    def _next_batch(self) -> list[tuple[zenoh.Publisher, bytes, bytes | None]] | None:
        """Under the lock: everything queued, or None when the thread is to end (closed with nothing left,
        or idle for `idle_s`)."""
        while True:
            if self._paused and not self._closed:
                self._cv.wait()
            elif self._pending:
                batch = list(self._pending)
                self._pending.clear()
                self._in_flight = len(batch)
                return batch
            elif self._closed or (not self._cv.wait(self.idle_s) and not self._pending and not self._paused):
                return None

    def _run(self) -> None:
        while True:
            with self._cv:
                batch = self._next_batch()
                if batch is None:
                    self._thread = None
                    self._cv.notify_all()
                    return
            failed = 0
            for publisher, payload, attachment in batch:
                try:
                    publisher.put(payload, attachment=attachment)
                except zenoh.ZError as error:  # the session was closed under the queue
                    failed += 1
                    if self.first_error is None:
                        self.first_error = error
            with self._cv:
                self.stats.sent += len(batch) - failed
                self.stats.failed += failed
                self._in_flight = 0
                self._cv.notify_all()

    @contextmanager
    def paused(self) -> Iterator[None]:
        """Hold the puts while inside (a link that takes nothing: how the tests fill the queue); what was
        queued meanwhile goes out after."""
        with self._cv:
            self._paused = True
        try:
            yield
        finally:
            with self._cv:
                self._paused = False
                self._cv.notify_all()

    @property
    def running(self) -> bool:
        """Whether the sender thread is alive now (it ends when idle)."""
        with self._cv:
            return self._thread is not None

    def flush(self, timeout_s: float = FLUSH_TIMEOUT_S) -> None:
        """Wait until every message submitted so far has been handed to Zenoh."""
        with self._cv:
            if not self._cv.wait_for(lambda: not self._pending and not self._in_flight, timeout_s):
                raise TimeoutError(f"sender {self.name!r}: {len(self._pending) + self._in_flight} messages not "
                                   f"handed to Zenoh after {timeout_s} s")

    def close(self, timeout_s: float = FLUSH_TIMEOUT_S) -> None:
        """Send what is queued, then stop the thread; later submits raise."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()
            thread = self._thread
        if thread is not None:
            thread.join(timeout_s)
            if thread.is_alive():
                raise TimeoutError(f"sender {self.name!r}: thread still sending after {timeout_s} s")


class _SendFirstToken:
    """A liveliness token whose undeclare waits until the transport's queued messages are out, so that a
    peer sees a vehicle's last message (connection OFFLINE) before its token goes, as it did with puts
    on the caller's thread."""

    def __init__(self, token: Any, sender: Sender) -> None:
        self._token = token
        self._sender = sender

    def undeclare(self) -> None:
        self._sender.flush()
        self._token.undeclare()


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
    def __init__(self, session: zenoh.Session, key: str, sender: Sender) -> None:
        self._pub = session.declare_publisher(key)
        self._sender = sender

    def put(self, payload: bytes) -> None:
        self._sender.submit(self._pub, payload)


class ZenohTransport:
    """The real-time `Transport`: messages are delivered as they arrive. Puts are made on the caller's
    thread unless `threaded_sends` (decision 65: on 2 cores the sender thread's GIL hand-overs cost the
    onboard cycle more wall-clock time than the put it takes off it)."""

    def __init__(self, session: zenoh.Session, threaded_sends: bool = False) -> None:
        self.session = session
        self.sender = Sender(str(session.zid()), threaded=threaded_sends)
        self._outlets: dict[str, _ZenohOutlet] = {}

    def publisher(self, key: str) -> _ZenohOutlet:
        if key not in self._outlets:
            self._outlets[key] = _ZenohOutlet(self.session, key, self.sender)
        return self._outlets[key]

    def subscribe(self, key_expr: str) -> _ZenohInbox:
        return _ZenohInbox(self.session, key_expr)

    def declare_token(self, key: str) -> _SendFirstToken:
        return _SendFirstToken(self.session.liveliness().declare_token(key), self.sender)

    def watch_liveliness(self, key_expr: str) -> _ZenohLiveliness:
        return _ZenohLiveliness(self.session, key_expr)

    def close(self) -> None:
        self.sender.close()  # what was put before close() reaches Zenoh
        self.session.close()  # type: ignore[no-untyped-call]  # zenoh's stub leaves close() untyped
