"""Battery decisions of the live fleet: state-of-charge prediction with seed 000's energy model
(`dispatch/energy.py`, eqs. 17-19 and 32) and the swap stations' queues.

The invariant: after any task, a vehicle can still drive to the nearest swap station and arrive there
with its SoC at or above `soc_threshold` plus a standby reserve (`swap_reserve_s` of the idle current, for
a queue at the station). A task that would break it is not given: the vehicle goes to swap first.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass

from fleet_manager.config import FleetConfig, SwapStationSpec
from fleet_manager.dispatch.energy import predicted_charge_as, travel_charge_as
from fleet_manager.dispatch.shop_floor import PAPER_SHOP_FLOOR, ShopFloor
from fleet_manager.graph import RoadGraph


def energy_model(config: FleetConfig) -> ShopFloor:
    """The paper's model with this fleet's vehicle: its mass, pack and edge speed (eq. 17 scales with v)."""
    return dataclasses.replace(PAPER_SHOP_FLOOR, vehicle_mass_kg=config.vehicle_mass_kg,
                               speed_m_s=config.max_speed_m_s, battery_capacity_ah=config.battery_capacity_ah,
                               soc_threshold=config.soc_threshold)


@dataclass(frozen=True)
class SocForecast:
    soc_now: float
    soc_at_drop: float  # after the task (eq. 32 plus standby)
    soc_at_station: float | None  # after the task and the trip to the nearest station; None: none reachable
    floor: float  # what the vehicle must keep (at the station, or at the drop where the fleet has none)
    station: str | None  # the nearest station from the drop node
    ok: bool  # the vehicle may take the task


class BatteryPlanner:
    """SoC prediction (fractions of the pack, 0..1) on the road graph's lane lengths."""

    def __init__(self, config: FleetConfig, graph: RoadGraph) -> None:
        self.config = config
        self.graph = graph
        self.shop = energy_model(config)
        self.capacity_as = self.shop.battery_capacity_as
        for station in config.swap_stations:
            if not graph.has_node(station.node_id):
                raise ValueError(f"swap station node {station.node_id!r} is not in the layout")

    @property
    def floor(self) -> float:
        """The SoC a vehicle must still have on arriving at a station."""
        reserve_as = self.config.standby_current_a * self.config.swap_reserve_s
        return self.config.soc_threshold + reserve_as / self.capacity_as

    def _leg_charge_as(self, distance_m: float, payload_kg: float) -> float:
        """Eq. (19) for the leg plus the standby current over its travel time."""
        drive_s = distance_m / self.shop.speed_m_s
        return travel_charge_as(self.shop, distance_m, payload_kg) + self.config.standby_current_a * drive_s

    def nearest_station(self, node: str) -> tuple[SwapStationSpec, float] | None:
        """The station with the shortest route from `node` (ties by node id), and the route's length."""
        best: tuple[float, str, SwapStationSpec] | None = None
        for station in self.config.swap_stations:
            path = self.graph.shortest_path(node, station.node_id)
            if path is None:
                continue
            key = (self.graph.path_length_m(path), station.node_id, station)
            if best is None or key[:2] < best[:2]:
                best = key
        return None if best is None else (best[2], best[0])

    def soc_at_station_from(self, node: str, soc_now: float) -> float | None:
        """SoC on arrival at the nearest station, driving empty from `node`; None without a reachable one."""
        nearest = self.nearest_station(node)
        if nearest is None:
            return None
        return soc_now - self._leg_charge_as(nearest[1], 0.0) / self.capacity_as

    def forecast(self, soc_now: float, empty_m: float, loaded_m: float, drop_node: str,
                 handling_s: float = 4.0) -> SocForecast:
        """Eq. (32) for `empty_m` to the pick and `loaded_m` with the payload, the standby draw over the drive
        and the load handling, then the trip empty to the nearest station."""
        shop = self.shop
        charge_as = predicted_charge_as(shop, soc_now * self.capacity_as, empty_m, loaded_m, self.config.payload_kg)
        drive_s = (empty_m + loaded_m) / shop.speed_m_s
        charge_as -= self.config.standby_current_a * (drive_s + handling_s)
        soc_at_drop = charge_as / self.capacity_as
        nearest = self.nearest_station(drop_node)
        if not self.config.swap_stations:  # no station: the task itself must end above the floor
            return SocForecast(soc_now, soc_at_drop, None, self.floor, None, soc_at_drop >= self.floor)
        if nearest is None:
            return SocForecast(soc_now, soc_at_drop, None, self.floor, None, False)
        soc_at_station = soc_at_drop - self._leg_charge_as(nearest[1], 0.0) / self.capacity_as
        return SocForecast(soc_now, soc_at_drop, soc_at_station, self.floor, nearest[0].node_id,
                           soc_at_station >= self.floor)


@dataclass
class StationQueue:
    """One station's bookings: at most `capacity` vehicles swapping (or on their way), the rest waiting FIFO."""

    spec: SwapStationSpec
    active: list[str] = dataclasses.field(default_factory=list)
    waiting: deque[str] = dataclasses.field(default_factory=deque)

    def request(self, vehicle: str) -> None:
        if vehicle not in self.active and vehicle not in self.waiting:
            self.waiting.append(vehicle)

    def admit(self) -> list[str]:
        """Vehicles that may go now (head of the queue, while a slot is free)."""
        admitted: list[str] = []
        while self.waiting and len(self.active) < self.spec.capacity:
            vehicle = self.waiting.popleft()
            self.active.append(vehicle)
            admitted.append(vehicle)
        return admitted

    def release(self, vehicle: str) -> None:
        if vehicle in self.active:
            self.active.remove(vehicle)
        if vehicle in self.waiting:
            self.waiting.remove(vehicle)

    def holds(self, vehicle: str) -> bool:
        return vehicle in self.active or vehicle in self.waiting
