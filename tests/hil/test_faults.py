"""The fault catalogue: every entry of a scenario's `faults:` list is checked at load time, and a bad
one names the entry, the field and what was expected."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.faults import CATALOGUE, describe_catalogue
from hil.scenario import Scenario, load_scenario
from interfaces.config_loading import ConfigError

BASE = """\
scenario:
  name: t
  layout: small_warehouse
  time_limit_s: 100
  agvs:
    - {serial: agv1, start_node: P1}
  tasks:
    - {from: A2, to: C4}
  faults:
"""


def load(tmp_path: Path, *entries: str) -> Scenario:
    path = tmp_path / "scenario.yaml"
    path.write_text(BASE + "".join(f"    - {e}\n" for e in entries), encoding="utf-8")
    return load_scenario(path)


def test_every_fault_of_the_catalogue_parses_and_they_come_sorted_by_time(tmp_path: Path) -> None:
    s = load(
        tmp_path,
        "{at_s: 9, agv: agv1, fault: drive_fault, drive: rear_left, kind: overcurrent}",
        "{at_s: 2, agv: agv1, fault: node_silence, node: imu, duration_s: 1.5}",
        "{at_s: 3, agv: agv1, fault: can_frame_loss, rate: 0.1}",
        "{at_s: 3, agv: agv1, fault: can_loss_burst, duration_s: 0.2}",
        "{at_s: 4, agv: agv1, fault: can_error_frames, count: 5}",
        "{at_s: 5, agv: agv1, fault: imu_bias_step, gyro_rad_s: 0.01}",
        "{at_s: 6, agv: agv1, fault: encoder_dropout, drive: front_left, duration_s: 0.3}",
        "{at_s: 1, fault: slippery_patch, min: [1, 1], max: [3, 2], friction_coefficient: 0.1}",
        "{at_s: 7, agv: agv1, fault: scanner_blinded, duration_s: 2}",
        "{at_s: 10, agv: agv1, fault: scanner_stuck}",
        "{at_s: 8, agv: agv1, fault: marker_misread, count: 2, wrong_id: 999}",
        "{at_s: 8, agv: agv1, fault: battery_sag, voltage_drop_v: 4}",
        "{at_s: 10, agv: agv1, fault: estop, duration_s: 3, resume: false}",
        "{at_s: 11, agv: agv1, fault: pedestrian_step_in}",
        "{at_s: 12, agv: agv1, fault: onboard_group_delay, delay_ms: 20}",
    )
    faults = s.faults
    assert {f.fault for f in faults} == set(CATALOGUE)
    assert [f.at_s for f in faults] == sorted(f.at_s for f in faults)
    by_name = {f.fault: f for f in faults}
    assert by_name["drive_fault"].params == {"drive": "rear_left", "kind": "overcurrent"}
    assert by_name["node_silence"].duration_s == 1.5
    assert by_name["scanner_stuck"].duration_s is None
    assert by_name["slippery_patch"].agv is None
    assert by_name["pedestrian_step_in"].params == {"distance_ahead_m": 1.5}
    assert by_name["estop"].params == {"resume": False}
    assert by_name["onboard_group_delay"].params == {"group": "navigation", "delay_ms": 20.0}
    assert by_name["drive_fault"].label == "#0 drive_fault on agv1 at 9 s"
    assert len(describe_catalogue()) == len(CATALOGUE)


@pytest.mark.parametrize(
    ("entry", "field", "expected"),
    [
        ("{at_s: 1, agv: agv1, fault: meteor}", "faults[0].fault", "one of"),
        ("{at_s: 1, agv: agv1, fault: drive_fault}", "faults[0].drive", "the field is required"),
        ("{at_s: 1, agv: agv1, fault: drive_fault, drive: middle}", "faults[0].drive", "one of"),
        ("{at_s: 1, agv: agv1, fault: drive_fault, drive: front_left, kind: boom}", "faults[0].kind", "one of"),
        ("{at_s: 1, fault: estop}", "faults[0].agv", "the field is required"),
        ("{at_s: 1, agv: agv7, fault: estop}", "faults[0].agv", "one of"),
        ("{at_s: 1, agv: agv1, fault: can_loss_burst}", "faults[0].duration_s", "the field is required"),
        ("{at_s: 1, agv: agv1, fault: drive_fault, drive: front_left, duration_s: 2}", "faults[0].duration_s",
         "does not end by itself"),
        ("{at_s: 1, agv: agv1, fault: can_frame_loss, rate: 1.5}", "faults[0].rate", "(0, 1]"),
        ("{at_s: 1, agv: agv1, fault: imu_bias_step}", "faults[0].gyro_rad_s", "non-zero"),
        ("{at_s: 1, agv: agv1, fault: slippery_patch, min: [1, 1], max: [2, 2], friction_coefficient: 0.1}",
         "faults[0].agv", "a fault of the world"),
        ("{at_s: 1, fault: slippery_patch, min: [3, 1], max: [2, 2], friction_coefficient: 0.1}",
         "faults[0].max", "north-east"),
        ("{at_s: 1, fault: slippery_patch, min: [1, 1], max: [2, 2], friction_coefficient: 0}",
         "faults[0].friction_coefficient", "> 0.0"),
        ("{at_s: 1, fault: slippery_patch, min: [14, 8], max: [17, 9], friction_coefficient: 0.1}",
         "faults[0].max", "a patch on the floor (0..16, 0..10)"),
        ("{at_s: 100, agv: agv1, fault: estop}", "faults[0].at_s", "before the scenario's time_limit_s"),
        ("{at_s: 1, agv: agv1, fault: estop, color: red}", "faults[0].color", "one of the known fields"),
        ("{at_s: 1, agv: agv1, fault: node_silence, node: toaster}", "faults[0].node", "one of"),
    ],
)
def test_a_bad_fault_entry_is_a_load_time_error(tmp_path: Path, entry: str, field: str, expected: str) -> None:
    with pytest.raises(ConfigError) as err:
        load(tmp_path, entry)
    message = str(err.value)
    assert "scenario.yaml" in message and f"scenario.{field}" in message and expected in message, message


@pytest.mark.parametrize(
    ("first", "second", "clash"),
    [
        ("{at_s: 1, agv: agv1, fault: scanner_blinded, duration_s: 5}", "{at_s: 3, agv: agv1, fault: scanner_stuck}",
         True),
        ("{at_s: 1, agv: agv1, fault: scanner_blinded, duration_s: 2}", "{at_s: 3, agv: agv1, fault: scanner_stuck}",
         False),
        ("{at_s: 1, agv: agv1, fault: can_frame_loss, rate: 0.1}", "{at_s: 50, agv: agv1, fault: can_frame_loss, "
         "rate: 0.2, duration_s: 1}", True),
        ("{at_s: 1, agv: agv1, fault: node_silence, node: imu, duration_s: 5}",
         "{at_s: 2, agv: agv1, fault: node_silence, node: bms, duration_s: 5}", False),
        ("{at_s: 1, fault: slippery_patch, min: [1, 1], max: [2, 2], friction_coefficient: 0.1}",
         "{at_s: 1, fault: slippery_patch, min: [3, 3], max: [4, 4], friction_coefficient: 0.1}", False),
        ("{at_s: 1, agv: agv1, fault: drive_fault, drive: front_left}",
         "{at_s: 1, agv: agv1, fault: drive_fault, drive: front_left, kind: overcurrent}", False),
    ],
)
def test_two_faults_that_restore_the_same_part_may_not_overlap(tmp_path: Path, first: str, second: str,
                                                                clash: bool) -> None:
    if not clash:
        assert len(load(tmp_path, first, second).faults) == 2
        return
    with pytest.raises(ConfigError) as err:
        load(tmp_path, first, second)
    assert "scenario.faults[1].at_s" in str(err.value) and "a time outside fault #0" in str(err.value)
