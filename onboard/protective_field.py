"""The scanner's protective and warning fields: what may be in front of a moving vehicle.

Each complete scan is turned into points in the body frame. Moving, the field is the lane the
footprint sweeps in the direction of travel (Mecanum: any direction, so the lane follows the
commanded velocity, not the heading), as wide as the footprint seen from that direction plus a
margin on each side:

- protective field: the footprint grown by the margin, swept along the direction of travel by the
  stopping distance at the present speed, v * reaction_time + v^2 / (2 * stop_decel) (computed exactly
  for the box: a wall beside a diagonal move is not ahead of it). A return in it stops the vehicle
  at stop_decel (a protective stop), and it stays stopped until the field has been clear for
  restart_delay_s (ISO 3691-4 allows an automatic restart for a protective field);
- warning field: beyond it, out to the stopping distance at full speed plus warning_time_s at full
  speed, and warning_lateral_m wider than the lane on each side (people step in from the side). An
  unexpected return in it (one the site's static map does not explain; without a map, any return in
  the lane) limits the speed to warning_speed_m_s; the vehicle brakes down to it at the stop
  deceleration.

Standing, the field is the footprint plus the margin, the circle its corners sweep when it is to turn,
and the lane toward where it is to go, sized for a start at the warning speed: the vehicle does not
start or turn into someone next to it, nor creep again toward someone it stopped for. The fields act
below the route follower: the motion layer applies the verdict to whatever twist navigation asked for.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from interfaces.vehicle import ChassisSpec, SafetySpec, ScannerSpec
from onboard.static_map import StaticMap

MOVING_SPEED_M_S = 0.05  # below this the vehicle counts as standing: the standing fields apply
TURNING_RATE_RAD_S = 0.05


class FieldState(StrEnum):
    CLEAR = "CLEAR"
    WARNING = "WARNING"
    PROTECTIVE = "PROTECTIVE"


@dataclass(frozen=True)
class FieldVerdict:
    state: FieldState
    speed_limit_m_s: float  # math.inf when clear, 0 in a protective stop
    nearest_ahead_m: float | None  # how far the margin-grown footprint could travel before touching a return


class ProtectiveField:
    def __init__(self, safety: SafetySpec, chassis: ChassisSpec, scanner: ScannerSpec, max_speed_m_s: float,
                 static_map: StaticMap | None = None) -> None:
        self.safety = safety
        self.static_map = static_map
        self.half_length_m = chassis.length_m / 2
        self.half_width_m = chassis.width_m / 2
        angles = np.array(scanner.beam_angles_rad(), dtype=np.float64)
        self._cos, self._sin = np.cos(angles), np.sin(angles)
        self._mount = (scanner.mount_x_m, scanner.mount_y_m)
        self._last_ranges: Sequence[float | None] | None = None
        self._last_points: tuple[np.ndarray, np.ndarray] | None = None
        self.max_speed_m_s = max_speed_m_s
        # The warning field does not shrink as the vehicle slows, or it would speed up again and brake
        # again in turn: sized once, for full speed.
        self.warning_distance_m = self.protective_distance_m(max_speed_m_s) + max_speed_m_s * safety.warning_time_s

    def stopping_distance_m(self, speed_m_s: float) -> float:
        s = self.safety
        return speed_m_s * s.reaction_time_s + speed_m_s * speed_m_s / (2.0 * s.stop_decel_m_s2)

    def protective_distance_m(self, speed_m_s: float) -> float:
        return self.stopping_distance_m(speed_m_s) + self.safety.protective_margin_m

    def points(self, ranges_m: Sequence[float | None]) -> tuple[np.ndarray, np.ndarray]:
        """The returns of a scan as body-frame x and y arrays (beams without a return left out)."""
        if ranges_m is self._last_ranges and self._last_points is not None:
            return self._last_points  # the same scan again: the motion group runs 10 times per scan
        if len(ranges_m) != len(self._cos):
            raise ValueError(f"a scan of {len(ranges_m)} beams for a scanner of {len(self._cos)}")
        r = np.array([np.nan if v is None else v for v in ranges_m], dtype=np.float64)
        hit = np.isfinite(r)
        points = self._mount[0] + r[hit] * self._cos[hit], self._mount[1] + r[hit] * self._sin[hit]
        # Kept only for a tuple (immutable): a list could be changed in place and still be `is` the same.
        self._last_ranges, self._last_points = (ranges_m, points) if isinstance(ranges_m, tuple) else (None, None)
        return points

    def evaluate(self, ranges_m: Sequence[float | None], twist: tuple[float, float, float],
                 intended: tuple[float, float, float],
                 pose: tuple[float, float, float] | None = None) -> FieldVerdict:
        """The verdict for the commanded twist now and the twist the navigation asks for (vx_m_s,
        vy_m_s, yaw_rate_rad_s each); with the pose estimate (x_m, y_m, yaw_rad) and a static map,
        the wide warning field sees the unexpected returns."""
        px, py = self.points(ranges_m)
        margin = self.safety.protective_margin_m
        speed = math.hypot(twist[0], twist[1])
        if speed >= MOVING_SPEED_M_S:
            unexpected = None
            if self.static_map is not None and pose is not None and px.size:
                wx, wy = self.static_map.to_world(px, py, *pose)
                unexpected = ~self.static_map.explained(wx, wy)
            return self._lane(px, py, twist[0] / speed, twist[1] / speed, speed, unexpected)
        if px.size and self._in_box(px, py, margin):
            return FieldVerdict(FieldState.PROTECTIVE, 0.0, 0.0)
        if abs(intended[2]) > TURNING_RATE_RAD_S or abs(twist[2]) > TURNING_RATE_RAD_S:
            reach = math.hypot(self.half_length_m, self.half_width_m) + margin  # the corners' circle
            if px.size and bool(np.any(np.hypot(px, py) < reach)):
                return FieldVerdict(FieldState.PROTECTIVE, 0.0, 0.0)
        intended_speed = math.hypot(intended[0], intended[1])
        if intended_speed < MOVING_SPEED_M_S:
            return FieldVerdict(FieldState.CLEAR, math.inf, None)
        # About to start: a start at the warning speed must not already need a protective stop.
        start_speed = min(intended_speed, max(self.safety.warning_speed_m_s, MOVING_SPEED_M_S))
        return self._lane(px, py, intended[0] / intended_speed, intended[1] / intended_speed, start_speed)

    def _in_box(self, px: np.ndarray, py: np.ndarray, margin: float) -> bool:
        return bool(np.any((np.abs(px) < self.half_length_m + margin) & (np.abs(py) < self.half_width_m + margin)))

    def _lane(self, px: np.ndarray, py: np.ndarray, ux: float, uy: float, speed_m_s: float,
              unexpected: np.ndarray | None = None) -> FieldVerdict:
        margin = self.safety.protective_margin_m
        # How far the footprint grown by the margin can travel along u before it touches each return:
        # exact for a box (slab test), so a wall beside a diagonal move is not taken for one ahead.
        travel = _box_travel_m(px, py, ux, uy, self.half_length_m + margin, self.half_width_m + margin)
        nearest = float(np.min(travel)) if travel.size else math.inf
        if nearest <= self.stopping_distance_m(speed_m_s):
            return FieldVerdict(FieldState.PROTECTIVE, 0.0, nearest)
        reach = self.warning_distance_m - margin
        # With a map, structure it explains (a wall at the lane's end, a shelf at a corner) does not
        # slow the vehicle: the route already stops short of it, and the protective field still guards.
        warned = travel[(travel <= reach) & (True if unexpected is None else unexpected)]
        if unexpected is not None and px.size:
            # The wide part, in the frame of travel: ahead of the footprint and up to warning_lateral_m
            # beside its lane.
            along = px * ux + py * uy
            lateral = np.abs(-px * uy + py * ux)
            hx, hy = self.half_length_m, self.half_width_m
            ahead = along - (hx * abs(ux) + hy * abs(uy))
            wide = hx * abs(uy) + hy * abs(ux) + margin + self.safety.warning_lateral_m
            beside = unexpected & (ahead > 0.0) & (ahead <= reach) & (lateral <= wide)
            warned = np.concatenate([warned, ahead[beside]])
        if warned.size:
            return FieldVerdict(FieldState.WARNING, self.safety.warning_speed_m_s, float(np.min(warned)))
        return FieldVerdict(FieldState.CLEAR, math.inf, nearest if math.isfinite(nearest) else None)


def _box_travel_m(px: np.ndarray, py: np.ndarray, ux: float, uy: float, half_x_m: float,
                  half_y_m: float) -> np.ndarray:
    """For each point, the distance a box centred at the origin (half extents half_x_m, half_y_m) moves
    along the unit direction (ux, uy) before the point lies in it: 0 if it already does, inf if never."""
    enter = np.zeros(px.shape)
    leave = np.full(px.shape, np.inf)
    for p, u, half in ((px, ux, half_x_m), (py, uy, half_y_m)):
        if abs(u) < 1e-12:
            outside = np.abs(p) > half
            leave = np.where(outside, -np.inf, leave)  # never enters along this axis
            continue
        a, b = (p - half) / u, (p + half) / u
        enter = np.maximum(enter, np.minimum(a, b))
        leave = np.minimum(leave, np.maximum(a, b))
    return np.where(leave >= enter, enter, np.inf)


class FieldLatch:
    """Holds a protective stop until the field has been clear for the restart delay; counts for telemetry."""

    def __init__(self, restart_delay_us: int) -> None:
        self.restart_delay_us = restart_delay_us
        self.stopping = False
        self.protective_stops = 0
        self.warnings = 0
        self.nearest_ahead_m: float | None = None  # the closest return in the lane seen while moving
        self._clear_since_us: int | None = None
        self.state = FieldState.CLEAR  # the last verdict's
        self.last_verdict: FieldVerdict | None = None

    def update(self, verdict: FieldVerdict, now_us: int) -> None:
        if verdict.state is FieldState.PROTECTIVE:
            if not self.stopping:
                self.protective_stops += 1
            self.stopping = True
            self._clear_since_us = None
        elif self.stopping:
            if self._clear_since_us is None:
                self._clear_since_us = now_us
            elif now_us - self._clear_since_us >= self.restart_delay_us:
                self.stopping = False
                self._clear_since_us = None
        if verdict.state is FieldState.WARNING and self.state is FieldState.CLEAR:
            self.warnings += 1
        self.state = verdict.state
        self.last_verdict = verdict
        near = verdict.nearest_ahead_m
        if near is not None and (self.nearest_ahead_m is None or near < self.nearest_ahead_m):
            self.nearest_ahead_m = near
