"""The wall-clock scheduler (hil/realtime.py): absolute releases, lateness, skip or catch up."""

from __future__ import annotations

import itertools
import time

import can

from hil.realtime import RealtimeClock, RealtimeScheduler, SendTimeGate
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
            sent_us = []
            for i in range(2):
                sent_us.append(clock.now_us())
                onboard.send(can.Message(arbitration_id=0x201, data=[i], is_extended_id=False))
                onboard.send(can.Message(arbitration_id=0x080, data=[], is_extended_id=False))
                time.sleep(0.005)
            time.sleep(0.010)  # both pairs are in the plant's socket now
            gate.advance(sent_us[0] - 1000)  # a tick before the first send: nothing is due yet
            assert _recv_all(gate) == []
            gate.advance(sent_us[0] + 2000)  # the tick after the first pair: that pair only
            first = _recv_all(gate)
            assert [(m.arbitration_id, bytes(m.data)) for m in first] == [(0x201, b"\x00"), (0x080, b"")]
            assert gate.frames_held == 2  # the first pair before its tick, then the second pair
            gate.advance(sent_us[1] + 2000)
            second = _recv_all(gate)
            assert [(m.arbitration_id, bytes(m.data)) for m in second] == [(0x201, b"\x01"), (0x080, b"")]
            # The timestamps are the sender's send times, 5 ms apart, not the reads' (microseconds apart).
            assert second[1].timestamp - first[1].timestamp > 0.004
        finally:
            gate.shutdown()
            onboard.shutdown()
