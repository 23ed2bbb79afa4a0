"""What the simulator shows a strategy and what a dispatch decision commits: tasks, vehicle views, the swap
station's bookings and the exact plan of one task on one vehicle (the digital twin's estimate, eqs. 30-32,
which in this deterministic model is also the outcome)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from fleet_manager.dispatch.energy import can_reach_swap, unit_energy_a
from fleet_manager.dispatch.shop_floor import ShopFloor

SegmentKind = Literal["unloaded", "loaded", "other"]


@dataclass(frozen=True, slots=True)
class Task:
    task_id: int
    arrival_s: float
    pick: int  # station index in ShopFloor.stations
    drop: int
    payload_kg: float
    due_s: float


def due_date_s(shop: ShopFloor, arrival_s: float, pick: int, drop: int) -> float:
    """Eq. (41): dt = at + df d(sp, dp) / Vml + Lt."""
    return arrival_s + shop.due_date_factor * shop.distances_m[pick][drop] / shop.speed_m_s + shop.handling_time_s


@dataclass(frozen=True, slots=True)
class Segment:
    start_s: float
    end_s: float
    kind: SegmentKind


@dataclass(frozen=True, slots=True)
class AgvView:
    """A vehicle as a strategy sees it: where and when its committed work ends, and the charge left then."""

    agv_id: int
    position: int  # point index (ShopFloor.points) where its last committed task ends
    busy_until_s: float
    charge_as: float  # at busy_until_s
    # eq. (23): remaining loaded travel, unloaded travel and other (handling, swap, waiting) time from now
    remaining_loaded_s: float
    remaining_unloaded_s: float
    remaining_other_s: float
    capacity_as: float

    @property
    def soc(self) -> float:
        return self.charge_as / self.capacity_as

    @property
    def remaining_s(self) -> float:
        return self.remaining_loaded_s + self.remaining_unloaded_s + self.remaining_other_s


@dataclass(frozen=True, slots=True)
class Plan:
    """Task `task_id` carried out by vehicle `agv_id` after its committed work, with or without a swap first."""

    agv_id: int
    task_id: int
    swap: bool
    start_s: float
    swap_start_s: float | None
    pick_arrival_s: float
    completion_s: float
    tardiness_s: float
    unloaded_m: float
    loaded_m: float
    unloaded_as: float
    loaded_as: float
    charge_after_as: float
    min_charge_as: float
    feasible: bool  # never below Bc x Bl, and the swap station still reachable afterwards
    segments: tuple[Segment, ...]


def first_fit_s(bookings: tuple[tuple[float, float], ...], ready_s: float, duration_s: float) -> float:
    """Earliest start >= ready_s of a `duration_s` slot in the station's sorted, disjoint bookings."""
    start = ready_s
    for begin, end in bookings:  # pruned to the ones not over yet: a handful
        if end <= start:
            continue
        if begin >= start + duration_s:
            break
        start = end
    return start


def plan_task(shop: ShopFloor, agv: AgvView, task: Task, swap: bool, now_s: float,
              bookings: tuple[tuple[float, float], ...]) -> Plan:
    d = shop.distances_m
    v = shop.speed_m_s
    ew_empty = unit_energy_a(shop, 0.0)
    t = max(now_s, agv.busy_until_s)
    start = t
    pos, charge = agv.position, agv.charge_as
    segments: list[Segment] = []
    unloaded_m = unloaded_as = 0.0
    min_charge = charge
    swap_start: float | None = None
    if swap:
        leg_m = d[pos][shop.swap_index]
        if leg_m > 0.0:
            segments.append(Segment(t, t + leg_m / v, "unloaded"))
        t += leg_m / v
        charge -= ew_empty * leg_m / v
        unloaded_m, unloaded_as = leg_m, ew_empty * leg_m / v
        min_charge = charge
        swap_start = first_fit_s(bookings, t, shop.swap_time_s)
        segments.append(Segment(t, swap_start + shop.swap_time_s, "other"))  # queue and swap
        t = swap_start + shop.swap_time_s
        charge, pos = shop.battery_capacity_as, shop.swap_index
    leg_m = d[pos][task.pick]
    if leg_m > 0.0:
        segments.append(Segment(t, t + leg_m / v, "unloaded"))
    t += leg_m / v
    charge -= ew_empty * leg_m / v
    unloaded_m += leg_m
    unloaded_as += ew_empty * leg_m / v
    pick_arrival = t
    segments.append(Segment(t, t + shop.handling_time_s, "other"))
    t += shop.handling_time_s
    loaded_m = d[task.pick][task.drop]
    loaded_as = unit_energy_a(shop, task.payload_kg) * loaded_m / v
    segments.append(Segment(t, t + loaded_m / v, "loaded"))
    t += loaded_m / v
    charge -= loaded_as
    segments.append(Segment(t, t + shop.handling_time_s, "other"))
    t += shop.handling_time_s
    min_charge = min(min_charge, charge)
    feasible = min_charge >= shop.reserve_as and can_reach_swap(shop, charge, task.drop)
    return Plan(agv.agv_id, task.task_id, swap, start, swap_start, pick_arrival, t, max(0.0, t - task.due_s),
                unloaded_m, loaded_m, unloaded_as, loaded_as, charge, min_charge, feasible, tuple(segments))


@dataclass(frozen=True, slots=True)
class Assignment:
    task_id: int
    agv_id: int
    swap: bool


@dataclass(frozen=True, slots=True)
class FloorView:
    """The simulator's state at a decision point: tasks not yet assigned (oldest first) and every vehicle."""

    shop: ShopFloor
    now_s: float
    pending: tuple[Task, ...]
    agvs: tuple[AgvView, ...]
    swap_bookings: tuple[tuple[float, float], ...]

    def idle(self) -> tuple[AgvView, ...]:
        return tuple(a for a in self.agvs if a.busy_until_s <= self.now_s)

    def preview(self, agv: AgvView, task: Task, swap: bool) -> Plan:
        """The plan the simulator would commit for this decision now (the swap station as booked so far)."""
        return plan_task(self.shop, agv, task, swap, self.now_s, self.swap_bookings)

    def needs_swap(self, agv: AgvView, task: Task) -> bool:
        """True when the task without a swap first would break the SoC threshold (constraint 6)."""
        return not self.preview(agv, task, swap=False).feasible
