"""build_factsheet: the MX-1's VDA 5050 factsheet, valid for the official schema and true to the vehicle."""

from __future__ import annotations

import json

import pytest

from interfaces import rates
from interfaces.vda5050 import PROTOCOL_VERSION, Factsheet, Topic, actions, decode, encode, validate
from interfaces.vehicle import VehicleSpec, load_vehicle
from onboard.factsheet import MAX_LOAD_KG, build_factsheet

HEADER = (3, "2026-01-01T00:00:02.500Z", PROTOCOL_VERSION, "agv-stack", "mx1-007")


@pytest.fixture(scope="module")
def spec() -> VehicleSpec:
    return load_vehicle()


@pytest.fixture(scope="module")
def factsheet(spec: VehicleSpec) -> Factsheet:
    return build_factsheet(spec, HEADER)


def test_validates_against_the_official_schema(factsheet: Factsheet) -> None:
    document = json.loads(encode(factsheet))
    assert validate(Topic.FACTSHEET, document) == []
    assert decode(Topic.FACTSHEET, encode(factsheet)) == factsheet  # what the fleet reads back
    assert (document["headerId"], document["timestamp"], document["version"], document["manufacturer"],
            document["serialNumber"]) == HEADER


def test_declares_the_supported_actions_and_their_scopes(factsheet: Factsheet) -> None:
    declared = {a.action_type: a for a in factsheet.protocol_features.agv_actions}
    assert set(declared) == {actions.PICK, actions.DROP, actions.CANCEL_ORDER, actions.INIT_POSITION,
                             actions.STATE_REQUEST, actions.FACTSHEET_REQUEST, actions.RESUME,
                             actions.START_PAUSE, actions.STOP_PAUSE, "batterySwap"}
    assert set(declared) >= {"pick", "drop", "cancelOrder", "initPosition", "stateRequest", "factsheetRequest"}
    for node_action in (actions.PICK, actions.DROP):
        assert declared[node_action].action_scopes == ["NODE"]
        (duration,) = declared[node_action].action_parameters
        assert (duration.key, duration.value_data_type, duration.is_optional) == ("duration", "FLOAT", True)
    for instant in (actions.CANCEL_ORDER, actions.INIT_POSITION, actions.STATE_REQUEST, actions.FACTSHEET_REQUEST,
                    actions.RESUME, actions.START_PAUSE, actions.STOP_PAUSE):
        assert declared[instant].action_scopes == ["INSTANT"]
    assert [p.key for p in declared[actions.INIT_POSITION].action_parameters] == [
        "x", "y", "theta", "mapId", "lastNodeId"]


def test_four_mecanum_wheels_at_the_corners(factsheet: Factsheet, spec: VehicleSpec) -> None:
    lx, ly = spec.wheels.half_wheelbase_m, spec.wheels.half_track_m
    wheels = factsheet.agv_geometry.wheel_definitions
    assert [w.type for w in wheels] == ["MECANUM"] * 4
    # FL, FR, RL, RR; body frame x forward, y left
    assert [(w.position["x"], w.position["y"]) for w in wheels] == [(lx, ly), (lx, -ly), (-lx, ly), (-lx, -ly)]
    assert (lx, ly) == (0.30, 0.25)
    assert all(w.is_active_driven and not w.is_active_steered for w in wheels)
    assert all(w.diameter == pytest.approx(2 * spec.wheels.radius_m) for w in wheels)
    assert [w.constraints.split(":")[0] for w in wheels if w.constraints] == [
        "front_left", "front_right", "rear_left", "rear_right"]


def test_type_physical_parameters_and_timing_from_the_vehicle(factsheet: Factsheet, spec: VehicleSpec) -> None:
    t, p = factsheet.type_specification, factsheet.physical_parameters
    assert (t.series_name, t.agv_kinematic, t.agv_class, t.max_load_mass) == ("MX-1", "OMNI", "CARRIER", MAX_LOAD_KG)
    assert (p.speed_max, p.acceleration_max, p.deceleration_max) == (
        spec.limits.max_speed_m_s, spec.limits.max_accel_m_s2, spec.limits.max_accel_m_s2)
    assert (p.length, p.width, p.height_max) == (spec.chassis.length_m, spec.chassis.width_m, spec.chassis.height_m)
    timing = factsheet.protocol_limits.timing
    assert timing["defaultStateInterval"] == rates.STATE_MAX_INTERVAL_MS / 1000.0
    assert timing["visualizationInterval"] == rates.VISUALIZATION_PERIOD_MS / 1000.0
    (envelope,) = factsheet.agv_geometry.envelopes2d
    xs = sorted({pt["x"] for pt in envelope.polygon_points})
    ys = sorted({pt["y"] for pt in envelope.polygon_points})
    assert (xs, ys) == ([-0.4, 0.4], [-0.3, 0.3])
    required = {o.parameter: o.support for o in factsheet.protocol_features.optional_parameters}
    assert required["order.nodes.nodePosition"] == "REQUIRED"
