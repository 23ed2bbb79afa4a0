"""Warehouse layout: the building the plant simulates and the navigation graph the fleet routes on.

One file describes both, so the graph can be checked against the geometry it lives in. World frame:
origin at the floor's south-west corner, x east, y north, metres.

    layout:
      name: warehouse_a
      floor: {size_m: [20.0, 20.0]}
      walls: {thickness_m: 1.0, height_m: 1.0}    # outside the floor: all of the floor is usable
      node_clearance_m: 0.45                      # nodes and whole lanes keep this clear of obstacles
      shelves:
        - {id: S1, center: [3.0, 7.2], size_m: [3.0, 0.8], height_m: 2.5, yaw_deg: 0}
      stations:                                   # fixed obstacles that are not shelves (conveyors)
        - {id: C1, center: [5.0, 5.0], size_m: [2.0, 1.0], height_m: 1.0}
      friction_zones:                             # floor patches with their own roller-floor mu
        - {id: wet1, min: [9.0, 6.5], max: [11.0, 8.0], friction_coefficient: 0.15}
      nodes:
        - {id: P1, position: [8.0, 1.5], theta_deg: 0, description: parking 1}
        - {id: A1, position: [3.0, 8.6], marker_id: 101}
        - {id: X1, position: [5.5, 8.6], marker: false}
      edges:
        - {from: P1, to: A1}

Floor markers (Kiva-style 2-D codes the vehicle reads under itself): every graph node carries one by
default, oriented with the node's theta, whose id is the node's 1-based position in the file. A node
may give its own `marker_id` (an integer 1..65535: the CAN frame that reports a reading carries 16
bits) or `marker: false` for a node without a code. Ids are unique in a layout, defaults included.

Friction zones are axis-aligned rectangles lying on the floor; a coefficient in (0, 2] replaces the
vehicle's own roller-floor coefficient there (where zones overlap the plant uses the last one listed).

Lanes: every edge is a straight lane the vehicle's centre drives along. Nodes and the whole length of
every lane keep `node_clearance_m` (0.45 m by default: half the MX-1's 0.6 m width plus a margin) from
every shelf and station; a lane that passes through or too close to one is refused at load time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from interfaces.config_loading import ConfigError, Fields, load_yaml_file

MAX_MARKER_ID = 0xFFFF  # the marker reading's CAN frame carries the id in 16 bits
MAX_FRICTION_COEFFICIENT = 2.0


class _Footprint:
    """A rotated rectangle standing on the floor (shelves and stations share its geometry)."""

    center_xy_m: tuple[float, float]
    size_xy_m: tuple[float, float]  # extent along its own x and y before rotation
    yaw_rad: float

    def contains(self, x_m: float, y_m: float, margin_m: float = 0.0) -> bool:
        """Whether a point lies inside the footprint grown by `margin_m`."""
        return _box_contains(self.center_xy_m, self.size_xy_m, self.yaw_rad, x_m, y_m, margin_m)

    def distance_to_segment_m(self, a: tuple[float, float], b: tuple[float, float]) -> float:
        """Shortest distance from the footprint to the segment a-b (0 where they touch or cross)."""
        return _box_segment_distance_m(self.center_xy_m, self.size_xy_m, self.yaw_rad, a, b)


@dataclass(frozen=True)
class Shelf(_Footprint):
    shelf_id: str
    center_xy_m: tuple[float, float]
    size_xy_m: tuple[float, float]  # extent along the shelf's own x and y before rotation
    height_m: float
    yaw_rad: float


@dataclass(frozen=True)
class Station(_Footprint):
    """A fixed obstacle that is not a shelf, e.g. a conveyor station of a cross-dock."""

    station_id: str
    center_xy_m: tuple[float, float]
    size_xy_m: tuple[float, float]  # extent along the station's own x and y before rotation
    height_m: float
    yaw_rad: float


@dataclass(frozen=True)
class FloorMarker:
    """A Kiva-style 2-D code stuck on the floor at a graph node."""

    marker_id: int
    x_m: float
    y_m: float
    yaw_rad: float  # orientation of the code on the floor (the node's theta)
    node_id: str


@dataclass(frozen=True)
class FrictionZone:
    """An axis-aligned floor patch with its own roller-floor friction coefficient (a wet patch)."""

    zone_id: str
    x_min_m: float
    y_min_m: float
    x_max_m: float
    y_max_m: float
    friction_coefficient: float

    def contains(self, x_m: float, y_m: float) -> bool:
        """Whether a point lies on the patch, its border included."""
        return self.x_min_m <= x_m <= self.x_max_m and self.y_min_m <= y_m <= self.y_max_m


@dataclass(frozen=True)
class GraphNode:
    node_id: str
    x_m: float
    y_m: float
    theta_rad: float  # the heading a vehicle holds at this node
    description: str


@dataclass(frozen=True)
class GraphEdge:
    """A lane between two nodes; driveable both ways. `edge_id` names the lane in VDA 5050 orders."""

    edge_id: str
    node_a: str
    node_b: str
    length_m: float


@dataclass(frozen=True)
class Layout:
    name: str
    map_id: str
    floor_size_m: tuple[float, float]
    wall_thickness_m: float
    wall_height_m: float
    shelves: tuple[Shelf, ...]
    nodes: dict[str, GraphNode]
    edges: tuple[GraphEdge, ...]
    source: str
    markers: tuple[FloorMarker, ...] = ()
    friction_zones: tuple[FrictionZone, ...] = ()
    stations: tuple[Station, ...] = ()

    def edge_between(self, a: str, b: str) -> GraphEdge | None:
        for e in self.edges:
            if {e.node_a, e.node_b} == {a, b}:
                return e
        return None

    @cached_property
    def _markers_by_id(self) -> dict[int, FloorMarker]:
        return {m.marker_id: m for m in self.markers}

    def marker_by_id(self, marker_id: int) -> FloorMarker | None:
        return self._markers_by_id.get(marker_id)


def load_layout(path: Path) -> Layout:
    root = load_yaml_file(path)
    root.reject_unknown({"layout"})
    return layout_from_fields(root.mapping("layout"))


def layout_from_fields(f: Fields) -> Layout:
    f.reject_unknown({"name", "map_id", "floor", "walls", "shelves", "stations", "friction_zones", "nodes", "edges",
                      "node_clearance_m"})
    name = f.string("name")
    floor = f.mapping("floor")
    floor.reject_unknown({"size_m"})
    size = floor.point("size_m")
    if size[0] <= 0 or size[1] <= 0:
        raise floor.error("size_m", "two positive numbers", list(size))
    walls = f.mapping("walls", {})
    walls.reject_unknown({"thickness_m", "height_m"})
    clearance = f.number("node_clearance_m", 0.45, min_value=0.0)

    shelves = tuple(Shelf(*box) for box in _boxes(f, "shelves", "shelf", 2.0))
    stations = tuple(Station(*box) for box in _boxes(f, "stations", "station", 1.0))
    obstacles: list[tuple[str, Shelf | Station]] = [(f"shelf {s.shelf_id}", s) for s in shelves]
    obstacles += [(f"station {s.station_id}", s) for s in stations]

    nodes: dict[str, GraphNode] = {}
    node_fields: list[Fields] = []
    for n in f.mappings("nodes", min_items=2):
        n.reject_unknown({"id", "position", "theta_deg", "description", "marker_id", "marker"})
        nid = n.string("id")
        if nid in nodes:
            raise n.error("id", "an id not used by another node", nid)
        x, y = n.point("position")
        if not (0.0 < x < size[0] and 0.0 < y < size[1]):
            raise n.error("position", f"a point inside the floor (0..{size[0]}, 0..{size[1]})", [x, y])
        for what, box in obstacles:
            if box.contains(x, y, clearance):
                raise n.error("position", f"a point at least {clearance} m clear of {what}", [x, y])
        nodes[nid] = GraphNode(nid, x, y, math.radians(n.number("theta_deg", 0.0)), n.string("description", nid))
        node_fields.append(n)

    edges: list[GraphEdge] = []
    lanes: set[frozenset[str]] = set()
    for e in f.mappings("edges", min_items=1):
        e.reject_unknown({"from", "to"})
        a, b = e.string("from"), e.string("to")
        for key, nid in (("from", a), ("to", b)):
            if nid not in nodes:
                raise e.error(key, f"a node id declared under nodes ({len(nodes)} declared)", nid)
        if a == b:
            raise e.error("to", "a node other than 'from'", b)
        lane = frozenset((a, b))
        if lane in lanes:
            raise e.error("to", f"a lane not declared before ({a} - {b} is a duplicate)", b)
        lanes.add(lane)
        na, nb = nodes[a], nodes[b]
        _check_lane_clearance(e, f"{a}-{b}", (na.x_m, na.y_m), (nb.x_m, nb.y_m), obstacles, clearance)
        edges.append(GraphEdge(f"{a}-{b}", a, b, math.hypot(nb.x_m - na.x_m, nb.y_m - na.y_m)))

    layout = Layout(
        name=name,
        map_id=f.string("map_id", name),
        floor_size_m=size,
        wall_thickness_m=walls.positive("thickness_m", 0.2),
        wall_height_m=walls.positive("height_m", 1.0),
        shelves=shelves,
        nodes=nodes,
        edges=tuple(edges),
        source=f.source,
        markers=_markers(node_fields, list(nodes.values())),
        friction_zones=_friction_zones(f, size),
        stations=stations,
    )
    _check_connected(layout)
    return layout


_Box = tuple[str, tuple[float, float], tuple[float, float], float, float]  # id, centre, size, height, yaw


def _boxes(f: Fields, key: str, what: str, default_height_m: float) -> list[_Box]:
    """The rectangular obstacles listed under `key` (shelves, stations), ids unique within the list."""
    boxes: list[_Box] = []
    for s in f.mappings(key, default=[]):
        s.reject_unknown({"id", "center", "size_m", "height_m", "yaw_deg"})
        sid = s.string("id")
        if any(b[0] == sid for b in boxes):
            raise s.error("id", f"an id not used by another {what}", sid)
        sx, sy = s.point("size_m")
        if sx <= 0 or sy <= 0:
            raise s.error("size_m", "two positive numbers", [sx, sy])
        height = s.positive("height_m", default_height_m)
        boxes.append((sid, s.point("center"), (sx, sy), height, math.radians(s.number("yaw_deg", 0.0))))
    return boxes


def _markers(node_fields: list[Fields], nodes: list[GraphNode]) -> tuple[FloorMarker, ...]:
    """One marker per node unless the node opts out; ids default to the node's 1-based file position."""
    markers: list[FloorMarker] = []
    owner: dict[int, str] = {}
    for position, (n, node) in enumerate(zip(node_fields, nodes, strict=True), start=1):
        if not n.boolean("marker", True):
            if n.has("marker_id"):
                raise n.error("marker_id", "must be left out on a node with marker: false")
            continue
        key = "marker_id"
        if n.has(key):
            marker_id = n.integer(key, min_value=1, max_value=MAX_MARKER_ID)
        else:
            marker_id = position
            if marker_id > MAX_MARKER_ID:
                raise n.error(key, f"an explicit marker id: the default (the node's position) exceeds {MAX_MARKER_ID}",
                              marker_id)
        if marker_id in owner:
            how = "" if n.has(key) else " (its default, the node's position in the file; give a marker_id)"
            raise n.error(key, f"a marker id not used by node {owner[marker_id]}{how}", marker_id)
        owner[marker_id] = node.node_id
        markers.append(FloorMarker(marker_id, node.x_m, node.y_m, node.theta_rad, node.node_id))
    return tuple(markers)


def _friction_zones(f: Fields, floor_size_m: tuple[float, float]) -> tuple[FrictionZone, ...]:
    zones: list[FrictionZone] = []
    for z in f.mappings("friction_zones", default=[]):
        z.reject_unknown({"id", "min", "max", "friction_coefficient"})
        zid = z.string("id")
        if any(other.zone_id == zid for other in zones):
            raise z.error("id", "an id not used by another friction zone", zid)
        x0, y0 = z.point("min")
        x1, y1 = z.point("max")
        w, h = floor_size_m
        if not (0.0 <= x0 <= w and 0.0 <= y0 <= h):
            raise z.error("min", f"a corner on the floor (0..{w}, 0..{h})", [x0, y0])
        if not (x0 < x1 <= w and y0 < y1 <= h):
            raise z.error("max", f"a corner on the floor (..{w}, ..{h}) north-east of min {[x0, y0]}", [x1, y1])
        mu = z.number("friction_coefficient", min_value=0.0, exclusive_min=True, max_value=MAX_FRICTION_COEFFICIENT)
        zones.append(FrictionZone(zid, x0, y0, x1, y1, mu))
    return tuple(zones)


def _check_lane_clearance(e: Fields, edge_id: str, a: tuple[float, float], b: tuple[float, float],
                          obstacles: list[tuple[str, Shelf | Station]], clearance_m: float) -> None:
    """Clearance at both nodes does not make a lane drivable: it may still cut across a shelf between them."""
    for what, box in obstacles:
        d = box.distance_to_segment_m(a, b)
        if d == 0.0:
            raise ConfigError(e.source, e.path, f"a lane clear of shelves and stations: edge {edge_id} passes "
                                                f"through or touches {what}")
        if d < clearance_m:
            raise ConfigError(e.source, e.path, f"a lane at least {clearance_m} m clear of shelves and stations "
                                                f"along its length: edge {edge_id} passes {d:.3f} m from {what}")


def _to_box_frame(center: tuple[float, float], yaw_rad: float, x_m: float, y_m: float) -> tuple[float, float]:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    dx, dy = x_m - center[0], y_m - center[1]
    return c * dx + s * dy, -s * dx + c * dy


def _box_contains(center: tuple[float, float], size: tuple[float, float], yaw_rad: float, x_m: float, y_m: float,
                  margin_m: float) -> bool:
    lx, ly = _to_box_frame(center, yaw_rad, x_m, y_m)
    return abs(lx) <= size[0] / 2 + margin_m and abs(ly) <= size[1] / 2 + margin_m


def _box_segment_distance_m(center: tuple[float, float], size: tuple[float, float], yaw_rad: float,
                            a: tuple[float, float], b: tuple[float, float]) -> float:
    """Distance between a rotated rectangle and a segment: 0 if they meet, else the least of the
    endpoint-to-rectangle and corner-to-segment distances (exact for a convex polygon and a segment)."""
    hx, hy = size[0] / 2, size[1] / 2
    ax, ay = _to_box_frame(center, yaw_rad, *a)
    bx, by = _to_box_frame(center, yaw_rad, *b)
    if _segment_meets_box(ax, ay, bx, by, hx, hy):
        return 0.0

    def to_box(px: float, py: float) -> float:
        return math.hypot(max(abs(px) - hx, 0.0), max(abs(py) - hy, 0.0))

    def to_segment(px: float, py: float) -> float:
        dx, dy = bx - ax, by - ay
        length2 = dx * dx + dy * dy
        t = 0.0 if length2 == 0.0 else min(max(((px - ax) * dx + (py - ay) * dy) / length2, 0.0), 1.0)
        return math.hypot(px - (ax + t * dx), py - (ay + t * dy))

    corners = ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))
    return min(to_box(ax, ay), to_box(bx, by), *(to_segment(cx, cy) for cx, cy in corners))


def _segment_meets_box(ax: float, ay: float, bx: float, by: float, hx: float, hy: float) -> bool:
    """Slab clipping of the segment against the centred box |x| <= hx, |y| <= hy."""
    t0, t1 = 0.0, 1.0
    for p, d, h in ((ax, bx - ax, hx), (ay, by - ay, hy)):
        if d == 0.0:
            if abs(p) > h:
                return False
            continue
        ta, tb = (-h - p) / d, (h - p) / d
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
        if t0 > t1:
            return False
    return True


def _check_connected(layout: Layout) -> None:
    """A graph in two pieces strands vehicles; refuse it at load time."""
    adjacency: dict[str, set[str]] = {n: set() for n in layout.nodes}
    for e in layout.edges:
        adjacency[e.node_a].add(e.node_b)
        adjacency[e.node_b].add(e.node_a)
    start = next(iter(layout.nodes))
    seen = {start}
    stack = [start]
    while stack:
        for nxt in adjacency[stack.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                stack.append(nxt)
    missing = sorted(set(layout.nodes) - seen)
    if missing:
        raise ConfigError(layout.source, "layout.edges", f"a connected graph; unreachable from {start}: {missing}")
