"""PIBT on a LaneGraph: conflict-free (independent checker), reaches goals, priority inheritance in a
corridor, lifelong goals, determinism."""

from __future__ import annotations

import random

import pytest

from fleet_manager.planning.grid_graph import warehouse_graph
from fleet_manager.planning.lane_graph import LaneGraph, TimeModel
from fleet_manager.planning.pibt import Pibt, bridges, solve_pibt
from fleet_manager.planning.prioritized import Request
from fleet_manager.planning.validate import find_conflicts

UNIT = TimeModel(tick_s=1.0, speed_m_s=1.0)


def grid(w: int, h: int, length_m: float = 1.0) -> LaneGraph:
    lanes = []
    for x in range(w):
        for y in range(h):
            if x + 1 < w:
                lanes.append((f"{x},{y}", f"{x + 1},{y}", length_m))
            if y + 1 < h:
                lanes.append((f"{x},{y}", f"{x},{y + 1}", length_m))
    return LaneGraph(lanes, UNIT)


def random_requests(graph: LaneGraph, n: int, seed: int) -> list[Request]:
    picks = random.Random(seed).sample(graph.nodes(), 2 * n)
    return [Request(f"v{i:02d}", picks[i], picks[n + i]) for i in range(n)]


@pytest.mark.parametrize("seed", range(6))
def test_random_instances_are_conflict_free_and_reach_every_goal(seed: int) -> None:
    graph = warehouse_graph(150, seed=seed)  # lanes of 12-18 and 30 ticks: several-tick moves
    requests = random_requests(graph, 15, seed)
    result = solve_pibt(graph, requests, seed=seed, max_ticks=20_000)
    assert find_conflicts(result.paths.values()) == []
    assert result.reached
    for r in requests:
        path = result.paths[r.vehicle]
        assert path.start == r.start and path.goal == r.goal
        for a, b, dep, arr in path.traversals():  # every move is a lane at the drive's speed
            assert arr - dep == graph.travel_ticks(a, b)


def test_every_vehicle_reaches_its_goal_on_a_small_grid() -> None:
    graph = grid(4, 4)
    assert bridges(graph) == []
    # Eight vehicles on 16 nodes, each to the mirrored node: many must pass each other.
    requests = [Request(f"v{i}", f"{i % 4},{i // 4}", f"{3 - i % 4},{3 - i // 4}") for i in range(8)]
    result = solve_pibt(graph, requests, seed=3)
    assert result.reached
    assert find_conflicts(result.paths.values()) == []
    assert {p.goal for p in result.paths.values()} == {r.goal for r in requests}


def test_a_high_priority_vehicle_pushes_a_low_priority_one_out_of_a_corridor() -> None:
    # A corridor C0-C1-C2-C3 whose end C3 opens into a loop L (C3-L1-L2-C3). `low` stands on its goal C2;
    # `high` must go through C2 to L2. PIBT: `high` wants C2, `low` inherits the priority and is pushed on
    # (it may not step back onto high's node) into the loop, and comes back to C2 after high has passed.
    lanes = [("C0", "C1", 1.0), ("C1", "C2", 1.0), ("C2", "C3", 1.0), ("C3", "L1", 1.0), ("L1", "L2", 1.0),
             ("L2", "C3", 1.0)]
    graph = LaneGraph(lanes, UNIT)
    assert bridges(graph) == [("C0", "C1"), ("C1", "C2"), ("C2", "C3")]
    result = solve_pibt(graph, [Request("high", "C1", "L2"), Request("low", "C2", "C2")], seed=0)
    assert result.reached
    assert find_conflicts(result.paths.values()) == []
    low, high = result.paths["low"], result.paths["high"]
    assert low.steps[0].depart == 0 and low.steps[1].node == "C3"  # pushed at once, forward
    assert "C2" in high.nodes and high.arrival <= 4  # high is never held up: C1 C2 C3 L2 (or via L1)
    assert low.nodes[-1] == "C2" and len(low.nodes) > 2  # and low returned


def test_bridges_of_the_benchmark_graphs() -> None:
    for n, seed in ((1000, 0), (400, 1), (150, 2)):
        assert bridges(warehouse_graph(n, seed=seed)) == []


def test_lifelong_mode_keeps_going() -> None:
    graph = warehouse_graph(200, seed=4)
    rng = random.Random(4)
    starts = dict(zip([f"a{i}" for i in range(12)], rng.sample(graph.nodes(), 12), strict=True))
    planner: Pibt

    def next_goal(vehicle: str, tick: int) -> str:
        taken = {planner.goal_of(v) for v in planner.vehicles}
        return rng.choice([n for n in graph.nodes() if n not in taken])

    delays = random.Random(5)
    planner = Pibt(graph, starts, seed=4, next_goal=next_goal,
                   departure_delay=lambda v, t: delays.randint(20, 80) if delays.random() < 0.02 else 0)
    for v in planner.vehicles:
        planner.set_goal(v, next_goal(v, 0))
    planner.advance_to(6000)  # 10 simulated minutes
    assert planner.goals_reached > 60  # every vehicle keeps getting and reaching goals
    assert find_conflicts(planner.paths().values(), until_tick=6000) == []
    reached_by = {m.vehicle for m in planner.moves}
    assert reached_by == set(starts)
    assert max(planner.elapsed_ticks(v) for v in planner.vehicles) < 3000  # nobody starves


def test_same_seed_same_moves_other_seed_other_moves() -> None:
    graph = warehouse_graph(150, seed=1)
    requests = random_requests(graph, 20, 1)
    a = solve_pibt(graph, requests, seed=7)
    b = solve_pibt(graph, requests, seed=7)
    assert a.paths == b.paths
    c = solve_pibt(graph, requests, seed=8)
    assert c.reached and a.reached
    assert c.paths != a.paths


def test_refuses_shared_starts_and_goals() -> None:
    graph = grid(3, 3)
    with pytest.raises(ValueError):
        solve_pibt(graph, [Request("a", "0,0", "2,2"), Request("b", "1,1", "2,2")])
    with pytest.raises(ValueError):
        Pibt(graph, {"a": "0,0", "b": "0,0"})
