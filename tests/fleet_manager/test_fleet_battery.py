"""Battery decisions of the fleet manager (fleet_manager/battery.py and its use in manager.py): the SoC
forecast with the paper's energy model, the swap-first decision per dispatch, the station queue."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path

import pytest
from test_fleet_fixtures import ManualClock, VehiclePeer, grid_layout, run_until

from fleet_manager.battery import BatteryPlanner, StationQueue
from fleet_manager.config import FleetConfig, SwapStationSpec, fleet_config_from_fields
from fleet_manager.dispatch.energy import travel_charge_as
from fleet_manager.graph import RoadGraph
from fleet_manager.manager import FleetManager
from fleet_manager.order_builder import BATTERY_SWAP, build_swap_order
from fleet_manager.task_store import TaskState, TaskStore
from interfaces.config_loading import ConfigError, Fields
from interfaces.layout import Layout
from interfaces.vda5050 import BatteryState, State, Topic, decode
from interfaces.zenoh_transport import ZenohTransport, free_loopback_endpoint, open_session

STATION = SwapStationSpec("C1", capacity=1, swap_time_s=120.0)
CONFIG = FleetConfig(swap_stations=(STATION,))


class BatteryPeer(VehiclePeer):
    """The scripted vehicle with a battery: its SoC is what the test sets; a finished batterySwap fills it."""

    def __init__(self, serial: str, node: str, soc_percent: float, **kw: list[str]) -> None:
        super().__init__(serial, node, **kw)
        self.soc_percent = soc_percent

    def _reach(self, index: int) -> None:
        super()._reach(index)
        assert self.order is not None
        if any(a.action_type == BATTERY_SWAP for a in self.order.nodes[index].actions):
            self.soc_percent = 100.0

    def state(self) -> State:
        return dataclasses.replace(super().state(), battery_state=BatteryState(self.soc_percent, False))


def _planner(tmp_path: Path, config: FleetConfig = CONFIG) -> BatteryPlanner:
    return BatteryPlanner(config, RoadGraph(grid_layout(tmp_path)))


def test_forecast_is_the_papers_eq_32_plus_standby_and_the_trip_to_the_station(tmp_path: Path) -> None:
    planner = _planner(tmp_path)
    shop = planner.shop
    assert (shop.vehicle_mass_kg, shop.speed_m_s, shop.battery_capacity_ah) == (120.0, 1.0, 40.0)
    f = planner.forecast(0.5, empty_m=4.0, loaded_m=2.0, drop_node="A3")  # A3 -> C1: 8 m
    cap = 40.0 * 3600.0
    used_task = travel_charge_as(shop, 4.0, 0.0) + travel_charge_as(shop, 2.0, 40.0) + 1.25 * (6.0 + 4.0)
    assert f.soc_at_drop == pytest.approx(0.5 - used_task / cap)
    used_trip = travel_charge_as(shop, 8.0, 0.0) + 1.25 * 8.0
    assert f.soc_at_station == pytest.approx(f.soc_at_drop - used_trip / cap)
    assert f.station == "C1" and f.ok
    assert planner.floor == pytest.approx(0.2 + 1.25 * 300.0 / cap)
    low = planner.forecast(planner.floor + used_task / cap, 4.0, 2.0, "A3")  # the task fits, the trip does not
    assert low.soc_at_drop >= planner.floor and not low.ok


def test_config_reads_stations_and_refuses_a_duplicate(tmp_path: Path) -> None:
    raw = {"soc_threshold": 0.25, "swap_stations": [{"node": "C1", "swap_time_s": 90}, {"node": "A3", "capacity": 2}]}
    config = fleet_config_from_fields(Fields(raw, "fleet.yaml", "fleet"))
    assert config.soc_threshold == 0.25
    assert config.swap_stations == (SwapStationSpec("C1", 1, 90.0), SwapStationSpec("A3", 2, 120.0))
    with pytest.raises(ConfigError, match="no other swap station"):
        fleet_config_from_fields(Fields({"swap_stations": [{"node": "C1"}, {"node": "C1"}]}, "f.yaml", "fleet"))
    with pytest.raises(ValueError, match="not in the layout"):
        _planner(tmp_path, FleetConfig(swap_stations=(SwapStationSpec("Z9"),)))


def test_station_queue_admits_up_to_capacity_first_come_first_served() -> None:
    queue = StationQueue(SwapStationSpec("S", capacity=1))
    for v in ("agv2", "agv1", "agv2"):
        queue.request(v)
    assert queue.admit() == ["agv2"] and queue.admit() == []
    queue.release("agv2")
    assert queue.admit() == ["agv1"] and list(queue.waiting) == []


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[tuple[FleetManager, ManualClock, list[BatteryPeer]]]:
    clock = ManualClock()
    # agv1 near the floor (the test sets it), agv2 comfortably charged; each port probed just before it is taken
    peers: list[BatteryPeer] = []
    endpoints: list[str] = []
    for serial, node, soc in (("agv1", "A1", 50.0), ("agv2", "A3", 80.0)):
        endpoints.append(free_loopback_endpoint())
        peers.append(BatteryPeer(serial, node, soc, listen=[endpoints[-1]]))
    for p in peers:
        p.come_online()
    session = open_session(connect=endpoints)
    manager = FleetManager(grid_layout(tmp_path), TaskStore(tmp_path / "t.sqlite"), ZenohTransport(session), clock,
                           CONFIG)
    try:
        yield manager, clock, peers
    finally:
        manager.close()
        session.close()  # type: ignore[no-untyped-call]
        for p in peers:
            p.close()


def test_a_vehicle_that_would_end_below_the_floor_swaps_first_and_another_takes_the_task(
        fleet: tuple[FleetManager, ManualClock, list[BatteryPeer]]) -> None:
    manager, clock, (agv1, agv2) = fleet
    agv1.soc_percent = 100.0 * (manager.battery.floor + 0.0002)  # reaches C1 from A1, not after the task too
    run_until(manager, clock, [agv1, agv2], lambda: all(v.is_idle for v in manager.vehicles())
              and len(manager.vehicles()) == 2)
    task = manager.submit_task("B1", "B3")  # agv1 (at A1) is nearest
    run_until(manager, clock, [agv1, agv2], lambda: len(agv2.orders_raw) == 1)
    assert agv1.orders_raw == []  # queued: its way to C1 crosses agv2's reserved route
    for p in (agv1, agv2):
        p.auto_drive = True
    run_until(manager, clock, [agv1, agv2], lambda: len(agv1.orders_raw) == 1)
    swap_order = decode(Topic.ORDER, agv1.orders_raw[0])
    actions_at_end = [a for n in swap_order.nodes for a in n.actions]
    assert [a.action_type for a in actions_at_end] == [BATTERY_SWAP]
    assert actions_at_end[0].action_parameters[0].value == 120.0
    assert [n.node_id for n in swap_order.nodes][-2] == "C1"  # swap at the station, then off the dock
    assert decode(Topic.ORDER, agv2.orders_raw[0]).order_id == f"{task.task_id}-0"
    assert manager.stats["tasks_refused_for_battery"] == 1 and manager.stats["swaps_requested"] == 1
    run_until(manager, clock, [agv1, agv2], lambda: manager.stats["swaps_done"] == 1
              and manager.store.get(task.task_id).state is TaskState.DONE)  # type: ignore[union-attr]
    assert agv1.soc_percent == 100.0 and manager.swap_bookings() == {"C1": {"active": [], "waiting": []}}


def test_an_idle_vehicle_below_the_floor_queues_and_waits_for_the_busy_station(
        fleet: tuple[FleetManager, ManualClock, list[BatteryPeer]]) -> None:
    manager, clock, (agv1, agv2) = fleet
    agv1.soc_percent = agv2.soc_percent = 20.1  # both need the one-slot station
    run_until(manager, clock, [agv1, agv2], lambda: manager.stats["swaps_requested"] == 2)
    run_until(manager, clock, [agv1, agv2], lambda: len(agv1.orders_raw) + len(agv2.orders_raw) == 1)
    bookings = manager.swap_bookings()["C1"]
    assert len(bookings["active"]) == 1 and len(bookings["waiting"]) == 1
    manager.submit_task("B1", "B3")  # nobody may take it: both are below the floor
    for p in (agv1, agv2):
        p.auto_drive = True
    run_until(manager, clock, [agv1, agv2], lambda: manager.stats["swaps_done"] == 2, timeout_s=6.0)
    assert agv1.soc_percent == agv2.soc_percent == 100.0
    run_until(manager, clock, [agv1, agv2], lambda: manager.stats["tasks_done"] == 1)


def test_a_swap_order_puts_the_swap_on_the_station_node_and_drives_on_off_the_dock(tmp_path: Path) -> None:
    """The station is not the path's last node (the vehicle leaves the dock afterwards): the swap action
    must sit on the station's node, not on the exit."""
    layout = grid_layout(tmp_path)
    path = _a_path_of_three(layout)
    order = build_swap_order(1, "2026-01-01T00:00:00.000Z", "acme", "agv1", "S1", path, layout,
                             swap_time_s=120.0, max_speed_m_s=1.0, station_index=1)
    swaps = [(n.node_id, a.action_type) for n in order.nodes for a in n.actions]
    assert swaps == [(path[1], BATTERY_SWAP)]
    assert order.nodes[-1].node_id == path[-1]
    with pytest.raises(ValueError, match="station index 3"):
        build_swap_order(1, "", "acme", "agv1", "S2", path, layout, swap_time_s=120.0, max_speed_m_s=1.0,
                         station_index=3)


def _a_path_of_three(layout: Layout) -> list[str]:
    start = next(iter(layout.nodes))
    graph = RoadGraph(layout)
    for goal in layout.nodes:
        path = graph.shortest_path(start, goal)
        if path is not None and len(path) == 3:
            return path
    raise AssertionError("no three-node path in the layout")
