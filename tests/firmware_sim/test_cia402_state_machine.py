"""The drive's CiA 402 device control state machine, as a pure object (no bus, no clock).

Transitions are numbered as in CiA 402 (IEC 61800-7-201) figure 'state machine of the drive'. The
drive supports quick stop option code 2 (0x605A): the quick stop ends in switch on disabled, so
transition 16 (quick stop active -> operation enabled) does not exist.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest

from firmware_sim.cia402_state_machine import Cia402StateMachine
from interfaces.can.cia402 import Controlword, DriveState

S = DriveState
SHUTDOWN = int(Controlword.SHUTDOWN)
SWITCH_ON = int(Controlword.SWITCH_ON)
ENABLE = int(Controlword.ENABLE_OPERATION)
DISABLE_OPERATION = int(Controlword.SWITCH_ON)
QUICK_STOP = int(Controlword.QUICK_STOP)
DISABLE_VOLTAGE = int(Controlword.DISABLE_VOLTAGE)
FAULT_RESET = int(Controlword.FAULT_RESET)


def _machine_in(state: DriveState) -> Cia402StateMachine:
    """A state machine brought into `state` through the standard's own transitions."""
    sm = Cia402StateMachine()
    if state is S.NOT_READY_TO_SWITCH_ON:
        return sm
    sm.initialised()
    paths: dict[DriveState, list[int | str]] = {
        S.SWITCH_ON_DISABLED: [],
        S.READY_TO_SWITCH_ON: [SHUTDOWN],
        S.SWITCHED_ON: [SHUTDOWN, SWITCH_ON],
        S.OPERATION_ENABLED: [SHUTDOWN, SWITCH_ON, ENABLE],
        S.QUICK_STOP_ACTIVE: [SHUTDOWN, SWITCH_ON, ENABLE, QUICK_STOP],
        S.FAULT_REACTION_ACTIVE: [SHUTDOWN, SWITCH_ON, ENABLE, "fault"],
        S.FAULT: [SHUTDOWN, SWITCH_ON, ENABLE, "fault", "done", DISABLE_VOLTAGE],
    }
    for step in paths[state]:
        if step == "fault":
            sm.fault()
        elif step == "done":
            sm.reaction_done()
        else:
            assert isinstance(step, int)
            sm.on_controlword(step)
    assert sm.state is state
    return sm


@pytest.fixture
def machine_in() -> Callable[[DriveState], Cia402StateMachine]:
    return _machine_in


def test_powers_up_not_ready_and_transition_1_after_self_test() -> None:
    sm = Cia402StateMachine()
    assert sm.state is S.NOT_READY_TO_SWITCH_ON
    sm.initialised()  # transition 1
    assert sm.state is S.SWITCH_ON_DISABLED
    sm.initialised()  # only from not ready to switch on
    assert sm.state is S.SWITCH_ON_DISABLED


@pytest.mark.parametrize("cw", [SHUTDOWN, SWITCH_ON, ENABLE, QUICK_STOP, DISABLE_VOLTAGE, FAULT_RESET])
def test_not_ready_to_switch_on_ignores_every_command(cw: int) -> None:
    sm = Cia402StateMachine()
    sm.on_controlword(0)
    sm.on_controlword(cw)
    assert sm.state is S.NOT_READY_TO_SWITCH_ON


@pytest.mark.parametrize(
    ("number", "start", "cw", "end"),
    [
        (2, S.SWITCH_ON_DISABLED, SHUTDOWN, S.READY_TO_SWITCH_ON),
        (3, S.READY_TO_SWITCH_ON, SWITCH_ON, S.SWITCHED_ON),
        ("3+4", S.READY_TO_SWITCH_ON, ENABLE, S.OPERATION_ENABLED),  # switch on + enable operation
        (4, S.SWITCHED_ON, ENABLE, S.OPERATION_ENABLED),
        (5, S.OPERATION_ENABLED, DISABLE_OPERATION, S.SWITCHED_ON),
        (6, S.SWITCHED_ON, SHUTDOWN, S.READY_TO_SWITCH_ON),
        ("7 disable voltage", S.READY_TO_SWITCH_ON, DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
        ("7 quick stop", S.READY_TO_SWITCH_ON, QUICK_STOP, S.SWITCH_ON_DISABLED),
        (8, S.OPERATION_ENABLED, SHUTDOWN, S.READY_TO_SWITCH_ON),
        (9, S.OPERATION_ENABLED, DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
        ("10 disable voltage", S.SWITCHED_ON, DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
        ("10 quick stop", S.SWITCHED_ON, QUICK_STOP, S.SWITCH_ON_DISABLED),
        (11, S.OPERATION_ENABLED, QUICK_STOP, S.QUICK_STOP_ACTIVE),
        ("12 disable voltage", S.QUICK_STOP_ACTIVE, DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    ],
    ids=str,
)
def test_numbered_transition(machine_in: Callable[[DriveState], Cia402StateMachine], number: object,
                             start: DriveState, cw: int, end: DriveState) -> None:
    sm = machine_in(start)
    sm.on_controlword(cw)
    assert sm.state is end, f"transition {number}"


def test_transition_12_quick_stop_completion_ends_in_switch_on_disabled(
        machine_in: Callable[[DriveState], Cia402StateMachine]) -> None:
    sm = machine_in(S.QUICK_STOP_ACTIVE)
    sm.on_controlword(QUICK_STOP)  # the master keeps requesting the quick stop: nothing changes
    assert sm.state is S.QUICK_STOP_ACTIVE
    sm.reaction_done()
    assert sm.state is S.SWITCH_ON_DISABLED
    sm.reaction_done()  # no further effect
    assert sm.state is S.SWITCH_ON_DISABLED


def test_transition_16_is_not_supported_with_quick_stop_option_code_2(
        machine_in: Callable[[DriveState], Cia402StateMachine]) -> None:
    sm = machine_in(S.QUICK_STOP_ACTIVE)
    sm.on_controlword(ENABLE)
    assert sm.state is S.QUICK_STOP_ACTIVE


@pytest.mark.parametrize("start", [s for s in DriveState if s not in (S.FAULT_REACTION_ACTIVE, S.FAULT)])
def test_transition_13_fault_from_any_state(machine_in: Callable[[DriveState], Cia402StateMachine],
                                            start: DriveState) -> None:
    sm = machine_in(start)
    sm.fault()
    assert sm.state is S.FAULT_REACTION_ACTIVE
    sm.reaction_done()  # 14
    assert sm.state is S.FAULT


def test_fault_while_in_fault_reaction_or_fault_changes_nothing(
        machine_in: Callable[[DriveState], Cia402StateMachine]) -> None:
    sm = machine_in(S.FAULT_REACTION_ACTIVE)
    sm.fault()
    assert sm.state is S.FAULT_REACTION_ACTIVE
    sm = machine_in(S.FAULT)
    sm.fault()
    assert sm.state is S.FAULT


@pytest.mark.parametrize("cw", [SHUTDOWN, SWITCH_ON, ENABLE, QUICK_STOP, DISABLE_VOLTAGE, FAULT_RESET])
def test_fault_reaction_active_ignores_commands_including_fault_reset(
        machine_in: Callable[[DriveState], Cia402StateMachine], cw: int) -> None:
    sm = machine_in(S.FAULT_REACTION_ACTIVE)
    sm.on_controlword(cw)
    assert sm.state is S.FAULT_REACTION_ACTIVE


def test_transition_15_fault_reset_on_rising_edge_only(machine_in: Callable[[DriveState], Cia402StateMachine]) -> None:
    sm = machine_in(S.FAULT)
    sm.on_controlword(0x0000)
    assert sm.state is S.FAULT
    sm.on_controlword(FAULT_RESET)  # rising edge of bit 7
    assert sm.state is S.SWITCH_ON_DISABLED


def test_fault_reset_held_high_does_not_reset_again_or_act_as_a_command(
        machine_in: Callable[[DriveState], Cia402StateMachine]) -> None:
    sm = machine_in(S.FAULT)
    sm.on_controlword(FAULT_RESET | SHUTDOWN)  # edge: reset; the shutdown bits are not a command yet
    assert sm.state is S.SWITCH_ON_DISABLED
    sm.on_controlword(FAULT_RESET | SHUTDOWN)  # bit 7 still set: no command is decoded
    assert sm.state is S.SWITCH_ON_DISABLED
    sm.on_controlword(SHUTDOWN)
    assert sm.state is S.READY_TO_SWITCH_ON


def test_fault_reset_level_held_from_before_the_fault_is_no_edge(
        machine_in: Callable[[DriveState], Cia402StateMachine]) -> None:
    sm = machine_in(S.SWITCH_ON_DISABLED)
    sm.on_controlword(FAULT_RESET)  # outside fault: ignored, but the level is remembered
    assert sm.state is S.SWITCH_ON_DISABLED
    sm.fault()
    sm.reaction_done()
    assert sm.state is S.FAULT
    sm.on_controlword(FAULT_RESET)  # still high: no rising edge
    assert sm.state is S.FAULT
    sm.on_controlword(0)
    sm.on_controlword(FAULT_RESET)
    assert sm.state is S.SWITCH_ON_DISABLED


def test_edge_seen_during_fault_reaction_is_consumed(machine_in: Callable[[DriveState], Cia402StateMachine]) -> None:
    sm = machine_in(S.FAULT_REACTION_ACTIVE)
    sm.on_controlword(FAULT_RESET)
    sm.reaction_done()
    assert sm.state is S.FAULT
    sm.on_controlword(FAULT_RESET)  # held: the edge happened before the drive was in fault
    assert sm.state is S.FAULT
    sm.on_controlword(ENABLE)  # bit 7 low: still in fault, commands do nothing
    assert sm.state is S.FAULT
    sm.on_controlword(ENABLE | FAULT_RESET)
    assert sm.state is S.SWITCH_ON_DISABLED


@pytest.mark.parametrize("cw", [SHUTDOWN, SWITCH_ON, ENABLE, QUICK_STOP, DISABLE_VOLTAGE])
def test_fault_ignores_device_commands(machine_in: Callable[[DriveState], Cia402StateMachine], cw: int) -> None:
    sm = machine_in(S.FAULT)
    sm.on_controlword(cw)
    assert sm.state is S.FAULT


def test_reaction_done_outside_quick_stop_and_fault_reaction_does_nothing(
        machine_in: Callable[[DriveState], Cia402StateMachine]) -> None:
    for state in (S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED, S.FAULT):
        sm = machine_in(state)
        sm.reaction_done()
        assert sm.state is state


@pytest.mark.parametrize(
    ("start", "cw", "end"),
    [
        (S.SWITCH_ON_DISABLED, 0x000E, S.READY_TO_SWITCH_ON),  # shutdown: bit 3 is "don't care"
        (S.SWITCH_ON_DISABLED, 0x0176, S.READY_TO_SWITCH_ON),  # halt and mode-specific bits ignored
        (S.READY_TO_SWITCH_ON, 0x010F, S.OPERATION_ENABLED),
        (S.OPERATION_ENABLED, 0x000D, S.SWITCH_ON_DISABLED),  # disable voltage: bit 1 low, rest don't care
        (S.OPERATION_ENABLED, 0x0001, S.SWITCH_ON_DISABLED),
        (S.OPERATION_ENABLED, 0x000B, S.QUICK_STOP_ACTIVE),  # quick stop: bit 2 low, bit 1 high
        (S.OPERATION_ENABLED, 0x0003, S.QUICK_STOP_ACTIVE),
        (S.SWITCHED_ON, 0x000B, S.SWITCH_ON_DISABLED),
        (S.OPERATION_ENABLED, 0x000E, S.READY_TO_SWITCH_ON),
    ],
)
def test_dont_care_bits_are_ignored(machine_in: Callable[[DriveState], Cia402StateMachine], start: DriveState,
                                    cw: int, end: DriveState) -> None:
    sm = machine_in(start)
    sm.on_controlword(cw)
    assert sm.state is end


# -- an independent reference: CiA 402 table 'device control commands', read bit by bit ------------
def _reference_command(cw: int) -> str | None:
    b = [bool(cw >> i & 1) for i in range(8)]
    if b[7]:
        return None  # fault reset (on an edge) or nothing
    if not b[1]:
        return "disable voltage"
    if not b[2]:
        return "quick stop"
    if not b[0]:
        return "shutdown"
    return "enable operation" if b[3] else "switch on"


_REFERENCE_TABLE: dict[tuple[DriveState, str], DriveState] = {
    (S.SWITCH_ON_DISABLED, "shutdown"): S.READY_TO_SWITCH_ON,  # 2
    (S.READY_TO_SWITCH_ON, "switch on"): S.SWITCHED_ON,  # 3
    (S.READY_TO_SWITCH_ON, "enable operation"): S.OPERATION_ENABLED,  # 3 + 4
    (S.READY_TO_SWITCH_ON, "disable voltage"): S.SWITCH_ON_DISABLED,  # 7
    (S.READY_TO_SWITCH_ON, "quick stop"): S.SWITCH_ON_DISABLED,  # 7
    (S.SWITCHED_ON, "enable operation"): S.OPERATION_ENABLED,  # 4
    (S.SWITCHED_ON, "shutdown"): S.READY_TO_SWITCH_ON,  # 6
    (S.SWITCHED_ON, "disable voltage"): S.SWITCH_ON_DISABLED,  # 10
    (S.SWITCHED_ON, "quick stop"): S.SWITCH_ON_DISABLED,  # 10
    (S.OPERATION_ENABLED, "switch on"): S.SWITCHED_ON,  # 5 (disable operation)
    (S.OPERATION_ENABLED, "shutdown"): S.READY_TO_SWITCH_ON,  # 8
    (S.OPERATION_ENABLED, "disable voltage"): S.SWITCH_ON_DISABLED,  # 9
    (S.OPERATION_ENABLED, "quick stop"): S.QUICK_STOP_ACTIVE,  # 11
    (S.QUICK_STOP_ACTIVE, "disable voltage"): S.SWITCH_ON_DISABLED,  # 12
}


@pytest.mark.parametrize("start", list(DriveState))
def test_every_controlword_low_byte_against_the_standard_table(start: DriveState) -> None:
    """All 256 low-byte controlwords from every state: valid commands move as the standard says,
    every other command is ignored."""
    for cw in range(256):
        sm = _machine_in(start)  # the last controlword on its path has bit 7 low
        sm.on_controlword(cw)
        command = _reference_command(cw)
        if start is S.FAULT:
            expected = S.SWITCH_ON_DISABLED if cw & 0x80 else S.FAULT  # 15 on the edge only
        elif command is None:
            expected = start
        else:
            expected = _REFERENCE_TABLE.get((start, command), start)
        assert sm.state is expected, f"{start.value} + 0x{cw:02X} ({command})"
