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
# Up to this many returns the moving fields are computed on plain floats: on a small scan (the MX-1's
# 24 beams) numpy's per-call overhead was most of the motion group's time (issue 4). Both ways give
# the same bits (tests/onboard/test_protective_field.py compares them).
PLAIN_FLOAT_MAX_RETURNS = 64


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
        self._point_list_source: np.ndarray | None = None
        self._point_lists_cache: tuple[list[float], list[float]] = ([], [])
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
            use_map = self.static_map is not None and pose is not None and px.size
            return self._lane(px, py, twist[0] / speed, twist[1] / speed, speed, pose if use_map else None)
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
              pose: tuple[float, float, float] | None = None) -> FieldVerdict:
        """With `pose` (and the static map), the wide warning field and the map's test of which returns
        it explains; without, the lane alone."""
        if px.size <= PLAIN_FLOAT_MAX_RETURNS:
            return self._lane_floats(px, py, ux, uy, speed_m_s, pose)
        margin = self.safety.protective_margin_m
        # How far the footprint grown by the margin can travel along u before it touches each return:
        # exact for a box (slab test), so a wall beside a diagonal move is not taken for one ahead.
        travel = _box_travel_m(px, py, ux, uy, self.half_length_m + margin, self.half_width_m + margin)
        nearest = float(np.min(travel)) if travel.size else math.inf
        if nearest <= self.stopping_distance_m(speed_m_s):
            return FieldVerdict(FieldState.PROTECTIVE, 0.0, nearest)
        reach = self.warning_distance_m - margin
        in_reach = travel <= reach
        if pose is None or self.static_map is None or not px.size:
            warned = travel[in_reach]
        else:
            # The wide part, in the frame of travel: ahead of the footprint and up to warning_lateral_m
            # beside its lane.
            along = px * ux + py * uy
            lateral = np.abs(-px * uy + py * ux)
            hx, hy = self.half_length_m, self.half_width_m
            ahead = along - (hx * abs(ux) + hy * abs(uy))
            wide = hx * abs(uy) + hy * abs(ux) + margin + self.safety.warning_lateral_m
            near_lane = (ahead > 0.0) & (ahead <= reach) & (lateral <= wide)
            # With a map, structure it explains (a wall at the lane's end, a shelf at a corner) does not
            # slow the vehicle: the route already stops short of it, and the protective field still
            # guards. The map is asked only about the returns that could warn (the test is per point,
            # so the answer is the same as over the whole scan; it was half the motion group's time).
            unexpected = np.zeros(px.shape, dtype=bool)
            candidates = np.flatnonzero(in_reach | near_lane)
            if candidates.size:
                wx, wy = self.static_map.to_world(px[candidates], py[candidates], *pose)
                unexpected[candidates] = ~self.static_map.explained(wx, wy)
            warned = np.concatenate([travel[in_reach & unexpected], ahead[unexpected & near_lane]])
        if warned.size:
            return FieldVerdict(FieldState.WARNING, self.safety.warning_speed_m_s, float(np.min(warned)))
        return FieldVerdict(FieldState.CLEAR, math.inf, nearest if math.isfinite(nearest) else None)


    def _lane_floats(self, px_array: np.ndarray, py_array: np.ndarray, ux: float, uy: float, speed_m_s: float,
                     pose: tuple[float, float, float] | None) -> FieldVerdict:
        """`_lane` on plain floats, for a small scan: the same operations per return in the same order."""
        px, py = self._point_lists(px_array, py_array)
        margin = self.safety.protective_margin_m
        travel = _box_travel_floats(px, py, ux, uy, self.half_length_m + margin, self.half_width_m + margin)
        nearest = _min_as_numpy(travel) if travel else math.inf
        if nearest <= self.stopping_distance_m(speed_m_s):
            return FieldVerdict(FieldState.PROTECTIVE, 0.0, nearest)
        reach = self.warning_distance_m - margin
        static_map = self.static_map
        if pose is None or static_map is None or not px:
            warned = [t for t in travel if t <= reach]
        else:
            hx, hy = self.half_length_m, self.half_width_m
            front = hx * abs(ux) + hy * abs(uy)
            wide = hx * abs(uy) + hy * abs(ux) + margin + self.safety.warning_lateral_m
            # One pass over the returns: which could warn (in reach of the lane, or near it ahead), in
            # index order; the map is asked about those only.
            candidates: list[int] = []
            in_reach: list[bool] = []
            ahead: list[float] = []
            near_lane: list[bool] = []
            for i, (x, y, t) in enumerate(zip(px, py, travel, strict=True)):
                a = (x * ux + y * uy) - front
                near = a > 0.0 and a <= reach and abs(-x * uy + y * ux) <= wide
                inside = t <= reach
                if inside or near:
                    candidates.append(i)
                    in_reach.append(inside)
                    ahead.append(a)
                    near_lane.append(near)
            warned = []
            if candidates:
                # `static_map.to_world` on the candidates, as plain floats: the same expressions element
                # by element, ((x + c px) - s py, (y + s px) + c py), without eight numpy calls.
                x0, y0, yaw = pose
                c, s = math.cos(yaw), math.sin(yaw)
                wx = [x0 + c * px[i] - s * py[i] for i in candidates]
                wy = [y0 + s * px[i] + c * py[i] for i in candidates]
                explained = static_map.explained(np.array(wx, dtype=np.float64),
                                                 np.array(wy, dtype=np.float64)).tolist()
                # The travels first, then the distances ahead, each in index order (as over the whole scan).
                warned = [travel[i] for i, r, e in zip(candidates, in_reach, explained, strict=True) if r and not e]
                warned += [a for a, n, e in zip(ahead, near_lane, explained, strict=True) if n and not e]
        if warned:
            return FieldVerdict(FieldState.WARNING, self.safety.warning_speed_m_s, _min_as_numpy(warned))
        return FieldVerdict(FieldState.CLEAR, math.inf, nearest if math.isfinite(nearest) else None)

    def _point_lists(self, px: np.ndarray, py: np.ndarray) -> tuple[list[float], list[float]]:
        """The points as lists, converted once per scan (the motion group runs 10 times per scan)."""
        if self._point_list_source is not px:
            self._point_list_source, self._point_lists_cache = px, (px.tolist(), py.tolist())
        return self._point_lists_cache


def _box_travel_floats(px: list[float], py: list[float], ux: float, uy: float, half_x_m: float,
                       half_y_m: float) -> list[float]:
    """`_box_travel_m` on plain floats: the same operations per point in the same order, with numpy's
    rule for np.minimum and np.maximum on equal values (they return the second operand: the sign of a
    zero can depend on it), so the same bits."""
    use_x, use_y = abs(ux) >= 1e-12, abs(uy) >= 1e-12
    inf = math.inf
    out = []
    if use_x and use_y:
        # The usual case, the loop below with both axes in use, unrolled: after the x axis the leave
        # distance is its high end (inf < high never holds but for high = inf, which it then is).
        for x, y in zip(px, py, strict=True):
            a, b = (x - half_x_m) / ux, (x + half_x_m) / ux
            low = a if a < b else b
            leave = a if a > b else b
            enter = 0.0 if low < 0.0 else low
            a, b = (y - half_y_m) / uy, (y + half_y_m) / uy
            low = a if a < b else b
            high = a if a > b else b
            if not enter > low:
                enter = low
            if not leave < high:
                leave = high
            out.append(enter if leave >= enter else inf)
        return out
    for x, y in zip(px, py, strict=True):
        enter, leave = 0.0, inf
        if use_x:
            a, b = (x - half_x_m) / ux, (x + half_x_m) / ux
            low, high = (a if a < b else b), (a if a > b else b)
            enter = enter if enter > low else low
            leave = leave if leave < high else high
        elif abs(x) > half_x_m:
            leave = -inf  # never enters along this axis
        if use_y:
            a, b = (y - half_y_m) / uy, (y + half_y_m) / uy
            low, high = (a if a < b else b), (a if a > b else b)
            enter = enter if enter > low else low
            leave = leave if leave < high else high
        elif abs(y) > half_y_m:
            leave = -inf
        out.append(enter if leave >= enter else inf)
    return out


def _min_as_numpy(values: list[float]) -> float:
    """min(values) as float(np.min(values)) gives it: they differ at most in the sign of a zero
    (equal values, which Python's min takes first and numpy's reduction need not)."""
    low = min(values)
    return float(np.min(np.array(values, dtype=np.float64))) if low == 0.0 else low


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
