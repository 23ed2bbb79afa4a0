"""PIBT (Okumura et al. 2019/2022: Priority Inheritance with Backtracking) on a `LaneGraph`, one-shot and
lifelong.

PIBT decides one step at a time for every vehicle, highest priority first: a vehicle takes the free
neighbour (or its own node) closest to its goal; when that node holds a vehicle that has not decided yet,
that vehicle inherits the priority and must move away first (recursively), and when it cannot, the
asker backtracks to its next candidate. Priorities are dynamic: the time elapsed since the vehicle last
stood on its goal, so a vehicle that keeps being pushed aside rises until it is the one that pushes.

Lanes take several ticks (`TimeModel`), PIBT's steps are unit steps. The mapping (decision 45): one
PIBT step is one lane (or a wait) for every vehicle, and the steps are synchronous: all vehicles decide
together, and the next step starts when the last move of this one has arrived (the step lasts as long
as its longest lane; who arrives earlier waits on its node). PIBT's configurations are then exactly
those of its unit-step model, with its rules and arguments; a cheaper asynchronous variant (each
vehicle re-decided as soon as it arrives, committed to its lane meanwhile) was tried and livelocked:
vehicles of different lane lengths undo each other's passing manoeuvres. A vehicle in a protective
stop (`pin`, `departure_delay`) is a fixed obstacle for the steps it misses. Conflicts, checked by
`validate.find_conflicts` in the tests and the benchmark:
- no vertex conflict: PIBT gives every node at most one vehicle per step;
- no lane conflict: a vehicle may not move onto the node of a vehicle that moves onto its own (a swap
  over one lane), and a lane is driven only from one of its end nodes to the other, both held by it;
- following into a node vacated in the same step is allowed: the leaver holds it up to and including
  its departure tick, the follower arrives at least one tick later (`reservations`' semantics).
Additions to the textbook algorithm: LaCAM*'s swap (Okumura 2024) for two vehicles that must pass each
other in a corridor, a pushed vehicle that first steps off its pusher's way, and random tie-breaks drawn
at each decision (seeded). Reachability (every vehicle reaches its goal at some time; in lifelong mode
every goal is reached) is PIBT's theorem for graphs in which every pair of adjacent nodes lies on a
cycle, i.e. with no bridge (`bridges`). One-shot PIBT does not promise that all vehicles stand on their
goals at once: on dense instances it can livelock (`PibtResult.reached` is then False).
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from fleet_manager.planning.lane_graph import FOREVER, LaneGraph
from fleet_manager.planning.prioritized import Request
from fleet_manager.planning.reservations import Step, TimedPath


@dataclass(frozen=True)
class Move:
    vehicle: str
    from_node: str
    to_node: str
    depart: int  # tick
    arrive: int  # tick


# A goal for a vehicle that has just reached its last one (lifelong mode): (vehicle, tick) -> node or None.
GoalSource = Callable[[str, int], str | None]
# Delay in ticks before a vehicle may start the move PIBT gave it (a protective stop): 0 lets it go.
DepartureDelay = Callable[[str, int], int]


class Pibt:
    """The PIBT state of a fleet: who stands or drives where, goals, priorities, the timed paths so far."""

    def __init__(
        self,
        graph: LaneGraph,
        starts: Mapping[str, str],
        goals: Mapping[str, str] | None = None,
        seed: int = 0,
        start_tick: int = 0,
        next_goal: GoalSource | None = None,
        departure_delay: DepartureDelay | None = None,
    ) -> None:
        if len(set(starts.values())) != len(starts):
            raise ValueError("two vehicles share a start node")
        for v, n in [*starts.items(), *(goals or {}).items()]:
            if not graph.has_node(n):
                raise ValueError(f"vehicle {v}: node {n!r} is not in the graph")
        self.graph = graph
        self.tick = start_tick
        self.vehicles = sorted(starts)
        self.next_goal, self.departure_delay = next_goal, departure_delay
        self._rng = random.Random(seed)
        self._node = dict(starts)  # where it stands, or the far node of the lane it drives (claimed)
        self._arrive = dict.fromkeys(self.vehicles, start_tick)  # > tick while driving
        self._pinned_until = dict.fromkeys(self.vehicles, start_tick)
        self._goal = {v: (goals or {}).get(v, starts[v]) for v in self.vehicles}
        self._since = dict.fromkeys(self.vehicles, start_tick)  # last tick on its goal (or given it)
        self._tie = {v: self._rng.random() for v in self.vehicles}
        self._steps: dict[str, list[list[int | str]]] = {v: [[starts[v], start_tick, FOREVER]] for v in self.vehicles}
        self._en_route: set[str] = set()  # moves whose arrival has not been handled yet
        self._dirty = True
        self.moves: list[Move] = []
        self.goals_reached = 0  # lifelong: goals reached and replaced by `next_goal`
        self.passes = 0
        self.pass_s = 0.0
        for v in self.vehicles:
            if starts[v] not in graph.ticks_to(self._goal[v]):
                raise ValueError(f"vehicle {v}: goal {self._goal[v]} cannot be reached from {starts[v]}")

    # --- queries -------------------------------------------------------------------------------------

    def node_of(self, vehicle: str) -> str:
        """The node it stands on, or the one it is driving to."""
        return self._node[vehicle]

    def goal_of(self, vehicle: str) -> str:
        return self._goal[vehicle]

    def driving(self, vehicle: str) -> bool:
        return self._arrive[vehicle] > self.tick

    def all_at_goal(self) -> bool:
        return all(self._node[v] == self._goal[v] and not self.driving(v) for v in self.vehicles)

    def elapsed_ticks(self, vehicle: str) -> int:
        """Ticks since it last stood on its goal (or got it): its priority; 0 on its goal."""
        if self._node[vehicle] == self._goal[vehicle] and not self.driving(vehicle):
            return 0
        return self.tick - self._since[vehicle]

    def paths(self) -> dict[str, TimedPath]:
        """Every vehicle's timed path so far; the last step lasts for ever (where it stands or drives to)."""
        return {v: TimedPath(v, tuple(Step(str(n), int(a), int(d)) for n, a, d in s)) for v, s in self._steps.items()}

    def next_event_tick(self) -> int:
        """The first tick at which a step could decide something new (the present one when it is due)."""
        last_arrival = max(self._arrive.values(), default=self.tick)
        if last_arrival > self.tick:
            return last_arrival  # a step ends when every move of it has arrived
        if self._dirty:
            return self.tick
        return min((t for t in self._pinned_until.values() if t >= self.tick), default=FOREVER)

    # --- changes -------------------------------------------------------------------------------------

    def set_goal(self, vehicle: str, goal: str) -> None:
        if goal not in self.graph.ticks_to(goal) or self._node[vehicle] not in self.graph.ticks_to(goal):
            raise ValueError(f"vehicle {vehicle}: goal {goal!r} cannot be reached")
        self._goal[vehicle], self._since[vehicle] = goal, self.tick
        self._dirty = True

    def pin(self, vehicle: str, until_tick: int) -> None:
        """It may not start a move before `until_tick` (a protective stop); it stays an obstacle meanwhile."""
        self._pinned_until[vehicle] = max(self._pinned_until[vehicle], until_tick)
        self._dirty = True

    def advance_to(self, tick: int) -> None:
        """Step up to (not including) `tick`, skipping the ticks at which nothing can change."""
        while self.tick < tick:
            nxt = self.next_event_tick()
            if nxt > self.tick:
                self.tick = min(nxt, tick)
                continue
            self.step()

    def step(self) -> list[Move]:
        """Decide and start the moves of tick `self.tick`, then go to the next tick."""
        t = self.tick
        for v in self.vehicles:
            if self._pinned_until[v] == t:
                self._dirty = True
            if v in self._en_route and self._arrive[v] <= t:  # arrived (perhaps in a skipped tick)
                self._en_route.discard(v)
                self._dirty = True
                if self._node[v] == self._goal[v]:
                    self._since[v] = self._arrive[v]
                    new = self.next_goal(v, t) if self.next_goal is not None else None
                    if new is not None:
                        self.goals_reached += 1
                        self.set_goal(v, new)
        started: list[Move] = []
        if self._dirty and not any(self._arrive[v] > t for v in self.vehicles):
            started = self._decide(t)
            # Decide again next time unless all stand still on their goals (nothing else can change).
            self._dirty = bool(started) or not all(self._node[v] == self._goal[v] for v in self.vehicles)
        self.tick = t + 1
        return started

    # --- PIBT ----------------------------------------------------------------------------------------

    def _decide(self, t: int) -> list[Move]:
        t0 = time.perf_counter()
        checked: set[str] = set()  # vehicles whose departure this tick passed `departure_delay`
        while True:
            nxt = self._pass(t)
            going = [v for v in self.vehicles if nxt[v] != self._node[v]]
            delayed = False
            if self.departure_delay is not None:
                for v in going:
                    if v in checked:
                        continue
                    checked.add(v)
                    delay = self.departure_delay(v, t)
                    if delay > 0:
                        self._pinned_until[v] = t + delay
                        delayed = True
            if not delayed:
                break  # otherwise decide the tick again with the stopped vehicles as obstacles
        started = []
        for v in going:
            a, b = self._node[v], nxt[v]
            arrive = t + self.graph.travel_ticks(a, b)
            if a == self._goal[v]:
                self._since[v] = t  # pushed off its goal: its elapsed time counts from now
            self._node[v], self._arrive[v] = b, arrive
            self._en_route.add(v)
            self._steps[v][-1][2] = t
            self._steps[v].append([b, arrive, FOREVER])
            started.append(Move(v, a, b, t, arrive))
        self.moves.extend(started)
        self.passes += 1
        self.pass_s += time.perf_counter() - t0
        return started

    def _pass(self, t: int) -> dict[str, str]:
        occupant = {n: v for v, n in self._node.items()}
        nxt: dict[str, str] = {}
        taken: dict[str, str] = {}  # node -> vehicle that will be there next tick
        free: list[str] = []
        for v in self.vehicles:
            if self._arrive[v] > t or self._pinned_until[v] > t:
                nxt[v] = self._node[v]  # committed to its lane, or stopped: an obstacle for this pass
                taken[self._node[v]] = v
            else:
                free.append(v)

        def key(v: str) -> tuple[bool, int, float]:
            return (self._node[v] == self._goal[v], self._since[v], -self._tie[v])

        def rank(v: str, n: str) -> float:
            return self._rng.random()  # drawn anew at each decision: fixed tie-breaks can make a livelock periodic

        moves, goal_of = self.graph.moves, self._goal

        def others(at: str, came_from: str) -> tuple[int, str | None]:
            """Ways on from `at` other than back to `came_from` or into a dead end its vehicle has as goal."""
            n, way = 0, None
            for u, _ in moves(at):
                k = occupant.get(u)
                if u == came_from or (len(moves(u)) == 1 and k is not None and goal_of[k] == u):
                    continue
                n, way = n + 1, u
            return n, way

        def swap_required(pusher: str, puller: str, at_pusher: str, at_puller: str) -> bool:
            """Would `pusher` have to push `puller` along a corridor with no place for them to pass?"""
            d_push, d_pull = self.graph.ticks_to(goal_of[pusher]), self.graph.ticks_to(goal_of[puller])
            a, b = at_pusher, at_puller
            while d_push[b] < d_push[a]:
                n, way = others(b, a)
                if n >= 2:
                    return False  # a junction ahead: they can pass there
                if n == 0 or way is None:
                    break
                a, b = b, way
            return d_pull[a] < d_pull[b] and (d_push[a] == 0 or d_push[b] < d_push[a])

        def swap_possible(at_pusher: str, at_puller: str) -> bool:
            """Is there a junction behind `at_puller` (walking away from `at_pusher`) to pass at?"""
            a, b = at_pusher, at_puller
            while b != at_pusher:
                n, way = others(b, a)
                if n >= 2:
                    return True
                if n == 0 or way is None:
                    return False
                a, b = b, way
            return False

        def swap_partner(v: str, best: str) -> str | None:
            here = self._node[v]
            j = occupant.get(best)
            if (j is not None and j != v and j not in nxt and swap_required(v, j, here, best)
                    and swap_possible(best, here)):
                return j
            if best != here:  # one behind that would have to pass `v` in a corridor (push and swap's clear)
                for u, _ in moves(here):
                    k = occupant.get(u)
                    if (k is not None and k not in nxt and best != self._node[k]
                            and swap_required(k, v, here, best) and swap_possible(best, here)):
                        return k
            return None

        def pibt(v: str, pusher: str | None) -> bool:
            here = self._node[v]
            dist = self.graph.ticks_to(goal_of[v])
            cands = [here, *(m for m, _ in moves(here))]
            if pusher is None:
                cands.sort(key=lambda n: (dist[n], n in occupant and n != here, rank(v, n)))
            else:
                # Pushed: first step off the pusher's way (a node it does not get closer to its goal
                # through), so that two vehicles in one aisle do not push each other to and fro.
                way = self.graph.ticks_to(goal_of[pusher])
                cands.sort(key=lambda n: (way[n] < way[here], dist[n], n in occupant and n != here, rank(v, n)))
            # Swap (Okumura 2024, LaCAM*'s PIBT): two vehicles that must pass each other in a corridor
            # both walk back to a junction, `v` first, pulling the other behind it.
            partner = swap_partner(v, cands[0])
            if partner is not None:
                cands.reverse()
            for i, c in enumerate(cands):
                if c in taken:
                    continue
                other = occupant.get(c)
                if other is not None and other != v and nxt.get(other) == here:
                    continue  # it comes to `here`: a swap over one lane
                taken[c], nxt[v] = v, c
                if other is not None and other != v and other not in nxt and not pibt(other, v):
                    continue  # it could not make room: try the next candidate
                if i == 0 and partner is not None and partner not in nxt and here not in taken:
                    taken[here], nxt[partner] = partner, here  # pull the partner along
                return True
            taken[here], nxt[v] = v, here  # nowhere to go: stay (the pusher backtracks)
            return False

        for v in sorted(free, key=key):
            if v not in nxt:
                pibt(v, None)
        return nxt


@dataclass
class PibtResult:
    paths: dict[str, TimedPath]
    reached: bool  # every vehicle on its goal at the end
    ticks: int  # the tick at which the last vehicle reached its goal for good (or the limit)
    planning_s: float
    passes: int
    pass_ms_mean: float

    def sum_of_costs_ticks(self) -> int:
        return sum(p.arrival for p in self.paths.values())

    def makespan_ticks(self) -> int:
        return max((p.arrival for p in self.paths.values()), default=0)


def solve_pibt(
    graph: LaneGraph, requests: Sequence[Request], seed: int = 0, start_tick: int = 0, max_ticks: int = 200_000,
) -> PibtResult:
    """One-shot: run PIBT from the starts until every vehicle stands on its goal (or `max_ticks` pass)."""
    if len(set(r.goal for r in requests)) != len(requests):
        raise ValueError("two vehicles share a goal node")
    t0 = time.perf_counter()
    p = Pibt(graph, {r.vehicle: r.start for r in requests}, {r.vehicle: r.goal for r in requests}, seed, start_tick)
    while not p.all_at_goal() and p.tick < start_tick + max_ticks:
        nxt = p.next_event_tick()
        if nxt > p.tick:
            p.tick = min(nxt, start_tick + max_ticks)
            continue
        p.step()
    paths = p.paths()
    return PibtResult(paths, p.all_at_goal(), max((x.arrival for x in paths.values()), default=start_tick),
                      time.perf_counter() - t0, p.passes, 1e3 * p.pass_s / max(1, p.passes))


def bridges(graph: LaneGraph) -> list[tuple[str, str]]:
    """Lanes that lie on no cycle (Tarjan, iterative). PIBT's reachability needs none."""
    order: dict[str, int] = {}
    low: dict[str, int] = {}
    found: list[tuple[str, str]] = []
    for root in graph.nodes():
        if root in order:
            continue
        order[root] = low[root] = len(order)
        stack: list[tuple[str, str | None, int]] = [(root, None, 0)]
        while stack:
            node, parent, i = stack.pop()
            moves = graph.moves(node)
            if i < len(moves):
                stack.append((node, parent, i + 1))
                nb = moves[i][0]
                if nb == parent:
                    continue  # lanes are simple (one per node pair): skipping the parent is exact
                if nb in order:
                    low[node] = min(low[node], order[nb])
                else:
                    order[nb] = low[nb] = len(order)
                    stack.append((nb, node, 0))
            elif parent is not None:
                low[parent] = min(low[parent], low[node])
                if low[node] > order[parent]:
                    found.append((parent, node) if parent <= node else (node, parent))
    return sorted(found)
