"""Timing of the onboard rate groups (PX4's perf counters, ros2_control's execution-time statistics).

Each group measures two things per run:

- its execution time on the wall clock (perf_counter_ns): count, mean, p50, p99, max, and overruns
  (execution longer than the group's deadline);
- its period, start to start, on two clocks: the clock the group is scheduled by (`now_us`: exact in
  the lockstep bench, the real clock in a real-time bench) and the wall clock. The period error is the
  actual period minus the nominal one (p50, p99, min, max), and a start is late when its period error
  exceeds the group's deadline: the run began after the moment by which it should have finished.

Memory is fixed: every statistic comes from a `LogHistogram` (log-linear buckets as HdrHistogram's, a
fixed array however long the run), not from a list of samples (a 10-minute run at 200 Hz would be
120,000 samples per statistic and group). Count, mean, min and max are exact; a percentile is the
bucket holding the nearest-rank sample, reported as the bucket's middle: within 0.4 % of the sample,
exact below 256 ns and for values that are all equal (0 in lockstep).
"""

from __future__ import annotations

import math
import time
from array import array
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from interfaces.rates import RateGroup
from interfaces.vda5050 import ErrorReference, InfoLevel, Information

SUB_BITS = 8  # buckets are exact below 2**8 and 2**-7 of their value wide above
MAX_BITS = 43  # magnitudes up to 2**43 ns (2.4 h); larger ones fall in the top bucket (max stays exact)
_HALF = 1 << (SUB_BITS - 1)
_BUCKETS = (MAX_BITS - SUB_BITS + 2) * _HALF  # per sign: 4,736 (37 KiB of counts per sign)
INFO_TYPE = "rateGroupTiming"
INFORMATION_INTERVAL_US = 10_000_000  # the state carries the timing entries at most once per 10 s


def _bucket(magnitude: int) -> int:
    """Index of a non-negative value: itself below 2**SUB_BITS, then SUB_BITS significant bits."""
    bits = magnitude.bit_length()
    if bits <= SUB_BITS:
        return magnitude
    if bits > MAX_BITS:
        return _BUCKETS - 1
    shift = bits - SUB_BITS
    return shift * _HALF + (magnitude >> shift)


def _bucket_middle(index: int) -> float:
    if index < 1 << SUB_BITS:
        return float(index)
    shift = index // _HALF - 1
    mantissa = index - shift * _HALF
    return float((mantissa << shift) + ((1 << shift) - 1) / 2.0)


class LogHistogram:
    """Signed integer samples (ns) in a fixed set of buckets: exact count, sum, min and max; percentiles
    to the bucket (relative width 2**-(SUB_BITS - 1))."""

    def __init__(self) -> None:
        # Negative values mirror the positive buckets below index _BUCKETS, so index order is value order.
        self._counts = array("q", bytes(8 * 2 * _BUCKETS))
        self.count = 0
        self.sum = 0
        self.min = 0
        self.max = 0

    def record(self, value: int) -> None:
        index = _BUCKETS + _bucket(value) if value >= 0 else _BUCKETS - _bucket(-value)
        self._counts[index] += 1
        if self.count == 0:
            self.min = self.max = value
        elif value < self.min:
            self.min = value
        elif value > self.max:
            self.max = value
        self.count += 1
        self.sum += value

    @property
    def mean(self) -> float:
        return self.sum / self.count if self.count else 0.0

    def percentile(self, q: float) -> float:
        """The q-th percentile (nearest rank): the exact min and max at the ends, else the middle of the
        sample's bucket, clamped to them; 0.0 when empty."""
        if not 0.0 <= q <= 100.0:
            raise ValueError(f"percentile must be in [0, 100], got {q}")
        if not self.count:
            return 0.0
        rank = max(1, math.ceil(round(q * self.count / 100.0, 9)))  # round: 99.9 % of 120,000 is 119,880
        if rank == 1 or self.min == self.max:  # all equal: the scheduled clock in lockstep, at no cost
            return float(self.min)
        if rank == self.count:
            return float(self.max)
        cumulative = np.cumsum(np.frombuffer(self._counts, dtype=np.int64))
        index = int(np.searchsorted(cumulative, rank))
        value = _bucket_middle(index - _BUCKETS) if index >= _BUCKETS else -_bucket_middle(_BUCKETS - index)
        return min(max(value, float(self.min)), float(self.max))


def _us(ns: float) -> float:
    return round(ns / 1000.0, 2)


class PeriodStats:
    """Start-to-start intervals on one clock, against the nominal period and the deadline."""

    def __init__(self, period_ns: int, deadline_ns: int) -> None:
        self.period_ns = period_ns
        self.deadline_ns = deadline_ns
        self.error_ns = LogHistogram()
        self.late = 0
        self._last_start_ns: int | None = None

    def start(self, start_ns: int) -> None:
        if self._last_start_ns is not None:
            error = start_ns - self._last_start_ns - self.period_ns
            self.error_ns.record(error)
            if error > self.deadline_ns:
                self.late += 1
        self._last_start_ns = start_ns

    def summary(self) -> dict[str, Any]:
        e = self.error_ns
        return {
            "count": e.count, "nominal_us": _us(self.period_ns), "late": self.late,
            "error_p50_us": _us(e.percentile(50)), "error_p99_us": _us(e.percentile(99)),
            "error_min_us": _us(e.min), "error_max_us": _us(e.max),
        }


class PhaseTimer:
    """Where one group's runs spend their time: the wall time of each named phase (a histogram each) and
    the slowest run's phases on the wall and the thread's CPU clock, which tells a long run's own work
    (CPU) from time the thread was not running. `begin`, then `mark(phase)` at each phase's end, then
    `end()`; a phase not marked in a run is not recorded for it."""

    def __init__(self, phases: tuple[str, ...]) -> None:
        self.phases = phases
        self.wall_ns = {name: LogHistogram() for name in phases}
        self._marks: list[tuple[str, int, int]] = []
        self._t0 = self._c0 = 0
        self.slowest_ns = -1
        self.slowest: dict[str, tuple[int, int]] = {}  # phase -> (wall ns, CPU ns) of the slowest run
        self.slowest_at_us: int | None = None

    def begin(self) -> None:
        self._marks.clear()
        self._t0, self._c0 = time.perf_counter_ns(), time.thread_time_ns()

    def mark(self, phase: str) -> None:
        self._marks.append((phase, time.perf_counter_ns(), time.thread_time_ns()))

    def end(self, now_us: int) -> None:
        t, c = self._t0, self._c0
        spans = []
        for phase, t1, c1 in self._marks:
            spans.append((phase, t1 - t, c1 - c))
            self.wall_ns[phase].record(t1 - t)
            t, c = t1, c1
        total = t - self._t0
        if total > self.slowest_ns:
            self.slowest_ns = total
            self.slowest = {phase: (wall, cpu) for phase, wall, cpu in spans}
            self.slowest_at_us = now_us

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            name: {"count": h.count, "p50_us": _us(h.percentile(50)), "p99_us": _us(h.percentile(99)),
                   "max_us": _us(h.max)} for name, h in self.wall_ns.items() if h.count}
        if self.slowest_at_us is not None:
            out["slowest_run"] = {"at_s": round(self.slowest_at_us / 1e6, 3), "total_us": _us(self.slowest_ns),
                                  "phases": {name: {"wall_us": _us(wall), "cpu_us": _us(cpu)}
                                             for name, (wall, cpu) in self.slowest.items()}}
        return out


class GroupTimer:
    def __init__(self, group: RateGroup) -> None:
        self.group = group
        self.deadline_ns = round(group.period_us * 1000 * group.deadline_fraction)
        self.execution_ns = LogHistogram()
        self.overruns = 0
        period_ns = group.period_us * 1000
        self.scheduled_period = PeriodStats(period_ns, self.deadline_ns)  # on now_us, the group's own clock
        self.wall_period = PeriodStats(period_ns, self.deadline_ns)  # on perf_counter_ns
        # The last completed run, for a bench that adds up the groups of one cycle.
        self.last_now_us: int | None = None
        self.last_elapsed_ns = 0

    def run(self, task: Callable[[int], None], now_us: int) -> None:
        start = time.perf_counter_ns()
        task(now_us)
        elapsed = time.perf_counter_ns() - start
        # Book-keeping after the task: a run that raised counts for nothing.
        self.scheduled_period.start(now_us * 1000)
        self.wall_period.start(start)
        self.execution_ns.record(elapsed)
        if elapsed > self.deadline_ns:
            self.overruns += 1
        self.last_now_us = now_us
        self.last_elapsed_ns = elapsed

    @property
    def count(self) -> int:
        return self.execution_ns.count

    @property
    def total_s(self) -> float:
        return self.execution_ns.sum / 1e9

    def summary(self) -> dict[str, Any]:
        """Execution time (wall clock) and the period on both clocks."""
        s = self.execution_ns
        if not s.count:
            return {"count": 0, "overruns": 0}
        return {
            "rate_hz": self.group.rate_hz,
            "deadline_us": self.deadline_ns / 1000.0,
            "count": s.count,
            "overruns": self.overruns,
            "mean_us": _us(s.mean),
            "p50_us": _us(s.percentile(50)),
            "p99_us": _us(s.percentile(99)),
            "max_us": _us(s.max),
            "period_scheduled_clock": self.scheduled_period.summary(),
            "period_wall_clock": self.wall_period.summary(),
        }

    def information(self, wall_clock: bool = False) -> Information:
        """A VDA 5050 `information` entry for the state: the period on the scheduled clock, and with
        `wall_clock` the execution time and the wall-clock period too (which differ from run to run, so
        a lockstep run leaves them out of its messages; decision 33)."""
        p = self.scheduled_period.summary()
        refs: dict[str, object] = {
            "rateGroup": self.group.name, "rateHz": self.group.rate_hz, "deadlineUs": self.deadline_ns / 1000.0,
            "periods": p["count"], "nominalPeriodUs": p["nominal_us"], "latePeriods": p["late"],
            "periodErrorP50Us": p["error_p50_us"], "periodErrorP99Us": p["error_p99_us"],
            "periodErrorMaxUs": p["error_max_us"],
        }
        description = (f"{self.group.name}: {p['count']} periods, error p50 {p['error_p50_us']:g} / p99 "
                       f"{p['error_p99_us']:g} / max {p['error_max_us']:g} us, {p['late']} late")
        if wall_clock:
            s, w = self.execution_ns, self.wall_period.summary()
            refs |= {
                "runs": s.count, "overruns": self.overruns, "executionP50Us": _us(s.percentile(50)),
                "executionP99Us": _us(s.percentile(99)), "executionMaxUs": _us(s.max),
                "wallPeriodErrorP50Us": w["error_p50_us"], "wallPeriodErrorP99Us": w["error_p99_us"],
                "wallPeriodErrorMaxUs": w["error_max_us"], "wallLatePeriods": w["late"],
            }
            description += (f"; execution p99 {_us(s.percentile(99)):g} / max {_us(s.max):g} us, "
                            f"{self.overruns} overruns")
        return Information(INFO_TYPE, InfoLevel.INFO, description,
                           [ErrorReference(key, str(value)) for key, value in refs.items()])


def rate_group_information(timers: Iterable[GroupTimer], now_us: int,
                           last_state_us: int | None) -> list[Information] | None:
    """The state's `information`: one entry per group when due (`information_due`), else None (the
    field left out). Scheduled-clock figures only, so a lockstep run's messages repeat (decision 33)."""
    return [t.information() for t in timers] if information_due(now_us, last_state_us) else None


def information_due(now_us: int, last_state_us: int | None, interval_us: int = INFORMATION_INTERVAL_US) -> bool:
    """Whether a state sent at now_us carries the timing entries: the first state, and the first one in
    each new interval since the previous state (at most one state per interval, and no state needed
    to keep count: the previous state's time tells)."""
    return last_state_us is None or now_us // interval_us != last_state_us // interval_us
