"""The site's fixed structure tells expected scanner returns (shelves, walls) from unexpected ones."""

from __future__ import annotations

import math

import numpy as np

from onboard.static_map import EXPLAINED_WITHIN_M, StaticMap

# one 3.0 x 0.8 m shelf at (5, 5) turned 90 degrees, on a 10 x 10 m floor
MAP = StaticMap([(5.0, 5.0, 1.5, 0.4, math.pi / 2)], (10.0, 10.0))


def explained(*points: tuple[float, float]) -> list[bool]:
    xs, ys = np.array([p[0] for p in points]), np.array([p[1] for p in points])
    return [bool(v) for v in MAP.explained(xs, ys)]


def test_returns_on_the_rotated_shelf_faces_and_on_the_walls_are_expected() -> None:
    assert explained((5.4, 5.0), (5.0, 6.5), (4.6 - EXPLAINED_WITHIN_M / 2, 4.0)) == [True, True, True]
    assert explained((0.05, 3.0), (9.95, 9.0), (4.0, 9.9)) == [True, True, True]


def test_returns_in_the_open_are_unexpected() -> None:
    assert explained((5.0 + 0.4 + 2 * EXPLAINED_WITHIN_M, 5.0), (5.0, 6.5 + 0.3), (2.0, 2.0)) == [False] * 3


def test_body_frame_points_go_to_the_world_with_the_pose() -> None:
    wx, wy = MAP.to_world(np.array([1.0]), np.array([0.0]), 2.0, 3.0, math.pi / 2)
    assert (round(float(wx[0]), 9), round(float(wy[0]), 9)) == (2.0, 4.0)
