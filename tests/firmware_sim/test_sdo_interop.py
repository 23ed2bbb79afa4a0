"""Interoperability with an independent CANopen implementation (the canopen library).

Our drive firmware against canopen's own blocking SDO client and NMT/heartbeat consumer, and our
non-blocking onboard SDO client against canopen's LocalNode SDO server, over python-can's `virtual`
interface. canopen's client blocks on a queue, so only here a background thread steps the firmware
on the wall clock.
"""

from __future__ import annotations

import itertools
import struct
import threading
import time
from collections.abc import Iterator

import can
import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError

from firmware_sim.device_bus import DeviceBus
from firmware_sim.wheel_drive_node import WheelDriveNode
from firmware_sim.wheel_port import WheelPort
from interfaces.can.canopen_protocol import SdoAbortCode
from interfaces.can.layout import COB_SDO_TX_BASE, EDS_PATH
from interfaces.vehicle import load_vehicle
from onboard.sdo_client import SdoClient

NODE_ID = 2
_names = itertools.count()


def _channel(prefix: str) -> str:
    return f"agv-interop-{prefix}-{next(_names)}-{time.monotonic_ns()}"


def _network(channel: str) -> canopen.Network:
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.02  # its reader thread notices disconnect() within 20 ms, not 1 s
    network.connect(interface="virtual", channel=channel)
    return network


class SteppedFirmware:
    """A WheelDriveNode on a virtual bus, stepped every millisecond of wall-clock time by a thread."""

    def __init__(self, channel: str, boot_delay_us: int) -> None:
        self.port = WheelPort()
        self.node = WheelDriveNode(NODE_ID, load_vehicle().drive, self.port, boot_delay_us=boot_delay_us)
        self.bus = DeviceBus(can.Bus(interface="virtual", channel=channel))
        self.bus.add(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="firmware-stepper", daemon=True)
        self.errors: list[BaseException] = []

    def start(self) -> None:
        self._thread.start()

    def _loop(self) -> None:
        t0 = time.monotonic()
        try:
            while not self._stop.is_set():
                self.bus.step(int((time.monotonic() - t0) * 1e6))
                time.sleep(0.001)
        except BaseException as exc:  # surfaced by the fixture: a firmware exception fails the test
            self.errors.append(exc)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        self.bus.close()


@pytest.fixture
def drive_and_master() -> Iterator[tuple[SteppedFirmware, canopen.RemoteNode, canopen.Network]]:
    channel = _channel("drive")
    firmware = SteppedFirmware(channel, boot_delay_us=100_000)
    network = _network(channel)
    node = canopen.RemoteNode(NODE_ID, str(EDS_PATH))
    network.add_node(node)
    firmware.start()
    try:
        yield firmware, node, network
    finally:
        network.disconnect()
        firmware.stop()
    assert firmware.errors == []


def test_canopen_sees_our_boot_up(drive_and_master: tuple[SteppedFirmware, canopen.RemoteNode, canopen.Network]
                                  ) -> None:
    _, node, _ = drive_and_master
    node.nmt.wait_for_bootup(timeout=5)
    assert node.nmt.state == "PRE-OPERATIONAL"


def test_canopen_sdo_client_reads_our_objects(
        drive_and_master: tuple[SteppedFirmware, canopen.RemoteNode, canopen.Network]) -> None:
    _, node, _ = drive_and_master
    node.nmt.wait_for_bootup(timeout=5)
    assert node.sdo[0x1000].raw == 0x00020192
    assert node.sdo[0x6076].raw == 10_000
    assert node.sdo[0x608F][1].raw == 16384
    assert node.sdo[0x608F][2].raw == 1
    assert node.sdo[0x1018][1].raw == 0x00000A65
    assert node.sdo[0x1018][2].raw == 0x00000402
    assert node.sdo[0x1400][1].raw == 0x200 + NODE_ID
    assert node.sdo[0x1801][2].raw == 255
    assert node.sdo[0x6072].raw == 1000
    assert node.sdo[0x6041].raw & 0x4F == 0x40  # switch on disabled
    assert node.sdo.upload(0x1000, 0) == struct.pack("<I", 0x00020192)


def test_canopen_sdo_client_writes_and_heartbeats_follow(
        drive_and_master: tuple[SteppedFirmware, canopen.RemoteNode, canopen.Network]) -> None:
    firmware, node, _ = drive_and_master
    node.nmt.wait_for_bootup(timeout=5)
    node.sdo[0x1017].raw = 20
    assert node.sdo[0x1017].raw == 20
    assert node.nmt.wait_for_heartbeat(timeout=1) == "PRE-OPERATIONAL"
    assert node.sdo[0x6061].raw == 0
    node.sdo[0x6060].raw = 10
    deadline = time.monotonic() + 1
    while node.sdo[0x6061].raw != 10:  # the mode display follows on the drive's next tick
        assert time.monotonic() < deadline, "0x6061 never showed the mode written to 0x6060"
    node.sdo[0x6071].raw = -300
    assert node.sdo[0x6071].raw == -300
    node.sdo[0x6072].raw = 1500
    assert node.sdo[0x6072].raw == 1500
    node.nmt.state = "OPERATIONAL"  # NMT start from canopen's master
    deadline = time.monotonic() + 2
    while node.nmt.wait_for_heartbeat(timeout=1) != "OPERATIONAL" and time.monotonic() < deadline:
        pass
    assert node.nmt.state == "OPERATIONAL"
    assert firmware.node.nmt.heartbeat_period_ms == 20


def test_canopen_sdo_client_gets_our_abort_codes(
        drive_and_master: tuple[SteppedFirmware, canopen.RemoteNode, canopen.Network]) -> None:
    _, node, _ = drive_and_master
    node.nmt.wait_for_bootup(timeout=5)
    with pytest.raises(SdoAbortedError) as raised:
        node.sdo[0x6060].raw = 3
    assert raised.value.code == SdoAbortCode.VALUE_RANGE_EXCEEDED
    with pytest.raises(SdoAbortedError) as raised:
        node.sdo[0x6072].raw = 2001
    assert raised.value.code == SdoAbortCode.VALUE_RANGE_EXCEEDED
    with pytest.raises(SdoAbortedError) as raised:
        node.sdo.download(0x1000, 0, b"\x01\x00\x00\x00")
    assert raised.value.code == SdoAbortCode.READ_ONLY
    with pytest.raises(SdoAbortedError) as raised:
        node.sdo.upload(0x2345, 0)
    assert raised.value.code == SdoAbortCode.OBJECT_DOES_NOT_EXIST
    with pytest.raises(SdoAbortedError) as raised:
        node.sdo.upload(0x608F, 7)
    assert raised.value.code == SdoAbortCode.SUBINDEX_DOES_NOT_EXIST
    assert node.sdo[0x6060].raw == 0  # nothing was written


# -- our SdoClient against canopen's SDO server ------------------------------------------------------
SERVER_ID = 5


@pytest.fixture
def local_node() -> Iterator[tuple[canopen.LocalNode, can.BusABC]]:
    channel = _channel("local")
    network = _network(channel)
    local = canopen.LocalNode(SERVER_ID, str(EDS_PATH))
    network.add_node(local)
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        yield local, bus
    finally:
        bus.shutdown()
        network.disconnect()


def _run_client(client: SdoClient, bus: can.BusABC, timeout_s: float = 5.0) -> None:
    t0 = time.monotonic()
    while not client.idle:
        assert time.monotonic() - t0 < timeout_s, "SDO client did not finish"
        client.step(int((time.monotonic() - t0) * 1e6))
        msg = bus.recv(0.001)
        if msg is not None and msg.arbitration_id == COB_SDO_TX_BASE + SERVER_ID:
            assert client.on_response(SERVER_ID, bytes(msg.data))


def _client(bus: can.BusABC) -> SdoClient:
    return SdoClient(lambda cob_id, data: bus.send(can.Message(arbitration_id=cob_id, data=data,
                                                               is_extended_id=False)))


def test_our_client_reads_and_writes_canopen_local_node(local_node: tuple[canopen.LocalNode, can.BusABC]) -> None:
    local, bus = local_node
    client = _client(bus)
    results: dict[str, tuple[bytes | None, str | None]] = {}

    def done(key: str):  # type: ignore[no-untyped-def]
        return lambda data, error: results.__setitem__(key, (data, error))

    client.read(SERVER_ID, 0x6076, 0, done("rated"))
    client.read(SERVER_ID, 0x1400, 1, done("rpdo cob"))
    client.read(SERVER_ID, 0x1000, 0, done("device type"))
    client.write(SERVER_ID, 0x1017, 0, 100, 2, done("heartbeat"))
    client.write(SERVER_ID, 0x6071, 0, -300, 2, done("torque"), signed=True)
    client.write(SERVER_ID, 0x6060, 0, 10, 1, done("mode"), signed=True)
    client.read(SERVER_ID, 0x1017, 0, done("heartbeat back"))
    _run_client(client, bus)

    assert results["rated"] == (struct.pack("<I", 10_000), None)
    assert results["rpdo cob"] == (struct.pack("<I", 0x200 + SERVER_ID), None)
    assert results["device type"] == (struct.pack("<I", 0x00020192), None)
    assert results["heartbeat"] == (b"", None)
    assert results["torque"] == (b"", None)
    assert results["mode"] == (b"", None)
    assert results["heartbeat back"] == (struct.pack("<H", 100), None)
    assert local.sdo[0x1017].raw == 100
    assert local.sdo[0x6071].raw == -300
    assert local.sdo[0x6060].raw == 10
    assert client.transfers_done == 7 and client.transfers_failed == 0


def test_our_client_reports_canopen_aborts(local_node: tuple[canopen.LocalNode, can.BusABC]) -> None:
    _, bus = local_node
    client = _client(bus)
    errors: list[tuple[bytes | None, str | None]] = []
    client.read(SERVER_ID, 0x2000, 0, lambda d, e: errors.append((d, e)))
    client.read(SERVER_ID, 0x608F, 9, lambda d, e: errors.append((d, e)))
    client.read(SERVER_ID, 0x6076, 0, lambda d, e: errors.append((d, e)))  # the queue goes on after aborts
    _run_client(client, bus)
    (d1, e1), (d2, e2), (d3, e3) = errors
    assert d1 is None and e1 is not None
    assert "0x06020000" in e1 and "OBJECT_DOES_NOT_EXIST" in e1 and f"node {SERVER_ID}" in e1 and "0x2000" in e1
    assert d2 is None and e2 is not None and "0x06090011" in e2
    assert (d3, e3) == (struct.pack("<I", 10_000), None)
    assert client.transfers_failed == 2 and client.transfers_done == 1
