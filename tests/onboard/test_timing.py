"""GroupTimer: execution time and overruns, the period on the scheduled and the wall clock, the bounded
histogram behind the statistics, and the VDA 5050 information entry."""

from __future__ import annotations

import time
from collections.abc import Callable
from types import SimpleNamespace

import numpy as np
import pytest

from interfaces.rates import RATES, RateGroup
from onboard import timing
from onboard.timing import GroupTimer, LogHistogram, PhaseTimer, information_due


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
    assert (timer.last_now_us, timer.last_elapsed_ns) == (9000, 70_000)
    s = timer.summary()
    execution = {k: v for k, v in s.items() if not k.startswith("period_")}
    # Nearest rank: the 5th of 10 sorted samples (200 us) and the 10th (900 us), to the bucket's 0.4 %.
    assert execution == {
        "rate_hz": 1000, "deadline_us": 500.0, "count": 10, "overruns": 2,
        "mean_us": round(float(np.mean(durations_us)), 2),
        "p50_us": pytest.approx(200.0, rel=0.004), "p99_us": 900.0, "max_us": 900.0,
    }


def test_scheduled_period_exact_in_lockstep_and_wall_period_from_perf_counter(clock: FakePerfCounter) -> None:
    """The scheduled clock steps exactly by the period; the wall clock is what perf_counter says, so
    its error shows every early and late start and a start past the deadline counts as late."""
    group = RateGroup("test", 200, "onboard", 0.5)  # 5 ms period, 2.5 ms deadline
    timer = GroupTimer(group)
    wall_gaps_us = [5000, 4000, 6000, 7500, 7501, 12000, 5000]  # perf_counter between starts

    def task(_now_us: int) -> None:
        clock.ns += 100_000  # 100 us of execution

    timer.run(task, 0)
    for i, gap in enumerate(wall_gaps_us, start=1):
        clock.ns += gap * 1000 - 100_000
        timer.run(task, i * 5000)
    scheduled = timer.summary()["period_scheduled_clock"]
    assert scheduled == {"count": 7, "nominal_us": 5000.0, "late": 0, "error_p50_us": 0.0, "error_p99_us": 0.0,
                         "error_min_us": 0.0, "error_max_us": 0.0}
    wall = timer.summary()["period_wall_clock"]
    errors_us = sorted(g - 5000 for g in wall_gaps_us)  # -1000, 0, 0, 1000, 2500, 2501, 7000
    assert wall["count"] == 7 and wall["nominal_us"] == 5000.0
    assert wall["late"] == 2  # 2501 and 7000 us late; exactly the deadline (2500) is not
    assert wall["error_min_us"] == -1000.0 and wall["error_max_us"] == 7000.0
    assert wall["error_p50_us"] == pytest.approx(errors_us[3], rel=0.004)
    assert wall["error_p99_us"] == 7000.0


def test_a_skipped_period_on_the_scheduled_clock_is_late(clock: FakePerfCounter) -> None:
    timer = GroupTimer(RATES["wheel_loop"])  # 5 ms, deadline 2.5 ms
    for now_us in (0, 5000, 15_000, 17_000):  # one period missed, then one early start
        timer.run(lambda _t: None, now_us)
    p = timer.summary()["period_scheduled_clock"]
    assert (p["count"], p["late"], p["error_max_us"], p["error_min_us"]) == (3, 1, 5000.0, -3000.0)


def test_histogram_percentiles_stay_within_the_bucket_width_over_a_long_run() -> None:
    """120,000 samples (10 minutes at 200 Hz) in a fixed-size histogram: count, mean, min and max
    exact; percentiles within 2**-8 of numpy's nearest-rank percentiles, for both signs."""
    rng = np.random.default_rng(4)
    samples = np.concatenate([rng.lognormal(11.5, 0.6, 119_000), rng.uniform(2e6, 9e6, 1000)]).astype(np.int64)
    samples[::7] *= -1
    h = LogHistogram()
    for v in samples.tolist():
        h.record(v)
    assert (h.count, h.min, h.max, h.sum) == (samples.size, samples.min(), samples.max(), samples.sum())
    assert len(h._counts) == 2 * timing._BUCKETS  # memory does not grow with the samples
    for q in (0.1, 1, 10, 50, 90, 99, 99.9, 100):
        exact = float(np.percentile(samples, q, method="inverted_cdf"))
        assert h.percentile(q) == pytest.approx(exact, rel=2**-8, abs=1.0), q


def test_histogram_is_exact_for_small_and_equal_values() -> None:
    h = LogHistogram()
    assert h.percentile(99) == 0.0 and h.mean == 0.0
    for v in range(-255, 256):
        h.record(v)
    assert [h.percentile(q) for q in (0, 50, 100)] == [-255.0, 0.0, 255.0]
    same = LogHistogram()
    for _ in range(1000):
        same.record(5_000_000)
    assert same.percentile(50) == same.percentile(99) == 5_000_000.0
    huge = LogHistogram()
    huge.record(2**50)  # beyond the top bucket: counted there, max exact
    assert huge.max == 2**50 and huge.percentile(100) == float(2**50)
    with pytest.raises(ValueError):
        h.percentile(101)


def test_information_entry_carries_the_scheduled_clock_only_unless_asked(clock: FakePerfCounter) -> None:
    timer = GroupTimer(RATES["wheel_loop"])
    for i in range(5):
        clock.ns += 200_000
        timer.run(lambda _t: None, i * 5000)
    info = timer.information()
    assert (info.info_type, info.info_level) == ("rateGroupTiming", "INFO")
    refs = {r.reference_key: r.reference_value for r in info.info_references}
    assert refs == {"rateGroup": "wheel_loop", "rateHz": "200", "deadlineUs": "2500.0", "periods": "4",
                    "nominalPeriodUs": "5000.0", "latePeriods": "0", "periodErrorP50Us": "0.0",
                    "periodErrorP99Us": "0.0", "periodErrorMaxUs": "0.0"}
    assert all(isinstance(v, str) for v in refs.values())  # the schema's referenceValue is a string
    wall = {r.reference_key: r.reference_value for r in timer.information(wall_clock=True).info_references}
    assert wall.keys() > refs.keys()
    assert (wall["runs"], wall["overruns"], wall["wallPeriodErrorMaxUs"]) == ("5", "0", "-4800.0")


def test_information_due_once_per_interval() -> None:
    interval = timing.INFORMATION_INTERVAL_US
    assert information_due(0, None)
    assert not information_due(interval - 1, 0)
    assert information_due(interval, interval - 1)
    assert not information_due(interval + 1_000_000, interval)
    assert information_due(5 * interval + 3, interval + 7)  # a long gap: once, not once per interval missed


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


def test_phase_timer_splits_a_run_and_keeps_the_slowest_runs_phases() -> None:
    timer = PhaseTimer(("a", "b", "c"))
    for run, busy_b_s in enumerate((0.0, 0.004, 0.001)):
        timer.begin()
        timer.mark("a")
        end = time.perf_counter() + busy_b_s
        while time.perf_counter() < end:  # on the CPU: its thread time grows with its wall time
            pass
        timer.mark("b")
        if run != 1:
            timer.mark("c")  # the slowest run has no phase c
        timer.end(now_us=1_000_000 * (run + 1))
    summary = timer.summary()
    assert (summary["a"]["count"], summary["b"]["count"], summary["c"]["count"]) == (3, 3, 2)
    slowest = summary["slowest_run"]
    assert slowest["at_s"] == 2.0 and set(slowest["phases"]) == {"a", "b"}
    assert 4000 <= slowest["phases"]["b"]["wall_us"] <= slowest["total_us"]
    # Busy, it ran on the CPU (how much of the 4 ms depends on who else wants the cores).
    assert 0 < slowest["phases"]["b"]["cpu_us"] <= slowest["phases"]["b"]["wall_us"] + 100
    assert summary["b"]["max_us"] >= 4000
