"""Incremental release in the lockstep SIL bench (CAN in the loop): four AGVs serve four crossing tasks
in the small warehouse (two of them head-on along the north row). The order messages the AGVs received
are read back from the bench's ledger: every order is a released base and an unreleased horizon,
extended by order updates stitched on the last base node with orderUpdateId + 1. After every fleet
manager step the reservation table is checked: no two vehicles ever hold the same node or lane."""

from __future__ import annotations

import dataclasses
import itertools
import json
from collections import defaultdict
from collections.abc import Iterator
from typing import Any

import pytest

from fleet_manager.task_store import TaskState
from hil.scenario import SCENARIOS_DIR, AgvPlacement, TaskSpec, load_scenario
from hil.sil_bench import SilBench
from interfaces.vda5050 import Topic, check_order, decode

pytestmark = pytest.mark.slow

FOUR_AGVS = (AgvPlacement("agv1", "P1"), AgvPlacement("agv2", "P2"), AgvPlacement("agv3", "C1"),
             AgvPlacement("agv4", "C5"))
CROSSING = (TaskSpec("A2", "B4", 0.0), TaskSpec("A4", "B2", 0.0), TaskSpec("C2", "C4", 0.0), TaskSpec("C4", "C2", 0.0))


@pytest.fixture(scope="module")
def four_agv_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    scenario = dataclasses.replace(load_scenario(SCENARIOS_DIR / "smoke.yaml"), agvs=FOUR_AGVS, tasks=CROSSING)
    bench = SilBench(scenario, db_path=tmp_path_factory.mktemp("four") / "fleet.sqlite")
    bench.ledger.captured = []
    shared: list[tuple[float, str, str, str]] = []  # (t, node or lane, vehicle, vehicle)
    steps = [0]
    fleet_step = bench.fleet.step

    def checked_step() -> None:
        fleet_step()
        steps[0] += 1
        table = bench.fleet.reservations
        vehicles = table.vehicles()
        held = {v: (table.nodes_of(v), table.lanes_of(v)) for v in vehicles}
        for i, a in enumerate(vehicles):
            for b in vehicles[i + 1 :]:
                for item in (held[a][0] & held[b][0]) | (held[a][1] & held[b][1]):
                    shared.append((bench.clock.now_s(), item, a, b))

    bench.fleet.step = checked_step  # type: ignore[method-assign]  # observes the real step, changes nothing
    try:
        bench.run()
        summary = bench.summary()
        tasks = bench.fleet.tasks()
        captured = list(bench.ledger.captured)
    finally:
        bench.close()
    yield {"summary": summary, "tasks": tasks, "captured": captured, "shared": shared, "steps": steps[0]}


def _orders(run: dict[str, Any]) -> dict[str, list[Any]]:
    """order id -> the order messages sent for it, in the order they were published."""
    out: dict[str, list[Any]] = defaultdict(list)
    for key, payload in run["captured"]:
        if key.endswith("/order"):
            order = decode(Topic.ORDER, payload)
            out[order.order_id].append(order)
    return out


def test_four_agvs_complete_every_task_without_collision(four_agv_run: dict[str, Any]) -> None:
    summary = four_agv_run["summary"]
    assert [t.state for t in four_agv_run["tasks"]] == [TaskState.DONE] * 4, json.dumps(summary["fleet"])
    assert summary["tasks_done"] == 4 and summary["collisions"] == 0
    assert summary["fleet"]["deadlocks_unresolved"] == 0


def test_no_two_vehicles_ever_hold_the_same_node_or_lane(four_agv_run: dict[str, Any]) -> None:
    assert four_agv_run["steps"] > 100
    assert four_agv_run["shared"] == []
    assert four_agv_run["summary"]["fleet"]["reservation_overlaps"] == 0


def test_orders_are_sent_as_base_and_horizon_and_extended_by_stitched_updates(four_agv_run: dict[str, Any]) -> None:
    orders = _orders(four_agv_run)
    assert orders and four_agv_run["summary"]["fleet"]["order_updates_sent"] > 0
    with_horizon = 0
    for order_id, messages in orders.items():
        first = messages[0]
        assert first.order_update_id == 0, order_id
        assert first.nodes[0].released and check_order(first) == []
        with_horizon += any(not n.released for n in first.nodes)
        for before, update in itertools.pairwise(messages):
            assert check_order(update) == [], order_id
            assert update.order_update_id == before.order_update_id + 1, order_id
            base = [n for n in before.nodes if n.released]
            stitch = update.nodes[0]
            assert (stitch.node_id, stitch.sequence_id) == (base[-1].node_id, base[-1].sequence_id), order_id
            assert stitch.released
        # The last message released the whole route: the vehicle drove it to the end.
        assert all(n.released for n in messages[-1].nodes), order_id
    assert with_horizon >= 1
