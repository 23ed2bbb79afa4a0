"""A hazardous load in the lockstep SIL bench (CAN in the loop; decision 56): agv1 carries it along the
south aisle while agv2 stands idle within the separation of the loaded leg. The fleet moves agv2 out by a
move order before the load passes; agv3, idle outside the zone, stays. The task completes and seed 001's
overlap ratio over the carrier's fleet steps, measured on the vehicles' reported last nodes, is 0."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from hil.scenario import SCENARIOS_DIR, load_scenario
from hil.sil_bench import SilBench
from interfaces.vda5050 import Topic, decode

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def hazard_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    scenario = load_scenario(SCENARIOS_DIR / "hazardous_load.yaml")
    assert [t.hazardous for t in scenario.tasks] == [True]
    bench = SilBench(scenario, db_path=tmp_path_factory.mktemp("hazard") / "fleet.sqlite")
    bench.ledger.captured = []
    try:
        bench.run()
        summary = bench.summary()
        captured = list(bench.ledger.captured)
        final_nodes = {v.serial_number: v.last_node_id for v in bench.fleet.vehicles()}
    finally:
        bench.close()
    yield {"summary": summary, "captured": captured, "final_nodes": final_nodes}


def test_the_hazardous_task_completes_and_no_vehicle_comes_within_its_separation(hazard_run: dict[str, Any]) -> None:
    s = hazard_run["summary"]
    assert (s["ended_by"], s["tasks_done"], s["tasks_failed"], s["collisions"]) == ("all tasks done", 1, 0, 0)
    fleet = s["fleet"]
    assert fleet["hazard_steps"] > 0
    assert fleet["hazard_overlaps"] == 0 and s["hazard_overlap_ratio"] == 0.0
    assert fleet["reservation_overlaps"] == 0 and fleet["idle_moves_failed"] == 0


def test_the_idle_vehicle_in_the_zone_is_moved_by_an_order_and_the_other_left_alone(
        hazard_run: dict[str, Any]) -> None:
    assert hazard_run["summary"]["fleet"]["idle_vehicles_moved"] == 1
    orders: dict[str, list[Any]] = {}
    for key, payload in hazard_run["captured"]:
        if key.endswith("/order"):
            order = decode(Topic.ORDER, payload)
            orders.setdefault(order.serial_number, []).append(order)
    assert "agv3" not in orders
    move = orders["agv2"][0]
    assert move.order_id.startswith("move-agv2-") and all(not n.actions for n in move.nodes)
    target = move.nodes[-1].node_id
    # Outside two hops of A2 - A3 - A4 in the small warehouse: the north row but C3.
    assert target in {"C1", "C2", "C4", "C5"} and hazard_run["final_nodes"]["agv2"] == target
