"""Pick and drop through the whole chain in the SIL: the fleet's order -> the onboard load handler ->
LIFT_COMMAND -> the lift firmware -> the plant's load and chassis mass -> LIFT_STATUS -> the action's
end -> the fleet's task. The chassis carries the payload exactly during the transport, and the battery
pays for it."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path

import pytest

from fleet_manager.task_store import TaskState
from hil.scenario import SCENARIOS_DIR, load_scenario
from hil.sil_bench import SilBench
from interfaces.vda5050 import ActionStatus

pytestmark = pytest.mark.slow

CHUNK_US = 100_000  # the BMS integrates its energy every 100 ms


@dataclass(frozen=True)
class Sample:
    t_s: float
    mass_kg: float
    energy_j: float
    distance_m: float
    x_m: float
    y_m: float


def _run_sampled(bench: SilBench, limit_s: float) -> dict[str, list[Sample]]:
    samples: dict[str, list[Sample]] = {rig.serial: [] for rig in bench.agvs}
    end_us = round(limit_s * 1e6)
    while bench.clock.now_us() < end_us:
        bench.scheduler.run_until(bench.clock.now_us() + CHUNK_US)
        for rig in bench.agvs:
            body = rig.firmware.body
            samples[rig.serial].append(Sample(bench.clock.now_s(), body.mass_kg, rig.firmware.bms.energy_used_j,
                                              body.distance_m, body.x_m, body.y_m))
        tasks = bench.fleet.tasks()
        if len(tasks) == len(bench.scenario.tasks) and all(t.state is TaskState.DONE for t in tasks):
            break
    return samples


def _near(s: Sample, xy: tuple[float, float], tol_m: float = 0.1) -> bool:
    return math.hypot(s.x_m - xy[0], s.y_m - xy[1]) < tol_m


def test_the_chassis_carries_the_payload_from_pick_to_drop_in_the_smoke_run(tmp_path: Path) -> None:
    scenario = load_scenario(SCENARIOS_DIR / "smoke.yaml")
    bench = SilBench(scenario, db_path=tmp_path / "fleet.sqlite")
    try:
        samples = _run_sampled(bench, 60.0)
        summary = bench.summary()
        chassis_kg = scenario.vehicle.chassis.mass_kg
        nodes = scenario.layout.nodes
        for rig, task in zip(bench.agvs, scenario.tasks, strict=True):  # agv1 takes the first task, agv2 the second
            series = samples[rig.serial]
            loaded = [s for s in series if s.mass_kg > chassis_kg]
            assert loaded, f"{rig.serial} never carried its load"
            assert all(s.mass_kg == pytest.approx(chassis_kg + task.payload_kg) for s in loaded)
            # loaded from the pick node to the drop node, in one stretch, and bare before and after
            first, last = series.index(loaded[0]), series.index(loaded[-1])
            assert len(loaded) == last - first + 1
            source, dest = nodes[task.from_node], nodes[task.to_node]
            assert _near(loaded[0], (source.x_m, source.y_m)) and _near(loaded[-1], (dest.x_m, dest.y_m))
            assert loaded[-1].distance_m - loaded[0].distance_m > 3.0
            assert series[0].mass_kg == chassis_kg and series[-1].mass_kg == chassis_kg
            assert summary["agvs"][rig.serial]["payload_kg"] == 0.0
            # the lift, not a timer, ended both actions
            states = {s.action_type: s for s in rig.computer.executor.action_states.values()}
            assert states["pick"].action_status is ActionStatus.FINISHED
            assert states["pick"].result_description is not None
            assert states["pick"].result_description.startswith("picked ")
            assert states["pick"].result_description.endswith(f" kg at {task.from_node}")
            assert states["drop"].result_description == f"dropped at {task.to_node}"
        # the loads stand where they were dropped
        loads = bench.plant.floor_loads.on_floor.values()
        on_floor = sorted((round(load.x_m, 1), round(load.y_m, 1)) for load in loads)
        assert on_floor == sorted((round(nodes[t.to_node].x_m, 1), round(nodes[t.to_node].y_m, 1))
                                  for t in scenario.tasks)
        assert summary["tasks_done"] == 2
    finally:
        bench.close()


def test_a_loaded_metre_costs_more_battery_energy_than_an_unloaded_one(tmp_path: Path) -> None:
    """Two equal legs: 4 m east unloaded (A2 -> A3), then 4 m east with 80 kg (A3 -> A4). The drive's
    share of the energy (above the idle draw) per metre is higher loaded."""
    scenario_file = tmp_path / "equal_legs.yaml"
    scenario_file.write_text(
        "scenario:\n  name: equal_legs\n  layout: small_warehouse\n  seed: 3\n  time_limit_s: 60\n"
        "  agvs:\n    - {serial: agv1, start_node: A2}\n"
        "  tasks:\n    - {from: A3, to: A4, release_s: 0, payload_kg: 80}\n", encoding="utf-8")
    scenario = load_scenario(scenario_file)
    bench = SilBench(scenario, db_path=tmp_path / "fleet.sqlite")
    try:
        series = _run_sampled(bench, 60.0)["agv1"]
        assert bench.tasks_done() == 1
    finally:
        bench.close()
    idle_w = scenario.vehicle.battery.idle_power_w
    chassis_kg = scenario.vehicle.chassis.mass_kg
    drive_j = {True: 0.0, False: 0.0}
    metres = {True: 0.0, False: 0.0}
    for a, b in itertools.pairwise(series):
        loaded = b.mass_kg > chassis_kg
        drive_j[loaded] += (b.energy_j - a.energy_j) - idle_w * (b.t_s - a.t_s)
        metres[loaded] += b.distance_m - a.distance_m
    assert metres[True] == pytest.approx(4.0, abs=0.2) and metres[False] == pytest.approx(4.0, abs=0.2)
    per_metre_loaded, per_metre_bare = drive_j[True] / metres[True], drive_j[False] / metres[False]
    assert per_metre_loaded > 1.1 * per_metre_bare
