"""Node ids, COB-IDs and PDO byte layouts of one AGV's CAN bus.

The PDO layouts are read from the mapping objects of `wheel_drive.eds` (0x1600, 0x1A00, 0x1A01),
so the EDS stays the one place where the mapping is written down.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import canopen
import cantools

from interfaces.vehicle import WHEEL_NAMES

EDS_PATH = Path(__file__).resolve().with_name("wheel_drive.eds")
DBC_PATH = Path(__file__).resolve().with_name("sensors.dbc")

# Drive node ids in wheel order FL, FR, RL, RR.
DRIVE_NODE_IDS: tuple[int, int, int, int] = (1, 2, 3, 4)
WHEEL_OF_NODE: dict[int, str] = dict(zip(DRIVE_NODE_IDS, WHEEL_NAMES, strict=True))

COB_NMT = 0x000
COB_SYNC = 0x080
COB_EMCY_BASE = 0x080
COB_TPDO1_BASE = 0x180
COB_RPDO1_BASE = 0x200
COB_TPDO2_BASE = 0x280
COB_SDO_TX_BASE = 0x580  # server -> client
COB_SDO_RX_BASE = 0x600  # client -> server
COB_HEARTBEAT_BASE = 0x700

# Names of the sensor frames in sensors.dbc.
IMU_FRAME = "IMU_DATA"
IMU_STATUS_GYRO_SATURATED = 0x01  # IMU_DATA.status bits (sensors.dbc)
IMU_STATUS_ACCEL_SATURATED = 0x02
BMS_FRAME = "BMS_STATUS"
ESTOP_FRAME = "ESTOP_STATUS"
SCANNER_FRAME = "SCANNER_SCAN"  # multiplexed: a header and the range frames of one scan
MARKER_FRAME = "MARKER_READING"
LIFT_COMMAND_FRAME = "LIFT_COMMAND"  # onboard -> lift table; the values of its enums: interfaces/can/lift.py
LIFT_STATUS_FRAME = "LIFT_STATUS"

# What SCANNER_SCAN's signal table cannot say (its CM_ comments say it in words): the packing of a scan,
# the reserved raw range codes and the status bits.
SCAN_RANGES_PER_FRAME = 4  # range_0..range_3 of frame_index i are beams 4 (i - 1) .. 4 (i - 1) + 3
SCAN_MAX_BEAMS = 15 * SCAN_RANGES_PER_FRAME  # frame_index 1..15
SCAN_RAW_TOO_NEAR = 0  # an echo at the window, or closer than the scanner can measure
SCAN_RAW_NO_RETURN = 16383  # nothing within range
SCAN_STATUS_CONTAMINATED = 0x01  # the window is dirty or covered
SCAN_STATUS_FAULT = 0x02  # the safety outputs (OSSD) are off: the scan must not be used


def node_of(cob_id: int) -> tuple[int, int]:
    """Split a CANopen COB-ID into (function code base, node id)."""
    return cob_id & 0x780, cob_id & 0x07F


@dataclass(frozen=True)
class PdoEntry:
    index: int
    subindex: int
    bits: int
    signed: bool
    name: str


@dataclass(frozen=True)
class PdoLayout:
    """One PDO: its COB-ID base (add the node id) and the little-endian packing of its objects."""

    name: str
    cob_base: int
    transmission_type: int
    event_timer_ms: int
    entries: tuple[PdoEntry, ...]
    packer: struct.Struct

    def pack(self, *values: int) -> bytes:
        return self.packer.pack(*values)

    def unpack(self, data: bytes | bytearray) -> tuple[int, ...]:
        return self.packer.unpack_from(data)


_STRUCT_CODES = {(8, True): "b", (8, False): "B", (16, True): "h", (16, False): "H", (32, True): "i", (32, False): "I"}
_SIGNED_TYPES = {canopen.objectdictionary.INTEGER8, canopen.objectdictionary.INTEGER16,
                 canopen.objectdictionary.INTEGER32}


@cache
def drive_object_dictionary(node_id: int = 0) -> Any:
    """The drive's object dictionary as the canopen library reads the EDS ($NODEID resolved)."""
    return canopen.import_od(str(EDS_PATH), node_id)


def _layout(name: str, comm_index: int, map_index: int) -> PdoLayout:
    od = drive_object_dictionary(0)
    comm = od[comm_index]
    mapping = od[map_index]
    entries: list[PdoEntry] = []
    for sub in range(1, int(mapping[0].default) + 1):
        word = int(mapping[sub].default)
        index, subindex, bits = word >> 16, (word >> 8) & 0xFF, word & 0xFF
        obj = od[index] if subindex == 0 and not hasattr(od[index], "subindices") else od[index][subindex]
        entries.append(PdoEntry(index, subindex, bits, obj.data_type in _SIGNED_TYPES, obj.name))
    fmt = "<" + "".join(_STRUCT_CODES[(e.bits, e.signed)] for e in entries)
    event_timer = int(comm[5].default) if 5 in comm.subindices else 0
    return PdoLayout(name, int(comm[1].default), int(comm[2].default), event_timer, tuple(entries), struct.Struct(fmt))


@cache
def rpdo1() -> PdoLayout:
    """controlword (0x6040, u16) + target torque (0x6071, i16, per mille of rated torque)."""
    return _layout("RPDO1", 0x1400, 0x1600)


@cache
def tpdo1() -> PdoLayout:
    """position actual (0x6064, i32, counts) + velocity actual (0x606C, i32, counts/s); on every SYNC."""
    return _layout("TPDO1", 0x1800, 0x1A00)


@cache
def tpdo2() -> PdoLayout:
    """statusword (0x6041, u16) + modes of operation display (0x6061, i8); on change + event timer."""
    return _layout("TPDO2", 0x1801, 0x1A01)


@cache
def sensor_database() -> Any:
    """The cantools database of the plain sensor frames."""
    return cantools.database.load_file(str(DBC_PATH))
