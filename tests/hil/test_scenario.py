"""Scenario files: the embedded ones load, and every bad field gets one clear error naming the file
and the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.scenario import DEFAULT_SCENARIO, SCENARIOS_DIR, load_scenario
from interfaces.config_loading import ConfigError

GOOD = """\
scenario:
  name: t
  layout: small_warehouse
  seed: 5
  time_limit_s: 100
  agvs:
    - {serial: agv1, start_node: P1}
  tasks:
    - {from: A2, to: C4, release_s: 0}
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def test_the_embedded_scenarios_load() -> None:
    default = load_scenario(DEFAULT_SCENARIO)
    assert default.name == "default"
    assert len(default.agvs) >= 2 and len(default.tasks) >= 6
    assert default.layout.name == "warehouse_a"
    for path in SCENARIOS_DIR.glob("*.yaml"):
        assert load_scenario(path).time_limit_s > 0


def test_a_good_file_loads_with_defaults(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, GOOD))
    assert s.seed == 5 and s.zenoh_latency_us == 5000 and s.vehicle.series_name == "MX-1"
    assert s.tasks[0].from_node == "A2" and s.text == GOOD


@pytest.mark.parametrize(
    ("old", "new", "field", "expected"),
    [
        ("time_limit_s: 100", "time_limit_s: -3", "scenario.time_limit_s", "a number > 0.0"),
        ("time_limit_s: 100", "time_limit_s: soon", "scenario.time_limit_s", "a finite number"),
        ("seed: 5", "seed: 1.5", "scenario.seed", "an integer"),
        ("start_node: P1", "start_node: Z9", "scenario.agvs[0].start_node", "a node of layout small_warehouse"),
        ("{from: A2, to: C4", "{from: A2, to: A2", "scenario.tasks[0].to", "a node other than 'from'"),
        ("{from: A2, to: C4", "{from: Q, to: C4", "scenario.tasks[0].from", "a node of layout"),
        ("release_s: 0", "release_s: -1", "scenario.tasks[0].release_s", "a number >= 0.0"),
        ("layout: small_warehouse", "layout: no_such_layout", "scenario.layout", "a layout name"),
        ("serial: agv1", "serial: agv/1", "scenario.agvs[0].serial", "letters, digits"),
        ("  seed: 5", "  seeed: 5", "scenario.seeed", "one of the known fields"),
        ("  agvs:\n    - {serial: agv1, start_node: P1}\n", "  agvs: []\n", "scenario.agvs",
         "a list of at least 1 item"),
    ],
)
def test_a_bad_field_names_the_file_and_the_field(tmp_path: Path, old: str, new: str, field: str,
                                                 expected: str) -> None:
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    message = str(err.value)
    assert message.startswith(f"{path}: field '{field}'"), message
    assert expected in message
    assert err.value.field == field and err.value.source == str(path)


def test_broken_yaml_names_the_file_and_the_line(tmp_path: Path) -> None:
    path = write(tmp_path, "scenario:\n  name: [unclosed\n  seed: 1\n")
    with pytest.raises(ConfigError, match=r"scenario.yaml: is not valid YAML at line \d+"):
        load_scenario(path)


def test_a_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot be read"):
        load_scenario(tmp_path / "absent.yaml")


def test_two_agvs_on_one_node_are_refused(tmp_path: Path) -> None:
    text = GOOD.replace("    - {serial: agv1, start_node: P1}\n",
                        "    - {serial: agv1, start_node: P1}\n    - {serial: agv2, start_node: P1}\n")
    with pytest.raises(ConfigError, match=r"agvs\[1\].start_node'.*no other AGV starts"):
        load_scenario(write(tmp_path, text))


FLEET = """\
fleet:
  soc_threshold: 0.25
  swap_stations:
    - {node: P2, capacity: 1, swap_time_s: 15}
"""


def test_the_fleet_section_and_initial_soc_load(tmp_path: Path) -> None:
    text = GOOD.replace("start_node: P1}", "start_node: P1, initial_soc: 0.3}") + FLEET
    s = load_scenario(write(tmp_path, text))
    assert s.agvs[0].initial_soc == 0.3
    assert s.fleet.soc_threshold == 0.25
    assert [(st.node_id, st.capacity, st.swap_time_s) for st in s.fleet.swap_stations] == [("P2", 1, 15.0)]
    plain = load_scenario(write(tmp_path, GOOD))
    assert plain.agvs[0].initial_soc == 0.9 and plain.fleet.swap_stations == ()


@pytest.mark.parametrize(
    ("old", "new", "field", "expected"),
    [
        ("start_node: P1}", "start_node: P1, initial_soc: 1.5}", "scenario.agvs[0].initial_soc", "a number <= 1.0"),
        ("start_node: P1}", "start_node: P1, initial_soc: -0.1}", "scenario.agvs[0].initial_soc", "a number >= 0.0"),
        ("start_node: P1}", "start_node: P1, initial_soc: full}", "scenario.agvs[0].initial_soc", "a finite number"),
        ("soc_threshold: 0.25", "soc_threshold: 0.95", "fleet.soc_threshold", "a number <= 0.9"),
        ("soc_threshold: 0.25", "soc_treshold: 0.25", "fleet.soc_treshold", "one of the known fields"),
        ("swap_time_s: 15", "swap_time_s: 0", "fleet.swap_stations[0].swap_time_s", "a number > 0.0"),
        ("{node: P2,", "{node: Z9,", "fleet.swap_stations[0].node", "a node of layout small_warehouse"),
        ("{node: P2,", "{node: P1,", "fleet.swap_stations[0].node", "a node where no AGV starts"),
    ],
)
def test_a_bad_fleet_field_names_the_file_and_the_field(tmp_path: Path, old: str, new: str, field: str,
                                                       expected: str) -> None:
    text = GOOD + FLEET
    assert old in text
    path = write(tmp_path, text.replace(old, new))
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    message = str(err.value)
    assert message.startswith(f"{path}: field '{field}'"), message
    assert expected in message
    assert err.value.field == field and err.value.source == str(path)
