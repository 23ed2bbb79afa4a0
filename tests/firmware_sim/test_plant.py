"""The PyBullet plant: Mecanum chassis motion from wheel torques, slip, brakes, collisions, determinism."""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterator, Sequence

import can
import numpy as np
import pybullet as pb
import pytest

from firmware_sim.plant import AgvBody, CollisionEvent, Plant
from firmware_sim.vehicle_firmware import VehicleFirmware
from hil.lockstep_can import LockstepCanChannel
from interfaces.can import layout
from interfaces.can.cia402 import DriveState
from interfaces.can.layout import DRIVE_NODE_IDS
from interfaces.layout import GraphEdge, GraphNode, Layout
from interfaces.vehicle import VehicleSpec, load_vehicle

DT_S = 0.002  # the physics rate group (500 Hz)
FLOOR_M = (10.0, 6.0)


def _layout() -> Layout:
    nodes = {"a": GraphNode("a", 1.0, 1.0, 0.0, "a"), "b": GraphNode("b", 2.0, 1.0, 0.0, "b")}
    return Layout(name="test floor", map_id="test", floor_size_m=FLOOR_M, wall_thickness_m=0.2, wall_height_m=1.0,
                  shelves=(), nodes=nodes, edges=(GraphEdge("a-b", "a", "b", 1.0),), source="test_plant.py")


@pytest.fixture(scope="module")
def spec() -> VehicleSpec:
    return load_vehicle()


@pytest.fixture
def new_plant() -> Iterator[Callable[[], Plant]]:
    plants: list[Plant] = []

    def _make() -> Plant:
        plant = Plant(_layout(), DT_S)
        plants.append(plant)
        return plant

    yield _make
    for plant in plants:
        plant.close()


@pytest.fixture
def plant(new_plant: Callable[[], Plant]) -> Plant:
    return new_plant()


def _drive(agv: AgvBody, torques_nm: Sequence[float]) -> None:
    for port, torque in zip(agv.wheels, torques_nm, strict=True):
        port.brake_engaged = False
        port.motor_torque_nm = torque


def _run(plant: Plant, seconds: float) -> None:
    for _ in range(round(seconds / DT_S)):
        plant.step()


def test_equal_torques_drive_forward(plant: Plant, spec: VehicleSpec) -> None:
    agv = plant.add_agv("agv1", spec, 3.0, 3.0, 0.0)
    _drive(agv, [3.0] * 4)
    _run(plant, 1.0)
    x, y, yaw = agv.pose()
    vx, vy, wz = agv.twist_body
    assert x > 3.2 and vx > 0.3
    assert abs(y - 3.0) < 1e-6 and abs(vy) < 1e-6
    assert abs(yaw) < 1e-6 and abs(wz) < 1e-6
    assert agv.distance_m == pytest.approx(x - 3.0, rel=1e-6)
    assert all(p.speed_rad_s > 0 for p in agv.wheels)


def test_forward_is_the_body_x_axis_in_the_world(plant: Plant, spec: VehicleSpec) -> None:
    agv = plant.add_agv("agv1", spec, 5.0, 2.0, math.pi / 2)  # facing north
    _drive(agv, [3.0] * 4)
    _run(plant, 0.5)
    x, y, yaw = agv.pose()
    assert y > 2.05 and abs(x - 5.0) < 1e-4
    assert yaw == pytest.approx(math.pi / 2, abs=1e-5)
    assert agv.velocity_world[1] > 0.1
    assert agv.twist_body[0] == pytest.approx(agv.velocity_world[1], rel=1e-6)


def test_lateral_left(plant: Plant, spec: VehicleSpec) -> None:
    agv = plant.add_agv("agv1", spec, 5.0, 3.0, 0.0)
    _drive(agv, [-3.0, 3.0, 3.0, -3.0])  # FL = (vx - vy)/r < 0 for vy > 0
    _run(plant, 1.0)
    x, y, yaw = agv.pose()
    vx, vy, _ = agv.twist_body
    assert y > 3.2 and vy > 0.3
    assert abs(x - 5.0) < 1e-6 and abs(vx) < 1e-6
    assert abs(yaw) < 1e-6


def test_counter_clockwise(plant: Plant, spec: VehicleSpec) -> None:
    agv = plant.add_agv("agv1", spec, 5.0, 3.0, 0.0)
    _drive(agv, [-3.0, 3.0, -3.0, 3.0])  # FL = -k w / r
    _run(plant, 1.0)
    x, y, yaw = agv.pose()
    assert yaw > 0.3 and agv.yaw_rate_rad_s() > 0.3
    assert math.hypot(x - 5.0, y - 3.0) < 1e-5
    assert agv.yaw_rate_rad_s() == agv.twist_body[2]


def _rim_and_chassis(agv: AgvBody, spec: VehicleSpec) -> tuple[float, float]:
    rim = sum(p.speed_rad_s for p in agv.wheels) / 4 * spec.wheels.radius_m
    return rim, agv.twist_body[0]


def test_normal_torque_rolls(plant: Plant, spec: VehicleSpec) -> None:
    agv = plant.add_agv("agv1", spec, 2.0, 3.0, 0.0)
    _drive(agv, [4.0] * 4)
    _run(plant, 1.0)
    rim, chassis = _rim_and_chassis(agv, spec)
    assert chassis > 0.3
    assert rim == pytest.approx(chassis, rel=0.02)
    assert max(abs(s) for s in agv.slip_m_s) < 0.02 * chassis


def test_huge_torque_on_a_slippery_floor_slips(plant: Plant, spec: VehicleSpec) -> None:
    agv = plant.add_agv("agv1", spec, 2.0, 3.0, 0.0)
    agv.friction_coefficient = [0.05] * 4
    _drive(agv, [20.0] * 4)
    _run(plant, 0.5)
    rim, chassis = _rim_and_chassis(agv, spec)
    assert chassis > 0
    assert rim > 1.5 * chassis
    # the chassis accelerates at no more than the Coulomb limit along the rollers: mu g / sqrt(2) forward
    assert chassis <= 0.05 * 9.81 / math.sqrt(2) * 0.5 * 1.01
    assert all(s > 0 for s in agv.slip_m_s)


def test_accelerometer_truth_while_accelerating(plant: Plant, spec: VehicleSpec) -> None:
    agv = plant.add_agv("agv1", spec, 2.0, 3.0, 0.0)
    _drive(agv, [4.0] * 4)
    _run(plant, 0.2)
    ax, ay = agv.accel_body_m_s2()
    assert ax > 0.1 and abs(ay) < 1e-6


def test_wheel_ports_carry_the_plant_time_and_integrated_angle(plant: Plant, spec: VehicleSpec) -> None:
    agv = plant.add_agv("agv1", spec, 2.0, 3.0, 0.0)
    _drive(agv, [2.0] * 4)
    angle_before = agv.wheels[0].angle_rad
    plant.step()
    port = agv.wheels[0]
    assert port.state_time_us == 2_000 and plant.time_s == pytest.approx(0.002)
    assert port.angle_rad - angle_before == pytest.approx(port.speed_rad_s * DT_S)
    _run(plant, 0.1)
    assert agv.wheels[3].state_time_us == 102_000


def test_a_real_time_plant_that_skips_steps_keeps_its_clock_on_the_release_grid(plant: Plant,
                                                                               spec: VehicleSpec) -> None:
    """Told its release instants, the plant's time follows them across skipped releases (the world stood
    still meanwhile), so an encoder read at the firmware's tick extrapolates over at most one step. Counting
    steps instead put the clock 154 ms behind after a 156 ms stall, and the wheel loop went unstable."""
    agv = plant.add_agv("agv1", spec, 2.0, 3.0, 0.0)
    _drive(agv, [2.0] * 4)
    for k in range(10):
        plant.step(k * 2_000)  # releases at 0, 2, ... 18 ms: as the step count gives
    assert plant.time_s == pytest.approx(0.020) and agv.wheels[0].state_time_us == 20_000
    plant.step(174_000)  # 77 releases skipped (a stalled process)
    port = agv.wheels[0]
    assert plant.steps == 11 and port.state_time_us == 176_000 and plant.time_s == pytest.approx(0.176)
    assert port.angle_at(177_000) - port.angle_rad == pytest.approx(port.speed_rad_s * 1e-3)  # 1 ms, not 155


def _push(plant: Plant, agv: AgvBody, force_n: tuple[float, float]) -> None:
    centre = [agv.x_m, agv.y_m, agv.spec.chassis.height_m / 2]
    pb.applyExternalForce(agv.body_id, -1, [force_n[0], force_n[1], 0.0], centre, pb.WORLD_FRAME,
                          physicsClientId=plant.client)


@pytest.mark.parametrize("force_n", [(0.0, 200.0), (200.0, 0.0), (-150.0, 120.0)])
def test_brakes_hold_the_chassis_against_a_push(new_plant: Callable[[], Plant], spec: VehicleSpec,
                                                force_n: tuple[float, float]) -> None:
    held_plant, free_plant = new_plant(), new_plant()
    held = held_plant.add_agv("held", spec, 5.0, 3.0, 0.0)
    free = free_plant.add_agv("free", spec, 5.0, 3.0, 0.0)
    assert all(p.brake_engaged for p in held.wheels)  # spring-applied: engaged from the start
    _drive(free, [0.0] * 4)  # power stage on, no torque: Mecanum rollers let it move any way
    for _ in range(500):
        _push(held_plant, held, force_n)
        _push(free_plant, free, force_n)
        held_plant.step()
        free_plant.step()
    # The wheel impulses are solved from the velocity before each step, so a push applied during the
    # step is cancelled one step late: the held chassis creeps at F dt / m (3 mm/s for 200 N), no faster.
    creep_m_s = math.hypot(*force_n) * DT_S / spec.chassis.mass_kg
    held_moved = math.hypot(held.x_m - 5.0, held.y_m - 3.0)
    assert held_moved <= creep_m_s * 1.0 * 1.01
    assert math.hypot(*held.velocity_world) <= creep_m_s * 1.01
    direction = (held.x_m - 5.0) * force_n[0] + (held.y_m - 3.0) * force_n[1]
    assert direction >= 0  # any creep is along the push, never across it
    assert abs(held.yaw_rad) < 1e-6
    assert all(p.speed_rad_s == 0.0 for p in held.wheels)
    free_moved = math.hypot(free.x_m - 5.0, free.y_m - 3.0)
    assert free_moved > 0.3
    assert held_moved < free_moved / 100


def test_brakes_stop_a_moving_chassis_and_it_stays_still(plant: Plant, spec: VehicleSpec) -> None:
    agv = plant.add_agv("agv1", spec, 2.0, 3.0, 0.0)
    _drive(agv, [4.0, 4.0, 4.0, 4.0])
    _run(plant, 1.0)
    y0 = agv.y_m
    for port in agv.wheels:
        port.motor_torque_nm = 0.0
        port.brake_engaged = True
    _run(plant, 1.0)
    x1 = agv.x_m
    assert math.hypot(*agv.twist_body[:2]) < 1e-9
    _run(plant, 1.0)
    assert agv.x_m == pytest.approx(x1, abs=1e-9)
    assert agv.y_m == pytest.approx(y0, abs=1e-7) and abs(agv.yaw_rad) < 1e-6


def test_driving_into_a_wall_is_one_collision_at_impact_speed(plant: Plant, spec: VehicleSpec) -> None:
    agv = plant.add_agv("agv1", spec, FLOOR_M[0] - 1.5, 3.0, 0.0)
    _drive(agv, [5.0] * 4)
    speeds = []
    for _ in range(1000):  # keeps pushing into the east wall for a while after the impact
        speeds.append(agv.twist_body[0])
        plant.step()
    assert len(plant.collisions) == 1
    (event,) = plant.collisions
    assert isinstance(event, CollisionEvent)
    assert event.agv == "agv1"
    assert event.other == "wall east"
    impact_step = round(event.time_s / DT_S)
    approach = speeds[impact_step - 1]
    assert approach > 1.0
    assert event.relative_speed_m_s == pytest.approx(approach, rel=0.05)
    assert agv.x_m + spec.chassis.length_m / 2 == pytest.approx(FLOOR_M[0], abs=0.02)


def test_two_agvs_colliding_is_one_event(plant: Plant, spec: VehicleSpec) -> None:
    a = plant.add_agv("a", spec, 3.0, 3.0, 0.0)
    plant.add_agv("b", spec, 5.0, 3.0, 0.0)
    _drive(a, [5.0] * 4)
    _run(plant, 2.0)
    assert [(e.agv, e.other) for e in plant.collisions] == [("a", "b")]
    assert plant.collisions[0].relative_speed_m_s > 1.0


def test_names_must_be_unique(plant: Plant, spec: VehicleSpec) -> None:
    plant.add_agv("agv1", spec, 3.0, 3.0, 0.0)
    with pytest.raises(ValueError, match="agv1"):
        plant.add_agv("agv1", spec, 6.0, 3.0, 0.0)


def _scripted_run(plant: Plant, spec: VehicleSpec) -> tuple[tuple[float, float, float], list[float]]:
    agv = plant.add_agv("agv1", spec, 4.0, 2.5, 0.3)
    for i in range(600):
        phase = (i // 100) % 3
        torques = ([3.0, 3.5, 2.5, 3.0], [-2.0, 2.0, 2.0, -2.0], [-1.0, 1.5, -1.0, 1.5])[phase]
        _drive(agv, torques)
        plant.step()
    return agv.pose(), [p.angle_rad for p in agv.wheels]


def test_same_torques_give_bitwise_identical_poses(new_plant: Callable[[], Plant], spec: VehicleSpec) -> None:
    first = _scripted_run(new_plant(), spec)
    second = _scripted_run(new_plant(), spec)
    assert first == second  # exact float equality, not approximate
    assert first[0] != (4.0, 2.5, 0.3)


def test_two_plants_coexist(new_plant: Callable[[], Plant], spec: VehicleSpec) -> None:
    solo = _scripted_run(new_plant(), spec)
    p1, p2 = new_plant(), new_plant()
    assert p1.client != p2.client
    a1 = p1.add_agv("agv1", spec, 4.0, 2.5, 0.3)
    a2 = p2.add_agv("agv1", spec, 7.0, 4.0, 0.0)  # the same name in another plant is fine
    _drive(a2, [3.0] * 4)
    for i in range(600):  # interleaved stepping: neither plant disturbs the other
        phase = (i // 100) % 3
        _drive(a1, ([3.0, 3.5, 2.5, 3.0], [-2.0, 2.0, 2.0, -2.0], [-1.0, 1.5, -1.0, 1.5])[phase])
        p1.step()
        p2.step()
    assert (a1.pose(), [p.angle_rad for p in a1.wheels]) == solo
    assert a2.x_m > 7.2 and abs(a2.y_m - 4.0) < 1e-6
    p2.close()
    p1.step()  # the other plant's client is still connected
    assert pb.isConnected(p1.client)


# -- the plant under its own CAN firmware --------------------------------------------------------------
def test_vehicle_firmware_drives_the_plant_over_can(plant: Plant, spec: VehicleSpec) -> None:
    """A raw CANopen master on the lockstep bus enables the four drives of a VehicleFirmware and
    commands equal torques: the chassis drives forward and TPDO1 reports the plant's wheel speeds."""
    now = {"us": 0}
    channel = "test-plant-vehicle-firmware"
    LockstepCanChannel.get(channel, lambda: now["us"] / 1e6)
    master = can.Bus(interface="agv_lockstep", channel=channel)
    agv = plant.add_agv("agv1", spec, 2.0, 3.0, 0.0)
    firmware = VehicleFirmware(can.Bus(interface="agv_lockstep", channel=channel), agv, spec,
                               np.random.SeedSequence(1))
    received: list[can.Message] = []

    def send(cob_id: int, data: bytes) -> None:
        master.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def run(ms: int, controlword: int | None = None, torque: int = 0) -> None:
        for _ in range(ms):
            if controlword is not None and now["us"] % 5000 == 0:  # the 200 Hz wheel loop
                for nid in DRIVE_NODE_IDS:
                    send(layout.COB_RPDO1_BASE + nid, layout.rpdo1().pack(controlword, torque))
                send(layout.COB_SYNC, b"")
            now["us"] += 1000
            firmware.step(now["us"])
            if now["us"] % 2000 == 0:
                plant.step()
            while (m := master.recv(0)) is not None:
                received.append(m)

    try:
        run(60)
        boot_ups = [(round(m.timestamp * 1e6), m.arbitration_id) for m in received if m.arbitration_id >= 0x700]
        assert boot_ups == [(50_000, 0x701), (51_000, 0x702), (52_000, 0x703), (53_000, 0x704)]
        assert {m.arbitration_id for m in received} >= {0x090, 0x100, 0x110}  # the sensor frames
        for nid in DRIVE_NODE_IDS:
            send(layout.COB_SDO_RX_BASE + nid, struct.pack("<BHBb", 0x2F, 0x6060, 0, 10) + bytes(3))
        send(layout.COB_NMT, bytes([0x01, 0]))
        run(5)
        run(10, 0x06)
        run(10, 0x0F)
        assert [d.sm.state for d in firmware.drives] == [DriveState.OPERATION_ENABLED] * 4
        received.clear()
        run(1000, 0x0F, 300)
        assert agv.x_m > 2.2 and abs(agv.y_m - 3.0) < 1e-6
        last_velocity = {}
        for m in received:
            base, nid = layout.node_of(m.arbitration_id)
            if base == layout.COB_TPDO1_BASE and nid in DRIVE_NODE_IDS:
                last_velocity[nid] = layout.tpdo1().unpack(m.data)[1]
        for nid, port in zip(DRIVE_NODE_IDS, agv.wheels, strict=True):
            counts_s = port.speed_rad_s * spec.drive.encoder_counts_per_rev / (2 * math.pi)
            assert last_velocity[nid] == pytest.approx(counts_s, rel=0.02, abs=250)
            assert port.motor_torque_nm == pytest.approx(3.0)
    finally:
        master.shutdown()
        firmware.close()
        LockstepCanChannel.remove(channel)


# -- payload and loads on the floor --------------------------------------------------------------------
def _speed_after(agv: AgvBody, plant: Plant, torque_nm: float, seconds: float) -> float:
    _drive(agv, [torque_nm] * 4)
    _run(plant, seconds)
    return agv.twist_body[0]


def test_payload_slows_the_acceleration_by_the_effective_mass_ratio(new_plant: Callable[[], Plant],
                                                                     spec: VehicleSpec) -> None:
    """Same torques from rest: a = (4 tau / r - c_rr m g) / (m + 4 I / r^2). The rollers make each wheel's
    inertia act on the chassis too (4 I / r^2); rolling resistance, where the vehicle has it, grows with
    the weight on the wheels. Viscous wheel friction, small at these speeds, is left out."""
    payload_kg, torque_nm = 40.0, 6.0
    bare = new_plant().add_agv("bare", spec, 3.0, 3.0, 0.0)
    loaded = new_plant().add_agv("loaded", spec, 3.0, 3.0, 0.0)
    loaded.set_payload_mass(payload_kg)
    v_bare = _speed_after(bare, bare.plant, torque_nm, 0.3)
    v_loaded = _speed_after(loaded, loaded.plant, torque_nm, 0.3)
    w = spec.wheels
    c_rr = float(getattr(w, "rolling_resistance_coefficient", 0.0))

    def accel(mass_kg: float) -> float:
        reflected_kg = 4.0 * w.inertia_kg_m2 / w.radius_m**2
        return (4.0 * torque_nm / w.radius_m - c_rr * mass_kg * 9.81) / (mass_kg + reflected_kg)

    m = spec.chassis.mass_kg
    assert v_loaded / v_bare == pytest.approx(accel(m + payload_kg) / accel(m), rel=0.03)
    assert v_loaded / v_bare < 0.85  # clearly slower, not within the tolerance of the bare chassis


def test_set_payload_mass_updates_pybullet_the_normal_forces_and_the_contact_model(plant: Plant,
                                                                                     spec: VehicleSpec) -> None:
    agv = plant.add_agv("agv1", spec, 3.0, 3.0, 0.0)
    c = spec.chassis
    bare_inertia = agv.yaw_inertia_kg_m2
    agv.set_payload_mass(60.0)
    assert agv.mass_kg == pytest.approx(c.mass_kg + 60.0) and agv.payload_kg == pytest.approx(60.0)
    mass, _, inertia = pb.getDynamicsInfo(agv.body_id, -1, physicsClientId=plant.client)[:3]
    assert mass == pytest.approx(c.mass_kg + 60.0)
    # a uniform box of the chassis footprint: the chassis' box inertia with the total mass
    assert inertia[2] == pytest.approx((c.mass_kg + 60.0) * (c.length_m**2 + c.width_m**2) / 12.0)
    assert agv.yaw_inertia_kg_m2 == pytest.approx(bare_inertia * (c.mass_kg + 60.0) / c.mass_kg)
    agv.set_payload_mass(0.0)
    assert agv.mass_kg == c.mass_kg and agv.payload_kg == 0.0
    assert agv.yaw_inertia_kg_m2 == pytest.approx(bare_inertia)
    with pytest.raises(ValueError, match="cannot weigh"):
        agv.set_payload_mass(-1.0)


def test_a_bare_chassis_after_unloading_drives_as_before(new_plant: Callable[[], Plant], spec: VehicleSpec) -> None:
    never = new_plant().add_agv("never", spec, 3.0, 3.0, 0.0)
    unloaded = new_plant().add_agv("unloaded", spec, 3.0, 3.0, 0.0)
    unloaded.set_payload_mass(80.0)
    unloaded.set_payload_mass(0.0)
    assert _speed_after(unloaded, unloaded.plant, 3.0, 0.5) == pytest.approx(_speed_after(never, never.plant, 3.0, 0.5),
                                                                              rel=1e-9)


def test_loads_are_taken_nearest_first_within_the_radius_and_put_down_again(plant: Plant) -> None:
    far = plant.place_load(5.0, 5.0, 30.0)
    near = plant.place_load(2.05, 1.0, 40.0)
    assert near != far
    assert plant.take_load_at(2.0, 1.2, 0.15) is None  # 0.21 m away
    assert plant.take_load_at(2.0, 1.0, 0.15) == (near, 40.0)
    assert plant.take_load_at(2.0, 1.0, 0.15) is None  # it is on the lift now
    plant.put_load(near, 40.0, 8.0, 2.0)
    assert plant.take_load_at(8.0, 2.0, 0.15) == (near, 40.0)
    assert set(plant.floor_loads.on_floor) == {far}
    with pytest.raises(ValueError, match="already on the floor"):
        plant.put_load(far, 30.0, 1.0, 1.0)
