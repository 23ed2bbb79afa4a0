"""Prioritised planning over a fleet, deadlock detection and resolution, the warehouse graph generator."""

from __future__ import annotations

import itertools
import random

import pytest

from fleet_manager.planning.deadlock import WaitForGraph, blockers_of, resolve_deadlock
from fleet_manager.planning.grid_graph import warehouse_graph
from fleet_manager.planning.lane_graph import FOREVER, LaneGraph, TimeModel
from fleet_manager.planning.prioritized import Request, plan_prioritized
from fleet_manager.planning.reservations import ReservationTable, TimedPath
from fleet_manager.planning.sipp import plan_path


def occupancy(path: TimedPath, horizon: int) -> list[tuple[str, ...]]:
    """The test's own model: per half tick, ("node", n) or ("lane", from, to)."""
    out: list[tuple[str, ...]] = []
    steps = list(path.steps)
    for half in range(2 * horizon + 2):
        t = half / 2
        where: tuple[str, ...] = ("node", steps[-1].node)
        for i, s in enumerate(steps):
            if s.arrive <= t <= s.depart or (i == 0 and t < s.arrive):
                where = ("node", s.node)
                break
            if i + 1 < len(steps) and s.depart < t < steps[i + 1].arrive:
                where = ("lane", s.node, steps[i + 1].node)
                break
        out.append(where)
    return out


def assert_conflict_free(graph: LaneGraph, paths: list[TimedPath]) -> None:
    horizon = max(p.arrival for p in paths) + 1
    for p in paths:  # every move is a real lane driven at its travel time
        for a, b, dep, arr in p.traversals():
            assert arr - dep == graph.travel_ticks(a, b), (p.vehicle, a, b)
    occ = {p.vehicle: occupancy(p, horizon) for p in paths}
    for v, w in itertools.combinations(occ, 2):
        for half, (x, y) in enumerate(zip(occ[v], occ[w], strict=True)):
            assert not (x[0] == "node" and x == y), f"{v} and {w} both on {x[1]} at {half / 2}"
            if x[0] == "lane" and y[0] == "lane":
                assert {x[1], x[2]} != {y[1], y[2]}, f"{v} and {w} both on lane {x[1:]} at {half / 2}"


def test_generator_node_count_and_connectivity() -> None:
    for n, seed in [(1000, 0), (1000, 7), (400, 1), (37, 3), (2, 0)]:
        g = warehouse_graph(n, seed=seed)
        assert len(g.nodes()) == n
        assert g.is_connected()
    a, b = warehouse_graph(200, seed=4), warehouse_graph(200, seed=4)
    assert a.positions_m == b.positions_m and a.lane_count() == b.lane_count()
    assert warehouse_graph(200, seed=5).positions_m != a.positions_m
    # Aisle corridors: most nodes have two neighbours, cross-aisle nodes three or four.
    degrees = [len(a.moves(n)) for n in a.nodes()]
    assert max(degrees) == 4 and degrees.count(2) > len(degrees) / 3


@pytest.mark.parametrize("n", [10, 40])
def test_prioritized_plans_are_conflict_free(n: int) -> None:
    graph = warehouse_graph(300, seed=2)
    rng = random.Random(n)
    picks = rng.sample(graph.nodes(), 2 * n)
    requests = [Request(f"v{i}", picks[i], picks[n + i]) for i in range(n)]
    result = plan_prioritized(graph, requests)
    assert result.ok, result.failed
    assert sorted(result.paths) == sorted(r.vehicle for r in requests)
    for r in requests:
        p = result.paths[r.vehicle]
        assert (p.start, p.goal) == (r.start, r.goal)
        assert p.arrival >= graph.ticks_to(r.goal)[r.start]
    assert_conflict_free(graph, list(result.paths.values()))


def test_prioritized_reorders_and_reports_what_cannot_be_planned() -> None:
    corridor = LaneGraph([("A", "B", 1.0), ("B", "C", 1.0), ("C", "D", 1.0)], TimeModel(1.0, 1.0))
    # Each wants the other's start and neither can pass: no order works; the result says so, and what
    # it did plan is still executable with the failures standing where they are.
    result = plan_prioritized(corridor, [Request("v1", "A", "C"), Request("v2", "D", "B")], max_attempts=3)
    assert not result.ok and result.failed
    assert result.attempts == 4
    assert_conflict_free(corridor, list(result.paths.values())
                         + [TimedPath(v, (result.table.path_of(v).steps[0],)) for v in result.failed])  # type: ignore[union-attr]
    # v2's goal is v1's start and v2 goes first: v1 has to be off B before v2 gets there.
    result = plan_prioritized(corridor, [Request("v1", "B", "D"), Request("v2", "A", "B")], order=["v2", "v1"])
    assert result.ok and result.attempts == 1 and result.order == ["v2", "v1"]
    assert result.paths["v1"].steps[0].depart == 0
    assert_conflict_free(corridor, list(result.paths.values()))
    with pytest.raises(ValueError, match="goal"):
        plan_prioritized(corridor, [Request("v1", "A", "D"), Request("v2", "B", "D")])


def test_deadlock_on_a_hand_made_cycle_is_found_and_resolved() -> None:
    # Corridor W1-W2-M1-M2-E1 with a siding S off W2. v1 stands on M1 and must get to E1 past v2 on M2;
    # v2 must get to W1 past v1. Neither finds a plan: each waits on the other for ever.
    lanes = [("W1", "W2", 1.0), ("W2", "M1", 1.0), ("M1", "M2", 1.0), ("M2", "E1", 1.0), ("W2", "S", 1.0)]
    graph = LaneGraph(lanes, TimeModel(1.0, 1.0))
    goals = {"v1": "E1", "v2": "W1"}
    positions = {"v1": "M1", "v2": "M2"}
    for priority, gives_way in [({"v1": 5, "v2": 0}, "v1"), ({"v1": 0, "v2": 5}, "v1")]:
        table = ReservationTable()
        for v, node in positions.items():
            table.park(v, node, 0)
        waits = WaitForGraph()
        for v, goal in goals.items():
            assert plan_path(graph, table, v, positions[v], goal) is None
            for b in blockers_of(graph, table, v, positions[v], goal):
                waits.add(v, b)
        assert waits.deadlocks() == [["v1", "v2"]]
        waits.add("v3", "v1")  # waiting on a member of a cycle does not make one part of it
        assert waits.deadlocks() == [["v1", "v2"]]
        # The lowest-priority vehicle gives way; when it has no way out (v2, boxed in at the east end)
        # the next one does. v1 goes to the siding S, which is on nobody's way.
        res = resolve_deadlock(graph, table, ["v1", "v2"], priority, positions, 0,
                               needed={*goals.values(), "W2"})  # W2: on v2's way
        assert res is not None and res.vehicle == gives_way and res.siding == "S"
        assert res.path.nodes == ["M1", "W2", "S"]
        assert table.path_of("v1") == res.path
        second = plan_path(graph, table, "v2", "M2", "W1")  # now v2 gets through...
        assert second is not None
        table.reserve(second)
        back = plan_path(graph, table, "v1", "S", "E1", res.path.arrival)  # ...and v1 after it
        assert back is not None
        assert_conflict_free(graph, [res.path, second])
        assert back.steps[0].arrive >= second.steps[2].depart  # v1 leaves S only once v2 is past W2
    # Nobody can give way: reported, not hidden.
    boxed = LaneGraph(lanes[:4], TimeModel(1.0, 1.0))
    table = ReservationTable()
    for v, node in positions.items():
        table.park(v, node, 0)
    assert resolve_deadlock(boxed, table, ["v1", "v2"], {"v1": 0, "v2": 1}, positions, 0,
                            needed={"W1", "W2", "E1"}) is None


def test_self_wait_is_a_deadlock_and_no_wait_is_none() -> None:
    waits = WaitForGraph()
    waits.add("a", "b")
    waits.add("b", "c")
    assert waits.deadlocks() == []
    waits.add("c", "c")
    assert waits.deadlocks() == [["c"]]
    assert FOREVER > 10**12
