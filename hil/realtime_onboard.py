"""`agv onboard run`: one OnboardComputer on the wall clock, on any python-can bus and a plain Zenoh session.

This is also the HIL entry point: `--can socketcan:can0` (or pcan, kvaser, ...) puts real drives or a real
adapter where the plant's firmware was. The computer is built as the lockstep bench builds it
(`hil.sil_bench.onboard_config`: the scenario's layout, vehicle and the AGV's start node as commissioning
data) and each onboard rate group runs at its period against absolute deadlines (`hil.realtime`), told
the real clock's time. The run summary has the SIL bench's schema: `agvs.<serial>` with the onboard
fields and `can_bus` (where the interface reports one), `timing.onboard_rate_groups.<serial>`
(onboard/timing.py), plus the scheduler's own lateness figures.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import zenoh

from hil.mcap_log import McapRecorder
from hil.realtime import (
    DEFAULT_SPIN_US,
    ONBOARD_PHASE_US,
    RealtimeClock,
    RealtimeScheduler,
    freeze_heap,
    open_realtime_session,
    write_summary,
)
from hil.realtime_plant import agv_channel, parse_can
from hil.scenario import Scenario
from hil.sil_bench import onboard_config, onboard_fields
from interfaces import rates
from interfaces.transport import Transport
from interfaces.vda5050 import Topic, topic_key
from interfaces.vda5050 import messages as vda_messages
from interfaces.vda5050.validation import validate
from interfaces.zenoh_transport import ZenohTransport, warm_up_large_puts
from onboard.nav_node import DEFAULT_WARM_UP_MS
from onboard.vehicle_computer import ONBOARD_GROUPS, OnboardComputer

log = logging.getLogger(__name__)

CLOCK_LEAD_S = 1.0
CAN_CONNECT_WAIT_S = 10.0  # the plant may still be starting: retry opening the bus this long


def open_bus(interface: str, channel: str, wait_s: float = CAN_CONNECT_WAIT_S) -> can.BusABC:
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return can.Bus(interface=interface, channel=channel)
        except can.CanInitializationError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


class OnboardProcess:
    def __init__(self, scenario: Scenario, agv_id: str, can_spec: str, zenoh_connect: Sequence[str],
                 zenoh_listen: Sequence[str] = (), *, spin_us: int = DEFAULT_SPIN_US,
                 phase_us: int = ONBOARD_PHASE_US, zenoh_mode: str = "peer",
                 can_wait_s: float = CAN_CONNECT_WAIT_S, mcap: Path | None = None,
                 nav_decision: str = "process", nav_warm_up_ms: float = DEFAULT_WARM_UP_MS) -> None:
        placements = {p.serial_number: p for p in scenario.agvs}
        if agv_id not in placements:
            raise ValueError(f"scenario {scenario.name!r} has no AGV {agv_id!r} (it has {', '.join(placements)})")
        self.scenario = scenario
        self.agv_id = agv_id
        interface, channel = parse_can(can_spec)
        self.can_spec = f"{interface}:{agv_channel(interface, channel, agv_id)}"
        self.bus = open_bus(interface, agv_channel(interface, channel, agv_id), can_wait_s)
        self.session: zenoh.Session | None = None
        self.recorder: McapRecorder | None = None
        try:
            self.session = open_realtime_session(listen=zenoh_listen, connect=zenoh_connect, mode=zenoh_mode)
            # Before the clock: its zero is only CLOCK_LEAD_S away once made.
            self.zenoh_warm_up_ms = round(warm_up_large_puts() * 1e3, 1)
            # Zero (the first release) at least 1 s away: the computer is built meanwhile, on negative time.
            self.clock = RealtimeClock.aligned(phase_us, lead_s=CLOCK_LEAD_S)
            transport: Transport = ZenohTransport(self.session)
            if mcap is not None:  # hil/mcap_log.py: frames, estimates, VDA 5050 sent and received, rate groups
                self.recorder = McapRecorder.realtime(mcap, "onboard", scenario, [agv_id], self.clock.start_ns)
                self.recorder.recording = False  # from the first release on (_flush_bus)
                self.bus = self.recorder.wrap_bus(agv_id, self.bus, "onboard")
                transport = self.recorder.wrap_realtime_transport(transport, agv_id)
            config = onboard_config(scenario, placements[agv_id])
            # The navigation policy decides in its own process here (onboard/nav_decision.py, decision 67): in the
            # wheel loop's thread its decision (p99 4.4 ms) made the wheel loop's overruns.
            config = replace(config, navigation=replace(config.navigation, decision=nav_decision,
                                                        warm_up_ms=nav_warm_up_ms))
            self.computer = OnboardComputer(scenario.vehicle, config, self.bus, transport, self.clock)
            if self.recorder is not None:
                self.recorder.watch_zenoh(self.session, [topic_key(config.manufacturer, agv_id, t)
                                                         for t in (Topic.ORDER, Topic.INSTANT_ACTIONS)], agv_id)
        except BaseException:
            self.close()
            raise
        self.warm_up_ms = warm_up()
        freeze_heap()
        self.scheduler = RealtimeScheduler(rates.RATE_GROUPS, self.clock, spin_us=spin_us, task_time="now")
        recorder = self.recorder
        for group in ONBOARD_GROUPS:
            self.scheduler.add(group.name, f"{agv_id}.onboard", _runner(self.computer, group.name) if recorder is None
                               else recorder.group_runner(agv_id, self.computer, group.name))
        if recorder is not None:
            self.scheduler.add("estimation", "mcap", recorder.estimate_sampler(agv_id, self.computer))
            self.scheduler.add("fleet_link", "mcap", recorder.poll)
        self.ended_by = "not run"
        self.frames_flushed = 0
        self.priority = "normal (SCHED_OTHER)"  # set by the caller that changed it (set_realtime_priority)
        self.cpu_wakeup_latency = "not requested"  # likewise (hold_cpu_wakeup_latency)

    def run(self, duration_s: float | None = None, stop: threading.Event | None = None) -> None:
        self.ended_by = self.scheduler.run(duration_s, stop, before_first=self._flush_bus)

    def _flush_bus(self) -> None:
        """Drop the frames queued while the process was starting (seconds old by the first wheel loop), as
        a controller's receive FIFO would have overflowed: the master starts from what the bus says now."""
        try:
            while self.bus.recv(0.0) is not None:
                self.frames_flushed += 1
        except can.CanError as exc:
            log.warning("onboard run: the bus failed as it was flushed: %s", exc)
        clear = getattr(self.bus, "clear_latency", None)
        if callable(clear):
            clear()  # the flushed frames' ages are the start-up time, not the bus's latency
        if self.recorder is not None:
            self.recorder.recording = True  # the flushed frames are start-up, as above

    def summary(self) -> dict[str, Any]:
        c = self.computer
        report = getattr(self.bus, "bus_report", None)
        agv = {
            **onboard_fields(c),
            "can_frames": c.can.frames_sent,
            "can_frames_received": c.can.frames_received,
            "can_send_errors": c.can.send_errors,
            "can_receive_errors": c.can.receive_errors,
            "can_bus": report() if callable(report) else {"interface": self.can_spec.partition(":")[0]},
        }
        sched = self.scheduler.summary()
        return {
            "mode": "realtime", "priority": self.priority, "cpu_wakeup_latency": self.cpu_wakeup_latency,
            "process": "onboard", "scenario": self.scenario.name, "agv": self.agv_id,
            "can": self.can_spec, "ended_by": self.ended_by, "wall_time_s": sched["wall_s"],
            "warm_up_ms": self.warm_up_ms, "zenoh_warm_up_ms": self.zenoh_warm_up_ms,
            "can_frames_flushed_at_start": self.frames_flushed,
            "deadline_overruns": agv["deadline_overruns"],
            "agvs": {self.agv_id: agv},
            "timing": {"onboard_rate_groups": {self.agv_id: c.timing_summary()}, "realtime_scheduler": sched,
                       "fleet_link_phases": c.fleet_link_phases.summary()},
            "wall_clock_fields": ["*"],  # everything here is measured on the wall clock
        }

    def write_summary(self, path: Path) -> dict[str, Any]:
        return write_summary(path, self.summary())

    def close(self) -> None:
        recorder, self.recorder = getattr(self, "recorder", None), None
        if recorder is not None:
            recorder.close(self.summary() if hasattr(self, "scheduler") else None)
        computer = getattr(self, "computer", None)
        if computer is not None:
            computer.close()
        self.bus.shutdown()
        if self.session is not None:
            self.session.close()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub
            self.session = None


def warm_up() -> float:
    """Pay the one-off costs before the deadlines start (as a real-time task pre-faults its memory): the
    VDA 5050 codec derives each message class's field codecs on first use and jsonschema builds each
    validator on first use: tens of ms together on a loaded machine, which added to the cycle that
    receives the first order stalled the wheel loop past the drives' 50 ms SYNC watchdog. Returns the
    milliseconds it took."""
    start = time.perf_counter()
    vda_messages.warm_up_codecs()
    for topic in (Topic.ORDER, Topic.INSTANT_ACTIONS):
        validate(topic, {})
    return round((time.perf_counter() - start) * 1e3, 2)


def _runner(computer: OnboardComputer, group: str) -> Any:
    def run(now_us: int) -> None:
        computer.run(group, now_us)
    return run
