"""Layout and vehicle files: the shipped ones load; bad ones fail with file, field and expectation."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from hil.scenario import LAYOUTS_DIR
from interfaces.config_loading import ConfigError
from interfaces.layout import load_layout
from interfaces.vehicle import DEFAULT_VEHICLE_FILE, load_vehicle

LAYOUT = """\
layout:
  name: t
  floor: {size_m: [10, 6]}
  shelves:
    - {id: S1, center: [5, 3], size_m: [2, 0.8]}
  nodes:
    - {id: a, position: [1, 1]}
    - {id: b, position: [9, 1], theta_deg: 90}
    - {id: c, position: [9, 5]}
  edges:
    - {from: a, to: b}
    - {from: b, to: c}
"""


def test_shipped_layouts_load_and_are_connected() -> None:
    for path in LAYOUTS_DIR.glob("*.yaml"):
        layout = load_layout(path)
        assert len(layout.nodes) >= 2 and layout.edges


def test_layout_geometry(tmp_path: Path) -> None:
    path = tmp_path / "l.yaml"
    path.write_text(LAYOUT)
    layout = load_layout(path)
    assert layout.map_id == "t"
    assert layout.nodes["b"].theta_rad == pytest.approx(math.pi / 2)
    assert layout.edge_between("b", "a") is not None and layout.edge_between("a", "c") is None
    assert layout.edges[0].length_m == pytest.approx(8.0)
    assert layout.shelves[0].contains(5.0, 3.3) and not layout.shelves[0].contains(5.0, 3.5)


@pytest.mark.parametrize(
    ("old", "new", "field", "expected"),
    [
        ("{id: c, position: [9, 5]}", "{id: c, position: [5, 3]}", "layout.nodes[2].position", "clear of shelf S1"),
        ("{id: c, position: [9, 5]}", "{id: c, position: [12, 5]}", "layout.nodes[2].position", "inside the floor"),
        ("{from: b, to: c}", "{from: b, to: d}", "layout.edges[1].to", "a node id declared under nodes"),
        ("{id: b, position: [9, 1], theta_deg: 90}", "{id: a, position: [9, 1]}", "layout.nodes[1].id",
         "not used by another node"),
        ("    - {from: b, to: c}\n", "", "layout.edges", "a connected graph"),
        ("floor: {size_m: [10, 6]}", "floor: {size_m: [10]}", "layout.floor.size_m", "a pair [x, y]"),
    ],
)
def test_bad_layout_fields(tmp_path: Path, old: str, new: str, field: str, expected: str) -> None:
    path = tmp_path / "l.yaml"
    path.write_text(LAYOUT.replace(old, new))
    with pytest.raises(ConfigError) as err:
        load_layout(path)
    assert str(err.value).startswith(f"{path}: field '{field}'"), str(err.value)
    assert expected in str(err.value)


def test_the_default_vehicle_loads() -> None:
    spec = load_vehicle()
    assert spec.wheels.k_m == pytest.approx(0.55)
    assert spec.drive.max_torque_nm == pytest.approx(20.0)
    assert spec.drive.max_torque_current_a == pytest.approx(20.0)


def test_peak_current_error_names_the_current_at_max_torque(tmp_path: Path) -> None:
    path = tmp_path / "v.yaml"
    path.write_text(DEFAULT_VEHICLE_FILE.read_text().replace("peak_current_a: 25.0", "peak_current_a: 20.0"))
    with pytest.raises(ConfigError, match=r"above the current at max torque \(20 A"):
        load_vehicle(path)


def test_the_new_device_fields_are_optional(tmp_path: Path) -> None:
    """A vehicle file written before the drive, battery and wheel models gained their fields still
    loads, with the MX-1's values."""
    lines = DEFAULT_VEHICLE_FILE.read_text().splitlines(keepends=True)
    new_keys = ("rolling_resistance_coefficient", "torque_time_constant_s", "torque_constant_nm_a", "peak_current_a",
                "overcurrent_trip_time_s", "winding_resistance_ohm", "thermal_resistance_k_w",
                "thermal_time_constant_s", "max_winding_temperature_c", "polarisation_resistance_ohm",
                "polarisation_time_constant_s", "heat_capacity_j_k")
    path = tmp_path / "v.yaml"
    path.write_text("".join(line for line in lines if line.strip().split(":")[0] not in new_keys))
    assert load_vehicle(path) == dataclasses.replace(load_vehicle(), source=str(path))


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("mass_kg: 120.0", "mass_kg: 0", "vehicle.chassis.mass_kg"),
        ("radius_m: 0.0762", "radius_m: '6 inch'", "vehicle.wheels.radius_m"),
        ("half_wheelbase_m: 0.30", "half_wheelbase_m: 0.5", "vehicle.wheels.half_wheelbase_m"),
        ("max_torque_permille: 2000", "max_torque_permille: 2000.5", "vehicle.drive.max_torque_permille"),
        ("drive_efficiency: 0.85", "drive_efficiency: 1.2", "vehicle.battery.drive_efficiency"),
        ("empty_voltage_v: 42.0", "empty_voltage_v: 60.0", "vehicle.battery.empty_voltage_v"),
        ("rolling_resistance_coefficient: 0.06", "rolling_resistance_coefficient: -0.01",
         "vehicle.wheels.rolling_resistance_coefficient"),
        ("torque_time_constant_s: 0.002", "torque_time_constant_s: 0.0001", "vehicle.drive.torque_time_constant_s"),
        ("torque_constant_nm_a: 1.0", "torque_constant_nm_a: 0", "vehicle.drive.torque_constant_nm_a"),
        ("peak_current_a: 25.0", "peak_current_a: 18.0", "vehicle.drive.peak_current_a"),
        ("thermal_time_constant_s: 300.0", "thermal_time_constant_s: -1", "vehicle.drive.thermal_time_constant_s"),
        ("max_winding_temperature_c: 120.0", "max_winding_temperature_c: hot",
         "vehicle.drive.max_winding_temperature_c"),
        ("encoder_counts_per_rev: 16384", "encoder_counts_per_rev: 16384\n    encoder_type: sincos",
         "vehicle.drive.encoder_type"),
        ("polarisation_time_constant_s: 60.0", "polarisation_time_constant_s: 0",
         "vehicle.battery.polarisation_time_constant_s"),
        ("heat_capacity_j_k: 15000.0", "heat_capacity_j_k: -5", "vehicle.battery.heat_capacity_j_k"),
        ("beam_count: 24", "beam_count: 61", "vehicle.sensors.scanner.beam_count"),
        ("      rate_hz: 10.0", "      rate_hz: 15.0", "vehicle.sensors.scanner.rate_hz"),
        ("      rate_hz: 50.0", "      rate_hz: 30.0", "vehicle.sensors.marker_reader.rate_hz"),
        ("range_min_m: 0.05", "range_min_m: 12.0", "vehicle.sensors.scanner.range_min_m"),
    ],
)
def test_bad_vehicle_fields(tmp_path: Path, old: str, new: str, field: str) -> None:
    text = DEFAULT_VEHICLE_FILE.read_text()
    assert old in text
    path = tmp_path / "v.yaml"
    path.write_text(text.replace(old, new))
    with pytest.raises(ConfigError) as err:
        load_vehicle(path)
    assert str(err.value).startswith(f"{path}: field '{field}'"), str(err.value)


def test_scanner_beams_fan_out_evenly_and_a_full_circle_has_no_double_beam() -> None:
    spec = load_vehicle(DEFAULT_VEHICLE_FILE).scanner
    angles = spec.beam_angles_rad()
    assert len(angles) == 24 and math.degrees(angles[0]) == pytest.approx(-175.0)
    assert math.degrees(angles[-1]) == pytest.approx(175.0) and spec.period_ms == 100
    full = dataclasses.replace(spec, field_of_view_deg=360.0, beam_count=8)
    assert [round(math.degrees(a)) for a in full.beam_angles_rad()] == [-180, -135, -90, -45, 0, 45, 90, 135]
