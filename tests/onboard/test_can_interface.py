"""CanInterface: polls a python-can bus, routes frames to the CANopen master and the sensor decoders,
counts unknown and invalid frames, and survives a failing transmit."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from typing import Any

import can
import pytest

from hil.lockstep_can import LockstepCanChannel
from interfaces.can import layout
from interfaces.can.canopen_protocol import NmtState
from interfaces.can.cia402 import DriveState, encode_statusword
from onboard.can_interface import CanInterface
from onboard.canopen_master import CanopenMaster
from onboard.sensor_frames import SensorFrames


class Wire:
    """One lockstep channel with the onboard endpoint under test and a peer endpoint."""

    def __init__(self) -> None:
        self.name = f"test-canif-{uuid.uuid4().hex[:8]}"
        self.now_s = 0.0
        LockstepCanChannel.get(self.name, lambda: self.now_s)
        self.onboard = can.Bus(interface="agv_lockstep", channel=self.name)
        self.peer = can.Bus(interface="agv_lockstep", channel=self.name)
        self.interface = CanInterface(self.onboard)
        self.master = CanopenMaster(self.interface.send)
        self.sensors = SensorFrames()
        self.interface.route_to(self.master, self.sensors)

    def from_peer(self, cob_id: int, data: bytes = b"", **flags: Any) -> None:
        self.peer.send(can.Message(arbitration_id=cob_id, data=data, check=False, **flags))

    def close(self) -> None:
        self.onboard.shutdown()
        self.peer.shutdown()
        LockstepCanChannel.remove(self.name)


@pytest.fixture
def wire() -> Iterator[Wire]:
    w = Wire()
    try:
        yield w
    finally:
        w.close()


def _imu(counter: int) -> bytes:
    message = layout.sensor_database().get_message_by_name(layout.IMU_FRAME)
    data: bytes = message.encode({"yaw_rate": 0.1, "accel_x": 0.0, "accel_y": 0.0, "counter": counter, "status": 0})
    return data


def test_frames_are_routed_to_master_and_sensors(wire: Wire) -> None:
    tpdo2 = layout.tpdo2().pack(encode_statusword(DriveState.OPERATION_ENABLED), 10)
    wire.from_peer(layout.COB_TPDO2_BASE + 2, tpdo2, is_extended_id=False)
    wire.from_peer(layout.COB_HEARTBEAT_BASE + 3, bytes([NmtState.OPERATIONAL]), is_extended_id=False)
    wire.from_peer(0x100, _imu(5), is_extended_id=False)
    assert wire.interface.poll(42_000) == 3
    assert wire.master.drives[2].drive_state is DriveState.OPERATION_ENABLED
    assert wire.master.drives[2].mode_display == 10
    assert (wire.master.drives[3].nmt_state, wire.master.drives[3].last_heartbeat_us) == (NmtState.OPERATIONAL,
                                                                                         42_000)
    assert (wire.sensors.imu.received, wire.sensors.imu.last_us) == (1, 42_000)
    assert wire.sensors.imu.values["yaw_rate"] == pytest.approx(0.1)
    assert (wire.interface.frames_received, wire.interface.frames_unknown, wire.interface.frames_invalid) == (3, 0, 0)
    assert wire.interface.poll(43_000) == 0  # drained


def test_unknown_cob_ids_are_counted(wire: Wire) -> None:
    for cob_id in (0x123, layout.COB_TPDO1_BASE + 9, 0x7FF, layout.COB_RPDO1_BASE + 1):
        wire.from_peer(cob_id, bytes(8), is_extended_id=False)
    assert wire.interface.poll(0) == 4
    assert wire.interface.frames_unknown == 4
    assert wire.master.stats.malformed_frames == 0


def test_error_remote_and_extended_frames_are_invalid(wire: Wire) -> None:
    wire.from_peer(0x100, _imu(1), is_extended_id=True)  # IMU's id, but a 29-bit frame
    wire.from_peer(layout.COB_HEARTBEAT_BASE + 1, b"", is_extended_id=False, is_remote_frame=True, dlc=1)
    wire.from_peer(0, bytes(8), is_extended_id=False, is_error_frame=True)
    wire.from_peer(0x100, _imu(2), is_extended_id=False)
    assert wire.interface.poll(0) == 4
    assert (wire.interface.frames_invalid, wire.interface.frames_unknown, wire.interface.frames_received) == (3, 0, 4)
    assert wire.sensors.imu.received == 1 and wire.sensors.imu.values["counter"] == 2
    assert wire.master.drives[1].last_heartbeat_us is None


def test_send_puts_standard_frames_on_the_bus(wire: Wire) -> None:
    wire.interface.send(layout.COB_SYNC, b"")
    wire.interface.send(layout.COB_RPDO1_BASE + 4, layout.rpdo1().pack(0x0F, -250))
    received = [wire.peer.recv(0.0), wire.peer.recv(0.0)]
    assert wire.peer.recv(0.0) is None
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in received if m is not None] == [
        (0x080, b"", False), (0x204, layout.rpdo1().pack(0x0F, -250), False)]
    assert (wire.interface.frames_sent, wire.interface.send_errors) == (2, 0)
    assert wire.interface.poll(0) == 0  # its own frames do not come back


def test_a_frame_sent_again_with_other_data_leaves_the_first_one_as_it_was(wire: Wire) -> None:
    # The interface refills one message object per identifier: what the bus took must not change with it.
    first, second = layout.rpdo1().pack(0x0F, 120), layout.rpdo1().pack(0x02, -7)
    wire.interface.send(layout.COB_RPDO1_BASE + 1, first)
    wire.interface.send(layout.COB_RPDO1_BASE + 1, second)
    wire.interface.send(layout.COB_RPDO1_BASE + 1, b"\x01")  # a shorter payload: the dlc follows it
    received = [wire.peer.recv(0.0) for _ in range(3)]
    assert [(m.arbitration_id, bytes(m.data), m.dlc) for m in received if m is not None] == [
        (0x201, first, 4), (0x201, second, 4), (0x201, b"\x01", 1)]
    assert wire.interface.frames_sent == 3


class FailingBus(can.BusABC):
    """A bus whose controller refuses every frame (full queue, bus off)."""

    def __init__(self, error: can.CanError) -> None:
        self.error = error
        self.attempts = 0
        super().__init__(channel="failing")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.attempts += 1
        raise self.error

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


@pytest.mark.parametrize("error", [can.CanError("bus off"), can.CanOperationError("transmit buffer full")])
def test_send_error_is_counted_not_raised(error: can.CanError) -> None:
    bus = FailingBus(error)
    try:
        interface = CanInterface(bus)
        interface.send(layout.COB_SYNC, b"")
        interface.send(layout.COB_NMT, b"\x01\x00")
        assert (bus.attempts, interface.send_errors, interface.frames_sent) == (2, 2, 0)
        assert interface.poll(0) == 0
    finally:
        bus.shutdown()


def test_master_boot_traffic_goes_through_the_interface(wire: Wire) -> None:
    wire.master.step(0)  # RESETTING: NMT reset communication to all
    msg = wire.peer.recv(0.0)
    assert msg is not None and (msg.arbitration_id, bytes(msg.data)) == (0x000, b"\x82\x00")
    for nid in layout.DRIVE_NODE_IDS:
        wire.from_peer(layout.COB_HEARTBEAT_BASE + nid, b"\x00", is_extended_id=False)  # boot-ups
    wire.interface.poll(5_000)
    wire.master.step(5_000)
    assert all(d.booted for d in wire.master.drives.values())
    wire.master.step(10_000)  # the first SDO request of each drive
    sent = [wire.peer.recv(0.0) for _ in layout.DRIVE_NODE_IDS]
    assert [m.arbitration_id for m in sent if m is not None] == [0x601, 0x602, 0x603, 0x604]
    assert wire.interface.frames_sent == 5
