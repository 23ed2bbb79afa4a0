"""Steps every rate group of `RATE_GROUPS` on the simulated clock.

All periods are whole microseconds; the scheduler walks time in steps of their greatest common
divisor and, at each instant, runs the groups that are due in table order, each group's tasks in the
order they were added. Each task's wall-clock time is accounted per node for the bench's breakdown.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from hil.sim_clock import SimClock
from interfaces.rates import RateGroup


@dataclass
class NodeTiming:
    calls: int = 0
    wall_ns: int = 0


@dataclass
class _Task:
    node: str  # who runs it, for the timing breakdown: "plant", "agv1.firmware", "agv1.onboard", ...
    run: Callable[[int], None]
    timing: NodeTiming


@dataclass
class LockstepScheduler:
    clock: SimClock
    groups: Sequence[RateGroup]
    _tasks: dict[str, list[_Task]] = field(default_factory=dict)
    timing: dict[str, NodeTiming] = field(default_factory=dict)
    steps: int = 0

    def add(self, group: str, node: str, task: Callable[[int], None]) -> None:
        if group not in {g.name for g in self.groups}:
            raise KeyError(f"no rate group {group!r} in the table")
        timing = self.timing.setdefault(f"{node}:{group}", NodeTiming())
        self._tasks.setdefault(group, []).append(_Task(node, task, timing))

    @property
    def tick_us(self) -> int:
        return math.gcd(*(g.period_us for g in self.groups))

    def run_until(self, end_us: int, should_stop: Callable[[int], bool] = lambda _t: False) -> int:
        """Run from the present instant (inclusive) up to end_us (exclusive) or until should_stop(t)
        says so after an instant. Returns the instant at which it stopped."""
        tick = self.tick_us
        schedule = [(g.period_us, self._tasks.get(g.name, [])) for g in self.groups]
        t = self.clock.now_us()
        perf = time.perf_counter_ns
        while t < end_us:
            self.clock.advance_to(t)
            for period, tasks in schedule:
                if t % period:
                    continue
                for task in tasks:
                    start = perf()
                    task.run(t)
                    task.timing.wall_ns += perf() - start
                    task.timing.calls += 1
            self.steps += 1
            t += tick
            if should_stop(t - tick):
                break
        self.clock.advance_to(t)
        return t
