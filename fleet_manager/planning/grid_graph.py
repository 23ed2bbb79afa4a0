"""A warehouse-like graph for benchmarks: parallel aisles crossed by cross-aisles, exactly N nodes.

Aisles run east-west, `aisle_pitch_m` apart, with nodes `node_pitch_m` apart along them (each lane's
length jittered by the seed, +-`jitter` of the pitch, as racks of different widths would). The first
and last columns are always cross-aisles (the graph is connected through them); in between, a column
is a cross-aisle every `cross_every` columns, shifted per seed, and an aisle segment between two
cross-aisles is a corridor of degree-2 nodes: the place where swap conflicts happen. When N is not a
multiple of the aisle length the last aisle is shorter.
"""

from __future__ import annotations

import math
import random

from fleet_manager.planning.lane_graph import LaneGraph, TimeModel


def node_id(row: int, col: int) -> str:
    return f"R{row:02d}C{col:03d}"


def warehouse_graph(
    n_nodes: int,
    seed: int = 0,
    aisle_nodes: int | None = None,
    cross_every: int = 3,
    node_pitch_m: float = 1.5,
    aisle_pitch_m: float = 3.0,
    jitter: float = 0.2,
    time: TimeModel | None = None,
) -> LaneGraph:
    if n_nodes < 2:
        raise ValueError("a warehouse graph needs at least 2 nodes")
    cols = aisle_nodes or max(2, round(math.sqrt(n_nodes * 2.5)))  # aisles about 2.5 x their count long
    rows = math.ceil(n_nodes / cols)
    rng = random.Random(seed)
    shift = rng.randrange(cross_every)
    cross = {0, cols - 1} | {c for c in range(cols) if (c + shift) % cross_every == 0}
    exists = {(r, c) for r in range(rows) for c in range(cols) if r * cols + c < n_nodes}
    x_m = [0.0]
    for _ in range(cols - 1):
        x_m.append(x_m[-1] + node_pitch_m * (1.0 + rng.uniform(-jitter, jitter)))
    positions = {node_id(r, c): (x_m[c], r * aisle_pitch_m) for r, c in sorted(exists)}
    lanes: list[tuple[str, str, float]] = []
    for r, c in sorted(exists):
        if (r, c + 1) in exists:
            lanes.append((node_id(r, c), node_id(r, c + 1), x_m[c + 1] - x_m[c]))
        if c in cross and (r + 1, c) in exists:
            lanes.append((node_id(r, c), node_id(r + 1, c), aisle_pitch_m))
    if rows > 1 and cols - 1 not in {c for r, c in exists if r == rows - 1}:
        # A short last aisle joins the one before it at its own last node too, so it is no dead end.
        last = max(c for r, c in exists if r == rows - 1)
        if last > 0:
            lanes.append((node_id(rows - 1, last), node_id(rows - 2, last), aisle_pitch_m))
    return LaneGraph(lanes, time, positions, nodes=positions)
