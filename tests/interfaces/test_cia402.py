"""CiA 402 encodings shared by master and drive: controlword commands and statusword states."""

from __future__ import annotations

import itertools

import pytest

from interfaces.can.cia402 import (
    CW_BIT_ENABLE_OPERATION,
    CW_BIT_ENABLE_VOLTAGE,
    CW_BIT_FAULT_RESET,
    CW_BIT_QUICK_STOP,
    CW_BIT_SWITCH_ON,
    MODE_CYCLIC_SYNC_TORQUE,
    SW_BIT_INTERNAL_LIMIT,
    SW_BIT_REMOTE,
    SW_BIT_VOLTAGE_ENABLED,
    SW_BIT_WARNING,
    Controlword,
    DriveState,
    decode_statusword,
    encode_statusword,
)

# CiA 402 statusword state bits (bit 6 switch on disabled, 5 quick stop, 3 fault, 2 operation enabled,
# 1 switched on, 0 ready to switch on), written out here from the standard's table, not from the module.
STANDARD_STATE_BITS = {
    DriveState.NOT_READY_TO_SWITCH_ON: 0b0000_0000,
    DriveState.SWITCH_ON_DISABLED: 0b0100_0000,
    DriveState.READY_TO_SWITCH_ON: 0b0010_0001,
    DriveState.SWITCHED_ON: 0b0010_0011,
    DriveState.OPERATION_ENABLED: 0b0010_0111,
    DriveState.QUICK_STOP_ACTIVE: 0b0000_0111,
    DriveState.FAULT_REACTION_ACTIVE: 0b0000_1111,
    DriveState.FAULT: 0b0000_1000,
}
STATE_MASK = 0b0110_1111


def test_controlword_commands_are_the_standard_values() -> None:
    assert Controlword.DISABLE_VOLTAGE == 0x0000
    assert Controlword.QUICK_STOP == 0x0002
    assert Controlword.SHUTDOWN == 0x0006
    assert Controlword.SWITCH_ON == 0x0007
    assert Controlword.ENABLE_OPERATION == 0x000F
    assert Controlword.FAULT_RESET == 0x0080
    assert (CW_BIT_SWITCH_ON, CW_BIT_ENABLE_VOLTAGE, CW_BIT_QUICK_STOP, CW_BIT_ENABLE_OPERATION,
            CW_BIT_FAULT_RESET) == (0x01, 0x02, 0x04, 0x08, 0x80)
    assert Controlword.SHUTDOWN == CW_BIT_ENABLE_VOLTAGE | CW_BIT_QUICK_STOP
    assert Controlword.SWITCH_ON == Controlword.SHUTDOWN | CW_BIT_SWITCH_ON
    assert Controlword.ENABLE_OPERATION == Controlword.SWITCH_ON | CW_BIT_ENABLE_OPERATION
    assert MODE_CYCLIC_SYNC_TORQUE == 10


def test_statusword_bits_are_the_standard_positions() -> None:
    assert (SW_BIT_VOLTAGE_ENABLED, SW_BIT_WARNING, SW_BIT_REMOTE, SW_BIT_INTERNAL_LIMIT) == (
        0x0010, 0x0080, 0x0200, 0x0800)


@pytest.mark.parametrize("state", list(DriveState))
def test_encode_sets_the_standard_state_bits(state: DriveState) -> None:
    word = encode_statusword(state)
    assert word & STATE_MASK == STANDARD_STATE_BITS[state]
    assert word & SW_BIT_REMOTE
    assert not word & (SW_BIT_WARNING | SW_BIT_INTERNAL_LIMIT)
    powered = state not in (DriveState.NOT_READY_TO_SWITCH_ON, DriveState.SWITCH_ON_DISABLED)
    assert bool(word & SW_BIT_VOLTAGE_ENABLED) == powered


@pytest.mark.parametrize(
    ("state", "voltage_enabled", "warning", "internal_limit"),
    [(s, v, w, lim) for s in DriveState for v, w, lim in itertools.product((False, True), repeat=3)],
)
def test_statusword_round_trip(state: DriveState, voltage_enabled: bool, warning: bool, internal_limit: bool) -> None:
    word = encode_statusword(state, voltage_enabled=voltage_enabled, warning=warning, internal_limit=internal_limit)
    assert decode_statusword(word) is state
    assert bool(word & SW_BIT_WARNING) == warning
    assert bool(word & SW_BIT_INTERNAL_LIMIT) == internal_limit
    if not voltage_enabled:
        assert not word & SW_BIT_VOLTAGE_ENABLED
    assert 0 <= word <= 0xFFFF


@pytest.mark.parametrize(
    ("statusword", "state"),
    [
        (0x1637, DriveState.OPERATION_ENABLED),  # target reached, remote, voltage, manufacturer bit 12
        (0x0250, DriveState.SWITCH_ON_DISABLED),  # remote + voltage present
        (0x0218, DriveState.FAULT),
        (0x0000, DriveState.NOT_READY_TO_SWITCH_ON),
        (0x0230, DriveState.NOT_READY_TO_SWITCH_ON),  # bit 5 is "don't care" there
        (0x0240, DriveState.SWITCH_ON_DISABLED),
        (0x0270, DriveState.SWITCH_ON_DISABLED),  # bit 5 set: still switch on disabled
        (0x0231, DriveState.READY_TO_SWITCH_ON),
        (0x8231, DriveState.READY_TO_SWITCH_ON),  # manufacturer-specific bit 15
        (0x0233, DriveState.SWITCHED_ON),
        (0x0237, DriveState.OPERATION_ENABLED),
        (0x0AB7, DriveState.OPERATION_ENABLED),  # warning + internal limit
        (0x0217, DriveState.QUICK_STOP_ACTIVE),
        (0x021F, DriveState.FAULT_REACTION_ACTIVE),
        (0x023F, DriveState.FAULT_REACTION_ACTIVE),  # bit 5 is "don't care" in fault reaction active
        (0x0238, DriveState.FAULT),
        (0x0208, DriveState.FAULT),
        (0x0298, DriveState.FAULT),
    ],
)
def test_decode_real_world_statuswords(statusword: int, state: DriveState) -> None:
    assert decode_statusword(statusword) is state


@pytest.mark.parametrize("statusword", [0x0001, 0x0003, 0x0041, 0x0048, 0x0061, 0x0027 | 0x0040, 0x0002, 0x0004])
def test_decode_rejects_words_that_match_no_state(statusword: int) -> None:
    with pytest.raises(ValueError, match=f"0x{statusword:04X}"):
        decode_statusword(statusword)


def test_decode_agrees_with_the_standard_table_for_every_low_byte() -> None:
    """Every value of the eight low bits: the module decodes exactly the patterns of the standard."""
    patterns = [  # (mask, value) straight from CiA 402 table 30
        (0b0100_1111, 0b0000_0000, DriveState.NOT_READY_TO_SWITCH_ON),
        (0b0100_1111, 0b0100_0000, DriveState.SWITCH_ON_DISABLED),
        (0b0110_1111, 0b0010_0001, DriveState.READY_TO_SWITCH_ON),
        (0b0110_1111, 0b0010_0011, DriveState.SWITCHED_ON),
        (0b0110_1111, 0b0010_0111, DriveState.OPERATION_ENABLED),
        (0b0110_1111, 0b0000_0111, DriveState.QUICK_STOP_ACTIVE),
        (0b0100_1111, 0b0000_1111, DriveState.FAULT_REACTION_ACTIVE),
        (0b0100_1111, 0b0000_1000, DriveState.FAULT),
    ]
    for low in range(256):
        matches = [state for mask, value, state in patterns if low & mask == value]
        assert len(matches) <= 1, f"0x{low:02X} is ambiguous: {matches}"
        word = 0x0200 | low
        if matches:
            assert decode_statusword(word) is matches[0]
        else:
            with pytest.raises(ValueError):
                decode_statusword(word)
