"""Execution-time accounting of the onboard rate groups (PX4's perf counters, ros2_control's
'execution time' statistics): count, mean, p50, p99, max, and overruns of each group's deadline."""

from __future__ import annotations

import time
from array import array
from collections.abc import Callable
from typing import Any

import numpy as np

from interfaces.rates import RateGroup


class GroupTimer:
    def __init__(self, group: RateGroup) -> None:
        self.group = group
        self.deadline_ns = round(group.period_us * 1000 * group.deadline_fraction)
        self._samples_ns = array("q")
        self.overruns = 0

    def run(self, task: Callable[[int], None], now_us: int) -> None:
        start = time.perf_counter_ns()
        task(now_us)
        elapsed = time.perf_counter_ns() - start
        self._samples_ns.append(elapsed)
        if elapsed > self.deadline_ns:
            self.overruns += 1

    @property
    def count(self) -> int:
        return len(self._samples_ns)

    @property
    def total_s(self) -> float:
        return float(sum(self._samples_ns)) / 1e9

    def summary(self) -> dict[str, Any]:
        if not self._samples_ns:
            return {"count": 0, "overruns": 0}
        s = np.frombuffer(self._samples_ns, dtype=np.int64) / 1000.0
        return {
            "rate_hz": self.group.rate_hz,
            "deadline_us": self.deadline_ns / 1000.0,
            "count": int(s.size),
            "overruns": self.overruns,
            "mean_us": round(float(s.mean()), 2),
            "p50_us": round(float(np.percentile(s, 50)), 2),
            "p99_us": round(float(np.percentile(s, 99)), 2),
            "max_us": round(float(s.max()), 2),
        }
