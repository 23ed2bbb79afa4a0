"""The real-time Zenoh transport's sender thread over real Zenoh sessions on loopback: order, flush on
close, the liveliness token going after the messages sent before it, overflow, idle exit."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import pytest
import zenoh

from interfaces.transport import Received
from interfaces.zenoh_transport import (
    Sender,
    SendQueueFullError,
    ZenohTransport,
    free_loopback_endpoint,
    loopback_pair,
    open_session,
    warm_up_large_puts,
)

KEY = "test/sender/agv1/state"


@pytest.fixture
def pair() -> Iterator[tuple[ZenohTransport, ZenohTransport]]:
    """A publishing and a subscribing transport, each on its own session, connected over loopback."""
    endpoint = free_loopback_endpoint()
    receiver = ZenohTransport(open_session(listen=[endpoint]), threaded_sends=True)
    sender = ZenohTransport(open_session(listen=[free_loopback_endpoint()], connect=[endpoint]), threaded_sends=True)
    yield sender, receiver
    for t in (sender, receiver):
        if not t.session.is_closed():
            t.close()


def _routed(publishing: ZenohTransport, key: str) -> None:
    """Wait until Zenoh sees a subscriber for `key` (what the benches wait for before the first step)."""
    pub = publishing.session.declare_publisher(key)
    deadline = time.monotonic() + 10.0
    while not pub.matching_status.matching:
        assert time.monotonic() < deadline, "no route to the subscriber"
        time.sleep(0.01)
    pub.undeclare()  # type: ignore[no-untyped-call]


def _receive(inbox_drain: Callable[[], list[Received]], n: int, timeout_s: float = 10.0) -> list[Received]:
    got: list[Received] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        got += inbox_drain()
        time.sleep(0.005)
    return got


def test_puts_return_at_once_and_arrive_in_order(pair: tuple[ZenohTransport, ZenohTransport]) -> None:
    publishing, receiving = pair
    inbox = receiving.subscribe(KEY)
    _routed(publishing, KEY)
    outlet = publishing.publisher(KEY)
    for i in range(300):
        outlet.put(f"{i}".encode())
    got = _receive(inbox.drain, 300)
    assert [int(r.payload) for r in got] == list(range(300))
    assert publishing.sender.stats.sent == publishing.sender.stats.queued == 300
    assert publishing.sender.stats.overflows == publishing.sender.stats.failed == 0


def test_close_sends_what_was_queued_first(pair: tuple[ZenohTransport, ZenohTransport]) -> None:
    publishing, receiving = pair
    inbox = receiving.subscribe(KEY)
    _routed(publishing, KEY)
    outlet = publishing.publisher(KEY)
    with publishing.sender.paused():  # nothing goes out before close
        for i in range(200):
            outlet.put(f"{i}".encode())
        assert publishing.sender.stats.sent == 0
    publishing.close()
    assert publishing.sender.stats.sent == 200
    assert not publishing.sender.running
    assert [int(r.payload) for r in _receive(inbox.drain, 200)] == list(range(200))
    with pytest.raises(RuntimeError, match="closed"):
        outlet.put(b"late")


def test_a_token_goes_only_after_the_messages_sent_before_it(pair: tuple[ZenohTransport, ZenohTransport]) -> None:
    publishing, receiving = pair
    inbox = receiving.subscribe(KEY)
    watch = receiving.watch_liveliness("test/sender/**")
    _routed(publishing, KEY)
    token = publishing.declare_token("test/sender/agv1/connection")
    outlet = publishing.publisher(KEY)
    for i in range(50):
        outlet.put(f"{i}".encode())
    token.undeclare()  # a vehicle going offline: its last state and connection message first
    assert publishing.sender.stats.sent == 50
    assert len(_receive(inbox.drain, 50)) == 50
    deadline = time.monotonic() + 10.0
    events = []
    while len(events) < 2 and time.monotonic() < deadline:
        events += watch.drain()
        time.sleep(0.005)
    assert [e.alive for e in events] == [True, False]


def test_a_full_queue_raises_a_clear_error_and_counts(pair: tuple[ZenohTransport, ZenohTransport]) -> None:
    publishing, _ = pair
    sender = Sender("agv1", capacity=5)
    pub = publishing.session.declare_publisher(KEY)
    with sender.paused():
        for _ in range(5):
            sender.submit(pub, b"x")
        with pytest.raises(SendQueueFullError, match=r"5 messages already wait for Zenoh \(capacity 5\)"):
            sender.submit(pub, b"x")
        with pytest.raises(SendQueueFullError):
            sender.submit(pub, b"x")
    assert sender.stats.overflows == 2
    sender.flush()
    assert sender.stats.sent == sender.stats.queued == 5
    sender.close()


def test_the_thread_ends_when_idle_and_comes_back_with_the_next_message(
    pair: tuple[ZenohTransport, ZenohTransport],
) -> None:
    publishing, _ = pair
    sender = Sender("agv1", idle_s=0.05)
    pub = publishing.session.declare_publisher(KEY)
    assert not sender.running  # no thread before the first message
    sender.submit(pub, b"x")
    deadline = time.monotonic() + 5.0
    while sender.running:
        assert time.monotonic() < deadline, "the idle sender thread did not end"
        time.sleep(0.01)
    sender.submit(pub, b"y")
    sender.flush()
    assert sender.stats.sent == 2
    assert sender.stats.threads_started == 2
    sender.close()


def test_a_put_on_a_closed_session_is_counted_not_raised_on_the_thread() -> None:
    session = open_session(listen=[free_loopback_endpoint()])
    sender = Sender("gone")
    pub = session.declare_publisher(KEY)
    session.close()  # type: ignore[no-untyped-call]
    sender.submit(pub, b"x")
    sender.flush()
    assert sender.stats.failed == 1
    assert sender.stats.sent == 0
    assert isinstance(sender.first_error, zenoh.ZError)
    sender.close()


def test_the_large_put_warm_up_keeps_to_itself_and_leaves_the_process_able_to_talk() -> None:
    """It opens and closes its own loopback pair (what it saves, ~5 ms on a put, is bench/zenoh_large_put.py's
    to show, not a unit test's); a session made after it delivers as before."""
    seconds = warm_up_large_puts()
    assert 0.2 <= seconds < 5.0
    with loopback_pair() as (a, b):
        got: list[bytes] = []
        b.declare_subscriber(KEY, lambda sample: got.append(sample.payload.to_bytes()))
        publisher = a.declare_publisher(KEY)
        deadline = time.monotonic() + 5.0
        while not got and time.monotonic() < deadline:
            publisher.put(b"x" * 8_000)
            time.sleep(0.05)
        assert got and got[0] == b"x" * 8_000
