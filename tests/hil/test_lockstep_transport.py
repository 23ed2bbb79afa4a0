"""Lockstep delivery with the Zenoh puts on the transport's sender thread, over real Zenoh sessions: the
ledger is written on the caller's thread at the send time, delivery order and time do not depend on
when the thread puts, a stalled sender is a lost peer, a full queue refuses the message everywhere."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from hil.lockstep_transport import LockstepLedger, LockstepTransport, PeerLostError
from hil.sim_clock import SimClock
from interfaces.zenoh_transport import SendQueueFullError, free_loopback_endpoint, open_session


@pytest.fixture
def bench() -> Iterator[tuple[LockstepLedger, LockstepTransport, LockstepTransport, LockstepTransport]]:
    """A fleet side that listens and two vehicles that connect to it, on one simulated clock."""
    clock = SimClock()
    ledger = LockstepLedger(clock, latency_us=5_000, timeout_s=5.0)
    endpoint = free_loopback_endpoint()
    fleet = LockstepTransport(open_session(listen=[endpoint]), ledger, threaded_sends=True)
    agvs = [LockstepTransport(open_session(listen=[free_loopback_endpoint()], connect=[endpoint]), ledger,
                              threaded_sends=True)
            for _ in range(2)]
    yield ledger, fleet, agvs[0], agvs[1]
    for t in (*agvs, fleet):
        t.close()


def _routed(transport: LockstepTransport, key: str) -> None:
    pub = transport.session.declare_publisher(key)
    deadline = time.monotonic() + 10.0
    while not pub.matching_status.matching:
        assert time.monotonic() < deadline, "no route to the subscriber"
        time.sleep(0.01)
    pub.undeclare()  # type: ignore[no-untyped-call]


def test_ledger_is_written_at_the_put_and_delivery_waits_for_the_thread(
    bench: tuple[LockstepLedger, LockstepTransport, LockstepTransport, LockstepTransport],
) -> None:
    ledger, fleet, agv1, _ = bench
    inbox = fleet.subscribe("agv/*/state")
    _routed(agv1, "agv/a1/state")
    outlet = agv1.publisher("agv/a1/state")
    ledger.clock.advance_to(1_000)
    captured: list[tuple[str, bytes]] = []
    ledger.captured = captured
    with agv1.sender.paused():
        outlet.put(b"first")
        # On the caller's thread, before any put reached Zenoh.
        assert [(e.key, e.sent_us, e.seq) for e in ledger.entries] == [("agv/a1/state", 1_000, 1)]
        assert captured == [("agv/a1/state", b"first")]
        assert agv1.sender.stats.sent == 0
        ledger.clock.advance_to(5_999)
        assert inbox.drain() == []  # not due before 1 ms + 5 ms latency: no waiting either
    ledger.clock.advance_to(6_000)
    assert [r.payload for r in inbox.drain()] == [b"first"]


def test_delivery_order_is_send_time_publisher_sequence_whatever_the_threads_do(
    bench: tuple[LockstepLedger, LockstepTransport, LockstepTransport, LockstepTransport],
) -> None:
    ledger, fleet, agv1, agv2 = bench
    inbox = fleet.subscribe("agv/*/state")
    _routed(agv1, "agv/a1/state")
    _routed(agv2, "agv/a2/state")
    out1, out2 = agv1.publisher("agv/a1/state"), agv2.publisher("agv/a2/state")
    sent = []
    with agv1.sender.paused():  # agv1's messages reach Zenoh after agv2's
        for t_us in (0, 0, 100, 200):
            ledger.clock.advance_to(t_us)
            for outlet, name in ((out2, "a2"), (out1, "a1")):
                outlet.put(f"{name}@{t_us}".encode())
                sent.append(f"{name}@{t_us}")
    ledger.clock.advance_to(10_000)
    got = [r.payload.decode() for r in inbox.drain()]
    # agv1's transport made the first publisher id (declared first): at each instant a1 comes before a2.
    assert got == ["a1@0", "a1@0", "a2@0", "a2@0", "a1@100", "a2@100", "a1@200", "a2@200"]
    assert sorted(got) == sorted(sent)


def test_a_sender_that_never_puts_is_a_lost_peer(
    bench: tuple[LockstepLedger, LockstepTransport, LockstepTransport, LockstepTransport],
) -> None:
    ledger, fleet, agv1, _ = bench
    ledger.timeout_s = 0.3
    inbox = fleet.subscribe("agv/*/state")
    _routed(agv1, "agv/a1/state")
    with agv1.sender.paused():
        agv1.publisher("agv/a1/state").put(b"stuck")
        ledger.clock.advance_to(5_000)
        with pytest.raises(PeerLostError, match=r"1 message\(s\) sent but not received after 0.3 s"):
            inbox.drain()


def test_a_full_send_queue_refuses_the_message_and_leaves_the_ledger_alone(
    bench: tuple[LockstepLedger, LockstepTransport, LockstepTransport, LockstepTransport],
) -> None:
    ledger, fleet, agv1, _ = bench
    inbox = fleet.subscribe("agv/*/state")
    _routed(agv1, "agv/a1/state")
    agv1.sender.capacity = 3
    outlet = agv1.publisher("agv/a1/state")
    with agv1.sender.paused():
        for i in range(3):
            outlet.put(f"{i}".encode())
        with pytest.raises(SendQueueFullError, match="capacity 3"):
            outlet.put(b"refused")
    assert agv1.sender.stats.overflows == 1
    assert [e.seq for e in ledger.entries] == [1, 2, 3]  # no hole in the sequence either
    agv1.sender.flush()
    outlet.put(b"3")
    ledger.clock.advance_to(5_000)
    assert [r.payload for r in inbox.drain()] == [b"0", b"1", b"2", b"3"]


def test_a_token_undeclared_after_messages_flushes_them_first(
    bench: tuple[LockstepLedger, LockstepTransport, LockstepTransport, LockstepTransport],
) -> None:
    ledger, fleet, agv1, _ = bench
    watch = fleet.watch_liveliness("agv/*/connection")
    inbox = fleet.subscribe("agv/*/connection")
    _routed(agv1, "agv/a1/connection")
    token = agv1.declare_token("agv/a1/connection")
    agv1.publisher("agv/a1/connection").put(b"OFFLINE")
    token.undeclare()
    assert agv1.sender.stats.sent == 1  # out before the token went
    ledger.clock.advance_to(5_000)
    assert [r.payload for r in inbox.drain()] == [b"OFFLINE"]
    assert [e.alive for e in watch.drain()] == [True, False]
