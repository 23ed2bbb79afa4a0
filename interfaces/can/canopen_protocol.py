"""CiA 301 protocol constants that both the master (onboard) and the slaves (firmware_sim) implement."""

from __future__ import annotations

from enum import IntEnum


class NmtCommand(IntEnum):
    """NMT command specifiers (byte 0 of COB-ID 0x000; byte 1 is the node id, 0 = all)."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(IntEnum):
    """States as carried in a heartbeat (byte 0 of COB-ID 0x700 + id)."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


# SDO command specifiers (upper 3 bits of byte 0), expedited transfers only: every object this
# project configures fits in four bytes.
SDO_CCS_DOWNLOAD_INITIATE = 1  # client -> server: write
SDO_CCS_UPLOAD_INITIATE = 2  # client -> server: read
SDO_SCS_UPLOAD_RESPONSE = 2  # server -> client: data
SDO_SCS_DOWNLOAD_RESPONSE = 3  # server -> client: write acknowledged
SDO_CS_ABORT = 4

SDO_EXPEDITED = 0x02
SDO_SIZE_INDICATED = 0x01


class SdoAbortCode(IntEnum):
    """The abort codes this project's nodes send (CiA 301 table 22)."""

    COMMAND_SPECIFIER_INVALID = 0x05040001
    UNSUPPORTED_ACCESS = 0x06010000
    WRITE_ONLY = 0x06010001
    READ_ONLY = 0x06010002
    OBJECT_DOES_NOT_EXIST = 0x06020000
    LENGTH_MISMATCH = 0x06070010
    SUBINDEX_DOES_NOT_EXIST = 0x06090011
    VALUE_RANGE_EXCEEDED = 0x06090030
    GENERAL_ERROR = 0x08000000
    DEVICE_STATE = 0x08000022


class EmcyCode(IntEnum):
    """Emergency error codes (CiA 301 / CiA 402) sent by the drives."""

    NO_ERROR = 0x0000
    GENERIC = 0x1000  # generic error: an internal fault without a more specific code
    OVER_CURRENT = 0x2310  # continuous over-current on the output (motor) side
    OVER_TEMPERATURE = 0x4310  # excess temperature of the drive (the motor winding)
    INCREMENTAL_SENSOR_1 = 0x7305  # CiA 402: position feedback (incremental encoder 1) lost
    HEARTBEAT_ERROR = 0x8130
    CONTROL = 0x8A00
