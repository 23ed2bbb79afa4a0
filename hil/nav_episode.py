"""One navigation episode in the lockstep SIL (issue 5: the learned planner's transfer from the fast environment).

An episode is the fast environment's (learning/nav_env.py) played on the PyBullet plant with CAN in the loop:
the real onboard stack (CANopen master, EKF, the order executor, the navigation node or the route follower,
the motion layer, the supervisor) drives one MX-1 whose drives, IMU and scanner are the simulated firmware.
Its parts (decision in docs/decisions.md, "navigation episodes in the SIL"):

- start: the drawn pose near the route's first node (`NavEpisodeSpec.start_pose`); the onboard is told that
  pose and that node as its last node;
- route: the bench sends one VDA 5050 move order over the route's nodes (`SilBench.send_order`), once the
  vehicle has booted (supervisor out of BOOT); the episode's clock starts then: `max_steps` steps of 100 ms;
- pedestrians: the plant's crowd (firmware_sim/pedestrians.py), its people put at the drawn positions when
  the clock starts, then walking under the plant's social force model;
- peer AGVs: `KinematicVehicle` boxes of the plant patrolling node to node as the fast environment's do
  (`PeerPatrol`): straight along an edge at their drawn speed, stopping while the ego AGV stands in their
  lane ahead, turning back after 3 s blocked;
- outcome from the plant's ground truth and contacts: a collision is any new contact event of the ego chassis
  with a body other than the floor (wall, shelf, station, pedestrian, peer) after the clock started; success
  is the chassis centre within `goal_tolerance_m` of the last node at a 100 ms step, before any collision;
  otherwise a timeout after `max_steps`;
- metrics at each 100 ms step from the plant: path length (the chassis' travelled distance), energy (sum of
  |v|^2 + w^2 of the true body twist), smoothness (sum of |dvx| + |dvy| + |dw| between consecutive steps).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from firmware_sim.plant import AgvBody, KinematicVehicle, Plant
from fleet_manager.manager import PASS_THROUGH_DEVIATION_XY_M
from fleet_manager.order_builder import build_move_order
from hil.scenario import LAYOUTS_DIR, AgvPlacement, Scenario
from hil.sil_bench import SilBench
from interfaces.layout import Layout, load_layout
from interfaces.transport import iso_timestamp
from interfaces.vehicle import VehicleSpec, load_vehicle
from onboard.nav_node import NavigationConfig
from onboard.supervisor import Mode

Outcome = Literal["success", "collision", "timeout"]
STEP_US = 100_000  # the fast environment's control step (10 Hz)
PEER_PERIOD_US = 20_000  # peers move at 50 Hz, as the crowd
BOOT_LIMIT_S = 20.0  # a vehicle still in BOOT after this long fails the episode's setup
SERIAL = "agv1"
# The fast environment's peer rules (learning/nav_env.py, NavBatch._move_crowd).
PEER_LANE_AHEAD_M = 2.0
PEER_LANE_HALF_WIDTH_M = 1.1
PEER_TURN_BACK_S = 3.0
PEER_ARRIVED_M = 0.05


@dataclass(frozen=True)
class PeerStart:
    """A peer AGV on a node, heading for a neighbouring node at a constant speed."""

    from_node: str
    to_node: str
    speed_m_s: float


@dataclass(frozen=True)
class NavEpisodeSpec:
    seed: int  # the plant's streams (sensor noise, the crowd's choices, the peers' turns)
    route: tuple[str, ...]  # node ids, the start node first, the goal last
    start_pose: tuple[float, float, float]  # x m, y m, yaw rad
    pedestrians_xy_m: tuple[tuple[float, float], ...] = ()  # where the crowd's people stand when the clock starts
    peers: tuple[PeerStart, ...] = ()
    layout: str = "warehouse_a"
    scanner_noise_m: float = 0.02  # the fast environment's evaluation noise
    max_steps: int = 500  # the fast environment's timeout: 500 steps of 100 ms
    goal_tolerance_m: float = 0.3


@dataclass
class NavEpisodeResult:
    seed: int
    outcome: Outcome
    steps: int  # 100 ms steps from the order to the end
    path_length_m: float
    energy: float
    smoothness: float
    final_distance_m: float  # chassis centre to the last node at the end
    collision_with: str | None = None
    collision_speed_m_s: float | None = None
    boot_s: float = 0.0  # simulated time before the order went out
    sim_s: float = 0.0  # simulated time of the whole run, boot included
    wall_s: float = 0.0
    navigation_policy: dict[str, Any] | None = None  # the nav node's summary (policy runs)
    pedestrians_on_floor: int = 0
    peers_on_floor: int = 0
    trajectory: list[tuple[float, float]] = field(default_factory=list)  # ground truth at each step
    peer_positions_m: list[tuple[float, float]] = field(default_factory=list)  # where the peers are at the end


class PeerPatrol:
    """Peer AGVs moved node to node as in the fast environment, by position, at 50 Hz."""

    def __init__(self, plant: Plant, layout: Layout, spec: VehicleSpec, peers: Sequence[PeerStart], ego: AgvBody,
                 rng: np.random.Generator) -> None:
        self.layout = layout
        self.ego = ego
        self.rng = rng
        self._neighbours: dict[str, list[str]] = {n: [] for n in layout.nodes}
        for e in layout.edges:
            self._neighbours[e.node_a].append(e.node_b)
            self._neighbours[e.node_b].append(e.node_a)
        for n in self._neighbours.values():
            n.sort()
        self.bodies: list[KinematicVehicle] = []
        self.targets: list[str] = []
        self.previous: list[str] = []
        self.speeds_m_s: list[float] = []
        self.blocked_s: list[float] = []
        for k, peer in enumerate(peers):
            node = layout.nodes[peer.from_node]
            self.bodies.append(plant.add_kinematic_vehicle(f"peer{k + 1}", spec, node.x_m, node.y_m, node.theta_rad))
            self.targets.append(peer.to_node)
            self.previous.append(peer.from_node)
            self.speeds_m_s.append(peer.speed_m_s)
            self.blocked_s.append(0.0)
        self.active = False  # they stand until the episode's clock starts

    def _random_neighbour(self, node: str, avoid: str) -> str:
        options = self._neighbours[node]
        pick = options[int(self.rng.integers(len(options)))]
        if pick == avoid and len(options) > 1:  # a second draw, as the fast environment
            pick = options[int(self.rng.integers(len(options)))]
        return pick

    def step(self, now_us: int) -> None:
        if not self.active or now_us % PEER_PERIOD_US:
            return
        dt = PEER_PERIOD_US / 1e6
        for k, body in enumerate(self.bodies):
            target = self.layout.nodes[self.targets[k]]
            ex, ey = target.x_m - body.x_m, target.y_m - body.y_m
            dist = math.hypot(ex, ey)
            ux, uy = (ex / dist, ey / dist) if dist > 1e-9 else (0.0, 0.0)
            rx, ry = self.ego.x_m - body.x_m, self.ego.y_m - body.y_m
            ahead = rx * ux + ry * uy
            side = abs(rx * uy - ry * ux)
            blocked = 0.0 < ahead < PEER_LANE_AHEAD_M and side < PEER_LANE_HALF_WIDTH_M
            self.blocked_s[k] = self.blocked_s[k] + dt if blocked else 0.0
            step = 0.0 if blocked else min(self.speeds_m_s[k] * dt, dist)
            body.move_to(body.x_m + ux * step, body.y_m + uy * step, body.yaw_rad, dt)
            if dist < PEER_ARRIVED_M:
                nxt = self._random_neighbour(self.targets[k], self.previous[k])
                self.previous[k], self.targets[k] = self.targets[k], nxt
            elif self.blocked_s[k] > PEER_TURN_BACK_S:
                self.previous[k], self.targets[k] = self.targets[k], self.previous[k]
                self.blocked_s[k] = 0.0
            else:
                continue
            body.move_to(body.x_m, body.y_m, self.layout.nodes[self.targets[k]].theta_rad, dt)


def episode_scenario(spec: NavEpisodeSpec, navigation: NavigationConfig,
                     vehicle: VehicleSpec | None = None) -> Scenario:
    """The episode as a scenario: one AGV at its drawn start, no tasks (the bench sends the route), the crowd."""
    path = LAYOUTS_DIR / f"{spec.layout}.yaml"
    layout = load_layout(path)
    for node in spec.route:
        if node not in layout.nodes:
            raise ValueError(f"navigation episode {spec.seed}: node {node!r} is not in layout {layout.name}")
    if len(spec.route) < 2:
        raise ValueError(f"navigation episode {spec.seed}: a route needs two nodes at least, got {spec.route}")
    limit_s = BOOT_LIMIT_S + spec.max_steps * STEP_US / 1e6 + 1.0
    return Scenario(
        name=f"nav_episode_{spec.seed}", source=path, layout=layout, vehicle=vehicle or load_vehicle(),
        seed=spec.seed, time_limit_s=limit_s, zenoh_latency_us=5000,
        agvs=(AgvPlacement(SERIAL, spec.route[0], start_pose=spec.start_pose),), tasks=(),
        text=f"# navigation episode {spec.seed}: route {' '.join(spec.route)}\n",
        pedestrians=len(spec.pedestrians_xy_m), scanner_range_noise_m=spec.scanner_noise_m, navigation=navigation)


def run_nav_episode(spec: NavEpisodeSpec, navigation: NavigationConfig,
                    on_step: Callable[[int], None] | None = None) -> NavEpisodeResult:
    """Run one episode in a fresh bench and report its outcome and metrics from the plant."""
    t_wall = time.perf_counter()
    scenario = episode_scenario(spec, navigation)
    bench = SilBench(scenario)
    try:
        return _run(bench, spec, scenario, on_step, t_wall)
    finally:
        bench.close()


def _run(bench: SilBench, spec: NavEpisodeSpec, scenario: Scenario, on_step: Callable[[int], None] | None,
         t_wall: float) -> NavEpisodeResult:
    rig = bench.rig(SERIAL)
    body = rig.firmware.body
    plant = bench.plant
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed, 0x9EE5]))
    peers = PeerPatrol(plant, scenario.layout, scenario.vehicle, spec.peers, body, rng)
    bench.scheduler.add("physics", "bench.peers", peers.step)
    sched, clock = bench.scheduler, bench.clock
    # Boot: NMT, SDO, 402 enable, the sensors' first frames; nobody moves yet but the crowd.
    boot_end_us = round(BOOT_LIMIT_S * 1e6)
    sched.run_until(boot_end_us, lambda _t: rig.computer.supervisor.mode is not Mode.BOOT)
    if rig.computer.supervisor.mode is Mode.BOOT:
        raise RuntimeError(f"navigation episode {spec.seed}: the vehicle did not boot in {BOOT_LIMIT_S} s")
    t0_us = clock.now_us()
    if bench.crowd is not None:
        for ped, (x, y) in zip(bench.crowd.pedestrians, spec.pedestrians_xy_m, strict=True):
            bench.crowd.place(ped, x, y)
    peers.active = True
    layout, vehicle = scenario.layout, scenario.vehicle
    order = build_move_order(1, iso_timestamp(clock.utc()), vehicle.manufacturer, SERIAL, f"nav-{spec.seed}",
                             list(spec.route), layout, max_speed_m_s=vehicle.limits.max_speed_m_s,
                             pass_through_deviation_xy_m=PASS_THROUGH_DEVIATION_XY_M)
    bench.send_order(order)

    goal = layout.nodes[spec.route[-1]]
    contacts_before = len(plant.collisions)
    distance0_m = body.distance_m
    energy = smoothness = 0.0
    previous = (0.0, 0.0, 0.0)  # the vehicle stands at the start, as in the fast environment
    outcome: Outcome = "timeout"
    trajectory: list[tuple[float, float]] = []
    steps = 0

    def collided(_t: int) -> bool:
        return len(plant.collisions) > contacts_before

    for steps in range(1, spec.max_steps + 1):  # steps is read after the loop
        sched.run_until(t0_us + steps * STEP_US, collided)
        twist = body.twist_body
        energy += twist[0] ** 2 + twist[1] ** 2 + twist[2] ** 2
        smoothness += sum(abs(a - b) for a, b in zip(twist, previous, strict=True))
        previous = twist
        trajectory.append((body.x_m, body.y_m))
        if on_step is not None:
            on_step(steps)
        if collided(0):
            outcome = "collision"
            break
        if math.hypot(body.x_m - goal.x_m, body.y_m - goal.y_m) < spec.goal_tolerance_m:
            outcome = "success"
            break
    event = plant.collisions[contacts_before] if outcome == "collision" else None
    nav = rig.computer.nav_node
    return NavEpisodeResult(
        seed=spec.seed, outcome=outcome, steps=steps, path_length_m=body.distance_m - distance0_m, energy=energy,
        smoothness=smoothness, final_distance_m=math.hypot(body.x_m - goal.x_m, body.y_m - goal.y_m),
        collision_with=None if event is None else event.other,
        collision_speed_m_s=None if event is None else event.relative_speed_m_s,
        boot_s=t0_us / 1e6, sim_s=clock.now_s(), wall_s=time.perf_counter() - t_wall,
        navigation_policy=None if nav is None else nav.summary(),
        pedestrians_on_floor=0 if bench.crowd is None else len(bench.crowd.pedestrians),
        peers_on_floor=len(peers.bodies), trajectory=trajectory,
        peer_positions_m=[(p.x_m, p.y_m) for p in peers.bodies])
