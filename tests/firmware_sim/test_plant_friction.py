"""Floor friction zones in the plant: the coefficient under each wheel, slip on a wet patch, stations."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import pytest

from firmware_sim.plant import GRAVITY_M_S2, AgvBody, Plant
from interfaces.layout import FrictionZone, GraphEdge, GraphNode, Layout, Station
from interfaces.vehicle import VehicleSpec, load_vehicle

DT_S = 0.002  # the physics rate group (500 Hz)
FLOOR_M = (24.0, 6.0)
PATCH_MU = 0.05
START_X_M = 1.5  # the wheels' contacts lie 0.3 m ahead of and behind the centre


def _layout(zones: tuple[FrictionZone, ...] = (), stations: tuple[Station, ...] = ()) -> Layout:
    nodes = {"a": GraphNode("a", 1.0, 1.0, 0.0, "a"), "b": GraphNode("b", 2.0, 1.0, 0.0, "b")}
    return Layout(name="friction floor", map_id="test", floor_size_m=FLOOR_M, wall_thickness_m=0.2,
                  wall_height_m=1.0, shelves=(), nodes=nodes, edges=(GraphEdge("a-b", "a", "b", 1.0),),
                  source="test_plant_friction.py", friction_zones=zones, stations=stations)


@pytest.fixture(scope="module")
def spec() -> VehicleSpec:
    return load_vehicle()


@pytest.fixture
def new_plant() -> Iterator[Callable[..., Plant]]:
    plants: list[Plant] = []

    def _make(zones: tuple[FrictionZone, ...] = (), stations: tuple[Station, ...] = ()) -> Plant:
        plant = Plant(_layout(zones, stations), DT_S)
        plants.append(plant)
        return plant

    yield _make
    for plant in plants:
        plant.close()


def _zone(zone_id: str, x0: float, x1: float, mu: float, y0: float = 0.0, y1: float = FLOOR_M[1]) -> FrictionZone:
    return FrictionZone(zone_id, x0, y0, x1, y1, mu)


def _wheel_contacts(agv: AgvBody) -> list[tuple[float, float]]:
    w = agv.spec.wheels
    c, s = math.cos(agv.yaw_rad), math.sin(agv.yaw_rad)
    return [(agv.x_m + c * px - s * py, agv.y_m + s * px + c * py)
            for px, py in ((w.half_wheelbase_m, w.half_track_m), (w.half_wheelbase_m, -w.half_track_m),
                           (-w.half_wheelbase_m, w.half_track_m), (-w.half_wheelbase_m, -w.half_track_m))]


def _straight_run(plant: Plant, spec: VehicleSpec, zone: FrictionZone | None) -> dict[str, float]:
    """4 N m on every wheel for 2.5 s, straight ahead: true distance, wheel odometry and the largest
    chassis acceleration over the steps that start with all four contacts on `zone`."""
    agv = plant.add_agv("agv1", spec, START_X_M, FLOOR_M[1] / 2, 0.0)
    worst_accel = 0.0
    steps_on_patch = 0
    for _ in range(round(2.5 / DT_S)):
        on_patch = zone is not None and all(zone.contains(x, y) for x, y in _wheel_contacts(agv))
        for port in agv.wheels:
            port.brake_engaged = False
            port.motor_torque_nm = 4.0
        plant.step()
        if on_patch:
            steps_on_patch += 1
            worst_accel = max(worst_accel, math.hypot(*agv.accel_body_m_s2()))
    # forward kinematics of the wheel angles for straight driving: the mean wheel angle times the radius
    odometry_m = sum(p.angle_rad for p in agv.wheels) / 4 * spec.wheels.radius_m
    return {"truth_m": agv.x_m - START_X_M, "odometry_m": odometry_m, "worst_accel_m_s2": worst_accel,
            "seconds_on_patch": steps_on_patch * DT_S}


def test_a_slippery_patch_makes_wheel_odometry_diverge_while_the_chassis_stays_physical(
        new_plant: Callable[..., Plant], spec: VehicleSpec) -> None:
    normal = _straight_run(new_plant(), spec, None)
    patch = _zone("spill", START_X_M + 0.35, FLOOR_M[0], PATCH_MU)  # the front wheels meet it at once
    wet = _straight_run(new_plant((patch,)), spec, patch)

    # normal floor (mu 0.6): the wheels roll, odometry is the distance driven
    assert normal["truth_m"] > 1.5
    assert normal["odometry_m"] == pytest.approx(normal["truth_m"], rel=0.02)
    # on the patch the same torque spins the wheels up: odometry runs far ahead of the chassis
    assert wet["seconds_on_patch"] > 1.0
    assert wet["odometry_m"] > 1.5 * wet["truth_m"]
    assert wet["truth_m"] < normal["truth_m"]
    # ... and the chassis never accelerates faster than Coulomb friction allows: mu g overall, and along
    # the rollers (at 45 degrees to the wheel) mu g / sqrt(2) straight ahead
    assert wet["worst_accel_m_s2"] <= PATCH_MU * GRAVITY_M_S2 * 1.01
    assert wet["worst_accel_m_s2"] <= PATCH_MU * GRAVITY_M_S2 / math.sqrt(2) * 1.01
    assert wet["worst_accel_m_s2"] > 0.9 * PATCH_MU * GRAVITY_M_S2 / math.sqrt(2)  # friction limited, not idle


def test_the_coefficient_is_looked_up_under_each_wheel(new_plant: Callable[..., Plant], spec: VehicleSpec) -> None:
    # A patch under the front axle only: the front wheels slip and spin up, the rear ones still grip.
    plant = new_plant((_zone("front", 5.1, 8.0, PATCH_MU),))
    agv = plant.add_agv("agv1", spec, 5.0, 3.0, 0.0)
    for port in agv.wheels:
        port.brake_engaged = False
        port.motor_torque_nm = 8.0
    for _ in range(50):
        plant.step()
    fl, fr, rl, rr = (p.speed_rad_s for p in agv.wheels)
    rolling_rad_s = agv.twist_body[0] / spec.wheels.radius_m
    assert fl == pytest.approx(fr) and rl == pytest.approx(rr)
    assert fl > 1.3 * rolling_rad_s
    assert rl == pytest.approx(rolling_rad_s, rel=0.02)
    assert abs(agv.slip_m_s[0]) > 10 * abs(agv.slip_m_s[2])


def test_friction_at_takes_the_last_matching_zone(new_plant: Callable[..., Plant]) -> None:
    layout_zone = _zone("wet", 2.0, 6.0, 0.15)
    plant = new_plant((layout_zone,))
    assert plant.friction_zones == [layout_zone]
    assert plant.friction_at(1.0, 3.0, 0.6) == 0.6  # off every patch: the caller's default
    assert plant.friction_at(2.0, 3.0, 0.6) == 0.15  # the border belongs to the patch
    plant.add_friction_zone(_zone("oil", 5.0, 9.0, 0.05))
    assert plant.friction_at(5.5, 3.0, 0.6) == 0.05  # overlap: the one laid last lies on top
    assert plant.friction_at(4.0, 3.0, 0.6) == 0.15
    plant.remove_friction_zone("oil")
    assert plant.friction_at(5.5, 3.0, 0.6) == 0.15
    plant.remove_friction_zone("wet")
    assert plant.friction_zones == [] and plant.friction_at(4.0, 3.0, 0.6) == 0.6
    assert plant.layout.friction_zones == (layout_zone,)  # the layout itself is untouched


def test_zone_names_are_checked(new_plant: Callable[..., Plant]) -> None:
    plant = new_plant((_zone("wet", 2.0, 6.0, 0.15),))
    with pytest.raises(ValueError, match="'wet' is already on the floor"):
        plant.add_friction_zone(_zone("wet", 8.0, 9.0, 0.1))
    with pytest.raises(ValueError, match=r"no friction zone named 'dry'.*'wet'"):
        plant.remove_friction_zone("dry")


def test_a_zone_added_and_removed_before_driving_changes_nothing(new_plant: Callable[..., Plant],
                                                                 spec: VehicleSpec) -> None:
    bare = new_plant()
    touched = new_plant()
    touched.add_friction_zone(_zone("spill", 0.0, FLOOR_M[0], PATCH_MU))
    touched.remove_friction_zone("spill")
    assert _straight_run(bare, spec, None) == _straight_run(touched, spec, None)


def test_stations_are_static_boxes_named_in_collisions(new_plant: Callable[..., Plant], spec: VehicleSpec) -> None:
    plant = new_plant(stations=(Station("C1", (8.0, 3.0), (2.0, 1.0), 1.0, 0.0),))
    assert "station C1" in plant.names.values()
    agv = plant.add_agv("agv1", spec, 5.0, 3.0, 0.0)
    for port in agv.wheels:
        port.brake_engaged = False
        port.motor_torque_nm = 6.0
    for _ in range(1500):
        plant.step()
    assert [(e.agv, e.other) for e in plant.collisions] == [("agv1", "station C1")]
    assert agv.x_m + spec.chassis.length_m / 2 == pytest.approx(7.0, abs=0.02)
