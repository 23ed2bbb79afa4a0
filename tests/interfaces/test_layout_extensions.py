"""Layout extensions: floor markers, friction zones, stations, the lane clearance check, and the four
warehouse layouts A-D as the warehouse-navigation description gives them."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import pytest

from hil.scenario import LAYOUTS_DIR
from interfaces.config_loading import ConfigError
from interfaces.layout import Layout, Shelf, load_layout
from interfaces.vehicle import load_vehicle

LAYOUT = """\
layout:
  name: t
  floor: {size_m: [12, 8]}
  shelves:
    - {id: S1, center: [6, 4], size_m: [2, 0.8]}
  stations:
    - {id: C1, center: [10, 6.5], size_m: [1.0, 0.6], height_m: 1.2}
  friction_zones:
    - {id: wet, min: [2, 1], max: [4, 3], friction_coefficient: 0.15}
  nodes:
    - {id: a, position: [1, 1]}
    - {id: b, position: [11, 1], theta_deg: 90}
    - {id: c, position: [11, 5]}
    - {id: d, position: [1, 7]}
  edges:
    - {from: a, to: b}
    - {from: b, to: c}
    - {from: a, to: d}
"""


def _load(tmp_path: Path, text: str = LAYOUT) -> Layout:
    path = tmp_path / "l.yaml"
    path.write_text(text)
    return load_layout(path)


def _error(tmp_path: Path, old: str, new: str) -> str:
    assert old in LAYOUT, old
    with pytest.raises(ConfigError) as err:
        _load(tmp_path, LAYOUT.replace(old, new))
    return str(err.value)


# -- markers ---------------------------------------------------------------------------------------
def test_every_node_carries_a_marker_numbered_by_its_position(tmp_path: Path) -> None:
    layout = _load(tmp_path)
    assert [(m.marker_id, m.node_id) for m in layout.markers] == [(1, "a"), (2, "b"), (3, "c"), (4, "d")]
    b = layout.marker_by_id(2)
    assert b is not None and (b.x_m, b.y_m) == (11.0, 1.0) and b.yaw_rad == pytest.approx(math.pi / 2)
    assert layout.marker_by_id(5) is None


def test_a_node_may_give_its_marker_id_or_have_none(tmp_path: Path) -> None:
    text = LAYOUT.replace("{id: b, position: [11, 1], theta_deg: 90}",
                          "{id: b, position: [11, 1], theta_deg: 90, marker_id: 65535}")
    text = text.replace("{id: c, position: [11, 5]}", "{id: c, position: [11, 5], marker: false}")
    layout = _load(tmp_path, text)
    # the positional default counts every node, with or without a marker
    assert [(m.marker_id, m.node_id) for m in layout.markers] == [(1, "a"), (65535, "b"), (4, "d")]
    marker = layout.marker_by_id(65535)
    assert marker is not None and marker.node_id == "b"


@pytest.mark.parametrize(
    ("old", "new", "field", "expected"),
    [
        ("{id: d, position: [1, 7]}", "{id: d, position: [1, 7], marker_id: 2}", "layout.nodes[3].marker_id",
         "a marker id not used by node b"),
        ("{id: a, position: [1, 1]}", "{id: a, position: [1, 1], marker_id: 3}", "layout.nodes[2].marker_id",
         "its default, the node's position in the file"),
        ("{id: a, position: [1, 1]}", "{id: a, position: [1, 1], marker_id: 0}", "layout.nodes[0].marker_id",
         "an integer >= 1"),
        ("{id: a, position: [1, 1]}", "{id: a, position: [1, 1], marker_id: 65536}", "layout.nodes[0].marker_id",
         "an integer <= 65535"),
        ("{id: a, position: [1, 1]}", "{id: a, position: [1, 1], marker_id: A7}", "layout.nodes[0].marker_id",
         "an integer"),
        ("{id: a, position: [1, 1]}", "{id: a, position: [1, 1], marker: false, marker_id: 9}",
         "layout.nodes[0].marker_id", "must be left out on a node with marker: false"),
        ("{id: a, position: [1, 1]}", "{id: a, position: [1, 1], marker: 1}", "layout.nodes[0].marker",
         "true or false"),
    ],
)
def test_bad_markers(tmp_path: Path, old: str, new: str, field: str, expected: str) -> None:
    message = _error(tmp_path, old, new)
    assert message.startswith(f"{tmp_path / 'l.yaml'}: field '{field}'"), message
    assert expected in message


# -- friction zones --------------------------------------------------------------------------------
def test_friction_zones_load_and_contain_their_border(tmp_path: Path) -> None:
    (zone,) = _load(tmp_path).friction_zones
    assert (zone.zone_id, zone.friction_coefficient) == ("wet", 0.15)
    assert (zone.x_min_m, zone.y_min_m, zone.x_max_m, zone.y_max_m) == (2.0, 1.0, 4.0, 3.0)
    assert zone.contains(2.0, 1.0) and zone.contains(3.0, 2.0) and zone.contains(4.0, 3.0)
    assert not zone.contains(4.01, 2.0) and not zone.contains(3.0, 0.99)


@pytest.mark.parametrize(
    ("new", "field", "expected"),
    [
        ("min: [-1, 1], max: [4, 3], friction_coefficient: 0.15", "layout.friction_zones[0].min", "on the floor"),
        ("min: [2, 1], max: [13, 3], friction_coefficient: 0.15", "layout.friction_zones[0].max", "on the floor"),
        ("min: [2, 1], max: [4, 9], friction_coefficient: 0.15", "layout.friction_zones[0].max", "on the floor"),
        ("min: [4, 1], max: [2, 3], friction_coefficient: 0.15", "layout.friction_zones[0].max", "north-east of min"),
        ("min: [2, 1], max: [4, 3], friction_coefficient: 0", "layout.friction_zones[0].friction_coefficient",
         "a number > 0.0"),
        ("min: [2, 1], max: [4, 3], friction_coefficient: -0.2", "layout.friction_zones[0].friction_coefficient",
         "a number > 0.0"),
        ("min: [2, 1], max: [4, 3], friction_coefficient: 2.5", "layout.friction_zones[0].friction_coefficient",
         "a number <= 2.0"),
        ("min: [2, 1], max: [4, 3]", "layout.friction_zones[0].friction_coefficient", "required"),
        ("min: [2, 1], max: [4, 3], mu: 0.1", "layout.friction_zones[0].mu", "one of the known fields"),
    ],
)
def test_bad_friction_zones(tmp_path: Path, new: str, field: str, expected: str) -> None:
    message = _error(tmp_path, "min: [2, 1], max: [4, 3], friction_coefficient: 0.15", new)
    assert message.startswith(f"{tmp_path / 'l.yaml'}: field '{field}'"), message
    assert expected in message


def test_zone_ids_are_unique(tmp_path: Path) -> None:
    zone = "    - {id: wet, min: [2, 1], max: [4, 3], friction_coefficient: 0.15}\n"
    message = _error(tmp_path, zone, zone * 2)
    assert "field 'layout.friction_zones[1].id'" in message and "not used by another friction zone" in message


# -- stations and lane clearance -------------------------------------------------------------------
def test_stations_load_like_shelves(tmp_path: Path) -> None:
    (station,) = _load(tmp_path).stations
    assert station.station_id == "C1" and station.center_xy_m == (10.0, 6.5)
    assert station.size_xy_m == (1.0, 0.6) and station.height_m == 1.2 and station.yaw_rad == 0.0
    assert station.contains(10.4, 6.7) and not station.contains(10.6, 6.5)


@pytest.mark.parametrize(
    ("old", "new", "field", "expected"),
    [
        ("{id: c, position: [11, 5]}", "{id: c, position: [10, 5.9]}", "layout.nodes[2].position",
         "clear of station C1"),
        ("{id: C1, center: [10, 6.5], size_m: [1.0, 0.6], height_m: 1.2}",
         "{id: C1, center: [10, 6.5], size_m: [0, 0.6]}", "layout.stations[0].size_m", "two positive numbers"),
        ("    - {id: C1, center: [10, 6.5], size_m: [1.0, 0.6], height_m: 1.2}\n",
         "    - {id: C1, center: [10, 6.5], size_m: [1.0, 0.6], height_m: 1.2}\n"
         "    - {id: C1, center: [10, 2.5], size_m: [1.0, 0.6]}\n", "layout.stations[1].id",
         "not used by another station"),
    ],
)
def test_bad_stations(tmp_path: Path, old: str, new: str, field: str, expected: str) -> None:
    message = _error(tmp_path, old, new)
    assert message.startswith(f"{tmp_path / 'l.yaml'}: field '{field}'"), message
    assert expected in message


def _with(nodes: str, edges: str) -> str:
    """LAYOUT with more nodes and lanes after its own."""
    text = LAYOUT.replace("    - {id: d, position: [1, 7]}\n", "    - {id: d, position: [1, 7]}\n" + nodes)
    return text.replace("    - {from: a, to: d}\n", "    - {from: a, to: d}\n" + edges)


@pytest.mark.parametrize(
    ("nodes", "edge", "expected"),
    [
        ("", "{from: d, to: b}", "edge d-b passes through or touches shelf S1"),  # (1, 7) -> (11, 1) across S1
        ("    - {id: e, position: [3, 4]}\n    - {id: f, position: [9, 4]}\n", "{from: e, to: f}",
         "edge e-f passes through or touches shelf S1"),  # along the shelf's long axis
        ("    - {id: e, position: [10, 7.6]}\n    - {id: f, position: [10, 5.2]}\n", "{from: e, to: f}",
         "edge e-f passes through or touches station C1"),
    ],
)
def test_a_lane_through_an_obstacle_is_refused_naming_the_edge(tmp_path: Path, nodes: str, edge: str,
                                                               expected: str) -> None:
    with pytest.raises(ConfigError) as err:
        _load(tmp_path, _with(nodes, f"    - {edge}\n"))
    message = str(err.value)
    assert message.startswith(f"{tmp_path / 'l.yaml'}: field 'layout.edges[3]'"), message
    assert expected in message


def test_a_lane_grazing_an_obstacle_is_refused_with_its_distance(tmp_path: Path) -> None:
    # Both nodes are well clear of S1 (x 5..7, y 3.6..4.4), but the lane between them passes 0.2 m south of it.
    text = _with("    - {id: e, position: [3, 3.4]}\n    - {id: f, position: [9, 3.4]}\n",
                 "    - {from: a, to: e}\n    - {from: e, to: f}\n    - {from: f, to: c}\n")
    with pytest.raises(ConfigError) as err:
        _load(tmp_path, text)
    message = str(err.value)
    assert message.startswith(f"{tmp_path / 'l.yaml'}: field 'layout.edges[4]'"), message
    assert "at least 0.45 m clear" in message and "edge e-f passes 0.200 m from shelf S1" in message
    # past a station (C1: x 9.5..10.5, y 6.2..6.8), 0.3 m north of it, both nodes clear
    text = _with("    - {id: e, position: [8.5, 7.1]}\n    - {id: f, position: [11.5, 7.1]}\n",
                 "    - {from: d, to: e}\n    - {from: e, to: f}\n    - {from: f, to: c}\n")
    with pytest.raises(ConfigError, match=r"edges\[4\].*edge e-f passes 0\.300 m from station C1"):
        _load(tmp_path, text)
    # the clearance is the layout's node_clearance_m: at 0.15 m the first lane is fine
    relaxed = _with("    - {id: e, position: [3, 3.4]}\n    - {id: f, position: [9, 3.4]}\n",
                    "    - {from: a, to: e}\n    - {from: e, to: f}\n    - {from: f, to: c}\n")
    relaxed = relaxed.replace("  name: t\n", "  name: t\n  node_clearance_m: 0.15\n")
    assert _load(tmp_path, relaxed).edge_between("e", "f") is not None


def test_segment_distance_to_a_turned_footprint() -> None:
    shelf = Shelf("S", (0.0, 0.0), (2.0, 1.0), 1.0, math.radians(90))  # 1 m along x, 2 m along y
    assert shelf.distance_to_segment_m((-3.0, 0.0), (3.0, 0.0)) == 0.0  # straight through
    assert shelf.distance_to_segment_m((1.0, -5.0), (1.0, 5.0)) == pytest.approx(0.5)  # alongside
    assert shelf.distance_to_segment_m((2.0, 2.0), (3.0, 3.0)) == pytest.approx(math.hypot(1.5, 1.0))  # corner
    assert shelf.distance_to_segment_m((0.0, 1.4), (1.0, 0.4)) == 0.0  # cuts one corner, both ends outside
    assert shelf.distance_to_segment_m((0.0, 1.6), (1.0, 0.6)) == pytest.approx(0.1 / math.sqrt(2))  # misses it
    assert shelf.distance_to_segment_m((0.0, 0.0), (0.1, 0.0)) == 0.0  # inside


# -- warehouses A-D --------------------------------------------------------------------------------
def _warehouse(letter: str) -> Layout:
    return load_layout(LAYOUTS_DIR / f"warehouse_{letter}.yaml")


def _rows(shelves: tuple[Shelf, ...], axis: int) -> list[list[Shelf]]:
    """Shelves grouped by their centre's coordinate across the rows."""
    rows: dict[float, list[Shelf]] = {}
    for s in shelves:
        rows.setdefault(round(s.center_xy_m[axis], 3), []).append(s)
    return [rows[k] for k in sorted(rows)]


def _check_aisle_rows(layout: Layout, depth_m: float, aisle_m: float) -> None:
    assert len(layout.shelves) == 6
    for s in layout.shelves:
        assert s.size_xy_m == (3.0, depth_m) and s.height_m == 2.5 and s.yaw_rad == 0.0
    rows = _rows(layout.shelves, 1)
    assert [len(r) for r in rows] == [2, 2, 2]
    for south, north in itertools.pairwise(rows):
        gap = (north[0].center_xy_m[1] - depth_m / 2) - (south[0].center_xy_m[1] + depth_m / 2)
        assert gap == pytest.approx(aisle_m)  # measured between the shelf faces
    ends = sorted(x for s in layout.shelves for x in (s.center_xy_m[0] - 1.5, s.center_xy_m[0] + 1.5))
    assert ends[0] == pytest.approx(1.5) and ends[-1] == pytest.approx(layout.floor_size_m[0] - 1.5)  # end of row


def _goals_and_parking(layout: Layout) -> tuple[list[str], list[str]]:
    goals = [n.node_id for n in layout.nodes.values() if n.description.startswith("goal ")]
    parking = [n.node_id for n in layout.nodes.values() if n.description.startswith("parking")]
    return goals, parking


@pytest.mark.parametrize("letter", ["a", "b", "c", "d"])
def test_every_warehouse_has_the_floor_goals_parking_and_markers(letter: str) -> None:
    layout = _warehouse(letter)
    assert layout.floor_size_m == (20.0, 20.0) and layout.wall_thickness_m == 1.0
    goals, parking = _goals_and_parking(layout)
    assert len(parking) >= 3
    if letter != "d":
        assert len(goals) == 5
    assert [m.marker_id for m in layout.markers] == list(range(1, len(layout.nodes) + 1))
    assert {m.node_id for m in layout.markers} == set(layout.nodes)


def test_warehouse_a_has_three_rows_of_two_with_2_m_aisles_and_a_wet_patch() -> None:
    layout = _warehouse("a")
    _check_aisle_rows(layout, 0.8, 2.0)
    assert layout.stations == ()
    assert [(z.zone_id, z.friction_coefficient) for z in layout.friction_zones] == [("wet1", 0.15), ("wet2", 0.15)]
    c0, st = layout.nodes["C0"], layout.nodes["ST"]
    wet1 = layout.friction_zones[0]
    assert wet1.contains(c0.x_m, (c0.y_m + st.y_m) / 2)  # across the central lane to the staging area


def test_warehouse_b_has_2_5_m_aisles_and_0_6_m_shelves() -> None:
    _check_aisle_rows(_warehouse("b"), 0.6, 2.5)


def test_warehouse_c_turns_the_shelves_to_45_degrees() -> None:
    layout = _warehouse("c")
    assert len(layout.shelves) == 6
    for s in layout.shelves:
        assert s.size_xy_m == (3.0, 0.8) and math.degrees(s.yaw_rad) == pytest.approx(45.0)
    # rows run along 45 degrees: group by the centre's coordinate across them, v = (y - x) / sqrt(2)
    across = sorted(round((s.center_xy_m[1] - s.center_xy_m[0]) / math.sqrt(2), 2) for s in layout.shelves)
    assert across == pytest.approx([-2.8, -2.8, 0.0, 0.0, 2.8, 2.8], abs=0.01)  # 2.0 m aisles between faces
    assert {round(math.degrees(n.theta_rad)) for n in layout.nodes.values()} == {45}


def test_warehouse_d_is_a_cross_dock_with_stations_on_a_5_m_grid() -> None:
    layout = _warehouse("d")
    assert layout.shelves == () and len(layout.stations) >= 4
    for station in layout.stations:
        x, y = station.center_xy_m
        assert x % 5.0 == 0.0 and y % 5.0 == 0.0 and 0 < x < 20 and 0 < y < 20
    assert len({s.center_xy_m for s in layout.stations}) == len(layout.stations)


def _footprint_clearance_m(layout: Layout, x: float, y: float, yaw: float, length: float, width: float) -> float:
    c, s = math.cos(yaw), math.sin(yaw)
    corners = [(x + c * dx - s * dy, y + s * dx + c * dy)
               for dx, dy in ((length / 2, width / 2), (-length / 2, width / 2), (-length / 2, -width / 2),
                              (length / 2, -width / 2))]
    sides = list(itertools.pairwise([*corners, corners[0]]))
    obstacles = [*layout.shelves, *layout.stations]
    to_obstacles = min((o.distance_to_segment_m(a, b) for o in obstacles for a, b in sides), default=math.inf)
    w, h = layout.floor_size_m
    to_walls = min(min(px, py, w - px, h - py) for px, py in corners)
    return min(to_obstacles, to_walls)


@pytest.mark.parametrize("letter", ["a", "b", "c", "d"])
def test_the_mx1_fits_along_every_lane_at_the_heading_it_holds(letter: str) -> None:
    """The vehicle's 0.8 x 0.6 m footprint, at its node heading, stays clear along the whole of every
    lane (each node holds the layout's one heading, so the vehicle never turns on the way)."""
    layout = _warehouse(letter)
    chassis = load_vehicle().chassis
    (heading,) = {round(n.theta_rad, 6) for n in layout.nodes.values()}
    worst = math.inf
    for edge in layout.edges:
        a, b = layout.nodes[edge.node_a], layout.nodes[edge.node_b]
        for i in range(21):
            t = i / 20
            x, y = a.x_m + t * (b.x_m - a.x_m), a.y_m + t * (b.y_m - a.y_m)
            worst = min(worst, _footprint_clearance_m(layout, x, y, heading, chassis.length_m, chassis.width_m))
    assert worst >= 0.3  # 0.75 m end-of-row lanes less the 0.4 m half length, rounded down
    # in a 2.0 m aisle the vehicle could even turn on the spot: its 1.0 m diagonal
    assert math.hypot(chassis.length_m, chassis.width_m) <= 2.0 - 2 * 0.45
