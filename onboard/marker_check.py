"""Checks each floor-code read against the vehicle's map of codes before anything may use it.

The map (marker id -> where the code lies on the floor) is commissioning data of the site, the same
layout file the fleet manager routes on. A read is `known` when its id is on the map and the position
it implies lies within `plausible_radius_m` of the vehicle's own estimate; a code that is not on the
map (a misread, a foreign sticker) or one that would put the vehicle far from where it knows it is
(a read of the wrong code of the grid) is refused and reported as a WARNING for a while.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from interfaces.layout import FloorMarker
from interfaces.vda5050 import Error, ErrorLevel, ErrorReference
from onboard.sensor_frames import MarkerReading

DEFAULT_PLAUSIBLE_RADIUS_M = 0.5
WARNING_HOLD_US = 2_000_000  # a refused read stays in state.errors this long


@dataclass(frozen=True)
class CheckedRead:
    reading: MarkerReading
    marker: FloorMarker | None  # None: refused
    implied_x_m: float | None
    implied_y_m: float | None
    reason: str  # "" when accepted


class MarkerCheck:
    def __init__(self, markers: Iterable[FloorMarker], camera_mount_xy_m: tuple[float, float] = (0.0, 0.0),
                 plausible_radius_m: float = DEFAULT_PLAUSIBLE_RADIUS_M) -> None:
        self._map = {m.marker_id: m for m in markers}
        self.camera_mount_xy_m = camera_mount_xy_m  # the camera's place in the body frame
        self.plausible_radius_m = plausible_radius_m
        self.accepted = 0
        self.unknown = 0
        self.implausible = 0
        self.last_accepted: CheckedRead | None = None
        self._last_refused: CheckedRead | None = None
        self._last_time_us: int | None = None

    def already_checked(self, reading: MarkerReading) -> bool:
        """Whether `check` has seen this reading (it would return None): the caller need not fetch a pose."""
        return reading.time_us == self._last_time_us

    def check(self, reading: MarkerReading, x_m: float, y_m: float, yaw_rad: float) -> CheckedRead | None:
        """Checks a reading once (None when this reading was already checked), given the pose estimate."""
        if reading.time_us == self._last_time_us:
            return None
        self._last_time_us = reading.time_us
        marker = self._map.get(reading.marker_id)
        if marker is None:
            self.unknown += 1
            self._last_refused = CheckedRead(reading, None, None, None, f"code {reading.marker_id} is not on the map")
            return self._last_refused
        # The camera sees the code at an offset in the vehicle frame: the vehicle's centre is the code minus
        # that offset and minus the camera's mount.
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        ox, oy = reading.offset_x_m + self.camera_mount_xy_m[0], reading.offset_y_m + self.camera_mount_xy_m[1]
        implied_x = marker.x_m - (c * ox - s * oy)
        implied_y = marker.y_m - (s * ox + c * oy)
        distance = math.hypot(implied_x - x_m, implied_y - y_m)
        if distance > self.plausible_radius_m:
            self.implausible += 1
            self._last_refused = CheckedRead(reading, None, implied_x, implied_y,
                                             f"code {reading.marker_id} would put the vehicle {distance:.2f} m "
                                             "from its estimate")
            return self._last_refused
        self.accepted += 1
        self.last_accepted = CheckedRead(reading, marker, implied_x, implied_y, "")
        return self.last_accepted

    def errors(self, now_us: int) -> list[Error]:
        refused = self._last_refused
        if refused is None or now_us - refused.reading.time_us > WARNING_HOLD_US:
            return []
        return [Error("floorMarkerRefused", ErrorLevel.WARNING, refused.reason,
                      error_references=[ErrorReference("sensor", "marker_reader"),
                                        ErrorReference("markerId", str(refused.reading.marker_id))])]
