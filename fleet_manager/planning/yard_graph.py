"""The container-yard graph of seed 001 (Meishan port): 936 points on a 12 x 9 road grid, 108 junctions.

How it is rebuilt from the paper's text (section 3.1), which gives no coordinates:

- 12 roads run across the yard (the paper's north-west/south-east roads, here along y) and 9 along it
  (south-west/north-east, here along x); they cross orthogonally in 12 x 9 = 108 junctions. After the
  paper's rotation the yard is a rectangle of about 3,000 m x 600 m, so the junctions sit on a regular
  grid 3,000 / 11 = 272.7 m apart along x and 600 / 8 = 75 m apart along y. Every road runs the yard's
  full extent: corner junctions have 2 neighbours, edge junctions 3 (the paper's T-junctions), inner
  ones 4; the graph has no dead ends (the N-AGVs' no-reversing rule always leaves a move).
- The 936 - 108 = 828 jump points are shared out over the 9 x 11 + 12 x 8 = 195 road segments so that
  each segment's number of pieces (jump points + 1) is proportional to its length, by largest remainder
  (the 39 leftover points go to evenly spread short segments); within a segment they are evenly spaced.
  That gives 7 jump points on every long segment (34.1 m pieces) and 1 or 2 on a short one (37.5 or
  25 m pieces).
- The paper's "40-50 m between points" does not fit its other numbers: 34.2 km of road in 1,023 pieces
  is 33 m a piece. The counts (936, 108, 12 x 9) and the yard's size are kept; `length_m`/`width_m`
  scale the metres (hop distances, what the experiment measures, do not change). A check that the
  topology is the paper's: the mean shortest path between two random points here is 36.7 jumps, the
  paper's shortest-path runs average 37.78.

Node ids are "Y000".."Y935", numbered row by row from the south-west corner (the paper numbers its
points from 0 too, in an order it does not give).
"""

from __future__ import annotations

import itertools

from fleet_manager.planning.lane_graph import LaneGraph, TimeModel

YARD_POINTS = 936
CROSS_ROADS = 12  # across the yard (along y), numbered west to east
LONG_ROADS = 9  # along the yard (along x), numbered south to north


def yard_node_id(index: int) -> str:
    return f"Y{index:03d}"


def _share_out(total: int, quotas: list[float]) -> list[int]:
    """Largest-remainder apportionment of `total` over `quotas` (which sum to `total`); ties among equal
    remainders are spread evenly over the list rather than given to its first entries."""
    floors = [int(q) for q in quotas]
    left = total - sum(floors)
    # Equal remainders (one per segment class here) are ranked by an evenly spread position.
    groups: dict[float, list[int]] = {}
    for i, q in enumerate(quotas):
        groups.setdefault(round(q - int(q), 9), []).append(i)
    for remainder in sorted(groups, reverse=True):
        members = groups[remainder]
        take = min(left, len(members))
        for k in range(take):
            floors[members[(k * len(members)) // take]] += 1
        left -= take
        if left == 0:
            break
    return floors


def yard_graph(length_m: float = 3000.0, width_m: float = 600.0, time: TimeModel | None = None) -> LaneGraph:
    """The 936-point yard graph. Its time model defaults to one tick per jump (the paper's step), whatever
    a piece's length in metres."""
    dx_m = length_m / (CROSS_ROADS - 1)
    dy_m = width_m / (LONG_ROADS - 1)
    # Segments: along x between cross roads c and c+1 on long road r; along y between long roads r and
    # r+1 on cross road c.
    segments: list[tuple[tuple[int, int], tuple[int, int], float]] = []
    segments += [((c, r), (c + 1, r), dx_m) for r in range(LONG_ROADS) for c in range(CROSS_ROADS - 1)]
    segments += [((c, r), (c, r + 1), dy_m) for c in range(CROSS_ROADS) for r in range(LONG_ROADS - 1)]
    junctions = CROSS_ROADS * LONG_ROADS
    jump_points = YARD_POINTS - junctions
    total_road_m = sum(s[2] for s in segments)
    pieces = jump_points + len(segments)
    quotas = [pieces * s[2] / total_road_m - 1.0 for s in segments]
    counts = _share_out(jump_points, quotas)

    points: list[tuple[float, float]] = [(c * dx_m, r * dy_m) for r in range(LONG_ROADS) for c in range(CROSS_ROADS)]
    chains: list[list[tuple[float, float]]] = []
    for ((c0, r0), (c1, r1), _), k in zip(segments, counts, strict=True):
        a, b = (c0 * dx_m, r0 * dy_m), (c1 * dx_m, r1 * dy_m)
        inner = [(a[0] + (b[0] - a[0]) * i / (k + 1), a[1] + (b[1] - a[1]) * i / (k + 1)) for i in range(1, k + 1)]
        points += inner
        chains.append([a, *inner, b])
    # Number row by row (y, then x) from the south-west corner.
    order = sorted(range(len(points)), key=lambda i: (round(points[i][1], 6), round(points[i][0], 6)))
    ids = {}
    for index, i in enumerate(order):
        ids[(round(points[i][0], 6), round(points[i][1], 6))] = yard_node_id(index)
    positions = {ids[(round(x, 6), round(y, 6))]: (x, y) for x, y in points}
    lanes: list[tuple[str, str, float]] = []
    for chain in chains:
        for p, q in itertools.pairwise(chain):
            lanes.append((ids[(round(p[0], 6), round(p[1], 6))], ids[(round(q[0], 6), round(q[1], 6))],
                          abs(q[0] - p[0]) + abs(q[1] - p[1])))
    tick = time or TimeModel(tick_s=1.0, speed_m_s=1e9)  # every jump one tick
    return LaneGraph(lanes, tick, positions, nodes=positions)


def junction_ids(graph: LaneGraph) -> list[str]:
    """The points with more than two neighbours or at a corner: the 108 road crossings."""
    return [n for n in graph.nodes() if len(graph.moves(n)) != 2 or _is_corner(graph, n)]


def _is_corner(graph: LaneGraph, node: str) -> bool:
    (a, _), (b, _) = graph.moves(node)
    x, y = graph.positions_m[node]
    ax, ay = graph.positions_m[a]
    bx, by = graph.positions_m[b]
    # A corner's two neighbours leave at a right angle; a jump point's are opposite.
    return abs((ax - x) * (bx - x) + (ay - y) * (by - y)) < 1e-9
