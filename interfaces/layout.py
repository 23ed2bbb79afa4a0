"""Warehouse layout: the building the plant simulates and the navigation graph the fleet routes on.

One file describes both, so the graph can be checked against the geometry it lives in. World frame:
origin at the floor's south-west corner, x east, y north, metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from interfaces.config_loading import ConfigError, Fields, load_yaml_file


@dataclass(frozen=True)
class Shelf:
    shelf_id: str
    center_xy_m: tuple[float, float]
    size_xy_m: tuple[float, float]  # extent along the shelf's own x and y before rotation
    height_m: float
    yaw_rad: float

    def contains(self, x_m: float, y_m: float, margin_m: float = 0.0) -> bool:
        """Whether a point lies inside the footprint grown by `margin_m`."""
        c, s = math.cos(-self.yaw_rad), math.sin(-self.yaw_rad)
        dx, dy = x_m - self.center_xy_m[0], y_m - self.center_xy_m[1]
        lx, ly = c * dx - s * dy, s * dx + c * dy
        return abs(lx) <= self.size_xy_m[0] / 2 + margin_m and abs(ly) <= self.size_xy_m[1] / 2 + margin_m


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

    def edge_between(self, a: str, b: str) -> GraphEdge | None:
        for e in self.edges:
            if {e.node_a, e.node_b} == {a, b}:
                return e
        return None


def load_layout(path: Path) -> Layout:
    root = load_yaml_file(path)
    root.reject_unknown({"layout"})
    return layout_from_fields(root.mapping("layout"))


def layout_from_fields(f: Fields) -> Layout:
    f.reject_unknown({"name", "map_id", "floor", "walls", "shelves", "nodes", "edges", "node_clearance_m"})
    name = f.string("name")
    floor = f.mapping("floor")
    floor.reject_unknown({"size_m"})
    size = floor.point("size_m")
    if size[0] <= 0 or size[1] <= 0:
        raise floor.error("size_m", "two positive numbers", list(size))
    walls = f.mapping("walls", {})
    walls.reject_unknown({"thickness_m", "height_m"})
    clearance = f.number("node_clearance_m", 0.45, min_value=0.0)

    shelves: list[Shelf] = []
    seen: set[str] = set()
    for s in f.mappings("shelves", default=[]):
        s.reject_unknown({"id", "center", "size_m", "height_m", "yaw_deg"})
        sid = s.string("id")
        if sid in seen:
            raise s.error("id", "an id not used by another shelf", sid)
        seen.add(sid)
        sx, sy = s.point("size_m")
        if sx <= 0 or sy <= 0:
            raise s.error("size_m", "two positive numbers", [sx, sy])
        shelves.append(
            Shelf(sid, s.point("center"), (sx, sy), s.positive("height_m", 2.0), math.radians(s.number("yaw_deg", 0.0)))
        )

    nodes: dict[str, GraphNode] = {}
    for n in f.mappings("nodes", min_items=2):
        n.reject_unknown({"id", "position", "theta_deg", "description"})
        nid = n.string("id")
        if nid in nodes:
            raise n.error("id", "an id not used by another node", nid)
        x, y = n.point("position")
        if not (0.0 < x < size[0] and 0.0 < y < size[1]):
            raise n.error("position", f"a point inside the floor (0..{size[0]}, 0..{size[1]})", [x, y])
        for shelf in shelves:
            if shelf.contains(x, y, clearance):
                raise n.error("position", f"a point at least {clearance} m clear of shelf {shelf.shelf_id}", [x, y])
        nodes[nid] = GraphNode(nid, x, y, math.radians(n.number("theta_deg", 0.0)), n.string("description", nid))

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
        edges.append(GraphEdge(f"{a}-{b}", a, b, math.hypot(nb.x_m - na.x_m, nb.y_m - na.y_m)))

    layout = Layout(
        name=name,
        map_id=f.string("map_id", name),
        floor_size_m=size,
        wall_thickness_m=walls.positive("thickness_m", 0.2),
        wall_height_m=walls.positive("height_m", 1.0),
        shelves=tuple(shelves),
        nodes=nodes,
        edges=tuple(edges),
        source=f.source,
    )
    _check_connected(layout)
    return layout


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
