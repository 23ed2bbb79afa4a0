"""One CiA 402 wheel drive over a real lockstep CAN bus: a test master sends raw frames and reads
what the drive answers, as a CANopen master on the wire would."""

from __future__ import annotations

import dataclasses
import itertools
import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass

import can
import pytest

from firmware_sim.device_bus import DeviceBus
from firmware_sim.drive_motor import TEMPERATURE_RESET_HYSTERESIS_K
from firmware_sim.wheel_drive_node import FEEDBACK_LOSS_SPEED_RAD_S, FEEDBACK_LOSS_US, SYNC_TIMEOUT_US, WheelDriveNode
from firmware_sim.wheel_port import WheelPort
from hil.lockstep_can import LockstepCanChannel
from interfaces.can import layout
from interfaces.can.canopen_protocol import EmcyCode, NmtCommand, NmtState, SdoAbortCode
from interfaces.can.cia402 import SW_BIT_INTERNAL_LIMIT, Controlword, DriveState, decode_statusword
from interfaces.vehicle import DriveSpec, load_vehicle

NODE_ID = 3  # not 1: COB-IDs must follow the node id
COUNTS = 16384  # MX-1 encoder counts per wheel revolution
SHUTDOWN, SWITCH_ON, ENABLE = int(Controlword.SHUTDOWN), int(Controlword.SWITCH_ON), int(Controlword.ENABLE_OPERATION)
QUICK_STOP, FAULT_RESET = int(Controlword.QUICK_STOP), int(Controlword.FAULT_RESET)
SETTLE_MS = 20  # ten torque time constants (2 ms) and well inside the SYNC watchdog
_names = itertools.count()


def settled(torque_nm: float) -> object:
    """A torque after SETTLE_MS: within e^-10 of its target."""
    return pytest.approx(torque_nm, rel=1e-4, abs=1e-9)


@dataclass(frozen=True)
class Frame:
    t_us: int
    cob_id: int
    data: bytes


class Rig:
    """The drive on its own DeviceBus endpoint, a master endpoint, and a simulated clock in us."""

    def __init__(self, spec: DriveSpec, boot_delay_us: int = 50_000) -> None:
        self.now_us = 0
        self.channel = f"test-drive-{next(_names)}"
        LockstepCanChannel.get(self.channel, lambda: self.now_us / 1e6)
        self.master = can.Bus(interface="agv_lockstep", channel=self.channel)
        self.device = DeviceBus(can.Bus(interface="agv_lockstep", channel=self.channel))
        self.spec = spec
        self.port = WheelPort()
        self.node = WheelDriveNode(NODE_ID, spec, self.port, boot_delay_us=boot_delay_us)
        self.device.add(self.node)
        self._pending: list[Frame] = []  # frames received while waiting for an SDO answer

    def close(self) -> None:
        self.master.shutdown()
        self.device.close()
        LockstepCanChannel.remove(self.channel)

    # -- the wire ---------------------------------------------------------------------------------
    def send(self, cob_id: int, data: bytes) -> None:
        self.master.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def run(self, ms: int) -> None:
        for _ in range(ms):
            self.now_us += 1000
            self.device.step(self.now_us)

    def frames(self) -> list[Frame]:
        out, self._pending = self._pending, []
        while (m := self.master.recv(0)) is not None:
            out.append(Frame(round(m.timestamp * 1e6), m.arbitration_id, bytes(m.data)))
        return out

    def frames_on(self, base: int) -> list[Frame]:
        return [f for f in self.frames() if f.cob_id == base + NODE_ID]

    # -- SDO --------------------------------------------------------------------------------------
    def sdo(self, request: bytes) -> bytes | None:
        """One SDO request and its answer; other frames of that millisecond stay for `frames()`."""
        self.send(layout.COB_SDO_RX_BASE + NODE_ID, request)
        self.run(1)
        frames = self.frames()
        answers = [f for f in frames if f.cob_id == layout.COB_SDO_TX_BASE + NODE_ID]
        self._pending = [f for f in frames if f.cob_id != layout.COB_SDO_TX_BASE + NODE_ID]
        assert len(answers) <= 1
        return answers[0].data if answers else None

    def sdo_read(self, index: int, subindex: int = 0, signed: bool = False) -> int:
        answer = self.sdo(struct.pack("<BHB", 0x40, index, subindex) + bytes(4))
        assert answer is not None
        command = answer[0]
        assert command >> 5 == 2, f"not an upload response: {answer.hex()}"
        assert command & 0x03 == 0x03  # expedited, size indicated
        assert struct.unpack_from("<HB", answer, 1) == (index, subindex)
        size = 4 - ((command >> 2) & 0x3)
        return int.from_bytes(answer[4 : 4 + size], "little", signed=signed)

    def sdo_write(self, index: int, subindex: int, value: int, size: int, signed: bool = False) -> bytes:
        command = 0x20 | ((4 - size) << 2) | 0x03
        payload = value.to_bytes(size, "little", signed=signed) + bytes(4 - size)
        answer = self.sdo(struct.pack("<BHB", command, index, subindex) + payload)
        assert answer is not None
        return answer

    def abort_code(self, answer: bytes | None) -> int:
        assert answer is not None and answer[0] == 0x80, answer
        return int(struct.unpack_from("<I", answer, 4)[0])

    # -- NMT and PDOs -----------------------------------------------------------------------------
    def boot(self) -> None:
        """Run past the default boot delay (50 ms) and drop the boot-up frame."""
        self.run(50)
        assert self.node.nmt.state is NmtState.PRE_OPERATIONAL
        self.frames()

    def nmt(self, command: NmtCommand, node_id: int = NODE_ID) -> None:
        self.send(layout.COB_NMT, bytes([command, node_id]))
        self.run(1)

    def cycle(self, controlword: int, torque_permille: int = 0) -> list[Frame]:
        """One wheel-loop period of a master: RPDO1, then SYNC; the drive runs 1 ms."""
        self.send(layout.COB_RPDO1_BASE + NODE_ID, layout.rpdo1().pack(controlword, torque_permille))
        self.send(layout.COB_SYNC, b"")
        self.run(1)
        return self.frames()

    def enable(self) -> None:
        self.boot()
        assert self.sdo_write(0x6060, 0, 10, 1)[0] == 0x60
        self.nmt(NmtCommand.START)
        for cw in (SHUTDOWN, SWITCH_ON, ENABLE):
            self.cycle(cw)
        assert self.node.sm.state is DriveState.OPERATION_ENABLED
        self.frames()

    def settle(self, controlword: int, torque_permille: int = 0) -> list[Frame]:
        """One cycle, then long enough (10 time constants) for the motor's torque to reach the demand."""
        frames = self.cycle(controlword, torque_permille)
        self.run(SETTLE_MS)
        return frames + self.frames()

    def statuswords(self, frames: list[Frame]) -> list[int]:
        return [layout.tpdo2().unpack(f.data)[0] for f in frames if f.cob_id == layout.COB_TPDO2_BASE + NODE_ID]


@pytest.fixture
def spec() -> DriveSpec:
    return load_vehicle().drive


@pytest.fixture
def rig(spec: DriveSpec) -> Iterator[Rig]:
    r = Rig(spec)
    yield r
    r.close()


@pytest.fixture
def enabled(rig: Rig) -> Rig:
    rig.enable()
    return rig


def _emcy(frame: Frame) -> tuple[int, int, bytes]:
    code, register, rest = struct.unpack("<HB5s", frame.data)
    return code, register, rest


# -- NMT: boot-up, heartbeat, resets -----------------------------------------------------------------
def test_boot_up_frame_after_the_boot_delay(rig: Rig) -> None:
    rig.run(49)
    assert rig.frames() == []
    assert rig.node.nmt.state is None
    rig.run(1)
    assert rig.frames() == [Frame(50_000, 0x700 + NODE_ID, b"\x00")]
    assert rig.node.nmt.state is NmtState.PRE_OPERATIONAL
    rig.run(500)
    assert rig.frames() == []  # heartbeat producer off by default (0x1017 = 0)


def test_boot_delay_is_per_node(spec: DriveSpec) -> None:
    r = Rig(spec, boot_delay_us=7_000)
    try:
        r.run(7)
        assert r.frames() == [Frame(7_000, 0x700 + NODE_ID, b"\x00")]
    finally:
        r.close()


def test_no_sdo_answer_before_boot(rig: Rig) -> None:
    assert rig.sdo(struct.pack("<BHB", 0x40, 0x1000, 0) + bytes(4)) is None


def test_heartbeat_at_the_written_period_with_the_nmt_state(rig: Rig) -> None:
    rig.boot()
    t0 = rig.now_us + 1000
    assert rig.sdo_write(0x1017, 0, 100, 2) == struct.pack("<BHB", 0x60, 0x1017, 0) + bytes(4)
    assert rig.sdo_read(0x1017) == 100
    rig.run(350)
    beats = rig.frames_on(layout.COB_HEARTBEAT_BASE)
    assert [(f.t_us - t0, f.data) for f in beats] == [(100_000, b"\x7f"), (200_000, b"\x7f"), (300_000, b"\x7f")]
    rig.nmt(NmtCommand.START)
    rig.run(100)
    assert [f.data for f in rig.frames_on(layout.COB_HEARTBEAT_BASE)] == [bytes([NmtState.OPERATIONAL])]
    rig.nmt(NmtCommand.STOP)
    rig.run(100)
    assert [f.data for f in rig.frames_on(layout.COB_HEARTBEAT_BASE)] == [bytes([NmtState.STOPPED])]
    # heartbeat period changed at run time: the next beat comes one new period after the write
    rig.nmt(NmtCommand.ENTER_PRE_OPERATIONAL)
    rig.sdo_write(0x1017, 0, 20, 2)
    t1 = rig.now_us
    rig.run(65)
    assert [f.t_us - t1 for f in rig.frames_on(layout.COB_HEARTBEAT_BASE)] == [20_000, 40_000, 60_000]


def test_nmt_reset_communication_boots_again_with_communication_defaults(rig: Rig) -> None:
    rig.boot()
    rig.sdo_write(0x1017, 0, 100, 2)
    rig.sdo_write(0x6060, 0, 10, 1)
    rig.nmt(NmtCommand.START)
    assert rig.node.nmt.state is NmtState.OPERATIONAL
    rig.frames()
    rig.nmt(NmtCommand.RESET_COMMUNICATION, 0)  # broadcast
    assert rig.frames_on(layout.COB_HEARTBEAT_BASE) == [Frame(rig.now_us, 0x700 + NODE_ID, b"\x00")]
    assert rig.node.nmt.state is NmtState.PRE_OPERATIONAL
    assert rig.sdo_read(0x1017) == 0  # communication object back to its EDS default
    assert rig.sdo_read(0x6060) == 10  # application object kept
    rig.run(300)
    assert rig.frames_on(layout.COB_HEARTBEAT_BASE) == []


def test_nmt_reset_node_restores_application_objects(rig: Rig) -> None:
    rig.boot()
    rig.sdo_write(0x6060, 0, 10, 1)
    rig.sdo_write(0x6072, 0, 1500, 2)
    rig.nmt(NmtCommand.RESET_NODE)
    assert [f.data for f in rig.frames_on(layout.COB_HEARTBEAT_BASE)] == [b"\x00"]
    assert rig.sdo_read(0x6060) == 0
    assert rig.sdo_read(0x6072) == 1000
    assert rig.sdo_read(0x6076) == 10_000  # the hardware's rating, not lost with the reset
    assert rig.sdo_read(0x608F, 1) == COUNTS
    assert rig.node.sm.state is DriveState.SWITCH_ON_DISABLED


def test_nmt_for_another_node_or_malformed_is_ignored(rig: Rig) -> None:
    rig.boot()
    rig.nmt(NmtCommand.START, NODE_ID + 1)
    assert rig.node.nmt.state is NmtState.PRE_OPERATIONAL
    rig.send(layout.COB_NMT, bytes([NmtCommand.START]))  # one byte: not an NMT frame
    rig.run(1)
    assert rig.node.nmt.state is NmtState.PRE_OPERATIONAL
    rig.nmt(NmtCommand.RESET_NODE, NODE_ID + 1)
    assert rig.frames() == []
    rig.nmt(NmtCommand.START, 0)
    assert rig.node.nmt.state is NmtState.OPERATIONAL


# -- SDO server ---------------------------------------------------------------------------------
def test_sdo_expedited_reads(rig: Rig) -> None:
    rig.boot()
    answer = rig.sdo(struct.pack("<BHB", 0x40, 0x1000, 0) + bytes(4))
    assert answer == b"\x43\x00\x10\x00\x92\x01\x02\x00"  # 4 bytes, 0x00020192
    assert rig.sdo_read(0x1000) == 0x00020192
    assert rig.sdo_read(0x6076) == round(rig.spec.rated_torque_nm * 1000) == 10_000
    assert rig.sdo_read(0x608F, 1) == rig.spec.encoder_counts_per_rev == COUNTS
    assert rig.sdo_read(0x608F, 0) == 2
    assert rig.sdo_read(0x1018, 1) == 0x00000A65
    assert rig.sdo_read(0x1400, 1) == 0x200 + NODE_ID
    assert rig.sdo_read(0x1800, 1) == 0x180 + NODE_ID
    assert rig.sdo_read(0x1801, 5) == 100
    assert rig.sdo(struct.pack("<BHB", 0x40, 0x6041, 0) + bytes(4))[0] == 0x4B  # type: ignore[index]
    assert rig.sdo(struct.pack("<BHB", 0x40, 0x6061, 0) + bytes(4))[0] == 0x4F  # type: ignore[index]
    assert decode_statusword(rig.sdo_read(0x6041)) is DriveState.SWITCH_ON_DISABLED


def test_sdo_write_then_read_back_signed(rig: Rig) -> None:
    rig.boot()
    assert rig.sdo_write(0x6071, 0, -300, 2, signed=True)[0] == 0x60
    assert rig.sdo_read(0x6071, signed=True) == -300
    assert rig.sdo_read(0x6071) == 0x10000 - 300


def test_sdo_download_without_size_indicated_uses_the_object_size(rig: Rig) -> None:
    rig.boot()
    answer = rig.sdo(struct.pack("<BHBH", 0x22, 0x1017, 0, 50) + bytes(2))  # e = 1, s = 0
    assert answer is not None and answer[0] == 0x60
    assert rig.sdo_read(0x1017) == 50


@pytest.mark.parametrize(
    ("request_bytes", "code"),
    [
        (struct.pack("<BHBI", 0x23, 0x1000, 0, 5), SdoAbortCode.READ_ONLY),
        (struct.pack("<BHBH", 0x2B, 0x6041, 0, 0x27) + bytes(2), SdoAbortCode.READ_ONLY),
        (struct.pack("<BHB", 0x40, 0x1234, 0) + bytes(4), SdoAbortCode.OBJECT_DOES_NOT_EXIST),
        (struct.pack("<BHBI", 0x23, 0x2000, 0, 1), SdoAbortCode.OBJECT_DOES_NOT_EXIST),
        (struct.pack("<BHB", 0x40, 0x608F, 5) + bytes(4), SdoAbortCode.SUBINDEX_DOES_NOT_EXIST),
        (struct.pack("<BHBb", 0x2F, 0x6060, 0, 3) + bytes(3), SdoAbortCode.VALUE_RANGE_EXCEEDED),
        (struct.pack("<BHBH", 0x2B, 0x6072, 0, 2001) + bytes(2), SdoAbortCode.VALUE_RANGE_EXCEEDED),
        (struct.pack("<BHBI", 0x23, 0x1017, 0, 100), SdoAbortCode.LENGTH_MISMATCH),  # 4 bytes to a u16
        (struct.pack("<BHBI", 0x21, 0x1017, 0, 2), SdoAbortCode.COMMAND_SPECIFIER_INVALID),  # segmented
        (struct.pack("<BHB", 0xC0, 0x1000, 0) + bytes(4), SdoAbortCode.COMMAND_SPECIFIER_INVALID),  # block
        (struct.pack("<BHB", 0x60, 0x1000, 0) + bytes(4), SdoAbortCode.COMMAND_SPECIFIER_INVALID),  # segment
    ],
)
def test_sdo_aborts(rig: Rig, request_bytes: bytes, code: SdoAbortCode) -> None:
    rig.boot()
    answer = rig.sdo(request_bytes)
    assert rig.abort_code(answer) == code
    assert answer is not None and answer[1:4] == request_bytes[1:4]  # the abort names the object


def test_refused_writes_leave_the_value(rig: Rig) -> None:
    rig.boot()
    rig.sdo_write(0x6060, 0, 3, 1)
    assert rig.sdo_read(0x6060) == 0
    assert rig.sdo_write(0x6060, 0, 10, 1)[0] == 0x60
    assert rig.sdo_read(0x6060) == 10
    limit = rig.spec.max_torque_permille
    assert rig.abort_code(rig.sdo_write(0x6072, 0, limit + 1, 2)) == SdoAbortCode.VALUE_RANGE_EXCEEDED
    assert rig.sdo_read(0x6072) == 1000
    assert rig.sdo_write(0x6072, 0, limit, 2)[0] == 0x60
    assert rig.sdo_read(0x6072) == limit


@pytest.mark.parametrize("length", [0, 4, 7])
def test_sdo_frame_that_is_not_8_bytes_is_ignored(rig: Rig, length: int) -> None:
    rig.boot()
    assert rig.sdo((struct.pack("<BHB", 0x40, 0x1000, 0) + bytes(4))[:length]) is None
    assert rig.sdo_read(0x1000) == 0x00020192  # the server still answers the next proper request


def test_client_abort_gets_no_answer_and_stopped_node_serves_no_sdo(rig: Rig) -> None:
    rig.boot()
    assert rig.sdo(struct.pack("<BHBI", 0x80, 0x1000, 0, 0x08000000)) is None
    rig.nmt(NmtCommand.STOP)
    assert rig.sdo(struct.pack("<BHB", 0x40, 0x1000, 0) + bytes(4)) is None
    rig.nmt(NmtCommand.ENTER_PRE_OPERATIONAL)
    assert rig.sdo_read(0x1000) == 0x00020192


# -- PDOs and the 402 state machine over the bus ---------------------------------------------------
def test_pdos_only_in_nmt_operational(rig: Rig) -> None:
    rig.boot()
    frames = rig.cycle(SHUTDOWN)
    assert frames == []  # no TPDO in pre-operational
    assert rig.node.sm.state is DriveState.SWITCH_ON_DISABLED  # the RPDO was not taken
    assert rig.node.syncs_seen == 0
    rig.nmt(NmtCommand.START)
    status = rig.statuswords(rig.frames())  # entering operational publishes the status at once
    assert [decode_statusword(s) for s in status] == [DriveState.SWITCH_ON_DISABLED]
    frames = rig.cycle(SHUTDOWN)
    assert [f.cob_id for f in frames] == [0x180 + NODE_ID, 0x280 + NODE_ID]
    assert rig.node.sm.state is DriveState.READY_TO_SWITCH_ON
    rig.nmt(NmtCommand.ENTER_PRE_OPERATIONAL)
    assert rig.cycle(SWITCH_ON) == []
    assert rig.node.sm.state is DriveState.READY_TO_SWITCH_ON


def test_rpdo_takes_effect_only_at_the_next_sync(rig: Rig) -> None:
    rig.boot()
    rig.nmt(NmtCommand.START)
    rig.send(layout.COB_RPDO1_BASE + NODE_ID, layout.rpdo1().pack(SHUTDOWN, 0))
    rig.run(20)
    assert rig.node.sm.state is DriveState.SWITCH_ON_DISABLED
    assert rig.sdo_read(0x6040) == 0
    rig.send(layout.COB_RPDO1_BASE + NODE_ID, layout.rpdo1().pack(SWITCH_ON, 0))  # the latest RPDO wins
    rig.send(layout.COB_RPDO1_BASE + NODE_ID, layout.rpdo1().pack(SHUTDOWN, 0))
    rig.send(layout.COB_SYNC, b"")
    rig.run(1)
    assert rig.node.sm.state is DriveState.READY_TO_SWITCH_ON
    assert rig.sdo_read(0x6040) == SHUTDOWN
    rig.send(layout.COB_SYNC, b"")  # a SYNC without a new RPDO does not repeat the command
    rig.run(1)
    assert rig.node.sm.state is DriveState.READY_TO_SWITCH_ON


def test_rpdo_of_wrong_length_is_ignored(rig: Rig) -> None:
    rig.boot()
    rig.nmt(NmtCommand.START)
    rig.send(layout.COB_RPDO1_BASE + NODE_ID, b"\x06\x00\x00")
    rig.send(layout.COB_SYNC, b"")
    rig.run(1)
    assert rig.node.sm.state is DriveState.SWITCH_ON_DISABLED


def test_full_enable_sequence_in_the_tpdo2_statusword(rig: Rig) -> None:
    rig.boot()
    rig.sdo_write(0x6060, 0, 10, 1)
    rig.nmt(NmtCommand.START)
    (first,) = [layout.tpdo2().unpack(f.data) for f in rig.frames_on(layout.COB_TPDO2_BASE)]
    assert decode_statusword(first[0]) is DriveState.SWITCH_ON_DISABLED and first[1] == 10
    states = []
    for cw in (SHUTDOWN, SWITCH_ON, ENABLE):
        (word,) = rig.statuswords(rig.cycle(cw))
        states.append(decode_statusword(word))
    assert states == [DriveState.READY_TO_SWITCH_ON, DriveState.SWITCHED_ON, DriveState.OPERATION_ENABLED]
    assert rig.sdo_read(0x6061) == 10
    assert decode_statusword(rig.sdo_read(0x6041)) is DriveState.OPERATION_ENABLED


def test_switch_on_and_enable_in_one_go(rig: Rig) -> None:
    rig.boot()
    rig.nmt(NmtCommand.START)
    rig.cycle(SHUTDOWN)
    (word,) = rig.statuswords(rig.cycle(ENABLE))
    assert decode_statusword(word) is DriveState.OPERATION_ENABLED


def test_tpdo2_on_change_and_every_100_ms(enabled: Rig) -> None:
    rig = enabled
    t0 = rig.now_us  # the enable cycle published the last change
    for _ in range(50):  # 250 ms of 5 ms wheel-loop cycles, no change
        rig.send(layout.COB_RPDO1_BASE + NODE_ID, layout.rpdo1().pack(ENABLE, 0))
        rig.send(layout.COB_SYNC, b"")
        rig.run(5)
    tpdo2 = rig.frames_on(layout.COB_TPDO2_BASE)
    assert [f.t_us - t0 for f in tpdo2] == [100_000, 200_000]
    assert {f.data for f in tpdo2} == {layout.tpdo2().pack(0x0237, 10)}
    frames = rig.cycle(SWITCH_ON)  # a change goes out at once, and restarts the event timer
    assert rig.statuswords(frames) == [0x0233]
    t1 = rig.now_us
    rig.run(150)
    assert [f.t_us - t1 for f in rig.frames_on(layout.COB_TPDO2_BASE)] == [100_000]


# -- TPDO1: encoder counts ------------------------------------------------------------------------
def _tpdo1(frames: list[Frame]) -> tuple[int, int]:
    (frame,) = [f for f in frames if f.cob_id == layout.COB_TPDO1_BASE + NODE_ID]
    return layout.tpdo1().unpack(frame.data)


def _sync(rig: Rig) -> list[Frame]:
    rig.send(layout.COB_SYNC, b"")
    rig.run(1)
    return rig.frames()


@pytest.mark.parametrize("angle_rad", [0.0, 1.0, -1.0, 2 * math.pi, 1000.25, -1e-9])
def test_tpdo1_position_in_counts(enabled: Rig, angle_rad: float) -> None:
    rig = enabled
    rig.port.angle_rad = angle_rad
    rig.port.speed_rad_s = 0.0
    rig.port.state_time_us = rig.now_us
    position, _ = _tpdo1(_sync(rig))
    assert position == math.floor(angle_rad * COUNTS / (2 * math.pi))
    assert rig.sdo_read(0x6064, signed=True) == position


def test_tpdo1_position_interpolates_between_plant_steps(enabled: Rig) -> None:
    rig = enabled
    rig.port.angle_rad = 1.0
    rig.port.speed_rad_s = 2.0
    rig.port.state_time_us = rig.now_us - 2_000  # the plant sample is 3 ms old at the SYNC
    position, _ = _tpdo1(_sync(rig))
    assert position == math.floor((1.0 + 2.0 * 0.003) * COUNTS / (2 * math.pi))
    assert rig.port.angle_at(rig.now_us) == pytest.approx(1.006)
    assert rig.port.angle_at(rig.port.state_time_us) == 1.0


def test_tpdo1_position_rolls_over_at_int32(enabled: Rig) -> None:
    rig = enabled
    rig.port.angle_rad = (2**31 + 10.5) * 2 * math.pi / COUNTS
    rig.port.state_time_us = rig.now_us + 1000
    position, _ = _tpdo1(_sync(rig))
    assert position == -(2**31) + 10


@pytest.mark.parametrize("speed_rad_s", [5.0, -12.5, 0.3])
def test_tpdo1_velocity_in_counts_per_second(enabled: Rig, speed_rad_s: float) -> None:
    """A wheel turning at constant speed, sampled by a 500 Hz plant; SYNC every 5 ms."""
    rig = enabled
    port = rig.port
    velocities = []
    for _ in range(20):
        rig.send(layout.COB_SYNC, b"")
        for _ in range(5):
            rig.now_us += 1000
            if rig.now_us % 2000 == 0:  # the plant step
                port.state_time_us = rig.now_us
                port.speed_rad_s = speed_rad_s
                port.angle_rad = speed_rad_s * rig.now_us * 1e-6
            rig.device.step(rig.now_us)
        velocities.append(_tpdo1(rig.frames())[1])
    expected = speed_rad_s * COUNTS / (2 * math.pi)
    quantum = 1.0 / 0.005  # one count in one SYNC period
    assert all(abs(v - expected) <= quantum + 1 for v in velocities[1:]), (velocities, expected)
    assert sum(velocities[1:]) / len(velocities[1:]) == pytest.approx(expected, abs=quantum / 4)
    assert rig.sdo_read(0x606C, signed=True) == velocities[-1]


def test_first_tpdo1_after_start_reports_zero_velocity(rig: Rig) -> None:
    rig.boot()
    rig.nmt(NmtCommand.START)
    rig.port.angle_rad = 3.0
    rig.port.speed_rad_s = 1.0
    rig.port.state_time_us = rig.now_us
    position, velocity = _tpdo1(_sync(rig))
    assert position > 0 and velocity == 0


# -- torque -------------------------------------------------------------------------------------
@pytest.mark.parametrize(("permille", "torque_nm"), [(500, 5.0), (-250, -2.5), (1000, 10.0), (0, 0.0), (1, 0.01)])
def test_torque_is_target_per_mille_of_rated(enabled: Rig, permille: int, torque_nm: float) -> None:
    rig = enabled
    rig.settle(ENABLE, permille)
    assert rig.port.motor_torque_nm == settled(torque_nm)
    assert rig.port.brake_engaged is False
    assert rig.sdo_read(0x6077, signed=True) == permille  # torque actual value


@pytest.mark.parametrize(("permille", "torque_nm"), [(1800, 15.0), (-1800, -15.0), (1500, 15.0), (1400, 14.0)])
def test_torque_clamped_by_max_torque(enabled: Rig, permille: int, torque_nm: float) -> None:
    rig = enabled
    assert rig.sdo_write(0x6072, 0, 1500, 2)[0] == 0x60
    rig.settle(ENABLE, permille)
    assert rig.port.motor_torque_nm == settled(torque_nm)


def test_default_max_torque_clamps_at_rated(enabled: Rig) -> None:
    rig = enabled
    rig.settle(ENABLE, 2000)
    assert rig.port.motor_torque_nm == settled(10.0)  # 0x6072 = 1000 by default


def test_no_torque_unless_operation_enabled_in_cyclic_synchronous_torque(rig: Rig) -> None:
    rig.boot()
    rig.nmt(NmtCommand.START)  # mode of operation still 0
    rig.cycle(SHUTDOWN, 500)
    rig.cycle(SWITCH_ON, 500)
    assert (rig.port.motor_torque_nm, rig.port.brake_engaged) == (0.0, True)
    rig.cycle(ENABLE, 500)
    assert rig.node.sm.state is DriveState.OPERATION_ENABLED
    assert (rig.port.motor_torque_nm, rig.port.brake_engaged) == (0.0, True)  # mode 0: no torque
    rig.sdo_write(0x6060, 0, 10, 1)
    rig.run(SETTLE_MS)
    assert (rig.port.motor_torque_nm, rig.port.brake_engaged) == (settled(5.0), False)
    rig.cycle(SWITCH_ON, 500)  # disable operation
    assert (rig.port.motor_torque_nm, rig.port.brake_engaged) == (0.0, True)


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_over_speed_refuses_torque_in_the_direction_of_motion(enabled: Rig, direction: float) -> None:
    rig = enabled
    rig.port.speed_rad_s = direction * (rig.spec.max_speed_rad_s + 1.0)
    rig.port.state_time_us = rig.now_us
    frames = rig.cycle(ENABLE, round(direction * 1000))
    assert rig.port.motor_torque_nm == 0.0
    (word,) = rig.statuswords(frames)
    assert word & SW_BIT_INTERNAL_LIMIT
    assert decode_statusword(word) is DriveState.OPERATION_ENABLED
    rig.settle(ENABLE, round(-direction * 1000))  # braking is allowed
    assert rig.port.motor_torque_nm == settled(-direction * 10.0)
    rig.port.speed_rad_s = direction * (rig.spec.max_speed_rad_s - 1.0)
    frames = rig.settle(ENABLE, round(direction * 1000))
    assert rig.port.motor_torque_nm == settled(direction * 10.0)
    (word,) = rig.statuswords(frames)
    assert not word & SW_BIT_INTERNAL_LIMIT


# -- quick stop and faults ---------------------------------------------------------------------------
@pytest.mark.parametrize("speed_rad_s", [5.0, -5.0, 0.5])
def test_quick_stop_brakes_then_switch_on_disabled_with_brake(enabled: Rig, speed_rad_s: float) -> None:
    rig = enabled
    rig.port.speed_rad_s = speed_rad_s
    frames = rig.cycle(QUICK_STOP)
    assert rig.statuswords(frames) == [0x0217]  # quick stop active
    assert rig.port.motor_torque_nm * speed_rad_s < 0  # opposes the motion
    assert abs(rig.port.motor_torque_nm) <= 10.0 + 1e-9  # within 0x6072
    assert rig.port.brake_engaged is False
    rig.run(3)
    assert rig.node.sm.state is DriveState.QUICK_STOP_ACTIVE
    rig.port.speed_rad_s = 0.05  # the wheel has almost stopped
    rig.run(1)
    assert rig.node.sm.state is DriveState.SWITCH_ON_DISABLED
    assert (rig.port.motor_torque_nm, rig.port.brake_engaged) == (0.0, True)
    assert [decode_statusword(w) for w in rig.statuswords(rig.frames())] == [DriveState.SWITCH_ON_DISABLED]
    rig.cycle(ENABLE, 500)  # the quick stop is not undone by enable operation
    assert rig.node.sm.state is DriveState.SWITCH_ON_DISABLED
    assert rig.port.motor_torque_nm == 0.0


def test_sync_silence_in_operation_enabled_raises_emcy_and_fault(enabled: Rig) -> None:
    rig = enabled
    rig.cycle(ENABLE, 300)
    last_sync_us = rig.now_us
    rig.run(SYNC_TIMEOUT_US // 1000 - 1)
    assert rig.node.sm.state is DriveState.OPERATION_ENABLED
    assert rig.frames_on(layout.COB_EMCY_BASE) == []
    rig.run(2)
    frames = rig.frames()
    (emcy,) = [f for f in frames if f.cob_id == 0x080 + NODE_ID]
    assert emcy.t_us == last_sync_us + SYNC_TIMEOUT_US + 1000
    assert len(emcy.data) == 8
    assert _emcy(emcy) == (0x8A00, 0x11, bytes(5))  # error register: generic + communication
    assert rig.node.sm.state is DriveState.FAULT
    assert [decode_statusword(w) for w in rig.statuswords(frames)] == [DriveState.FAULT]
    assert (rig.port.motor_torque_nm, rig.port.brake_engaged) == (0.0, True)
    assert rig.sdo_read(0x603F) == 0x8A00
    assert rig.sdo_read(0x1001) == 0x11


def test_sync_silence_outside_operation_enabled_is_no_fault(rig: Rig) -> None:
    rig.boot()
    rig.nmt(NmtCommand.START)
    rig.cycle(SHUTDOWN)
    rig.run(200)
    assert rig.node.sm.state is DriveState.READY_TO_SWITCH_ON
    assert rig.frames_on(layout.COB_EMCY_BASE) == []


def test_fault_reset_on_rising_edge(enabled: Rig) -> None:
    rig = enabled
    rig.run(60)  # SYNC watchdog: fault
    assert rig.node.sm.state is DriveState.FAULT
    rig.frames()
    rig.cycle(0)
    assert rig.node.sm.state is DriveState.FAULT
    frames = rig.cycle(FAULT_RESET)
    assert rig.node.sm.state is DriveState.SWITCH_ON_DISABLED
    assert [decode_statusword(w) for w in rig.statuswords(frames)] == [DriveState.SWITCH_ON_DISABLED]
    (emcy,) = [f for f in frames if f.cob_id == 0x080 + NODE_ID]
    assert _emcy(emcy) == (0x0000, 0x00, bytes(5))  # CiA 301 'error reset or no error'
    assert rig.sdo_read(0x1001) == 0
    assert rig.sdo_read(0x603F) == 0x8A00  # 0x603F keeps the last error
    rig.cycle(SHUTDOWN)
    rig.settle(ENABLE, 200)
    assert rig.node.sm.state is DriveState.OPERATION_ENABLED
    assert rig.port.motor_torque_nm == settled(2.0)


def test_fault_reset_held_high_is_no_edge(enabled: Rig) -> None:
    rig = enabled
    rig.cycle(FAULT_RESET)  # outside fault: no command, but the level is high
    rig.node.inject_fault(EmcyCode.OVER_CURRENT)
    rig.run(1)
    assert rig.node.sm.state is DriveState.FAULT
    rig.cycle(FAULT_RESET)
    assert rig.node.sm.state is DriveState.FAULT
    rig.cycle(0)
    rig.cycle(FAULT_RESET)
    assert rig.node.sm.state is DriveState.SWITCH_ON_DISABLED


def test_leaving_nmt_operational_under_load_is_a_fault(enabled: Rig) -> None:
    rig = enabled
    rig.cycle(ENABLE, 500)
    rig.nmt(NmtCommand.ENTER_PRE_OPERATIONAL)
    (emcy,) = rig.frames_on(layout.COB_EMCY_BASE)
    assert _emcy(emcy)[0] == EmcyCode.CONTROL
    assert rig.node.sm.state is DriveState.FAULT
    assert (rig.port.motor_torque_nm, rig.port.brake_engaged) == (0.0, True)


@pytest.mark.parametrize(("code", "register"), [(EmcyCode.OVER_TEMPERATURE, 0x09), (EmcyCode.GENERIC, 0x01),
                                              (EmcyCode.HEARTBEAT_ERROR, 0x11)])
def test_inject_fault_sends_emcy_with_that_code(enabled: Rig, code: EmcyCode, register: int) -> None:
    rig = enabled
    rig.port.speed_rad_s = 8.0
    rig.cycle(ENABLE, 500)
    rig.node.inject_fault(code)
    (emcy,) = rig.frames_on(layout.COB_EMCY_BASE)
    assert _emcy(emcy) == (code, register, bytes(5))  # error register: generic + the code's class bit
    assert rig.node.fault_code is code
    rig.run(1)
    assert rig.node.sm.state is DriveState.FAULT_REACTION_ACTIVE  # still braking the wheel
    assert rig.port.motor_torque_nm < 0 and not rig.port.brake_engaged
    rig.port.speed_rad_s = 0.0
    rig.run(1)
    assert rig.node.sm.state is DriveState.FAULT
    assert (rig.port.motor_torque_nm, rig.port.brake_engaged) == (0.0, True)
    rig.node.inject_fault(EmcyCode.OVER_CURRENT)  # already in fault: no second EMCY
    rig.run(1)
    assert rig.frames_on(layout.COB_EMCY_BASE) == []
    assert rig.sdo_read(0x603F) == code


# -- the motor: torque lag, current, winding temperature, protections ---------------------------------
def test_torque_follows_the_demand_first_order(enabled: Rig) -> None:
    rig = enabled
    tau_ms = rig.spec.torque_time_constant_s * 1000
    assert tau_ms == 2.0
    torques = []
    rig.cycle(ENABLE, 1000)  # latched on this SYNC: the current loop starts now
    torques.append(rig.port.motor_torque_nm)
    for _ in range(9):
        rig.run(1)
        torques.append(rig.port.motor_torque_nm)
    # exact first-order response sampled at the 1 ms tick: 10 Nm (1 - e^(-t / tau)), t = 1..10 ms
    assert torques == pytest.approx([10.0 * (1 - math.exp(-(k + 1) / tau_ms)) for k in range(10)], rel=1e-12)
    assert torques[1] == pytest.approx(10.0 * 0.632, rel=1e-3)  # 63 % after one time constant
    # 0x6077 lags too (the SDO answer comes before the next tick's update)
    assert rig.sdo_read(0x6077, signed=True) == round(1000 * (1 - math.exp(-10 / tau_ms)))
    assert rig.node.current_a == pytest.approx(rig.port.motor_torque_nm / rig.spec.torque_constant_nm_a)
    rig.cycle(SWITCH_ON)  # power stage off: no current, no torque at once, brake in
    assert (rig.port.motor_torque_nm, rig.port.brake_engaged, rig.node.current_a) == (0.0, True, 0.0)


def test_winding_heats_by_i2r_and_cools_to_ambient(enabled: Rig) -> None:
    rig = enabled
    s = rig.spec
    assert rig.node.winding_temperature_c == 25.0
    for _ in range(200):  # one second at 8 Nm
        rig.cycle(ENABLE, 800)
        rig.run(4)
    current = 8.0 / s.torque_constant_nm_a
    assert rig.node.current_a == pytest.approx(current)
    decay = math.exp(-1.0 / s.thermal_time_constant_s)  # over one second
    rise_k = current**2 * s.winding_resistance_ohm * s.thermal_resistance_k_w * (1 - decay)
    assert rig.node.winding_temperature_c - 25.0 == pytest.approx(rise_k, rel=0.01)  # the torque lag: a few ms
    hot = rig.node.winding_temperature_c
    rig.cycle(SWITCH_ON)
    rig.run(1000)
    assert rig.node.winding_temperature_c - 25.0 == pytest.approx((hot - 25.0) * decay, rel=0.01)


def _thermal_rig(spec: DriveSpec) -> Rig:
    """A drive whose winding heats in seconds, not minutes, so a test can wait for it."""
    rig = Rig(dataclasses.replace(spec, thermal_time_constant_s=2.0))
    rig.enable()
    assert rig.sdo_write(0x6072, 0, spec.max_torque_permille, 2)[0] == 0x60
    return rig


def test_over_temperature_trips_after_the_analytic_time_and_resets_once_cooled(spec: DriveSpec) -> None:
    rig = _thermal_rig(spec)
    try:
        s = rig.spec
        current = s.max_torque_nm / s.torque_constant_nm_a  # a stalled wheel at full torque: 20 A
        steady_rise_k = current**2 * s.winding_resistance_ohm * s.thermal_resistance_k_w
        trip_rise_k = s.max_winding_temperature_c - 25.0
        expected_s = -s.thermal_time_constant_s * math.log(1 - trip_rise_k / steady_rise_k)
        t0 = rig.now_us
        emcy: list[Frame] = []
        while not emcy:
            assert rig.now_us - t0 < 2 * expected_s * 1e6
            rig.cycle(ENABLE, s.max_torque_permille)
            rig.run(4)
            emcy = rig.frames_on(layout.COB_EMCY_BASE)
        (frame,) = emcy
        assert (frame.t_us - t0) / 1e6 == pytest.approx(expected_s, rel=0.05)
        assert _emcy(frame) == (EmcyCode.OVER_TEMPERATURE, 0x09, bytes(5))  # generic + temperature
        assert rig.node.fault_code is EmcyCode.OVER_TEMPERATURE
        assert rig.node.sm.state is DriveState.FAULT  # the wheel stood still: the braking ramp is over at once
        assert (rig.port.motor_torque_nm, rig.port.brake_engaged) == (0.0, True)
        assert rig.sdo_read(0x603F) == EmcyCode.OVER_TEMPERATURE
        # still hot: a fault reset is refused, without an EMCY
        rig.cycle(0)
        rig.cycle(FAULT_RESET)
        assert rig.node.sm.state is DriveState.FAULT
        assert rig.frames_on(layout.COB_EMCY_BASE) == []
        # cooled below the trip temperature minus the hysteresis: the reset takes
        cool_s = s.thermal_time_constant_s * math.log(trip_rise_k / (trip_rise_k - TEMPERATURE_RESET_HYSTERESIS_K))
        rig.run(round(cool_s * 1000) + 20)
        assert rig.node.winding_temperature_c < s.max_winding_temperature_c - TEMPERATURE_RESET_HYSTERESIS_K
        rig.cycle(0)
        frames = rig.cycle(FAULT_RESET)
        assert rig.node.sm.state is DriveState.SWITCH_ON_DISABLED
        (ok,) = [f for f in frames if f.cob_id == layout.COB_EMCY_BASE + NODE_ID]
        assert _emcy(ok) == (0x0000, 0x00, bytes(5))
    finally:
        rig.close()


def test_inject_overtemperature_trips_at_once_and_cools_before_reset(enabled: Rig) -> None:
    rig = enabled
    rig.cycle(ENABLE, 100)
    rig.node.inject_overtemperature()
    assert rig.node.winding_temperature_c == rig.spec.max_winding_temperature_c + 5.0
    rig.run(1)
    (emcy,) = rig.frames_on(layout.COB_EMCY_BASE)
    assert _emcy(emcy)[0] == EmcyCode.OVER_TEMPERATURE
    rig.run(1)
    assert rig.node.sm.state is DriveState.FAULT
    rig.cycle(0)
    rig.cycle(FAULT_RESET)
    assert rig.node.sm.state is DriveState.FAULT  # 5 K above the trip: minutes of cooling ahead (tau 300 s)


def test_overcurrent_trips_after_its_trip_time_and_switches_off_at_once(enabled: Rig) -> None:
    rig = enabled
    s = rig.spec
    rig.port.speed_rad_s = 5.0  # turning: an over-current trip does not ramp, the bridge is off at once
    rig.settle(ENABLE, 500)
    t0 = rig.now_us
    rig.node.inject_overcurrent()  # a phase short: twice the peak current on top, for 50 ms
    frames = rig.cycle(ENABLE, 500)
    assert rig.node.current_a == pytest.approx(5.0 / s.torque_constant_nm_a + 2 * s.peak_current_a, rel=1e-3)
    for _ in range(2):
        rig.run(4)
        frames += rig.frames() + rig.cycle(ENABLE, 500)
    (emcy,) = [f for f in frames if f.cob_id == layout.COB_EMCY_BASE + NODE_ID]
    assert emcy.t_us - t0 == round(s.overcurrent_trip_time_s * 1e6)
    assert _emcy(emcy) == (EmcyCode.OVER_CURRENT, 0x03, bytes(5))  # generic + current
    assert rig.node.sm.state is DriveState.FAULT
    assert (rig.port.motor_torque_nm, rig.port.brake_engaged) == (0.0, True)
    assert [decode_statusword(w) for w in rig.statuswords(frames)][-1] is DriveState.FAULT
    rig.cycle(0)
    rig.cycle(FAULT_RESET)  # the short is still there
    assert rig.node.sm.state is DriveState.FAULT
    rig.run(50)
    rig.cycle(0)
    rig.cycle(FAULT_RESET)
    assert rig.node.sm.state is DriveState.SWITCH_ON_DISABLED


def test_overcurrent_shorter_than_the_trip_time_or_at_max_torque_does_not_trip(enabled: Rig) -> None:
    rig = enabled
    assert rig.sdo_write(0x6072, 0, rig.spec.max_torque_permille, 2)[0] == 0x60
    for _ in range(20):  # 100 ms at the torque limit: 20 A, under the 25 A peak
        rig.cycle(ENABLE, rig.spec.max_torque_permille)
        rig.run(4)
    assert rig.node.current_a == pytest.approx(rig.spec.max_torque_current_a, rel=1e-6)
    rig.node.inject_overcurrent(duration_us=round(rig.spec.overcurrent_trip_time_s * 1e6) - 1000)
    frames: list[Frame] = []
    for _ in range(10):
        frames += rig.cycle(ENABLE, rig.spec.max_torque_permille)
        rig.run(4)
        frames += rig.frames()
    assert [f for f in frames if f.cob_id == layout.COB_EMCY_BASE + NODE_ID] == []
    assert rig.node.sm.state is DriveState.OPERATION_ENABLED


def test_a_short_while_the_bridge_is_off_draws_nothing(enabled: Rig) -> None:
    rig = enabled
    rig.cycle(SWITCH_ON)
    rig.node.inject_overcurrent()
    rig.run(30)
    assert rig.node.current_a == 0.0
    assert rig.frames_on(layout.COB_EMCY_BASE) == []


# -- encoder dropout --------------------------------------------------------------------------------
def _spin(rig: Rig, speed_rad_s: float) -> None:
    """The wheel turns at a constant speed from now on (the port extrapolates its angle)."""
    rig.port.angle_rad = 0.0
    rig.port.speed_rad_s = speed_rad_s
    rig.port.state_time_us = rig.now_us


def _true_counts(rig: Rig) -> int:
    return math.floor(rig.port.angle_at(rig.now_us) * COUNTS / (2 * math.pi))


def test_encoder_dropout_freezes_tpdo1_and_loses_the_counts_it_missed(enabled: Rig) -> None:
    rig = enabled
    speed = FEEDBACK_LOSS_SPEED_RAD_S / 2  # too slow for the feedback monitor to notice
    _spin(rig, speed)
    samples: list[tuple[int, int]] = []
    true_at_sync: list[int] = []

    def cycles(n: int) -> None:
        for _ in range(n):
            samples.append(_tpdo1(rig.cycle(ENABLE, 200)))
            true_at_sync.append(_true_counts(rig))
            rig.run(4)

    cycles(4)
    rig.node.inject_encoder_dropout(30_000)
    frozen_from = _true_counts(rig)
    rig.run(1)  # the count freezes at the next tick
    assert rig.node.encoder_dropout_active
    cycles(5)
    during = samples[4:10]
    assert {p for p, _ in during[1:]} == {during[1][0]} and all(v == 0 for _, v in during[2:])
    assert abs(during[1][0] - frozen_from) <= 1
    cycles(8)
    assert not rig.node.encoder_dropout_active
    assert rig.node.sm.state is DriveState.OPERATION_ENABLED
    position, velocity = samples[-1]
    expected_velocity = speed * COUNTS / (2 * math.pi)
    assert abs(velocity - expected_velocity) <= 1.0 / 0.005 + 1
    missed = speed * 0.030 * COUNTS / (2 * math.pi)
    assert true_at_sync[-1] - position == pytest.approx(missed, abs=2)  # pulses lost for good
    assert rig.node.sm.state is DriveState.OPERATION_ENABLED
    assert rig.frames_on(layout.COB_EMCY_BASE) == []


def test_encoder_dropout_on_a_turning_motor_trips_the_feedback_monitor(enabled: Rig) -> None:
    rig = enabled
    _spin(rig, 5.0)
    rig.settle(ENABLE, 300)
    t0 = rig.now_us
    rig.node.inject_encoder_dropout(100_000)
    frames: list[Frame] = []
    for _ in range(6):
        frames += rig.cycle(ENABLE, 300)
        rig.run(4)
        frames += rig.frames()
    (emcy,) = [f for f in frames if f.cob_id == layout.COB_EMCY_BASE + NODE_ID]
    assert emcy.t_us - t0 == FEEDBACK_LOSS_US + 1000  # silent from the tick after the injection
    assert _emcy(emcy) == (EmcyCode.INCREMENTAL_SENSOR_1, 0x01, bytes(5))
    assert rig.node.sm.state is DriveState.FAULT  # no ramp without feedback: bridge off, brake in
    assert (rig.port.motor_torque_nm, rig.port.brake_engaged) == (0.0, True)
    rig.cycle(0)
    rig.cycle(FAULT_RESET)  # the encoder is still silent
    assert rig.node.sm.state is DriveState.FAULT
    rig.run(100)
    rig.cycle(0)
    rig.cycle(FAULT_RESET)
    assert rig.node.sm.state is DriveState.SWITCH_ON_DISABLED


def test_crash_silences_the_node_and_engages_the_brake(spec: DriveSpec) -> None:
    rig = Rig(spec)
    try:
        rig.enable()
        rig.sdo_write(0x1017, 0, 100, 2)
        rig.settle(ENABLE, 800)
        assert rig.port.motor_torque_nm == settled(8.0)
        rig.node.crash()
        assert (rig.port.motor_torque_nm, rig.port.brake_engaged) == (0.0, True)
        for _ in range(100):
            rig.cycle(ENABLE, 800)
        assert rig.frames() == []  # no heartbeat, no TPDO, no EMCY from the SYNC watchdog
        assert rig.sdo(struct.pack("<BHB", 0x40, 0x1000, 0) + bytes(4)) is None
        rig.nmt(NmtCommand.RESET_NODE)
        rig.run(200)
        assert rig.frames() == []
        rig.node.inject_fault(EmcyCode.OVER_CURRENT)
        assert rig.frames() == []
        assert (rig.port.motor_torque_nm, rig.port.brake_engaged) == (0.0, True)
    finally:
        rig.close()


def test_device_bus_counts_frames_nobody_listens_to(rig: Rig) -> None:
    rig.boot()
    received = rig.device.frames_received
    unhandled = rig.device.frames_unhandled
    rig.send(layout.COB_RPDO1_BASE + NODE_ID + 1, b"\x00" * 4)  # another drive's RPDO
    rig.send(0x123, b"")
    rig.master.send(can.Message(arbitration_id=0x600 + NODE_ID, is_extended_id=True, data=bytes(8)))
    rig.send(layout.COB_SDO_RX_BASE + NODE_ID, struct.pack("<BHB", 0x40, 0x1000, 0) + bytes(4))
    rig.run(1)
    assert rig.device.frames_received - received == 4
    assert rig.device.frames_unhandled - unhandled == 3
    assert len(rig.frames_on(layout.COB_SDO_TX_BASE)) == 1
