"""Loads standing on the warehouse floor (racks under shelves, at stations), as plain bookkeeping.

A load has no PyBullet body: a rack stands on legs over the aisle floor and a lift AGV drives under it,
so it is never in the way of a chassis. What the plant needs is where each load stands and how much
it weighs, so that a lift raising under it can take it (and the chassis carry its mass) and a lift
lowering puts it down again where the vehicle stands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class FloorLoad:
    load_id: int
    mass_kg: float
    x_m: float
    y_m: float


class FloorLoads:
    def __init__(self) -> None:
        self.on_floor: dict[int, FloorLoad] = {}
        self._next_id = 1

    def place(self, x_m: float, y_m: float, mass_kg: float) -> int:
        """A new load appears at (x, y), e.g. a task's rack at its source node. Returns its id."""
        if mass_kg < 0.0:
            raise ValueError(f"a load cannot weigh {mass_kg} kg")
        load_id = self._next_id
        self._next_id += 1
        self.on_floor[load_id] = FloorLoad(load_id, mass_kg, x_m, y_m)
        return load_id

    def take_at(self, x_m: float, y_m: float, radius_m: float) -> tuple[int, float] | None:
        """Lift the nearest load within `radius_m` of (x, y) off the floor: (id, mass) or None.
        Ties go to the older load, so the result does not depend on dictionary order."""
        best: FloorLoad | None = None
        best_d = radius_m
        for load in self.on_floor.values():
            d = math.hypot(load.x_m - x_m, load.y_m - y_m)
            if d <= best_d and (best is None or d < best_d or load.load_id < best.load_id):
                best, best_d = load, d
        if best is None:
            return None
        del self.on_floor[best.load_id]
        return best.load_id, best.mass_kg

    def put(self, load_id: int, mass_kg: float, x_m: float, y_m: float) -> None:
        """A carried load is set down at (x, y)."""
        if load_id in self.on_floor:
            raise ValueError(f"load {load_id} is already on the floor")
        self.on_floor[load_id] = FloorLoad(load_id, mass_kg, x_m, y_m)
