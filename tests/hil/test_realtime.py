"""The wall-clock scheduler (hil/realtime.py): absolute releases, lateness, skip or catch up."""

from __future__ import annotations

import gc
import itertools
import os
import struct
import time
from pathlib import Path
from typing import Any

import can
import pytest

from hil import realtime
from hil.realtime import GcPauses, RealtimeClock, RealtimeScheduler, SendTimeGate, Stall, hold_cpu_wakeup_latency
from interfaces.can.tcp_bus import TcpCanHub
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
    # Told each run's release instant: what ran is read off the grid, however late a loaded machine woke it.
    scheduler = RealtimeScheduler(RATE_GROUPS, spin_us=0, catch_up=False, task_time="release")
    releases: list[int] = []

    def task(release_us: int) -> None:
        releases.append(release_us)
        if len(releases) == 5:
            time.sleep(0.0225)  # 4.5 periods

    scheduler.add("wheel_loop", "test", task)
    scheduler.run(duration_s=0.3)
    wheel = scheduler.summary()["groups"]["wheel_loop"]
    assert wheel["skipped_releases"] >= 3  # of the four releases missed, only the latest runs (late)
    # No burst: the releases 5, 10 and 15 ms after the long run's were skipped, not run back to back.
    assert releases[5] - releases[4] >= 20_000
    assert all(b - a >= 5_000 for a, b in itertools.pairwise(releases))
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


def _recv_all(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (msg := bus.recv(0.0)) is not None:
        out.append(msg)
    return out


def test_a_late_plant_takes_each_frame_at_the_tick_of_its_send_time() -> None:
    """Two SYNCs sent 5 ms apart, read by a plant that is 10 ms late: without the gate one tick takes both."""
    with TcpCanHub() as hub:
        onboard = can.Bus(interface="agv_tcp", channel=hub.channel("agv1"))
        plant_side = can.Bus(interface="agv_tcp", channel=hub.channel("agv1"), timestamps="sender")
        deadline = time.monotonic() + 2.0
        while hub.clients().get("agv1", 0) < 2 and time.monotonic() < deadline:
            time.sleep(0.005)
        clock = RealtimeClock()
        gate = SendTimeGate(plant_side, clock)
        try:
            sent_us, done_us = [], []  # before and after each pair's sends (a loaded machine may part them)
            for i in range(2):
                sent_us.append(clock.now_us())
                onboard.send(can.Message(arbitration_id=0x201, data=[i], is_extended_id=False))
                onboard.send(can.Message(arbitration_id=0x080, data=[], is_extended_id=False))
                done_us.append(clock.now_us())
                time.sleep(0.005)
            time.sleep(0.010)  # both pairs are in the plant's socket now
            gate.advance(sent_us[0] - 1000)  # a tick before the first send: nothing is due yet
            assert _recv_all(gate) == []
            gate.advance(done_us[0] + 1000)  # the tick after the first pair (the second is 5 ms on): that pair only
            first = _recv_all(gate)
            assert [(m.arbitration_id, bytes(m.data)) for m in first] == [(0x201, b"\x00"), (0x080, b"")]
            assert gate.frames_held == 2  # the first pair before its tick, then the second pair
            gate.advance(done_us[1] + 1000)
            second = _recv_all(gate)
            assert [(m.arbitration_id, bytes(m.data)) for m in second] == [(0x201, b"\x01"), (0x080, b"")]
            # The timestamps are the sender's send times, 5 ms apart, not the reads' (microseconds apart).
            assert second[1].timestamp - first[1].timestamp > 0.004
        finally:
            gate.shutdown()
            onboard.shutdown()


def test_stalls_are_told_apart_by_cause() -> None:
    """Three runs 5 ms or more over the 2.5 ms wheel-loop deadline: one blocks (sleep: neither running, runnable
    nor collecting), one computes, one collects a large heap; the summary names each one's cause."""
    scheduler = RealtimeScheduler(RATE_GROUPS, spin_us=200, task_time="now")
    junk: list[object] = []
    runs = [0]
    started_us: dict[str, int] = {}  # when each of the three runs began, on the scheduler's clock

    def busy(seconds: float) -> None:
        start = time.perf_counter()
        while time.perf_counter() - start < seconds:
            pass

    def task(now_us: int) -> None:
        runs[0] += 1
        if runs[0] == 10:
            started_us["blocked"] = now_us
            time.sleep(0.0235)  # blocked 23.5 ms (a wake-up's runqueue wait on a loaded machine stays well below half)
        elif runs[0] == 20:
            started_us["computing"] = now_us
            busy(0.0085)
        elif runs[0] == 30:
            started_us["collecting"] = now_us
            junk.extend([[i] for i in range(400_000)])  # containers the collector must walk
            start = time.perf_counter()
            while time.perf_counter() - start < 0.010:  # 10 ms of full collections
                gc.collect()
    scheduler.add("wheel_loop", "test", task)
    scheduler.run(duration_s=0.4)
    stalls = scheduler.summary()["stalls"]
    overruns = [st for st in stalls["largest"] if st["kind"] == "overrun"]

    def overrun_of(run: str) -> dict[str, Any]:
        """The overrun of that run (released at most a period before it began); other overruns come from this
        machine's other work, as a test runs at normal priority."""
        return next(st for st in overruns if -1_000 < started_us[run] - st["t_s"] * 1e6 < 5_000)  # t_s: to the ms

    blocked, computing, collecting = overrun_of("blocked"), overrun_of("computing"), overrun_of("collecting")
    assert blocked["cause"] == "unexplained" and collecting["cause"] == "gc", stalls
    # The busy loop ran, or was runnable while the machine's other work ran (a test runs at normal priority).
    assert computing["cause"] in ("compute", "runqueue") and computing["gc_ms"] < 1.0, stalls
    # (not all of it: on a VM the hypervisor's steal counts neither as running nor as waiting)
    assert computing["running_ms"] + computing["runqueue_wait_ms"] >= 0.5 * (computing["excess_ms"] + 2.5), stalls
    gc_stall = collecting
    assert gc_stall["gc_ms"] >= 0.5 * gc_stall["excess_ms"] and stalls["gc_pauses"]["gen2"]["count"] >= 1
    assert stalls["by_cause"]["gc"] >= 1 and stalls["by_cause"]["unexplained"] >= 1
    # The release after a long run starts late behind it: a backlog, not a wake-up of its own (other late
    # starts may come from this machine's other work: a test runs at normal priority).
    # Each of the first two ends ~3.5 ms past a release, which then runs at once, late.
    after = [st for st in stalls["largest"] if st["kind"] == "late start"
             and any(0 < st["t_s"] - o["t_s"] <= 0.025 for o in (blocked, computing))]
    assert any(st["cause"] == "backlog" and st["backlog_ms"] >= 2.0 for st in after), stalls["largest"]


def test_gc_overlap_and_the_cause_rule() -> None:
    pauses = GcPauses()
    pauses.recent.extend([(100, 200), (1_000, 1_500)])
    assert pauses.overlap_ns(150, 1_200) == 50 + 200
    assert pauses.overlap_ns(1_600, 2_000) == 0
    assert Stall(0.0, "wheel_loop", "late start", 4.0, 0.2, 3.0, 0.0).cause == "runqueue"
    assert Stall(0.0, "wheel_loop", "overrun", 4.0, 3.0, 0.5, 2.5).cause == "gc"
    assert Stall(0.0, "wheel_loop", "overrun", 4.0, 3.5, 0.1, 0.0).cause == "compute"
    # a late wake-up is never "compute": the thread ran, but not the late group
    assert Stall(0.0, "wheel_loop", "late start", 4.0, 3.5, 0.1, 0.0).cause == "unexplained"
    assert Stall(0.0, "wheel_loop", "late start", 4.0, 0.2, 1.0, 0.9).cause == "unexplained"
    assert Stall(0.0, "wheel_loop", "late start", 4.0, 0.0, 0.0, 0.0, backlog_ms=3.0).cause == "backlog"


def test_the_cpu_wakeup_latency_request_is_written_and_held_or_its_refusal_reported(tmp_path: Path) -> None:
    device = tmp_path / "cpu_dma_latency"  # the kernel's file reads the 32-bit request as this one is written
    device.write_bytes(b"")
    held = list(realtime._cpu_latency_requests)
    assert hold_cpu_wakeup_latency(0, device) == f"0 us ({device} held)"
    assert struct.unpack("=i", device.read_bytes()) == (0,)
    assert len(realtime._cpu_latency_requests) == len(held) + 1  # open: the request lasts with the process
    os.close(realtime._cpu_latency_requests.pop())
    assert hold_cpu_wakeup_latency(None, device) == "not requested"
    assert hold_cpu_wakeup_latency(5, tmp_path / "absent").startswith("not held (")
    open_before = len(realtime._cpu_latency_requests)
    assert hold_cpu_wakeup_latency(5, Path("/dev/full")).startswith("not held (")  # the write fails (ENOSPC)
    assert len(realtime._cpu_latency_requests) == open_before  # closed again, not held
    with pytest.raises(ValueError, match=">= 0"):
        hold_cpu_wakeup_latency(-1, device)
