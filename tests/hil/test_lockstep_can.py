"""The deterministic in-process CAN bus of the lockstep bench, through python-can's own API."""

from __future__ import annotations

import importlib.metadata
import itertools
import json
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import can
import numpy as np
import pytest

from hil.can_bus_model import frame_bits
from hil.lockstep_can import LockstepCanBus, LockstepCanChannel

_names = itertools.count()


class Clock:
    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def open_bus(clock: Clock) -> Iterator[Callable[..., LockstepCanBus]]:
    """Opens endpoints on fresh channels; shuts every endpoint down and removes the channels after."""
    buses: list[can.BusABC] = []
    channels: set[str] = set()

    def _open(channel: str = "a", **kwargs: object) -> LockstepCanBus:
        name = f"test-lockstep-{channel}-{id(buses)}"
        if name not in channels:
            LockstepCanChannel.get(name, clock)
            channels.add(name)
        bus = can.Bus(interface="agv_lockstep", channel=name, **kwargs)
        buses.append(bus)
        assert isinstance(bus, LockstepCanBus)
        return bus

    yield _open
    for bus in buses:
        bus.shutdown()
    for name in channels:
        LockstepCanChannel.remove(name)


def _msg(arbitration_id: int, data: bytes = b"", **kwargs: object) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False, **kwargs)  # type: ignore[arg-type]


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(0)) is not None:
        out.append(m)
    return out


def test_python_can_entry_point_names_the_lockstep_bus() -> None:
    points = {e.name: e.value for e in importlib.metadata.entry_points(group="can.interface")}
    assert points["agv_lockstep"] == "hil.lockstep_can:LockstepCanBus"
    (point,) = importlib.metadata.entry_points(group="can.interface", name="agv_lockstep")
    assert point.load() is LockstepCanBus


def test_can_bus_resolves_the_interface(open_bus: Callable[..., LockstepCanBus]) -> None:
    bus = open_bus()
    assert type(bus) is LockstepCanBus
    assert "agv_lockstep" in bus.channel_info
    assert bus.wire.name.startswith("test-lockstep-a-")
    assert bus in bus.wire.endpoints


def test_frame_reaches_every_other_endpoint_but_not_the_sender(open_bus: Callable[..., LockstepCanBus]) -> None:
    a, b, c = open_bus(), open_bus(), open_bus()
    a.send(_msg(0x123, b"\x01\x02\x03"))
    assert _drain(a) == []
    for receiver in (b, c):
        (frame,) = _drain(receiver)
        assert frame.arbitration_id == 0x123
        assert bytes(frame.data) == b"\x01\x02\x03"
        assert frame.dlc == 3
        assert frame.channel == a.wire.name


def test_receive_own_messages(open_bus: Callable[..., LockstepCanBus]) -> None:
    a = open_bus(receive_own_messages=True)
    b = open_bus()
    a.send(_msg(0x10, b"\xaa"))
    b.send(_msg(0x11, b"\xbb"))
    assert [m.arbitration_id for m in _drain(a)] == [0x10, 0x11]
    assert [m.arbitration_id for m in _drain(b)] == [0x10]


def test_frames_are_stamped_with_the_channel_time_source(open_bus: Callable[..., LockstepCanBus],
                                                          clock: Clock) -> None:
    a, b = open_bus(), open_bus()
    clock.now_s = 1.25
    a.send(_msg(0x1, b"", timestamp=99.0))
    clock.now_s = 2.5
    a.send(_msg(0x2))
    assert [m.timestamp for m in _drain(b)] == [1.25, 2.5]
    later = Clock()
    later.now_s = 7.0
    assert LockstepCanChannel.get(a.wire.name, later) is a.wire  # a bench may hand over its clock
    a.send(_msg(0x3))
    assert _drain(b)[0].timestamp == 7.0


def test_frames_arrive_in_send_order_with_their_flags(open_bus: Callable[..., LockstepCanBus]) -> None:
    a, b = open_bus(), open_bus()
    a.send(_msg(0x700, b"\x05"))
    a.send(can.Message(arbitration_id=0x1ABCDEF0, data=b"\x01" * 8, is_extended_id=True))
    a.send(can.Message(arbitration_id=0x601, is_remote_frame=True, dlc=8, is_extended_id=False))
    a.send(_msg(0x080))
    frames = _drain(b)
    assert [m.arbitration_id for m in frames] == [0x700, 0x1ABCDEF0, 0x601, 0x080]
    assert [m.is_extended_id for m in frames] == [False, True, False, False]
    assert [m.is_remote_frame for m in frames] == [False, False, True, False]
    assert [m.dlc for m in frames] == [1, 8, 8, 0]


def test_a_sender_changing_its_message_after_send_does_not_change_the_frame(
        open_bus: Callable[..., LockstepCanBus]) -> None:
    a, b = open_bus(), open_bus()
    msg = _msg(0x181, b"\x01\x02")
    a.send(msg)
    msg.data[0] = 0x99  # python-can senders may reuse one Message object
    a.send(msg)
    assert [bytes(m.data) for m in _drain(b)] == [b"\x01\x02", b"\x99\x02"]


def test_recv_returns_at_once_whatever_the_timeout(open_bus: Callable[..., LockstepCanBus]) -> None:
    a, b = open_bus(), open_bus()
    start = time.perf_counter()
    assert b.recv(0) is None
    assert b.recv(0.5) is None
    assert time.perf_counter() - start < 0.1

    result: list[can.Message | None] = []
    worker = threading.Thread(target=lambda: result.append(b.recv()), daemon=True)  # timeout None
    worker.start()
    worker.join(2.0)
    assert not worker.is_alive(), "recv() without a timeout blocked"
    assert result == [None]
    a.send(_msg(0x42))
    got = b.recv(None)
    assert got is not None and got.arbitration_id == 0x42


def test_filters_skip_frames_without_stopping_at_them(open_bus: Callable[..., LockstepCanBus]) -> None:
    a = open_bus()
    b = open_bus(can_filters=[{"can_id": 0x180, "can_mask": 0x780}])
    for cob_id in (0x701, 0x181, 0x081, 0x182):
        a.send(_msg(cob_id))
    assert [m.arbitration_id for m in _drain(b)] == [0x181, 0x182]


def test_per_id_counters(open_bus: Callable[..., LockstepCanBus]) -> None:
    a, b = open_bus(), open_bus()
    for _ in range(3):
        a.send(_msg(0x181, b"\x00" * 8))
    b.send(_msg(0x080))
    b.send(_msg(0x201, b"\x0f\x00\x00\x00"))
    wire = a.wire
    assert wire.frames_sent == 5
    assert wire.frames_by_id == {0x181: 3, 0x080: 1, 0x201: 1}
    assert wire.payload_bytes == 3 * 8 + 0 + 4


def test_shutdown_removes_the_endpoint(open_bus: Callable[..., LockstepCanBus]) -> None:
    a, b, c = open_bus(), open_bus(), open_bus()
    wire = a.wire
    b.shutdown()
    assert b not in wire.endpoints
    assert len(wire.endpoints) == 2
    a.send(_msg(0x1))
    assert _drain(b) == []
    assert len(_drain(c)) == 1
    b.shutdown()  # a second shutdown is harmless
    assert len(wire.endpoints) == 2


def test_two_channels_are_isolated(open_bus: Callable[..., LockstepCanBus]) -> None:
    a1, b1 = open_bus("one"), open_bus("one")
    a2, b2 = open_bus("two"), open_bus("two")
    assert a1.wire is b1.wire and a2.wire is b2.wire and a1.wire is not a2.wire
    a1.send(_msg(0x100, b"\x01"))
    a2.send(_msg(0x200, b"\x02"))
    assert [m.arbitration_id for m in _drain(b1)] == [0x100]
    assert [m.arbitration_id for m in _drain(b2)] == [0x200]
    assert a1.wire.frames_by_id == {0x100: 1}
    assert a2.wire.frames_by_id == {0x200: 1}


def test_channel_registry_get_and_remove() -> None:
    name = "test-lockstep-registry"
    try:
        first = LockstepCanChannel.get(name)
        assert LockstepCanChannel.get(name) is first
        assert first.time_source() == 0.0  # no clock given: time zero
        LockstepCanChannel.remove(name)
        assert LockstepCanChannel.get(name) is not first
        LockstepCanChannel.remove("never-created")  # harmless
    finally:
        LockstepCanChannel.remove(name)


def test_an_endpoint_opened_before_the_bench_clock_gets_it_later() -> None:
    name = "test-lockstep-late-clock"
    clock = Clock()
    a = can.Bus(interface="agv_lockstep", channel=name)
    b = can.Bus(interface="agv_lockstep", channel=name)
    try:
        LockstepCanChannel.get(name, clock)
        clock.now_s = 3.0
        a.send(_msg(0x5))
        frame = b.recv(0)
        assert frame is not None and frame.timestamp == 3.0
    finally:
        a.shutdown()
        b.shutdown()
        LockstepCanChannel.remove(name)


# -- a timed channel (hil/can_bus_model.py) ------------------------------------------------------------

class MicrosecondClock:
    def __init__(self) -> None:
        self.now_us_value = 0

    def now_us(self) -> int:
        return self.now_us_value

    def now_s(self) -> float:
        return self.now_us_value / 1e6


@pytest.fixture
def timed() -> Iterator[tuple[MicrosecondClock, Callable[..., LockstepCanBus]]]:
    """Endpoints on one channel timed at 1 Mbit/s (one bit = 1 us) on a microsecond clock."""
    clock = MicrosecondClock()
    name = f"test-lockstep-timed-{next(_names)}"
    LockstepCanChannel.get(name, clock.now_s, time_us_source=clock.now_us, bitrate_bit_s=1_000_000)
    buses: list[can.BusABC] = []

    def _open(**kwargs: Any) -> LockstepCanBus:
        bus = can.Bus(interface="agv_lockstep", channel=name, **kwargs)
        buses.append(bus)
        assert isinstance(bus, LockstepCanBus)
        return bus

    yield clock, _open
    for bus in buses:
        bus.shutdown()
    LockstepCanChannel.remove(name)


def test_a_timed_frame_is_not_visible_before_its_arrival_and_is_stamped_with_it(
        timed: tuple[MicrosecondClock, Callable[..., LockstepCanBus]]) -> None:
    clock, open_bus = timed
    a, b = open_bus(), open_bus()
    assert a.wire.timing is not None
    bits = frame_bits(0x181, b"\x01\x02\x03")
    clock.now_us_value = 2_000
    a.send(_msg(0x181, b"\x01\x02\x03"))
    assert b.recv(0) is None  # queued at 2000 us: on the wire only after this instant
    clock.now_us_value = 2_000 + bits - 1
    assert b.recv(0) is None
    clock.now_us_value = 2_000 + bits
    frame = b.recv(0)
    assert frame is not None and bytes(frame.data) == b"\x01\x02\x03"
    assert frame.timestamp == pytest.approx((2_000 + bits) / 1e6, abs=1e-12)
    assert b.recv(0) is None and _drain(a) == []


def test_timed_arbitration_through_python_can(timed: tuple[MicrosecondClock, Callable[..., LockstepCanBus]]) -> None:
    clock, open_bus = timed
    master, drives, listener = open_bus(), open_bus(), open_bus(receive_own_messages=True)
    clock.now_us_value = 5_000
    drives.send(_msg(0x701, b"\x05"))
    master.send(_msg(0x201, b"\x0f\x00\x00\x00"))
    master.send(_msg(0x080))
    listener.send(_msg(0x7E5, b"\x01"))
    clock.now_us_value = 6_000
    frames = _drain(listener)
    assert [m.arbitration_id for m in frames] == [0x080, 0x201, 0x701, 0x7E5]  # own frame too, at its arrival
    ends = np.cumsum([frame_bits(0x080), frame_bits(0x201, b"\x0f\x00\x00\x00"), frame_bits(0x701, b"\x05"),
                      frame_bits(0x7E5, b"\x01")])
    assert [round(m.timestamp * 1e6) for m in frames] == [5_000 + int(e) for e in ends]
    assert [m.arbitration_id for m in _drain(drives)] == [0x080, 0x201, 0x7E5]


def test_a_fifo_endpoint_keeps_its_send_order(timed: tuple[MicrosecondClock, Callable[..., LockstepCanBus]]) -> None:
    _, open_bus = timed
    master, drive = open_bus(tx_order="fifo"), open_bus()
    master.send(_msg(0x201, bytes(4)))
    master.send(_msg(0x080))
    drive.send(_msg(0x181, bytes(8)))
    drive.send(_msg(0x182, bytes(8)))
    assert master.wire.timing is not None
    master.wire.timing.advance(1_000)
    assert [m.arbitration_id for m in _drain(drive)] == [0x201, 0x080]
    assert [m.arbitration_id for m in _drain(master)] == [0x181, 0x182]


def test_timed_filters_and_recv_without_timeout(timed: tuple[MicrosecondClock, Callable[..., LockstepCanBus]]) -> None:
    clock, open_bus = timed
    a = open_bus()
    b = open_bus(can_filters=[{"can_id": 0x180, "can_mask": 0x780}])
    for cob_id in (0x701, 0x181, 0x081, 0x182):
        a.send(_msg(cob_id))
    start = time.perf_counter()
    assert b.recv() is None  # nothing has arrived yet, and recv does not wait for it
    assert time.perf_counter() - start < 0.1
    clock.now_us_value = 1_000
    assert [m.arbitration_id for m in _drain(b)] == [0x181, 0x182]


def test_bus_report_and_fault_injection_on_the_channel(
        timed: tuple[MicrosecondClock, Callable[..., LockstepCanBus]]) -> None:
    clock, open_bus = timed
    a, b = open_bus(), open_bus()
    wire = a.wire
    wire.lose_next(1, arbitration_id=0x182)
    wire.inject_error_frames(1, arbitration_id=0x181)
    wire.lose_between(50_000, 60_000)
    wire.error_frames_between(70_000, 70_001)
    wire.set_loss_rate(0.0)  # the channel's own generator; 0 draws nothing
    wire.set_error_rate(0.0, np.random.default_rng(1))
    for t_us in range(0, 100_000, 5_000):
        clock.now_us_value = t_us
        a.send(_msg(0x080))
        a.send(_msg(0x181, bytes(8)))
        a.send(_msg(0x182, bytes(8)))
    clock.now_us_value = 100_000
    received = _drain(b)
    report = wire.bus_report()
    json.dumps(report)
    assert report["bitrate_bit_s"] == 1_000_000
    assert report["frames"] == 60 and report["frames_delivered"] == len(received)
    assert report["lost"] == 1 + 6  # one 0x182 by count; SYNC, 0x181, 0x182 at 50 and 55 ms in the window
    assert report["error_frames"] == 2 and report["retransmissions"] == 2
    assert set(report["per_id"]) == {"0x080", "0x181", "0x182"}
    assert report["per_id"]["0x080"]["count"] == 18
    assert 0 < report["load_percent"] <= report["peak_load_percent"] < 100  # one 100 ms window: equal
    assert report == wire.bus_report()  # reporting settles the bus but changes nothing


def test_an_instant_channel_reports_frames_and_refuses_fault_injection(
        open_bus: Callable[..., LockstepCanBus]) -> None:
    a, _ = open_bus(), open_bus()
    a.send(_msg(0x1))
    assert a.wire.timing is None
    assert a.wire.bus_report() == {"bitrate_bit_s": None, "frames": 1}
    with pytest.raises(RuntimeError, match="instantly"):
        a.wire.lose_next()


def test_a_bitrate_given_later_times_an_existing_channel() -> None:
    name = "test-lockstep-late-bitrate"
    clock = MicrosecondClock()
    a = can.Bus(interface="agv_lockstep", channel=name, tx_order="fifo")
    b = can.Bus(interface="agv_lockstep", channel=name)
    try:
        channel = LockstepCanChannel.get(name, clock.now_s, time_us_source=clock.now_us, bitrate_bit_s=500_000)
        assert channel.timing is not None and channel.timing.bitrate_bit_s == 500_000
        a.send(_msg(0x300, b"\x01"))
        a.send(_msg(0x100))
        clock.now_us_value = 10_000
        frames = _drain(b)
        assert [m.arbitration_id for m in frames] == [0x300, 0x100]  # a's FIFO order survived
        assert frames[0].timestamp == pytest.approx(frame_bits(0x300, b"\x01") * 2e-6)
        assert LockstepCanChannel.get(name, bitrate_bit_s=500_000).timing is channel.timing  # unchanged
        a.send(_msg(0x5))
        with pytest.raises(RuntimeError, match="still on the bus"):
            LockstepCanChannel.get(name, bitrate_bit_s=1_000_000)
    finally:
        a.shutdown()
        b.shutdown()
        LockstepCanChannel.remove(name)


def test_random_loss_on_a_channel_repeats_without_a_generator() -> None:
    def lost_ids() -> list[int]:
        name = f"test-lockstep-loss-{next(_names)}"
        clock = MicrosecondClock()
        LockstepCanChannel.get(name, clock.now_s, time_us_source=clock.now_us, bitrate_bit_s=1_000_000)
        a, b = can.Bus(interface="agv_lockstep", channel=name), can.Bus(interface="agv_lockstep", channel=name)
        try:
            assert isinstance(a, LockstepCanBus)
            a.wire.set_loss_rate(0.3)
            for i in range(200):
                clock.now_us_value = i * 500
                a.send(_msg(0x100 + i))
            clock.now_us_value = 200_000
            got = {m.arbitration_id for m in _drain(b)}
            return [0x100 + i for i in range(200) if 0x100 + i not in got]
        finally:
            a.shutdown()
            b.shutdown()
            LockstepCanChannel.remove(name)

    lost = lost_ids()
    assert 30 < len(lost) < 90
    assert lost_ids() == lost
