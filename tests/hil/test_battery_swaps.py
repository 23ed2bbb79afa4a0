"""Issue 6's battery run on the lockstep bench (CAN in the loop): four AGVs, two of them starting just above
the fleet's battery floor, a swap station whose own controller exchanges packs, and one vehicle whose
drive trips on the way to its first pick. Every task must complete, a swap must finish (the fleet sees the
vehicle's batterySwap FINISHED, which it reports only when its BMS shows the new pack), no pack may go
below the threshold, and the broken vehicle's task must be done by another vehicle."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from fleet_manager.task_store import TaskState
from hil.run_log import LogEvent
from hil.scenario import SCENARIOS_DIR, Scenario, load_scenario
from hil.sil_bench import SilBench

pytestmark = pytest.mark.slow

SCENARIO = SCENARIOS_DIR / "battery_swaps.yaml"
SAMPLE_PERIOD_S = 1.0


@dataclass(frozen=True)
class SwapRun:
    scenario: Scenario
    summary: dict[str, Any]
    events: list[LogEvent]
    soc: dict[str, list[tuple[float, float]]]  # serial -> (sim time s, the BMS's state of charge 0..1)
    swaps_finished_onboard: dict[str, int]  # serial -> batterySwap actions its computer ended FINISHED


def run_battery_swaps(db_dir: Path) -> SwapRun:
    scenario = load_scenario(SCENARIO)
    bench = SilBench(scenario, db_path=db_dir / "fleet.sqlite")
    soc: dict[str, list[tuple[float, float]]] = {rig.serial: [] for rig in bench.agvs}

    def sample(t_s: float, _done: int, _total: int) -> None:
        for rig in bench.agvs:  # the firmware's pack, not what onboard decoded from it
            soc[rig.serial].append((t_s, rig.firmware.bms.soc))

    try:
        bench.run(progress=sample, progress_every_s=SAMPLE_PERIOD_S)
        return SwapRun(scenario, bench.summary(), bench.log.ordered(), soc,
                       {rig.serial: rig.computer.battery_swap.swaps_finished for rig in bench.agvs})
    finally:
        bench.close()


@pytest.fixture(scope="module")
def swap_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SwapRun]:
    yield run_battery_swaps(tmp_path_factory.mktemp("battery_swaps"))


def _failed_vehicle(run: SwapRun) -> tuple[str, float]:
    fault = next(f for f in run.scenario.faults if f.fault == "drive_fault")
    assert fault.agv is not None
    return fault.agv, fault.at_s


def test_the_scenario_is_the_must_show(swap_run: SwapRun) -> None:
    sc = swap_run.scenario
    assert len(sc.agvs) >= 4 and sc.fleet.swap_stations
    low = [a for a in sc.agvs if a.initial_soc < sc.fleet.soc_threshold + 0.01]
    assert len(low) >= 2  # they must swap within the run: a pack a task's energy above the floor


def test_every_task_completes(swap_run: SwapRun) -> None:
    s = swap_run.summary
    assert s["ended_by"] == "all tasks done", s["tasks"]
    assert s["tasks_done"] == s["tasks_total"] == len(swap_run.scenario.tasks)
    assert s["tasks_failed"] == 0 and s["collisions"] == 0


def test_a_swap_finished_at_the_station(swap_run: SwapRun) -> None:
    s = swap_run.summary
    assert s["fleet"]["swaps_done"] >= 1 and s["fleet"]["swaps_failed"] == 0
    assert s["fleet"]["tasks_refused_for_battery"] >= 1  # a low vehicle was not given a task it could not end
    station = swap_run.scenario.fleet.swap_stations[0]
    swaps = s["swap_stations"][station.node_id]
    assert len(swaps) >= s["fleet"]["swaps_done"]
    for swap in swaps:
        serial = swap["serial"]
        assert swap["soc_before"] < swap_run.scenario.fleet.soc_threshold + 0.01
        assert s["agvs"][serial]["battery_swaps"] >= 1
        # after the exchange the vehicle's pack reads full, less what it drew since
        after = [v for t, v in swap_run.soc[serial] if t > swap["time_s"] + SAMPLE_PERIOD_S]
        assert after and min(after) > 0.99
    # the fleet's count is of FINISHED actions, and each of those was ended by the vehicle's own BMS check
    assert sum(swap_run.swaps_finished_onboard.values()) >= s["fleet"]["swaps_done"]


def test_no_pack_below_the_threshold_at_any_sample(swap_run: SwapRun) -> None:
    threshold = swap_run.scenario.fleet.soc_threshold
    sim_s = swap_run.summary["sim_time_s"]
    for serial, samples in swap_run.soc.items():
        assert len(samples) >= int(sim_s / SAMPLE_PERIOD_S)  # every second of the run
        lowest = min(v for _, v in samples)
        assert lowest >= threshold, f"{serial}: SoC {lowest:.5f} below {threshold}"


def test_the_failed_vehicles_task_was_done_by_another(swap_run: SwapRun) -> None:
    failed, at_s = _failed_vehicle(swap_run)
    fleet = [e for e in swap_run.events if e.source == "fleet" and e.event == "task"]
    # the task the vehicle held when its drive tripped (assigned before, not done before); detail
    # "T0001 B4->C2 ASSIGNED"
    held = [e.detail.split()[0] for e in fleet if e.agv == failed and e.t_s <= at_s and "ASSIGNED" in e.detail]
    assert held, f"{failed} had no task when it failed"
    task_id = held[-1]
    assert not any(e.detail.startswith(f"{task_id} ") and "DONE" in e.detail and e.t_s <= at_s for e in fleet)
    assert any(e.source == "onboard" and e.agv == failed and e.event == "mode" and "FAULT" in e.detail
               for e in swap_run.events)
    task = next(t for t in swap_run.summary["tasks"] if t["task_id"] == task_id)
    assert task["state"] == str(TaskState.DONE) and task["vehicle"] not in (None, failed)
    assert swap_run.summary["agvs"][failed]["mode"].endswith("FAULT")
