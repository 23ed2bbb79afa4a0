"""The CiA 402 device control state machine of a drive (transitions 0-16 of the standard)."""

from __future__ import annotations

from interfaces.can.cia402 import CW_BIT_FAULT_RESET, DriveState


def _is_shutdown(cw: int) -> bool:
    return cw & 0x87 == 0x06


def _is_switch_on(cw: int) -> bool:  # also 'disable operation'
    return cw & 0x8F == 0x07


def _is_enable_operation(cw: int) -> bool:
    return cw & 0x8F == 0x0F


def _is_disable_voltage(cw: int) -> bool:
    return cw & 0x82 == 0x00


def _is_quick_stop(cw: int) -> bool:
    return cw & 0x86 == 0x02


class Cia402StateMachine:
    def __init__(self) -> None:
        self.state = DriveState.NOT_READY_TO_SWITCH_ON
        self._last_controlword = 0

    def initialised(self) -> None:
        """Transition 1: self-test done."""
        if self.state is DriveState.NOT_READY_TO_SWITCH_ON:
            self.state = DriveState.SWITCH_ON_DISABLED

    def fault(self) -> None:
        """Transition 13: any state to fault reaction active."""
        if self.state not in (DriveState.FAULT_REACTION_ACTIVE, DriveState.FAULT):
            self.state = DriveState.FAULT_REACTION_ACTIVE

    def reaction_done(self) -> None:
        """Transition 14 (fault reaction finished) or 12 (quick stop finished, option code 2)."""
        if self.state is DriveState.FAULT_REACTION_ACTIVE:
            self.state = DriveState.FAULT
        elif self.state is DriveState.QUICK_STOP_ACTIVE:
            self.state = DriveState.SWITCH_ON_DISABLED

    def on_controlword(self, cw: int) -> None:
        rising_reset = bool(cw & CW_BIT_FAULT_RESET) and not self._last_controlword & CW_BIT_FAULT_RESET
        self._last_controlword = cw
        s = self.state
        if s is DriveState.FAULT:
            if rising_reset:
                self.state = DriveState.SWITCH_ON_DISABLED  # 15
            return
        if cw & CW_BIT_FAULT_RESET:
            return  # bit 7 set outside fault: no device command is decoded
        if s is DriveState.SWITCH_ON_DISABLED:
            if _is_shutdown(cw):
                self.state = DriveState.READY_TO_SWITCH_ON  # 2
        elif s is DriveState.READY_TO_SWITCH_ON:
            if _is_disable_voltage(cw) or _is_quick_stop(cw):
                self.state = DriveState.SWITCH_ON_DISABLED  # 7
            elif _is_switch_on(cw):
                self.state = DriveState.SWITCHED_ON  # 3
            elif _is_enable_operation(cw):
                self.state = DriveState.OPERATION_ENABLED  # 3 + 4
        elif s is DriveState.SWITCHED_ON:
            if _is_disable_voltage(cw) or _is_quick_stop(cw):
                self.state = DriveState.SWITCH_ON_DISABLED  # 10
            elif _is_shutdown(cw):
                self.state = DriveState.READY_TO_SWITCH_ON  # 6
            elif _is_enable_operation(cw):
                self.state = DriveState.OPERATION_ENABLED  # 4
        elif s is DriveState.OPERATION_ENABLED:
            if _is_disable_voltage(cw):
                self.state = DriveState.SWITCH_ON_DISABLED  # 9
            elif _is_quick_stop(cw):
                self.state = DriveState.QUICK_STOP_ACTIVE  # 11
            elif _is_shutdown(cw):
                self.state = DriveState.READY_TO_SWITCH_ON  # 8
            elif _is_switch_on(cw):
                self.state = DriveState.SWITCHED_ON  # 5
        elif s is DriveState.QUICK_STOP_ACTIVE and _is_disable_voltage(cw):
            self.state = DriveState.SWITCH_ON_DISABLED  # 12
