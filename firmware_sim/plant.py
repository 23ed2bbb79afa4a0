"""The PyBullet plant: the warehouse from a layout, one rigid chassis per AGV driven by Mecanum wheel
forces (mecanum_model), contacts as collision events, and ground truth.

The chassis' contact with the floor is frictionless: every horizontal force on an AGV comes from the
wheel model, applied as a net force at the centre of mass and a yaw torque (no pitch or roll from
load transfer in this model). Each `Plant` owns its own PyBullet client, so plants can coexist.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pybullet as pb

from firmware_sim.mecanum_model import ROLLER_DIRECTIONS_BODY, MecanumContactModel, wheel_positions_body
from firmware_sim.wheel_port import WheelPort
from interfaces.layout import Layout
from interfaces.vehicle import VehicleSpec

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class CollisionEvent:
    time_s: float
    agv: str
    other: str
    relative_speed_m_s: float


class AgvBody:
    """One AGV chassis in the plant, with its four wheels' mechanical state."""

    def __init__(self, plant: Plant, name: str, spec: VehicleSpec, x_m: float, y_m: float, yaw_rad: float) -> None:
        self.plant = plant
        self.name = name
        self.spec = spec
        c = spec.chassis
        cid = plant.client
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[c.length_m / 2, c.width_m / 2, c.height_m / 2],
                                        physicsClientId=cid)
        self._z_m = c.height_m / 2
        self.body_id = pb.createMultiBody(
            baseMass=c.mass_kg, baseCollisionShapeIndex=shape,
            basePosition=[x_m, y_m, self._z_m + 1e-4],
            baseOrientation=pb.getQuaternionFromEuler([0.0, 0.0, yaw_rad]), physicsClientId=cid,
        )
        pb.changeDynamics(self.body_id, -1, lateralFriction=0.0, spinningFriction=0.0, rollingFriction=0.0,
                          linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        w = spec.wheels
        self.yaw_inertia_kg_m2 = c.mass_kg * (c.length_m**2 + c.width_m**2) / 12.0
        self.model = MecanumContactModel(w.radius_m, w.half_wheelbase_m, w.half_track_m, w.inertia_kg_m2,
                                         c.mass_kg, self.yaw_inertia_kg_m2)
        self._positions = wheel_positions_body(w.half_wheelbase_m, w.half_track_m)
        self.wheels = [WheelPort() for _ in range(4)]
        self.friction_coefficient = [w.floor_friction_coefficient] * 4
        self.mass_kg = c.mass_kg
        # ground truth, updated every physics step
        self.x_m, self.y_m, self.yaw_rad = x_m, y_m, yaw_rad
        self.velocity_world: tuple[float, float] = (0.0, 0.0)
        self.velocity_before_step_world: tuple[float, float] = (0.0, 0.0)  # the approach velocity of a contact
        self.twist_body: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._accel_body = (0.0, 0.0)
        self.distance_m = 0.0
        self.in_contact_with: set[int] = set()
        self.slip_m_s: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)

    # -- InertialSource for the IMU ---------------------------------------------------------------
    def yaw_rate_rad_s(self) -> float:
        return self.twist_body[2]

    def accel_body_m_s2(self) -> tuple[float, float]:
        return self._accel_body

    def pose(self) -> tuple[float, float, float]:
        return (self.x_m, self.y_m, self.yaw_rad)

    # -- physics ----------------------------------------------------------------------------------
    def _read_state(self) -> None:
        cid = self.plant.client
        (x, y, _), q = pb.getBasePositionAndOrientation(self.body_id, physicsClientId=cid)
        self.x_m, self.y_m = x, y
        qx, qy, qz, qw = q
        self.yaw_rad = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        lin, ang = pb.getBaseVelocity(self.body_id, physicsClientId=cid)
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        self.velocity_world = (lin[0], lin[1])
        self.twist_body = (c * lin[0] + s * lin[1], -s * lin[0] + c * lin[1], ang[2])

    def apply_wheel_forces(self, dt_s: float, state_time_us: int) -> None:
        w = self.spec.wheels
        ports = self.wheels
        locked = tuple(port.brake_engaged for port in ports)
        speeds = [
            0.0 if locked[i] else
            port.speed_rad_s + dt_s * (port.motor_torque_nm - w.viscous_friction_nm_s * port.speed_rad_s)
            / w.inertia_kg_m2
            for i, port in enumerate(ports)
        ]
        normal_n = self.mass_kg * GRAVITY_M_S2 / 4.0
        mu = self.friction_coefficient
        limits = (mu[0] * normal_n * dt_s, mu[1] * normal_n * dt_s, mu[2] * normal_n * dt_s, mu[3] * normal_n * dt_s)
        model = self.model
        speeds4 = (speeds[0], speeds[1], speeds[2], speeds[3])
        self.slip_m_s = model.roller_slip_m_s(speeds4, self.twist_body)
        impulses = model.contact_impulses(speeds4, self.twist_body, limits, locked)
        fx = fy = torque_z = 0.0
        for i, port in enumerate(ports):
            if not locked[i]:
                speeds[i] += model.wheel_speed_change_rad_s(impulses[i])
            port.speed_rad_s = speeds[i]
            port.angle_rad += speeds[i] * dt_s
            port.state_time_us = state_time_us
            force = impulses[i] / dt_s
            ux, uy = ROLLER_DIRECTIONS_BODY[i]
            px, py = self._positions[i]
            fx += ux * force
            fy += uy * force
            torque_z += (px * uy - py * ux) * force
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        cid = self.plant.client
        pb.applyExternalForce(self.body_id, -1, [c * fx - s * fy, s * fx + c * fy, 0.0],
                              [self.x_m, self.y_m, self._z_m], pb.WORLD_FRAME, physicsClientId=cid)
        pb.applyExternalTorque(self.body_id, -1, [0.0, 0.0, torque_z], pb.WORLD_FRAME, physicsClientId=cid)

    def after_step(self, dt_s: float) -> None:
        x0, y0 = self.x_m, self.y_m
        v0x, v0y = self.velocity_before_step_world = self.velocity_world
        self._read_state()
        self.distance_m += math.hypot(self.x_m - x0, self.y_m - y0)
        ax, ay = (self.velocity_world[0] - v0x) / dt_s, (self.velocity_world[1] - v0y) / dt_s
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        self._accel_body = (c * ax + s * ay, -s * ax + c * ay)


class Plant:
    def __init__(self, layout: Layout, physics_dt_s: float) -> None:
        self.layout = layout
        self.dt_s = physics_dt_s
        self.client = pb.connect(pb.DIRECT)
        cid = self.client
        pb.resetSimulation(physicsClientId=cid)
        pb.setPhysicsEngineParameter(fixedTimeStep=physics_dt_s, deterministicOverlappingPairs=1,
                                     physicsClientId=cid)
        pb.setGravity(0.0, 0.0, -GRAVITY_M_S2, physicsClientId=cid)
        self.names: dict[int, str] = {}
        self.floor_id = self._static_box((layout.floor_size_m[0] / 2, layout.floor_size_m[1] / 2, -0.05),
                                         (layout.floor_size_m[0] / 2 + 2.0, layout.floor_size_m[1] / 2 + 2.0, 0.05),
                                         0.0, "floor")
        self._build_walls()
        for shelf in layout.shelves:
            sx, sy = shelf.size_xy_m
            self._static_box((shelf.center_xy_m[0], shelf.center_xy_m[1], shelf.height_m / 2),
                             (sx / 2, sy / 2, shelf.height_m / 2), shelf.yaw_rad, f"shelf {shelf.shelf_id}")
        self.agvs: dict[str, AgvBody] = {}
        self.time_s = 0.0
        self.steps = 0
        self.collisions: list[CollisionEvent] = []

    def _static_box(self, center: tuple[float, float, float], half: tuple[float, float, float], yaw_rad: float,
                    name: str) -> int:
        cid = self.client
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=list(half), physicsClientId=cid)
        body = pb.createMultiBody(0.0, shape, basePosition=list(center),
                                  baseOrientation=pb.getQuaternionFromEuler([0.0, 0.0, yaw_rad]), physicsClientId=cid)
        self.names[body] = name
        return int(body)

    def _build_walls(self) -> None:
        w, h = self.layout.floor_size_m
        t, z = self.layout.wall_thickness_m, self.layout.wall_height_m
        # Walls stand just outside the floor rectangle, so all of it is usable.
        self._static_box((w / 2, -t / 2, z / 2), (w / 2 + t, t / 2, z / 2), 0.0, "wall south")
        self._static_box((w / 2, h + t / 2, z / 2), (w / 2 + t, t / 2, z / 2), 0.0, "wall north")
        self._static_box((-t / 2, h / 2, z / 2), (t / 2, h / 2, z / 2), 0.0, "wall west")
        self._static_box((w + t / 2, h / 2, z / 2), (t / 2, h / 2, z / 2), 0.0, "wall east")

    def add_agv(self, name: str, spec: VehicleSpec, x_m: float, y_m: float, yaw_rad: float) -> AgvBody:
        if name in self.agvs:
            raise ValueError(f"an AGV named {name!r} is already in the plant")
        agv = AgvBody(self, name, spec, x_m, y_m, yaw_rad)
        self.agvs[name] = agv
        self.names[agv.body_id] = name
        return agv

    def step(self) -> None:
        dt = self.dt_s
        self.steps += 1
        self.time_s = self.steps * dt
        for agv in self.agvs.values():
            agv.apply_wheel_forces(dt, round(self.time_s * 1e6))
        pb.stepSimulation(physicsClientId=self.client)
        for agv in self.agvs.values():
            agv.after_step(dt)
        self._record_contacts()

    def _record_contacts(self) -> None:
        for agv in self.agvs.values():
            touching: set[int] = set()
            for contact in pb.getContactPoints(bodyA=agv.body_id, physicsClientId=self.client):
                other = contact[2]
                if other == self.floor_id:
                    continue
                if other in touching:
                    continue  # several contact points with one body are one contact
                touching.add(other)
                if other in agv.in_contact_with:
                    continue
                other_agv = self.agvs.get(self.names.get(other, ""))
                # The impact speed: velocities before the step whose contact solver stopped the bodies.
                v_self = agv.velocity_before_step_world
                v_other = other_agv.velocity_before_step_world if other_agv is not None else (0.0, 0.0)
                rel = math.hypot(v_self[0] - v_other[0], v_self[1] - v_other[1])
                # A contact between two AGVs is one event, recorded by the first of the pair.
                if other_agv is None or agv.name < other_agv.name:
                    self.collisions.append(CollisionEvent(self.time_s, agv.name, self.names.get(other, "?"), rel))
            agv.in_contact_with = touching

    def close(self) -> None:
        if pb.isConnected(self.client):
            pb.disconnect(self.client)
