"""The wall-clock scheduler (hil/realtime.py): absolute releases, lateness, skip or catch up."""

from __future__ import annotations

import itertools
import time

from hil.realtime import RealtimeClock, RealtimeScheduler
from interfaces.rates import RATE_GROUPS, RATES


def test_releases_stay_on_the_grid_and_every_period_is_accounted_for() -> None:
    scheduler = RealtimeScheduler(RATE_GROUPS, spin_us=200, task_time="release")
    told: list[int] = []
    scheduler.add("wheel_loop", "test", told.append)
    scheduler.add("navigation", "test", lambda _t: None)
    ended = scheduler.run(duration_s=0.5)
    assert ended == "duration"
    wheel = scheduler.summary()["groups"]["wheel_loop"]
    # 0.5 s at 200 Hz: every release either ran or was skipped, none invented (a drifting schedule loses some).
    assert 99 <= wheel["releases_run"] + wheel["skipped_releases"] <= 101
    period_us = RATES["wheel_loop"].period_us
    assert all(t % period_us == 0 for t in told)  # told its release instant, on the common grid
    assert all(b - a >= period_us for a, b in itertools.pairwise(told))
    assert wheel["lateness_p50_us"] < 2000  # a loaded 2-core machine still wakes within a period mostly
    assert scheduler.summary()["groups"]["navigation"]["releases_run"] >= 8


def test_a_late_control_loop_skips_missed_releases_instead_of_bursting() -> None:
    scheduler = RealtimeScheduler(RATE_GROUPS, spin_us=0, catch_up=False, task_time="now")
    starts: list[int] = []

    def task(now_us: int) -> None:
        starts.append(now_us)
        if len(starts) == 5:
            time.sleep(0.0225)  # 4.5 periods

    scheduler.add("wheel_loop", "test", task)
    scheduler.run(duration_s=0.3)
    wheel = scheduler.summary()["groups"]["wheel_loop"]
    assert wheel["skipped_releases"] >= 3  # of the four releases missed, only the latest runs (late)
    assert starts[5] - starts[4] >= 22_500
    assert starts[6] - starts[5] >= 2_000  # then no burst: the next start waits for the grid
    assert wheel["releases_run"] + wheel["skipped_releases"] in range(59, 62)


def test_a_plant_catches_up_so_its_simulated_time_keeps_pace() -> None:
    clock = RealtimeClock()
    scheduler = RealtimeScheduler(RATE_GROUPS, clock, spin_us=0, catch_up=True, task_time="release")
    told: list[int] = []

    def task(now_us: int) -> None:
        told.append(now_us)
        if len(told) == 10:
            time.sleep(0.010)  # five physics periods

    scheduler.add("physics", "test", task)
    scheduler.run(duration_s=0.2)
    physics = scheduler.summary()["groups"]["physics"]
    assert physics["skipped_releases"] == 0
    period_us = RATES["physics"].period_us
    assert [b - a for a, b in itertools.pairwise(told)] == [period_us] * (len(told) - 1)
    assert 99 <= len(told) <= 101
    assert physics["lateness_max_us"] >= 8000  # the caught-up releases ran late, and that is recorded
