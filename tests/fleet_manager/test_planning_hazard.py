"""Hazardous loads: the yard graph of seed 001, the overlap ratio, and the separation-keeping planner."""

from __future__ import annotations

import itertools
import random
from collections import Counter

import pytest

from fleet_manager.planning.hazard import (
    ConstantVelocityPrediction,
    RoutePrediction,
    TrajectoryPrediction,
    overlap_ratio,
    overlaps_at,
    plan_hazard_route,
    run_overlaps,
    separation_zones,
    ticks_path,
)
from fleet_manager.planning.lane_graph import FOREVER, LaneGraph, TimeModel
from fleet_manager.planning.reservations import Step, TimedPath
from fleet_manager.planning.yard_graph import junction_ids, yard_graph

UNIT = TimeModel(tick_s=1.0, speed_m_s=1.0)  # a 1 m lane is one tick


def line(names: list[str]) -> list[tuple[str, str, float]]:
    return [(a, b, 1.0) for a, b in itertools.pairwise(names)]


def test_yard_graph_has_the_papers_counts_and_is_connected() -> None:
    g = yard_graph()
    assert len(g.nodes()) == 936
    assert g.nodes()[0] == "Y000" and g.nodes()[-1] == "Y935"
    assert len(junction_ids(g)) == 108
    assert g.is_connected()
    # 12 x 9 full grid: 10 x 7 crossroads, 2 x (10 + 7) T-junctions, 4 corners; 828 jump points of degree 2.
    degrees = Counter(len(g.moves(n)) for n in g.nodes())
    assert degrees == {4: 70, 3: 34, 2: 832}
    assert g.lane_count() == 936 - 108 + 195  # every segment's jump points split it into one more lane
    xs = [x for x, _ in g.positions_m.values()]
    ys = [y for _, y in g.positions_m.values()]
    assert (min(xs), max(xs), min(ys), max(ys)) == pytest.approx((0.0, 3000.0, 0.0, 600.0))
    # One tick per jump, whatever the piece's length.
    assert {t for n in g.nodes() for _, t in g.moves(n)} == {1}


def test_overlap_counts_vehicles_within_two_hops_and_the_ratio_pools_runs() -> None:
    g = LaneGraph(line(["A", "B", "C", "D", "E", "F"]), UNIT)
    zones = separation_zones(g, hops=2)
    assert zones["C"] == {"A", "B", "C", "D", "E"}
    hazard = ["A", "B", "C", "D"]
    other = ["F", "E", "E", "D"]
    # t=1: B vs E, 3 hops: none; t=2: C vs E, 2 hops: one; t=3: D vs D: one. The start does not count.
    assert run_overlaps(hazard, [other], zones) == 2
    # Two vehicles on one point are two overlaps.
    assert overlaps_at("C", ["D", "D", "F"], zones) == 2
    # The paper's ratio is total overlaps over total steps (3.39 / 37.78 = 8.973 %), not a mean of ratios.
    assert overlap_ratio([(3, 2), (5, 0)]) == pytest.approx(2 / 8)
    assert overlap_ratio([(3778, 339)]) == pytest.approx(0.08973, abs=1e-5)
    # In metres: lanes of 1 m, a 1.5 m separation reaches one node either side.
    assert separation_zones(g, hops=None, metres=1.5)["C"] == {"B", "C", "D"}
    with pytest.raises(ValueError):
        separation_zones(g, hops=2, metres=3.0)


def ladder() -> LaneGraph:
    """Two rows of 7 nodes joined only at their ends: the top row is a detour far (in hops) from the bottom."""
    bottom = [f"B{i}" for i in range(7)]
    top = [f"T{i}" for i in range(7)]
    return LaneGraph([*line(bottom), *line(top), ("B0", "T0", 1.0), ("B6", "T6", 1.0)], UNIT)


def test_planner_detours_around_a_standing_vehicle_that_shortest_path_passes() -> None:
    g = ladder()
    zones = separation_zones(g, hops=2)
    parked = TimedPath("n1", (Step("B3", 0, FOREVER),))
    plan = plan_hazard_route(g, "B0", "B6", RoutePrediction([parked]), zones)
    assert plan.reached_goal and plan.separated and not plan.fallback
    route = ticks_path(plan.path, plan.path.arrival)
    assert "T3" in route  # the detour over the top row
    others = [["B3"] * len(route)]
    assert run_overlaps(route, others, zones) == 0
    shortest = [f"B{i}" for i in range(7)]
    assert run_overlaps(shortest, [["B3"] * 7], zones) == 5  # B1..B5 are within two hops of B3


def test_planner_waits_for_a_crossing_vehicle_where_no_detour_exists() -> None:
    # A cross: the hazardous vehicle goes west to east, another one drives south to north through the centre.
    west_east = [f"H{i}" for i in range(4)] + ["C"] + [f"H{i}" for i in range(5, 9)]
    south_north = [f"V{i}" for i in range(4)] + ["C"] + [f"V{i}" for i in range(5, 9)]
    g = LaneGraph([*line(west_east), *line(south_north)], UNIT)
    zones = separation_zones(g, hops=2)
    crossing = TimedPath("n1", tuple(Step(n, t, t if t < 8 else FOREVER) for t, n in enumerate(south_north)))
    shortest = west_east
    others = [[next(iter(RoutePrediction.at(crossing, t))) for t in range(40)]]
    assert run_overlaps(shortest, others, zones) > 0
    plan = plan_hazard_route(g, "H0", "H8", RoutePrediction([crossing]), zones)
    assert plan.reached_goal and plan.separated
    assert plan.path.wait_ticks() > 0 and plan.path.arrival > 8
    route = ticks_path(plan.path, plan.path.arrival)
    assert run_overlaps(route, others, zones) == 0
    # The paper's H-AGV may not stand still: without waits it rocks back and forth instead, still separated.
    no_wait = plan_hazard_route(g, "H0", "H8", RoutePrediction([crossing]), zones, allow_wait=False)
    assert no_wait.path.wait_ticks() == 0 and no_wait.separated
    assert run_overlaps(ticks_path(no_wait.path, no_wait.path.arrival), others, zones) == 0


def test_planner_falls_back_when_no_separated_path_exists() -> None:
    g = ladder()
    zones = separation_zones(g, hops=2)
    at_goal = TimedPath("n1", (Step("B5", 0, FOREVER),))  # next to the goal for ever
    # Receding horizon: a separated plan to the horizon is taken (it waits for the goal to clear).
    wander = plan_hazard_route(g, "B0", "B6", RoutePrediction([at_goal]), zones, horizon_ticks=30)
    assert wander.separated and not wander.reached_goal and not wander.fallback
    # With the horizon as a deadline the penalised search reaches the goal.
    plan = plan_hazard_route(g, "B0", "B6", RoutePrediction([at_goal]), zones, horizon_ticks=30, must_reach=True)
    assert plan.fallback and plan.reached_goal and not plan.separated
    # The penalised search still keeps the exposure low: the goal's approach is the only exposed part.
    assert plan.predicted_overlaps <= 3


def test_short_horizon_ends_on_the_way_and_costs_the_rest_as_free_travel() -> None:
    g = yard_graph()
    zones = separation_zones(g, hops=2)
    plan = plan_hazard_route(g, "Y000", "Y935", TrajectoryPrediction([]), zones, horizon_ticks=5)
    assert not plan.reached_goal
    assert plan.path.arrival == 5 and plan.path.wait_ticks() == 0
    assert g.ticks_to("Y935")[plan.path.goal] == g.ticks_to("Y935")["Y000"] - 5


def test_constant_velocity_prediction_keeps_heading_and_rate() -> None:
    g = yard_graph()
    # A vehicle seen driving east along the south road, one jump every other tick.
    east = ["Y000", "Y001", "Y002", "Y003"]
    seen = [east[0], east[0], east[1], east[1], east[2], east[2], east[3]]
    pred = ConstantVelocityPrediction(g, [seen], window_ticks=6)
    now = len(seen) - 1
    assert pred.nodes_at(now) == [frozenset({"Y003"})]
    assert pred.nodes_at(now + 4) == [frozenset({"Y005"})]  # two more jumps east, straight on
    standing = ConstantVelocityPrediction(g, [["Y500"] * 5])
    assert standing.nodes_at(20) == [frozenset({"Y500"})]


def _random_scenario(seed: int) -> tuple[str, str, list[list[str]]]:
    g = yard_graph()
    rng = random.Random(seed)
    tracks = []
    for start in rng.sample(g.nodes(), 10):
        track = [start]
        for _ in range(80):
            track.append(rng.choice([m for m, _ in g.moves(track[-1])]))
        tracks.append(track)
    start, goal = rng.sample(g.nodes(), 2)
    return start, goal, tracks


def test_planner_is_deterministic_for_a_seed_and_beats_shortest_path_on_the_yard() -> None:
    g = yard_graph()
    zones = separation_zones(g, hops=2)
    plans = []
    for _ in range(2):
        start, goal, tracks = _random_scenario(7)
        plan = plan_hazard_route(g, start, goal, TrajectoryPrediction(tracks), zones, horizon_ticks=80)
        plans.append(plan.path)
    assert plans[0] == plans[1]
    # Over a few seeded scenarios the known-route planner has far fewer real overlaps than shortest path.
    ours = base = 0
    for seed in range(8):
        start, goal, tracks = _random_scenario(seed)
        plan = plan_hazard_route(g, start, goal, TrajectoryPrediction(tracks), zones, horizon_ticks=80)
        ours += run_overlaps(ticks_path(plan.path, plan.path.arrival), tracks, zones)
        dist = g.ticks_to(goal)
        route = [start]
        while route[-1] != goal:
            route.append(min((m for m, _ in g.moves(route[-1])), key=lambda m: (dist[m], m)))
        base += run_overlaps(route, tracks, zones)
    assert ours < base
