"""One scenario per fault of the catalogue: each runs through its fault without a crash, and the run
log shows the fault and what the vehicle, the fleet manager or the plant did about it.

Each run stops a few seconds after its fault ends (the full scenarios run with `agv sil run`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from hil.faults import CATALOGUE
from hil.run_log import LogEvent
from hil.scenario import SCENARIOS_DIR, load_scenario
from hil.sil_bench import SilBench

pytestmark = pytest.mark.slow

FAULTS_DIR = SCENARIOS_DIR / "faults"


@dataclass(frozen=True)
class Probe:
    """What the bench's parts say at one instant (taken just before the fault and at the end)."""

    imu_bias_rad_s: float  # the IMU's true gyro bias (firmware)
    ekf_bias_rad_s: float  # the EKF's estimate of it (onboard)
    bms_voltage_v: float  # the pack voltage onboard decoded from BMS_STATUS


def probe(bench: SilBench) -> Probe:
    rig = bench.rig("agv1")
    return Probe(rig.firmware.imu.gyro_bias_rad_s, rig.computer.ekf.gyro_bias_rad_s,
                 float(rig.computer.sensors.bms.values.get("voltage", math.nan)))


@dataclass(frozen=True)
class Run:
    events: list[LogEvent]
    summary: dict[str, Any]
    before: Probe
    after: Probe


Check = Callable[[Run], bool]


def _onboard(run: Run, event: str, words: str) -> bool:
    return any(e.source == "onboard" and e.agv == "agv1" and e.event == event and words in e.detail
               for e in run.events)


def _fault_with_the_load_on_board(error: str) -> Check:
    """The vehicle faults after its pick: the load rides on it, so the fleet fails the task (for an
    operator to recover the load) instead of sending another vehicle to an empty pick (decision 47)."""
    def check(run: Run) -> bool:
        return (_onboard(run, "mode", "FAULT") and _onboard(run, "error+", error)
                and any(e.source == "fleet" and "FAILED" in e.detail for e in run.events)
                and not any(e.source == "fleet" and "requeued" in e.detail for e in run.events))
    return check


def _stop_and_recover(error: str) -> Check:
    """A watchdog's STOP: a WARNING (the vehicle keeps its order, nothing is requeued), the scanner's
    protective stop held, and the vehicle moving again once the fault is over (the restart delay)."""
    def check(run: Run) -> bool:
        onboard = [e for e in run.events if e.source == "onboard" and e.agv == "agv1"]
        raised = next((e.t_s for e in onboard if e.event == "error+" and error in e.detail and "WARNING" in e.detail),
                      None)
        ended = next((e.t_s for e in run.events if e.source == "fault" and e.event == "end"), None)
        if raised is None or ended is None:
            return False
        stopped = any(e.event == "field" and "protective stop" in e.detail and e.t_s >= raised for e in onboard)
        cleared = any(e.event == "error-" and error in e.detail and e.t_s >= ended for e in onboard)
        moving = any(e.event == "field" and "moving again" in e.detail and e.t_s > ended for e in onboard)
        return (stopped and cleared and moving and not _onboard(run, "mode", "FAULT")
                and not any(e.source == "fleet" and "requeued" in e.detail for e in run.events))
    return check


def _bus(key: str, counted: str) -> Check:
    """The bus model did it, and the vehicle noticed (its loss counters grew) or did not need to."""
    def check(run: Run) -> bool:
        noticed = not counted or _onboard(run, "counters", counted)
        return bool(run.summary["agvs"]["agv1"]["can_bus"][key] > 0 and noticed)
    return check


def _bias_followed(run: Run) -> bool:
    """The IMU's bias jumped by the step and the EKF's bias state moved the same way, without a fault."""
    step = run.after.imu_bias_rad_s - run.before.imu_bias_rad_s
    followed = run.after.ekf_bias_rad_s - run.before.ekf_bias_rad_s
    return abs(step - 0.02) < 0.002 and followed > 0.005 and not _onboard(run, "mode", "FAULT")


def _voltage_sagged(run: Run) -> bool:
    return run.before.bms_voltage_v - run.after.bms_voltage_v > 5.0 and not _onboard(run, "mode", "FAULT")


def _slip(run: Run) -> bool:
    return any(e.source == "plant" and e.agv == "agv1" and e.event == "slip+" for e in run.events)


def _estop_and_resume(run: Run) -> bool:
    """ESTOP at the press, and AUTO again only after the operator's resume (not at the release)."""
    modes = [(e.t_s, e.detail) for e in run.events if e.source == "onboard" and e.agv == "agv1" and e.event == "mode"]
    resumed = [e.t_s for e in run.events if e.source == "bench" and "resume" in e.detail]
    after_estop = [m for m in modes if m[0] > next((t for t, d in modes if d == "ESTOP"), float("inf"))]
    return bool(resumed) and bool(after_estop) and after_estop[0][1] == "AUTO" and after_estop[0][0] >= resumed[0]


def _crossing(run: Run) -> bool:
    """Someone really crossed in front of agv1 (the crowd's track passes within 1.5 m of it), its
    scanner's fields reacted, and nobody was touched."""
    return (any(e.source == "fault" and "steps into the path" in e.detail for e in run.events)
            and run.summary["pedestrian_closest_approach_m"]["agv1"] < 1.5
            and _onboard(run, "field", "")
            and not any(e.source == "plant" and "pedestrian" in e.detail for e in run.events))


def _slow_navigation(run: Run) -> bool:
    """agv1's own navigation timer measured the 20 ms (agv2's did not), and nothing else reacted: the
    lockstep clock waits for a slow node."""
    groups = run.summary["timing"]["onboard_rate_groups"]
    return (groups["agv1"]["navigation"]["max_us"] >= 20_000 > groups["agv2"]["navigation"]["p50_us"]
            and not _onboard(run, "mode", "FAULT"))


EXPECTED: dict[str, tuple[float, Check]] = {  # fault -> (when to stop, seconds after its start; what must show)
    "drive_fault": (3.0, _fault_with_the_load_on_board("driveFault")),
    "node_silence": (6.0, _fault_with_the_load_on_board("heartbeat")),
    "can_frame_loss": (24.0, _bus("lost", "lost +")),
    "can_loss_burst": (3.0, _fault_with_the_load_on_board("pdoTimeout")),
    "can_error_frames": (2.0, _bus("retransmissions", "")),
    "imu_bias_step": (20.0, _bias_followed),
    "encoder_dropout": (3.5, _fault_with_the_load_on_board("driveFault")),
    "slippery_patch": (12.0, _slip),
    "scanner_blinded": (6.0, _stop_and_recover("scannerFault")),
    "scanner_stuck": (6.0, _stop_and_recover("laser scanner")),
    "marker_misread": (6.0, lambda run: _onboard(run, "error+", "floorMarkerRefused")),
    "battery_sag": (3.0, _voltage_sagged),
    "estop": (12.0, _estop_and_resume),
    "pedestrian_step_in": (4.0, _crossing),
    "onboard_group_delay": (3.0, _slow_navigation),
}


def test_there_is_one_scenario_per_fault_of_the_catalogue() -> None:
    assert {p.stem for p in FAULTS_DIR.glob("*.yaml")} == set(CATALOGUE) == set(EXPECTED)


@pytest.mark.parametrize("fault", sorted(CATALOGUE))
def test_fault_scenario_shows_the_fault_and_the_reaction(fault: str, tmp_path: Path) -> None:
    scenario = load_scenario(FAULTS_DIR / f"{fault}.yaml")
    (spec,) = scenario.faults
    stop_after_s, shows = EXPECTED[fault]
    bench = SilBench(scenario, db_path=tmp_path / "fleet.sqlite")
    try:
        if spec.at_s > 0.5:
            bench.run(until_s=spec.at_s - 0.5)
        before = probe(bench)
        bench.run(until_s=spec.at_s + stop_after_s)
        run = Run(bench.log.ordered(), bench.summary(), before, probe(bench))
    finally:
        bench.close()
    injected = [e for e in run.events if e.source == "fault" and e.event == "inject"]
    assert len(injected) == 1 and injected[0].t_s == spec.at_s
    if spec.duration_s is not None and spec.duration_s < stop_after_s:
        assert any(e.source == "fault" and e.event == "end" for e in run.events)
    (report,) = run.summary["faults"]
    assert report["fault"] == fault
    log_text = "\n".join(f"{e.t_s} {e.source} {e.agv} {e.event}: {e.detail}" for e in run.events)
    assert shows(run), f"{run.before} -> {run.after}\n{log_text}"


def test_the_fleet_resumes_a_vehicle_faulted_by_a_can_burst_and_it_finishes_its_task(tmp_path: Path) -> None:
    """can_loss_burst with the fleet's auto_resume (decision 77): the latched FAULT is resumed by the fleet,
    not given up, and agv1 does its task on the first attempt."""
    bench = SilBench(load_scenario(SCENARIOS_DIR / "can_loss_burst_auto_resume.yaml"), db_path=tmp_path / "f.sqlite")
    try:
        bench.run(until_s=36.0)
        events = bench.log.ordered()
        tasks = {t.task_id: t for t in bench.fleet.tasks()}
        stats = dict(bench.fleet.stats)
    finally:
        bench.close()
    modes = [(e.t_s, e.detail) for e in events if e.source == "onboard" and e.agv == "agv1" and e.event == "mode"]
    fault_s = next(t for t, mode in modes if mode == "FAULT")
    back_s = next(t for t, mode in modes if t > fault_s and mode == "AUTO")
    assert 12.0 <= fault_s < 12.1 and fault_s + 1.0 <= back_s < fault_s + 2.0  # after_s 1 s, then the re-enable
    assert any(e.event == "error+" and "pdoTimeout (FATAL)" in e.detail for e in events)
    assert (tasks["T0001"].state, tasks["T0001"].vehicle, tasks["T0001"].attempts) == ("DONE", "agv1", 0)
    assert (stats["auto_resumes_sent"], stats["auto_resume_recoveries"], stats["requeued"]) == (1, 1, 0)
