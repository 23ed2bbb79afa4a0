"""A map of one layout as a PNG: floor, walls, shelves, stations, friction zones, the navigation graph
and the floor markers, for a person checking a layout file (`agv layout render`)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: benches run headless
import matplotlib.pyplot as plt
from matplotlib.axes import Axes
from matplotlib.patches import Rectangle

from interfaces.layout import FrictionZone, Layout

_MARKER_SIDE_M = 0.3  # drawn size of a floor code (real ones are smaller; this keeps the id legible)


def render_layout(layout: Layout, path: Path) -> Path:
    w, h = layout.floor_size_m
    t = layout.wall_thickness_m
    fig, ax = plt.subplots(figsize=(max(6.0, (w + 2 * t) * 0.6), max(5.0, (h + 2 * t) * 0.6)), dpi=110)
    ax.add_patch(Rectangle((-t, -t), w + 2 * t, h + 2 * t, fc="0.35", ec="none", zorder=0))  # walls
    ax.add_patch(Rectangle((0, 0), w, h, fc="white", ec="0.2", lw=1.0, zorder=0))
    draw_obstacles(ax, layout)
    draw_friction_zones(ax, layout.friction_zones)
    _draw_graph(ax, layout)
    ax.set_xlim(-t - 0.3, w + t + 0.3)
    ax.set_ylim(-t - 0.3, h + t + 0.3)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"layout {layout.name} (map {layout.map_id}): {len(layout.nodes)} nodes, {len(layout.edges)} lanes, "
                 f"{len(layout.markers)} markers", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def _box(ax: Axes, center: tuple[float, float], size: tuple[float, float], yaw_rad: float, label: str,
         face: str) -> None:
    (cx, cy), (sx, sy) = center, size
    ax.add_patch(Rectangle((cx - sx / 2, cy - sy / 2), sx, sy, angle=math.degrees(yaw_rad), rotation_point="center",
                           fc=face, ec="0.4", zorder=2))
    ax.text(cx, cy, label, ha="center", va="center", fontsize=7, color="0.25", zorder=3)


def draw_obstacles(ax: Axes, layout: Layout) -> None:
    for shelf in layout.shelves:
        _box(ax, shelf.center_xy_m, shelf.size_xy_m, shelf.yaw_rad, shelf.shelf_id, "0.78")
    for station in layout.stations:
        _box(ax, station.center_xy_m, station.size_xy_m, station.yaw_rad, station.station_id, "#9ecae1")


def draw_friction_zones(ax: Axes, zones: Iterable[FrictionZone]) -> None:
    for zone in zones:
        ax.add_patch(Rectangle((zone.x_min_m, zone.y_min_m), zone.x_max_m - zone.x_min_m, zone.y_max_m - zone.y_min_m,
                               fc="#deebf7", ec="#3182bd", hatch="///", lw=0.8, alpha=0.8, zorder=1))
        ax.text(zone.x_max_m, zone.y_max_m, f"{zone.zone_id} μ={zone.friction_coefficient:g}", ha="right",
                va="bottom", fontsize=7, color="#08519c", zorder=5)


def _draw_graph(ax: Axes, layout: Layout) -> None:
    for edge in layout.edges:
        a, b = layout.nodes[edge.node_a], layout.nodes[edge.node_b]
        ax.plot([a.x_m, b.x_m], [a.y_m, b.y_m], color="0.7", lw=2.5, solid_capstyle="round", zorder=1.5)
    for node in layout.nodes.values():
        ax.plot(node.x_m, node.y_m, "o", color="#d95f02", ms=3.5, zorder=4)
        ax.annotate(node.node_id, (node.x_m, node.y_m), textcoords="offset points", xytext=(3, 3), fontsize=6,
                    color="0.15", zorder=6)
    half = _MARKER_SIDE_M / 2
    for marker in layout.markers:
        # drawn just south-east of its node so the node dot and id stay readable
        x, y = marker.x_m + half, marker.y_m - 1.5 * half
        ax.add_patch(Rectangle((x - half, y - half), 2 * half, 2 * half, angle=math.degrees(marker.yaw_rad),
                               rotation_point="center", fc="none", ec="#1b9e77", lw=0.7, zorder=4))
        ax.annotate(str(marker.marker_id), (x + half, y), textcoords="offset points", xytext=(1, -2), fontsize=5,
                    color="#1b9e77", zorder=6)
