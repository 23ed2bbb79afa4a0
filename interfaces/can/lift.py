"""The lift table's CAN vocabulary: the values of LIFT_COMMAND.command, LIFT_STATUS.state and
LIFT_STATUS.fault_code.

sensors.dbc names them in its VAL_ tables; both sides (the lift firmware, the onboard load handler)
use these enums, and a test holds them equal to the DBC's tables.
"""

from __future__ import annotations

from enum import IntEnum


class LiftCommand(IntEnum):
    KEEP_ALIVE = 0  # no change; keeps a moving lift's command watchdog fed
    RAISE = 1
    LOWER = 2
    RESET = 3  # clears a resettable fault


class LiftState(IntEnum):
    LOWERED = 0
    RAISING = 1
    RAISED = 2
    LOWERING = 3
    FAULT = 4


class LiftFault(IntEnum):
    NONE = 0
    COMMAND_TIMEOUT = 1  # no fresh LIFT_COMMAND while moving: the lift stopped where it was
    OVERLOAD = 2  # the load under the table weighs more than the lift may carry: it stays on the floor
    INTERNAL = 3  # a motor or sensor fault of the lift itself: needs service, RESET does not clear it


RESETTABLE_FAULTS = frozenset({LiftFault.COMMAND_TIMEOUT, LiftFault.OVERLOAD})
