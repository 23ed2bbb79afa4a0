"""Pedestrians under the social force model: speeds, walking, passing, obstacles, AGVs, determinism, the
step-into-path fault, and their bodies in the plant."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from firmware_sim.pedestrians import (
    Crowd,
    Mode,
    Pedestrian,
    SocialForceParams,
    box_distance,
    desired_speeds_m_s,
    pick_nodes,
    shortest_route,
)
from firmware_sim.plant import AgvBody, Plant
from interfaces.layout import GraphEdge, GraphNode, Layout, Shelf, load_layout
from interfaces.vehicle import VehicleSpec, load_vehicle

CROWD_DT_S = 0.02
PHYSICS_DT_S = 0.002
R_M = SocialForceParams().body_radius_m
SMALL_WAREHOUSE = Path(__file__).resolve().parents[2] / "hil" / "layouts" / "small_warehouse.yaml"


@pytest.fixture(scope="module")
def spec() -> VehicleSpec:
    return load_vehicle()


@dataclass
class StubAgv:
    """A vehicle the test moves by hand (the crowd reads only these fields)."""

    x_m: float
    y_m: float
    yaw_rad: float
    spec: VehicleSpec
    velocity_world: tuple[float, float] = (0.0, 0.0)
    anticipated_by_people: bool = True


def _layout(size_m: tuple[float, float], nodes: list[tuple[str, float, float, str]],
            edges: list[tuple[str, str]], shelves: tuple[Shelf, ...] = ()) -> Layout:
    graph = {n: GraphNode(n, x, y, 0.0, d) for n, x, y, d in nodes}
    lanes = tuple(GraphEdge(f"{a}-{b}", a, b, math.hypot(graph[a].x_m - graph[b].x_m, graph[a].y_m - graph[b].y_m))
                  for a, b in edges)
    return Layout(name="test floor", map_id="test", floor_size_m=size_m, wall_thickness_m=0.2, wall_height_m=1.0,
                  shelves=shelves, nodes=graph, edges=lanes, source="test_pedestrians.py")


def _room() -> Layout:
    """20 x 8 m, no shelves, two nodes 16 m apart on the centre line."""
    return _layout((20.0, 8.0), [("w", 2.0, 4.0, "west"), ("e", 18.0, 4.0, "east")], [("w", "e")])


def _walk(crowd: Crowd, ped: Pedestrian, x_m: float, y_m: float, goal: str) -> None:
    crowd.place(ped, x_m, y_m)
    crowd.send_to(ped, goal)


def _agv_clearance_m(crowd: Crowd, agv: StubAgv | AgvBody) -> float:
    """Gap between the nearest pedestrian's edge and the AGV footprint."""
    half = np.array([agv.spec.chassis.length_m / 2, agv.spec.chassis.width_m / 2])
    distance, _ = box_distance(crowd.positions_m - np.array([agv.x_m, agv.y_m]), np.cos(agv.yaw_rad),
                               np.sin(agv.yaw_rad), half)
    return float(distance.min()) - R_M


# -- the model, alone -------------------------------------------------------------------------------------
def test_desired_speeds_follow_the_clipped_normal() -> None:
    params = SocialForceParams()
    speeds = desired_speeds_m_s(np.random.default_rng(0), 20_000, params)
    assert speeds.mean() == pytest.approx(1.2, abs=0.01)
    assert speeds.min() == 0.8 and speeds.max() == 1.6
    # N(1.2, 0.2) puts 2.3 % beyond each bound; clipping piles them onto it
    assert 0.015 < (speeds == 0.8).mean() < 0.03 and 0.015 < (speeds == 1.6).mean() < 0.03
    crowd = Crowd(_room(), np.random.default_rng(1), 50)
    drawn = [p.desired_speed_m_s for p in crowd.pedestrians]
    assert drawn == list(desired_speeds_m_s(np.random.default_rng(1), 50, params))  # one draw each, seeded


def test_pick_locations_are_the_face_nodes_of_the_small_warehouse() -> None:
    layout = load_layout(SMALL_WAREHOUSE)
    assert pick_nodes(layout) == ["A2", "A4", "C2", "C4"]
    assert pick_nodes(_room()) == ["w", "e"]  # no node names a face or a pick: every node is a goal
    assert shortest_route(layout, "A2", "C2") == ["A2", "A1", "B1", "C1", "C2"]


def test_box_distance_of_a_rotated_box() -> None:
    half = np.array([1.0, 0.5])
    c, s = math.cos(math.pi / 2), math.sin(math.pi / 2)  # long side along world y
    points = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 3.0], [1.5, 2.0]])
    distance, normal = box_distance(points, np.float64(c), np.float64(s), half)
    assert distance == pytest.approx([-0.5, 1.5, 2.0, math.hypot(1.0, 1.0)])
    assert normal[1] == pytest.approx([1.0, 0.0], abs=1e-12)
    assert normal[2] == pytest.approx([0.0, 1.0], abs=1e-12)


def test_a_lone_pedestrian_walks_to_its_goal_at_its_desired_speed() -> None:
    crowd = Crowd(_room(), np.random.default_rng(4), 1)
    ped = crowd.pedestrians[0]
    _walk(crowd, ped, 2.0, 4.0, "e")
    v0 = ped.desired_speed_m_s
    speeds = []
    while ped.mode is Mode.WALKING:
        crowd.step(CROWD_DT_S)
        speeds.append(math.hypot(*ped.velocity_m_s))
        assert len(speeds) < 1000
    # relaxation: 1 - e^-3 of v0 after 3 tau, v0 itself in mid-walk, never above it
    assert speeds[round(1.5 / CROWD_DT_S)] == pytest.approx(v0 * (1 - math.exp(-3)), rel=0.03)
    assert speeds[round(6.0 / CROWD_DT_S)] == pytest.approx(v0, rel=0.005)
    assert max(speeds) <= v0 * 1.0001
    assert math.dist(ped.position_m, (18.0, 4.0)) < SocialForceParams().goal_radius_m
    assert 16.0 / v0 < len(speeds) * CROWD_DT_S < 16.0 / v0 + 3.0  # plus relaxing at the start, easing in
    assert ped.goal_node == "e" and ped.dwell_until_s > crowd.time_s


@pytest.mark.parametrize("offset_m", [0.0, 0.2])
def test_two_walking_head_on_pass_each_other(offset_m: float) -> None:
    crowd = Crowd(_room(), np.random.default_rng(2), 2)
    a, b = crowd.pedestrians
    _walk(crowd, a, 2.0, 4.0, "e")
    _walk(crowd, b, 18.0, 4.0 - offset_m, "w")
    closest_m, a_y_when_level = math.inf, 0.0
    for _ in range(round(25.0 / CROWD_DT_S)):
        crowd.step(CROWD_DT_S)
        gap = math.dist(a.position_m, b.position_m)
        if gap < closest_m:
            closest_m, a_y_when_level = gap, a.position_m[1]
        if a.mode is Mode.DWELLING and b.mode is Mode.DWELLING:
            break
    assert closest_m > 2 * R_M + 0.3  # they keep a comfortable distance, not just out of each other
    assert a.position_m[0] > 17.5 and b.position_m[0] < 2.5  # both got past, to their goals
    if offset_m == 0.0:
        assert a_y_when_level < 4.0 - 0.2  # exactly head-on: each steps to its right


def test_a_pedestrian_keeps_clear_of_a_shelf_it_walks_along() -> None:
    shelf = Shelf("S1", (10.0, 3.0), (12.0, 1.0), 2.5, 0.0)  # south face at y = 2.5
    layout = _layout((20.0, 8.0), [("a", 2.0, 1.8, "a"), ("b", 18.0, 1.8, "b"), ("c", 18.0, 6.0, "c"),
                                   ("d", 2.0, 6.0, "d")], [("a", "b"), ("b", "c"), ("c", "d"), ("d", "a")], (shelf,))
    crowd = Crowd(layout, np.random.default_rng(5), 1)
    ped = crowd.pedestrians[0]
    _walk(crowd, ped, 2.0, 1.8, "c")  # along the south face, round the east end, up to the north-east
    clearance = []
    while ped.mode is Mode.WALKING:
        crowd.step(CROWD_DT_S)
        x, y = ped.position_m
        distance, _ = box_distance(np.array([x, y]) - np.array(shelf.center_xy_m), np.float64(1.0),
                                   np.float64(0.0), np.array([6.0, 0.5]))
        clearance.append(float(distance) - R_M)
        assert len(clearance) < 2000
    assert min(clearance) > 0.1
    assert math.dist(ped.position_m, (18.0, 6.0)) < 0.3


def test_pedestrians_walk_past_a_standing_agv_at_a_distance(spec: VehicleSpec) -> None:
    crowd = Crowd(_room(), np.random.default_rng(6), 4)
    agv = StubAgv(10.0, 3.4, 0.0, spec)  # its north side 0.3 m short of the walkers' line
    for i, ped in enumerate(crowd.pedestrians):
        west = i % 2 == 0
        _walk(crowd, ped, 2.0 if west else 18.0, 4.0 + 0.6 * (i // 2), "e" if west else "w")
    nearest_m, arrived = math.inf, set()
    for _ in range(round(35.0 / CROWD_DT_S)):
        crowd.step(CROWD_DT_S, [agv])
        nearest_m = min(nearest_m, _agv_clearance_m(crowd, agv))
        arrived |= {p.name for p in crowd.pedestrians if p.mode is Mode.DWELLING}
    assert nearest_m > 0.25
    assert len(arrived) == 4  # all got past


def test_pedestrians_step_aside_for_an_agv_driving_at_them(spec: VehicleSpec) -> None:
    crowd = Crowd(_room(), np.random.default_rng(7), 1)
    ped = crowd.pedestrians[0]
    crowd.place(ped, 12.0, 4.0, dwell_s=1e9)  # standing, facing nowhere in particular
    agv = StubAgv(4.0, 4.0, 0.0, spec, (1.0, 0.0))
    nearest_m = math.inf
    for _ in range(round(12.0 / CROWD_DT_S)):
        agv.x_m += CROWD_DT_S * agv.velocity_world[0]
        crowd.step(CROWD_DT_S, [agv])
        nearest_m = min(nearest_m, _agv_clearance_m(crowd, agv))
    assert agv.x_m > 15.0
    assert nearest_m > 0.2


def _push_ahead_m_s(spec: VehicleSpec, speed_m_s: float, anticipated: bool) -> float:
    """The velocity (x) a person standing 1.5 m ahead of a box's face gets in 0.5 s, the box at
    `speed_m_s` toward them but held in place, so that only its velocity differs."""
    crowd = Crowd(_room(), np.random.default_rng(7), 1)
    crowd.place(crowd.pedestrians[0], 8.0, 4.0, dwell_s=1e9)
    box = StubAgv(6.5 - spec.chassis.length_m / 2, 4.0, 0.0, spec, (speed_m_s, 0.0), anticipated)
    for _ in range(round(0.5 / CROWD_DT_S)):
        crowd.step(CROWD_DT_S, [box])
    return float(crowd.velocities_m_s[0, 0])


def test_people_clear_where_a_vehicle_will_be_but_a_scripted_box_only_where_it_is(spec: VehicleSpec) -> None:
    standing = _push_ahead_m_s(spec, 0.0, anticipated=True)
    assert standing > 0.0  # pushed away from the face
    # decision 72: a box that does not brake for people (a navigation episode's peer) pushes from where it
    # is, as if it stood there, rather than carrying the person ahead of it
    assert _push_ahead_m_s(spec, 0.8, anticipated=False) == standing
    assert _push_ahead_m_s(spec, 0.8, anticipated=True) > 2 * standing


def test_a_seed_gives_the_same_walk() -> None:
    layout = load_layout(SMALL_WAREHOUSE)

    def run(seed: int) -> np.ndarray:
        agv = StubAgv(8.0, 5.0, 0.0, load_vehicle())
        crowd = Crowd(layout, np.random.default_rng(seed), 5)
        for _ in range(1500):
            crowd.step(CROWD_DT_S, [agv])
        return crowd.positions_m.copy()

    first = run(11)
    assert np.array_equal(first, run(11))  # bit for bit
    assert not np.allclose(first, run(12))


def test_a_crowd_in_the_small_warehouse_keeps_out_of_shelves_and_keeps_walking() -> None:
    layout = load_layout(SMALL_WAREHOUSE)
    crowd = Crowd(layout, np.random.default_rng(3), 5)
    arrivals = 0
    modes = [p.mode for p in crowd.pedestrians]
    for _ in range(round(300.0 / CROWD_DT_S)):
        crowd.step(CROWD_DT_S)
        for shelf in layout.shelves:
            assert not any(shelf.contains(x, y, R_M - 0.01) for x, y in crowd.positions_m)
        for i, ped in enumerate(crowd.pedestrians):
            arrivals += modes[i] is Mode.WALKING and ped.mode is Mode.DWELLING
            modes[i] = ped.mode
    assert arrivals >= 5 * 10  # ten legs each in five minutes: nobody stuck behind a shelf


# -- the fault hook ---------------------------------------------------------------------------------------
def test_step_into_path_crosses_in_front_of_the_agv(spec: VehicleSpec) -> None:
    crowd = Crowd(_room(), np.random.default_rng(8), 3)
    agv = StubAgv(6.0, 4.0, 0.0, spec)  # standing, facing east
    ped = crowd.step_into_path(agv, 2.0)  # 2 m in front of its nose: across x = 8.4
    assert ped.mode is Mode.CROSSING and ped.ignores_agvs
    assert math.dist(ped.position_m, (8.4, 4.0)) == pytest.approx(SocialForceParams().crossing_offset_max_m)
    side = math.copysign(1.0, ped.position_m[1] - 4.0)
    crossed_at_x = None
    for _ in range(round(10.0 / CROWD_DT_S)):
        before = ped.position_m
        crowd.step(CROWD_DT_S, [agv])
        if crossed_at_x is None and math.copysign(1.0, ped.position_m[1] - 4.0) != side:
            crossed_at_x = (before[0] + ped.position_m[0]) / 2
    assert crossed_at_x == pytest.approx(8.4, abs=0.1)  # straight across the path
    assert ped.mode is not Mode.CROSSING and not ped.ignores_agvs  # then back to normal
    assert ped.goal_node in crowd.picks


def test_step_into_path_meets_a_moving_agv(spec: VehicleSpec) -> None:
    crowd = Crowd(_room(), np.random.default_rng(9), 2)
    agv = StubAgv(3.0, 4.0, 0.0, spec, (1.0, 0.0))
    crowd.step_into_path(agv, 1.5)
    nearest_m = math.inf
    for _ in range(round(8.0 / CROWD_DT_S)):
        agv.x_m += CROWD_DT_S * agv.velocity_world[0]
        crowd.step(CROWD_DT_S, [agv])
        nearest_m = min(nearest_m, _agv_clearance_m(crowd, agv))
    assert nearest_m < 0.02  # timed to arrive together: the person ends up against the vehicle
    assert nearest_m > -0.01  # but never inside it


# -- in the plant -----------------------------------------------------------------------------------------
@pytest.fixture
def new_plant() -> Iterator[Callable[[Layout], Plant]]:
    plants: list[Plant] = []

    def _make(layout: Layout) -> Plant:
        plant = Plant(layout, PHYSICS_DT_S)
        plants.append(plant)
        return plant

    yield _make
    for plant in plants:
        plant.close()


def _drive(agv: AgvBody, torque_nm: float) -> None:
    for port in agv.wheels:
        port.brake_engaged = False
        port.motor_torque_nm = torque_nm


def test_an_agv_driven_into_a_standing_pedestrian_is_one_collision(new_plant: Callable[[Layout], Plant],
                                                                   spec: VehicleSpec) -> None:
    plant = new_plant(_room())
    crowd = Crowd(_room(), np.random.default_rng(10), 1, SocialForceParams(agv_strength_m_s2=0.0))  # not looking
    ped = crowd.pedestrians[0]
    crowd.place(ped, 8.0, 4.0, dwell_s=1e9)
    agv = plant.add_agv("agv1", spec, 3.0, 4.0, 0.0)
    plant.add_pedestrians(crowd)
    assert plant.names[next(b for b, n in plant.names.items() if n == "pedestrian 1")] == "pedestrian 1"
    _drive(agv, 4.0)
    speeds = []
    for _ in range(round(5.0 / PHYSICS_DT_S)):  # keeps pushing for seconds after the impact
        speeds.append(agv.twist_body[0])
        plant.step()
    assert [(e.agv, e.other) for e in plant.collisions] == [("agv1", "pedestrian 1")]
    (event,) = plant.collisions
    approach = speeds[round(event.time_s / PHYSICS_DT_S) - 1]
    assert approach > 1.0
    assert event.relative_speed_m_s == pytest.approx(approach, rel=0.02)
    # a post for the AGV: it stopped at the person, who was not thrown
    assert agv.x_m + spec.chassis.length_m / 2 == pytest.approx(8.0 - R_M, abs=0.02)
    assert math.dist(ped.position_m, (8.0, 4.0)) < 0.02


def test_relative_speed_of_a_walking_pedestrian_uses_its_velocity(new_plant: Callable[[Layout], Plant],
                                                                  spec: VehicleSpec) -> None:
    layout = _room()
    plant = new_plant(layout)
    crowd = Crowd(layout, np.random.default_rng(12), 1, SocialForceParams(agv_strength_m_s2=0.0))
    ped = crowd.pedestrians[0]
    _walk(crowd, ped, 16.0, 4.0, "w")  # walking west, into the standing AGV's nose
    plant.add_agv("agv1", spec, 9.0, 4.0, 0.0)
    plant.add_pedestrians(crowd)
    for _ in range(round(8.0 / PHYSICS_DT_S)):
        plant.step()
    assert [(e.agv, e.other) for e in plant.collisions] == [("agv1", "pedestrian 1")]
    assert plant.collisions[0].relative_speed_m_s == pytest.approx(ped.desired_speed_m_s, rel=0.05)


def test_walking_past_a_standing_agv_and_along_shelves_records_no_collision(
        new_plant: Callable[[Layout], Plant], spec: VehicleSpec) -> None:
    layout = load_layout(SMALL_WAREHOUSE)
    plant = new_plant(layout)
    plant.add_agv("agv1", spec, 8.0, 5.0, 0.0)  # in the middle aisle, brakes on
    plant.add_agv("agv2", spec, 14.5, 3.5, math.pi / 2)  # in the east cross aisle
    crowd = Crowd(layout, np.random.default_rng(13), 5)
    plant.add_pedestrians(crowd)
    nearest_m = math.inf
    for step in range(round(60.0 / PHYSICS_DT_S)):
        plant.step()
        if step % 10 == 0:
            nearest_m = min(nearest_m, *(_agv_clearance_m(crowd, a) for a in plant.agvs.values()))
    assert plant.collisions == []
    assert nearest_m > 0.1


def test_a_pedestrian_stepping_into_a_driving_agvs_path_is_hit(new_plant: Callable[[Layout], Plant],
                                                               spec: VehicleSpec) -> None:
    layout = _room()
    plant = new_plant(layout)
    agv = plant.add_agv("agv1", spec, 2.0, 4.0, 0.0)
    crowd = Crowd(layout, np.random.default_rng(14), 2)
    plant.add_pedestrians(crowd)
    _drive(agv, 4.0)
    for _ in range(round(2.0 / PHYSICS_DT_S)):
        plant.step()
    assert plant.collisions == []
    ped = crowd.step_into_path(agv, 3.0)
    for _ in range(round(3.0 / PHYSICS_DT_S)):
        plant.step()
    assert plant.collisions and plant.collisions[0].other == ped.name
    assert plant.collisions[0].relative_speed_m_s > 1.0


def test_a_plant_takes_one_crowd(new_plant: Callable[[Layout], Plant]) -> None:
    plant = new_plant(_room())
    plant.add_pedestrians(Crowd(_room(), np.random.default_rng(0), 2))
    assert sorted(n for n in plant.names.values() if n.startswith("pedestrian")) == ["pedestrian 1", "pedestrian 2"]
    with pytest.raises(ValueError, match="crowd"):
        plant.add_pedestrians(Crowd(_room(), np.random.default_rng(0), 1))
