"""`agv plant serve`: the plant and every device's firmware for a scenario's AGVs, on the wall clock.

The same objects as the lockstep bench builds (PyBullet plant, `VehicleFirmware` per AGV, swap stations,
the crowd), each AGV's firmware on its own python-can bus: with `agv_tcp` this process also starts the
hub, as a child process (unless told to join one), and AGV `agv1` is bus name `agv1` on it; with another interface the
channel may name the AGV as `{serial}` (`socketcan:vcan_{serial}`). The device firmware runs at 1 kHz
and physics at 500 Hz, told their release instants (the plant's simulated time is the wall clock's
grid; a late release is caught up, not skipped, so simulated time keeps pace).

The scenario's loads appear at their tasks' source nodes at the release times; with a fleet endpoint the
tasks are submitted to the fleet manager too (from a helper thread: a submission waits on Zenoh).
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np
import zenoh

from firmware_sim.pedestrians import Crowd
from firmware_sim.plant import Plant
from firmware_sim.swap_station import StationVehicle, SwapStation
from firmware_sim.vehicle_firmware import VehicleFirmware
from fleet_manager import daemon
from hil.mcap_log import McapRecorder
from hil.realtime import (
    DEFAULT_SPIN_US,
    PLANT_PHASE_US,
    RealtimeClock,
    RealtimeScheduler,
    SendTimeGate,
    freeze_heap,
    write_summary,
)
from hil.scenario import Scenario, build_swap_stations
from interfaces import rates
from interfaces.can.tcp_bus import HubProcess, parse_channel
from interfaces.zenoh_transport import open_session

log = logging.getLogger(__name__)

CROWD_SEED_TAG = 0xC0D  # as the lockstep bench: the same pedestrians for the same seed
SUBMIT_TIMEOUT_S = 10.0


def parse_can(spec: str) -> tuple[str, str]:
    """'INTERFACE:CHANNEL' (socketcan:vcan0, agv_tcp:127.0.0.1:29536) -> (interface, channel)."""
    interface, sep, channel = spec.partition(":")
    if not sep or not interface or not channel:
        raise ValueError(f"CAN {spec!r}: expected INTERFACE:CHANNEL, e.g. agv_tcp:127.0.0.1:29536 or socketcan:vcan0")
    return interface, channel


def agv_channel(interface: str, channel: str, serial: str, agvs: int = 1) -> str:
    """The channel of one AGV's bus: `{serial}` filled in; on agv_tcp without a bus name, the serial as
    the bus name; otherwise the channel as given (one AGV only: two vehicles on one wire would clash)."""
    if "{serial}" in channel:
        return channel.replace("{serial}", serial)
    if interface == "agv_tcp" and "/" not in channel:
        return f"{channel}/{serial}"
    if agvs > 1:
        raise ValueError(f"{interface}:{channel} for {agvs} AGVs: name each bus with {{serial}} in the channel")
    return channel


@dataclass
class _Vehicle:
    serial: str
    firmware: VehicleFirmware
    bus: can.BusABC
    track: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, x, y, yaw at 10 Hz


class PlantServer:
    def __init__(self, scenario: Scenario, can_spec: str, *, host_hub: bool = True, fleet_endpoint: str | None = None,
                 seed: int | None = None, spin_us: int = DEFAULT_SPIN_US, rt_priority: int = 0,
                 mcap: Path | None = None) -> None:
        self.scenario = scenario
        self.seed = scenario.seed if seed is None else seed
        self.interface, channel = parse_can(can_spec)
        self.hub: HubProcess | None = None
        self.hub_stats: dict[str, Any] | None = None
        if self.interface == "agv_tcp" and host_hub:
            host, port, _name = parse_channel(channel)
            # A process of its own: a hub thread here would wait for this process's GIL while frames age.
            self.hub = HubProcess(host, port, rt_priority=rt_priority)
        self.scheduler = RealtimeScheduler(rates.RATE_GROUPS, spin_us=spin_us, catch_up=True, task_time="release")
        self.plant = Plant(scenario.layout, 1.0 / rates.RATES["physics"].rate_hz)
        self.vehicles: list[_Vehicle] = []
        self._gates: list[SendTimeGate] = []
        self._submitter: threading.Thread | None = None
        # hil/mcap_log.py: the frames as the plant sees them (devices' at their send time) and ground truth
        self.recorder = None if mcap is None else McapRecorder.realtime(mcap, "plant", scenario)
        try:
            seeds = np.random.SeedSequence(self.seed).spawn(len(scenario.agvs))
            for placement, agv_seed in zip(scenario.agvs, seeds, strict=True):
                node = scenario.layout.nodes[placement.start_node]
                body = self.plant.add_agv(placement.serial_number, scenario.vehicle, node.x_m, node.y_m,
                                          node.theta_rad)
                bus_channel = agv_channel(self.interface, channel, placement.serial_number, len(scenario.agvs))
                # Sender timestamps: the firmware takes each frame at its send instant (SendTimeGate).
                sender_stamps: dict[str, Any] = {"timestamps": "sender"} if self.interface == "agv_tcp" else {}
                bus = can.Bus(interface=self.interface, channel=bus_channel, **sender_stamps)
                if self.recorder is not None:
                    bus = self.recorder.wrap_bus(placement.serial_number, bus, "plant")
                self._gates.append(gate := SendTimeGate(bus))
                firmware = VehicleFirmware(gate, body, scenario.vehicle, agv_seed, initial_soc=placement.initial_soc,
                                           scanner_range_noise_m=scenario.scanner_range_noise_m)
                self.vehicles.append(_Vehicle(placement.serial_number, firmware, bus))
        except BaseException:
            self.close()
            raise
        packs = [StationVehicle(v.serial, v.firmware.body, v.firmware.bms) for v in self.vehicles]
        self.swap_stations = build_swap_stations(scenario, packs)
        self.crowd: Crowd | None = None
        if scenario.pedestrians:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, CROWD_SEED_TAG]))
            self.crowd = Crowd(scenario.layout, rng, scenario.pedestrians)
            self.plant.add_pedestrians(self.crowd)
        if scenario.faults:
            log.warning("plant serve: the scenario's %d fault(s) are not injected in real time", len(scenario.faults))
        self.fleet_endpoint = fleet_endpoint
        self._submissions: queue.Queue[tuple[str, str] | None] = queue.Queue()
        self.submitted: list[dict[str, Any]] = []
        if fleet_endpoint is not None:
            self._submitter = threading.Thread(target=self._submit_loop, name="plant-task-submitter", daemon=True)
            self._submitter.start()
        self._released = 0
        self.ended_by = "not run"
        self.priority = "normal (SCHED_OTHER)"  # set by the caller that changed it (set_realtime_priority)
        self.cpu_wakeup_latency = "not requested"  # likewise (hold_cpu_wakeup_latency)
        add = self.scheduler.add
        add("fleet_manager", "plant", self._release_tasks)
        add("fleet_manager", "plant", self._sample)
        add("device_firmware", "plant", self._advance_gates)  # first: the frames due at this tick
        for v in self.vehicles:
            add("device_firmware", f"{v.serial}.firmware", v.firmware.step)
        for station in self.swap_stations:
            add("device_firmware", f"station.{station.node_id}", self._station_runner(station))
        add("physics", "plant", self.plant.step)  # told its release instant: skipped steps keep the clock
        if self.recorder is not None:
            add("physics", "mcap", self.recorder.truth_sampler([(v.serial, v.firmware.body) for v in self.vehicles]))
            add("fleet_manager", "mcap", self.recorder.poll)

    # -- tasks ---------------------------------------------------------------------------------------
    def _release_tasks(self, now_us: int) -> None:
        tasks = self.scenario.tasks
        while self._released < len(tasks) and tasks[self._released].release_s * 1e6 <= now_us:
            spec = tasks[self._released]
            source = self.scenario.layout.nodes[spec.from_node]
            self.plant.place_load(source.x_m, source.y_m, spec.payload_kg)
            if self.fleet_endpoint is not None:
                self._submissions.put((spec.from_node, spec.to_node))
            self._released += 1

    def _submit_loop(self) -> None:
        assert self.fleet_endpoint is not None
        # A client session: it reaches the fleet manager through its endpoint whether that is the manager's
        # own (a peer) or a router's (a router forwards between its clients and peers, not peer to peer).
        deadline = time.monotonic() + SUBMIT_TIMEOUT_S
        while True:  # the fleet manager (or its router) may still be starting: retry until the deadline
            try:
                session = open_session(connect=[self.fleet_endpoint], mode="client")
                break
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        try:
            while (item := self._submissions.get()) is not None:
                try:
                    reply = daemon.submit_task_remote(self.fleet_endpoint, item[0], item[1],
                                                      timeout_s=SUBMIT_TIMEOUT_S, session=session)
                except (TimeoutError, RuntimeError) as exc:
                    reply = {"error": str(exc)}
                log.info("plant serve: task %s -> %s submitted: %s", item[0], item[1], reply)
                self.submitted.append({"from": item[0], "to": item[1], **reply})
        finally:
            session.close()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub

    def _advance_gates(self, now_us: int) -> None:
        for gate in self._gates:
            gate.advance(now_us)

    def _station_runner(self, station: SwapStation) -> Callable[[int], None]:
        def run(now_us: int) -> None:
            for swap in station.step(now_us):
                log.info("station %s: pack %s into %s", station.node_id, swap.pack_serial, swap.serial)
        return run

    def _sample(self, now_us: int) -> None:
        t = now_us / 1e6
        for v in self.vehicles:
            b = v.firmware.body
            v.track.append((round(t, 3), round(b.x_m, 4), round(b.y_m, 4), round(b.yaw_rad, 4)))

    # -- running -------------------------------------------------------------------------------------
    def run(self, duration_s: float | None = None, stop: threading.Event | None = None) -> None:
        # Simulated time starts at zero on the first release (the firmware counts its periods from zero),
        # on the host's whole-second grid; the clock is made now, after the (slow) construction.
        freeze_heap()
        self.scheduler.clock = RealtimeClock.aligned(PLANT_PHASE_US)
        for gate in self._gates:
            gate.set_clock(self.scheduler.clock)
        try:
            self.ended_by = self.scheduler.run(duration_s, stop)
        finally:
            self._close_hub()

    def _close_hub(self) -> None:
        if self.hub is not None:
            self.hub.close()
            self.hub_stats = self.hub.stats()
            self.hub = None

    def summary(self) -> dict[str, Any]:
        per_agv: dict[str, Any] = {}
        for v, gate in zip(self.vehicles, self._gates, strict=True):
            fw = v.firmware
            report = getattr(v.bus, "bus_report", None)
            per_agv[v.serial] = {
                "distance_driven_m": round(fw.body.distance_m, 3),
                "battery_soc_percent": round(fw.bms.soc * 100.0, 3),
                "battery_swaps": fw.bms.swaps,
                "energy_used_kj": round(fw.bms.energy_used_j / 1000.0, 3),
                "payload_kg": round(fw.body.payload_kg, 3),
                "final_pose": {"x_m": round(fw.body.x_m, 4), "y_m": round(fw.body.y_m, 4),
                               "yaw_rad": round(math.remainder(fw.body.yaw_rad, math.tau), 4)},
                "can_bus": report() if callable(report) else {"interface": self.interface},
                "firmware_frames_received": fw.bus.frames_received,
                "frames_held_to_send_time": gate.frames_held,
                "drives": {d.node_id: {"state": str(d.sm.state.name), "nmt": str(getattr(d.nmt.state, "name", None)),
                                       "fault_code": int(d.fault_code)} for d in fw.drives},
            }
        hub = self.hub_stats if self.hub is None else {"address": self.hub.address, "running": True}
        return {
            "mode": "realtime", "priority": self.priority, "cpu_wakeup_latency": self.cpu_wakeup_latency,
            "process": "plant", "scenario": self.scenario.name, "seed": self.seed,
            "ended_by": self.ended_by, "wall_time_s": self.scheduler.summary()["wall_s"],
            "sim_time_s": round(self.plant.time_s, 3),
            "collisions": len(self.plant.collisions), "tasks_released": self._released,
            "tasks_submitted": self.submitted, "can_hub": hub, "agvs": per_agv,
            "trajectories": {v.serial: v.track for v in self.vehicles},
            "timing": {"realtime_scheduler": self.scheduler.summary()},
        }

    def write_summary(self, path: Path) -> dict[str, Any]:
        return write_summary(path, self.summary())

    def close(self) -> None:
        recorder, self.recorder = getattr(self, "recorder", None), None
        if recorder is not None:
            recorder.close(self.summary() if hasattr(self, "crowd") else None)
        if self._submitter is not None:
            self._submissions.put(None)
            self._submitter.join(timeout=SUBMIT_TIMEOUT_S)
            self._submitter = None
        for v in self.vehicles:
            v.firmware.close()
        self.vehicles = []
        self._close_hub()
        self.plant.close()
