"""A battery swap station's own controller: the plant side of a swap.

A site's swap station is a machine of its own, with its own PLC. It does not talk to the vehicle's
computer, and it does not read the fleet manager's orders: it sees the vehicle on its dock. Here it
sees what its docking sensors would: the plant's ground truth of each chassis (`AgvBody` pose and
velocity), never the onboard state (the bench must not tell it about actions).

Docked: the chassis centre within `dock_tolerance_m` of the station node (a few cm: the dock's
guides and its presence sensor) and its speed below `DOCKED_SPEED_M_S`. A vehicle that *arrives* on
the dock (was seen off it before; one that starts there is not served) and stays docked for the
station's `swap_time_s` gets a new pack: `BmsNode.swap_battery(serial, new_pack_soc)`. It is served
once per stay: it must leave the dock before it can be served again. A vehicle that leaves before the
swap time is up keeps its old pack (the exchange is abandoned; the vehicle's batterySwap action then
fails on its own timeout).

The vehicle learns of the swap only through its BMS (onboard/battery_swap.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from firmware_sim.plant import AgvBody
from firmware_sim.sensor_nodes import BmsNode

DOCK_TOLERANCE_M = 0.10  # the dock's guides centre the chassis within this; the vehicle stops within 0.05 m
DOCKED_SPEED_M_S = 0.02  # below this the chassis counts as standing
CYCLE_US = 100_000  # the station PLC's scan cycle


@dataclass(frozen=True)
class StationVehicle:
    """A vehicle the station can serve: its chassis (what the station sees) and its pack (what it swaps)."""

    serial: str
    body: AgvBody
    bms: BmsNode


@dataclass(frozen=True)
class SwapRecord:
    time_s: float
    serial: str
    pack_serial: str
    soc_before: float  # the old pack's state of charge, 0..1
    dock_offset_m: float  # chassis centre to the station node when the vehicle docked


@dataclass
class _Stay:
    since_us: int
    offset_m: float
    served: bool = False


@dataclass
class SwapStation:
    """One station at (x_m, y_m); `step` runs its scan cycle (call it at any rate: it acts every CYCLE_US)."""

    node_id: str
    x_m: float
    y_m: float
    swap_time_s: float
    vehicles: Sequence[StationVehicle]
    new_pack_soc: float = 1.0
    dock_tolerance_m: float = DOCK_TOLERANCE_M
    swaps: list[SwapRecord] = field(default_factory=list)
    _stays: dict[str, _Stay] = field(default_factory=dict)
    _seen_off_dock: set[str] = field(default_factory=set)
    _packs: int = 0

    def docked(self, body: AgvBody) -> float | None:
        """The chassis's offset from the dock if it stands docked, else None."""
        offset_m = math.hypot(body.x_m - self.x_m, body.y_m - self.y_m)
        speed_m_s = math.hypot(*body.velocity_world)
        return offset_m if offset_m <= self.dock_tolerance_m and speed_m_s < DOCKED_SPEED_M_S else None

    def step(self, now_us: int) -> list[SwapRecord]:
        if now_us % CYCLE_US:
            return []
        done: list[SwapRecord] = []
        for vehicle in self.vehicles:
            offset_m = self.docked(vehicle.body)
            if offset_m is None:
                self._stays.pop(vehicle.serial, None)
                self._seen_off_dock.add(vehicle.serial)
                continue
            if vehicle.serial not in self._seen_off_dock:
                continue  # stood here from the start: it did not come to swap
            stay = self._stays.setdefault(vehicle.serial, _Stay(now_us, offset_m))
            if stay.served or now_us - stay.since_us < round(self.swap_time_s * 1e6):
                continue
            self._packs += 1
            record = SwapRecord(now_us / 1e6, vehicle.serial, f"{self.node_id}-pack-{self._packs}",
                                vehicle.bms.soc, round(stay.offset_m, 4))
            vehicle.bms.swap_battery(record.pack_serial, self.new_pack_soc)
            stay.served = True
            self.swaps.append(record)
            done.append(record)
        return done
