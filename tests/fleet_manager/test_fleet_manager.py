"""FleetManager against scripted VDA 5050 vehicle peers over real Zenoh sessions on loopback."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh
from test_fleet_fixtures import ManualClock, VehiclePeer, grid_layout, run_until

from fleet_manager.auto_resume import AutoResumeConfig, ResumeRule
from fleet_manager.manager import FleetConfig, FleetManager
from fleet_manager.task_store import TaskRecord, TaskState, TaskStore
from fleet_manager.vehicle_tracker import VehicleView
from interfaces.vda5050 import Error, ErrorReference, Order, Topic, check_order, decode, validate
from interfaces.zenoh_transport import ZenohTransport, free_loopback_endpoint, open_session


class Bench:
    """Peers listen on their own loopback endpoints; each manager session connects to all of them,
    so a restarted manager reaches the vehicles at once."""

    def __init__(self, tmp_path: Path) -> None:
        self.layout = grid_layout(tmp_path)
        self.db_path = tmp_path / "tasks.sqlite"
        self.clock = ManualClock()
        self.peers: list[VehiclePeer] = []
        self._endpoints: list[str] = []
        self._managers: list[tuple[FleetManager, zenoh.Session]] = []

    def add_peer(self, serial: str, node: str) -> VehiclePeer:
        endpoint = free_loopback_endpoint()
        peer = VehiclePeer(serial, node, listen=[endpoint])
        self.peers.append(peer)
        self._endpoints.append(endpoint)
        peer.come_online()
        return peer

    def start_manager(self, config: FleetConfig | None = None) -> FleetManager:
        session = open_session(connect=self._endpoints)
        store = TaskStore(self.db_path)
        manager = FleetManager(
            self.layout, store, ZenohTransport(session), self.clock, config or FleetConfig()
        )
        self._managers.append((manager, session))
        return manager

    def stop_manager(self, manager: FleetManager) -> None:
        for i, (m, session) in enumerate(self._managers):
            if m is manager:
                m.close()
                session.close()  # type: ignore[no-untyped-call]
                del self._managers[i]
                return

    def run_until(
        self,
        manager: FleetManager,
        done: Callable[[], bool],
        *,
        timeout_s: float = 3.0,
        each_step: Callable[[], None] | None = None,
    ) -> int:
        return run_until(manager, self.clock, self.peers, done, timeout_s=timeout_s, each_step=each_step)

    def close(self) -> None:
        for manager, session in self._managers:
            manager.close()
            session.close()  # type: ignore[no-untyped-call]
        for peer in self.peers:
            peer.close()


@pytest.fixture
def bench(tmp_path: Path) -> Iterator[Bench]:
    b = Bench(tmp_path)
    try:
        yield b
    finally:
        b.close()


def _task(manager: FleetManager, task_id: str) -> TaskRecord:
    task = manager.store.get(task_id)
    assert task is not None
    return task


def _idle(manager: FleetManager, serial: str) -> bool:
    view = manager.tracker.get(serial)
    return view is not None and view.is_idle


def _view(manager: FleetManager, serial: str) -> VehicleView:
    view = manager.tracker.get(serial)
    assert view is not None
    return view


def _checked_order(raw: bytes) -> Order:
    assert validate(Topic.ORDER, json.loads(raw)) == []
    order = decode(Topic.ORDER, raw)
    assert check_order(order) == []
    return order


def test_vehicle_appears_task_dispatched_progress_and_done(bench: Bench) -> None:
    peer = bench.add_peer("agv1", "A1")
    manager = bench.start_manager()
    bench.run_until(manager, lambda: _idle(manager, "agv1"))
    view = manager.vehicles()[0]
    assert (view.serial_number, view.connection_state, view.alive, view.last_node_id) == (
        "agv1",
        "ONLINE",
        True,
        "A1",
    )
    assert manager.reservations.nodes_of("agv1") == {"A1"}  # an idle vehicle holds its node

    task = manager.submit_task("B1", "C3")
    assert (task.task_id, task.state) == ("T0001", TaskState.PENDING)
    bench.run_until(manager, lambda: len(peer.orders_raw) == 1)

    order = _checked_order(peer.orders_raw[0])
    route = [n.node_id for n in order.nodes]
    assert (order.order_id, order.manufacturer, order.serial_number) == ("T0001-0", "acme", "agv1")
    assert route[:2] == ["A1", "B1"] and route[-1] == "C3" and len(route) == 5  # 2 m + 4 m
    assert [a.action_type for a in order.nodes[1].actions] == ["pick"]
    assert [a.action_type for a in order.nodes[-1].actions] == ["drop"]
    assigned = _task(manager, "T0001")
    assert (assigned.state, assigned.vehicle, assigned.order_id) == (TaskState.ASSIGNED, "agv1", "T0001-0")
    # The base: the vehicle's node and the next base_nodes (3); the drop node is the horizon.
    assert [n.released for n in order.nodes] == [True, True, True, True, False]
    assert manager.reservations.nodes_of("agv1") == set(route[:4])

    peer.advance()  # at B1, load picked: the base reaches the drop, by an update stitched on B3
    bench.run_until(manager, lambda: manager.reservations.holder_of_node("A1") is None and len(peer.orders_raw) == 2)
    assert manager.reservations.nodes_of("agv1") == set(route[1:])
    assert "A1-B1" not in manager.reservations.lanes_of("agv1")
    update = _checked_order(peer.orders_raw[1])
    assert (update.order_id, update.order_update_id) == ("T0001-0", 1)
    assert [(n.node_id, n.sequence_id, n.released) for n in update.nodes] == [("B3", 6, True), ("C3", 8, True)]

    peer.auto_drive = True
    bench.run_until(manager, lambda: _task(manager, "T0001").state is TaskState.DONE)
    done = _task(manager, "T0001")
    assert done.done_us is not None and done.assigned_us is not None and done.done_us > done.assigned_us
    assert manager.reservations.nodes_of("agv1") == {"C3"}  # parked where it dropped
    assert manager.reservations.lanes_of("agv1") == frozenset()
    assert manager.stats["orders_sent"] == 1 and manager.stats["tasks_done"] == 1
    for _ in range(5):  # nothing is sent again
        bench.run_until(manager, lambda: True)
    assert len(peer.orders_raw) == 2 and manager.stats["order_updates_sent"] == 1


def test_malformed_messages_are_counted_and_ignored(bench: Bench) -> None:
    peer = bench.add_peer("agv1", "A1")
    manager = bench.start_manager()
    bench.run_until(manager, lambda: _idle(manager, "agv1"))
    peer.publish_raw_state(b"{not json")
    peer.publish_raw_state(json.dumps({"headerId": 1}).encode())  # schema-invalid
    other = peer.state()
    other.serial_number = "agv9"  # the header names another vehicle than the key
    peer.publish_raw_state(json.dumps(other.to_dict()).encode())
    bench.run_until(manager, lambda: manager.stats["malformed_messages"] >= 3)
    assert manager.stats["malformed_messages"] == 3
    assert [v.serial_number for v in manager.vehicles()] == ["agv1"]
    # the manager carries on as before
    manager.submit_task("A2", "A3")
    bench.run_until(manager, lambda: len(peer.orders_raw) == 1)


def test_liveliness_lost_breaks_connection_and_requeues(bench: Bench) -> None:
    peer = bench.add_peer("agv1", "A1")
    manager = bench.start_manager()
    bench.run_until(manager, lambda: _idle(manager, "agv1"))
    manager.submit_task("B1", "C3")
    bench.run_until(manager, lambda: len(peer.orders_raw) == 1 and peer.order is not None)
    bench.run_until(manager, lambda: _view(manager, "agv1").order_id == "T0001-0")

    t0 = time.monotonic()
    peer.drop_token()
    bench.run_until(
        manager, lambda: _view(manager, "agv1").connection_state == "CONNECTIONBROKEN", timeout_s=2.0
    )
    assert time.monotonic() - t0 < 2.0
    task = _task(manager, "T0001")
    assert (task.state, task.attempts, task.vehicle) == (TaskState.PENDING, 1, None)
    assert task.last_error is not None and "CONNECTIONBROKEN" in task.last_error
    assert manager.reservations.nodes_of("agv1") == {"A1"}  # keeps only where it was last seen
    assert manager.stats["requeued"] == 1
    # the vehicle still works on the order: it is told to cancel it
    bench.run_until(manager, lambda: len(peer.instant_actions) == 1)
    assert peer.instant_actions[0].actions[0].action_type == "cancelOrder"
    for _ in range(5):  # a vehicle without its token gets no new order
        bench.run_until(manager, lambda: True)
    assert len(peer.orders_raw) == 1


def test_two_vehicles_never_share_nodes_or_lanes(bench: Bench) -> None:
    agv1 = bench.add_peer("agv1", "A2")
    agv2 = bench.add_peer("agv2", "B1")
    manager = bench.start_manager()
    bench.run_until(manager, lambda: _idle(manager, "agv1") and _idle(manager, "agv2"))
    manager.submit_task("A2", "C2")  # agv1 across the middle row
    manager.submit_task("B1", "B3")  # agv2 must cross that row, at B2

    def check() -> None:
        table = manager.reservations
        assert not table.nodes_of("agv1") & table.nodes_of("agv2")
        assert not table.lanes_of("agv1") & table.lanes_of("agv2")
        assert table.overlaps() == []

    bench.run_until(manager, lambda: len(agv1.orders_raw) == 1 and len(agv2.orders_raw) == 1, each_step=check)
    # agv2 gets its order at once, but only its own node released: B2 is agv1's.
    first2 = _checked_order(agv2.orders_raw[0])
    assert [(n.node_id, n.released) for n in first2.nodes] == [("B1", True), ("B2", False), ("B3", False)]
    assert [e.released for e in first2.edges] == [False, False]
    for _ in range(3):  # agv1 stands: agv2 waits at its decision point, nothing more released
        bench.run_until(manager, lambda: True, each_step=check)
    assert len(agv2.orders_raw) == 1 and manager.reservations.nodes_of("agv2") == {"B1"}
    agv1.auto_drive = agv2.auto_drive = True
    bench.run_until(
        manager,
        lambda: all(t.state is TaskState.DONE for t in manager.tasks()),
        each_step=check,
    )
    update = _checked_order(agv2.orders_raw[1])  # released once agv1 had passed B2
    assert (update.order_id, update.order_update_id, update.nodes[0].node_id) == ("T0002-0", 1, "B1")
    assert all(n.released for n in update.nodes)
    assert manager.stats["tasks_done"] == 2 and manager.stats["reservation_overlaps"] == 0


def test_restarted_manager_finishes_assigned_task_without_resending(bench: Bench) -> None:
    peer = bench.add_peer("agv1", "A1")
    first = bench.start_manager()
    bench.run_until(first, lambda: _idle(first, "agv1"))
    first.submit_task("B1", "C3")
    bench.run_until(first, lambda: len(peer.orders_raw) == 1)
    route = [n.node_id for n in decode(Topic.ORDER, peer.orders_raw[0]).nodes]
    peer.advance()  # at B1
    bench.run_until(first, lambda: first.reservations.holder_of_node("A1") is None and len(peer.orders_raw) == 2)
    bench.stop_manager(first)  # as if killed: the task is ASSIGNED in the file

    second = bench.start_manager()
    assert second.stats["tasks_recovered"] == 1
    assert _task(second, "T0001").state is TaskState.ASSIGNED
    bench.run_until(second, lambda: second.reservations.nodes_of("agv1") == set(route[1:]))
    assert second.reservations.lanes_of("agv1") == set(second.graph.lanes_of(route[1:]))

    peer.auto_drive = True
    bench.run_until(second, lambda: _task(second, "T0001").state is TaskState.DONE)
    assert len(peer.first_orders()) == 1  # never sent twice
    assert second.stats["orders_sent"] == 0 and second.stats["tasks_done"] == 1
    assert second.reservations.nodes_of("agv1") == {"C3"}


def test_order_lost_in_a_crash_is_requeued_after_the_ack_timeout(bench: Bench) -> None:
    # The daemon stored the assignment and died before publishing: the vehicle never saw the order.
    store = TaskStore(bench.db_path)
    store.add("A2", "A3", 0)
    store.assign("T0001", "agv1", "T0001-0", 0)
    store.close()
    peer = bench.add_peer("agv1", "A1")
    manager = bench.start_manager(FleetConfig(order_ack_timeout_s=1.0))
    bench.run_until(manager, lambda: len(peer.orders_raw) == 1)
    assert decode(Topic.ORDER, peer.orders_raw[0]).order_id == "T0001-1"
    task = _task(manager, "T0001")
    assert (task.state, task.attempts, task.order_id) == (TaskState.ASSIGNED, 1, "T0001-1")
    assert task.last_error is not None and "not acknowledged" in task.last_error


def test_rejected_orders_fail_the_task_after_three_attempts(bench: Bench) -> None:
    peer = bench.add_peer("agv1", "A1")
    peer.auto_accept = False
    manager = bench.start_manager()
    bench.run_until(manager, lambda: _idle(manager, "agv1"))
    manager.submit_task("A2", "A3")

    def reject_latest() -> None:
        if peer.orders_raw:
            order_id = decode(Topic.ORDER, peer.orders_raw[-1]).order_id
            peer.errors = [
                Error("validationError", "WARNING", "refused", None, [ErrorReference("orderId", order_id)])
            ]

    bench.run_until(
        manager, lambda: _task(manager, "T0001").state is TaskState.FAILED, each_step=reject_latest
    )
    assert [decode(Topic.ORDER, raw).order_id for raw in peer.orders_raw] == ["T0001-0", "T0001-1", "T0001-2"]
    task = _task(manager, "T0001")
    assert task.attempts == 3
    assert task.last_error is not None and "validationError" in task.last_error
    assert manager.stats["requeued"] == 2 and manager.stats["tasks_failed"] == 1
    assert manager.reservations.nodes_of("agv1") == {"A1"}


def test_manufacturer_filter_and_unknown_nodes(bench: Bench) -> None:
    bench.add_peer("agv1", "A1")
    manager = bench.start_manager(FleetConfig(manufacturer_filter="other"))
    bench.run_until(manager, lambda: manager.stats["ignored_messages"] > 0)
    assert manager.vehicles() == []
    with pytest.raises(ValueError, match="'Z9'"):
        manager.submit_task("A1", "Z9")
    with pytest.raises(ValueError, match="unknown dispatcher"):
        FleetManager(
            bench.layout, manager.store, manager.transport, bench.clock, FleetConfig(dispatcher="random")
        )


def test_cancel_is_repeated_until_a_reconnected_vehicle_drops_the_order(bench: Bench) -> None:
    peer = bench.add_peer("agv1", "A1")
    manager = bench.start_manager(FleetConfig(state_timeout_s=1.0))
    bench.run_until(manager, lambda: _idle(manager, "agv1"))
    manager.submit_task("B1", "C3")
    bench.run_until(manager, lambda: _view(manager, "agv1").order_id == "T0001-0")
    peer.obey_cancel = False  # the link is down: the cancel gets lost
    peer.drop_token()
    bench.run_until(manager, lambda: _task(manager, "T0001").state is TaskState.PENDING)
    bench.run_until(manager, lambda: len(peer.instant_actions) == 1)
    for _ in range(15):  # no repeats while the vehicle is unreachable
        bench.run_until(manager, lambda: True)
    assert len(peer.instant_actions) == 1

    peer.come_online()
    peer.obey_cancel = True
    bench.run_until(manager, lambda: len(peer.instant_actions) == 2)
    # the vehicle dropped the old order: it is idle again and gets the task's next attempt
    bench.run_until(manager, lambda: len(peer.orders_raw) == 2)
    assert decode(Topic.ORDER, peer.orders_raw[1]).order_id == "T0001-1"
    assert manager.stats["cancels_sent"] == 2


def test_pending_task_on_a_node_missing_from_the_layout_fails(bench: Bench) -> None:
    store = TaskStore(bench.db_path)
    store.add("A1", "Z9", 0)  # written under another layout
    store.close()
    manager = bench.start_manager()
    manager.step()
    task = _task(manager, "T0001")
    assert task.state is TaskState.FAILED
    assert task.last_error is not None and "Z9" in task.last_error


def test_operator_instant_action_reaches_the_vehicle_as_valid_vda5050(bench: Bench) -> None:
    peer = bench.add_peer("agv1", "A1")
    manager = bench.start_manager()
    with pytest.raises(ValueError, match="never reported"):
        manager.send_instant_action("agv9", "resume")
    bench.run_until(manager, lambda: _idle(manager, "agv1"))
    action_id = manager.send_instant_action("agv1", "resume")
    bench.run_until(manager, lambda: len(peer.instant_actions) == 1)
    (action,) = peer.instant_actions[0].actions
    assert (action.action_type, action.action_id) == ("resume", action_id)
    assert manager.stats["instant_actions_sent"] == 1


@pytest.mark.parametrize("failure", ["fatal_error", "connection_broken"])
def test_a_lost_vehicle_has_its_task_reassigned_and_done_by_another(bench: Bench, failure: str) -> None:
    agv1 = bench.add_peer("agv1", "A1")
    agv2 = bench.add_peer("agv2", "C3")
    manager = bench.start_manager()
    bench.run_until(manager, lambda: _idle(manager, "agv1") and _idle(manager, "agv2"))
    manager.submit_task("B1", "B3")  # agv1 is nearest to the pick
    bench.run_until(manager, lambda: _view(manager, "agv1").order_id == "T0001-0")
    assert len(agv2.orders_raw) == 0
    if failure == "fatal_error":  # e.g. a drive fault: FATAL, not tied to the order
        agv1.errors = [Error("driveFault", "FATAL", "wheel drive 2 in FAULT", None, [])]
    else:
        agv1.drop_token()
    bench.run_until(manager, lambda: len(agv2.first_orders()) == 1)
    task = _task(manager, "T0001")
    assert (task.state, task.vehicle, task.order_id, task.attempts) == (TaskState.ASSIGNED, "agv2", "T0001-1", 1)
    expected = "FATAL error (driveFault)" if failure == "fatal_error" else "connection CONNECTIONBROKEN"
    assert task.last_error is not None and expected in task.last_error
    assert not {"A1"} & set(n.node_id for n in _checked_order(agv2.orders_raw[0]).nodes)  # around agv1

    agv2.auto_drive = True
    bench.run_until(manager, lambda: _task(manager, "T0001").state is TaskState.DONE)
    assert _task(manager, "T0001").vehicle == "agv2"
    manager.submit_task("A2", "A3")  # nearer agv1, which is still lost: agv2 does it
    bench.run_until(manager, lambda: _task(manager, "T0002").state is TaskState.DONE)
    assert len(agv1.first_orders()) == 1 and len(agv2.first_orders()) == 2
    assert manager.stats["requeued"] == 1 and manager.stats["tasks_done"] == 2


def test_a_vehicle_lost_after_its_pick_fails_the_task_with_the_load_on_it_not_requeued(bench: Bench) -> None:
    """The load rides on the failed vehicle: another vehicle sent to the pick would find nothing there.
    The task fails, saying where the load is, and nothing is sent to another vehicle."""
    agv1 = bench.add_peer("agv1", "A1")
    agv2 = bench.add_peer("agv2", "C3")
    manager = bench.start_manager()
    bench.run_until(manager, lambda: _idle(manager, "agv1") and _idle(manager, "agv2"))
    manager.submit_task("B1", "B3")
    bench.run_until(manager, lambda: _view(manager, "agv1").order_id == "T0001-0")
    agv1.action_status["T0001-0-pick"] = "FINISHED"  # picked up at B1, then a drive fails
    agv1.errors = [Error("driveFault", "FATAL", "wheel drive 2 in FAULT", None, [])]
    bench.run_until(manager, lambda: _task(manager, "T0001").state is TaskState.FAILED)
    task = _task(manager, "T0001")
    assert task.last_error is not None and "the load is on vehicle agv1" in task.last_error
    assert len(agv2.orders_raw) == 0  # no order to another vehicle
    assert manager.stats["tasks_failed_with_load"] == 1 and manager.stats["requeued"] == 0


def test_a_broken_station_gets_no_new_work_until_repaired_even_across_a_restart(bench: Bench) -> None:
    peer = bench.add_peer("agv1", "A1")
    first = bench.start_manager()
    bench.run_until(first, lambda: _idle(first, "agv1"))
    with pytest.raises(ValueError, match="'Z9'"):
        first.set_broken("Z9", True)
    first.set_broken("C3", True, "conveyor jammed")
    first.submit_task("B1", "C3")  # drops at the broken station
    first.submit_task("A2", "A3")
    first.submit_task("C3", "B2")  # picks there
    assert first.broken_nodes() == {"C3": "conveyor jammed"}
    peer.auto_drive = True
    bench.run_until(first, lambda: _task(first, "T0002").state is TaskState.DONE)
    for _ in range(10):
        bench.run_until(first, lambda: True)
    assert [t.state for t in first.tasks()] == [TaskState.PENDING, TaskState.DONE, TaskState.PENDING]
    assert len(peer.first_orders()) == 1
    bench.stop_manager(first)

    second = bench.start_manager()  # the mark is stored with the tasks
    assert second.broken_nodes() == {"C3": "conveyor jammed"}
    for _ in range(10):
        bench.run_until(second, lambda: True)
    assert len(peer.first_orders()) == 1
    second.set_broken("C3", False)
    assert second.broken_nodes() == {}
    bench.run_until(second, lambda: all(t.state is TaskState.DONE for t in second.tasks()), timeout_s=5.0)
    assert [o.order_id for o in peer.first_orders()] == ["T0002-0", "T0001-0", "T0003-0"]


def test_a_hazardous_load_keeps_other_vehicles_out_of_its_separation_while_carried(bench: Bench) -> None:
    agv1 = bench.add_peer("agv1", "A1")
    agv2 = bench.add_peer("agv2", "C1")
    manager = bench.start_manager(FleetConfig(hazard_separation_hops=1))
    bench.run_until(manager, lambda: _idle(manager, "agv1") and _idle(manager, "agv2"))
    hazardous = manager.submit_task("A1", "A3", hazardous=True)  # up the west column, picked where it stands
    assert manager.store.get(hazardous.task_id).hazardous  # type: ignore[union-attr]
    bench.run_until(manager, lambda: manager.reservations.is_hazardous("agv1"))  # its pick is done: carrying
    manager.submit_task("B1", "B3")  # agv2 up the middle column: every node there is one hop from column A
    table = manager.reservations
    seen_apart: list[bool] = []

    def check() -> None:
        if table.is_hazardous("agv1") and table.has_route("agv2"):
            seen_apart.append(True)
            assert not table.nodes_of("agv2") & table.separation_of("agv1"), (table.nodes_of("agv2"),
                                                                              table.separation_of("agv1"))

    bench.run_until(manager, lambda: len(agv2.orders_raw) == 1, each_step=check)
    assert [n.released for n in _checked_order(agv2.orders_raw[0]).nodes][1:] == [False] * 3  # B1 is in the zone
    agv1.auto_drive = agv2.auto_drive = True
    bench.run_until(manager, lambda: all(t.state is TaskState.DONE for t in manager.tasks()), each_step=check)
    assert seen_apart and not table.is_hazardous("agv1")  # the load is down: no separation any more
    assert manager.stats["reservation_overlaps"] == 0


AUTO_RESUME = AutoResumeConfig((ResumeRule("pdoTimeout"),), after_s=1.0, retry_s=2.0, give_up_after_s=8.0)
PDO_TIMEOUT = Error("pdoTimeout", "FATAL", "drive 1 (front_left): no TPDO1 for 4 SYNCs", None, [])


def _resumes(peer: VehiclePeer) -> list[str]:
    return [a.action_id for m in peer.instant_actions for a in m.actions if a.action_type == "resume"]


def test_auto_resume_resumes_a_listed_fault_and_the_vehicle_finishes_its_order(bench: Bench) -> None:
    """The vehicle keeps its order through FAULT; the fleet resumes it (after_s), the errors go, the task is
    done by the same vehicle, not requeued."""
    agv1 = bench.add_peer("agv1", "A1")
    manager = bench.start_manager(FleetConfig(auto_resume=AUTO_RESUME))
    bench.run_until(manager, lambda: _idle(manager, "agv1"))
    manager.submit_task("B1", "B3")
    bench.run_until(manager, lambda: _view(manager, "agv1").order_id == "T0001-0")
    agv1.errors = [PDO_TIMEOUT]
    faulted_us = bench.clock.now_us()
    bench.run_until(manager, lambda: bool(_resumes(agv1)))
    assert bench.clock.now_us() - faulted_us >= 1_000_000  # not before after_s
    assert _task(manager, "T0001").state is TaskState.ASSIGNED and manager.stats["requeued"] == 0
    agv1.errors = []  # the resume took: the cause had gone
    agv1.auto_drive = True
    bench.run_until(manager, lambda: _task(manager, "T0001").state is TaskState.DONE)
    task = _task(manager, "T0001")
    assert (task.vehicle, task.attempts) == ("agv1", 0)
    assert _resumes(agv1) == ["fleet-resume-0"]
    assert (manager.stats["auto_resumes_sent"], manager.stats["auto_resume_recoveries"],
            manager.stats["auto_resume_give_ups"], manager.stats["requeued"]) == (1, 1, 0, 0)


def test_auto_resume_gives_a_fault_up_that_stays_or_that_no_rule_lists(bench: Bench) -> None:
    agv1 = bench.add_peer("agv1", "A1")
    agv2 = bench.add_peer("agv2", "C3")
    agv2.errors = [Error("driveFault", "FATAL", "drive 2 (front_right) EMCY 0x2310", None, [])]  # over-current
    manager = bench.start_manager(FleetConfig(auto_resume=AUTO_RESUME))
    bench.run_until(manager, lambda: _idle(manager, "agv1") and manager.tracker.get("agv2") is not None)
    manager.submit_task("B1", "B3")
    bench.run_until(manager, lambda: _view(manager, "agv1").order_id == "T0001-0")
    agv1.errors = [PDO_TIMEOUT]  # the vehicle refuses every resume: the cause persists
    bench.run_until(manager, lambda: manager.stats["requeued"] == 1, timeout_s=5.0)
    task = _task(manager, "T0001")
    assert task.last_error is not None and "still FATAL 8 s after the fault" in task.last_error
    assert len(_resumes(agv1)) == 4  # at 1, 3, 5 and 7 s
    assert manager.stats["auto_resume_give_ups"] == 1
    assert _resumes(agv2) == []  # never resumed, however long it has been FATAL
