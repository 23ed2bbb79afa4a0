"""The site's fixed structure as the vehicle knows it: walls, shelves and stations from the layout file
(commissioning data, like the map of floor codes).

It tells the warning field which scanner returns are expected (a shelf face along an aisle, the
wall at the end of a lane) and which are not (a person, a pallet left in the way): only the
unexpected ones slow the vehicle early. The protective field never asks the map: what is in the
lane stops the vehicle, whatever the map says.
"""

from __future__ import annotations

import math

import numpy as np

from interfaces.layout import Layout

EXPLAINED_WITHIN_M = 0.15  # a return this close to mapped structure is that structure (noise, pose error)


class StaticMap:
    def __init__(self, boxes: list[tuple[float, float, float, float, float]],
                 floor_size_m: tuple[float, float]) -> None:
        """`boxes`: (centre x, centre y, half length, half width, yaw) of each fixed obstacle, metres and rad."""
        b = np.array(boxes, dtype=np.float64).reshape(-1, 5)
        self._cx, self._cy, self._hx, self._hy = b[:, 0:1], b[:, 1:2], b[:, 2:3], b[:, 3:4]
        self._cos, self._sin = np.cos(b[:, 4:5]), np.sin(b[:, 4:5])
        self.floor_size_m = floor_size_m

    @classmethod
    def from_layout(cls, layout: Layout) -> StaticMap:
        boxes = [(s.center_xy_m[0], s.center_xy_m[1], s.size_xy_m[0] / 2, s.size_xy_m[1] / 2, s.yaw_rad)
                 for s in (*layout.shelves, *layout.stations)]
        return cls(boxes, layout.floor_size_m)

    def explained(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """For each world point, whether mapped structure (or the walls around the floor) explains it."""
        w, h = self.floor_size_m
        to_wall = np.minimum(np.minimum(x_m, w - x_m), np.minimum(y_m, h - y_m))
        near: np.ndarray = to_wall < EXPLAINED_WITHIN_M
        if self._cx.size and x_m.size:
            dx, dy = x_m[None, :] - self._cx, y_m[None, :] - self._cy
            lx = np.abs(self._cos * dx + self._sin * dy) - self._hx
            ly = np.abs(-self._sin * dx + self._cos * dy) - self._hy
            distance = np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0))
            near |= np.any(distance < EXPLAINED_WITHIN_M, axis=0)
        return near

    def to_world(self, px: np.ndarray, py: np.ndarray, x_m: float, y_m: float,
                 yaw_rad: float) -> tuple[np.ndarray, np.ndarray]:
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        return x_m + c * px - s * py, y_m + s * px + c * py
