"""The agv_tcp python-can interface: a hub on loopback and client buses, across sockets for real."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

import can
import pytest

from interfaces.can.tcp_bus import (
    FRAME_MAGIC,
    HubProcess,
    TcpCanBus,
    TcpCanHub,
    encode_frame,
    hello,
    parse_channel,
)


@pytest.fixture
def hub() -> Iterator[TcpCanHub]:
    with TcpCanHub() as h:
        yield h


def _open(hub: TcpCanHub, name: str = "agv1") -> can.BusABC:
    bus = can.Bus(interface="agv_tcp", channel=hub.channel(name))  # through the can.interface entry point
    _wait(lambda: hub.clients().get(name, 0) >= 1)
    return bus


def _wait(condition: object, timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.005)


def _joined(hub: TcpCanHub, name: str, count: int) -> None:
    _wait(lambda: hub.clients().get(name, 0) >= count)


def test_round_trip_between_two_clients_with_receive_timestamps(hub: TcpCanHub) -> None:
    a = _open(hub)
    b = _open(hub)
    _joined(hub, "agv1", 2)
    try:
        assert isinstance(a, TcpCanBus)
        before = time.time()
        a.send(can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False))
        msg = b.recv(timeout=2.0)
        assert msg is not None
        assert (msg.arbitration_id, bytes(msg.data), msg.dlc, msg.is_extended_id) == (0x181, bytes(range(8)), 8, False)
        assert before <= msg.timestamp <= time.time()
        assert a.recv(timeout=0.05) is None  # a sender does not hear itself
        b.send(can.Message(arbitration_id=0x1ABCDE, data=b"", is_extended_id=True, is_remote_frame=True, dlc=4))
        back = a.recv(timeout=2.0)
        assert back is not None and back.is_extended_id and back.is_remote_frame
        assert (back.arbitration_id, back.dlc, bytes(back.data)) == (0x1ABCDE, 4, b"")
        assert isinstance(b, TcpCanBus)
        report = b.bus_report()
        assert report["per_id"]["0x181"]["count"] == 1 and report["frames"] == 1
    finally:
        a.shutdown()
        b.shutdown()


def test_recv_timeout_is_honoured(hub: TcpCanHub) -> None:
    bus = _open(hub)
    try:
        t0 = time.monotonic()
        assert bus.recv(timeout=0.2) is None
        waited = time.monotonic() - t0
        assert 0.18 <= waited < 1.0
        t0 = time.monotonic()
        assert bus.recv(timeout=0.0) is None
        assert time.monotonic() - t0 < 0.05
    finally:
        bus.shutdown()


def test_many_frames_arrive_in_order_at_every_other_client_of_the_bus_only(hub: TcpCanHub) -> None:
    sender, r1, r2, stranger = _open(hub), _open(hub), _open(hub), _open(hub, "agv2")
    _joined(hub, "agv1", 3)
    try:
        n = 5000
        for i in range(n):
            sender.send(can.Message(arbitration_id=0x200 + (i % 4), data=i.to_bytes(4, "little"),
                                    is_extended_id=False))
        for receiver in (r1, r2):
            got: list[int] = []
            while len(got) < n:
                msg = receiver.recv(timeout=2.0)
                assert msg is not None, f"only {len(got)} of {n} frames arrived"
                got.append(int.from_bytes(msg.data, "little"))
            assert got == list(range(n))
        assert stranger.recv(timeout=0.1) is None  # another bus name is another wire
        assert hub.stats.frames_forwarded == n
    finally:
        for bus in (sender, r1, r2, stranger):
            bus.shutdown()


def test_hub_drops_a_client_that_disconnects(hub: TcpCanHub) -> None:
    a, b = _open(hub), _open(hub)
    _joined(hub, "agv1", 2)
    b.shutdown()
    _wait(lambda: hub.clients().get("agv1", 0) == 1)
    assert hub.stats.clients_disconnected == 1
    a.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))  # still fine for the rest
    a.shutdown()


def test_send_after_the_hub_is_gone_raises_a_clear_error() -> None:
    hub = TcpCanHub().start()
    bus = _open(hub)
    hub.close()
    time.sleep(0.05)
    with pytest.raises(can.CanOperationError, match="hub closed the connection"):
        bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
    with pytest.raises(can.CanOperationError):
        bus.recv(timeout=0.0)
    bus.shutdown()


def test_garbage_on_the_socket_is_counted_and_the_connection_closed(hub: TcpCanHub) -> None:
    listener = _open(hub)
    raw = socket.create_connection(("127.0.0.1", hub.port))
    try:
        good = encode_frame(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        garbage = b"\x00\xffnot a frame at all"
        raw.sendall(hello("agv1") + good + garbage)
        raw.settimeout(2.0)
        assert raw.recv(100) == b""  # the hub closed it
        _wait(lambda: hub.stats.garbage_connections == 1)
        assert hub.stats.garbage_bytes == len(garbage)
        msg = listener.recv(timeout=2.0)  # the whole frame before the garbage was delivered
        assert msg is not None and msg.arbitration_id == 0x123
    finally:
        raw.close()
        listener.shutdown()


def test_a_client_counts_garbage_from_its_peer_and_stops() -> None:
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    bus = TcpCanBus(f"127.0.0.1:{port}/x")
    conn, _ = server.accept()
    try:
        conn.sendall(bytes([FRAME_MAGIC, 0x80, 9]) + b"\x00" * 20)  # unknown flag, dlc 9
        with pytest.raises(can.CanOperationError, match="garbage"):
            bus.recv(timeout=2.0)
        assert bus.garbage_bytes == 23
        with pytest.raises(can.CanOperationError):
            bus.send(can.Message(arbitration_id=1, data=b"", is_extended_id=False))
    finally:
        bus.shutdown()
        conn.close()
        server.close()


def test_only_loopback_by_default() -> None:
    assert parse_channel("127.0.0.1:29536/agv1") == ("127.0.0.1", 29536, "agv1")
    with pytest.raises(can.CanInitializationError, match="loopback"):
        TcpCanBus("192.0.2.1:29536/agv1")
    with pytest.raises(ValueError, match="loopback"):
        TcpCanHub("0.0.0.0")
    with pytest.raises(ValueError, match="host:port"):
        parse_channel("vcan0")


def _vcan_available() -> bool:
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind(("vcan0",))
        return True
    except (OSError, AttributeError):
        return False


@pytest.mark.skipif(not _vcan_available(), reason="no vcan0 here (modprobe vcan; ip link add vcan0 type vcan)")
def test_socketcan_vcan_round_trip() -> None:
    a = can.Bus(interface="socketcan", channel="vcan0")
    b = can.Bus(interface="socketcan", channel="vcan0")
    try:
        a.send(can.Message(arbitration_id=0x181, data=b"\x01\x02", is_extended_id=False))
        msg = b.recv(timeout=1.0)
        assert msg is not None and bytes(msg.data) == b"\x01\x02"
    finally:
        a.shutdown()
        b.shutdown()


def test_hub_as_a_process_forwards_and_reports_its_counters_when_it_stops() -> None:
    hub = HubProcess()
    a = TcpCanBus(hub.channel("agv1"))
    b = TcpCanBus(hub.channel("agv1"))
    try:
        time.sleep(0.2)  # both hellos in before the first frame
        a.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
        msg = b.recv(timeout=2.0)
        assert msg is not None and msg.arbitration_id == 0x080
    finally:
        hub.close()
    assert hub.stats()["frames_forwarded"] == 1 and hub.stats()["clients_accepted"] == 2
    time.sleep(0.05)
    with pytest.raises(can.CanOperationError, match="hub closed"):
        a.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
    a.shutdown()
    b.shutdown()
