"""Floor-code reads are checked against the site's map before anything may use them."""

from __future__ import annotations

import math

import pytest

from interfaces.layout import FloorMarker
from interfaces.vda5050 import ErrorLevel
from onboard.marker_check import WARNING_HOLD_US, MarkerCheck
from onboard.sensor_frames import MarkerReading

MAP = (FloorMarker(7, 4.0, 2.0, 0.0, "A2"), FloorMarker(8, 8.0, 2.0, 0.0, "A3"))


def read(marker_id: int, ox: float = 0.0, oy: float = 0.0, t_us: int = 1_000) -> MarkerReading:
    return MarkerReading(marker_id, ox, oy, 0.0, t_us)


def test_a_known_code_gives_the_vehicle_position_it_implies() -> None:
    check = MarkerCheck(MAP)
    # The vehicle faces north (yaw 90 deg); the code lies 2 cm ahead of the camera and 1 cm to its left.
    result = check.check(read(7, 0.02, 0.01), 4.0, 1.98, math.pi / 2)
    assert result is not None and result.marker is MAP[0] and result.reason == ""
    assert result.implied_x_m == pytest.approx(4.0 + 0.01)
    assert result.implied_y_m == pytest.approx(2.0 - 0.02)
    assert (check.accepted, check.unknown, check.implausible) == (1, 0, 0)
    assert check.errors(2_000) == []


def test_each_reading_is_checked_once() -> None:
    check = MarkerCheck(MAP)
    reading = read(7)
    assert check.check(reading, 4.0, 2.0, 0.0) is not None
    assert check.check(reading, 4.0, 2.0, 0.0) is None
    assert check.accepted == 1


def test_already_checked_says_what_check_would_skip() -> None:
    check = MarkerCheck(MAP)
    first, later = read(7, t_us=1_000), read(7, t_us=21_000)
    assert not check.already_checked(first)
    check.check(first, 4.0, 2.0, 0.0)
    assert check.already_checked(first) and not check.already_checked(later)
    assert check.check(later, 4.0, 2.0, 0.0) is not None and check.already_checked(later)


def test_a_code_not_on_the_map_is_refused_and_warned_about_for_a_while() -> None:
    check = MarkerCheck(MAP)
    result = check.check(read(999, t_us=5_000), 4.0, 2.0, 0.0)
    assert result is not None and result.marker is None and "not on the map" in result.reason
    (error,) = check.errors(5_000 + WARNING_HOLD_US)
    assert error.error_type == "floorMarkerRefused" and error.error_level == ErrorLevel.WARNING
    assert {r.reference_key: r.reference_value for r in error.error_references}["markerId"] == "999"
    assert check.errors(5_001 + WARNING_HOLD_US) == []


def test_a_valid_code_far_from_the_estimate_is_implausible() -> None:
    check = MarkerCheck(MAP)
    result = check.check(read(8), 4.0, 2.0, 0.0)  # the vehicle knows it stands at A2; code 8 lies at A3
    assert result is not None and result.marker is None and "4.00 m" in result.reason
    assert check.implausible == 1 and len(check.errors(1_000)) == 1


def test_the_camera_mount_is_part_of_the_implied_position() -> None:
    check = MarkerCheck(MAP, camera_mount_xy_m=(0.2, 0.0))  # camera 0.2 m ahead of the centre
    result = check.check(read(7, 0.0, 0.0), 3.8, 2.0, 0.0)  # so the centre stands 0.2 m behind the code
    assert result is not None and result.marker is MAP[0]
    assert (result.implied_x_m, result.implied_y_m) == (pytest.approx(3.8), pytest.approx(2.0))
