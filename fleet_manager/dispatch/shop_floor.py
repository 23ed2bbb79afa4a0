"""Seed 000's shop floor as data: stations, swap station, AGV and battery parameters, task generation rule and
the nine evaluation scenarios. Every number the dispatch model uses is here (docs/decisions.md, 'Dispatch
model of seed 000', for the ones the paper leaves open)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True, slots=True)
class Point:
    name: str
    x_m: float
    y_m: float


def manhattan_m(a: Point, b: Point) -> float:
    return abs(a.x_m - b.x_m) + abs(a.y_m - b.y_m)


# Fig. 7 of the paper shows the floor but gives no coordinates. Our choice: a 48 m x 24 m floor, two warehouses
# on the west wall, ten machines in two rows of five 8 m apart, the battery swap station in the central aisle.
# The mean Manhattan distance between two distinct stations is 26.3 m (decision 'Dispatch model of seed 000').
_WAREHOUSES = (Point("W1", 2.0, 4.0), Point("W2", 2.0, 20.0))
_MACHINES = tuple(Point(f"M{i + 1 + 5 * row}", 12.0 + 8.0 * i, 4.0 + 16.0 * row) for row in range(2) for i in range(5))


@dataclass(frozen=True, slots=True)
class ShopFloor:
    """Load/unload stations (tasks pick and drop at these), the swap station, the vehicles and the task rule."""

    stations: tuple[Point, ...] = _WAREHOUSES + _MACHINES
    swap_station: Point = Point("SWAP", 24.0, 12.0)
    # AGV (Table 4)
    vehicle_mass_kg: float = 1310.0
    speed_m_s: float = 0.5
    battery_capacity_ah: float = 6.0
    soc_threshold: float = 0.05
    swap_time_s: float = 120.0
    handling_time_s: float = 20.0  # Lt, each of loading and unloading
    # eq. (17): ew = v ((Ws + w) * slope + constant) / Vml, read as pack current in A (decision 21)
    energy_slope_a_per_kg: float = 0.007275
    energy_constant_a: float = 1.93645
    # task rule (section 5.1, eqs. 39-41)
    part_weights_kg: tuple[float, ...] = (200.0, 400.0, 600.0, 800.0, 1000.0)
    due_date_factor: float = 3.0  # df: not given in the paper (decision)
    # start of every instance (not given in the paper): AGVs at the swap station, SoC uniform in this range
    initial_soc_range: tuple[float, float] = (0.5, 1.0)
    distances_m: tuple[tuple[float, ...], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        pts = self.points
        object.__setattr__(self, "distances_m", tuple(tuple(manhattan_m(a, b) for b in pts) for a in pts))

    @property
    def points(self) -> tuple[Point, ...]:
        """Stations 0..m-1, then the swap station at index m (`swap_index`)."""
        return (*self.stations, self.swap_station)

    @property
    def swap_index(self) -> int:
        return len(self.stations)

    @property
    def battery_capacity_as(self) -> float:
        return self.battery_capacity_ah * 3600.0

    @property
    def reserve_as(self) -> float:
        """Constraint (6): the charge no vehicle may go below (Bc x Bl)."""
        return self.battery_capacity_as * self.soc_threshold


PAPER_SHOP_FLOOR = ShopFloor()

# Section 5.3: (q AGVs, lambda = mean inter-arrival time in s), ten instances of 500 tasks each.
SCENARIOS: tuple[tuple[int, float], ...] = tuple((q, lam) for q in (3, 4, 5) for lam in (80.0, 100.0, 120.0))
INSTANCES_PER_SCENARIO = 10
TASKS_PER_INSTANCE = 500
