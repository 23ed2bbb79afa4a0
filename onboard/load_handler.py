"""The onboard side of the lift table: LIFT_STATUS in (freshness, loss accounting), LIFT_COMMAND out,
and one small state machine per pick or drop action that the order executor hands over.

pick: get the table down first (reset a resettable fault, lower an empty raised table), then raise;
FINISHED when the lift reports RAISED with a load detected, FAILED when it reports RAISED without one
("no load detected at <node>"), when it faults, when the action takes longer than `action_timeout_s`
or when LIFT_STATUS goes stale. drop: needs a raised table with a load; lower; FINISHED when LOWERED
without a load. One lift serves one action at a time: the others wait in order, and an action's
timeout counts from when it gets the lift.

While an action runs, a command goes out every call (the navigation group, 20 Hz): the lift's
watchdog (500 ms) stops the table when the onboard computer stops commanding it, e.g. because the
vehicle went to ESTOP or FAULT (the navigation group then stops stepping the executor). A cancelled
action is simply dropped, with the same effect; the next action resets the lift.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any

from interfaces import rates
from interfaces.can import layout
from interfaces.can.lift import RESETTABLE_FAULTS, LiftCommand, LiftFault, LiftState
from interfaces.vda5050 import actions
from onboard.order_executor import LOAD_ACTIONS, ActionOutcome

LOAD_ACTION_TIMEOUT_S = 10.0  # a full stroke takes 1.5 s
RESET_WAIT_MS = 300  # a lift still in FAULT this long after a RESET will not clear


@dataclass(frozen=True)
class LiftStatus:
    state: LiftState
    load_detected: bool
    load_mass_kg: float
    fault: LiftFault
    height_m: float
    received_us: int


class _Phase(Enum):
    START = "start"  # decide from the lift's state what comes first
    RESETTING = "resetting"
    CLEARING = "clearing"  # pick: lowering an empty table before raising it under the load
    RAISING = "raising"
    LOWERING = "lowering"


class LoadJob:
    """One pick or drop over the lift's reported states; `step` says what to send, or how it ended."""

    def __init__(self, action_id: str, action_type: str, node_id: str, started_us: int) -> None:
        if action_type not in LOAD_ACTIONS:
            raise ValueError(f"the lift does not do {action_type!r}")
        self.action_id = action_id
        self.action_type = action_type
        self.node_id = node_id
        self.started_us = started_us
        self.phase = _Phase.START
        self._reset_us = 0

    def _end(self, succeeded: bool, description: str) -> ActionOutcome:
        return ActionOutcome(self.action_id, succeeded, description)

    def step(self, status: LiftStatus | None, now_us: int, stale_timeout_us: int,
             action_timeout_us: int) -> LiftCommand | ActionOutcome:
        at = self.node_id
        if status is None or now_us - status.received_us > stale_timeout_us:
            if now_us - self.started_us > stale_timeout_us:
                return self._end(False, f"{self.action_type} at {at}: no LIFT_STATUS from the lift")
            return LiftCommand.KEEP_ALIVE  # it may just not have reported yet
        if now_us - self.started_us > action_timeout_us:
            return self._end(False, f"{self.action_type} at {at} timed out after {action_timeout_us / 1e6:g} s "
                             f"(lift {status.state.name})")
        if status.state is LiftState.FAULT:
            if self.phase is _Phase.START and status.fault in RESETTABLE_FAULTS:
                self.phase, self._reset_us = _Phase.RESETTING, now_us
                return LiftCommand.RESET
            if self.phase is _Phase.RESETTING and now_us - self._reset_us <= RESET_WAIT_MS * 1000:
                return LiftCommand.RESET
            return self._end(False, f"{self.action_type} at {at}: lift fault {status.fault.name.lower()}")
        if self.phase is _Phase.RESETTING:
            self.phase = _Phase.START
        if self.action_type == actions.PICK:
            return self._pick(status)
        return self._drop(status)

    def _pick(self, status: LiftStatus) -> LiftCommand | ActionOutcome:
        state = status.state
        if self.phase is _Phase.START:
            if state is LiftState.RAISED and status.load_detected:
                return self._end(False, f"pick at {self.node_id}: the lift already carries "
                                 f"{status.load_mass_kg:.1f} kg")
            self.phase = _Phase.RAISING if state is LiftState.LOWERED else _Phase.CLEARING
        if self.phase is _Phase.CLEARING:
            if state is not LiftState.LOWERED:
                return LiftCommand.LOWER
            self.phase = _Phase.RAISING
        if state is LiftState.RAISED:
            if status.load_detected:
                return self._end(True, f"picked {status.load_mass_kg:.1f} kg at {self.node_id}")
            return self._end(False, f"no load detected at {self.node_id}")
        return LiftCommand.RAISE

    def _drop(self, status: LiftStatus) -> LiftCommand | ActionOutcome:
        state = status.state
        if self.phase is _Phase.START:
            if state is LiftState.LOWERED or (state is LiftState.RAISED and not status.load_detected):
                return self._end(False, f"drop at {self.node_id}: no load on the lift")
            self.phase = _Phase.LOWERING
        if state is LiftState.LOWERED and not status.load_detected:
            return self._end(True, f"dropped at {self.node_id}")
        return LiftCommand.LOWER


class LoadHandler:
    """The executor's load device on a vehicle with a lift table (`order_executor.LoadDevice`)."""

    def __init__(self, send: Callable[[int, bytes], None],
                 stale_timeout_ms: int = rates.LIFT_STATUS_STALE_TIMEOUT_MS,
                 action_timeout_s: float = LOAD_ACTION_TIMEOUT_S) -> None:
        db = layout.sensor_database()
        self._command: Any = db.get_message_by_name(layout.LIFT_COMMAND_FRAME)
        self._status: Any = db.get_message_by_name(layout.LIFT_STATUS_FRAME)
        self._send = send
        self._stale_us = stale_timeout_ms * 1000
        self._action_timeout_us = round(action_timeout_s * 1e6)
        self.status: LiftStatus | None = None
        self.received = 0
        self.lost = 0  # gaps in the rolling counter
        self.repeated = 0  # frames repeating the previous counter: not a new sample
        self.malformed = 0
        self.commands_sent = 0
        self._last_counter: int | None = None
        self._command_counter = 0
        self._jobs: list[LoadJob] = []

    # -- LIFT_STATUS in ---------------------------------------------------------------------------
    def handle(self, cob_id: int, data: bytes, now_us: int) -> bool:
        if cob_id != self._status.frame_id:
            return False
        if len(data) != self._status.length:
            self.malformed += 1
            return True
        try:
            values = self._status.decode(data, decode_choices=False)
            state, fault = LiftState(int(values["state"])), LiftFault(int(values["fault_code"]))
        except Exception:  # cantools raises several types; an unknown enum value is a ValueError
            self.malformed += 1
            return True
        counter = int(values["counter"])
        if self._last_counter is not None:
            if counter == self._last_counter:
                self.repeated += 1
                return True
            self.lost += (counter - self._last_counter - 1) & 0xFF
        self._last_counter = counter
        self.received += 1
        self.status = LiftStatus(state, bool(values["load_detected"]), float(values["load_mass"]), fault,
                                 float(values["height"]), now_us)
        return True

    def fresh(self, now_us: int) -> bool:
        return self.status is not None and now_us - self.status.received_us <= self._stale_us

    def moving(self) -> bool:
        """The table was travelling when last heard from (a lift gone silent mid-travel still counts)."""
        return self.status is not None and self.status.state in (LiftState.RAISING, LiftState.LOWERING)

    def load_kg(self, now_us: int) -> float | None:
        """What the table carries by its load cell, None when unloaded or not heard from."""
        s = self.status
        return s.load_mass_kg if s is not None and self.fresh(now_us) and s.load_detected else None

    # -- actions from the executor ---------------------------------------------------------------
    def begin(self, action_id: str, action_type: str, node_id: str, now_us: int) -> None:
        job = LoadJob(action_id, action_type, node_id, now_us)
        self._jobs.append(job)

    def step(self, now_us: int) -> list[ActionOutcome]:
        """Advance the action that holds the lift and send its command; the actions that ended."""
        ended: list[ActionOutcome] = []
        while self._jobs:
            job = self._jobs[0]
            result = job.step(self.status, now_us, self._stale_us, self._action_timeout_us)
            if isinstance(result, ActionOutcome):
                ended.append(result)
                self._jobs.pop(0)
                if self._jobs:
                    self._jobs[0].started_us = now_us  # its time counts from when it gets the lift
                continue
            self._send_command(result)
            break
        return ended

    def cancel(self) -> None:
        self._jobs = []

    def _send_command(self, command: LiftCommand) -> None:
        data = self._command.encode({"command": int(command), "counter": self._command_counter})
        self._command_counter = (self._command_counter + 1) & 0xFF
        self._send(self._command.frame_id, data)
        self.commands_sent += 1
