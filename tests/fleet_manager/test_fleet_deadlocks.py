"""Deadlocks in the fleet manager: vehicles released node by node that end up waiting for each other at
their decision points (a wait-for cycle) are found and one of them is given a new horizon through a
free siding; everything then finishes, and no two vehicles ever hold one node."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from test_fleet_fixtures import ManualClock, VehiclePeer, run_until

from fleet_manager.manager import FleetConfig, FleetManager
from fleet_manager.task_store import TaskState, TaskStore
from interfaces.layout import Layout, load_layout
from interfaces.vda5050 import check_order
from interfaces.zenoh_transport import ZenohTransport, free_loopback_endpoint, open_session

# A corridor L - M - R with one siding Ms off M, and a start and an end spur at each side.
CORRIDOR = {
    "nodes": {"La": (1.0, 2.0), "Lb": (1.0, 4.0), "L": (2.0, 3.0), "M": (4.0, 3.0), "Ms": (4.0, 5.0),
              "R": (6.0, 3.0), "Ra": (7.0, 2.0), "Rb": (7.0, 4.0)},
    "edges": [("La", "L"), ("Lb", "L"), ("L", "M"), ("M", "Ms"), ("M", "R"), ("R", "Ra"), ("R", "Rb")],
}
# A triangle X - Y - Z, each corner with a start spur (a) and an end spur (b).
TRIANGLE = {
    "nodes": {"X": (2.0, 2.0), "Y": (6.0, 2.0), "Z": (4.0, 5.5), "Xa": (1.0, 1.0), "Xb": (1.0, 3.0),
              "Ya": (7.0, 1.0), "Yb": (7.0, 3.0), "Za": (3.0, 6.5), "Zb": (5.0, 6.5)},
    "edges": [("X", "Y"), ("Y", "Z"), ("Z", "X"), ("X", "Xa"), ("X", "Xb"), ("Y", "Ya"), ("Y", "Yb"),
              ("Z", "Za"), ("Z", "Zb")],
}


def _layout(folder: Path, name: str, spec: dict[str, object]) -> Layout:
    nodes = spec["nodes"]
    edges = spec["edges"]
    assert isinstance(nodes, dict) and isinstance(edges, list)
    doc = {"layout": {"name": name, "map_id": f"{name}_map", "floor": {"size_m": [8.0, 8.0]},
                      "nodes": [{"id": n, "position": list(xy), "theta_deg": 0.0} for n, xy in sorted(nodes.items())],
                      "edges": [{"from": a, "to": b} for a, b in edges]}}
    path = folder / f"{name}.yaml"
    path.write_text(json.dumps(doc), encoding="utf-8")
    return load_layout(path)


class Fleet:
    def __init__(self, tmp_path: Path, layout: Layout, starts: dict[str, str]) -> None:
        self.clock = ManualClock()
        endpoints = [free_loopback_endpoint() for _ in starts]
        self.peers = {s: VehiclePeer(s, node, listen=[e]) for (s, node), e in zip(starts.items(), endpoints,
                                                                                 strict=True)}
        for peer in self.peers.values():
            peer.come_online()
        self.session: zenoh.Session = open_session(connect=endpoints)
        # One node released at a time: the tightest base, so that the vehicles really meet.
        self.manager = FleetManager(layout, TaskStore(tmp_path / "tasks.sqlite"), ZenohTransport(self.session),
                                    self.clock, FleetConfig(base_nodes=1, deadlock_wait_s=1.0))
        self.held_together: list[tuple[str, str, str]] = []

    def check(self) -> None:
        """No two vehicles hold one node or lane, on every step (from the holdings per vehicle)."""
        table = self.manager.reservations
        vehicles = table.vehicles()
        for i, a in enumerate(vehicles):
            for b in vehicles[i + 1 :]:
                for node in (table.nodes_of(a) & table.nodes_of(b)) | (table.lanes_of(a) & table.lanes_of(b)):
                    self.held_together.append((node, a, b))

    def run_until_done(self, timeout_s: float = 15.0) -> None:
        run_until(self.manager, self.clock, self.peers.values(),
                  lambda: bool(self.manager.tasks()) and all(t.state is TaskState.DONE for t in self.manager.tasks()),
                  timeout_s=timeout_s, each_step=self.check)

    def close(self) -> None:
        self.manager.close()
        self.session.close()  # type: ignore[no-untyped-call]
        for peer in self.peers.values():
            peer.close()


@pytest.fixture
def corridor(tmp_path: Path) -> Iterator[Fleet]:
    fleet = Fleet(tmp_path, _layout(tmp_path, "corridor", CORRIDOR), {"agv1": "La", "agv2": "Ra"})
    try:
        yield fleet
    finally:
        fleet.close()


@pytest.fixture
def triangle(tmp_path: Path) -> Iterator[Fleet]:
    fleet = Fleet(tmp_path, _layout(tmp_path, "triangle", TRIANGLE), {"agv1": "Xa", "agv2": "Ya", "agv3": "Za"})
    try:
        yield fleet
    finally:
        fleet.close()


def _wait_idle(fleet: Fleet) -> None:
    def idle() -> bool:
        views = [fleet.manager.tracker.get(s) for s in fleet.peers]
        return all(v is not None and v.is_idle for v in views)
    run_until(fleet.manager, fleet.clock, fleet.peers.values(), idle)


def test_two_vehicles_head_on_in_a_corridor_deadlock_and_one_backs_into_the_siding(corridor: Fleet) -> None:
    _wait_idle(corridor)
    corridor.manager.submit_task("La", "Rb")  # agv1 west to east
    corridor.manager.submit_task("Ra", "Lb")  # agv2 east to west: only through the corridor
    for peer in corridor.peers.values():
        peer.auto_drive = True
    corridor.run_until_done()
    stats = corridor.manager.stats
    assert stats["deadlocks_detected"] == 1 and stats["deadlocks_resolved"] == 1
    assert stats["deadlocks_unresolved"] == 0 and stats["reroutes"] >= 1
    assert corridor.held_together == [] and stats["reservation_overlaps"] == 0
    # The one that gave way drove into the siding and back out: its route (all messages stitched) has Ms.
    routes = {s: [n.node_id for n in p.order.nodes] for s, p in corridor.peers.items() if p.order is not None}
    assert sum("Ms" in r for r in routes.values()) == 1
    for peer in corridor.peers.values():
        assert peer.order is not None and check_order(peer.order) == []
        assert not peer.errors  # every update stitched on the decision point
        assert peer.order.order_update_id >= 2  # released by updates, node by node


def test_three_vehicles_around_a_triangle_deadlock_and_the_cycle_is_broken(triangle: Fleet) -> None:
    _wait_idle(triangle)
    triangle.manager.submit_task("Xa", "Yb")  # X -> Y
    triangle.manager.submit_task("Ya", "Zb")  # Y -> Z
    triangle.manager.submit_task("Za", "Xb")  # Z -> X: each wants the corner the next one stands on
    for peer in triangle.peers.values():
        peer.auto_drive = True
    triangle.run_until_done()
    stats = triangle.manager.stats
    assert stats["deadlocks_detected"] >= 1 and stats["deadlocks_resolved"] == stats["deadlocks_detected"]
    assert stats["deadlocks_unresolved"] == 0
    assert triangle.held_together == [] and stats["reservation_overlaps"] == 0
    for peer in triangle.peers.values():
        assert not peer.errors
