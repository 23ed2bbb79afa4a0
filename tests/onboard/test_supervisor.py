"""Supervisor: the vehicle mode (BOOT, IDLE, AUTO, FAULT, ESTOP) and the VDA 5050 errors behind it."""

from __future__ import annotations

import dataclasses

import pytest

from interfaces.vda5050 import Error, ErrorLevel, EStop
from onboard.supervisor import Health, Mode, Supervisor

HEALTHY = Health(drives_operational=True, drive_faults=(), imu_fresh=True, estop_fresh=True, estop_pressed=False)
BOOTING = dataclasses.replace(HEALTHY, drives_operational=False, imu_fresh=False, estop_fresh=False)


def health(**changes: object) -> Health:
    return dataclasses.replace(HEALTHY, **changes)  # type: ignore[arg-type]


def booted(has_work: bool = False) -> Supervisor:
    sup = Supervisor()
    assert sup.update(0, HEALTHY, has_work) is (Mode.AUTO if has_work else Mode.IDLE)
    return sup


def refs(error: Error) -> dict[str, str]:
    return {r.reference_key: r.reference_value for r in error.error_references}


@pytest.mark.parametrize("missing", ["drives_operational", "imu_fresh", "estop_fresh"])
def test_boot_until_drives_imu_and_estop_are_all_there(missing: str) -> None:
    sup = Supervisor()
    assert sup.mode is Mode.BOOT
    assert sup.update(0, BOOTING, True) is Mode.BOOT
    for t in range(1, 5):
        assert sup.update(t, health(**{missing: False}), True) is Mode.BOOT
    assert sup.faults == [] and sup.errors() == []  # stale sensors are expected while booting
    assert not sup.may_drive
    assert sup.update(10, HEALTHY, True) is Mode.AUTO
    assert sup.transitions == [(10, Mode.AUTO)]


def test_idle_and_auto_follow_has_work() -> None:
    sup = booted()
    assert sup.mode is Mode.IDLE and not sup.may_drive
    assert sup.update(1, HEALTHY, True) is Mode.AUTO and sup.may_drive
    assert sup.update(2, HEALTHY, True) is Mode.AUTO
    assert sup.update(3, HEALTHY, False) is Mode.IDLE and not sup.may_drive
    assert sup.transitions == [(0, Mode.IDLE), (1, Mode.AUTO), (3, Mode.IDLE)]
    assert sup.errors() == [] and sup.e_stop_field() == EStop.NONE


def test_drive_fault_latches_fault_with_fatal_errors_named_by_kind() -> None:
    sup = booted(has_work=True)
    faults = (("heartbeatLost", 2, "no heartbeat from drive 2 (front_right) for 255 ms"),
              ("driveFault", 3, "drive 3 (rear_left) EMCY 0x2310"))
    assert sup.update(100, health(drive_faults=faults), True) is Mode.FAULT
    assert not sup.may_drive
    errors = sup.errors()
    assert [(e.error_type, e.error_level, e.error_description) for e in errors] == [
        ("heartbeatLost", ErrorLevel.FATAL, faults[0][2]), ("driveFault", ErrorLevel.FATAL, faults[1][2])]
    assert [refs(e) for e in errors] == [{"nodeId": "2"}, {"nodeId": "3"}]
    # latched: healthy again, a resume, work to do: still FAULT, errors kept, no new transitions
    assert sup.request_resume() == "the vehicle is in FAULT, not ESTOP"
    for t in range(101, 105):
        assert sup.update(t, HEALTHY, True) is Mode.FAULT
    assert len(sup.errors()) == 2
    assert sup.transitions == [(0, Mode.AUTO), (100, Mode.FAULT)]


def test_repeated_fault_reports_are_one_error() -> None:
    sup = booted()
    fault = (("bootTimeout", 4, "no boot-up from drive(s) [4]"),)
    sup.update(1, health(drive_faults=fault + fault), False)
    assert len(sup.faults) == 1


def test_drive_fault_during_boot_is_fault_too() -> None:
    sup = Supervisor()
    fault = (("bootTimeout", 4, "no boot-up from drive(s) [4]"),)
    assert sup.update(4_000_000, dataclasses.replace(BOOTING, drive_faults=fault), False) is Mode.FAULT
    assert [(e.error_type, e.error_level) for e in sup.errors()] == [("bootTimeout", ErrorLevel.FATAL)]


@pytest.mark.parametrize(("field", "sensor"), [("imu_fresh", "imu"), ("estop_fresh", "estop")])
def test_stale_sensor_after_boot_latches_fault(field: str, sensor: str) -> None:
    sup = booted(has_work=True)
    assert sup.update(50, health(**{field: False}), True) is Mode.FAULT
    (error,) = sup.errors()
    assert (error.error_type, error.error_level) == ("sensorStale", ErrorLevel.FATAL)
    assert refs(error) == {"sensor": sensor}
    assert sup.update(60, HEALTHY, True) is Mode.FAULT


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
    assert sup.request_resume() == "the vehicle is in IDLE, not ESTOP"
    sup.update(1, HEALTHY, False)
    sup.update(2, health(estop_pressed=True), False)
    assert sup.update(3, HEALTHY, False) is Mode.ESTOP


def test_stale_sensor_during_estop_is_a_fault() -> None:
    sup = booted()
    sup.update(1, health(estop_pressed=True), False)
    assert sup.update(2, health(estop_pressed=True, imu_fresh=False), False) is Mode.FAULT
    # the fault latches; the e-stop still pressed is reported beside it
    assert [e.error_type for e in sup.errors()] == ["sensorStale", "eStopPressed"]
    assert sup.e_stop_field() == "MANUAL"


def test_estop_during_boot_returns_to_boot_after_the_resume() -> None:
    # Pressed while the drives are still booting: released and resumed, the vehicle may not skip BOOT.
    sup = Supervisor()
    pressed_booting = dataclasses.replace(BOOTING, estop_fresh=True, estop_pressed=True)
    assert sup.update(0, pressed_booting, True) is Mode.ESTOP
    assert sup.update(1, pressed_booting, True) is Mode.ESTOP  # the IMU still silent: no stale fault yet
    assert sup.faults == []
    released_booting = dataclasses.replace(pressed_booting, estop_pressed=False)
    assert sup.update(2, released_booting, True) is Mode.ESTOP  # released, not yet resumed
    assert sup.request_resume() is None
    assert sup.update(3, released_booting, True) is Mode.BOOT and not sup.may_drive
    assert sup.update(4, released_booting, True) is Mode.BOOT
    assert sup.update(5, HEALTHY, True) is Mode.AUTO
    assert sup.transitions == [(0, Mode.ESTOP), (3, Mode.BOOT), (5, Mode.AUTO)]


def test_may_drive_only_in_auto() -> None:
    seen = {}
    sup = Supervisor()
    seen[sup.mode] = sup.may_drive
    sup.update(0, HEALTHY, False)
    seen[sup.mode] = sup.may_drive
    sup.update(1, HEALTHY, True)
    seen[sup.mode] = sup.may_drive
    sup.update(2, health(estop_pressed=True), True)
    seen[sup.mode] = sup.may_drive
    sup.update(3, HEALTHY, True)
    assert sup.request_resume() is None
    sup.update(4, health(drive_faults=(("driveFault", 1, "x"),)), True)
    seen[sup.mode] = sup.may_drive
    assert seen == {Mode.BOOT: False, Mode.IDLE: False, Mode.AUTO: True, Mode.ESTOP: False, Mode.FAULT: False}


@pytest.mark.parametrize(
    ("change", "error_type", "words"),
    [
        ({"scanner_fresh": False}, "sensorStale", "scans stopped arriving"),
        ({"scanner_usable": False}, "scannerFault", "covered window"),
        ({"scanner_frozen": True}, "sensorStale", "repeats the same scan"),
    ],
)
def test_a_scanner_that_cannot_vouch_for_its_field_latches_fault(change: dict[str, bool], error_type: str,
                                                                 words: str) -> None:
    sup = booted(has_work=True)
    assert sup.update(1, health(**change), True) is Mode.FAULT
    (error,) = sup.errors()
    assert error.error_type == error_type and error.error_level == ErrorLevel.FATAL
    assert words in (error.error_description or "") and refs(error) == {"sensor": "scanner"}
    assert sup.update(2, HEALTHY, True) is Mode.FAULT  # latched


def test_boot_waits_for_the_scanner() -> None:
    sup = Supervisor()
    assert sup.update(0, health(scanner_fresh=False), True) is Mode.BOOT
    assert sup.faults == []
    assert sup.update(1, HEALTHY, True) is Mode.AUTO


def test_a_silent_lift_table_latches_fault_and_boot_waits_for_it() -> None:
    sup = Supervisor()
    assert sup.update(0, health(lift_fresh=False), True) is Mode.BOOT
    assert sup.update(1, HEALTHY, True) is Mode.AUTO
    assert sup.update(2, health(lift_fresh=False), True) is Mode.FAULT
    (error,) = sup.errors()
    assert error.error_type == "sensorStale" and refs(error) == {"sensor": "lift"}
