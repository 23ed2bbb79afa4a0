"""The scanner's protective and warning fields, on synthetic scans with known geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from interfaces.vehicle import DEFAULT_VEHICLE_FILE, load_vehicle
from onboard import protective_field
from onboard.protective_field import FieldLatch, FieldState, FieldVerdict, ProtectiveField
from onboard.static_map import StaticMap

SPEC = load_vehicle(DEFAULT_VEHICLE_FILE)
ANGLES = SPEC.scanner.beam_angles_rad()
STILL = (0.0, 0.0, 0.0)


def field() -> ProtectiveField:
    return ProtectiveField(SPEC.safety, SPEC.chassis, SPEC.scanner, SPEC.limits.max_speed_m_s)


def scan_of(*points: tuple[float, float]) -> list[float | None]:
    """A scan that sees each body-frame point on the beam nearest its bearing (scanner at the centre)."""
    ranges: list[float | None] = [None] * len(ANGLES)
    for x, y in points:
        bearing = math.atan2(y, x)
        beam = min(range(len(ANGLES)), key=lambda i: abs(math.remainder(ANGLES[i] - bearing, math.tau)))
        r = math.hypot(x, y)
        current = ranges[beam]
        ranges[beam] = r if current is None else min(current, r)
    return ranges


def test_stopping_distance_is_reaction_plus_braking() -> None:
    f = field()
    s = SPEC.safety
    assert f.stopping_distance_m(1.0) == pytest.approx(1.0 * s.reaction_time_s + 1.0 / (2 * s.stop_decel_m_s2))
    assert f.warning_distance_m == pytest.approx(f.protective_distance_m(1.0) + 1.0 * s.warning_time_s)


@pytest.mark.parametrize(
    ("ahead_m", "state"),
    [(0.5, FieldState.PROTECTIVE), (1.5, FieldState.WARNING), (3.0, FieldState.CLEAR)],
)
def test_a_return_ahead_at_full_speed_stops_slows_or_passes(ahead_m: float, state: FieldState) -> None:
    f = field()
    # a person straight ahead, ahead_m beyond the front of the 0.8 m long chassis
    verdict = f.evaluate(scan_of((0.4 + ahead_m, 0.0)), (1.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    assert verdict.state is state
    if state is not FieldState.CLEAR:  # no beam points straight ahead: the nearest one is 7.6 degrees off
        assert verdict.nearest_ahead_m == pytest.approx(ahead_m - SPEC.safety.protective_margin_m, abs=0.03)
    assert verdict.speed_limit_m_s == {FieldState.PROTECTIVE: 0.0, FieldState.WARNING: SPEC.safety.warning_speed_m_s,
                                       FieldState.CLEAR: math.inf}[state]


def test_the_lane_follows_the_direction_of_travel_not_the_heading() -> None:
    f = field()
    ahead = scan_of((1.0, 0.0))  # 0.6 m in front of the nose
    sideways = (0.0, 1.0, 0.0)  # a Mecanum vehicle driving to its left
    assert f.evaluate(ahead, sideways, sideways).state is FieldState.CLEAR
    left = scan_of((0.0, 0.3 + 0.5))  # 0.5 m off its left side
    assert f.evaluate(left, sideways, sideways).state is FieldState.PROTECTIVE
    assert f.evaluate(left, (1.0, 0.0, 0.0), (1.0, 0.0, 0.0)).state is FieldState.CLEAR


def test_a_return_beside_the_lane_does_not_stop_the_vehicle() -> None:
    f = field()
    beside = scan_of((1.0, 0.3 + SPEC.safety.protective_margin_m + 0.2))
    assert f.evaluate(beside, (1.0, 0.0, 0.0), (1.0, 0.0, 0.0)).state is FieldState.CLEAR


def test_standing_the_vehicle_neither_starts_nor_turns_into_someone() -> None:
    f = field()
    touching = scan_of((0.5, 0.0))  # 0.1 m from the nose: inside footprint + margin
    assert f.evaluate(touching, STILL, STILL).state is FieldState.PROTECTIVE
    at_corner = scan_of((0.0, 0.55))  # outside the box and its margin, inside the circle the corners sweep
    assert f.evaluate(at_corner, STILL, STILL).state is FieldState.CLEAR
    assert f.evaluate(at_corner, STILL, (0.0, 0.0, 0.5)).state is FieldState.PROTECTIVE
    close_ahead = scan_of((0.4 + 0.2, 0.0))  # 0.2 m ahead: a start at the warning speed needs 0.24 m
    assert f.evaluate(close_ahead, STILL, (1.0, 0.0, 0.0)).state is FieldState.PROTECTIVE
    assert f.evaluate(close_ahead, STILL, (-1.0, 0.0, 0.0)).state is FieldState.CLEAR  # backing away is fine


def test_a_scan_of_the_wrong_size_is_refused() -> None:
    with pytest.raises(ValueError, match="beams"):
        field().evaluate([1.0] * 3, STILL, STILL)


def test_the_latch_holds_the_stop_until_the_field_stayed_clear() -> None:
    latch = FieldLatch(restart_delay_us=1_000_000)
    stop = FieldVerdict(FieldState.PROTECTIVE, 0.0, 0.3)
    clear = FieldVerdict(FieldState.CLEAR, math.inf, None)
    latch.update(stop, 0)
    assert latch.stopping and latch.protective_stops == 1
    latch.update(clear, 100_000)
    latch.update(clear, 1_099_999)
    assert latch.stopping
    latch.update(stop, 1_099_999)  # back in the field: the clear time starts again
    latch.update(clear, 1_200_000)
    latch.update(clear, 2_200_000)
    assert not latch.stopping and latch.protective_stops == 1
    assert latch.nearest_ahead_m == 0.3


def test_the_wide_warning_field_slows_for_someone_beside_the_lane_but_not_for_a_mapped_shelf() -> None:
    # Driving east along y = 5 at full speed; 1.2 m ahead and 1.0 m to the left is a shelf face or a person.
    pose = (5.0, 5.0, 0.0)
    side = scan_of((0.4 + 1.2, 1.0))
    shelf = StaticMap([(6.6, 6.4, 1.5, 0.4, 0.0)], (20.0, 20.0))  # its south face at y = 6.0
    nothing = StaticMap([], (20.0, 20.0))
    fast = (1.0, 0.0, 0.0)
    mapped = ProtectiveField(SPEC.safety, SPEC.chassis, SPEC.scanner, 1.0, shelf)
    open_floor = ProtectiveField(SPEC.safety, SPEC.chassis, SPEC.scanner, 1.0, nothing)
    assert mapped.evaluate(side, fast, fast, pose).state is FieldState.CLEAR
    assert open_floor.evaluate(side, fast, fast, pose).state is FieldState.WARNING
    assert open_floor.evaluate(side, fast, fast).state is FieldState.CLEAR  # without a pose: the lane only
    assert field().evaluate(side, fast, fast, pose).state is FieldState.CLEAR  # without a map: the lane only


def test_a_wall_beside_a_diagonal_start_is_not_in_the_way() -> None:
    # Standing at a lane end with a wall 0.35 m in front of the nose, about to move north-east
    # (a corner blend): the swept box clears the wall by far more than a start needs.
    wall = scan_of(*[(0.77, y) for y in (-0.3, -0.1, 0.1, 0.33, 0.6)])
    verdict = field().evaluate(wall, STILL, (0.15, 0.27, 0.0))
    assert verdict.state is not FieldState.PROTECTIVE
    # straight at it: 0.2 m of travel left, enough for a start at 0.3 m/s (0.09 m), not for 1 m/s
    assert field().evaluate(wall, STILL, (0.3, 0.0, 0.0)).state is FieldState.WARNING
    assert field().evaluate(wall, (1.0, 0.0, 0.0), (1.0, 0.0, 0.0)).state is FieldState.PROTECTIVE


def _bits(v: FieldVerdict) -> tuple[str, str, str | None]:
    """A verdict down to the bits of its floats (float.hex keeps the sign of a zero)."""
    return str(v.state), float(v.speed_limit_m_s).hex(), None if v.nearest_ahead_m is None else \
        float(v.nearest_ahead_m).hex()


def test_the_plain_float_lane_gives_the_numpy_lane_bit_for_bit() -> None:
    # Random small scans around the vehicle, among mapped shelves, in random and in axis-parallel
    # directions (one axis skipped by the slab test), plus returns exactly on the margin-grown box's
    # edges (a zero travel whose sign comes from numpy's tie rules): every verdict must match.
    rng = np.random.default_rng(4)
    shelves = StaticMap([(6.6, 6.4, 1.5, 0.4, 0.0), (3.0, 4.0, 0.5, 0.5, 0.7), (8.0, 3.0, 2.0, 0.3, -0.2)],
                        (20.0, 20.0))
    f = ProtectiveField(SPEC.safety, SPEC.chassis, SPEC.scanner, SPEC.limits.max_speed_m_s, shelves)
    margin = SPEC.safety.protective_margin_m
    edge_x, edge_y = f.half_length_m + margin, f.half_width_m + margin
    directions = [(1.0, 0.0), (0.0, -1.0), (-1.0, 0.0)] + [
        (math.cos(a), math.sin(a)) for a in rng.uniform(-math.pi, math.pi, 60)]
    states = set()
    for i, (ux, uy) in enumerate(directions):
        n = int(rng.integers(0, 30))
        px, py = rng.uniform(-4.0, 4.0, n), rng.uniform(-4.0, 4.0, n)
        if i % 4 == 0:  # returns on the box's edges, both signs
            px = np.concatenate([px, [edge_x, -edge_x, 0.3, -0.2]])
            py = np.concatenate([py, [0.1, -0.1, edge_y, -edge_y]])
        speed = float(rng.uniform(0.05, 1.0))
        pose = (float(rng.uniform(2.0, 9.0)), float(rng.uniform(2.0, 7.0)), float(rng.uniform(-math.pi, math.pi)))
        for with_pose in (pose, None):
            floats = f._lane_floats(px, py, ux, uy, speed, with_pose)
            saved = protective_field.PLAIN_FLOAT_MAX_RETURNS
            protective_field.PLAIN_FLOAT_MAX_RETURNS = -1  # the numpy path for any scan
            try:
                arrays = f._lane(px, py, ux, uy, speed, with_pose)
            finally:
                protective_field.PLAIN_FLOAT_MAX_RETURNS = saved
            assert _bits(floats) == _bits(arrays), (i, with_pose)
            states.add(floats.state)
    assert states == set(FieldState)  # every verdict was exercised


def test_the_plain_float_box_travel_keeps_numpy_s_signed_zeros() -> None:
    # On the edge the entry distance is a zero; which zero comes out depends on np.maximum's tie rule.
    px = np.array([0.6, -0.6, 0.6, 0.0, 2.0, -3.0])
    py = np.array([0.0, 0.4, -0.4, 0.4, 0.0, 0.2])
    for ux, uy in ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (0.6, -0.8), (-0.8, 0.6)):
        expected = protective_field._box_travel_m(px, py, ux, uy, 0.6, 0.4)
        got = protective_field._box_travel_floats(px.tolist(), py.tolist(), ux, uy, 0.6, 0.4)
        assert [v.hex() for v in got] == [float(v).hex() for v in expected], (ux, uy)
