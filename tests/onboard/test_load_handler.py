"""The onboard load handler: LIFT_STATUS decoding and freshness, LIFT_COMMAND out, and the pick / drop
state machines against the lift's reported states."""

from __future__ import annotations

from typing import Any

import pytest

from interfaces.can import layout
from interfaces.can.lift import LiftCommand, LiftFault, LiftState
from interfaces.vda5050 import actions
from onboard.load_handler import LOAD_ACTION_TIMEOUT_S, RESET_WAIT_MS, LoadHandler, LoadJob
from onboard.order_executor import ActionOutcome

DB = layout.sensor_database()
STATUS: Any = DB.get_message_by_name(layout.LIFT_STATUS_FRAME)
COMMAND: Any = DB.get_message_by_name(layout.LIFT_COMMAND_FRAME)
T0 = 5_000_000


class Lift:
    """The lift's side of the bus, as seen by the handler: status frames in, command frames out."""

    def __init__(self) -> None:
        self.sent: list[tuple[int, bytes]] = []
        self.handler = LoadHandler(lambda cob_id, data: self.sent.append((cob_id, data)))
        self.counter = 0
        self.now_us = T0

    def report(self, state: LiftState, load_kg: float = 0.0, fault: LiftFault = LiftFault.NONE) -> None:
        data = STATUS.encode({"state": int(state), "load_detected": int(load_kg >= 2.0), "fault_code": int(fault),
                              "height": 0.06 if state is LiftState.RAISED else 0.0, "load_mass": load_kg,
                              "counter": self.counter})
        self.counter = (self.counter + 1) & 0xFF
        assert self.handler.handle(STATUS.frame_id, data, self.now_us)

    def step(self, ms: int = 50) -> list[ActionOutcome]:
        self.now_us += ms * 1000
        return self.handler.step(self.now_us)

    def commands(self) -> list[LiftCommand]:
        out = [LiftCommand(int(COMMAND.decode(d, decode_choices=False)["command"]))
               for cob_id, d in self.sent if cob_id == COMMAND.frame_id]
        self.sent.clear()
        return out


@pytest.fixture
def lift() -> Lift:
    return Lift()


# -- LIFT_STATUS in ------------------------------------------------------------------------------------
def test_status_frames_are_decoded_and_other_frames_left_alone(lift: Lift) -> None:
    h = lift.handler
    assert not h.handle(0x100, bytes(8), T0)  # the IMU's
    assert h.status is None and not h.fresh(T0) and h.load_kg(T0) is None
    lift.report(LiftState.RAISED, 40.5)
    assert h.status is not None
    assert (h.status.state, h.status.load_detected, h.status.load_mass_kg) == (LiftState.RAISED, True, 40.5)
    assert h.fresh(T0) and h.load_kg(T0) == 40.5
    assert not h.fresh(T0 + 251_000) and h.load_kg(T0 + 251_000) is None


def test_lost_repeated_and_malformed_status_frames_are_counted(lift: Lift) -> None:
    h = lift.handler
    lift.report(LiftState.LOWERED)
    lift.counter = 4
    lift.report(LiftState.LOWERED)
    assert h.lost == 3
    lift.counter = 4
    lift.report(LiftState.RAISING)
    assert h.repeated == 1 and h.status is not None and h.status.state is LiftState.LOWERED
    assert h.handle(STATUS.frame_id, bytes(3), T0)
    assert h.handle(STATUS.frame_id, bytes([0x0F, 0, 0, 0, 0, 0, 0, 9]), T0)  # state 15 does not exist
    assert h.malformed == 2 and h.received == 2


def test_moving_is_the_last_reported_state(lift: Lift) -> None:
    assert not lift.handler.moving()
    lift.report(LiftState.RAISING)
    assert lift.handler.moving()
    lift.report(LiftState.RAISED)
    assert not lift.handler.moving()


# -- pick ---------------------------------------------------------------------------------------------
def test_pick_raises_and_finishes_on_raised_with_a_load(lift: Lift) -> None:
    lift.report(LiftState.LOWERED)
    lift.handler.begin("p1", actions.PICK, "A2", T0)
    assert lift.step() == [] and lift.commands() == [LiftCommand.RAISE]
    lift.report(LiftState.RAISING)
    assert lift.step() == [] and lift.commands() == [LiftCommand.RAISE]
    lift.report(LiftState.RAISED, 40.0)
    assert lift.step() == [ActionOutcome("p1", True, "picked 40.0 kg at A2")]
    assert lift.commands() == []
    assert lift.step() == [] and lift.commands() == []  # nothing left to command


def test_pick_without_a_load_fails_with_the_node(lift: Lift) -> None:
    lift.report(LiftState.LOWERED)
    lift.handler.begin("p1", actions.PICK, "A2", T0)
    lift.step()
    lift.report(LiftState.RAISED)
    assert lift.step() == [ActionOutcome("p1", False, "no load detected at A2")]


def test_pick_on_a_raised_empty_table_lowers_it_first(lift: Lift) -> None:
    lift.report(LiftState.RAISED)
    lift.handler.begin("p1", actions.PICK, "A2", T0)
    assert lift.step() == [] and lift.commands() == [LiftCommand.LOWER]
    lift.report(LiftState.LOWERING)
    lift.step()
    lift.report(LiftState.LOWERED)
    lift.step()
    lift.report(LiftState.RAISED)  # still the empty table? no: raised again from the floor, under nothing
    assert lift.commands() == [LiftCommand.LOWER, LiftCommand.RAISE]
    assert lift.step() == [ActionOutcome("p1", False, "no load detected at A2")]


def test_pick_with_a_load_already_on_the_lift_fails(lift: Lift) -> None:
    lift.report(LiftState.RAISED, 40.0)
    lift.handler.begin("p1", actions.PICK, "A2", T0)
    assert lift.step() == [ActionOutcome("p1", False, "pick at A2: the lift already carries 40.0 kg")]


def test_a_resettable_fault_at_the_start_is_reset_then_the_pick_goes_on(lift: Lift) -> None:
    lift.report(LiftState.FAULT, fault=LiftFault.COMMAND_TIMEOUT)
    lift.handler.begin("p1", actions.PICK, "A2", T0)
    lift.step()
    lift.report(LiftState.LOWERING)  # a reset between the ends lowers
    lift.step()
    lift.report(LiftState.LOWERED)
    lift.step()
    assert lift.commands() == [LiftCommand.RESET, LiftCommand.LOWER, LiftCommand.RAISE]
    lift.report(LiftState.RAISED, 12.5)
    assert lift.step() == [ActionOutcome("p1", True, "picked 12.5 kg at A2")]


def test_a_fault_that_reset_does_not_clear_fails_the_pick(lift: Lift) -> None:
    lift.report(LiftState.FAULT, fault=LiftFault.INTERNAL)
    lift.handler.begin("p1", actions.PICK, "A2", T0)
    assert lift.step() == [ActionOutcome("p1", False, "pick at A2: lift fault internal")]
    lift.report(LiftState.FAULT, fault=LiftFault.OVERLOAD)
    lift.handler.begin("p2", actions.PICK, "A2", lift.now_us)
    outcomes: list[ActionOutcome] = []
    for _ in range(RESET_WAIT_MS // 50 + 2):
        lift.report(LiftState.FAULT, fault=LiftFault.OVERLOAD)
        outcomes += lift.step()
    assert outcomes == [ActionOutcome("p2", False, "pick at A2: lift fault overload")]
    assert set(lift.commands()) == {LiftCommand.RESET}


def test_a_fault_while_raising_fails_the_pick(lift: Lift) -> None:
    lift.report(LiftState.LOWERED)
    lift.handler.begin("p1", actions.PICK, "A2", T0)
    lift.step()
    lift.report(LiftState.FAULT, fault=LiftFault.OVERLOAD)
    assert lift.step() == [ActionOutcome("p1", False, "pick at A2: lift fault overload")]


def test_a_lift_that_never_gets_there_times_out(lift: Lift) -> None:
    lift.report(LiftState.LOWERED)
    lift.handler.begin("p1", actions.PICK, "A2", T0)
    outcomes: list[ActionOutcome] = []
    for _ in range(round(LOAD_ACTION_TIMEOUT_S * 20) + 1):
        lift.report(LiftState.RAISING)
        outcomes += lift.step()
    assert outcomes == [ActionOutcome("p1", False, "pick at A2 timed out after 10 s (lift RAISING)")]


def test_a_silent_lift_fails_the_action(lift: Lift) -> None:
    lift.handler.begin("p1", actions.PICK, "A2", T0)
    assert lift.step(200) == [] and lift.commands() == [LiftCommand.KEEP_ALIVE]  # not heard from yet
    assert lift.step(100) == [ActionOutcome("p1", False, "pick at A2: no LIFT_STATUS from the lift")]
    lift.report(LiftState.LOWERED)
    lift.handler.begin("p2", actions.PICK, "A2", lift.now_us)
    lift.step()
    lift.report(LiftState.RAISING)
    assert lift.step(260) == [ActionOutcome("p2", False, "pick at A2: no LIFT_STATUS from the lift")]


# -- drop ---------------------------------------------------------------------------------------------
def test_drop_lowers_and_finishes_on_lowered_without_a_load(lift: Lift) -> None:
    lift.report(LiftState.RAISED, 40.0)
    lift.handler.begin("d1", actions.DROP, "B2", T0)
    lift.step()
    lift.report(LiftState.LOWERING, 40.0)
    lift.step()
    assert lift.commands() == [LiftCommand.LOWER, LiftCommand.LOWER]
    lift.report(LiftState.LOWERED)
    assert lift.step() == [ActionOutcome("d1", True, "dropped at B2")]


@pytest.mark.parametrize("state", [LiftState.LOWERED, LiftState.RAISED])
def test_drop_without_a_load_on_the_lift_fails(lift: Lift, state: LiftState) -> None:
    lift.report(state)
    lift.handler.begin("d1", actions.DROP, "B2", T0)
    assert lift.step() == [ActionOutcome("d1", False, "drop at B2: no load on the lift")]


# -- several actions, cancel, the command frame ---------------------------------------------------------
def test_actions_take_the_lift_in_turn_and_time_from_when_they_get_it(lift: Lift) -> None:
    lift.report(LiftState.LOWERED)
    lift.handler.begin("p1", actions.PICK, "A2", T0)
    lift.handler.begin("d1", actions.DROP, "A2", T0)
    outcomes = lift.step()
    for _ in range(round(LOAD_ACTION_TIMEOUT_S * 20) - 11):  # the pick takes almost its whole timeout
        lift.report(LiftState.RAISING)
        outcomes += lift.step()
    assert set(lift.commands()) == {LiftCommand.RAISE}  # only the pick commands while it holds the lift
    lift.report(LiftState.RAISED, 40.0)
    outcomes += lift.step()
    for _ in range(20):  # past the drop's own start + 10 s, not past its turn + 10 s
        lift.report(LiftState.LOWERING, 40.0)
        outcomes += lift.step()
    assert lift.now_us - T0 > LOAD_ACTION_TIMEOUT_S * 1e6
    assert outcomes == [ActionOutcome("p1", True, "picked 40.0 kg at A2")]
    assert set(lift.commands()) == {LiftCommand.LOWER}  # the drop's turn began at once
    lift.report(LiftState.LOWERED)
    assert lift.step() == [ActionOutcome("d1", True, "dropped at A2")]


def test_cancel_stops_commanding_the_lift(lift: Lift) -> None:
    lift.report(LiftState.LOWERED)
    lift.handler.begin("p1", actions.PICK, "A2", T0)
    lift.step()
    lift.handler.cancel()
    lift.commands()
    assert lift.step() == [] and lift.commands() == []


def test_commands_carry_a_rolling_counter(lift: Lift) -> None:
    lift.report(LiftState.LOWERED)
    lift.handler.begin("p1", actions.PICK, "A2", T0)
    for _ in range(300):
        lift.report(LiftState.RAISING)
        lift.step(1)
    counters = [int(COMMAND.decode(d)["counter"]) for _, d in lift.sent]
    assert counters == [i & 0xFF for i in range(300)]
    assert all(len(d) == COMMAND.length for _, d in lift.sent)


def test_only_pick_and_drop_are_load_jobs() -> None:
    with pytest.raises(ValueError, match="does not do"):
        LoadJob("x", "charge", "A1", T0)
