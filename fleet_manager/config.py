"""Fleet manager settings and their YAML form (the `fleet:` section of a daemon or scenario file)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from fleet_manager.auto_resume import AutoResumeConfig, auto_resume_config_from_fields
from fleet_manager.dispatcher import DISPATCHERS
from interfaces.config_loading import Fields, load_yaml_file

FLEET_FIELDS = {
    "manufacturer_filter",
    "dispatcher",
    "max_speed_m_s",
    "order_timeout_s",
    "state_timeout_s",
    "order_ack_timeout_s",
    "max_attempts",
    "soc_threshold",
    "standby_current_a",
    "swap_reserve_s",
    "vehicle_mass_kg",
    "battery_capacity_ah",
    "payload_kg",
    "swap_stations",
    "base_nodes",
    "hazard_separation_hops",
    "hazard_separation_m",
    "deadlock_wait_s",
    "reroute_after_s",
    "auto_resume",
}
STATION_FIELDS = {"node", "capacity", "swap_time_s"}
DEFAULT_SWAP_TIME_S = 120.0  # seed 000's Table 4


@dataclass(frozen=True)
class SwapStationSpec:
    """A battery swap station at a graph node: `capacity` swaps at once, each `swap_time_s` long."""

    node_id: str
    capacity: int = 1
    swap_time_s: float = DEFAULT_SWAP_TIME_S


@dataclass(frozen=True)
class FleetConfig:
    manufacturer_filter: str | None = None  # only vehicles of this manufacturer; None: every vehicle
    dispatcher: str = "nearest_idle"  # a key of dispatcher.DISPATCHERS
    max_speed_m_s: float = 1.0  # maxSpeed of every order edge
    order_timeout_s: float = 600.0  # an order not finished by then is given up
    state_timeout_s: float = 5.0  # a vehicle whose last state is older gets no new order
    order_ack_timeout_s: float = 5.0  # an order the vehicle's states do not show by then was lost
    max_attempts: int = 3  # orders per task before it is marked FAILED
    # Battery (decision 'Battery swaps in the fleet'): no vehicle goes below soc_threshold. The paper's 0.05
    # leaves a warehouse vehicle no margin for a detour or a queue at the station; 0.2 is the usual floor.
    soc_threshold: float = 0.2
    # The paper's energy model draws nothing at rest; this vehicle's electronics draw its idle power (MX-1:
    # 60 W at 48 V), so every prediction adds this current over the time the task or wait takes.
    standby_current_a: float = 1.25
    swap_reserve_s: float = 300.0  # standby kept in hand at the station: a queue of two swaps and the trip
    vehicle_mass_kg: float = 120.0  # Ws of eq. (17), the MX-1
    battery_capacity_ah: float = 40.0
    payload_kg: float = 40.0  # w of eq. (17) for a task (a tote rack; tasks carry no weight of their own)
    swap_stations: tuple[SwapStationSpec, ...] = ()
    # Traffic (decision 53): an order releases the route this many nodes past the vehicle's node (the
    # base), the rest is the horizon; the base grows by order updates as the vehicle advances.
    base_nodes: int = 3
    # A vehicle carrying a hazardous load keeps every other routed vehicle this far away: graph hops, or
    # metres along the lanes when hazard_separation_m is set (then hops are not used).
    hazard_separation_hops: int = 2
    hazard_separation_m: float | None = None
    deadlock_wait_s: float = 2.0  # a wait-for cycle of standing vehicles this old is a deadlock
    reroute_after_s: float = 5.0  # a vehicle held up this long by one that stands idle is routed around it
    # Error recovery (decision 77): which FATAL errors the fleet resumes by itself; None: none, a person does.
    auto_resume: AutoResumeConfig | None = None


def fleet_config_from_fields(f: Fields) -> FleetConfig:
    f.reject_unknown(FLEET_FIELDS)
    defaults = FleetConfig()
    if f.has("hazard_separation_hops") and f.has("hazard_separation_m"):
        raise f.error("hazard_separation_m", "the separation in hops or in metres, not both")
    manufacturer = f.string("manufacturer_filter") if f.has("manufacturer_filter") else None
    return FleetConfig(
        manufacturer_filter=manufacturer,
        dispatcher=f.string("dispatcher", defaults.dispatcher, choices=tuple(sorted(DISPATCHERS))),
        max_speed_m_s=f.positive("max_speed_m_s", defaults.max_speed_m_s),
        order_timeout_s=f.positive("order_timeout_s", defaults.order_timeout_s),
        state_timeout_s=f.positive("state_timeout_s", defaults.state_timeout_s),
        order_ack_timeout_s=f.positive("order_ack_timeout_s", defaults.order_ack_timeout_s),
        max_attempts=f.integer("max_attempts", defaults.max_attempts, min_value=1),
        soc_threshold=f.number("soc_threshold", defaults.soc_threshold, min_value=0.0, max_value=0.9),
        standby_current_a=f.number("standby_current_a", defaults.standby_current_a, min_value=0.0),
        swap_reserve_s=f.number("swap_reserve_s", defaults.swap_reserve_s, min_value=0.0),
        vehicle_mass_kg=f.positive("vehicle_mass_kg", defaults.vehicle_mass_kg),
        battery_capacity_ah=f.positive("battery_capacity_ah", defaults.battery_capacity_ah),
        payload_kg=f.number("payload_kg", defaults.payload_kg, min_value=0.0),
        swap_stations=_swap_stations(f),
        base_nodes=f.integer("base_nodes", defaults.base_nodes, min_value=1),
        hazard_separation_hops=f.integer("hazard_separation_hops", defaults.hazard_separation_hops, min_value=1),
        hazard_separation_m=f.positive("hazard_separation_m") if f.has("hazard_separation_m") else None,
        deadlock_wait_s=f.positive("deadlock_wait_s", defaults.deadlock_wait_s),
        reroute_after_s=f.positive("reroute_after_s", defaults.reroute_after_s),
        auto_resume=auto_resume_config_from_fields(f.mapping("auto_resume")) if f.has("auto_resume") else None,
    )


def _swap_stations(f: Fields) -> tuple[SwapStationSpec, ...]:
    stations: list[SwapStationSpec] = []
    for s in f.mappings("swap_stations", default=[]):
        s.reject_unknown(STATION_FIELDS)
        node = s.string("node")
        if any(st.node_id == node for st in stations):
            raise s.error("node", "a node no other swap station uses", node)
        stations.append(SwapStationSpec(node, s.integer("capacity", 1, min_value=1),
                                        s.positive("swap_time_s", DEFAULT_SWAP_TIME_S)))
    return tuple(stations)


def load_fleet_config(path: Path) -> tuple[FleetConfig, dict[str, Any]]:
    """The `fleet:` section of a YAML file (defaults when absent) and the file's other sections, raw."""
    root = load_yaml_file(path)
    fleet = fleet_config_from_fields(root.mapping("fleet", {}))
    raw: dict[str, Any] = yaml.safe_load(path.read_text(encoding="utf-8"))  # parsed fine just above
    return fleet, {str(k): v for k, v in raw.items() if k != "fleet"}
