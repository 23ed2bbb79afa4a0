"""Hazardous loads in the fleet manager (decision 56): idle vehicles moved out of the separation, the
hazard-aware dispatch route, and seed 001's overlap ratio measured per fleet step. Scripted VDA 5050
peers over real Zenoh sessions on loopback, as in test_fleet_manager.py."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from test_fleet_fixtures import ManualClock, VehiclePeer, grid_layout, run_until

from fleet_manager.manager import FleetConfig, FleetManager
from fleet_manager.task_store import TaskState, TaskStore
from interfaces.layout import Layout, load_layout
from interfaces.vda5050 import Order, Topic, check_order, decode
from interfaces.zenoh_transport import ZenohTransport, free_loopback_endpoint, open_session


class Bench:
    def __init__(self, layout: Layout, db_path: Path) -> None:
        self.layout = layout
        self.db_path = db_path
        self.clock = ManualClock()
        self.peers: list[VehiclePeer] = []
        self._endpoints: list[str] = []
        self._sessions: list[zenoh.Session] = []
        self._managers: list[FleetManager] = []

    def add_peer(self, serial: str, node: str) -> VehiclePeer:
        endpoint = free_loopback_endpoint()
        peer = VehiclePeer(serial, node, listen=[endpoint])
        self.peers.append(peer)
        self._endpoints.append(endpoint)
        peer.come_online()
        return peer

    def start_manager(self, config: FleetConfig) -> FleetManager:
        session = open_session(connect=self._endpoints)
        self._sessions.append(session)
        manager = FleetManager(self.layout, TaskStore(self.db_path), ZenohTransport(session), self.clock, config)
        self._managers.append(manager)
        return manager

    def run_until(self, manager: FleetManager, done: object, *, timeout_s: float = 4.0,
                  each_step: object = None) -> int:
        return run_until(manager, self.clock, self.peers, done, timeout_s=timeout_s,  # type: ignore[arg-type]
                         each_step=each_step)  # type: ignore[arg-type]

    def close(self) -> None:
        for manager in self._managers:
            manager.close()
        for session in self._sessions:
            session.close()  # type: ignore[no-untyped-call]
        for peer in self.peers:
            peer.close()


def _ladder_layout(folder: Path) -> Layout:
    """5 x 3 grid, 2 m apart: columns A..E, rows 1..3, lanes between horizontal and vertical neighbours."""
    nodes = {f"{c}{r}": (1.0 + 2.0 * i, 1.0 + 2.0 * (r - 1)) for i, c in enumerate("ABCDE") for r in (1, 2, 3)}
    edges = [(f"{c}{r}", f"{c}{r + 1}") for c in "ABCDE" for r in (1, 2)]
    edges += [(f"{a}{r}", f"{b}{r}") for a, b in zip("ABCD", "BCDE", strict=True) for r in (1, 2, 3)]
    doc = {"layout": {"name": "ladder", "map_id": "ladder_map", "floor": {"size_m": [10.0, 6.0]},
                      "nodes": [{"id": n, "position": list(xy), "theta_deg": 0.0} for n, xy in sorted(nodes.items())],
                      "edges": [{"from": a, "to": b} for a, b in edges]}}
    path = folder / "ladder.yaml"
    path.write_text(json.dumps(doc), encoding="utf-8")
    return load_layout(path)


def _corridor_layout(folder: Path) -> Layout:
    """X1 - X2 - X3 - X4 in a row, 2 m apart, and a spur S off X3: no way round anything in the corridor."""
    nodes = {"X1": (1.0, 1.0), "X2": (3.0, 1.0), "X3": (5.0, 1.0), "X4": (7.0, 1.0), "S": (5.0, 3.0)}
    edges = [("X1", "X2"), ("X2", "X3"), ("X3", "X4"), ("X3", "S")]
    doc = {"layout": {"name": "corridor", "map_id": "corridor_map", "floor": {"size_m": [8.0, 4.0]},
                      "nodes": [{"id": n, "position": list(xy), "theta_deg": 0.0} for n, xy in sorted(nodes.items())],
                      "edges": [{"from": a, "to": b} for a, b in edges]}}
    path = folder / "corridor.yaml"
    path.write_text(json.dumps(doc), encoding="utf-8")
    return load_layout(path)


@pytest.fixture
def corridor(tmp_path: Path) -> Iterator[Bench]:
    b = Bench(_corridor_layout(tmp_path), tmp_path / "tasks.sqlite")
    try:
        yield b
    finally:
        b.close()


@pytest.fixture
def grid(tmp_path: Path) -> Iterator[Bench]:
    b = Bench(grid_layout(tmp_path), tmp_path / "tasks.sqlite")
    try:
        yield b
    finally:
        b.close()


@pytest.fixture
def ladder(tmp_path: Path) -> Iterator[Bench]:
    b = Bench(_ladder_layout(tmp_path), tmp_path / "tasks.sqlite")
    try:
        yield b
    finally:
        b.close()


def _idle(manager: FleetManager, *serials: str) -> bool:
    return all((v := manager.tracker.get(s)) is not None and v.is_idle for s in serials)


def _orders(peer: VehiclePeer) -> list[Order]:
    return [decode(Topic.ORDER, raw) for raw in peer.orders_raw]


def _all_done(manager: FleetManager) -> bool:
    return all(t.state is TaskState.DONE for t in manager.tasks())


def test_an_idle_vehicle_in_the_separation_is_moved_out_by_a_move_order(grid: Bench) -> None:
    agv1 = grid.add_peer("agv1", "A1")
    agv2 = grid.add_peer("agv2", "B2")  # one hop off A2, the middle of the hazardous leg
    manager = grid.start_manager(FleetConfig(hazard_separation_hops=1))
    grid.run_until(manager, lambda: _idle(manager, "agv1", "agv2"))
    manager.submit_task("A1", "A3", hazardous=True)
    grid.run_until(manager, lambda: len(agv2.orders_raw) == 1)
    move = _orders(agv2)[0]
    assert check_order(move) == []
    # Out of the zone {A*, B*} by the nearest free node, no actions: a plain move, released like any other.
    assert [n.node_id for n in move.nodes] == ["B2", "C2"]
    assert all(not n.actions for n in move.nodes)
    assert manager.stats["idle_vehicles_moved"] == 1
    assert manager.traffic_view("agv2")["moving_to"] == "C2"
    agv1.auto_drive = agv2.auto_drive = True
    grid.run_until(manager, lambda: _all_done(manager) and "agv2" not in manager.traffic_view("agv2")["held_lanes"]
                   and manager.traffic_view("agv2")["moving_to"] is None)
    assert agv2.last_node_id == "C2" and agv1.last_node_id == "A3"
    assert manager.reservations.parked_node("agv2") == "C2"
    assert manager.stats["idle_vehicles_moved"] == 1 and manager.stats["idle_moves_failed"] == 0
    assert manager.stats["hazard_steps"] > 0 and manager.hazard_overlap_ratio() == 0.0
    assert manager.stats["reservation_overlaps"] == 0


def test_with_no_free_node_the_idle_vehicles_stay_and_the_overlaps_are_counted_per_step(grid: Bench) -> None:
    # Two hops around A1..A3 cover the whole 3 x 3 grid: nowhere to send agv2 (B2) or agv3 (C3).
    agv1 = grid.add_peer("agv1", "A1")
    agv2 = grid.add_peer("agv2", "B2")
    agv3 = grid.add_peer("agv3", "C3")
    manager = grid.start_manager(FleetConfig(hazard_separation_hops=2))
    grid.run_until(manager, lambda: _idle(manager, "agv1", "agv2", "agv3"))
    manager.submit_task("A1", "A3", hazardous=True)
    # Carrying at A1 (its pick, where it stands): within two hops agv2 (B2), not agv3 (C3 is four away).
    counted = {"steps": 0, "overlaps": 0}

    def count() -> None:
        if manager.reservations.is_hazardous("agv1"):
            assert (agv1.last_node_id, agv2.last_node_id, agv3.last_node_id) == ("A1", "B2", "C3")
            counted["steps"] += 1
            counted["overlaps"] += 1

    grid.run_until(manager, lambda: counted["steps"] >= 5, each_step=count)
    assert manager.stats["idle_vehicles_unmovable"] == 2 and manager.stats["idle_vehicles_moved"] == 0
    assert manager.stats["hazard_steps"] == counted["steps"] and manager.stats["hazard_overlaps"] == counted["overlaps"]
    assert manager.hazard_overlap_ratio() == 1.0
    assert manager.traffic_view("agv1")["hazard_overlap_ratio"] == 1.0
    # The parked vehicles do not hold the carrier up (decision 53): it drives on past agv2. From A2 on, the
    # zone of the route ahead no longer covers C1, so one of the two is sent there.
    agv1.advance()
    grid.run_until(manager, lambda: len(agv2.orders_raw) + len(agv3.orders_raw) == 1)
    assert manager.stats["idle_vehicles_moved"] == 1
    assert [[n.node_id for n in o.nodes][-1] for o in _orders(agv2) + _orders(agv3)] == ["C1"]
    agv1.auto_drive = agv2.auto_drive = agv3.auto_drive = True
    grid.run_until(manager, lambda: _all_done(manager))
    assert manager.stats["hazard_overlaps"] > counted["overlaps"]  # A2 and A3 had agv2 or agv3 near too
    assert manager.stats["reservation_overlaps"] == 0


def test_a_hazardous_route_keeps_clear_of_another_route_where_the_graph_allows(ladder: Bench) -> None:
    ladder.add_peer("agv1", "A2")
    ladder.add_peer("agv2", "C3")
    manager = ladder.start_manager(FleetConfig(hazard_separation_hops=1))
    ladder.run_until(manager, lambda: _idle(manager, "agv1", "agv2"))
    manager.submit_task("C3", "D3")  # agv2's route along the north row; nobody drives
    ladder.run_until(manager, lambda: manager.reservations.has_route("agv2"))
    manager.submit_task("A2", "E2", hazardous=True)
    agv1 = ladder.peers[0]
    ladder.run_until(manager, lambda: len(agv1.orders_raw) == 1)
    # The middle row passes one hop from C3 and D3: the south row keeps the hop (12 m against 8 m).
    route = [n.node_id for n in _orders(agv1)[0].nodes]
    within_a_hop_of_agv2 = {"C3", "D3", "B3", "E3", "C2", "D2"}
    assert route[0] == "A2" and route[-1] == "E2" and len(route) == 7 and not set(route) & within_a_hop_of_agv2
    assert route[2:] == ["B1", "C1", "D1", "E1", "E2"]
    assert manager.stats["hazard_routes_separated"] == 1


def test_a_hazardous_route_is_the_shortest_when_no_route_keeps_clear(ladder: Bench) -> None:
    ladder.add_peer("agv1", "A2")
    ladder.add_peer("agv2", "C1")
    manager = ladder.start_manager(FleetConfig(hazard_separation_hops=1))
    ladder.run_until(manager, lambda: _idle(manager, "agv1", "agv2"))
    manager.submit_task("C1", "C3")  # agv2's route up column C: every way east passes within a hop of it
    ladder.run_until(manager, lambda: manager.reservations.has_route("agv2"))
    manager.submit_task("A2", "E2", hazardous=True)
    agv1 = ladder.peers[0]
    ladder.run_until(manager, lambda: len(agv1.orders_raw) == 1)
    assert [n.node_id for n in _orders(agv1)[0].nodes] == ["A2", "B2", "C2", "D2", "E2"]
    assert manager.stats["hazard_routes_separated"] == 0


def test_an_idle_vehicle_that_blocks_another_with_no_way_round_is_moved_off_its_route(corridor: Bench) -> None:
    agv1 = corridor.add_peer("agv1", "X1")
    agv2 = corridor.add_peer("agv2", "S")
    manager = corridor.start_manager(FleetConfig(base_nodes=1, reroute_after_s=1.0))
    corridor.run_until(manager, lambda: _idle(manager, "agv1", "agv2"))
    manager.submit_task("X1", "X4")  # not hazardous: the rule is for any vehicle held up by an idle one
    corridor.run_until(manager, lambda: len(agv1.orders_raw) == 1)
    agv2.last_node_id = "X3"  # pushed there by hand (manual mode) after agv1's route was planned
    corridor.run_until(manager, lambda: manager.reservations.parked_node("agv2") == "X3")
    agv1.auto_drive = agv2.auto_drive = True
    corridor.run_until(manager, lambda: manager.traffic_view("agv1")["waiting_on"] == "agv2")
    steps = corridor.run_until(manager, lambda: len(agv2.orders_raw) == 1)
    assert steps >= 10  # reroute_after_s of 0.1 s steps before it is moved
    assert [n.node_id for n in _orders(agv2)[0].nodes] == ["X3", "S"]  # the only free node off agv1's route
    corridor.run_until(manager, lambda: _all_done(manager))
    assert (agv1.last_node_id, agv2.last_node_id) == ("X4", "S")
    assert manager.stats["idle_vehicles_moved"] == 1 and manager.stats["reservation_overlaps"] == 0
