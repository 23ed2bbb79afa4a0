"""The PyBullet plant: the warehouse from a layout, one rigid chassis per AGV driven by Mecanum wheel
forces (mecanum_model), contacts as collision events, and ground truth.

The chassis' contact with the floor is frictionless: every horizontal force on an AGV comes from the
wheel model, applied as a net force at the centre of mass and a yaw torque (no pitch or roll from
load transfer in this model). Each `Plant` owns its own PyBullet client, so plants can coexist.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import pybullet as pb

from firmware_sim.floor_loads import FloorLoads
from firmware_sim.mecanum_model import ROLLER_DIRECTIONS_BODY, MecanumContactModel, wheel_positions_body
from firmware_sim.pedestrians import Crowd, Pedestrian
from firmware_sim.wheel_dynamics import free_wheel_speed_rad_s, rolling_resistance_torque_nm
from firmware_sim.wheel_port import WheelPort
from interfaces.layout import FrictionZone, Layout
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

    anticipated_by_people = True  # the crowd clears where it will be (firmware_sim/pedestrians.py)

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
        self._wheel_reach_m = math.hypot(w.half_wheelbase_m, w.half_track_m)  # no contact lies farther out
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
        rolling_nm = rolling_resistance_torque_nm(w.rolling_resistance_coefficient, self.mass_kg, GRAVITY_M_S2,
                                                  w.radius_m)
        speeds = [
            0.0 if locked[i] else
            free_wheel_speed_rad_s(port.speed_rad_s, port.motor_torque_nm, dt_s, w.inertia_kg_m2,
                                   w.viscous_friction_nm_s, rolling_nm)
            for i, port in enumerate(ports)
        ]
        normal_n = self.mass_kg * GRAVITY_M_S2 / 4.0
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        mu = self.friction_coefficient if not self.plant.friction_zones else self._friction_under_wheels(c, s)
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
        cid = self.plant.client
        pb.applyExternalForce(self.body_id, -1, [c * fx - s * fy, s * fx + c * fy, 0.0],
                              [self.x_m, self.y_m, self._z_m], pb.WORLD_FRAME, physicsClientId=cid)
        pb.applyExternalTorque(self.body_id, -1, [0.0, 0.0, torque_z], pb.WORLD_FRAME, physicsClientId=cid)

    def _friction_under_wheels(self, c: float, s: float) -> list[float]:
        """The floor's coefficient under each wheel's contact point, from the pose at the step's start;
        outside every zone a wheel keeps its own `friction_coefficient`."""
        x, y, base, reach = self.x_m, self.y_m, self.friction_coefficient, self._wheel_reach_m
        for z in self.plant.friction_zones:  # most steps no zone is near: one cheap pass, no per-wheel lookup
            if z.x_min_m - reach <= x <= z.x_max_m + reach and z.y_min_m - reach <= y <= z.y_max_m + reach:
                break
        else:
            return base
        friction_at = self.plant.friction_at
        return [friction_at(x + c * px - s * py, y + s * px + c * py, base[i])
                for i, (px, py) in enumerate(self._positions)]

    def after_step(self, dt_s: float) -> None:
        x0, y0 = self.x_m, self.y_m
        v0x, v0y = self.velocity_before_step_world = self.velocity_world
        self._read_state()
        self.distance_m += math.hypot(self.x_m - x0, self.y_m - y0)
        ax, ay = (self.velocity_world[0] - v0x) / dt_s, (self.velocity_world[1] - v0y) / dt_s
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        self._accel_body = (c * ax + s * ay, -s * ax + c * ay)

    # -- payload ----------------------------------------------------------------------------------
    @property
    def payload_kg(self) -> float:
        return self.mass_kg - self.spec.chassis.mass_kg

    def set_payload_mass(self, mass_kg: float) -> None:
        """The chassis now carries `mass_kg` (0: unloaded): the lift raised or set down a load.

        The load is modelled as a uniform box of the chassis footprint centred on the chassis, so the
        combined body keeps the chassis' box inertia formula with the total mass. That it sits higher
        (a raised centre of mass) is ignored: this plant has no pitch, roll or load transfer. Three
        places follow the mass: PyBullet's base (mass and inertia), `mass_kg` (the wheels' normal
        forces, hence their friction limits) and the contact model's chassis mass and yaw inertia."""
        if mass_kg < 0.0:
            raise ValueError(f"a payload cannot weigh {mass_kg} kg")
        c = self.spec.chassis
        total = c.mass_kg + mass_kg
        length2, width2, height2 = c.length_m**2, c.width_m**2, c.height_m**2
        inertia = (total * (width2 + height2) / 12.0, total * (length2 + height2) / 12.0,
                   total * (length2 + width2) / 12.0)
        pb.changeDynamics(self.body_id, -1, mass=total, localInertiaDiagonal=list(inertia),
                          physicsClientId=self.plant.client)
        self.mass_kg = total
        self.yaw_inertia_kg_m2 = inertia[2]
        self.model.set_mass(total, self.yaw_inertia_kg_m2)


class KinematicVehicle:
    """A peer AGV without a drive model (navigation episodes, hil/nav_episode.py): a box of the vehicle's
    chassis moved by position, like a pedestrian. The ego AGV's contacts with it are collision events, the
    scanner sees it, and the crowd keeps clear of it (it has the crowd's `Vehicle` face) where it is: it does
    not brake for people, so they are not pushed ahead of it (decision 72)."""

    anticipated_by_people = False

    def __init__(self, plant: Plant, name: str, spec: VehicleSpec, x_m: float, y_m: float, yaw_rad: float) -> None:
        self.plant = plant
        self.name = name
        self.spec = spec
        c = spec.chassis
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[c.length_m / 2, c.width_m / 2, c.height_m / 2],
                                        physicsClientId=plant.client)
        self._z_m = c.height_m / 2 + 1e-4
        self.body_id = int(pb.createMultiBody(0.0, shape, basePosition=[x_m, y_m, self._z_m],
                                              baseOrientation=pb.getQuaternionFromEuler([0.0, 0.0, yaw_rad]),
                                              physicsClientId=plant.client))
        self.x_m, self.y_m, self.yaw_rad = x_m, y_m, yaw_rad
        self.velocity_world: tuple[float, float] = (0.0, 0.0)

    def move_to(self, x_m: float, y_m: float, yaw_rad: float, dt_s: float) -> None:
        """Put the box at a new pose, reached over dt_s (its velocity for the crowd and the contacts)."""
        self.velocity_world = ((x_m - self.x_m) / dt_s, (y_m - self.y_m) / dt_s) if dt_s > 0 else (0.0, 0.0)
        self.x_m, self.y_m, self.yaw_rad = x_m, y_m, yaw_rad
        pb.resetBasePositionAndOrientation(self.body_id, [x_m, y_m, self._z_m],
                                           pb.getQuaternionFromEuler([0.0, 0.0, yaw_rad]),
                                           physicsClientId=self.plant.client)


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
        for station in layout.stations:
            sx, sy = station.size_xy_m
            self._static_box((station.center_xy_m[0], station.center_xy_m[1], station.height_m / 2),
                             (sx / 2, sy / 2, station.height_m / 2), station.yaw_rad, f"station {station.station_id}")
        # Floor patches with their own coefficient; a bench may add or remove some while it runs.
        self.friction_zones: list[FrictionZone] = list(layout.friction_zones)
        self.agvs: dict[str, AgvBody] = {}
        self.time_s = 0.0
        self.steps = 0
        self.collisions: list[CollisionEvent] = []
        self.crowd: Crowd | None = None
        self._pedestrian_bodies: dict[int, Pedestrian] = {}
        self._crowd_every_steps = 1
        self.peers: dict[int, KinematicVehicle] = {}  # body id -> peer AGV moved by position

    def add_friction_zone(self, zone: FrictionZone) -> None:
        """Lay a patch on the floor (e.g. a spill injected during a run); it lies over the earlier ones."""
        if any(z.zone_id == zone.zone_id for z in self.friction_zones):
            raise ValueError(f"a friction zone named {zone.zone_id!r} is already on the floor")
        self.friction_zones.append(zone)

    def remove_friction_zone(self, zone_id: str) -> None:
        for i, zone in enumerate(self.friction_zones):
            if zone.zone_id == zone_id:
                del self.friction_zones[i]
                return
        raise ValueError(f"no friction zone named {zone_id!r} on the floor "
                         f"(there are {[z.zone_id for z in self.friction_zones]})")

    def friction_at(self, x_m: float, y_m: float, default: float) -> float:
        """The roller-floor coefficient at a floor point: that of the last zone in `friction_zones`
        containing it (the one laid last lies on top), else `default` (the vehicle's own)."""
        for zone in reversed(self.friction_zones):
            if zone.contains(x_m, y_m):
                return zone.friction_coefficient
        return default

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

    def add_kinematic_vehicle(self, name: str, spec: VehicleSpec, x_m: float, y_m: float,
                              yaw_rad: float) -> KinematicVehicle:
        """A peer AGV the caller moves by position (`KinematicVehicle.move_to`), e.g. a patrolling peer."""
        if name in self.agvs or name in self.names.values():
            raise ValueError(f"a body named {name!r} is already in the plant")
        peer = KinematicVehicle(self, name, spec, x_m, y_m, yaw_rad)
        self.peers[peer.body_id] = peer
        self.names[peer.body_id] = name
        return peer

    def add_pedestrians(self, crowd: Crowd) -> None:
        """Puts a crowd's pedestrians in the world as upright cylinders the plant moves every
        `crowd.params.step_period_s` (a whole number of physics steps); add the AGVs first, so that nobody
        starts inside one. Each is kinematic (mass 0, moved by position only): an AGV that runs into a
        person stops as at a post, a person walking into a braked AGV stops against it rather than shoving
        it, and no contact can launch a person through a wall (static against static never collides; the
        crowd keeps people out of obstacles and vehicles itself)."""
        if self.crowd is not None:
            raise ValueError("the plant already has a crowd")
        crowd.make_room_for(tuple(self.agvs.values()))
        self.crowd = crowd
        self._crowd_every_steps = max(1, round(crowd.params.step_period_s / self.dt_s))
        p, cid = crowd.params, self.client
        shape = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=p.body_radius_m, height=p.height_m,
                                        physicsClientId=cid)
        for ped in crowd.pedestrians:
            x, y = ped.position_m
            body = int(pb.createMultiBody(0.0, shape, basePosition=[x, y, p.height_m / 2], physicsClientId=cid))
            self.names[body] = ped.name
            self._pedestrian_bodies[body] = ped

    def _step_crowd(self, crowd: Crowd) -> None:
        crowd.step(self._crowd_every_steps * self.dt_s, (*self.agvs.values(), *self.peers.values()))
        z_m, cid = crowd.params.height_m / 2, self.client
        for body, ped in self._pedestrian_bodies.items():
            x, y = ped.position_m
            pb.resetBasePositionAndOrientation(body, [x, y, z_m], [0.0, 0.0, 0.0, 1.0], physicsClientId=cid)

    def step(self, release_us: int | None = None) -> None:
        """One physics step of `dt_s`. In lockstep the plant's time is its step count; a real-time plant
        gives each step's release instant, and the step ends one period after it. A real-time plant that
        ran too late skips releases (hil/realtime.py): the world then stands still for them, but its clock
        must stay on the wall's grid, as the firmware's does, or every encoder would extrapolate the wheel
        angle over the lag and turn each wheel loop into a derivative of the speed (decision 77)."""
        dt = self.dt_s
        self.steps += 1
        self.time_s = self.steps * dt if release_us is None else release_us / 1e6 + dt
        if self.crowd is not None and (self.steps - 1) % self._crowd_every_steps == 0:
            self._step_crowd(self.crowd)  # at 50 Hz, before the physics step, from the AGVs' last state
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
                pedestrian = self._pedestrian_bodies.get(other)
                # The impact speed: velocities before the step whose contact solver stopped the bodies
                # (a pedestrian's: before the crowd stopped it at the AGV).
                v_self = agv.velocity_before_step_world
                peer = self.peers.get(other)
                v_other = (other_agv.velocity_before_step_world if other_agv is not None else
                           pedestrian.approach_velocity_m_s if pedestrian is not None else
                           peer.velocity_world if peer is not None else (0.0, 0.0))
                rel = math.hypot(v_self[0] - v_other[0], v_self[1] - v_other[1])
                # A contact between two AGVs is one event, recorded by the first of the pair.
                if other_agv is None or agv.name < other_agv.name:
                    self.collisions.append(CollisionEvent(self.time_s, agv.name, self.names.get(other, "?"), rel))
            agv.in_contact_with = touching

    def close(self) -> None:
        if pb.isConnected(self.client):
            pb.disconnect(self.client)

    # -- loads on the floor --------------------------------------------------------------------------
    @cached_property
    def floor_loads(self) -> FloorLoads:
        """Racks standing on the floor, without PyBullet bodies (firmware_sim/floor_loads.py)."""
        return FloorLoads()

    def place_load(self, x_m: float, y_m: float, mass_kg: float) -> int:
        """A load of `mass_kg` appears on the floor at (x, y), e.g. at a task's source node; its id."""
        return self.floor_loads.place(x_m, y_m, mass_kg)

    def take_load_at(self, x_m: float, y_m: float, radius_m: float) -> tuple[int, float] | None:
        """A lift takes the nearest load within `radius_m` off the floor: (id, mass kg), or None."""
        return self.floor_loads.take_at(x_m, y_m, radius_m)

    def put_load(self, load_id: int, mass_kg: float, x_m: float, y_m: float) -> None:
        """A lift sets a carried load down at (x, y)."""
        self.floor_loads.put(load_id, mass_kg, x_m, y_m)

    def cast_rays(self, starts_m: list[list[float]], ends_m: list[list[float]]) -> list[tuple[int, float]]:
        """Segments start -> end (world frame) tested against every body in one `rayTestBatch` call
        (single-threaded: the order of the results must not depend on a thread pool). Returns, per ray,
        (id of the first body hit or -1, hit fraction of the segment; 1.0 without a hit)."""
        hits = pb.rayTestBatch(starts_m, ends_m, numThreads=1, physicsClientId=self.client)
        return [(int(h[0]), float(h[2])) for h in hits]
