"""End-to-end lockstep SIL runs: the whole stack on the smoke scenario, and the failures the
foundation must handle (a malformed order, a drive that falls silent, a fleet manager restart)."""

from __future__ import annotations

import dataclasses
import datetime as dt
import itertools
import json
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from fleet_manager.task_store import TaskState
from hil.report import deterministic_part
from hil.scenario import SCENARIOS_DIR, load_scenario
from hil.sil_bench import SilBench
from interfaces.transport import SIM_EPOCH_UTC
from interfaces.vda5050 import (
    PROTOCOL_VERSION,
    Action,
    InstantActions,
    Topic,
    actions,
    encode,
    parse_topic_key,
    topic_key,
    validate,
)
from interfaces.zenoh_transport import free_loopback_endpoint, open_session
from onboard.vehicle_computer import ONBOARD_GROUPS

pytestmark = pytest.mark.slow

SMOKE = SCENARIOS_DIR / "smoke.yaml"
REQUIRED_SUMMARY_FIELDS = {"tasks_total", "tasks_done", "collisions", "sim_time_s", "wall_time_s",
                           "real_time_factor", "position_rmse_m", "deadline_overruns"}


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """One smoke run with every published message captured and an outside observer attached."""
    listen = free_loopback_endpoint()
    bench = SilBench(load_scenario(SMOKE), db_path=tmp_path_factory.mktemp("smoke") / "fleet.sqlite",
                     zenoh_listen=(listen,))
    bench.ledger.captured = []
    observed: list[str] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            observed.append(str(sample.key_expr))

    observer = open_session(connect=[listen])
    subscriber = observer.declare_subscriber("uagv/**", on_sample)
    deadline = time.monotonic() + 5.0
    while len(list(observer.info.peers_zid())) < 1 + len(bench.agvs) and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.3)  # let the observer's subscription reach every peer
    try:
        bench.run()
        time.sleep(0.3)
        with lock:
            seen = list(observed)
        yield {"bench": bench, "summary": bench.summary(), "captured": list(bench.ledger.captured), "observed": seen}
    finally:
        subscriber.undeclare()
        observer.close()
        bench.close()


def test_smoke_run_completes_every_task_without_collision(smoke_run: dict[str, Any]) -> None:
    s = smoke_run["summary"]
    assert s.keys() >= REQUIRED_SUMMARY_FIELDS
    assert s["ended_by"] == "all tasks done"
    assert s["tasks_total"] == 2
    assert s["tasks_done"] == 2
    assert s["collisions"] == 0
    assert s["sim_time_s"] < 60.0
    # wheel odometry + gyro over a short run: centimetre-level
    assert s["position_rmse_m"] < 0.05
    assert s["position_max_error_m"] < 0.10
    for agv in s["agvs"].values():
        assert agv["mode"] == "IDLE" and agv["errors"] == []
        assert agv["distance_driven_m"] > 3.0
        assert agv["orders_accepted"] == 1
        # the follower holds the route through its corners and reaches every node inside its range
        assert agv["max_cross_track_m"] < 0.08
        assert agv["nodes_passed_outside_deviation"] == 0
        # one SYNC, four RPDOs, eight TPDOs per 5 ms cycle plus sensors and heartbeats
        assert 1800 < agv["can_frames_per_sim_s"] < 2300


def test_states_carry_rate_group_timing_and_the_estimators_counters(smoke_run: dict[str, Any]) -> None:
    """Every tenth second's first state has one information entry per onboard rate group and one with
    the EKF's gate and slip counters, which count up as the run goes (issue 4: telemetry)."""
    groups = {g.name for g in ONBOARD_GROUPS}
    slip_events: list[int] = []
    for key, payload in smoke_run["captured"]:
        _, serial, topic = parse_topic_key(key)
        if topic is not Topic.STATE or serial != "agv1":
            continue
        info = json.loads(payload).get("information")
        if not info:
            continue
        timing = {r["referenceValue"] for i in info if i["infoType"] == "rateGroupTiming"
                  for r in i["infoReferences"] if r["referenceKey"] == "rateGroup"}
        assert timing == groups
        (estimator,) = [i for i in info if i["infoType"] == "estimatorHealth"]
        refs = {r["referenceKey"]: r["referenceValue"] for r in estimator["infoReferences"]}
        assert {"rejectedOdometry", "rejectedGyro", "fusedMarkerFixes", "slipEvents", "positionStdM"} <= refs.keys()
        slip_events.append(int(refs["slipEvents"]))
    assert len(slip_events) >= 3  # a state with them every 10 s of the run
    assert slip_events == sorted(slip_events)
    ekf = smoke_run["bench"].rig("agv1").computer.ekf
    assert slip_events[-1] <= ekf.slip_events


def test_every_message_produced_validates_against_the_official_schemas(smoke_run: dict[str, Any]) -> None:
    captured: list[tuple[str, bytes]] = smoke_run["captured"]
    by_topic: dict[Topic, int] = {}
    new_orders = 0
    for key, payload in captured:
        _, _, topic = parse_topic_key(key)
        message = json.loads(payload)
        assert validate(topic, message) == [], f"{key}: {validate(topic, message)}"
        by_topic[topic] = by_topic.get(topic, 0) + 1
        if topic is Topic.ORDER and message["orderUpdateId"] == 0:
            new_orders += 1
    assert {Topic.ORDER, Topic.STATE, Topic.CONNECTION, Topic.FACTSHEET, Topic.VISUALIZATION} <= by_topic.keys()
    assert new_orders == 2  # the rest of the order messages are updates that extend each order's base
    assert by_topic[Topic.ORDER] > new_orders


def test_visualizations_come_each_second_between_the_periodic_states(smoke_run: dict[str, Any]) -> None:
    """1 Hz, half a period off the state's grid (onboard.vehicle_computer.VISUALIZATION_PHASE_US): the two
    1 Hz messages in one cycle made the onboard's most expensive cycles (issue 4)."""
    stamps = [dt.datetime.fromisoformat(json.loads(p)["timestamp"].replace("Z", "+00:00"))
              for k, p in smoke_run["captured"] if k.endswith("/agv1/visualization")]
    offsets_s = [(t - SIM_EPOCH_UTC).total_seconds() for t in stamps]
    assert len(offsets_s) > 5
    assert all(abs(b - a - 1.0) < 0.011 for a, b in itertools.pairwise(offsets_s))
    assert all(abs(x % 1.0 - 0.5) < 0.011 for x in offsets_s)  # within the fleet link's 10 Hz grid


def test_states_report_order_progress_and_header_ids_count_per_topic(smoke_run: dict[str, Any]) -> None:
    states = [json.loads(p) for k, p in smoke_run["captured"] if k.endswith("/agv1/state")]
    assert [s["headerId"] for s in states] == list(range(len(states)))
    finished = [s for s in states if s["orderId"] and not s["nodeStates"]
                and all(a["actionStatus"] == "FINISHED" for a in s["actionStates"])]
    assert finished, "agv1 never reported its order finished"
    assert finished[-1]["lastNodeId"] == "B2"
    # at least one state per second of simulated time (VDA 5050 asks for one every 30 s at least)
    assert len(states) >= smoke_run["summary"]["sim_time_s"] * 0.9


def test_an_outside_observer_on_zenoh_listen_sees_the_traffic(smoke_run: dict[str, Any]) -> None:
    observed: list[str] = smoke_run["observed"]
    assert any(k.endswith("/agv1/state") for k in observed)
    assert any(k.endswith("/agv2/state") for k in observed)
    assert any(k.endswith("/order") for k in observed)


def test_the_same_scenario_and_seed_give_an_identical_summary(smoke_run: dict[str, Any], tmp_path: Path) -> None:
    again = SilBench(load_scenario(SMOKE), db_path=tmp_path / "fleet.sqlite")
    try:
        again.run()
        summary = again.summary()
    finally:
        again.close()
    assert deterministic_part(summary) == deterministic_part(smoke_run["summary"])


def test_another_seed_gives_another_run(smoke_run: dict[str, Any], tmp_path: Path) -> None:
    other = SilBench(load_scenario(SMOKE), seed=11, db_path=tmp_path / "fleet.sqlite")
    try:
        other.run()
        summary = other.summary()
    finally:
        other.close()
    assert summary["tasks_done"] == 2
    assert deterministic_part(summary) != deterministic_part(smoke_run["summary"])


# -- failures -----------------------------------------------------------------------------------------


@pytest.fixture
def bench(tmp_path: Path) -> Iterator[SilBench]:
    b = SilBench(load_scenario(SMOKE), db_path=tmp_path / "fleet.sqlite")
    try:
        yield b
    finally:
        b.close()


def _run_until(bench: SilBench, condition: Any, limit_s: float) -> None:
    end = bench.clock.now_us() + round(limit_s * 1e6)
    while bench.clock.now_us() < end:
        bench.scheduler.run_until(bench.clock.now_us() + 100_000)
        if condition():
            return
    raise AssertionError(f"condition not met within {limit_s} s of simulated time")


def test_a_malformed_order_is_rejected_in_state_errors_and_the_current_order_kept(bench: SilBench) -> None:
    agv1 = bench.agvs[0].computer
    _run_until(bench, lambda: agv1.executor.order_id != "" and agv1.supervisor.may_drive, 10.0)
    order_id = agv1.executor.order_id
    key = topic_key(bench.scenario.vehicle.manufacturer, "agv1", Topic.ORDER)
    outlet = bench.fleet.transport.publisher(key)
    outlet.put(b'{"headerId": 99, "orderId": 12, "nodes": "not a list"}')
    bench.scheduler.run_until(bench.clock.now_us() + 200_000)
    state = agv1.build_state()
    errors = [e for e in state.errors if e.error_type == "validationError"]
    assert errors and errors[0].error_level == "WARNING"
    assert state.order_id == order_id  # the vehicle keeps its order
    _run_until(bench, lambda: bench.tasks_done() == 2, 60.0)  # the running order still completes
    # VDA 5050 §6.6.4.1: the warning is reported until the vehicle accepts a new order
    assert [e.error_type for e in agv1.build_state().errors] == ["validationError"]


def test_a_drive_that_stops_its_heartbeat_faults_the_vehicle_and_stops_the_wheels(bench: SilBench) -> None:
    rig = bench.agvs[0]
    body = rig.firmware.body
    _run_until(bench, lambda: math.hypot(*body.velocity_world) > 0.3, 15.0)
    rig.firmware.drives[0].crash()
    crash_s = bench.clock.now_s()
    _run_until(bench, lambda: rig.computer.supervisor.mode == "FAULT", 1.0)
    assert bench.clock.now_s() - crash_s <= 0.4  # consumer timeout 250 ms, checked every 5 ms
    bench.scheduler.run_until(bench.clock.now_us() + 2_000_000)
    assert math.hypot(*body.velocity_world) < 0.01
    assert all(abs(p.speed_rad_s) < 0.05 for p in body.wheels)
    state = rig.computer.build_state()
    kinds = {e.error_type: e.error_level for e in state.errors}
    assert kinds.get("heartbeatLost") == "FATAL"
    # the fleet manager sees the FATAL error and takes the task away from this vehicle
    bench.scheduler.run_until(bench.clock.now_us() + 1_000_000)
    task = next(t for t in bench.fleet.tasks() if t.from_node == "A2")
    assert task.vehicle != "agv1" or task.state is not TaskState.ASSIGNED


def test_a_restarted_fleet_manager_finishes_the_task_it_finds_in_sqlite(bench: SilBench) -> None:
    _run_until(bench, lambda: all(t.state is TaskState.ASSIGNED for t in bench.fleet.tasks())
               and len(bench.fleet.tasks()) == 2, 10.0)
    sent_before = bench.fleet.stats["orders_sent"]
    assert sent_before == 2
    restarted = bench.restart_fleet_manager()
    assert restarted.stats["tasks_recovered"] == 2
    _run_until(bench, lambda: bench.tasks_done() == 2, 60.0)
    assert restarted.stats["orders_sent"] == 0  # nothing sent twice
    assert all(t.state is TaskState.DONE for t in restarted.tasks())


def test_an_estop_stops_the_vehicle_until_release_and_resume_then_the_order_goes_on(bench: SilBench) -> None:
    rig = bench.agvs[0]
    body, computer = rig.firmware.body, rig.computer
    _run_until(bench, lambda: math.hypot(*body.velocity_world) > 0.3, 15.0)
    order_id = computer.executor.order_id
    rig.firmware.estop.pressed = True
    _run_until(bench, lambda: computer.supervisor.mode == "ESTOP", 0.5)
    bench.scheduler.run_until(bench.clock.now_us() + 2_000_000)
    assert math.hypot(*body.velocity_world) < 0.01
    state = computer.build_state()
    assert state.safety_state.e_stop == "MANUAL"
    assert [(e.error_type, e.error_level) for e in state.errors] == [("eStopPressed", "WARNING")]
    # released: the vehicle stays put until it is told to resume
    rig.firmware.estop.pressed = False
    bench.scheduler.run_until(bench.clock.now_us() + 1_000_000)
    assert computer.supervisor.mode == "ESTOP" and math.hypot(*body.velocity_world) < 0.01
    key = topic_key(bench.scenario.vehicle.manufacturer, "agv1", Topic.INSTANT_ACTIONS)
    resume = InstantActions(0, "2026-01-01T00:00:00.000Z", PROTOCOL_VERSION, bench.scenario.vehicle.manufacturer,
                            "agv1", [Action("resume", "resume-1", "HARD")])
    bench.fleet.transport.publisher(key).put(encode(resume))
    _run_until(bench, lambda: computer.supervisor.mode == "AUTO", 1.0)
    assert computer.build_state().safety_state.e_stop == "NONE"
    # the fleet manager kept the order through the e-stop (a warning, not a fault): it finishes
    _run_until(bench, lambda: bench.tasks_done() == 2, 60.0)
    task = next(t for t in bench.fleet.tasks() if t.vehicle == "agv1")
    assert task.order_id == order_id and task.attempts == 0


def test_a_paused_vehicle_stops_keeps_its_order_past_the_order_timeout_and_drives_on(tmp_path: Path) -> None:
    """VDA 5050 startPause / stopPause, sent by the fleet manager: the vehicle comes to rest at its own
    limits (the action RUNNING until it stands, then FINISHED), reports paused, and the fleet does not
    count the pause toward its order timeout; after stopPause the order goes on and the task is done.
    (One vehicle: a second one waiting behind the paused one would time out, rightly.)"""
    smoke = load_scenario(SMOKE)
    bench = SilBench(dataclasses.replace(smoke, agvs=smoke.agvs[:1]), db_path=tmp_path / "fleet.sqlite")
    try:
        _pause_and_drive_on(bench)
    finally:
        bench.close()


def _pause_and_drive_on(bench: SilBench) -> None:
    rig = bench.agvs[0]
    body, computer = rig.firmware.body, rig.computer
    bench.fleet.config = dataclasses.replace(bench.fleet.config, order_timeout_s=25.0)
    _run_until(bench, lambda: math.hypot(*body.velocity_world) > 0.5, 15.0)
    order_id = computer.executor.order_id
    pause_id = bench.fleet.send_instant_action("agv1", actions.START_PAUSE)
    _run_until(bench, lambda: computer.build_state().paused is True, 0.5)
    pause = next(a for a in computer.build_state().action_states if a.action_id == pause_id)
    assert pause.action_status == "RUNNING"  # still slowing down
    _run_until(bench, lambda: math.hypot(*body.velocity_world) < 0.01, 5.0)
    _run_until(bench, lambda: next(a for a in computer.build_state().action_states
                                   if a.action_id == pause_id).action_status == "FINISHED", 1.0)
    standing = (body.x_m, body.y_m)
    bench.scheduler.run_until(bench.clock.now_us() + 30_000_000)  # paused longer than the order timeout
    assert math.dist(standing, (body.x_m, body.y_m)) < 0.01
    assert computer.supervisor.mode == "AUTO" and computer.executor.order_id == order_id
    paused_task = next(t for t in bench.fleet.tasks() if t.order_id == order_id)
    assert paused_task.attempts == 0 and paused_task.vehicle == "agv1"  # not given up while paused
    stop_id = bench.fleet.send_instant_action("agv1", actions.STOP_PAUSE)
    _run_until(bench, lambda: math.hypot(*body.velocity_world) > 0.3, 5.0)
    assert next(a for a in computer.build_state().action_states if a.action_id == stop_id).action_status == "FINISHED"
    assert computer.build_state().paused is False
    _run_until(bench, lambda: any(t.order_id == order_id and t.state == TaskState.DONE for t in bench.fleet.tasks()),
               60.0)
    assert next(t for t in bench.fleet.tasks() if t.order_id == order_id).attempts == 0
