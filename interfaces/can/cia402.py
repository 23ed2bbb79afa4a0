"""CiA 402 (drives and motion control) encodings: controlword commands, statusword states, modes.

The device state machine itself lives in the drive firmware (firmware_sim); the master only encodes
commands and decodes states, through this module.
"""

from __future__ import annotations

from enum import Enum, IntEnum

MODE_CYCLIC_SYNC_TORQUE = 10  # 0x6060 value for cyclic synchronous torque mode (cst)


class Controlword(IntEnum):
    """Commands, as the low bits of 0x6040 (CiA 402 table 'device control commands')."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007  # also 'disable operation' from operation enabled
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080  # acts on the rising edge of bit 7


CW_BIT_SWITCH_ON = 0x0001
CW_BIT_ENABLE_VOLTAGE = 0x0002
CW_BIT_QUICK_STOP = 0x0004  # 0 = quick stop requested
CW_BIT_ENABLE_OPERATION = 0x0008
CW_BIT_FAULT_RESET = 0x0080


class DriveState(Enum):
    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


# (mask, value, state): the statusword patterns of CiA 402, checked in this order.
_STATUS_PATTERNS: tuple[tuple[int, int, DriveState], ...] = (
    (0x4F, 0x00, DriveState.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, DriveState.SWITCH_ON_DISABLED),
    (0x6F, 0x21, DriveState.READY_TO_SWITCH_ON),
    (0x6F, 0x23, DriveState.SWITCHED_ON),
    (0x6F, 0x27, DriveState.OPERATION_ENABLED),
    (0x6F, 0x07, DriveState.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, DriveState.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, DriveState.FAULT),
)

_STATE_BITS: dict[DriveState, int] = {
    DriveState.NOT_READY_TO_SWITCH_ON: 0x00,
    DriveState.SWITCH_ON_DISABLED: 0x40,
    DriveState.READY_TO_SWITCH_ON: 0x21,
    DriveState.SWITCHED_ON: 0x23,
    DriveState.OPERATION_ENABLED: 0x27,
    DriveState.QUICK_STOP_ACTIVE: 0x07,
    DriveState.FAULT_REACTION_ACTIVE: 0x0F,
    DriveState.FAULT: 0x08,
}

SW_BIT_VOLTAGE_ENABLED = 0x0010
SW_BIT_WARNING = 0x0080
SW_BIT_REMOTE = 0x0200
SW_BIT_TARGET_REACHED = 0x0400
SW_BIT_INTERNAL_LIMIT = 0x0800


def decode_statusword(statusword: int) -> DriveState:
    for mask, value, state in _STATUS_PATTERNS:
        if statusword & mask == value:
            return state
    raise ValueError(f"statusword 0x{statusword:04X} matches no CiA 402 state")


def encode_statusword(state: DriveState, *, voltage_enabled: bool = True, warning: bool = False,
                      internal_limit: bool = False) -> int:
    word = _STATE_BITS[state] | SW_BIT_REMOTE
    if voltage_enabled and state not in (DriveState.NOT_READY_TO_SWITCH_ON, DriveState.SWITCH_ON_DISABLED):
        word |= SW_BIT_VOLTAGE_ENABLED
    if warning:
        word |= SW_BIT_WARNING
    if internal_limit:
        word |= SW_BIT_INTERNAL_LIMIT
    return word
