"""Traffic benchmark of fleet_manager.planning (issue 6): prioritised SIPP planning time for 10, 50 and
200 vehicles on a 1,000-node warehouse graph, and a 1-hour simulated run of 20 vehicles.

    .venv/bin/python bench/traffic_benchmark.py [--write]

Planning: 5 seeded instances per fleet size, random distinct starts and distinct goals; p50 / max of
the wall-clock planning time, how many instances got a plan for every vehicle, and the independent
conflict check (`planning.validate`) of every plan. The run: 20 vehicles on a 400-node warehouse graph,
0.1 s ticks; each vehicle gets a new random goal when it arrives and is planned with SIPP around the
others' reservations. Plans are executed with the daemon's rule: a vehicle enters a node or lane only
when it is its turn there in the planned order (and never before its planned time), and 2 % of its
departures are delayed 2-8 s (a protective stop), so execution drifts from the plan. Every tick and
half tick the positions are checked: two vehicles on one node, or on one lane (opposite directions: a
swap). A vehicle that finds no plan waits on the vehicles standing on its way; a cycle on the wait-for
graph is a deadlock, resolved by sending its lowest-priority (youngest task) vehicle to a siding.
PIBT (`planning.pibt`, decision 45): the same planning instances one-shot, and the same hour lifelong
(a new goal on arrival, the same 2 % delays as protective stops), checked with `validate.find_conflicts`.
--write replaces the traffic section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import bisect
import random
import statistics
import time

from fleet_manager.planning.deadlock import WaitForGraph, blockers_of, resolve_deadlock
from fleet_manager.planning.grid_graph import warehouse_graph
from fleet_manager.planning.lane_graph import LaneGraph, lane_key
from fleet_manager.planning.pibt import Pibt, bridges, solve_pibt
from fleet_manager.planning.prioritized import Request, plan_prioritized
from fleet_manager.planning.reservations import ReservationTable, TimedPath
from fleet_manager.planning.sipp import plan_path
from fleet_manager.planning.validate import find_conflicts
from tools.benchmarks_md import write_section

SIZES = (10, 50, 200)
INSTANCES = 5
RUN_S = 3600.0
RUN_VEHICLES = 20
RUN_NODES = 400
STALL_P = 0.02
RETRY_TICKS = 10
PIBT_MAX_TICKS = 10_000  # one-shot PIBT gives up after 1,000 simulated seconds (solved makespans: ~230 s)


def planning_rows() -> tuple[list[str], list[str]]:
    graph = warehouse_graph(1000, seed=0)
    rows, pibt_rows = [], []
    for n in SIZES:
        times, solved, conflicts, attempts = [], 0, 0, []
        p_times, p_solved, p_conflicts, p_pass_ms, ratios_soc, ratios_mk = [], 0, 0, [], [], []
        for seed in range(INSTANCES):
            rng = random.Random(1000 * n + seed)
            picks = rng.sample(graph.nodes(), 2 * n)
            requests = [Request(f"v{i:03d}", picks[i], picks[n + i]) for i in range(n)]
            result = plan_prioritized(graph, requests, seed=seed)
            times.append(result.planning_s)
            solved += result.ok
            attempts.append(result.attempts)
            conflicts += len(find_conflicts(result.paths.values()))
            pib = solve_pibt(graph, requests, seed=seed, max_ticks=PIBT_MAX_TICKS)
            p_times.append(pib.planning_s)
            p_pass_ms.append(pib.pass_ms_mean)
            p_solved += pib.reached
            p_conflicts += len(find_conflicts(pib.paths.values(), until_tick=pib.makespan_ticks() + 1))
            if pib.reached and result.ok:
                ratios_soc.append(pib.sum_of_costs_ticks() / sum(p.arrival for p in result.paths.values()))
                ratios_mk.append(pib.makespan_ticks() / result.makespan_ticks())
            print(f"  {n} vehicles, seed {seed}: SIPP {result.planning_s:.2f} s, attempts {result.attempts}, "
                  f"failed {len(result.failed)}; PIBT {pib.planning_s:.2f} s, reached {pib.reached}, "
                  f"makespan {pib.makespan_ticks()}", flush=True)
        rows.append(f"| {n} | {statistics.median(times):.3f} | {max(times):.3f} | {solved}/{INSTANCES} | "
                    f"{max(attempts)} | {conflicts} |")
        soc = f"{statistics.median(ratios_soc):.2f}" if ratios_soc else "-"
        mk = f"{statistics.median(ratios_mk):.2f}" if ratios_mk else "-"
        pibt_rows.append(f"| {n} | {statistics.median(p_times):.3f} | {max(p_times):.3f} | "
                         f"{statistics.median(p_pass_ms):.2f} | {p_solved}/{INSTANCES} | {soc} | {mk} | "
                         f"{len(ratios_soc)} | {p_conflicts} |")
    return rows, pibt_rows


def pibt_run_rows() -> list[str]:
    """The same hour with lifelong PIBT: a new random goal on arrival, 2 % of departures delayed 2-8 s."""
    graph = warehouse_graph(RUN_NODES, seed=1)
    rng = random.Random(1)
    starts = dict(zip([f"agv{i:02d}" for i in range(RUN_VEHICLES)], rng.sample(graph.nodes(), RUN_VEHICLES),
                      strict=True))
    stalls = [0]
    worst_task = [0]
    planner: Pibt

    given: dict[str, int] = {}

    def next_goal(vehicle: str, tick: int) -> str:
        worst_task[0] = max(worst_task[0], tick - given.get(vehicle, tick))
        given[vehicle] = tick
        taken = {planner.goal_of(v) for v in planner.vehicles}
        return rng.choice([n for n in graph.nodes() if n not in taken])

    def delay(vehicle: str, tick: int) -> int:
        if rng.random() < STALL_P:
            stalls[0] += 1
            return rng.randint(20, 80)
        return 0

    planner = Pibt(graph, starts, seed=1, next_goal=next_goal, departure_delay=delay)
    for v in planner.vehicles:
        planner.set_goal(v, next_goal(v, 0))
    ticks = round(RUN_S / graph.time.tick_s)
    t0 = time.perf_counter()
    planner.advance_to(ticks)
    wall_s = time.perf_counter() - t0
    paths = planner.paths()
    conflicts = find_conflicts(paths.values(), until_tick=ticks)
    kinds = {k: sum(c.kind == k for c in conflicts) for k in ("vertex", "swap", "follow")}
    return [
        f"| simulated time | {RUN_S:.0f} s ({ticks} ticks of {graph.time.tick_s} s) |",
        f"| vehicles, graph | {RUN_VEHICLES}, {len(graph.nodes())} nodes / {graph.lane_count()} lanes, "
        f"{len(bridges(graph))} bridges |",
        f"| tasks done | {planner.goals_reached} |",
        f"| node + edge conflicts (vertex, swaps, same-lane; `validate.find_conflicts`) | {len(conflicts)} "
        f"({kinds['vertex']}, {kinds['swap']}, {kinds['follow']}) |",
        "| deadlocks | no wait-for graph: each step re-decides every vehicle (a livelock would show below) |",
        f"| longest task (ticks from its goal given to reached) | {worst_task[0]} "
        f"({graph.time.seconds(worst_task[0]):.0f} s) |",
        f"| delayed departures (2-8 s) | {stalls[0]} |",
        f"| PIBT steps, mean time per step | {planner.passes}, {1e3 * planner.pass_s / max(1, planner.passes):.3f} ms "
        f"(whole hour {wall_s:.1f} s) |",
    ]


class Run:
    """The 1-hour run: plans executed tick by tick in the planned order at every node and lane."""

    def __init__(self, graph: LaneGraph, seed: int) -> None:
        self.graph, self.rng, self.table = graph, random.Random(seed), ReservationTable()
        self.tick = 0
        starts = self.rng.sample(graph.nodes(), RUN_VEHICLES)
        self.vehicles = [f"agv{i:02d}" for i in range(RUN_VEHICLES)]
        self.node_at = dict(zip(self.vehicles, starts, strict=True))
        self.path: dict[str, TimedPath] = {}
        self.idx: dict[str, int] = {}
        self.lane: dict[str, tuple[str, str, int, int]] = {}  # vehicle -> (from, to, depart, arrive)
        self.stall_until: dict[str, int] = {}
        self.goal: dict[str, str] = {}  # the task's destination
        self.task_since: dict[str, int] = {}
        self.retry_at: dict[str, int] = {}  # vehicles without a plan to their goal
        self.node_q: dict[str, list[tuple[int, str]]] = {}
        self.lane_q: dict[tuple[str, str], list[tuple[int, str]]] = {}
        self.plan_ms: list[float] = []
        self.tasks_done = self.conflicts = self.swaps = self.follows = 0
        self.deadlocks = self.resolved = self.unresolved = self.stalls = 0
        for v in self.vehicles:
            self.table.park(v, self.node_at[v], 0)
            self._adopt(v, self.table.path_of(v))  # type: ignore[arg-type]
        for v in self.vehicles:
            self._new_task(v)

    # --- plans and the execution order ------------------------------------------------------------

    def _adopt(self, v: str, path: TimedPath) -> None:
        for q in self.node_q.values():
            q[:] = [e for e in q if e[1] != v]
        for lq in self.lane_q.values():
            lq[:] = [e for e in lq if e[1] != v]
        self.path[v], self.idx[v] = path, 0
        for i, s in enumerate(path.steps):
            bisect.insort(self.node_q.setdefault(s.node, []), (-1 if i == 0 else s.arrive, v))
        for a, b, dep, _ in path.traversals():
            bisect.insort(self.lane_q.setdefault(lane_key(a, b), []), (dep, v))

    def _plan(self, v: str, goal: str) -> TimedPath | None:
        t0 = time.perf_counter()
        path = plan_path(self.graph, self.table, v, self.node_at[v], goal, self.tick)
        self.plan_ms.append(1e3 * (time.perf_counter() - t0))
        if path is not None:
            self.table.reserve(path)
            self._adopt(v, path)
        return path

    def _new_task(self, v: str) -> None:
        taken = set(self.goal.values()) | set(self.table.forever_holders())
        self.goal[v] = self.rng.choice([n for n in self.graph.nodes() if n not in taken])
        self.task_since[v] = self.tick
        if self._plan(v, self.goal[v]) is None:
            self.retry_at[v] = self.tick + RETRY_TICKS

    # --- one tick -----------------------------------------------------------------------------------

    def step(self) -> None:
        t = self.tick
        for v in self.vehicles:  # arrivals
            lane = self.lane.get(v)
            if lane is not None and lane[3] == t:
                del self.lane[v]
                self.lane_q[lane_key(lane[0], lane[1])].pop(0)
                self.idx[v] += 1
                self.node_at[v] = lane[1]
                if self.idx[v] == len(self.path[v].steps) - 1 and lane[1] == self.goal.get(v):
                    self.tasks_done += 1
                    del self.goal[v]
                    self._new_task(v)
                elif self.idx[v] == len(self.path[v].steps) - 1:  # reached a siding: try the task again
                    self.retry_at[v] = t
        waits = WaitForGraph()
        for v in self.vehicles:  # departures
            if v in self.lane:
                continue
            if v in self.retry_at:
                if t >= self.retry_at[v]:
                    if self._plan(v, self.goal[v]) is not None:
                        del self.retry_at[v]
                    else:
                        self.retry_at[v] = t + RETRY_TICKS
                if v in self.retry_at:
                    for b in blockers_of(self.graph, self.table, v, self.node_at[v], self.goal[v]):
                        waits.add(v, b)
                    continue
            path, i = self.path[v], self.idx[v]
            if i + 1 >= len(path.steps) or t < path.steps[i].depart or t < self.stall_until.get(v, 0):
                continue
            a, b = path.steps[i].node, path.steps[i + 1].node
            heads = [self.node_q[b][0][1], self.lane_q[lane_key(a, b)][0][1]]
            blocker = next((h for h in heads if h != v), None)
            if blocker is not None:
                waits.add(v, blocker)
                continue
            if self.rng.random() < STALL_P and v not in self.stall_until:
                self.stall_until[v] = t + self.rng.randint(20, 80)
                self.stalls += 1
                continue
            self.stall_until.pop(v, None)
            assert self.node_q[a][0][1] == v
            self.node_q[a].pop(0)
            self.lane[v] = (a, b, t, t + self.graph.travel_ticks(a, b))
        self._check(t)
        if t % RETRY_TICKS == 0:
            self._resolve(waits)
        if t % 600 == 0:
            self.table.prune(t)
        self.tick += 1

    def _check(self, t: int) -> None:
        """Independent of the plans: where everybody is at t and at t + 0.5."""
        for half in (False, True):
            nodes: dict[str, str] = {}
            lanes: dict[tuple[str, str], tuple[str, str]] = {}
            for v in self.vehicles:
                lane = self.lane.get(v)
                on_lane = lane is not None and (lane[2] <= t if half else lane[2] < t)
                if not on_lane:
                    node = lane[0] if lane is not None else self.node_at[v]
                    if nodes.setdefault(node, v) != v:
                        self.conflicts += 1
                    continue
                assert lane is not None
                other = lanes.setdefault(lane_key(lane[0], lane[1]), (v, lane[0]))
                if other[0] != v:
                    self.conflicts += 1
                    self.swaps += other[1] != lane[0]
                    self.follows += other[1] == lane[0]

    def _resolve(self, waits: WaitForGraph) -> None:
        for cycle in waits.deadlocks():
            self.deadlocks += 1
            if any(v in self.lane for v in cycle):
                self.unresolved += 1
                continue
            needed = set(self.goal.values()) | {self.node_at[v] for v in self.vehicles}
            for v in cycle:
                route = self.graph.ticks_to(self.goal.get(v, self.node_at[v]))
                needed |= {n for n in route if route[n] + self.graph.ticks_to(self.node_at[v]).get(n, 0)
                           <= route.get(self.node_at[v], 0)}  # nodes on its shortest routes
            priority = {v: self.task_since[v] for v in cycle}  # older task first: larger number gives way
            res = resolve_deadlock(self.graph, self.table, cycle, priority, self.node_at, self.tick, needed)
            if res is None:
                self.unresolved += 1
                continue
            self.resolved += 1
            self.retry_at.pop(res.vehicle, None)
            self._adopt(res.vehicle, res.path)
            if len(res.path.steps) == 1:
                self.retry_at[res.vehicle] = self.tick


def run_rows() -> tuple[list[str], Run]:
    graph = warehouse_graph(RUN_NODES, seed=1)
    run = Run(graph, seed=1)
    ticks = round(RUN_S / graph.time.tick_s)
    for k in range(ticks):
        run.step()
        if k % 6000 == 0:
            print(f"  run: {graph.time.seconds(k):.0f} s, tasks {run.tasks_done}, conflicts {run.conflicts}, "
                  f"deadlocks {run.deadlocks}", flush=True)
    ms = sorted(run.plan_ms)
    still_waiting = len(run.retry_at)
    rows = [
        f"| simulated time | {RUN_S:.0f} s ({ticks} ticks of {graph.time.tick_s} s) |",
        f"| vehicles, graph | {RUN_VEHICLES}, {len(graph.nodes())} nodes / {graph.lane_count()} lanes |",
        f"| tasks done | {run.tasks_done} |",
        f"| node + edge conflicts (swaps, same-lane) | {run.conflicts} ({run.swaps}, {run.follows}) |",
        f"| deadlocks detected / resolved / unresolved | {run.deadlocks} / {run.resolved} / {run.unresolved} |",
        f"| vehicles still without a plan at the end | {still_waiting} |",
        f"| delayed departures (2-8 s) | {run.stalls} |",
        f"| SIPP calls, time p50 / p99 / max | {len(ms)}, {statistics.median(ms):.2f} / "
        f"{ms[int(0.99 * (len(ms) - 1))]:.2f} / {ms[-1]:.2f} ms |",
    ]
    return rows, run


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    t0 = time.perf_counter()
    print("planning", flush=True)
    plan, pibt_plan = planning_rows()
    print("1-hour run", flush=True)
    run, _ = run_rows()
    print("1-hour run, PIBT", flush=True)
    pibt_run = pibt_run_rows()
    body = "\n".join([
        "Command: `.venv/bin/python bench/traffic_benchmark.py --write` (fleet_manager/planning: SIPP, "
        "prioritised planning, decision 39; PIBT, decision 45; 0.1 s ticks, 1 m/s; wall-clock times on this "
        "machine).",
        "",
        f"Planning on the 1,000-node warehouse graph (`warehouse_graph(1000, seed=0)`, "
        f"{len(bridges(warehouse_graph(1000, seed=0)))} bridges), {INSTANCES} seeded "
        "instances per size, random distinct starts and goals. Prioritised SIPP:",
        "",
        "| vehicles | time p50 (s) | time max (s) | all planned | max attempts | conflicts (checker) |",
        "| ---: | ---: | ---: | ---: | ---: | ---: |",
        *plan,
        "",
        f"PIBT on the same instances (synchronous steps, each as long as its longest lane; gives up after "
        f"{PIBT_MAX_TICKS} ticks); sum of costs and makespan as ratios PIBT / SIPP over the instances both solve:",
        "",
        "| vehicles | time p50 (s) | time max (s) | per step (ms) | all at goal | SoC ratio | makespan ratio "
        "| both solved | conflicts (checker) |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
        *pibt_plan,
        "",
        "1-hour simulated run, new random goal on arrival, executed in the planned order with delays (SIPP):",
        "",
        "| | |",
        "| --- | --- |",
        *run,
        "",
        "The same hour with lifelong PIBT (same graph, seed, vehicle count and delay rule):",
        "",
        "| | |",
        "| --- | --- |",
        *pibt_run,
        "",
        f"Whole benchmark: {time.perf_counter() - t0:.0f} s.",
    ])
    print(body)
    if args.write:
        print(f"updated {write_section('traffic', 'Traffic planning (issue 6)', body)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
