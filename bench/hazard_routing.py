"""Hazard routing on seed 001's yard: overlap ratio and steps, shortest path against the separation planner.

The paper's experiment (section 6): 10 ordinary AGVs (N-AGVs) and one hazardous AGV (H-AGV) on the 936-point
yard graph; the H-AGV gets a random start and goal and is given up after 200 steps; an overlap is an N-AGV
within two hops at a step (`fleet_manager.planning.hazard`). The N-AGVs move by the paper's rules (section
3.2): each tick an N-AGV stays, or jumps to a neighbour other than the point it just left (any neighbour
before its first jump). The paper drives them from LSTM-predicted port trajectories; here each N-AGV has its
own speed, a jump probability per tick drawn from U(0.4, 1.0) (the paper's AGVs jump "not synchronously"),
and picks its branch uniformly. All vehicles move for 10 ticks before the H-AGV starts (a history for the
prediction, as the paper's LSTM is warm-started on 50 points). Methods, on the same seeded scenarios:

- shortest: the H-AGV follows a shortest path (the paper's control group), one jump per tick;
- known routes: `plan_hazard_route` once at the start with the N-AGVs' future moves known (their planned
  routes, as our fleet manager would know them), horizon 200 ticks, separation 2 hops, waits allowed;
- constant velocity: replanned every tick with a 20-tick horizon from a constant-velocity prediction of what
  was observed so far (no knowledge of the N-AGVs' plans: the paper's setting);
- constant velocity, no waits: the same, the H-AGV never standing still (the paper's H-AGV rule).

A step is one tick of the H-AGV (a jump or a wait); overlaps are counted against where the N-AGVs really are.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import random
import statistics
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

from fleet_manager.planning.hazard import (
    ConstantVelocityPrediction,
    TrajectoryPrediction,
    overlap_ratio,
    plan_hazard_route,
    run_overlaps,
    separation_zones,
    ticks_path,
)
from fleet_manager.planning.lane_graph import LaneGraph
from fleet_manager.planning.yard_graph import yard_graph
from tools.benchmarks_md import write_section

N_AGVS = 10
MAX_STEPS = 200
WARMUP_TICKS = 10
SEPARATION_HOPS = 2
CV_HORIZON_TICKS = 20
METHODS = ("shortest", "known routes", "constant velocity", "constant velocity, no waits")
PAPER = {"shortest": ("400", 37.78, 8.973, 100.0), "learned (LSTM + DQN)": ("1,500", 41.81, 5.860, 82.47)}


@dataclass(frozen=True)
class Outcome:
    steps: int
    jumps: int
    overlaps: int
    reached: bool


def n_agv_tracks(graph: LaneGraph, rng: random.Random, ticks: int) -> list[list[str]]:
    """The N-AGVs' nodes at ticks 0..ticks-1 by the paper's movement rules."""
    nodes = graph.nodes()
    tracks = []
    for start in rng.sample(nodes, N_AGVS):
        speed = rng.uniform(0.4, 1.0)
        track, left = [start], None
        for _ in range(ticks - 1):
            here = track[-1]
            if rng.random() < speed:
                options = [m for m, _ in graph.moves(here) if m != left]
                left = here
                track.append(rng.choice(options))
            else:
                track.append(here)
        tracks.append(track)
    return tracks


def shortest_route(graph: LaneGraph, start: str, goal: str) -> list[str]:
    dist = graph.ticks_to(goal)
    route = [start]
    while route[-1] != goal:
        route.append(min((m for m, _ in graph.moves(route[-1])), key=lambda m: (dist[m], m)))
    return route


def _outcome(route: list[str], goal: str, others_from_start: list[list[str]],
             zones: dict[str, frozenset[str]]) -> Outcome:
    reached = goal in route[: MAX_STEPS + 1]
    route = route[: route.index(goal) + 1] if reached else route[: MAX_STEPS + 1]
    steps = len(route) - 1
    jumps = sum(1 for a, b in itertools.pairwise(route) if a != b)
    return Outcome(steps, jumps, run_overlaps(route, others_from_start, zones), reached)


def run_one(seed: int, index: int) -> dict[str, Outcome]:
    graph, zones = _world()
    rng = random.Random(seed * 1_000_003 + index)
    total = WARMUP_TICKS + MAX_STEPS + CV_HORIZON_TICKS + 2
    tracks = n_agv_tracks(graph, rng, total)
    start, goal = rng.sample(graph.nodes(), 2)
    t0 = WARMUP_TICKS
    ahead = [t[t0:] for t in tracks]  # N-AGV positions from the H-AGV's start on
    out = {"shortest": _outcome(shortest_route(graph, start, goal), goal, ahead, zones)}

    plan = plan_hazard_route(graph, start, goal, TrajectoryPrediction(tracks), zones, start_tick=t0,
                             horizon_ticks=MAX_STEPS, must_reach=True)
    out["known routes"] = _outcome(ticks_path(plan.path, plan.path.arrival), goal, ahead, zones)

    for name, waits in (("constant velocity", True), ("constant velocity, no waits", False)):
        route = [start]
        while route[-1] != goal and len(route) <= MAX_STEPS:
            now = t0 + len(route) - 1
            seen = [t[: now + 1] for t in tracks]
            step = plan_hazard_route(graph, route[-1], goal, ConstantVelocityPrediction(graph, seen), zones,
                                     start_tick=now, horizon_ticks=CV_HORIZON_TICKS, allow_wait=waits,
                                     max_expansions=20_000)
            nodes = ticks_path(step.path, now + 1)
            route.append(nodes[1] if len(nodes) > 1 else nodes[0])
        out[name] = _outcome(route, goal, ahead, zones)
    return out


@functools.cache
def _world() -> tuple[LaneGraph, dict[str, frozenset[str]]]:
    """One graph and zone table per worker process."""
    graph = yard_graph()
    return graph, separation_zones(graph, hops=SEPARATION_HOPS)


def _run_batch(args: tuple[int, list[int]]) -> list[dict[str, Outcome]]:
    seed, indices = args
    return [run_one(seed, i) for i in indices]


def run(runs: int, seed: int, workers: int, budget_s: float, progress: Callable[[str], None]) -> tuple[
        list[dict[str, Outcome]], float]:
    """Runs in batches until `runs` are done or `budget_s` has passed (then stops after whole batches)."""
    began = time.perf_counter()
    results: list[dict[str, Outcome]] = []
    batch = 25
    with ProcessPoolExecutor(max_workers=workers) as pool:
        next_index = 0
        while next_index < runs and time.perf_counter() - began < budget_s:
            chunk = [(seed, list(range(i, min(i + batch, runs)))) for i in
                     range(next_index, min(next_index + batch * workers, runs), batch)]
            for got in pool.map(_run_batch, chunk):
                results.extend(got)
            next_index = chunk[-1][1][-1] + 1
            progress(f"{len(results)} runs, {time.perf_counter() - began:.0f} s")
    return results, time.perf_counter() - began


def table(results: list[dict[str, Outcome]], seed: int, command: str, elapsed_s: float, workers: int) -> str:
    rows = [
        "| method | runs | mean steps | mean jumps | mean overlaps | overlap ratio | reached goal within 200 | "
        "runs without overlap |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for m in METHODS:
        outs = [r[m] for r in results]
        n = len(outs)
        ratio = overlap_ratio([(o.steps, o.overlaps) for o in outs])
        rows.append(
            f"| {m} | {n} | {statistics.fmean(o.steps for o in outs):.2f} | "
            f"{statistics.fmean(o.jumps for o in outs):.2f} | {statistics.fmean(o.overlaps for o in outs):.2f} | "
            f"{100 * ratio:.3f} % | {100 * sum(o.reached for o in outs) / n:.2f} % | "
            f"{100 * sum(o.overlaps == 0 for o in outs) / n:.1f} % |")
    for name, (n_runs, steps, ratio_pct, reached_pct) in PAPER.items():
        rows.append(f"| paper: {name} | {n_runs} | {steps:.2f} | - | - | {ratio_pct:.3f} % | {reached_pct:.2f} % | "
                    f"{'-' if name == 'shortest' else '63.21 % of those reaching'} |")
    graph = _world()[0]
    dist_sum = sum(sum(graph.ticks_to(b).values()) for b in graph.nodes())
    n_nodes = len(graph.nodes())
    notes = (
        f"\n`{command}` (seed {seed}; {len(results)} runs in {elapsed_s:.0f} s on {workers} worker processes).\n\n"
        f"Yard graph: {n_nodes} points, {graph.lane_count()} lanes, 108 junctions "
        "(`fleet_manager/planning/yard_graph.py`); "
        f"mean shortest path between two points {dist_sum / (n_nodes * (n_nodes - 1)):.2f} jumps. "
        "Overlap ratio = total overlaps / total steps over all runs (the paper's definition: its 8.973 % and "
        "5.860 % are mean overlaps / mean steps); a step is a tick of the H-AGV, a jump or a wait; runs that "
        "do not reach the goal count their 200 steps. The paper's rows: shortest path over 400 runs, learned "
        "over 1,500 (its mean steps over the runs that reached the goal). Our N-AGVs are random walks by the "
        "paper's movement rules, not its port trajectories, so the shortest-path row is the reference the "
        "other rows compare with.\n"
    )
    return "\n".join(rows) + "\n" + notes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1500)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--budget-s", type=float, default=180.0, help="stop after whole batches past this")
    parser.add_argument("--write", action="store_true", help="write the table into BENCHMARKS.md")
    args = parser.parse_args()
    results, elapsed = run(args.runs, args.seed, args.workers, args.budget_s, lambda s: print(s, flush=True))
    command = f"python bench/hazard_routing.py --runs {args.runs} --seed {args.seed} --workers {args.workers}"
    if args.budget_s != 180.0:
        command += f" --budget-s {args.budget_s:g}"
    if args.write:
        command += " --write"
    body = table(results, args.seed, command, elapsed, args.workers)
    print(body)
    if args.write:
        print(f"updated {write_section('hazard-routing', 'Hazard routing (seed 001)', body)}")


if __name__ == "__main__":
    main()
