"""The lockstep software-in-the-loop bench: plant, device firmware, onboard computers and the fleet
manager, stepped together on one simulated clock.

Per AGV: a PyBullet chassis, its firmware nodes on a `LockstepCanChannel`, its `OnboardComputer` on
the other end of that channel and on its own Zenoh session. The fleet manager has its own Zenoh
session; every AGV session connects to it. The scenario's tasks are submitted to the fleet manager at
their release times; the run ends when every task is done or at the scenario's time limit.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
import uuid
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
from fleet_manager.manager import FleetManager
from fleet_manager.task_store import TaskState, TaskStore
from hil.fault_injector import FaultInjector
from hil.lockstep_can import LockstepCanChannel
from hil.lockstep_transport import LockstepLedger, LockstepTransport, PeerLostError
from hil.mcap_log import McapRecorder
from hil.run_log import ReactionMonitor, RunLog
from hil.scenario import AgvPlacement, Scenario, build_swap_stations
from hil.scheduler import LockstepScheduler
from hil.sim_clock import SimClock
from interfaces import rates
from interfaces.transport import Transport
from interfaces.vda5050 import Order, Topic, encode, topic_key
from interfaces.zenoh_transport import free_loopback_endpoint, open_session
from onboard.supervisor import Mode
from onboard.vehicle_computer import OnboardComputer, OnboardConfig

CROWD_SEED_TAG = 0xC0D  # mixed into the scenario seed for the pedestrians' stream
SAMPLE_PERIOD_US = 100_000  # ground truth and estimate are logged at 10 Hz
ROUTE_WAIT_S = 10.0  # Zenoh declarations must propagate before the run starts

ProgressCallback = Callable[[float, int, int], None]  # (sim time s, tasks done, tasks total)


@dataclass
class AgvRig:
    serial: str
    channel: LockstepCanChannel
    firmware: VehicleFirmware
    computer: OnboardComputer
    session: zenoh.Session
    truth: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, x, y, yaw
    estimate: list[tuple[float, float, float, float]] = field(default_factory=list)
    closest_pedestrian_m: float = math.inf  # centre to centre, sampled at 10 Hz
    shadow: dict[str, list[tuple[float, float, float, float]]] = field(default_factory=dict)  # name -> t, pose


class SilBench:
    def __init__(self, scenario: Scenario, *, seed: int | None = None, db_path: Path | None = None,
                 zenoh_listen: tuple[str, ...] = (), compare_estimators: bool = False,
                 recorder: McapRecorder | None = None) -> None:
        self.compare_estimators = compare_estimators
        self.recorder = recorder  # an MCAP log of the run (hil/mcap_log.py): it observes, changes nothing
        self.scenario = scenario
        self.seed = scenario.seed if seed is None else seed
        self.clock = SimClock()
        self.scheduler = LockstepScheduler(self.clock, rates.RATE_GROUPS)
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        if db_path is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="agv-sil-")
            db_path = Path(self._tmp.name) / "fleet.sqlite"
        self.db_path = db_path
        self.plant = Plant(scenario.layout, 1.0 / rates.RATES["physics"].rate_hz)
        self.ledger = LockstepLedger(self.clock, latency_us=scenario.zenoh_latency_us)
        if recorder is not None:
            recorder.watch_ledger(self.ledger)
        self._sessions: list[zenoh.Session] = []
        self._transports: list[LockstepTransport] = []  # their sender threads are flushed at close
        self.fleet_endpoint = free_loopback_endpoint()
        fleet_session = self._open([self.fleet_endpoint, *zenoh_listen], [])
        self._fleet_session = fleet_session
        self._fleet_transport = self._transport(fleet_session)
        self.fleet = FleetManager(scenario.layout, TaskStore(db_path), self._recorded(self._fleet_transport, "fleet"),
                                  self.clock, scenario.fleet)
        self.agvs: list[AgvRig] = []
        self.log = RunLog()
        self.monitor = ReactionMonitor(self.log, self.plant)
        seeds = np.random.SeedSequence(self.seed).spawn(len(scenario.agvs))
        run_tag = uuid.uuid4().hex[:8]  # channel names are process-global: keep two benches apart
        for placement, agv_seed in zip(scenario.agvs, seeds, strict=True):
            self.agvs.append(self._build_agv(placement, agv_seed, run_tag))
        # Each swap station's own controller, on the plant side: it sees the chassis on its dock, not the
        # vehicle's computer (firmware_sim/swap_station.py).
        fleet_of_packs = [StationVehicle(rig.serial, rig.firmware.body, rig.firmware.bms) for rig in self.agvs]
        self.swap_stations = build_swap_stations(scenario, fleet_of_packs)
        self.crowd: Crowd | None = None
        self.crowd_track: list[tuple[float, list[tuple[float, float]]]] = []  # t, every pedestrian's x, y
        walkers = scenario.pedestrians
        if walkers == 0 and any(f.fault == "pedestrian_step_in" for f in scenario.faults):
            walkers = 1  # the fault needs someone to step in
        if walkers:
            # Its own seed stream: adding pedestrians leaves every AGV's sensor noise as it was.
            crowd_rng = np.random.default_rng(np.random.SeedSequence([self.seed, CROWD_SEED_TAG]))
            self.crowd = Crowd(scenario.layout, crowd_rng, walkers)
            self.plant.add_pedestrians(self.crowd)
        self._wait_for_routes()
        self._released = 0
        self.injector = FaultInjector(self, scenario.faults, self.log)
        self._schedule()
        self.wall_time_s = 0.0
        self.ended_by = "not run"

    # -- construction --------------------------------------------------------------------------------
    def _open(self, listen: list[str], connect: list[str]) -> zenoh.Session:
        session = open_session(listen=listen, connect=connect)
        self._sessions.append(session)
        return session

    def _build_agv(self, placement: AgvPlacement, seed: np.random.SeedSequence, run_tag: str) -> AgvRig:
        sc = self.scenario
        serial, start_node = placement.serial_number, placement.start_node
        node = sc.layout.nodes[start_node]
        x_m, y_m, yaw_rad = placement.start_pose or (node.x_m, node.y_m, node.theta_rad)
        body = self.plant.add_agv(serial, sc.vehicle, x_m, y_m, yaw_rad)
        channel_name = f"{run_tag}-{serial}"
        channel = LockstepCanChannel.get(channel_name, self.clock.now_s, time_us_source=self.clock.now_us,
                                         bitrate_bit_s=sc.can_bitrate_bit_s)
        firmware_bus = can.Bus(interface="agv_lockstep", channel=channel_name)
        firmware = VehicleFirmware(firmware_bus, body, sc.vehicle, seed,
                                   initial_soc=placement.initial_soc, scanner_range_noise_m=sc.scanner_range_noise_m)
        session = self._open([free_loopback_endpoint()], [self.fleet_endpoint])
        config = onboard_config(sc, placement, self.compare_estimators)
        # The onboard computer's controller sends in FIFO order, as Linux SocketCAN does: its RPDOs go out
        # before the SYNC that latches them, whatever their identifiers.
        onboard_bus = can.Bus(interface="agv_lockstep", channel=channel_name, tx_order="fifo")
        if self.recorder is not None:
            self.recorder.tap_can(serial, onboard_bus, firmware_bus)
        computer = OnboardComputer(sc.vehicle, config, onboard_bus,
                                   self._recorded(self._transport(session), serial), self.clock)
        return AgvRig(serial, channel, firmware, computer, session)

    def _transport(self, session: zenoh.Session) -> LockstepTransport:
        transport = LockstepTransport(session, self.ledger)
        self._transports.append(transport)
        return transport

    def _recorded(self, transport: LockstepTransport, receiver: str) -> Transport:
        return transport if self.recorder is None else self.recorder.wrap_transport(transport, receiver)

    def _route_probes(self, fleet_bound_only: bool = False) -> list[tuple[zenoh.Session, str]]:
        manufacturer = self.scenario.vehicle.manufacturer
        probes: list[tuple[zenoh.Session, str]] = []
        for rig in self.agvs:
            probes.append((rig.session, topic_key(manufacturer, rig.serial, Topic.STATE)))
            probes.append((rig.session, topic_key(manufacturer, rig.serial, Topic.CONNECTION)))
            if not fleet_bound_only:
                probes.append((self._fleet_session, topic_key(manufacturer, rig.serial, Topic.ORDER)))
        return probes

    def _wait_for_routes(self, probes: list[tuple[zenoh.Session, str]] | None = None, matched: bool = True,
                         wait_s: float = ROUTE_WAIT_S) -> bool:
        """Zenoh propagates (un)subscriptions asynchronously; a message published before the route exists
        is lost. Probe each direction until Zenoh reports a matching subscriber (or none, with
        matched=False). The simulation is not stepped meanwhile, so the wait changes nothing in a run."""
        deadline = time.monotonic() + wait_s
        for session, key in probes if probes is not None else self._route_probes():
            publisher = session.declare_publisher(key)
            try:
                while _has_subscriber(publisher) is not matched:
                    if time.monotonic() > deadline:
                        if not matched:
                            return False  # e.g. an outside observer subscribes to the same keys
                        raise PeerLostError(f"no subscriber for {key} reachable after {wait_s} s")
                    time.sleep(0.002)
            finally:
                publisher.undeclare()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub
        return True

    def _schedule(self) -> None:
        add = self.scheduler.add
        add("fleet_manager", "bench", self._release_tasks)
        add("fleet_manager", "fleet", lambda _t: self.fleet.step())
        add("fleet_manager", "bench", self._sample)
        add("fleet_manager", "bench", lambda t: self.monitor.watch_fleet(self.fleet, t))
        if self.scenario.faults:
            # Ahead of the firmware in each 1 ms tick: a fault due at t acts on what the nodes do at t.
            add("device_firmware", "bench.faults", self.injector.step)
        for rig in self.agvs:
            c = rig.computer
            for group in ("fleet_link", "wheel_loop", "estimation", "navigation", "motion"):
                add(group, f"{rig.serial}.onboard",
                    _runner(c, group) if self.recorder is None else self.recorder.group_runner(rig.serial, c, group))
            add("device_firmware", f"{rig.serial}.firmware", rig.firmware.step)
        for station in self.swap_stations:
            add("device_firmware", f"station.{station.node_id}", self._station_runner(station))
        add("estimation", "bench", lambda t: self.monitor.watch_onboard(self.agvs, t))
        add("physics", "plant", lambda _t: self.plant.step())
        add("physics", "bench", lambda _t: self.monitor.watch_plant())
        if self.recorder is not None:
            recorder = self.recorder
            add("estimation", "bench.mcap", lambda t: recorder.sample_poses(self.agvs, t))
            add("fleet_manager", "bench.mcap", recorder.poll)

    def _station_runner(self, station: SwapStation) -> Callable[[int], None]:
        def run(now_us: int) -> None:
            for swap in station.step(now_us):
                self.log.add(now_us, "plant", swap.serial, "battery_swap",
                             f"station {station.node_id}: pack {swap.pack_serial} in (old pack at "
                             f"{swap.soc_before * 100:.2f} %, docked {swap.dock_offset_m * 100:.1f} cm off the node)")
        return run

    def send_order(self, order: Order) -> None:
        """Publish a VDA 5050 order to its vehicle from the fleet manager's session, outside the manager's
        dispatch (hil/nav_episode.py drives one route this way; a move order's released nodes are left
        alone by the manager)."""
        key = topic_key(self.scenario.vehicle.manufacturer, order.serial_number, Topic.ORDER)
        self._fleet_transport.publisher(key).put(encode(order))

    def crowd_for_faults(self) -> Crowd:
        if self.crowd is None:
            raise RuntimeError("this bench has no pedestrians")  # the constructor adds one for such faults
        return self.crowd

    def rig(self, serial: str) -> AgvRig:
        for rig in self.agvs:
            if rig.serial == serial:
                return rig
        raise KeyError(f"no AGV {serial!r} on this bench")

    def restart_fleet_manager(self) -> FleetManager:
        """Kill the fleet manager between two steps and start a new one on the same SQLite file, as
        a daemon restarted after a crash: it knows only what the database holds."""
        self._fleet_transport.undeclare_subscriptions()
        self.fleet.close()
        # The old subscriptions must be gone at the vehicles before the new ones count as routed.
        self._wait_for_routes(self._route_probes(fleet_bound_only=True), matched=False, wait_s=2.0)
        self._fleet_transport.sender.close()  # the old manager's last messages go out before the new one's
        self._fleet_transport = self._transport(self._fleet_session)
        self.fleet = FleetManager(self.scenario.layout, TaskStore(self.db_path),
                                  self._recorded(self._fleet_transport, "fleet"), self.clock, self.scenario.fleet)
        self._wait_for_routes()
        return self.fleet

    # -- running -------------------------------------------------------------------------------------
    def _release_tasks(self, now_us: int) -> None:
        tasks = self.scenario.tasks
        while self._released < len(tasks) and tasks[self._released].release_s * 1e6 <= now_us:
            spec = tasks[self._released]
            # The task's load appears at its source node, for the vehicle's lift to take.
            source = self.scenario.layout.nodes[spec.from_node]
            self.plant.place_load(source.x_m, source.y_m, spec.payload_kg)
            self.fleet.submit_task(spec.from_node, spec.to_node, hazardous=spec.hazardous)
            self._released += 1

    def _sample(self, now_us: int) -> None:
        if now_us % SAMPLE_PERIOD_US:
            return
        t = now_us / 1e6
        if self.crowd is not None:
            people = [(float(x), float(y)) for x, y in self.crowd.positions_m]
            self.crowd_track.append((t, people))
            for rig in self.agvs:
                body = rig.firmware.body
                nearest = min((math.hypot(x - body.x_m, y - body.y_m) for x, y in people), default=math.inf)
                rig.closest_pedestrian_m = min(rig.closest_pedestrian_m, nearest)
        for rig in self.agvs:
            body = rig.firmware.body
            rig.truth.append((t, body.x_m, body.y_m, body.yaw_rad))
            ekf = rig.computer.ekf
            rig.estimate.append((t, ekf.x_m, ekf.y_m, ekf.yaw_rad))
            if rig.computer.comparison is not None:
                for name, pose in rig.computer.comparison.poses().items():
                    rig.shadow.setdefault(name, []).append((t, *pose))

    def tasks_done(self) -> int:
        return sum(1 for t in self.fleet.tasks() if t.state is TaskState.DONE)

    def _finished(self, now_us: int) -> bool:
        # Tasks change state only in the fleet manager's step: look no more often than it runs.
        return now_us % rates.RATES["fleet_manager"].period_us == 0 and self._finished_now()

    def run(self, progress: ProgressCallback | None = None, progress_every_s: float = 10.0,
            until_s: float | None = None) -> None:
        """Run until every task is done or the scenario's time limit (or `until_s`, if earlier)."""
        limit_s = self.scenario.time_limit_s if until_s is None else min(until_s, self.scenario.time_limit_s)
        end_us = round(limit_s * 1e6)
        chunk_us = round(progress_every_s * 1e6)
        start = time.perf_counter()
        self.ended_by = "time limit" if limit_s == self.scenario.time_limit_s else f"stopped at {limit_s:g} s"
        while self.clock.now_us() < end_us:
            stop_at = min(end_us, self.clock.now_us() + chunk_us)
            t = self.scheduler.run_until(stop_at, self._finished)
            if progress is not None:
                progress(t / 1e6, self.tasks_done(), len(self.scenario.tasks))
            if t < stop_at or self._finished_now():
                self.ended_by = "all tasks done"
                break
        self.wall_time_s = time.perf_counter() - start

    def _finished_now(self) -> bool:
        return self._released == len(self.scenario.tasks) and all(
            t.state in (TaskState.DONE, TaskState.FAILED) for t in self.fleet.tasks())

    # -- results -------------------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        sim_time_s = self.clock.now_s()
        tasks = self.fleet.tasks()
        done = [t for t in tasks if t.state is TaskState.DONE and t.done_us is not None]
        task_times = [(t.done_us - t.created_us) / 1e6 for t in done if t.done_us is not None]
        errors: list[float] = []
        yaw_errors: list[float] = []
        per_agv: dict[str, Any] = {}
        for rig in self.agvs:
            e = [math.hypot(a[1] - b[1], a[2] - b[2]) for a, b in zip(rig.truth, rig.estimate, strict=True)]
            ye = [abs(math.remainder(a[3] - b[3], math.tau)) for a, b in zip(rig.truth, rig.estimate, strict=True)]
            errors += e
            yaw_errors += ye
            c = rig.computer
            onboard = onboard_fields(c)
            per_agv[rig.serial] = {
                "distance_driven_m": round(rig.firmware.body.distance_m, 3),
                "position_rmse_m": _rms(e),
                "position_max_error_m": round(max(e, default=0.0), 4),
                "can_frames": rig.channel.frames_sent,
                "can_frames_per_sim_s": round(rig.channel.frames_sent / sim_time_s, 1) if sim_time_s else 0.0,
                **{k: onboard[k] for k in _NAVIGATION_FIELDS},
                "battery_soc_percent": round(rig.firmware.bms.soc * 100.0, 3),
                "battery_swaps": rig.firmware.bms.swaps,
                "energy_used_kj": round(rig.firmware.bms.energy_used_j / 1000.0, 3),
                "payload_kg": round(rig.firmware.body.payload_kg, 3),  # on the lift at the end of the run
                "deadline_overruns": onboard["deadline_overruns"],
                # Starts past their deadline on the groups' own (simulated) clock: 0 in lockstep, and repeatable.
                "late_periods": onboard["late_periods"],
                "can_bus": rig.channel.bus_report(),
                "marker_fixes": onboard["marker_fixes"],
                "estimator": onboard["estimator"],
                **{k: onboard[k] for k in ("navigation_policy",) if k in onboard},
            }
            if rig.shadow:
                per_agv[rig.serial]["estimators"] = {
                    "ekf_odometry_imu_markers": _errors(rig.truth, rig.estimate),
                    **{name: _errors(rig.truth, track) for name, track in rig.shadow.items()}}
        collisions = [
            {"time_s": round(ev.time_s, 3), "agv": ev.agv, "other": ev.other,
             "relative_speed_m_s": round(ev.relative_speed_m_s, 3)}
            for ev in self.plant.collisions
        ]
        overruns = sum(a["deadline_overruns"] for a in per_agv.values())
        return {
            "scenario": self.scenario.name,
            "seed": self.seed,
            "ended_by": self.ended_by,
            "tasks_total": len(self.scenario.tasks),
            "tasks_done": len(done),
            "tasks_failed": sum(1 for t in tasks if t.state is TaskState.FAILED),
            "mean_task_time_s": round(float(np.mean(task_times)), 3) if task_times else None,
            "distance_driven_m": round(sum(a["distance_driven_m"] for a in per_agv.values()), 3),
            "collisions": len(collisions),
            "collision_events": collisions,
            "position_rmse_m": _rms(errors),
            "position_max_error_m": round(max(errors, default=0.0), 4),
            "yaw_rmse_deg": round(math.degrees(_rms(yaw_errors)), 4),
            "deadline_overruns": overruns,
            "sim_time_s": round(sim_time_s, 3),
            "wall_time_s": round(self.wall_time_s, 3),
            "real_time_factor": round(sim_time_s / self.wall_time_s, 2) if self.wall_time_s else None,
            "can_frames_per_sim_s_per_agv": round(
                float(np.mean([a["can_frames_per_sim_s"] for a in per_agv.values()])), 1),
            "fleet": dict(sorted(self.fleet.stats.items())),
            # Seed 001's overlap ratio over the hazardous carriers' fleet steps (fleet.hazard_steps / _overlaps).
            "hazard_overlap_ratio": round(self.fleet.hazard_overlap_ratio(), 6),
            "zenoh_foreign_messages_ignored": self.ledger.foreign_messages,
            "swap_stations": {st.node_id: [dataclasses.asdict(r) for r in st.swaps] for st in self.swap_stations},
            "faults": self.injector.report(self.log),
            "pedestrians": len(self.crowd.pedestrians) if self.crowd is not None else 0,
            "pedestrian_closest_approach_m": {
                rig.serial: round(rig.closest_pedestrian_m, 3) if math.isfinite(rig.closest_pedestrian_m) else None
                for rig in self.agvs},
            "run_log_events": len(self.log.events),
            "agvs": per_agv,
            "tasks": [
                {"task_id": t.task_id, "from": t.from_node, "to": t.to_node, "state": str(t.state),
                 "vehicle": t.vehicle, "created_s": t.created_us / 1e6,
                 "done_s": t.done_us / 1e6 if t.done_us is not None else None}
                for t in tasks
            ],
            # Measured on the wall clock: these differ from run to run, everything else repeats.
            "wall_clock_fields": ["wall_time_s", "real_time_factor", "deadline_overruns", "timing",
                                  "agvs.*.deadline_overruns",
                                  # its latency is the wall clock's, and a budget miss changes the run
                                  *(["agvs.*.navigation_policy"]
                                    if any(r.computer.nav_node is not None for r in self.agvs) else [])],
            "timing": self.timing_breakdown(),
        }

    def timing_breakdown(self) -> dict[str, Any]:
        """Wall time per lockstep node, per simulated second and per call; each onboard rate group's
        execution time and its period on the simulated and the wall clock (onboard/timing.py)."""
        sim_s = self.clock.now_s() or 1.0
        nodes: dict[str, dict[str, float]] = {}
        for key, entry in sorted(self.scheduler.timing.items()):
            nodes[key] = {
                "calls": entry.calls,
                "wall_ms_per_sim_s": round(entry.wall_ns / 1e6 / sim_s, 3),
                "us_per_call": round(entry.wall_ns / 1e3 / entry.calls, 2) if entry.calls else 0.0,
            }
        per_agv_onboard = {rig.serial: _with_tails(rig.computer) for rig in self.agvs}
        return {"lockstep_nodes": nodes, "onboard_rate_groups": per_agv_onboard,
                "lockstep_tick_us": self.scheduler.tick_us, "lockstep_steps": self.scheduler.steps}

    def close(self) -> None:
        for rig in self.agvs:
            rig.computer.close()
            rig.computer.can.bus.shutdown()
            rig.firmware.close()
            LockstepCanChannel.remove(rig.channel.name)
        self.fleet.close()
        for transport in self._transports:
            transport.sender.close()  # what was put before close reaches Zenoh, and the threads end
        for session in self._sessions:
            session.close()  # type: ignore[no-untyped-call]  # untyped in zenoh's stub
        self.plant.close()
        if self._tmp is not None:
            self._tmp.cleanup()


def onboard_config(scenario: Scenario, placement: AgvPlacement, compare_estimators: bool = False) -> OnboardConfig:
    """The onboard computer's commissioning data for one vehicle of a scenario (this bench and the real-time
    `agv onboard run` build it the same way)."""
    sc, node = scenario, scenario.layout.nodes[placement.start_node]
    x_m, y_m, yaw_rad = placement.start_pose or (node.x_m, node.y_m, node.theta_rad)
    return OnboardConfig(
        manufacturer=sc.vehicle.manufacturer, serial_number=placement.serial_number, map_id=sc.layout.map_id,
        start_x_m=x_m, start_y_m=y_m, start_yaw_rad=yaw_rad, start_node_id=placement.start_node,
        floor_markers=sc.layout.markers, layout=sc.layout, compare_estimators=compare_estimators,
        navigation=sc.navigation,
    )


_NAVIGATION_FIELDS = ("orders_accepted", "order_updates_accepted", "orders_rejected", "nodes_traversed",
                      "nodes_passed_outside_deviation", "max_cross_track_m", "mode", "errors")


def onboard_fields(c: OnboardComputer) -> dict[str, Any]:
    """The per-AGV summary fields that come from the onboard computer alone (the SIL summary's `agvs.*`
    without the plant's and the bus's): the same keys in a real-time onboard process's summary."""
    return {
        # New orders and the updates that extend them (VDA 5050 §6.6.2), counted apart; an update that
        # repeats what the vehicle holds is in neither.
        "orders_accepted": c.executor.orders_started,
        "order_updates_accepted": c.executor.updates_accepted,
        "orders_rejected": c.nav.orders_rejected,
        "nodes_traversed": c.nav.nodes_traversed,
        "nodes_passed_outside_deviation": c.nav.nodes_passed_outside_deviation,
        "max_cross_track_m": round(c.nav.max_cross_track_m, 4),
        "mode": str(c.supervisor.mode),
        "errors": [e_.error_type for e_ in c.errors()],
        "deadline_overruns": sum(t.overruns for t in c.timers.values()),
        "late_periods": sum(t.scheduled_period.late for t in c.timers.values()),
        "marker_fixes": {"fused": c.ekf.fused_marker, "gated_out": c.ekf.rejected_marker,
                         "refused_by_map_check": c.markers.unknown + c.markers.implausible},
        "estimator": {"rejected_odometry": c.ekf.rejected_odometry, "rejected_gyro": c.ekf.rejected_gyro,
                      "slip_events": c.ekf.slip_events, "slip_time_s": round(c.ekf.slip_time_s, 2),
                      "slip_resets": c.ekf.slip_resets, "rest_resets": c.ekf.rest_resets},
        # Where the run's time went by vehicle mode, and the supervisor's trips, clears and resumes (the
        # first 200): a real-time run shows each fault and how it ended (decision 77).
        "mode_time_s": mode_time_s(c.supervisor.transitions, c.clock.now_us()),
        "supervisor_events": [[round(t_us / 1e6, 3), name, how] for t_us, name, how in c.supervisor.events[:200]],
        # Only with the learned planner: a follower run's summary is as before.
        **({} if c.nav_node is None else {"navigation_policy": c.nav_node.summary()}),
    }


def mode_time_s(transitions: list[tuple[int, Mode]], now_us: int) -> dict[str, float]:
    """Seconds spent in each supervisor mode, from its first transition to `now_us`."""
    out: dict[str, float] = {}
    for (t_us, mode), end_us in zip(transitions, [t for t, _ in transitions[1:]] + [now_us], strict=True):
        out[str(mode)] = round(out.get(str(mode), 0.0) + max(0, end_us - t_us) / 1e6, 3)
    return out


def _has_subscriber(publisher: zenoh.Publisher) -> bool:
    # zenoh 1.x returns a MatchingStatus object; its stub says bool.
    status: object = publisher.matching_status
    return bool(getattr(status, "matching", status))


TAIL_QUANTILES = (0.0, 10.0, 25.0, 50.0, 75.0, 90.0, 95.0, 99.0, 99.9, 100.0)  # for `agv profile` plots


def _with_tails(computer: OnboardComputer) -> dict[str, Any]:
    """The onboard timing summary plus p99.9 and a few quantiles of each histogram (`agv profile`)."""
    out = computer.timing_summary()
    for name, timer in computer.timers.items():
        entry = out[name]
        if not timer.count:
            continue
        entry["p99_9_us"] = round(timer.execution_ns.percentile(99.9) / 1000.0, 2)
        entry["quantiles_us"] = {f"{q:g}": round(timer.execution_ns.percentile(q) / 1000.0, 2) for q in TAIL_QUANTILES}
        for key, stats in (("period_scheduled_clock", timer.scheduled_period),
                           ("period_wall_clock", timer.wall_period)):
            entry[key]["error_p99_9_us"] = round(stats.error_ns.percentile(99.9) / 1000.0, 2)
            entry[key]["error_quantiles_us"] = {f"{q:g}": round(stats.error_ns.percentile(q) / 1000.0, 2)
                                                for q in TAIL_QUANTILES}
    return out


def _runner(computer: OnboardComputer, group: str) -> Callable[[int], None]:
    def run(now_us: int) -> None:
        computer.run(group, now_us)
    return run


def _errors(truth: list[tuple[float, float, float, float]],
            track: list[tuple[float, float, float, float]]) -> dict[str, float]:
    e = [math.hypot(a[1] - b[1], a[2] - b[2]) for a, b in zip(truth, track, strict=True)]
    ye = [abs(math.remainder(a[3] - b[3], math.tau)) for a, b in zip(truth, track, strict=True)]
    return {"position_rmse_m": _rms(e), "position_max_error_m": round(max(e, default=0.0), 4),
            "yaw_rmse_deg": round(math.degrees(_rms(ye)), 4)}


def _rms(values: list[float]) -> float:
    return round(math.sqrt(sum(v * v for v in values) / len(values)), 5) if values else 0.0
