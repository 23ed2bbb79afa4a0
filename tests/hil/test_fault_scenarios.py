"""One scenario per fault of the catalogue: each runs through its fault without a crash, and the run
log shows the fault and what the vehicle, the fleet manager or the plant did about it.

Each run stops a few seconds after its fault ends (the full scenarios run with `agv sil run`)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from hil.faults import CATALOGUE
from hil.run_log import LogEvent
from hil.scenario import SCENARIOS_DIR, load_scenario
from hil.sil_bench import SilBench

pytestmark = pytest.mark.slow

FAULTS_DIR = SCENARIOS_DIR / "faults"
Check = Callable[[list[LogEvent], dict[str, Any]], bool]


def _onboard(events: list[LogEvent], event: str, words: str) -> bool:
    return any(e.source == "onboard" and e.agv == "agv1" and e.event == event and words in e.detail for e in events)


def _fault_and_requeue(error: str) -> Check:
    def check(events: list[LogEvent], summary: dict[str, Any]) -> bool:
        return (_onboard(events, "mode", "FAULT") and _onboard(events, "error+", error)
                and any(e.source == "fleet" and "requeued" in e.detail for e in events))
    return check


def _bus(key: str, counted: str) -> Check:
    """The bus model did it, and the vehicle noticed (its loss counters grew) or did not need to."""
    def check(events: list[LogEvent], summary: dict[str, Any]) -> bool:
        noticed = not counted or _onboard(events, "counters", counted)
        return bool(summary["agvs"]["agv1"]["can_bus"][key] > 0 and noticed)
    return check


def _no_fault(events: list[LogEvent], summary: dict[str, Any]) -> bool:
    return not _onboard(events, "mode", "FAULT")


def _slip(events: list[LogEvent], summary: dict[str, Any]) -> bool:
    return any(e.source == "plant" and e.agv == "agv1" and e.event == "slip+" for e in events)


def _estop_and_resume(events: list[LogEvent], summary: dict[str, Any]) -> bool:
    modes = [e.detail for e in events if e.source == "onboard" and e.agv == "agv1" and e.event == "mode"]
    return modes[-2:] == ["ESTOP", "AUTO"] and any(e.source == "bench" and "resume" in e.detail for e in events)


def _pedestrian(events: list[LogEvent], summary: dict[str, Any]) -> bool:
    return any(e.source == "fault" and "pedestrian" in e.detail for e in events)


EXPECTED: dict[str, tuple[float, Check]] = {  # fault -> (how long to run after its start, what must show)
    "drive_fault": (3.0, _fault_and_requeue("driveFault")),
    "node_silence": (3.0, _fault_and_requeue("heartbeat")),
    "can_frame_loss": (4.0, _bus("lost", "lost +")),
    "can_loss_burst": (3.0, _fault_and_requeue("")),
    "can_error_frames": (2.0, _bus("retransmissions", "")),
    "imu_bias_step": (3.0, _no_fault),
    "encoder_dropout": (3.0, _fault_and_requeue("driveFault")),
    "slippery_patch": (12.0, _slip),
    "scanner_blinded": (2.0, _fault_and_requeue("scannerFault")),
    "scanner_stuck": (2.0, _fault_and_requeue("scanner")),
    "marker_misread": (6.0, lambda events, summary: _onboard(events, "error+", "floorMarkerRefused")),
    "battery_sag": (2.0, _no_fault),
    "estop": (8.0, _estop_and_resume),
    "pedestrian_step_in": (4.0, _pedestrian),
}


def test_there_is_one_scenario_per_fault_of_the_catalogue() -> None:
    assert {p.stem for p in FAULTS_DIR.glob("*.yaml")} == set(CATALOGUE) == set(EXPECTED)


@pytest.mark.parametrize("fault", sorted(CATALOGUE))
def test_fault_scenario_shows_the_fault_and_the_reaction(fault: str, tmp_path: Path) -> None:
    scenario = load_scenario(FAULTS_DIR / f"{fault}.yaml")
    (spec,) = scenario.faults
    after_s, shows = EXPECTED[fault]
    bench = SilBench(scenario, db_path=tmp_path / "fleet.sqlite")
    try:
        bench.run(until_s=spec.at_s + (spec.duration_s or 0.0) + after_s)
        summary = bench.summary()
        events = bench.log.events
    finally:
        bench.close()
    injected = [e for e in events if e.source == "fault" and e.event == "inject"]
    assert len(injected) == 1 and injected[0].t_s == spec.at_s
    if spec.duration_s is not None:
        assert any(e.source == "fault" and e.event == "end" for e in events)
    (report,) = summary["faults"]
    assert report["fault"] == fault
    log_text = "\n".join(f"{e.t_s} {e.source} {e.agv} {e.event}: {e.detail}" for e in events)
    assert shows(events, summary), log_text
