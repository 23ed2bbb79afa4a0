"""Supervisor: the vehicle mode (BOOT, IDLE, AUTO, FAULT, ESTOP), each watchdog's reaction and recovery
(onboard/watchdogs.py), and the VDA 5050 errors behind them. Time is in microseconds, as onboard; the
supervisor is updated at the wheel loop's 5 ms."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import pytest

from interfaces.vda5050 import Error, ErrorLevel, EStop
from onboard import watchdogs as wd
from onboard.supervisor import Health, Mode, Reaction, Supervisor

TICK_US = 5_000
HEALTHY = Health(drives_operational=True, drive_faults=(), imu_fresh=True, estop_fresh=True, estop_pressed=False)
BOOTING = dataclasses.replace(HEALTHY, drives_operational=False, imu_fresh=False, estop_fresh=False)
DRIVE_FAULTS = (("heartbeatLost", 2, "no heartbeat from drive 2 (front_right) for 255 ms"),
                ("driveFault", 3, "drive 3 (rear_left) EMCY 0x2310"))


def health(**changes: object) -> Health:
    return dataclasses.replace(HEALTHY, **changes)  # type: ignore[arg-type]


def booted(has_work: bool = False) -> Supervisor:
    sup = Supervisor()
    assert sup.update(0, HEALTHY, has_work) is (Mode.AUTO if has_work else Mode.IDLE)
    return sup


def refs(error: Error) -> dict[str, str]:
    return {r.reference_key: r.reference_value for r in error.error_references}


class Rig:
    """A booted supervisor fed at the wheel-loop rate, with the navigation, motion and estimation groups
    completing their cycles at their rates unless told otherwise."""

    def __init__(self, has_work: bool = True) -> None:
        self.sup = Supervisor()
        self.now_us = 0
        self.has_work = has_work
        self.base = HEALTHY
        self.navigation_runs = self.motion_runs = True
        self.cycles = {"navigation": 0, "motion": 0, "estimation": 0}
        self.rejected = 0
        self.rejecting = False
        self.step()

    def step(self, **changes: object) -> Mode:
        now = self.now_us
        if self.navigation_runs and now % wd.NAVIGATION_PERIOD_US == 0:
            self.cycles["navigation"] += 1
        if self.motion_runs and now % wd.MOTION_PERIOD_US == 0:
            self.cycles["motion"] += 1
        if now % wd.ESTIMATION_PERIOD_US == 0:
            self.cycles["estimation"] += 1
            self.rejected += self.rejecting
        h = dataclasses.replace(self.base, navigation_cycles=self.cycles["navigation"],
                                motion_cycles=self.cycles["motion"], estimation_cycles=self.cycles["estimation"],
                                rejected_innovations=self.rejected, **changes)  # type: ignore[arg-type]
        mode = self.sup.update(now, h, self.has_work)
        self.now_us += TICK_US
        return mode

    def run_s(self, seconds: float, **changes: object) -> Mode:
        mode = self.sup.mode
        for _ in range(round(seconds * 1e6 / TICK_US)):
            mode = self.step(**changes)
        return mode

    def run_until(self, condition: Callable[[], bool], within_s: float, **changes: object) -> int:
        """Step until `condition()` holds; the time it took, in microseconds."""
        start = self.now_us
        while not condition():
            assert self.now_us - start <= within_s * 1e6, f"not within {within_s} s"
            self.step(**changes)
        return self.now_us - start

    def error(self) -> Error:
        (error,) = self.sup.errors()
        return error


# -- modes -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("missing", ["drives_operational", "imu_fresh", "estop_fresh", "scanner_fresh", "lift_fresh"])
def test_boot_until_drives_and_every_sensor_are_there(missing: str) -> None:
    sup = Supervisor()
    assert sup.mode is Mode.BOOT
    assert sup.update(0, BOOTING, True) is Mode.BOOT
    for t in range(1, 5):
        assert sup.update(t, health(**{missing: False}), True) is Mode.BOOT
    assert sup.errors() == [] and sup.reaction is Reaction.NONE  # stale sensors are expected while booting
    assert not sup.may_drive
    assert sup.update(10, HEALTHY, True) is Mode.AUTO
    assert sup.transitions == [(10, Mode.AUTO)]


def test_idle_and_auto_follow_has_work() -> None:
    sup = booted()
    assert sup.mode is Mode.IDLE and not sup.may_drive
    assert sup.update(1, HEALTHY, True) is Mode.AUTO and sup.may_drive
    assert sup.update(3, HEALTHY, False) is Mode.IDLE and not sup.may_drive
    assert sup.transitions == [(0, Mode.IDLE), (1, Mode.AUTO), (3, Mode.IDLE)]
    assert sup.errors() == [] and sup.e_stop_field() == EStop.NONE
    assert sup.speed_cap_m_s == math.inf and sup.position_initialized and not sup.field_blind


def test_may_drive_only_in_auto() -> None:
    seen = {}
    sup = Supervisor()
    seen[sup.mode] = sup.may_drive
    for t, h, work in [(0, HEALTHY, False), (1, HEALTHY, True), (2, health(estop_pressed=True), True)]:
        sup.update(t, h, work)
        seen[sup.mode] = sup.may_drive
    sup.update(3, HEALTHY, True)
    assert sup.request_resume() is None
    sup.update(4, health(drive_faults=(("driveFault", 1, "x"),)), True)
    seen[sup.mode] = sup.may_drive
    assert seen == {Mode.BOOT: False, Mode.IDLE: False, Mode.AUTO: True, Mode.ESTOP: False, Mode.FAULT: False}


# -- drives: QUICK_STOP, latched, resume once every drive is heard -----------------------------------
def test_drive_faults_quick_stop_and_latch_with_fatal_errors_named_by_kind() -> None:
    sup = booted(has_work=True)
    assert sup.update(100, health(drive_faults=DRIVE_FAULTS, drives_operational=False, drives_recoverable=False),
                      True) is Mode.FAULT
    assert sup.reaction is Reaction.QUICK_STOP and not sup.may_drive
    errors = sup.errors()
    assert [(e.error_type, e.error_level, e.error_description) for e in errors] == [
        ("heartbeatLost", ErrorLevel.FATAL, DRIVE_FAULTS[0][2]), ("driveFault", ErrorLevel.FATAL, DRIVE_FAULTS[1][2])]
    assert [refs(e) for e in errors] == [{"nodeId": "2"}, {"nodeId": "3"}]
    assert sup.faults == errors


def test_drive_fault_recovers_only_on_a_resume_once_every_drive_is_heard() -> None:
    sup = booted(has_work=True)
    silent = health(drive_faults=DRIVE_FAULTS[:1], drives_operational=False, drives_recoverable=False)
    sup.update(100, silent, True)
    assert sup.request_resume() == f"the cause persists: {wd.WATCHDOG_BY_NAME['drive'].description}"
    heard = dataclasses.replace(silent, drives_recoverable=True)
    for t in range(101, 105):  # heard again, but no resume: latched
        assert sup.update(t, heard, True) is Mode.FAULT
    assert not sup.take_drive_reset()
    assert sup.request_resume() is None
    assert sup.update(105, heard, True) is Mode.BOOT  # the drives are being enabled again
    assert sup.take_drive_reset() and not sup.take_drive_reset()  # asked once, for the master's recover()
    assert sup.errors() == [] and sup.reaction is Reaction.NONE
    assert sup.update(106, health(drives_operational=False), True) is Mode.BOOT
    assert sup.update(107, HEALTHY, True) is Mode.AUTO
    assert sup.transitions == [(0, Mode.AUTO), (100, Mode.FAULT), (105, Mode.BOOT), (107, Mode.AUTO)]
    assert [(n, how) for _, n, how in sup.events] == [("drive", "trip"), ("drive", "resume")]


def test_repeated_fault_reports_are_one_error_and_later_causes_add() -> None:
    sup = booted()
    sup.update(1, health(drive_faults=DRIVE_FAULTS[:1] * 2), False)
    assert len(sup.errors()) == 1
    sup.update(2, health(drive_faults=DRIVE_FAULTS), False)  # in FAULT too, every cause is reported
    assert [e.error_type for e in sup.errors()] == ["heartbeatLost", "driveFault"]


def test_drive_fault_during_boot_is_fault_too() -> None:
    sup = Supervisor()
    fault = (("bootTimeout", 4, "no boot-up from drive(s) [4]"),)
    assert sup.update(4_000_000, dataclasses.replace(BOOTING, drive_faults=fault, drives_recoverable=False),
                      False) is Mode.FAULT
    assert [(e.error_type, e.error_level) for e in sup.errors()] == [("bootTimeout", ErrorLevel.FATAL)]


# -- sensors --------------------------------------------------------------------------------------------
def test_stale_estop_monitor_quick_stops_and_needs_a_resume_once_fresh() -> None:
    rig = Rig()
    assert rig.step(estop_fresh=False) is Mode.FAULT and rig.sup.reaction is Reaction.QUICK_STOP
    error = rig.error()
    assert (error.error_type, error.error_level, refs(error)) == ("sensorStale", ErrorLevel.FATAL, {"sensor": "estop"})
    assert rig.sup.request_resume() == "the cause persists: e-stop monitor frames stopped arriving"
    assert rig.run_s(2.0) is Mode.FAULT  # fresh again: still latched
    assert rig.sup.request_resume() is None
    assert rig.step() is Mode.AUTO and rig.sup.errors() == []


def test_stale_imu_stops_the_vehicle_and_recovers_after_it_is_fresh_for_the_hold_time() -> None:
    rig = Rig()
    assert rig.step(imu_fresh=False) is Mode.AUTO  # the order is kept: a STOP, not a FAULT
    assert rig.sup.reaction is Reaction.STOP and rig.sup.may_drive
    error = rig.error()
    assert (error.error_type, error.error_level, refs(error)) == ("sensorStale", ErrorLevel.WARNING, {"sensor": "imu"})
    assert error.error_hint == wd.WATCHDOG_BY_NAME["imu"].recovery
    rig.run_s(2.0, imu_fresh=False)
    rig.run_s(0.5)
    rig.step(imu_fresh=False)  # a relapse restarts the hold
    held_us = rig.run_until(lambda: rig.sup.reaction is Reaction.NONE, 2.0)
    assert abs(held_us - wd.SENSOR_RECOVERY_HOLD_S * 1e6) <= TICK_US
    assert rig.sup.errors() == [] and rig.sup.mode is Mode.AUTO


def test_a_stop_that_lasts_escalates_to_a_latched_fault() -> None:
    rig = Rig()
    took_us = rig.run_until(lambda: rig.sup.mode is Mode.FAULT, 11.0, imu_fresh=False)
    assert abs(took_us - wd.ESCALATE_AFTER_S * 1e6) <= TICK_US
    assert rig.sup.reaction is Reaction.FAULT
    error = rig.error()
    assert error.error_level == ErrorLevel.FATAL and "for more than 10 s" in (error.error_description or "")
    assert rig.run_s(3.0) is Mode.FAULT  # fresh again, no automatic recovery any more
    assert rig.sup.request_resume() is None
    assert rig.step() is Mode.AUTO


@pytest.mark.parametrize(
    ("change", "name", "error_type", "words"),
    [
        ({"scanner_fresh": False}, "scanner_stale", "sensorStale", "scans stopped arriving"),
        ({"scanner_usable": False}, "scanner_covered", "scannerFault", "covered window"),
        ({"scanner_repeats": wd.FROZEN_SCANS_LIMIT, "moving": True}, "scanner_frozen", "sensorStale",
         "repeats the same scan"),
    ],
)
def test_a_scanner_that_cannot_vouch_for_its_field_stops_the_vehicle(change: dict[str, object], name: str,
                                                                     error_type: str, words: str) -> None:
    rig = Rig()
    assert rig.step(**change) is Mode.AUTO
    assert rig.sup.reaction is Reaction.STOP and rig.sup.field_blind and rig.sup.is_active(name)
    error = rig.error()
    assert (error.error_type, error.error_level) == (error_type, ErrorLevel.WARNING)
    assert words in (error.error_description or "") and refs(error) == {"sensor": "scanner"}
    rig.step()  # the cause gone: the protective field's restart delay (motion layer) does the waiting
    assert rig.sup.reaction is Reaction.NONE and not rig.sup.field_blind


def test_a_frozen_scanner_stays_distrusted_at_standstill_until_its_scans_change() -> None:
    rig = Rig()
    rig.step(scanner_repeats=wd.FROZEN_SCANS_LIMIT, moving=True)
    rig.run_s(1.0, scanner_repeats=wd.FROZEN_SCANS_LIMIT + 10, moving=False)  # stopped, still repeating
    assert rig.sup.is_active("scanner_frozen")
    rig.step(scanner_repeats=0)
    assert not rig.sup.is_active("scanner_frozen")


def test_boot_waits_for_the_scanner() -> None:
    sup = Supervisor()
    assert sup.update(0, health(scanner_fresh=False), True) is Mode.BOOT
    assert sup.errors() == []
    assert sup.update(1, HEALTHY, True) is Mode.AUTO


def test_a_silent_lift_table_is_a_latched_fault_with_a_controlled_stop() -> None:
    rig = Rig()
    assert rig.step(lift_fresh=False) is Mode.FAULT
    assert rig.sup.reaction is Reaction.FAULT  # the motion layer stops it, then the drives hold it
    error = rig.error()
    assert (error.error_type, error.error_level, refs(error)) == ("sensorStale", ErrorLevel.FATAL, {"sensor": "lift"})
    assert rig.sup.request_resume() is not None
    assert rig.run_s(1.0) is Mode.FAULT
    assert rig.sup.request_resume() is None and rig.step() is Mode.AUTO


# -- command watchdogs -----------------------------------------------------------------------------------
def test_navigation_silent_for_three_periods_stops_the_vehicle_and_recovers_once_it_runs_again() -> None:
    rig = Rig()
    rig.run_s(0.2)
    rig.navigation_runs = False
    took_us = rig.run_until(lambda: rig.sup.reaction is Reaction.STOP, 1.0)
    # the last cycle was up to one period before it stopped running
    limit_us = wd.NAVIGATION_STALE_PERIODS * wd.NAVIGATION_PERIOD_US
    assert limit_us - wd.NAVIGATION_PERIOD_US < took_us <= limit_us + TICK_US
    error = rig.error()
    assert (error.error_type, error.error_level, refs(error)) == ("commandTimeout", ErrorLevel.WARNING,
                                                                  {"component": "navigation"})
    rig.navigation_runs = True
    held_us = rig.run_until(lambda: rig.sup.reaction is Reaction.NONE, 2.0)
    # from its first cycle (up to one period away) for the hold time
    hold_us = wd.NAVIGATION_RECOVERY_HOLD_S * 1e6
    assert hold_us <= held_us <= hold_us + wd.NAVIGATION_PERIOD_US
    assert rig.sup.mode is Mode.AUTO


def test_motion_layer_silent_quick_stops_the_drives_latched() -> None:
    rig = Rig()
    rig.motion_runs = False
    took_us = rig.run_until(lambda: rig.sup.mode is Mode.FAULT, 0.1)
    assert took_us <= wd.MOTION_STALE_PERIODS * wd.MOTION_PERIOD_US + TICK_US
    assert rig.sup.reaction is Reaction.QUICK_STOP
    assert refs(rig.error()) == {"component": "motion"}
    assert rig.sup.request_resume() is not None  # still silent
    rig.motion_runs = True
    rig.run_s(0.1)
    assert rig.sup.mode is Mode.FAULT
    assert rig.sup.request_resume() is None and rig.step() is Mode.AUTO


def test_a_stall_of_the_whole_thread_is_not_taken_for_a_silent_motion_layer_or_navigation() -> None:
    """The thread that runs the wheel loop, motion and navigation stops for 100 ms (this VM's host, a long
    fleet-link run): the supervisor's clock advances one wheel-loop period across the gap, so neither
    layer ages past its limit; the drives' SYNC watchdog is what answers such a stall."""
    rig = Rig()
    rig.run_s(0.2)
    rig.now_us += 100_000  # no group ran meanwhile
    rig.navigation_runs = rig.motion_runs = False  # the wheel loop runs first at the release after it
    rig.step()
    rig.navigation_runs = rig.motion_runs = True
    rig.run_s(0.2)
    assert rig.sup.reaction is Reaction.NONE and rig.sup.mode is Mode.AUTO and not rig.sup.errors()
    # while the wheel loop keeps running, a silent motion layer still trips as before
    rig.motion_runs = False
    took_us = rig.run_until(lambda: rig.sup.mode is Mode.FAULT, 0.1)
    assert took_us <= wd.MOTION_STALE_PERIODS * wd.MOTION_PERIOD_US + TICK_US


def test_waiting_at_the_end_of_the_base_without_an_update_is_reported_with_the_order() -> None:
    rig = Rig()
    rig.run_s(wd.ORDER_UPDATE_TIMEOUT_S - 0.1, awaiting_update=("order-7", 2))
    assert rig.sup.reaction is Reaction.NONE
    rig.run_s(0.2, awaiting_update=("order-7", 2))
    assert rig.sup.reaction is Reaction.STOP and rig.sup.mode is Mode.AUTO
    error = rig.error()
    assert (error.error_type, error.error_level) == ("orderUpdateTimeout", ErrorLevel.WARNING)
    assert refs(error) == {"orderId": "order-7", "orderUpdateId": "2"}
    rig.run_s(12.0, awaiting_update=("order-7", 2))
    assert rig.sup.mode is Mode.AUTO  # no escalation: the fleet, not the vehicle, is the one to act
    rig.step()  # an update released the horizon
    assert rig.sup.errors() == [] and rig.sup.reaction is Reaction.NONE


def test_a_new_order_update_restarts_the_wait() -> None:
    rig = Rig()
    rig.run_s(20.0, awaiting_update=("order-7", 2))
    rig.run_s(20.0, awaiting_update=("order-7", 3))
    assert rig.sup.reaction is Reaction.NONE


# -- localization --------------------------------------------------------------------------------------
def test_position_uncertainty_slows_then_stops_with_hysteresis() -> None:
    rig = Rig()
    rig.step(position_std_m=0.09)
    assert rig.sup.reaction is Reaction.NONE and rig.sup.speed_cap_m_s == math.inf
    rig.step(position_std_m=0.11)
    assert rig.sup.reaction is Reaction.SLOW and rig.sup.speed_cap_m_s == wd.DEGRADED_SPEED_M_S
    assert rig.sup.position_initialized and rig.sup.mode is Mode.AUTO
    assert [(e.error_type, e.error_level) for e in rig.sup.errors()] == [("localizationDegraded", ErrorLevel.WARNING)]
    rig.step(position_std_m=0.26)
    assert rig.sup.reaction is Reaction.STOP and not rig.sup.position_initialized
    assert [e.error_type for e in rig.sup.errors()] == ["localizationLost", "localizationDegraded"]
    rig.step(position_std_m=0.12)  # below the trip, not below the clearing threshold
    assert rig.sup.reaction is Reaction.STOP
    rig.step(position_std_m=0.09)  # a floor-code fix brought it back: SLOW until below 0.08 m
    assert rig.sup.reaction is Reaction.SLOW and rig.sup.position_initialized
    rig.step(position_std_m=0.02)
    assert rig.sup.reaction is Reaction.NONE and rig.sup.errors() == []


def test_lost_position_escalates_and_an_init_position_recovers_it_without_a_resume() -> None:
    rig = Rig()
    rig.run_s(wd.ESCALATE_AFTER_S + 0.1, position_std_m=0.3)
    assert rig.sup.mode is Mode.FAULT and not rig.sup.position_initialized
    assert rig.sup.request_resume() is not None  # the position is still unknown
    rig.sup.position_reset()  # initPosition: the EKF is reset to where someone says the vehicle is
    assert rig.step(position_std_m=0.01) is Mode.AUTO
    assert rig.sup.position_initialized and rig.sup.errors() == []


def test_innovations_gated_out_in_a_row_stop_until_a_floor_code_fix() -> None:
    rig = Rig()
    rig.rejecting = True
    took_us = rig.run_until(lambda: rig.sup.reaction is Reaction.STOP, 1.0)
    limit_us = wd.INNOVATION_REJECTIONS_IN_A_ROW * wd.ESTIMATION_PERIOD_US
    assert limit_us - wd.ESTIMATION_PERIOD_US <= took_us <= limit_us
    assert not rig.sup.position_initialized
    error = rig.error()
    assert (error.error_type, error.error_level, refs(error)) == ("localizationDiverged", ErrorLevel.WARNING,
                                                                  {"component": "localization"})
    rig.rejecting = False
    rig.run_s(2.0)  # the innovations pass again, but the pose is still suspect
    assert rig.sup.reaction is Reaction.STOP
    rig.step(position_fixes=1)  # a floor code fused
    assert rig.sup.reaction is Reaction.NONE and rig.sup.position_initialized


def test_interrupted_rejections_do_not_add_up() -> None:
    rig = Rig()
    for _ in range(5):
        rig.rejecting = True
        rig.run_s(0.05)  # five cycles gated out
        rig.rejecting = False
        rig.run_s(0.02)
    assert rig.sup.reaction is Reaction.NONE


def test_init_position_counts_as_the_fix_after_diverged_innovations() -> None:
    rig = Rig()
    rig.rejecting = True
    rig.run_s(0.2)
    rig.rejecting = False
    rig.run_s(0.05)
    rig.sup.position_reset()
    rig.step()
    assert rig.sup.reaction is Reaction.NONE


# -- e-stop ------------------------------------------------------------------------------------------------
def test_estop_pressed_then_released_needs_a_resume() -> None:
    sup = booted(has_work=True)
    assert sup.update(1, health(estop_pressed=True), True) is Mode.ESTOP
    assert not sup.may_drive and sup.e_stop_field() == EStop.MANUAL
    (error,) = sup.errors()
    # a WARNING: the vehicle is sound and keeps its order (safetyState.eStop carries the e-stop)
    assert (error.error_type, error.error_level, refs(error)) == ("eStopPressed", ErrorLevel.WARNING,
                                                                  {"sensor": "estop"})
    assert sup.faults == []  # not latched as a fault
    assert sup.request_resume() == "the e-stop is still pressed"  # refused, and not remembered
    assert sup.update(2, health(estop_pressed=True), True) is Mode.ESTOP
    for t in range(3, 6):  # released, no resume yet
        assert sup.update(t, HEALTHY, True) is Mode.ESTOP
    assert sup.e_stop_field() == EStop.MANUAL
    assert sup.request_resume() is None
    assert sup.update(6, HEALTHY, True) is Mode.AUTO and sup.may_drive
    assert sup.errors() == [] and sup.e_stop_field() == EStop.NONE
    assert sup.transitions == [(0, Mode.AUTO), (1, Mode.ESTOP), (6, Mode.AUTO)]


def test_resume_asked_before_an_estop_is_not_kept_for_it() -> None:
    sup = booted()
    assert sup.request_resume() == "the vehicle is in IDLE: nothing to resume"
    sup.update(1, HEALTHY, False)
    sup.update(2, health(estop_pressed=True), False)
    assert sup.update(3, HEALTHY, False) is Mode.ESTOP


def test_watchdogs_during_an_estop() -> None:
    sup = booted()
    sup.update(1, health(estop_pressed=True), False)
    # a STOP changes nothing while the e-stop holds the vehicle
    assert sup.update(2, health(estop_pressed=True, imu_fresh=False), False) is Mode.ESTOP
    assert sup.reaction is Reaction.STOP
    # a latched one is a FAULT; the e-stop still pressed is reported beside it
    assert sup.update(3, health(estop_pressed=True, estop_fresh=False), False) is Mode.FAULT
    assert [e.error_type for e in sup.errors()] == ["sensorStale", "sensorStale", "eStopPressed"]
    assert sup.e_stop_field() == "MANUAL"
    assert sup.request_resume() == "the e-stop is still pressed"
    sup.update(4, HEALTHY, False)
    assert sup.request_resume() is None  # one resume for both
    assert sup.update(5, HEALTHY, False) is Mode.IDLE


def test_a_resume_clears_only_what_was_latched_when_it_was_asked() -> None:
    sup = booted(has_work=True)
    sup.update(1, health(estop_pressed=True), True)
    sup.update(2, HEALTHY, True)
    assert sup.request_resume() is None
    # a drive faults before the resume takes effect: the resume was not for it
    assert sup.update(3, health(drive_faults=DRIVE_FAULTS[1:]), True) is Mode.FAULT
    assert not sup.take_drive_reset()
    assert sup.request_resume() is None and sup.update(4, health(drives_operational=False), True) is Mode.BOOT


def test_estop_during_boot_returns_to_boot_after_the_resume() -> None:
    # Pressed while the drives are still booting: released and resumed, the vehicle may not skip BOOT.
    sup = Supervisor()
    pressed_booting = dataclasses.replace(BOOTING, estop_fresh=True, estop_pressed=True)
    assert sup.update(0, pressed_booting, True) is Mode.ESTOP
    assert sup.update(1, pressed_booting, True) is Mode.ESTOP  # the IMU still silent: no stale fault yet
    assert sup.errors()[0].error_type == "eStopPressed" and len(sup.errors()) == 1
    released_booting = dataclasses.replace(pressed_booting, estop_pressed=False)
    assert sup.update(2, released_booting, True) is Mode.ESTOP  # released, not yet resumed
    assert sup.request_resume() is None
    assert sup.update(3, released_booting, True) is Mode.BOOT and not sup.may_drive
    assert sup.update(4, released_booting, True) is Mode.BOOT
    assert sup.update(5, HEALTHY, True) is Mode.AUTO
    assert sup.transitions == [(0, Mode.ESTOP), (3, Mode.BOOT), (5, Mode.AUTO)]


def test_the_strongest_reaction_wins_and_each_cause_is_reported() -> None:
    rig = Rig()
    rig.step(position_std_m=0.15, imu_fresh=False)
    assert rig.sup.reaction is Reaction.STOP and rig.sup.speed_cap_m_s == wd.DEGRADED_SPEED_M_S
    rig.step(position_std_m=0.15, imu_fresh=False, lift_fresh=False)
    assert rig.sup.reaction is Reaction.FAULT and rig.sup.mode is Mode.FAULT
    assert [e.error_level for e in rig.sup.errors()] == [ErrorLevel.FATAL, ErrorLevel.WARNING, ErrorLevel.WARNING]
