"""The deterministic in-process CAN bus of the lockstep bench, through python-can's own API."""

from __future__ import annotations

import importlib.metadata
import itertools
import threading
import time
from collections.abc import Callable, Iterator

import can
import pytest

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
