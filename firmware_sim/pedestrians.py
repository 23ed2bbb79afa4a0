"""Pedestrians walking between pick locations under a social force model (after Helbing and Molnár 1995).

Each pedestrian is a disc relaxing towards its desired velocity (tau), pushed away by the other
pedestrians, by walls, shelves and stations, and by AGVs. Our own numpy implementation rather than
pysocialforce (1.1.2, 2020): we need AGVs as moving rotated rectangles people anticipate, box-shaped
obstacles, routes along the layout graph and a fault hook, and bit-for-bit determinism from one seeded
generator at a cost we control; pysocialforce has none of the first four and brings its own config and
scene types.

Forces per unit mass (m/s^2), r the body radius:
- driving: (v0 e - v) / tau, e towards the next waypoint, v0 eased to zero over the last metre;
- pedestrian j on i: A exp((2r - d*)/B) along the separation d* expected at the time of closest
  approach (from the relative velocity, at most `pedestrian_anticipation_s` ahead: the part of the
  model that Helbing and Molnár's elliptical potential gives by stretching it along the other's step),
  weighted by the field of view lambda + (1 - lambda)(1 + cos phi)/2, plus a sideways share for someone
  ahead, away from the side they are on (to the right when exactly ahead) so that two people walking
  exactly head-on pass instead of stopping nose to nose;
- wall, shelf, station: A_o exp((r - d)/B_o), d the distance to the nearest point of the box footprint,
  along its outward normal;
- AGV: A_v exp((r - d)/B_v), d measured to the footprint where the AGV will be at the time of closest
  approach along its velocity (at most `agv_anticipation_s` ahead), so people clear the path of a
  moving vehicle rather than its present position. No field of view: AGVs are heard. A scripted box
  that does not brake for people (`anticipated_by_people` False: a navigation episode's patrolling peer)
  pushes from where it is: moved on ahead, its footprint carried a person in its lane along with it at
  9-24 m/s^2 where a person steps aside (docs/decisions.md, decision 72).

Semi-implicit Euler at the crowd's step, speed capped at `max_speed_factor` v0. After each step the
positions are made admissible: overlapping pedestrians are pushed apart, nobody stands inside an AGV,
a shelf, a station or a wall (obstacles last, so a person squeezed by an AGV ends against the shelf,
never inside it).

Goals are the layout's pick locations: nodes whose description mentions a pick (else a face, else
every node; see `pick_nodes`). A pedestrian follows the shortest route along the graph edges to its
goal, dwells there 2-8 s and picks another goal. A leg that takes far longer than it should (a goal blocked
by a parked AGV) is given up as if reached. Every random choice (desired speeds, start spots, goals,
dwell times) comes from the crowd's generator, in pedestrian order: one seed, one walk.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from interfaces.layout import Layout, Shelf, Station
from interfaces.vehicle import VehicleSpec

FloatArray = NDArray[np.float64]
Point = tuple[float, float]


@dataclass(frozen=True)
class SocialForceParams:
    step_period_s: float = 0.02  # 50 Hz: people change course far slower than the 500 Hz physics
    relaxation_time_s: float = 0.5  # tau
    body_radius_m: float = 0.25
    height_m: float = 1.7
    desired_speed_mean_m_s: float = 1.2
    desired_speed_std_m_s: float = 0.2
    desired_speed_min_m_s: float = 0.8
    desired_speed_max_m_s: float = 1.6
    max_speed_factor: float = 1.3
    pedestrian_strength_m_s2: float = 3.0  # A
    pedestrian_range_m: float = 0.3  # B
    pedestrian_anticipation_s: float = 2.0  # how far ahead people extrapolate each other's walk
    field_of_view_weight: float = 0.5  # lambda: how much someone behind counts against someone ahead
    passing_side_share: float = 0.5  # sideways force, as a share of the repulsion of someone ahead
    obstacle_strength_m_s2: float = 10.0
    obstacle_range_m: float = 0.2
    agv_strength_m_s2: float = 15.0
    agv_range_m: float = 0.4
    agv_anticipation_s: float = 1.5
    waypoint_radius_m: float = 0.5  # an intermediate waypoint counts as passed this close
    goal_radius_m: float = 0.3
    arrival_slowdown_m: float = 1.0  # v0 eases linearly to zero over the last metre to the goal
    dwell_min_s: float = 2.0
    dwell_max_s: float = 8.0
    leg_patience_s: float = 10.0  # a leg is given up after 2 x its walking time + this
    crossing_offset_min_m: float = 0.6
    crossing_offset_max_m: float = 3.0


class Mode(Enum):
    DWELLING = "dwelling"
    WALKING = "walking"
    CROSSING = "crossing"  # stepping into an AGV's path, blind to AGVs (fault injection)


class Vehicle(Protocol):
    """What the crowd reads of an AGV (firmware_sim.plant.AgvBody has it)."""

    @property
    def x_m(self) -> float: ...
    @property
    def y_m(self) -> float: ...
    @property
    def yaw_rad(self) -> float: ...
    @property
    def velocity_world(self) -> tuple[float, float]: ...
    @property
    def spec(self) -> VehicleSpec: ...
    @property
    def anticipated_by_people(self) -> bool: ...  # people clear where it will be (else where it is)


@dataclass(eq=False)
class Pedestrian:
    """One person's plan; position and velocity live in the crowd's arrays (row `index`)."""

    crowd: Crowd = field(repr=False)
    index: int
    name: str
    desired_speed_m_s: float
    mode: Mode = Mode.DWELLING
    route_m: list[Point] = field(default_factory=list)  # waypoints still ahead, the goal last
    goal_node: str | None = None  # the pick location walked to (or dwelt at); None while crossing
    dwell_until_s: float = 0.0
    leg_deadline_s: float = math.inf

    @property
    def position_m(self) -> Point:
        p = self.crowd.positions_m[self.index]
        return (float(p[0]), float(p[1]))

    @property
    def velocity_m_s(self) -> Point:
        v = self.crowd.velocities_m_s[self.index]
        return (float(v[0]), float(v[1]))

    @property
    def approach_velocity_m_s(self) -> Point:
        """The velocity it walked with in the last step before it was stopped at a body (the impact speed)."""
        v = self.crowd.approach_velocities_m_s[self.index]
        return (float(v[0]), float(v[1]))

    @property
    def ignores_agvs(self) -> bool:
        return self.mode is Mode.CROSSING


def desired_speeds_m_s(rng: np.random.Generator, count: int, params: SocialForceParams) -> FloatArray:
    """Desired walking speeds ~ N(mean, std) clipped to [min, max] (seed 002 randomisation)."""
    speeds = rng.normal(params.desired_speed_mean_m_s, params.desired_speed_std_m_s, count)
    return np.clip(speeds, params.desired_speed_min_m_s, params.desired_speed_max_m_s)


def pick_nodes(layout: Layout) -> list[str]:
    """Node ids of pick locations: those whose description names a pick, else a (shelf) face, else all
    nodes, taking the first of these with at least two nodes."""
    for word in ("pick", "face"):
        picks = [n.node_id for n in layout.nodes.values() if word in n.description.lower()]
        if len(picks) >= 2:
            return picks
    return list(layout.nodes)


def shortest_route(layout: Layout, start: str, goal: str) -> list[str]:
    """Node ids from start to goal (both included) along the graph, shortest by edge length (Dijkstra)."""
    adjacency: dict[str, list[tuple[str, float]]] = {n: [] for n in layout.nodes}
    for e in layout.edges:
        adjacency[e.node_a].append((e.node_b, e.length_m))
        adjacency[e.node_b].append((e.node_a, e.length_m))
    best = {start: 0.0}
    previous: dict[str, str] = {}
    queue = [(0.0, start)]  # ties broken by node id: the same route every run
    while queue:
        cost, node = heapq.heappop(queue)
        if node == goal:
            break
        if cost > best[node]:
            continue
        for nxt, length in adjacency[node]:
            c = cost + length
            if c < best.get(nxt, math.inf):
                best[nxt] = c
                previous[nxt] = node
                heapq.heappush(queue, (c, nxt))
    if goal not in best:
        raise ValueError(f"no route from {start} to {goal} in layout {layout.name}")
    route = [goal]
    while route[-1] != start:
        route.append(previous[route[-1]])
    return route[::-1]


def box_distance(rel: FloatArray, cos: FloatArray, sin: FloatArray, half: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Signed distance from points to rotated rectangles (negative inside) and the outward unit normal.

    rel: point minus box centre in the world frame, (..., 2); cos, sin of the box yaw and half extents
    (..., 2) broadcast against it. A point inside is pushed out through the nearest side.
    """
    lx = cos * rel[..., 0] + sin * rel[..., 1]
    ly = -sin * rel[..., 0] + cos * rel[..., 1]
    qx, qy = np.abs(lx) - half[..., 0], np.abs(ly) - half[..., 1]
    ox, oy = np.maximum(qx, 0.0), np.maximum(qy, 0.0)
    outside = np.hypot(ox, oy)
    distance = outside + np.minimum(np.maximum(qx, qy), 0.0)
    sx, sy = np.where(lx >= 0.0, 1.0, -1.0), np.where(ly >= 0.0, 1.0, -1.0)
    is_out = outside > 0.0
    safe = np.where(is_out, outside, 1.0)
    through_x = qx >= qy
    nx = np.where(is_out, sx * ox / safe, np.where(through_x, sx, 0.0))
    ny = np.where(is_out, sy * oy / safe, np.where(through_x, 0.0, sy))
    normal = np.stack((cos * nx - sin * ny, sin * nx + cos * ny), axis=-1)
    return distance, normal


@dataclass(frozen=True)
class _Boxes:
    centres: FloatArray  # (M, 2)
    half: FloatArray  # (M, 2)
    cos: FloatArray  # (M,)
    sin: FloatArray  # (M,)


def _obstacle_boxes(layout: Layout) -> _Boxes:
    """Shelves, stations and the four walls, as the plant builds them."""
    w, h = layout.floor_size_m
    t = layout.wall_thickness_m
    boxes: list[tuple[float, float, float, float, float]] = [
        (w / 2, -t / 2, w / 2 + t, t / 2, 0.0), (w / 2, h + t / 2, w / 2 + t, t / 2, 0.0),
        (-t / 2, h / 2, t / 2, h / 2, 0.0), (w + t / 2, h / 2, t / 2, h / 2, 0.0),
    ]
    footprints: list[Shelf | Station] = [*layout.shelves, *layout.stations]
    for item in footprints:
        (cx, cy), (sx, sy) = item.center_xy_m, item.size_xy_m
        boxes.append((cx, cy, sx / 2, sy / 2, item.yaw_rad))
    a = np.array(boxes, dtype=np.float64)
    return _Boxes(a[:, 0:2].copy(), a[:, 2:4].copy(), np.cos(a[:, 4]), np.sin(a[:, 4]))


class Crowd:
    """`count` pedestrians in a layout, stepped by the plant (or alone, for tests) every `step_period_s`."""

    def __init__(self, layout: Layout, rng: np.random.Generator, count: int,
                 params: SocialForceParams | None = None) -> None:
        if count < 0:
            raise ValueError(f"pedestrian count must be >= 0, got {count}")
        self.layout = layout
        self.rng = rng
        self.params = p = params or SocialForceParams()
        self.time_s = 0.0
        self.picks = pick_nodes(layout)
        self._boxes = _obstacle_boxes(layout)
        self._routes: dict[tuple[str, str], list[str]] = {}
        speeds = desired_speeds_m_s(rng, count, p)
        self.positions_m: FloatArray = np.zeros((count, 2))
        self.velocities_m_s: FloatArray = np.zeros((count, 2))
        self.approach_velocities_m_s: FloatArray = np.zeros((count, 2))
        self.desired_speeds_m_s: FloatArray = speeds
        self.pedestrians = [Pedestrian(self, i, f"pedestrian {i + 1}", float(speeds[i])) for i in range(count)]
        # Everybody starts dwelling at a pick location (shared ones: placed clear of each other), staggered.
        order = rng.permutation(len(self.picks))
        for ped in self.pedestrians:
            node = self.layout.nodes[self.picks[int(order[ped.index % len(order)])]]
            self.positions_m[ped.index] = self._free_spot((node.x_m, node.y_m), self.positions_m[:ped.index])
            ped.goal_node = node.node_id
            ped.dwell_until_s = float(rng.uniform(0.0, p.dwell_max_s))

    # -- public API ---------------------------------------------------------------------------------
    def make_room_for(self, vehicles: Sequence[Vehicle], margin_m: float = 0.3) -> None:
        """Moves anybody standing within `margin_m` of an AGV's footprint to a free spot nearby."""
        agvs = _vehicle_boxes(vehicles)
        if agvs is None:
            return
        for ped in self.pedestrians:
            i = ped.index
            others = np.delete(self.positions_m, i, axis=0)
            if _boxes_clearance_m(agvs[0], self.positions_m[i:i + 1])[0] < self.params.body_radius_m + margin_m:
                self.positions_m[i] = self._free_spot(ped.position_m, others, agvs[0], margin_m)
                self.velocities_m_s[i] = 0.0

    def place(self, pedestrian: Pedestrian, x_m: float, y_m: float, dwell_s: float = 0.0) -> None:
        """Puts a pedestrian at a point, standing, to dwell there before walking to a new pick location."""
        i = pedestrian.index
        self.positions_m[i] = (x_m, y_m)
        self.velocities_m_s[i] = 0.0
        pedestrian.mode = Mode.DWELLING
        pedestrian.route_m = []
        pedestrian.goal_node = None
        pedestrian.dwell_until_s = self.time_s + dwell_s

    def send_to(self, pedestrian: Pedestrian, goal_node: str) -> None:
        """Starts a pedestrian walking along the graph to a node (a pick location or any other)."""
        self._start_leg(pedestrian, goal_node)

    def step_into_path(self, agv: Vehicle, distance_ahead_m: float, pedestrian: Pedestrian | None = None,
                       lateral_offset_m: float | None = None) -> Pedestrian:
        """A distracted person walks across an AGV's path, `distance_ahead_m` in front of the vehicle.

        The pedestrian (the one nearest the crossing point unless given) is put `lateral_offset_m` to one
        side of the path (as if stepping out from behind a shelf) and walks straight across to the same
        distance on the other side, at its desired speed, blind to AGVs: no repulsion, only the rule that
        nobody walks through a vehicle. The default offset is what the person covers while the AGV, at its
        present speed, drives `distance_ahead_m`: both reach the crossing point together. On the far side
        it walks on to a pick location as usual. 'Ahead' is along the AGV's velocity, or its heading when
        it stands, counted from the footprint's leading edge. The side is the one with room (left first).
        Returns the pedestrian, now in Mode.CROSSING.
        """
        if not self.pedestrians:
            raise ValueError("the crowd has no pedestrian to step into the path")
        p = self.params
        vx, vy = agv.velocity_world
        speed = math.hypot(vx, vy)
        hx, hy = (vx / speed, vy / speed) if speed > 0.05 else (math.cos(agv.yaw_rad), math.sin(agv.yaw_rad))
        c, s, chassis = math.cos(agv.yaw_rad), math.sin(agv.yaw_rad), agv.spec.chassis
        edge_m = abs(c * hx + s * hy) * chassis.length_m / 2 + abs(c * hy - s * hx) * chassis.width_m / 2
        reach_m = distance_ahead_m + edge_m
        cx, cy = agv.x_m + hx * reach_m, agv.y_m + hy * reach_m
        if pedestrian is None:
            gaps = np.hypot(self.positions_m[:, 0] - cx, self.positions_m[:, 1] - cy)
            pedestrian = self.pedestrians[int(np.argmin(gaps))]
        if lateral_offset_m is None:
            lateral_offset_m = pedestrian.desired_speed_m_s * distance_ahead_m / max(speed, 0.1)
            lateral_offset_m = min(max(lateral_offset_m, p.crossing_offset_min_m), p.crossing_offset_max_m)
        lx, ly = -hy, hx  # the AGV's left
        start, end = self._crossing_ends((cx, cy), (lx, ly), lateral_offset_m)
        i = pedestrian.index
        self.positions_m[i] = start
        direction = np.array(end) - np.array(start)
        self.velocities_m_s[i] = direction / max(float(np.hypot(*direction)), 1e-9) * pedestrian.desired_speed_m_s
        pedestrian.mode = Mode.CROSSING
        pedestrian.route_m = [end]
        pedestrian.goal_node = None
        crossing_s = 2 * lateral_offset_m / pedestrian.desired_speed_m_s
        pedestrian.leg_deadline_s = self.time_s + 2 * crossing_s + p.leg_patience_s
        return pedestrian

    def step(self, dt_s: float, vehicles: Sequence[Vehicle] = ()) -> None:
        """Advances every pedestrian by dt_s, reacting to the AGVs as they are now."""
        if not self.pedestrians:
            self.time_s += dt_s
            return
        p = self.params
        self.time_s += dt_s
        direction, speed = self._plan()
        pos, vel = self.positions_m, self.velocities_m_s
        accel = (direction * speed[:, None] - vel) / p.relaxation_time_s
        accel += self._pedestrian_forces(direction)
        force, obstacle_clearance_m = self._obstacle_forces()
        accel += force
        agvs = _vehicle_boxes(vehicles)
        agv_clearance_m = np.full(len(pos), np.inf)
        if agvs is not None:
            force, agv_clearance_m = self._vehicle_forces(*agvs)
            blind = np.array([ped.ignores_agvs for ped in self.pedestrians])
            accel += np.where(blind[:, None], 0.0, force)
        start = pos.copy()
        vel += dt_s * accel
        norm = np.hypot(vel[:, 0], vel[:, 1])
        cap = p.max_speed_factor * self.desired_speeds_m_s
        vel *= np.where(norm > cap, cap / np.maximum(norm, 1e-12), 1.0)[:, None]
        pos += dt_s * vel
        self.approach_velocities_m_s[:] = vel
        self._separate_pedestrians()
        # Distances change no faster than positions: skip a keep-out that cannot find an overlap.
        if agvs is not None and self._may_overlap(agv_clearance_m, start):
            self._keep_out(agvs[0])
        if self._may_overlap(obstacle_clearance_m, start):
            self._keep_out(self._boxes)

    # -- plan: waypoints, dwelling, goals -----------------------------------------------------------
    def _plan(self) -> tuple[FloatArray, FloatArray]:
        """Unit direction to each pedestrian's next waypoint and the speed it wants (0 while dwelling)."""
        p = self.params
        n = len(self.pedestrians)
        direction = np.zeros((n, 2))
        speed = np.zeros(n)
        for ped in self.pedestrians:
            i = ped.index
            if ped.mode is Mode.DWELLING:
                if self.time_s < ped.dwell_until_s:
                    continue
                self._start_leg(ped, self._next_goal(ped.goal_node))
            x, y = self.positions_m[i]
            while len(ped.route_m) > 1 and math.hypot(ped.route_m[0][0] - x,
                                                      ped.route_m[0][1] - y) < p.waypoint_radius_m:
                ped.route_m.pop(0)
            gx, gy = ped.route_m[0]
            gap = math.hypot(gx - x, gy - y)
            last = len(ped.route_m) == 1
            if (last and gap < (p.waypoint_radius_m if ped.mode is Mode.CROSSING else p.goal_radius_m)) or (
                    self.time_s > ped.leg_deadline_s):
                self._arrive(ped)
                continue
            direction[i] = ((gx - x) / gap, (gy - y) / gap)
            ease = min(1.0, gap / p.arrival_slowdown_m) if last and ped.mode is Mode.WALKING else 1.0
            speed[i] = ped.desired_speed_m_s * ease
        return direction, speed

    def _arrive(self, ped: Pedestrian) -> None:
        p = self.params
        if ped.mode is Mode.CROSSING:  # back to normal: on to a pick location
            self._start_leg(ped, self._next_goal(None))
            return
        ped.mode = Mode.DWELLING
        ped.route_m = []
        ped.dwell_until_s = self.time_s + float(self.rng.uniform(p.dwell_min_s, p.dwell_max_s))

    def _next_goal(self, current: str | None) -> str:
        choices = [n for n in self.picks if n != current]
        return choices[int(self.rng.integers(len(choices)))]

    def _start_leg(self, ped: Pedestrian, goal: str) -> None:
        here = ped.position_m
        start = self._nearest_visible_node(here)
        key = (start, goal)
        if key not in self._routes:
            self._routes[key] = shortest_route(self.layout, start, goal)
        nodes = [self.layout.nodes[n] for n in self._routes[key]]
        route = [(n.x_m, n.y_m) for n in nodes]
        # Standing on the route's first lane already: walk on along it, not back to its first node.
        if len(route) > 1 and math.dist(here, route[1]) < math.dist(route[0], route[1]) and self._clear_line(
                here, route[1]):
            route.pop(0)
        ped.route_m = route
        ped.mode = Mode.WALKING
        ped.goal_node = goal
        length = math.hypot(ped.route_m[0][0] - here[0], ped.route_m[0][1] - here[1]) + sum(
            math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(ped.route_m, ped.route_m[1:], strict=False))
        ped.leg_deadline_s = self.time_s + 2 * length / ped.desired_speed_m_s + self.params.leg_patience_s

    def _nearest_visible_node(self, point: Point) -> str:
        """The closest node reachable in a straight line without brushing an obstacle (else the closest)."""
        ranked = sorted(self.layout.nodes.values(), key=lambda n: (math.hypot(n.x_m - point[0], n.y_m - point[1]),
                                                                   n.node_id))
        for node in ranked:
            if self._clear_line(point, (node.x_m, node.y_m)):
                return node.node_id
        return ranked[0].node_id

    def _clear_line(self, a: Point, b: Point) -> bool:
        samples = max(2, math.ceil(math.hypot(b[0] - a[0], b[1] - a[1]) / 0.1) + 1)
        t = np.linspace(0.0, 1.0, samples)[:, None]
        points = (1 - t) * np.array(a) + t * np.array(b)
        return bool(_boxes_clearance_m(self._boxes, points).min() >= self.params.body_radius_m)

    def _free_spot(self, around: Point, others: FloatArray, agvs: _Boxes | None = None,
                   agv_margin_m: float = 0.0) -> FloatArray:
        """`around`, or the first random point near it clear of obstacles, AGVs and the `others` (positions)."""
        r = self.params.body_radius_m
        candidate = np.array(around, dtype=np.float64)
        for attempt in range(200):
            if attempt:
                angle, reach = self.rng.uniform(0.0, 2 * math.pi), 0.6 + 0.02 * attempt
                candidate = np.array((around[0] + reach * math.cos(angle), around[1] + reach * math.sin(angle)))
            clear = _boxes_clearance_m(self._boxes, candidate[None])[0] >= r + 0.05
            apart = len(others) == 0 or np.hypot(*(others - candidate).T).min() >= 2 * r + 0.1
            free = agvs is None or _boxes_clearance_m(agvs, candidate[None])[0] >= r + agv_margin_m
            if clear and apart and free:
                break
        return candidate

    def _crossing_ends(self, centre: Point, left: Point, offset_m: float) -> tuple[Point, Point]:
        """Start and end of a crossing: a clear line across if there is one, else at least a clear way in."""
        candidates = [(side, shrink) for side in (1.0, -1.0) for shrink in (1.0, 0.75, 0.5)]
        ends = [((centre[0] + side * left[0] * offset_m * k, centre[1] + side * left[1] * offset_m * k),
                 (centre[0] - side * left[0] * offset_m * k, centre[1] - side * left[1] * offset_m * k))
                for side, k in candidates]
        for start, end in ends:
            if self._clear_line(start, end):
                return start, end
        for start, end in ends:
            if self._clear_line(start, centre):
                return start, end
        return ends[0]

    # -- forces -------------------------------------------------------------------------------------
    def _pedestrian_forces(self, direction: FloatArray) -> FloatArray:
        p = self.params
        n = len(self.pedestrians)
        if n < 2:
            return np.zeros((n, 2))
        pos, vel = self.positions_m, self.velocities_m_s
        diff = pos[:, None, :] - pos[None, :, :]  # (i, j): from j to i
        dist = np.hypot(diff[..., 0], diff[..., 1])
        np.fill_diagonal(dist, np.inf)
        unit = diff / np.maximum(dist, 1e-9)[..., None]
        # The separation expected at the time of closest approach (up to the anticipation horizon).
        closing = vel[:, None, :] - vel[None, :, :]
        closing2 = (closing**2).sum(axis=-1)
        t_closest = np.clip(-(diff * closing).sum(axis=-1) / np.maximum(closing2, 1e-12), 0.0,
                            p.pedestrian_anticipation_s)
        future = diff + t_closest[..., None] * closing
        future_dist = np.hypot(future[..., 0], future[..., 1])
        np.fill_diagonal(future_dist, np.inf)
        future_unit = future / np.maximum(future_dist, 1e-9)[..., None]
        magnitude = p.pedestrian_strength_m_s2 * np.exp(
            (2 * p.body_radius_m - np.maximum(future_dist, 0.0)) / p.pedestrian_range_m)
        cos_phi = -np.einsum("ik,ijk->ij", direction, unit)  # 1: j straight ahead of i's walking direction
        weight = p.field_of_view_weight + (1 - p.field_of_view_weight) * (1 + cos_phi) / 2
        force = (magnitude * weight)[..., None] * future_unit
        # Sideways share for someone ahead: away from the side j is on, to the right when exactly ahead.
        left = np.stack((-direction[:, 1], direction[:, 0]), axis=-1)  # (i, 2)
        j_on_left = np.einsum("ik,ijk->ij", left, -diff) >= 0.0
        away = np.where(j_on_left, -1.0, 1.0)
        side = p.passing_side_share * magnitude * np.maximum(cos_phi, 0.0) * away
        force += side[..., None] * left[:, None, :]
        return np.asarray(force.sum(axis=1))

    def _obstacle_forces(self) -> tuple[FloatArray, FloatArray]:
        """Repulsion of walls, shelves and stations, and each pedestrian's distance to the nearest one."""
        p, bx = self.params, self._boxes
        distance, normal = box_distance(self.positions_m[:, None, :] - bx.centres[None], bx.cos, bx.sin, bx.half)
        gap = np.maximum(distance - p.body_radius_m, -p.body_radius_m)
        magnitude = p.obstacle_strength_m_s2 * np.exp(-gap / p.obstacle_range_m)
        return np.asarray((magnitude[..., None] * normal).sum(axis=1)), np.asarray(distance.min(axis=1))

    def _vehicle_forces(self, agvs: _Boxes, velocity: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Repulsion of the AGVs where they will be, and each pedestrian's distance to the nearest one now."""
        p = self.params
        rel = self.positions_m[:, None, :] - agvs.centres[None]  # (P, V, 2)
        speed2 = (velocity**2).sum(axis=1)  # (V,)
        ahead = np.einsum("pvk,vk->pv", rel, velocity) / np.maximum(speed2, 1e-12)
        t_closest = np.clip(np.where(speed2 > 1e-6, ahead, 0.0), 0.0, p.agv_anticipation_s)
        rel_future = rel - t_closest[..., None] * velocity[None]
        both = np.stack((rel_future, rel), axis=1)  # (P, 2, V, 2): one call for the future and present footprints
        distance, normal = box_distance(both, agvs.cos, agvs.sin, agvs.half)
        gap = np.maximum(distance[:, 0] - p.body_radius_m, -p.body_radius_m)
        magnitude = p.agv_strength_m_s2 * np.exp(-gap / p.agv_range_m)
        return np.asarray((magnitude[..., None] * normal[:, 0]).sum(axis=1)), np.asarray(distance[:, 1].min(axis=1))

    def _may_overlap(self, clearance_before_m: FloatArray, start: FloatArray) -> bool:
        moved_m = np.hypot(*(self.positions_m - start).T)
        return bool((clearance_before_m - moved_m < self.params.body_radius_m).any())

    # -- admissible positions -----------------------------------------------------------------------
    def _separate_pedestrians(self) -> None:
        n = len(self.pedestrians)
        if n < 2:
            return
        pos = self.positions_m
        diff = pos[:, None, :] - pos[None, :, :]
        dist = np.hypot(diff[..., 0], diff[..., 1])
        np.fill_diagonal(dist, np.inf)
        overlap = np.maximum(2 * self.params.body_radius_m - dist, 0.0)
        if not overlap.any():
            return
        unit = diff / np.maximum(dist, 1e-9)[..., None]
        pos += (0.5 * overlap[..., None] * unit).sum(axis=1)

    def _keep_out(self, boxes: _Boxes) -> None:
        """Moves pedestrians out of boxes they overlap and takes away their velocity into them."""
        r = self.params.body_radius_m
        pos, vel = self.positions_m, self.velocities_m_s
        distance, normal = box_distance(pos[:, None, :] - boxes.centres[None], boxes.cos, boxes.sin, boxes.half)
        depth = np.maximum(r - distance, 0.0)  # (P, M)
        if not depth.any():
            return
        pos += (depth[..., None] * normal).sum(axis=1)
        into = np.minimum(np.einsum("pk,pmk->pm", vel, normal), 0.0) * (depth > 0.0)
        vel -= (into[..., None] * normal).sum(axis=1)


def _boxes_clearance_m(boxes: _Boxes, points: FloatArray) -> FloatArray:
    """Distance from each point (N, 2) to the nearest box."""
    distance, _ = box_distance(points[:, None, :] - boxes.centres[None], boxes.cos, boxes.sin, boxes.half)
    return np.asarray(distance.min(axis=1))


def _vehicle_boxes(vehicles: Sequence[Vehicle]) -> tuple[_Boxes, FloatArray] | None:
    """The AGVs' footprints and the world velocities (V, 2) people anticipate, or None without AGVs."""
    if not vehicles:
        return None
    rows = [(v.x_m, v.y_m, v.spec.chassis.length_m / 2, v.spec.chassis.width_m / 2, v.yaw_rad,
             *(v.velocity_world if v.anticipated_by_people else (0.0, 0.0))) for v in vehicles]
    a = np.array(rows, dtype=np.float64)
    return _Boxes(a[:, 0:2], a[:, 2:4], np.cos(a[:, 4]), np.sin(a[:, 4])), a[:, 5:7]
