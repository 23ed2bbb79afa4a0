"""GroupTimer: execution-time counts, overruns of the group's deadline and the summary statistics."""

from __future__ import annotations

import time
from collections.abc import Callable
from types import SimpleNamespace

import numpy as np
import pytest

from interfaces.rates import RATES, RateGroup
from onboard import timing
from onboard.timing import GroupTimer


class FakePerfCounter:
    """perf_counter_ns under the test's control: each task advances it by its own 'execution time'."""

    def __init__(self) -> None:
        self.ns = 1_000_000_000

    def __call__(self) -> int:
        return self.ns


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> FakePerfCounter:
    fake = FakePerfCounter()
    monkeypatch.setattr(timing, "time", SimpleNamespace(perf_counter_ns=fake))  # this module's clock only
    return fake


def test_deadline_from_period_and_fraction() -> None:
    assert GroupTimer(RATES["wheel_loop"]).deadline_ns == 2_500_000  # half of 5 ms
    assert GroupTimer(RATES["fleet_link"]).deadline_ns == 100_000_000
    assert GroupTimer(RateGroup("t", 3, "onboard", 0.25)).deadline_ns == round(333_333 * 1000 * 0.25)


def test_counts_overruns_and_percentiles(clock: FakePerfCounter) -> None:
    timer = GroupTimer(RateGroup("test", 1000, "onboard", 0.5))  # 500 us deadline
    seen: list[int] = []
    durations_us = [100, 200, 300, 400, 500, 501, 900, 50, 60, 70]

    def task_taking(us: int) -> Callable[[int], None]:
        def task(now_us: int) -> None:
            seen.append(now_us)
            clock.ns += us * 1000
        return task

    for i, us in enumerate(durations_us):
        timer.run(task_taking(us), i * 1000)
    assert seen == [i * 1000 for i in range(10)]
    assert timer.count == 10
    assert timer.overruns == 2  # 501 and 900; exactly the deadline is not an overrun
    assert timer.total_s == pytest.approx(sum(durations_us) / 1e6)
    s = timer.summary()
    assert s == {
        "rate_hz": 1000, "deadline_us": 500.0, "count": 10, "overruns": 2,
        "mean_us": round(float(np.mean(durations_us)), 2),
        "p50_us": round(float(np.percentile(durations_us, 50)), 2),
        "p99_us": round(float(np.percentile(durations_us, 99)), 2),
        "max_us": 900.0,
    }
    assert s["p50_us"] == 250.0 and 864.0 < s["p99_us"] < 900.0


def test_empty_summary() -> None:
    timer = GroupTimer(RATES["navigation"])
    assert timer.summary() == {"count": 0, "overruns": 0}
    assert (timer.count, timer.total_s, timer.overruns) == (0, 0.0, 0)


def test_a_task_that_raises_records_nothing(clock: FakePerfCounter) -> None:
    timer = GroupTimer(RATES["motion"])

    def broken(_now_us: int) -> None:
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        timer.run(broken, 0)
    assert timer.count == 0


def test_real_sleep_overruns_a_tiny_deadline() -> None:
    timer = GroupTimer(RateGroup("tiny", 1000, "onboard", 0.001))  # 1 us deadline
    assert timer.deadline_ns == 1_000
    timer.run(lambda _now: time.sleep(0.002), 0)
    timer.run(lambda _now: None, 1_000)
    assert timer.count == 2 and timer.overruns >= 1
    s = timer.summary()
    assert s["max_us"] >= 2_000.0 and s["count"] == 2 and s["deadline_us"] == 1.0
    assert s["p50_us"] <= s["p99_us"] <= s["max_us"]
