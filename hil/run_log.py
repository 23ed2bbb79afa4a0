"""The run log of a bench: what happened, when, to whom, in simulated time.

Faults the bench injects, and what the system did about them: onboard mode changes and the errors a
vehicle reports, the fleet manager's task and vehicle events, contacts in the plant. The monitor
only reads the components (as an observer on a test stand would), it never changes them, so a run
with the log is the same run as one without.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

from firmware_sim.plant import Plant
from fleet_manager.manager import FleetManager
from interfaces import rates
from onboard.protective_field import FieldState
from onboard.vehicle_computer import OnboardComputer


@dataclass(frozen=True)
class LogEvent:
    t_s: float
    source: str  # "fault", "onboard", "fleet", "plant", "bench"
    agv: str | None
    event: str  # a short machine-readable name: "mode", "error+", "error-", "task", "collision", ...
    detail: str

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class RunLog:
    def __init__(self) -> None:
        self.events: list[LogEvent] = []

    def add(self, t_us: int, source: str, agv: str | None, event: str, detail: str) -> LogEvent:
        entry = LogEvent(round(t_us / 1e6, 6), source, agv, event, detail)
        self.events.append(entry)
        return entry

    def ordered(self) -> list[LogEvent]:
        """In time order (mode changes are entered with their exact time, a little after it happened)."""
        return sorted(self.events, key=lambda e: e.t_s)

    def write_jsonl(self, path: Path) -> Path:
        with path.open("w", encoding="utf-8") as f:
            for entry in self.ordered():
                f.write(json.dumps(entry.as_dict(), sort_keys=True) + "\n")
        return path

    def after(self, t_s: float, until_s: float | None = None, agv: str | None = None,
              sources: Iterable[str] = ("onboard", "fleet", "plant")) -> list[LogEvent]:
        """Events from `t_s` on (up to `until_s`), of one AGV or of the whole fleet."""
        wanted = set(sources)
        return [e for e in self.ordered()
                if e.source in wanted and e.t_s >= t_s and (until_s is None or e.t_s < until_s)
                and (agv is None or e.agv in (agv, None))]


class _Rig(Protocol):
    serial: str

    @property
    def computer(self) -> OnboardComputer: ...


COUNTER_REPORT_PERIOD_US = 1_000_000  # onboard loss counters are summed up in the log once a second
SLIP_START_M_S = 0.05  # roller slip that counts as the wheels losing grip
SLIP_END_M_S = 0.02
SLIP_START_STEPS = 20_000 // rates.RATES["physics"].period_us  # 20 ms above the start threshold
SLIP_END_STEPS = 100_000 // rates.RATES["physics"].period_us  # 100 ms below the end threshold


@dataclass
class _SlipWatch:
    slipping: bool = False
    steps: int = 0  # consecutive steps beyond the threshold that would change `slipping`
    peak_m_s: float = 0.0


class ReactionMonitor:
    """Watches the bench's components and writes their changes into the run log."""

    def __init__(self, log: RunLog, plant: Plant) -> None:
        self.log = log
        self.plant = plant
        self._modes_seen: dict[str, int] = {}
        self._errors: dict[str, set[tuple[str, str, str]]] = {}
        self._tasks: dict[str, tuple[str, str | None]] = {}
        self._connections: dict[str, tuple[str, bool]] = {}
        self._stats: dict[str, int] = {}
        self._fleet: FleetManager | None = None
        self._collisions_seen = 0
        self._slip: dict[str, _SlipWatch] = {}
        self._counters: dict[str, dict[str, int]] = {}
        self._field: dict[str, tuple[bool, bool]] = {}  # (protective stop, warning) as last logged
        self._next_counter_report_us = COUNTER_REPORT_PERIOD_US

    def watch_onboard(self, rigs: Iterable[_Rig], now_us: int) -> None:
        for rig in rigs:
            computer = rig.computer
            transitions = computer.supervisor.transitions
            seen = self._modes_seen.get(rig.serial, 0)
            for t_us, mode in transitions[seen:]:
                self.log.add(t_us, "onboard", rig.serial, "mode", str(mode))
            self._modes_seen[rig.serial] = len(transitions)
            now = {(e.error_type, e.error_level, e.error_description or "") for e in computer.errors()}
            before = self._errors.get(rig.serial, set())
            for error_type, level, description in sorted(now - before):
                self.log.add(now_us, "onboard", rig.serial, "error+", f"{error_type} ({level}): {description}")
            for error_type, level, description in sorted(before - now):
                self.log.add(now_us, "onboard", rig.serial, "error-", f"{error_type} ({level}): {description}")
            self._errors[rig.serial] = now
            self._watch_field(rig.serial, computer, now_us)
        if now_us >= self._next_counter_report_us:
            self._next_counter_report_us += COUNTER_REPORT_PERIOD_US
            for rig in rigs:
                self._report_counters(rig.serial, rig.computer, now_us)

    def _watch_field(self, serial: str, computer: OnboardComputer, now_us: int) -> None:
        latch = computer.field_latch
        key = (latch.stopping, latch.state is FieldState.WARNING)
        before = self._field.get(serial, (False, False))
        if key == before:
            return
        self._field[serial] = key
        verdict = latch.last_verdict
        nearest = None if verdict is None else verdict.nearest_ahead_m
        near = "" if nearest is None else f", nearest {nearest:.2f} m"
        if key[0] and not before[0]:
            self.log.add(now_us, "onboard", serial, "field", f"protective stop{near}")
        elif before[0] and not key[0]:
            self.log.add(now_us, "onboard", serial, "field", "protective field clear: moving again")
        if key[1] and not before[1]:
            self.log.add(now_us, "onboard", serial, "field", f"warning field: speed capped{near}")

    def _report_counters(self, serial: str, computer: OnboardComputer, now_us: int) -> None:
        """What the vehicle noticed of a bad bus or a bad sensor: the growth of its loss counters."""
        counters: dict[str, int] = {"malformed CANopen frames": computer.master.stats.malformed_frames}
        for channel in computer.sensors.channels.values():
            for what in ("lost", "malformed", "stale"):
                counters[f"{channel.name} {what}"] = getattr(channel, what)
        scanner = computer.sensors.scanner
        for what in ("incomplete", "lost", "stale", "frozen", "malformed"):
            counters[f"scans {what}"] = getattr(scanner, what)
        before = self._counters.get(serial, {})
        grown = [f"{key} +{value - before.get(key, 0)}" for key, value in counters.items()
                 if value > before.get(key, 0)]
        if grown:
            self.log.add(now_us, "onboard", serial, "counters", ", ".join(grown))
        self._counters[serial] = counters

    def watch_fleet(self, fleet: FleetManager, now_us: int) -> None:
        if fleet is not self._fleet:
            if self._fleet is not None:
                self.log.add(now_us, "fleet", None, "restart", "a new fleet manager took over the task database")
            self._fleet = fleet
            self._stats = dict(fleet.stats)  # a new manager counts from zero: no spurious "N -> 0"
        for task in fleet.tasks():
            key = (str(task.state), task.vehicle)
            if self._tasks.get(task.task_id) != key:
                self._tasks[task.task_id] = key
                self.log.add(now_us, "fleet", task.vehicle, "task",
                             f"{task.task_id} {task.from_node}->{task.to_node} {task.state}")
        for view in fleet.vehicles():
            key2 = (view.connection_state, view.alive)
            if self._connections.get(view.serial_number) != key2:
                self._connections[view.serial_number] = key2
                self.log.add(now_us, "fleet", view.serial_number, "vehicle",
                             f"connection {view.connection_state}, {'alive' if view.alive else 'liveliness lost'}")
        for name, value in sorted(fleet.stats.items()):
            before = self._stats.get(name, 0)
            if value != before and name not in ("orders_sent", "tasks_done"):
                self.log.add(now_us, "fleet", None, "stat", f"{name} {before} -> {value}")
            self._stats[name] = value

    def watch_plant(self) -> None:
        plant = self.plant
        for event in plant.collisions[self._collisions_seen:]:
            self.log.add(round(event.time_s * 1e6), "plant", event.agv, "collision",
                         f"with {event.other} at {event.relative_speed_m_s:.3f} m/s")
        self._collisions_seen = len(plant.collisions)
        now_us = round(plant.time_s * 1e6)
        for name, body in plant.agvs.items():
            w = body.wheels
            # Roller slip after the step: zero while the rollers grip, whatever the torque.
            slip = body.model.roller_slip_m_s((w[0].speed_rad_s, w[1].speed_rad_s, w[2].speed_rad_s, w[3].speed_rad_s),
                                              body.twist_body)
            worst = max(abs(slip[0]), abs(slip[1]), abs(slip[2]), abs(slip[3]))
            watch = self._slip.setdefault(name, _SlipWatch())
            if watch.slipping:
                watch.peak_m_s = max(watch.peak_m_s, worst)
                watch.steps = watch.steps + 1 if worst < SLIP_END_M_S else 0
                if watch.steps >= SLIP_END_STEPS:
                    watch.slipping, watch.steps = False, 0
                    self.log.add(now_us, "plant", name, "slip-",
                                 f"wheels grip again (peak slip {watch.peak_m_s:.3f} m/s)")
            else:
                watch.steps = watch.steps + 1 if worst > SLIP_START_M_S else 0
                if watch.steps >= SLIP_START_STEPS:
                    watch.slipping, watch.steps, watch.peak_m_s = True, 0, worst
                    self.log.add(now_us, "plant", name, "slip+", f"wheels slip on the floor ({worst:.3f} m/s, "
                                 f"friction {plant.friction_at(body.x_m, body.y_m, body.friction_coefficient[0]):g})")
