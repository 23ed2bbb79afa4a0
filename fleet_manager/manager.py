"""The fleet manager core: deterministic and step-driven.

Each `step()` reads what arrived (liveliness, connection, state), follows the orders in flight
(progress, completion, failure) and dispatches pending tasks. Time comes only from the injected Clock
and every collection is walked in a fixed order, so the lockstep bench gets the same run twice.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import logging
from collections.abc import Callable
from dataclasses import dataclass

from fleet_manager.auto_resume import AutoResume, Verdict
from fleet_manager.battery import BatteryPlanner, StationQueue
from fleet_manager.config import FleetConfig, load_fleet_config
from fleet_manager.dispatcher import DISPATCHERS
from fleet_manager.graph import RoadGraph
from fleet_manager.order_builder import (
    build_cancel_order,
    build_instant_action,
    build_move_order,
    build_order,
    build_swap_order,
    drop_action_id,
    pick_action_id,
    release_slice,
    swap_action_id,
)
from fleet_manager.planning.deadlock import WaitForGraph
from fleet_manager.planning.hazard import (
    RouteSetPrediction,
    overlap_ratio,
    overlaps_at,
    plan_hazard_route,
    separation_zones,
)
from fleet_manager.planning.lane_graph import LaneGraph
from fleet_manager.task_store import TaskRecord, TaskState, TaskStore
from fleet_manager.traffic import ReservationConflictError, ReservationTable
from fleet_manager.vehicle_tracker import VehicleTracker, VehicleView
from interfaces.layout import Layout
from interfaces.transport import Clock, Outlet, Received, Transport, iso_timestamp
from interfaces.vda5050 import (
    ActionStatus,
    Connection,
    ConnectionState,
    ErrorLevel,
    HeaderIds,
    Order,
    State,
    Topic,
    actions,
    all_vehicles_key,
    decode,
    encode,
    parse_topic_key,
    topic_key,
)

__all__ = ["DEFAULT_FLEET_CONFIG", "STAT_KEYS", "FleetConfig", "FleetManager", "load_fleet_config"]

log = logging.getLogger(__name__)

STAT_KEYS = (
    "orders_sent",
    "tasks_done",
    "tasks_failed",
    "tasks_failed_with_load",  # the vehicle failed after its pick: the load is on it
    "requeued",
    "cancels_sent",
    "instant_actions_sent",
    "malformed_messages",
    "ignored_messages",
    "reservation_conflicts",
    "tasks_recovered",
    "swaps_requested",
    "swaps_done",
    "swaps_failed",
    "tasks_refused_for_battery",
    "order_updates_sent",  # base extensions and new horizons (same orderId, orderUpdateId + 1)
    "reroutes",  # new horizons around a vehicle that stands in the way
    "deadlocks_detected",
    "deadlocks_resolved",
    "deadlocks_unresolved",  # cycles no vehicle of which could give way (tried again while they last)
    "reservation_overlaps",  # steps on which two vehicles held one node or lane: must stay 0
    "idle_vehicles_moved",  # move orders sent to idle vehicles standing in a hazard's way or blocking one
    "idle_moves_failed",  # move orders given up (vehicle lost, timeout, dropped)
    "idle_vehicles_unmovable",  # idle vehicles in the way with no free node to go to (counted once per place)
    "hazard_routes_separated",  # hazardous tasks whose loaded leg keeps the separation from every other route
    "hazard_steps",  # fleet steps x hazardous carriers: the overlap ratio's denominator
    "hazard_overlaps",  # other vehicles whose last node lay within a carrier's separation, summed over them
    "auto_resumes_sent",  # resume actions the error-recovery policy sent (decision 77)
    "auto_resume_recoveries",  # faults it resumed: the vehicle healthy again, its order kept
    "auto_resume_give_ups",  # faults it resumed in vain (the order then given up as without it)
)

_US_PER_S = 1_000_000
# build_swap_order's defaults: the dock takes the 5 cm of any stop; nodes passed through 0.3 m
SWAP_DEVIATION_XY_M = 0.05
SWAP_DEVIATION_THETA_RAD = 0.1
PASS_THROUGH_DEVIATION_XY_M = 0.3
DEFAULT_FLEET_CONFIG = FleetConfig()
_LOST_LINK = frozenset({ConnectionState.CONNECTIONBROKEN.value, ConnectionState.OFFLINE.value})
# The vehicle's own warning while it stands at its decision point waiting for an update: the manager is
# holding it there on purpose (traffic), so it is no reason to give the order up.
ORDER_UPDATE_TIMEOUT_ERROR = "orderUpdateTimeout"
_MAX_SIDINGS = 12  # free nodes tried per vehicle when a deadlock is resolved through a siding
# A route that meets no other vehicle's route is taken if it is at most this much longer than the shortest
# one that may meet them (decision 53): waiting behind or around another costs about as much.
_DETOUR_FACTOR = 1.25
# A hazardous task's loaded leg that keeps its separation from every other route is taken if it is at most
# this much longer than the plain one (decision 56): beyond that the plain route and waiting are cheaper.
_HAZARD_DETOUR_FACTOR = 2.0
_HAZARD_MAX_EXPANSIONS = 20_000


@dataclass
class _Release:
    """One order released incrementally: the whole route built once, and what the vehicle was sent."""

    full: Order  # every node of the route, as the builders make it (all released)
    rebuild: Callable[[list[str]], Order]  # the same order over another path (a new horizon)
    stops: Callable[[list[str]], list[int]]  # indices of the nodes the route must visit (pick, drop, ...)
    released_end: int  # index in full.nodes of the decision point the vehicle was last told
    update_id: int  # orderUpdateId of the last message sent
    message: Order  # that message, for a resend
    sent_us: int
    created_us: int
    new_horizon: bool = False  # the horizon was re-planned: an update is due even without a longer base

    @property
    def path(self) -> list[str]:
        return [n.node_id for n in self.full.nodes]

    def index_of(self, sequence_id: int) -> int | None:
        i, odd = divmod(sequence_id - self.full.nodes[0].sequence_id, 2)
        return i if not odd and 0 <= i < len(self.full.nodes) else None


@dataclass
class _OrderInFlight:
    task_id: str
    seq: int
    vehicle: str  # serial number
    order_id: str
    started_us: int  # when this manager sent it, or took it over from the store after a restart
    recovered: bool  # taken over from the store: route unknown until the vehicle's state tells it
    routed: bool  # the reservation table holds this order's route
    hazardous: bool = False
    release: _Release | None = None  # None: recovered and not yet rebuilt, or nothing left to release
    seen: bool = False  # a state of the vehicle was looked at since this manager owns the order
    acknowledged: bool = False  # a state of the vehicle showed this order id
    # Time the vehicle reported itself paused (VDA 5050 startPause) does not count toward the order
    # timeout: an operator's pause must not make the fleet give the task up.
    paused_us: int = 0
    paused_since_us: int | None = None

    def active_us(self, now_us: int) -> int:
        """Time since the order was sent, less the time the vehicle spent paused."""
        ongoing = 0 if self.paused_since_us is None else now_us - self.paused_since_us
        return now_us - self.started_us - self.paused_us - ongoing


@dataclass
class _Swap:
    """A vehicle booked at a swap station: queued, then on its way and swapping once `order_id` is set."""

    vehicle: str
    station: str  # node id
    order_id: str | None = None
    started_us: int = 0
    acknowledged: bool = False
    release: _Release | None = None


@dataclass
class _Move:
    """An idle vehicle sent out of the way (a hazard's separation, or a vehicle it blocks) to `target`."""

    vehicle: str
    target: str
    order_id: str
    started_us: int
    release: _Release
    acknowledged: bool = False


class FleetManager:
    def __init__(
        self,
        layout: Layout,
        store: TaskStore,
        transport: Transport,
        clock: Clock,
        config: FleetConfig = DEFAULT_FLEET_CONFIG,
    ) -> None:
        if config.dispatcher not in DISPATCHERS:
            raise ValueError(f"unknown dispatcher {config.dispatcher!r}; known: {sorted(DISPATCHERS)}")
        self.layout = layout
        self.graph = RoadGraph(layout)
        self.store = store
        self.transport = transport
        self.clock = clock
        self.config = config
        self.tracker = VehicleTracker(config.manufacturer_filter)
        self.lane_graph = LaneGraph.from_road_graph(self.graph)
        if config.hazard_separation_m is not None:
            zones = separation_zones(self.lane_graph, hops=None, metres=config.hazard_separation_m)
        else:
            zones = separation_zones(self.lane_graph, hops=config.hazard_separation_hops)
        self.zones = zones
        self.reservations = ReservationTable(zones)
        self._moves: dict[str, _Move] = {}  # vehicle -> its move out of the way (in memory, like swaps)
        self._unmovable: dict[str, str] = {}  # vehicle -> node where "no free node" was counted
        self._waiting_since: dict[str, int] = {}  # vehicle -> since when it stands at its decision point, held up
        self._deadlocks_seen: set[frozenset[str]] = set()  # cycles counted (each once while it lasts)
        self._deadlocks_failed: set[frozenset[str]] = set()
        self._recovery_conflicts: set[str] = set()  # recovered tasks whose route conflicted (logged once)
        # Nothing is reserved beyond a vehicle's base until every vehicle was entered in the table once
        # (parked or routed): a restarted manager must not release a node another vehicle stands on.
        self._table_complete = False
        self.dispatcher = DISPATCHERS[config.dispatcher]()
        self.battery = BatteryPlanner(config, self.graph)
        self._stations = {st.node_id: StationQueue(st) for st in config.swap_stations}
        self._swaps: dict[str, _Swap] = {}  # vehicle -> its booking (in memory: a restart forgets the queue)
        self._battery_logged: set[str] = set()  # vehicles whose "no station" was logged
        self.auto_resume = None if config.auto_resume is None else AutoResume(config.auto_resume)
        self._resuming: set[str] = set()  # vehicles whose FATAL errors the policy is resuming: orders held
        self.stats: dict[str, int] = dict.fromkeys(STAT_KEYS, 0)
        self._header_ids: dict[str, HeaderIds] = {}
        self._outlets: dict[str, Outlet] = {}
        self._conflicts_reported: dict[str, str] = {}  # vehicle -> node of the parking conflict logged
        # vehicle -> (order given up, when cancelOrder was last sent): chased until the vehicle drops it,
        # so a vehicle that missed the cancel (link down) does not resume a route it no longer holds.
        self._abandoned: dict[str, tuple[str, int | None]] = {}
        self._liveliness = transport.watch_liveliness(all_vehicles_key(Topic.CONNECTION))
        self._connections = transport.subscribe(all_vehicles_key(Topic.CONNECTION))
        self._states = transport.subscribe(all_vehicles_key(Topic.STATE))

        now_us = clock.now_us()
        # A restarted manager takes over the orders in flight; it never sends them again.
        self._in_flight: dict[str, _OrderInFlight] = {}
        for task in store.in_state(TaskState.ASSIGNED):
            if task.vehicle is None or task.order_id is None:
                continue
            self._in_flight[task.task_id] = _OrderInFlight(
                task.task_id, task.seq, task.vehicle, task.order_id, now_us, recovered=True, routed=False,
                hazardous=task.hazardous,
            )
            self.stats["tasks_recovered"] += 1
            log.info("recovered task %s: order %s on vehicle %s", task.task_id, task.order_id, task.vehicle)
        # Dispatch waits (this long at most) for recovered vehicles to report, so that no new route is
        # planned through a route still unknown.
        self._recovery_deadline_us = now_us + int(config.state_timeout_s * _US_PER_S)

    # ---------------------------------------------------------------------------------------------
    # public API

    def submit_task(self, from_node: str, to_node: str, task_id: str | None = None,
                    hazardous: bool = False) -> TaskRecord:
        """A transport task; a hazardous one's vehicle keeps the configured separation from every other
        routed vehicle while it carries the load (from its pick to its drop)."""
        for what, node in (("from", from_node), ("to", to_node)):
            if not self.graph.has_node(node):
                raise ValueError(f"task {what} node {node!r} is not in layout {self.layout.name!r}")
        task = self.store.add(from_node, to_node, self.clock.now_us(), task_id, hazardous=hazardous)
        log.info("task %s submitted: %s -> %s%s", task.task_id, from_node, to_node, " (hazardous)" if hazardous else "")
        return task

    def send_instant_action(self, serial_number: str, action_type: str) -> str:
        """An operator's instant action (e.g. `resume` after an e-stop) to a known vehicle; returns its
        action id. The vehicle's state reports whether it was done."""
        view = next((v for v in self.tracker.vehicles() if v.serial_number == serial_number), None)
        if view is None:
            raise ValueError(f"vehicle {serial_number!r} has never reported to this fleet manager")
        header_id = self._next_header_id(serial_number, Topic.INSTANT_ACTIONS)
        return self._send_instant_action(view, action_type, f"operator-{action_type}-{header_id}", header_id)

    def _send_instant_action(self, view: VehicleView, action_type: str, action_id: str, header_id: int) -> str:
        message = build_instant_action(header_id, iso_timestamp(self.clock.utc()), view.manufacturer,
                                       view.serial_number, action_type, action_id)
        self._outlet(topic_key(view.manufacturer, view.serial_number, Topic.INSTANT_ACTIONS)).put(encode(message))
        self.stats["instant_actions_sent"] += 1
        log.info("instant action %s (%s) sent to vehicle %s", action_type, action_id, view.serial_number)
        return action_id

    def set_broken(self, node_id: str, broken: bool, reason: str = "") -> None:
        """Mark a station or machine (a task's pick or drop node) broken or repaired. A broken one gets no
        new work: tasks to or from it wait, PENDING, until it is repaired; orders already sent go on."""
        if not self.graph.has_node(node_id):
            raise ValueError(f"node {node_id!r} is not in layout {self.layout.name!r}")
        if broken:
            self.store.set_broken(node_id, reason or "marked broken", self.clock.now_us())
            log.warning("node %s marked broken: %s", node_id, reason or "no reason given")
        elif self.store.clear_broken(node_id):
            log.info("node %s back in service", node_id)

    def broken_nodes(self) -> dict[str, str]:
        """node id -> reason, of every station or machine marked broken."""
        return {node: reason for node, (reason, _) in self.store.broken().items()}

    def step(self) -> None:
        now_us = self.clock.now_us()
        self._receive(now_us)
        self._auto_resume(now_us)
        for order in sorted(self._in_flight.values(), key=lambda o: o.seq):
            self._follow(order, now_us)
        for vehicle in sorted(self._swaps):
            self._follow_swap(self._swaps[vehicle], now_us)
        for vehicle in sorted(self._moves):
            self._follow_move(self._moves[vehicle], now_us)
        self._measure_hazard_overlap()
        self._chase_abandoned(now_us)
        self._park_vehicles()
        self._table_complete = now_us >= self._recovery_deadline_us or all(
            o.routed for o in self._in_flight.values() if o.recovered)
        self._clear_hazard_ways(now_us)
        self._traffic(now_us)
        self._dispatch(now_us)

    def tasks(self) -> list[TaskRecord]:
        return self.store.all()

    def traffic_view(self, serial: str) -> dict[str, object]:
        """What the traffic rule holds for a vehicle now (for `agv fleet status`): its nodes, lanes and
        decision point, whom it waits for, whether it keeps a hazard separation, and the fleet's counters."""
        table = self.reservations
        route = table.route(serial)
        return {
            "held_nodes": sorted(table.nodes_of(serial)),
            "held_lanes": sorted(table.lanes_of(serial)),
            "decision_point": None if route is None else route.path[route.held_end],
            "horizon": [] if route is None else route.path[route.held_end + 1 :],
            "waiting_on": None if route is None else route.waiting_on,
            "hazardous": table.is_hazardous(serial),
            "counters": {k: self.stats[k] for k in ("order_updates_sent", "reroutes", "deadlocks_detected",
                                                    "deadlocks_resolved", "deadlocks_unresolved",
                                                    "reservation_overlaps", "idle_vehicles_moved",
                                                    "idle_vehicles_unmovable", "hazard_steps", "hazard_overlaps")},
            "moving_to": None if serial not in self._moves else self._moves[serial].target,
            "hazard_overlap_ratio": self.hazard_overlap_ratio(),
        }

    def hazard_overlap_ratio(self) -> float:
        """Seed 001's overlap ratio over this manager's run: overlaps / steps, a step being one fleet step
        of one hazardous carrier (bench/hazard_routing.py's definition, on the vehicles' last nodes)."""
        return overlap_ratio([(self.stats["hazard_steps"], self.stats["hazard_overlaps"])])

    def vehicles(self) -> list[VehicleView]:
        return self.tracker.vehicles()

    def close(self) -> None:
        self.store.close()

    # ---------------------------------------------------------------------------------------------
    # (a) messages in

    def _receive(self, now_us: int) -> None:
        for event in self._liveliness.drain():
            self.tracker.on_liveliness(event.key, event.alive, now_us)
        for received in self._connections.drain():
            connection = self._decode(Topic.CONNECTION, received)
            if isinstance(connection, Connection) and not self.tracker.on_connection(connection, now_us):
                self.stats["ignored_messages"] += 1
        for received in self._states.drain():
            state = self._decode(Topic.STATE, received)
            if isinstance(state, State) and not self.tracker.on_state(state, now_us):
                self.stats["ignored_messages"] += 1

    def _auto_resume(self, now_us: int) -> None:
        """The error-recovery policy over every vehicle's last state: resumes sent where due, and the set of
        vehicles whose orders are held meanwhile."""
        policy = self.auto_resume
        if policy is None:
            return
        for view in self.tracker.vehicles():
            serial = view.serial_number
            verdict, send = policy.update(serial, view.last_state, now_us)
            if verdict is Verdict.RESUMING:
                if serial not in self._resuming and view.last_state is not None:  # RESUMING: a FATAL state
                    log.warning("vehicle %s: FATAL %s; the fleet resumes it (auto_resume)", serial,
                                ", ".join(sorted(e.error_type for e in view.last_state.errors)))
                self._resuming.add(serial)
                if send and view.is_connected:
                    header_id = self._next_header_id(serial, Topic.INSTANT_ACTIONS)
                    self._send_instant_action(view, actions.RESUME, f"fleet-resume-{header_id}", header_id)
            else:
                if serial in self._resuming and verdict is Verdict.GIVE_UP:
                    log.warning("vehicle %s: auto_resume gives up: %s", serial, policy.why_given_up(serial))
                elif serial in self._resuming:
                    log.info("vehicle %s: healthy again after auto_resume", serial)
                self._resuming.discard(serial)
        self.stats["auto_resumes_sent"] = policy.stats.sent
        self.stats["auto_resume_recoveries"] = policy.stats.recovered
        self.stats["auto_resume_give_ups"] = policy.stats.given_up

    def _decode(self, topic: Topic, received: Received) -> State | Connection | None:
        try:
            manufacturer, serial_number, _ = parse_topic_key(received.key)
            message = decode(topic, received.payload)
            if (message.manufacturer, message.serial_number) != (manufacturer, serial_number):
                raise ValueError(
                    f"header names {message.manufacturer}/{message.serial_number}, the key another vehicle"
                )
        # decode raises only MessageRejected (a ValueError); the others guard against a codec bug
        # taking the whole fleet down on one bad payload.
        except (ValueError, KeyError, TypeError) as exc:
            self.stats["malformed_messages"] += 1
            log.warning("malformed %s message on %s ignored: %s", topic, received.key, exc)
            return None
        if isinstance(message, State | Connection):
            return message
        self.stats["malformed_messages"] += 1
        return None

    # ---------------------------------------------------------------------------------------------
    # (b) orders in flight

    def _follow(self, order: _OrderInFlight, now_us: int) -> None:
        view = self.tracker.get(order.vehicle)
        state = None if view is None else view.last_state
        if view is None or state is None:
            if now_us - order.started_us > self.config.order_timeout_s * _US_PER_S:
                self._give_up(order, view, f"order timeout ({self.config.order_timeout_s} s)", now_us)
            return
        order.seen = True
        if state.paused and order.paused_since_us is None:
            order.paused_since_us = now_us
        elif not state.paused and order.paused_since_us is not None:
            order.paused_us += now_us - order.paused_since_us
            order.paused_since_us = None
        ours = state.order_id == order.order_id
        if ours:
            order.acknowledged = True
            if not order.routed:
                self._reserve_from_state(order, state)
            if order.hazardous:  # the separation holds while the load is on board
                carrying = _action_status(state, pick_action_id(order.order_id)) == ActionStatus.FINISHED
                self.reservations.set_hazardous(order.vehicle, carrying and bool(state.node_states))
            self._progress(order.vehicle, view.manufacturer, order.release, state, now_us)
            if not state.node_states and _action_status(state, drop_action_id(order.order_id)) == (
                ActionStatus.FINISHED
            ):
                self._complete(order, view, now_us)
                return
        reason = self._failure(order, view, state, ours, now_us)
        if reason is not None:
            self._give_up(order, view, reason, now_us)

    def _failure(
        self, order: _OrderInFlight, view: VehicleView, state: State, ours: bool, now_us: int
    ) -> str | None:
        if ours:
            for action_id in (pick_action_id(order.order_id), drop_action_id(order.order_id)):
                if _action_status(state, action_id) == ActionStatus.FAILED:
                    return f"action {action_id} FAILED"
        for error in state.errors:
            if error.error_type == ORDER_UPDATE_TIMEOUT_ERROR:
                continue  # held at its decision point by the traffic rule: it goes on once released
            refs = error.error_references
            if any(r.reference_key == "orderId" and r.reference_value == order.order_id for r in refs):
                detail = f": {error.error_description}" if error.error_description else ""
                return f"vehicle reported {error.error_level} {error.error_type}{detail}"
        if order.acknowledged and not ours:
            return f"vehicle dropped it and now reports order {state.order_id!r}"
        if view.connection_state in _LOST_LINK:
            return f"vehicle connection {view.connection_state}"
        if view.has_fatal_error and order.vehicle not in self._resuming:
            types = ", ".join(sorted(e.error_type for e in state.errors if e.error_level == ErrorLevel.FATAL))
            why = "" if self.auto_resume is None else self.auto_resume.why_given_up(order.vehicle)
            return f"vehicle FATAL error ({types})" + (f"; {why}" if why else "")
        elapsed_us = now_us - order.started_us
        if order.active_us(now_us) > self.config.order_timeout_s * _US_PER_S:
            return f"order timeout ({self.config.order_timeout_s} s)"
        newer_state = view.last_state_us is not None and view.last_state_us > order.started_us
        ack_overdue = elapsed_us > self.config.order_ack_timeout_s * _US_PER_S
        if not order.acknowledged and newer_state and ack_overdue:
            return f"order not acknowledged: vehicle reports order {state.order_id!r}"
        return None

    def _reserve_from_state(self, order: _OrderInFlight, state: State) -> None:
        """Rebuild a recovered order's remaining route from the vehicle's node states and the layout: the
        base the vehicle was released is held as it is, the horizon is released as before."""
        order.routed = True
        path: list[str] = [state.last_node_id] if state.last_node_id else []
        nodes = sorted(state.node_states, key=lambda n: n.sequence_id)
        path += [n.node_id for n in nodes]
        held_end = max((i + 1 for i, n in enumerate(nodes) if n.released), default=0)
        try:
            lanes = self.graph.lanes_of(path)
            self.reservations.resume_route(order.vehicle, path, lanes, held_end)
            log.info("order %s: route re-reserved from vehicle state: %s (base to %s)", order.order_id, path,
                     path[held_end])
        except (ValueError, KeyError, ReservationConflictError) as exc:
            # Tried again on the next state: the vehicle in the way may still be re-reserving its own.
            order.routed = False
            if order.task_id not in self._recovery_conflicts:
                self._recovery_conflicts.add(order.task_id)
                self.stats["reservation_conflicts"] += 1
                log.error("order %s: remaining route %s cannot be reserved (%s)", order.order_id, path, exc)
            return
        if held_end == len(path) - 1:
            return  # nothing left to release
        task = self.store.get(order.task_id)
        view = self.tracker.get(order.vehicle)
        if task is None or view is None:
            return
        # The pick goes into the rebuilt order only while it is still ahead (an action already started keeps
        # its state on the vehicle; sending it again would reset it).
        pick = task.from_node if _action_status(state, pick_action_id(order.order_id)) == ActionStatus.WAITING \
            else None
        rebuild = self._order_builder(task, view.manufacturer, order.vehicle, order.order_id, pick,
                                      first_sequence_id=state.last_node_sequence_id)
        try:
            full = rebuild(path)
        except ValueError as exc:
            log.error("order %s: remaining route %s cannot be rebuilt (%s): no more of it is released",
                      order.order_id, path, exc)
            return
        now_us = self.clock.now_us()
        order.release = _Release(full, rebuild, _stops(pick), held_end, state.order_update_id,
                                 full, now_us, now_us)

    def _complete(self, order: _OrderInFlight, view: VehicleView, now_us: int) -> None:
        del self._in_flight[order.task_id]
        self.store.finish(order.task_id, now_us)
        self.stats["tasks_done"] += 1
        self._release(order.vehicle, view.last_node_id)
        log.info("task %s done by vehicle %s (order %s)", order.task_id, order.vehicle, order.order_id)

    def _give_up(self, order: _OrderInFlight, view: VehicleView | None, reason: str, now_us: int) -> None:
        del self._in_flight[order.task_id]
        self._release(order.vehicle, None if view is None else view.last_node_id)
        if view is not None:
            self._abandoned[order.vehicle] = (order.order_id, None)
            self._chase_abandoned(now_us, only=order.vehicle)
        task = self.store.get(order.task_id)
        state = None if view is None else view.last_state
        if state is not None and _action_status(state, pick_action_id(order.order_id)) == ActionStatus.FINISHED:
            # The load rides on the vehicle that failed: another one would find nothing at the pick. The
            # task fails with the reason, for an operator to recover the load (decision 47).
            self.store.fail(order.task_id, f"order {order.order_id}: {reason}; the load is on vehicle "
                            f"{order.vehicle} since its pick: recover it by hand", now_us)
            self.stats["tasks_failed"] += 1
            self.stats["tasks_failed_with_load"] += 1
            log.warning("task %s FAILED with its load on vehicle %s: %s", order.task_id, order.vehicle, reason)
        elif task is not None and task.attempts + 1 >= self.config.max_attempts:
            self.store.fail(order.task_id, f"order {order.order_id}: {reason}", now_us)
            self.stats["tasks_failed"] += 1
            log.warning("task %s FAILED after %d attempt(s): %s", order.task_id, task.attempts + 1, reason)
        else:
            self.store.requeue(order.task_id, f"order {order.order_id}: {reason}")
            self.stats["requeued"] += 1
            log.warning("task %s requeued: order %s %s", order.task_id, order.order_id, reason)

    def _chase_abandoned(self, now_us: int, only: str | None = None) -> None:
        resend_us = self.config.state_timeout_s * _US_PER_S
        for vehicle in [only] if only is not None else sorted(self._abandoned):
            order_id, sent_us = self._abandoned[vehicle]
            view = self.tracker.get(vehicle)
            if view is None or not _order_unfinished(view, order_id):
                del self._abandoned[vehicle]
                continue
            # The first cancel goes at once whatever the link; repeats only to a connected vehicle.
            if sent_us is None or (view.is_connected and now_us - sent_us >= resend_us):
                self._send_cancel(view, order_id)
                self._abandoned[vehicle] = (order_id, now_us)

    def _send_cancel(self, view: VehicleView, order_id: str) -> None:
        message = build_cancel_order(
            self._next_header_id(view.serial_number, Topic.INSTANT_ACTIONS),
            iso_timestamp(self.clock.utc()),
            view.manufacturer,
            view.serial_number,
            order_id,
        )
        key = topic_key(view.manufacturer, view.serial_number, Topic.INSTANT_ACTIONS)
        self._outlet(key).put(encode(message))
        self.stats["cancels_sent"] += 1
        log.info("cancelOrder sent to vehicle %s for order %s", view.serial_number, order_id)

    # ---------------------------------------------------------------------------------------------
    # incremental release: base and horizon, order updates

    def _order_builder(self, task: TaskRecord, manufacturer: str, serial: str, order_id: str, pick: str | None,
                       first_sequence_id: int = 0) -> Callable[[list[str]], Order]:
        def build(path: list[str]) -> Order:
            return build_order(0, "", manufacturer, serial, order_id, 0, path, self.layout, pick_node=pick,
                               drop_node=task.to_node, max_speed_m_s=self.config.max_speed_m_s,
                               first_sequence_id=first_sequence_id)
        return build

    def _publish_order(self, serial: str, manufacturer: str, order: Order) -> None:
        self._outlet(topic_key(manufacturer, serial, Topic.ORDER)).put(encode(order))
        self.stats["orders_sent"] += 1

    def _first_message(self, serial: str, manufacturer: str, full: Order, held_end: int,
                       rebuild: Callable[[list[str]], Order], stops: Callable[[list[str]], list[int]],
                       now_us: int) -> _Release:
        """Send the order: its base up to the decision point the table holds, the rest as the horizon."""
        message = release_slice(full, 0, held_end, 0, self._next_header_id(serial, Topic.ORDER),
                                iso_timestamp(self.clock.utc()))
        self._publish_order(serial, manufacturer, message)
        return _Release(full, rebuild, stops, held_end, 0, message, now_us, now_us)

    def _progress(self, serial: str, manufacturer: str, release: _Release | None, state: State, now_us: int) -> None:
        """The vehicle reported progress on its order: release what lies behind it; once it holds the last
        update, reserve further and send the next update, stitched on the decision point."""
        route = self.reservations.route(serial)
        if route is None:
            return
        if release is None:  # a recovered route with nothing left to release: follow it by node name
            if state.last_node_id in route.path[route.index :]:
                self.reservations.advance(serial, route.path.index(state.last_node_id, route.index))
            return
        index = release.index_of(state.last_node_sequence_id)
        if index is not None and release.full.nodes[index].node_id == state.last_node_id:
            self.reservations.advance(serial, index)
        if state.order_update_id < release.update_id:
            # Not yet seen on the vehicle: sent again after the acknowledge timeout (a lost message), with
            # the same orderUpdateId, so that a late copy of the first is ignored (§6.6.4.3).
            if now_us - release.sent_us > self.config.order_ack_timeout_s * _US_PER_S:
                release.message = dataclasses.replace(
                    release.message, header_id=self._next_header_id(serial, Topic.ORDER),
                    timestamp=iso_timestamp(self.clock.utc()))
                self._outlet(topic_key(manufacturer, serial, Topic.ORDER)).put(encode(release.message))
                release.sent_us = now_us
                log.warning("vehicle %s: order %s update %d sent again", serial, release.full.order_id,
                            release.update_id)
            return
        if not self._table_complete:
            return
        held_end = self.reservations.extend(serial, self.config.base_nodes)
        if held_end > release.released_end or release.new_horizon:
            message = release_slice(release.full, release.released_end, held_end, release.update_id + 1,
                                    self._next_header_id(serial, Topic.ORDER), iso_timestamp(self.clock.utc()))
            self._outlet(topic_key(manufacturer, serial, Topic.ORDER)).put(encode(message))
            release.released_end, release.update_id, release.message = held_end, message.order_update_id, message
            release.sent_us, release.new_horizon = now_us, False
            self.stats["order_updates_sent"] += 1
            log.debug("vehicle %s: order %s update %d, base to %s", serial, message.order_id,
                      message.order_update_id, release.full.nodes[held_end].node_id)

    # ---------------------------------------------------------------------------------------------
    # traffic: the wait-for graph, deadlocks, vehicles that stand in the way

    def _releases(self) -> dict[str, _Release]:
        out = {o.vehicle: o.release for o in self._in_flight.values() if o.release is not None}
        out.update({s.vehicle: s.release for s in self._swaps.values() if s.release is not None})
        out.update({m.vehicle: m.release for m in self._moves.values()})
        return out

    def _traffic(self, now_us: int) -> None:
        overlaps = self.reservations.overlaps()
        if overlaps:
            self.stats["reservation_overlaps"] += 1
            log.error("reservation table: two vehicles hold one node or lane: %s", overlaps)
        waits = WaitForGraph()
        standing_us: dict[str, int] = {}
        for vehicle in self.reservations.vehicles():
            route = self.reservations.route(vehicle)
            # Only a vehicle standing at its decision point and refused the next node waits for another.
            if route is None or route.waiting_on is None or route.index != route.held_end:
                self._waiting_since.pop(vehicle, None)
                continue
            standing_us[vehicle] = now_us - self._waiting_since.setdefault(vehicle, now_us)
            waits.add(vehicle, route.waiting_on)
        releases = self._releases()
        cycles = [frozenset(c) for c in waits.deadlocks()]
        self._deadlocks_seen &= set(cycles)
        self._deadlocks_failed &= set(cycles)
        wait_us = self.config.deadlock_wait_s * _US_PER_S
        for cycle in cycles:
            if not all(standing_us.get(v, -1) >= wait_us for v in cycle):
                continue
            if cycle not in self._deadlocks_seen:
                self._deadlocks_seen.add(cycle)
                self.stats["deadlocks_detected"] += 1
                log.warning("deadlock: vehicles %s wait for each other", sorted(cycle))
            if self._resolve_deadlock(cycle, releases):
                self.stats["deadlocks_resolved"] += 1
                self._deadlocks_seen.discard(cycle)
                self._deadlocks_failed.discard(cycle)
            elif cycle not in self._deadlocks_failed:
                self._deadlocks_failed.add(cycle)
                self.stats["deadlocks_unresolved"] += 1
                log.error("deadlock of %s: no vehicle can give way yet (tried again every step)", sorted(cycle))
        in_cycles = frozenset().union(*cycles)
        reroute_us = self.config.reroute_after_s * _US_PER_S
        for vehicle, waited_us in sorted(standing_us.items()):
            route = self.reservations.route(vehicle)
            release = releases.get(vehicle)
            if vehicle in in_cycles or waited_us < reroute_us or route is None or release is None:
                continue
            blocker = route.waiting_on
            if blocker is None or self.reservations.has_route(blocker):
                continue  # a vehicle with a route moves on by itself
            nodes, lanes = self.reservations.blocked_for(vehicle)
            if self._reroute(vehicle, release, nodes, lanes, None):
                continue
            # No way round: the idle vehicle in the way goes to a free node off this one's route (and off its
            # separation, if hazardous), else both stay and this one looks again after another period.
            ahead = route.path[route.index :]
            avoid = frozenset(ahead).union(*(self.reservations.zone(n) for n in ahead)) \
                if self.reservations.is_hazardous(vehicle) else frozenset(ahead)
            view = self.tracker.get(blocker)
            if view is None or not self._move_idle(view, avoid, f"it blocks vehicle {vehicle}", now_us):
                self._waiting_since[vehicle] = now_us

    def _resolve_deadlock(self, cycle: frozenset[str], releases: dict[str, _Release]) -> bool:
        """One vehicle of the cycle gives way, the one whose order is the newest first: a new horizon around
        the others (through free nodes only), else through the nearest free siding off the others' routes."""
        candidates = sorted((v for v in cycle if v in releases), key=lambda v: (-releases[v].created_us, v))
        for vehicle in candidates:
            nodes, lanes = self.reservations.blocked_for(vehicle)
            if self._reroute(vehicle, releases[vehicle], nodes, lanes, None):
                return True
        for vehicle in candidates:
            route = self.reservations.route(vehicle)
            assert route is not None  # in the wait-for graph
            needed: set[str] = set()
            for other in cycle - {vehicle}:
                other_route = self.reservations.route(other)
                if other_route is not None:
                    needed |= set(other_route.path[other_route.index :])
            nodes, lanes = self.reservations.blocked_for(vehicle)
            here = route.path[route.held_end]
            by_travel = sorted(self.lane_graph.ticks_to(here).items(), key=lambda kv: (kv[1], kv[0]))
            sidings = [n for n, _ in by_travel if n != here and n not in needed and n not in nodes]
            # Its way on from the siding must not pass where the others will stand for good (their ends).
            ends = frozenset(releases[o].path[-1] for o in cycle - {vehicle} if o in releases)
            for siding in sidings[:_MAX_SIDINGS]:
                if self._reroute(vehicle, releases[vehicle], nodes, lanes, siding, ends):
                    # It waits in the siding until the others have passed the node after it.
                    after = route.path.index(siding, route.held_end)
                    self.reservations.give_way(vehicle, after, cycle - {vehicle})
                    return True
        return False

    def _index_of(self, vehicle: str) -> int:
        route = self.reservations.route(vehicle)
        return 0 if route is None else route.index

    def _reroute(self, vehicle: str, release: _Release, nodes: frozenset[str], lanes: frozenset[str],
                 via: str | None, later_avoid: frozenset[str] = frozenset()) -> bool:
        """A new horizon from the decision point: through `via` if given, then the stops still ahead; the
        first leg only through what nobody else holds, the later ones not through `later_avoid`. False
        when there is none or it changes nothing."""
        route = self.reservations.route(vehicle)
        if route is None:
            return False
        end = route.held_end
        path = release.path
        targets = [path[i] for i in release.stops(path) if i > end]
        if via is not None:
            targets.insert(0, via)
        if not targets:
            return False
        tail = self.graph.shortest_path(path[end], targets[0], nodes, lanes)
        if tail is None:
            return False
        for target in targets[1:]:
            leg = self.graph.shortest_path(tail[-1], target, later_avoid - {tail[-1], target})
            if leg is None:
                return False
            tail += leg[1:]
        if tail == path[end:]:
            return False
        try:
            full = release.rebuild(path[:end] + tail)
        except ValueError as exc:
            log.error("vehicle %s: new route %s refused by the order builder: %s", vehicle, tail, exc)
            return False
        self.reservations.replace_horizon(vehicle, tail, self.graph.lanes_of(tail))
        release.full, release.new_horizon = full, True
        self._waiting_since.pop(vehicle, None)
        self.stats["reroutes"] += 1
        log.info("vehicle %s: new horizon from %s%s: %s", vehicle, path[end], f" via siding {via}" if via else "",
                 tail)
        return True

    # ---------------------------------------------------------------------------------------------
    # reservations of vehicles without a route

    def _release(self, vehicle: str, keep_node: str | None) -> None:
        self.reservations.forget(vehicle)
        self._waiting_since.pop(vehicle, None)
        if keep_node is not None and self.graph.has_node(keep_node):
            self._park(vehicle, keep_node)

    def _park(self, vehicle: str, node_id: str) -> None:
        try:
            self.reservations.set_parked(vehicle, node_id)
            self._conflicts_reported.pop(vehicle, None)
        except ReservationConflictError as exc:
            if self._conflicts_reported.get(vehicle) != node_id:  # once per place, not once per step
                self._conflicts_reported[vehicle] = node_id
                self.stats["reservation_conflicts"] += 1
                log.error("vehicle %s stands on a node another vehicle holds: %s", vehicle, exc)

    def _park_vehicles(self) -> None:
        """Every vehicle without a reserved route holds the node it last reported."""
        routed = {o.vehicle for o in self._in_flight.values() if o.routed}
        routed |= {s.vehicle for s in self._swaps.values() if s.order_id is not None} | set(self._moves)
        known = {o.order_id for o in self._in_flight.values()} | {s.order_id for s in self._swaps.values()}
        known |= {m.order_id for m in self._moves.values()}
        for view in self.tracker.vehicles():
            node = view.last_node_id
            state = view.last_state
            # An order of nobody's (a swap order of a manager that restarted: swaps are kept in memory) that
            # waits for releases that will never come: cancelled, so the vehicle becomes free again.
            if (state is not None and view.order_id is not None and view.order_id not in known
                    and view.serial_number not in self._abandoned and any(not n.released for n in state.node_states)):
                self._abandoned[view.serial_number] = (view.order_id, None)
                log.warning("vehicle %s waits on order %s that no task or swap owns: cancelling it",
                            view.serial_number, view.order_id)
            if view.serial_number in routed or node is None or not self.graph.has_node(node):
                continue
            self._park(view.serial_number, node)

    # ---------------------------------------------------------------------------------------------
    # hazardous loads: the overlap ratio, idle vehicles out of the way (decision 56)

    def _measure_hazard_overlap(self) -> None:
        """One step of every hazardous carrier: the other vehicles whose last reported node lies within its
        separation count as overlaps (seed 001's cover count, on nodes as the vehicles report them)."""
        where = {v.serial_number: v.last_node_id for v in self.tracker.vehicles()
                 if v.last_node_id is not None and v.last_node_id in self.zones}
        for serial in sorted(where):
            if not self.reservations.is_hazardous(serial):
                continue
            others = [node for other, node in sorted(where.items()) if other != serial]
            self.stats["hazard_steps"] += 1
            self.stats["hazard_overlaps"] += overlaps_at(where[serial], others, self.zones)

    def _hazard_ways(self) -> frozenset[str]:
        """The separation zones of every hazardous order's route ahead, from its pick on (no separation is
        kept before the load is on board)."""
        zone: set[str] = set()
        for order in self._in_flight.values():
            route = self.reservations.route(order.vehicle)
            task = self.store.get(order.task_id)
            if not order.hazardous or route is None or task is None:
                continue
            start = route.index
            if not self.reservations.is_hazardous(order.vehicle) and task.from_node in route.path[start:]:
                start = route.path.index(task.from_node, start)
            for node in route.path[start:]:
                zone |= self.reservations.zone(node)
        return frozenset(zone)

    def _clear_hazard_ways(self, now_us: int) -> None:
        """An idle vehicle parked within the separation of a hazardous route ahead is sent to a free node
        outside it (the table does not keep a parked vehicle from the separation: it would be passed)."""
        if not self._table_complete:
            return
        zone = self._hazard_ways()
        if not zone:
            return
        busy = {o.vehicle for o in self._in_flight.values()} | set(self._swaps) | set(self._moves)
        for view in self.tracker.vehicles():
            serial = view.serial_number
            node = self.reservations.parked_node(serial)
            if serial in busy or node is None or node not in zone or not self._dispatchable(view, now_us):
                continue
            self._move_idle(view, zone, "it stands within a hazardous load's separation", now_us)

    def _move_idle(self, view: VehicleView, avoid: frozenset[str], why: str, now_us: int) -> bool:
        """Send an idle vehicle to the nearest free node outside `avoid` (parking nodes first), by a move
        order reserved and released like any other. False, counted once per place, when there is none."""
        serial = view.serial_number
        start = self.reservations.parked_node(serial)
        if (start is None or serial in self._moves or serial in self._swaps
                or any(o.vehicle == serial for o in self._in_flight.values()) or not self._dispatchable(view, now_us)):
            return False
        # Only what the others hold, not their separation: the way out of a zone starts inside it (the table
        # still keeps the vehicle from reserving a node the separation covers, so it waits where it must).
        others = [v for v in self.reservations.vehicles() if v != serial]
        nodes = frozenset().union(*(self.reservations.nodes_of(v) for v in others))
        lanes = frozenset().union(*(self.reservations.lanes_of(v) for v in others))
        planned: set[str] = set()  # where the other orders will pass or stop
        for other in self.reservations.vehicles():
            route = self.reservations.route(other)
            if other != serial and route is not None:
                planned |= set(route.path[route.index :])
        docks = {st.node_id for st in self.config.swap_stations}
        by_travel = sorted(self.lane_graph.ticks_to(start).items(),
                           key=lambda kv: ("parking" not in self.layout.nodes[kv[0]].description.lower(), kv[1], kv[0]))
        free = [n for n, _ in by_travel if n != start and n not in avoid and n not in nodes and n not in planned
                and n not in docks]
        for target in free[:_MAX_SIDINGS]:
            path = self.graph.shortest_path(start, target, nodes, lanes)
            if path is None:
                continue
            order_id = f"move-{serial}-{now_us // 1000}"
            try:
                held_end = self.reservations.start_route(serial, path, self.graph.lanes_of(path),
                                                         self.config.base_nodes)
            except ReservationConflictError as exc:
                log.error("move of vehicle %s not sent: %s", serial, exc)
                return False
            rebuild = self._move_builder(serial, view.manufacturer, order_id)
            release = self._first_message(serial, view.manufacturer, rebuild(path), held_end, rebuild, _stops(None),
                                          now_us)
            self._moves[serial] = _Move(serial, target, order_id, now_us, release)
            self._unmovable.pop(serial, None)
            self.stats["idle_vehicles_moved"] += 1
            log.info("vehicle %s moved out of the way (%s): order %s via %s", serial, why, order_id, path)
            return True
        if self._unmovable.get(serial) != start:
            self._unmovable[serial] = start
            self.stats["idle_vehicles_unmovable"] += 1
            log.warning("vehicle %s stays at %s (%s): no free node outside %s to go to", serial, start, why,
                        sorted(avoid))
        return False

    def _move_builder(self, serial: str, manufacturer: str, order_id: str) -> Callable[[list[str]], Order]:
        def build(path: list[str]) -> Order:
            return build_move_order(0, "", manufacturer, serial, order_id, path, self.layout,
                                    max_speed_m_s=self.config.max_speed_m_s,
                                    pass_through_deviation_xy_m=PASS_THROUGH_DEVIATION_XY_M)
        return build

    def _follow_move(self, move: _Move, now_us: int) -> None:
        view = self.tracker.get(move.vehicle)
        state = None if view is None else view.last_state
        limit_us = self.config.order_timeout_s * _US_PER_S
        if view is None or state is None:
            if now_us - move.started_us > limit_us:
                self._end_move(move, view, "timeout")
            return
        ours = state.order_id == move.order_id
        if ours:
            move.acknowledged = True
            self._progress(move.vehicle, view.manufacturer, move.release, state, now_us)
            if not state.node_states and state.last_node_id == move.release.path[-1]:
                self._end_move(move, view, None)
                return
        reason = self._side_order_failure(move.acknowledged, ours, view, state, move.started_us, limit_us, now_us)
        if reason is not None:
            self._end_move(move, view, reason)

    def _end_move(self, move: _Move, view: VehicleView | None, failure: str | None) -> None:
        del self._moves[move.vehicle]
        self._release(move.vehicle, None if view is None else view.last_node_id)
        if failure is None:
            log.info("vehicle %s: moved to %s (order %s)", move.vehicle, move.release.path[-1], move.order_id)
            return
        self.stats["idle_moves_failed"] += 1
        log.warning("vehicle %s: move order %s given up: %s", move.vehicle, move.order_id, failure)
        if view is not None:
            self._abandoned[move.vehicle] = (move.order_id, None)

    # ---------------------------------------------------------------------------------------------
    # (c) dispatch

    def _awaiting_recovery(self, now_us: int) -> bool:
        waiting = any(o.recovered and not o.seen for o in self._in_flight.values())
        return waiting and now_us < self._recovery_deadline_us

    def _dispatchable(self, view: VehicleView, now_us: int) -> bool:
        node = view.last_node_id
        max_age_us = self.config.state_timeout_s * _US_PER_S
        fresh = view.last_state_us is not None and now_us - view.last_state_us <= max_age_us
        return view.is_idle and fresh and node is not None and self.graph.has_node(node)

    def _dispatch(self, now_us: int) -> None:
        if self._awaiting_recovery(now_us):
            return
        self._swap_low_idle_vehicles(now_us)
        self._send_swaps(now_us)
        busy = {o.vehicle for o in self._in_flight.values()} | set(self._swaps) | set(self._moves)
        broken = self.store.broken()
        for task in self.store.pending():
            if task.from_node in broken or task.to_node in broken:
                continue  # waits for the repair; later tasks may go first
            unknown = [n for n in (task.from_node, task.to_node) if not self.graph.has_node(n)]
            if unknown:  # stored under another layout: it can never be routed here
                self.store.fail(task.task_id, f"node(s) {unknown} not in layout {self.layout.name!r}", now_us)
                self.stats["tasks_failed"] += 1
                log.error(
                    "task %s FAILED: node(s) %s not in layout %s", task.task_id, unknown, self.layout.name
                )
                continue
            idle = [
                v
                for v in self.tracker.vehicles()
                if v.serial_number not in busy and self._dispatchable(v, now_us)
            ]
            if not idle:
                return
            # Each candidate in the dispatcher's order until one can finish the task above the battery floor;
            # the ones that cannot go to swap first (or, without a station, wait).
            while idle:
                vehicle = self.dispatcher.choose(task, idle, self.graph)
                if vehicle is None:
                    break
                route = self._plan(task, vehicle)
                if route is None:
                    log.debug("task %s: no free route for vehicle %s yet", task.task_id, vehicle.serial_number)
                    break
                if self._battery_allows(task, vehicle, route, now_us):
                    self._send_order(task, vehicle, route, now_us)
                    busy.add(vehicle.serial_number)
                    break
                idle = [v for v in idle if v.serial_number != vehicle.serial_number]
                if vehicle.serial_number in self._swaps:
                    busy.add(vehicle.serial_number)

    def _plan(self, task: TaskRecord, vehicle: VehicleView) -> list[str] | None:
        """Vehicle's node -> pick -> drop, the first of four that exists and is at most
        `_DETOUR_FACTOR` times the last one's length: clear of the other vehicles' whole remaining routes
        (as if they held them: no meeting at all); clear of what they hold now and of every lane of their
        remaining routes in the opposite direction (following them is fine, meeting one head-on is the
        deadlock); clear of what they hold now; clear only of the nodes where vehicles stand idle (they
        may not move for a long time). All three keep off the other
        orders' stops still ahead (picks, swap stations, ends: their vehicles will stand there). On the
        later two the vehicle may meet others: it waits at its decision points for the rest."""
        start = vehicle.last_node_id
        if start is None:
            return None
        serial = vehicle.serial_number
        releases = self._releases()
        # Where the other orders will stop (picks, swap stations still ahead) or end (their vehicles park
        # there): a route through them would wait behind them, and ending on one would block it for good.
        ends = frozenset(r.path[i] for v, r in releases.items() if v != serial for i in r.stops(r.path)
                         if i >= self._index_of(v))
        held_nodes, held_lanes = self.reservations.blocked_for(serial)
        planned_nodes, planned_lanes = set(held_nodes), set(held_lanes)
        opposing: set[tuple[str, str]] = set()
        for other in self.reservations.vehicles():
            route = self.reservations.route(other)
            if other != serial and route is not None:
                ahead = route.path[route.index :]
                planned_nodes |= set(ahead)
                planned_lanes |= set(route.lanes[route.index :])
                opposing |= {(b, a) for a, b in itertools.pairwise(ahead)}
        idle = frozenset(n for v in self.reservations.vehicles() if v != serial and not self.reservations.has_route(v)
                         for n in self.reservations.nodes_of(v))
        none: frozenset[tuple[str, str]] = frozenset()
        tiers = ((frozenset(planned_nodes) | ends, frozenset(planned_lanes), none),
                 (held_nodes | ends, held_lanes, frozenset(opposing)), (held_nodes | ends, held_lanes, none),
                 (idle | ends, frozenset[str](), none))
        routes = [self._pick_and_drop(start, task, nodes - {start}, lanes, moves) for nodes, lanes, moves in tiers]
        fallback = routes[-1]
        if fallback is None:
            return None
        limit_m = _DETOUR_FACTOR * self.graph.path_length_m(fallback)
        chosen = next(r for r in routes if r is not None and self.graph.path_length_m(r) <= limit_m + 1e-9)
        return self._hazard_route(serial, task, chosen) if task.hazardous else chosen

    def _hazard_route(self, serial: str, task: TaskRecord, route: list[str]) -> list[str]:
        """A hazardous task's loaded leg (pick -> drop) planned by seed 001's planner (hard separation) clear
        of the zones of every other vehicle's remaining route; the plain route when there is none within
        `_HAZARD_DETOUR_FACTOR` of its length. Idle vehicles are not avoided: they are moved out of the way."""
        others = [r.path[r.index :] for v in self.reservations.vehicles() if v != serial
                  and (r := self.reservations.route(v)) is not None]
        pick = route.index(task.from_node)
        plain = route[pick:]
        if not others or len(plain) < 2:
            return route
        budget = 4 * max(1, self.lane_graph.ticks_to(task.to_node).get(task.from_node, 1))
        try:
            plan = plan_hazard_route(self.lane_graph, task.from_node, task.to_node, RouteSetPrediction(others),
                                     self.zones, horizon_ticks=budget, allow_wait=False, must_reach=True,
                                     max_expansions=_HAZARD_MAX_EXPANSIONS, vehicle=serial)
        except ValueError:
            return route
        leg = [step.node for step in plan.path.steps]
        if not (plan.separated and plan.reached_goal) or leg == plain:
            return route
        if self.graph.path_length_m(leg) > _HAZARD_DETOUR_FACTOR * self.graph.path_length_m(plain) + 1e-9:
            return route
        self.stats["hazard_routes_separated"] += 1
        log.info("task %s: hazardous leg %s keeps its separation from the other routes (plain %s)", task.task_id,
                 leg, plain)
        return route[:pick] + leg

    def _pick_and_drop(self, start: str, task: TaskRecord, nodes: frozenset[str], lanes: frozenset[str],
                       moves: frozenset[tuple[str, str]]) -> list[str] | None:
        to_pick = self._shortest(start, task.from_node, nodes, lanes, moves)
        if to_pick is None:
            return None
        to_drop = self._shortest(task.from_node, task.to_node, nodes, lanes, moves)
        return None if to_drop is None else to_pick + to_drop[1:]

    def _shortest(self, start: str, goal: str, nodes: frozenset[str], lanes: frozenset[str],
                  moves: frozenset[tuple[str, str]]) -> list[str] | None:
        """The road graph's shortest path; with `moves`, Dijkstra that never drives a -> b for (a, b) in it."""
        if not moves:
            return self.graph.shortest_path(start, goal, nodes, lanes)
        if start in nodes or goal in nodes:
            return None
        cost = {start: 0.0}
        parent: dict[str, str] = {}
        frontier = [(0.0, start)]
        while frontier:
            c, node = heapq.heappop(frontier)
            if node == goal:
                path = [goal]
                while path[-1] in parent:
                    path.append(parent[path[-1]])
                return path[::-1]
            if c > cost[node]:
                continue
            for nxt in sorted(self.graph.neighbors(node)):
                if nxt in nodes or (node, nxt) in moves or self.graph.lane_id(node, nxt) in lanes:
                    continue
                nc = c + self.graph.lane(node, nxt).length_m
                if nc < cost.get(nxt, float("inf")) - 1e-9:
                    cost[nxt], parent[nxt] = nc, node
                    heapq.heappush(frontier, (nc, nxt))
        return None

    def _send_order(self, task: TaskRecord, vehicle: VehicleView, route: list[str], now_us: int) -> None:
        serial = vehicle.serial_number
        order_id = f"{task.task_id}-{task.attempts}"
        rebuild = self._order_builder(task, vehicle.manufacturer, serial, order_id, task.from_node)
        full = rebuild(route)
        try:
            held_end = self.reservations.start_route(serial, route, self.graph.lanes_of(route), self.config.base_nodes)
        except ReservationConflictError as exc:  # its own node is held by another: the table will tell
            log.error("task %s not sent to vehicle %s: %s", task.task_id, serial, exc)
            self.stats["reservation_conflicts"] += 1
            return
        # Stored before it is sent: a crash in between leaves an order the vehicle never saw, which the
        # acknowledge timeout requeues; the other way round the task could be done twice.
        self.store.assign(task.task_id, serial, order_id, now_us)
        release = self._first_message(serial, vehicle.manufacturer, full, held_end, rebuild, _stops(task.from_node),
                                      now_us)
        self._in_flight[task.task_id] = _OrderInFlight(
            task.task_id, task.seq, serial, order_id, now_us, recovered=False, routed=True,
            hazardous=task.hazardous, release=release,
        )
        log.info("task %s -> vehicle %s: order %s via %s (base to %s)", task.task_id, serial, order_id, route,
                 route[held_end])

    # ---------------------------------------------------------------------------------------------
    # (d) battery: the swap decision per dispatch, station queues, swap orders

    def _battery_allows(self, task: TaskRecord, vehicle: VehicleView, route: list[str], now_us: int) -> bool:
        """Whether the vehicle finishes the task and still reaches a station above the floor (eq. 32 on the
        route's lane lengths); if not, it is booked for a swap."""
        state = vehicle.last_state
        if state is None:
            return False
        pick = route.index(task.from_node)
        empty_m = self.graph.path_length_m(route[: pick + 1])
        loaded_m = self.graph.path_length_m(route[pick:])
        forecast = self.battery.forecast(state.battery_state.battery_charge / 100.0, empty_m, loaded_m, task.to_node)
        if forecast.ok:
            return True
        self.stats["tasks_refused_for_battery"] += 1
        log.info("task %s not given to vehicle %s: SoC %.4f now, %.4f at the drop, %s at the station (floor %.4f)",
                 task.task_id, vehicle.serial_number, forecast.soc_now, forecast.soc_at_drop,
                 "unreachable" if forecast.soc_at_station is None else f"{forecast.soc_at_station:.4f}",
                 forecast.floor)
        self._request_swap(vehicle)
        return False

    def _swap_low_idle_vehicles(self, now_us: int) -> None:
        """An idle vehicle that would reach the nearest station below the floor goes now, task or not: it
        draws its standby current while it waits."""
        busy = {o.vehicle for o in self._in_flight.values()} | set(self._swaps) | set(self._moves)
        for view in self.tracker.vehicles():
            state = view.last_state
            if view.serial_number in busy or state is None or not self._dispatchable(view, now_us):
                continue
            node = view.last_node_id
            assert node is not None  # _dispatchable
            soc_there = self.battery.soc_at_station_from(node, state.battery_state.battery_charge / 100.0)
            if soc_there is not None and soc_there < self.battery.floor:
                self._request_swap(view)

    def _request_swap(self, vehicle: VehicleView) -> None:
        serial = vehicle.serial_number
        if serial in self._swaps:
            return
        node = vehicle.last_node_id
        nearest = None if node is None else self.battery.nearest_station(node)
        if nearest is None:
            if serial not in self._battery_logged:
                self._battery_logged.add(serial)
                log.warning("vehicle %s needs a battery swap and no swap station is reachable", serial)
            return
        station = nearest[0].node_id
        self._stations[station].request(serial)
        self._swaps[serial] = _Swap(serial, station)
        self.stats["swaps_requested"] += 1
        log.info("vehicle %s queued for a battery swap at %s", serial, station)

    def _send_swaps(self, now_us: int) -> None:
        """Swap orders for the vehicles a station admits (FIFO up to its capacity) and those admitted but
        not yet routed (the way was blocked)."""
        for queue in self._stations.values():
            queue.admit()
        for serial in sorted(self._swaps):
            swap = self._swaps[serial]
            if swap.order_id is not None or serial not in self._stations[swap.station].active:
                continue
            view = self.tracker.get(serial)
            if view is None or not self._dispatchable(view, now_us):
                continue
            path = self._swap_route(serial, view.last_node_id, swap.station)
            if path is None:
                continue
            order_id = f"swap-{serial}-{now_us // 1000}"
            try:
                held_end = self.reservations.start_route(serial, path, self.graph.lanes_of(path),
                                                         self.config.base_nodes)
            except ReservationConflictError as exc:
                log.error("swap of vehicle %s not sent: %s", serial, exc)
                continue
            rebuild = self._swap_builder(serial, view.manufacturer, order_id, swap.station)
            swap.release = self._first_message(serial, view.manufacturer, rebuild(path), held_end, rebuild,
                                               _stops(swap.station), now_us)
            swap.order_id, swap.started_us = order_id, now_us
            log.info("vehicle %s -> battery swap at %s: order %s via %s", serial, swap.station, order_id, path)

    def _swap_builder(self, serial: str, manufacturer: str, order_id: str,
                      station: str) -> Callable[[list[str]], Order]:
        """The swap on the station node, a stop, then the lane off the dock (the path's end)."""
        spec = self._stations[station].spec

        def build(path: list[str]) -> Order:
            return build_swap_order(0, "", manufacturer, serial, order_id, path, self.layout,
                                    swap_time_s=spec.swap_time_s, max_speed_m_s=self.config.max_speed_m_s,
                                    station_index=path.index(station), allowed_deviation_xy_m=SWAP_DEVIATION_XY_M,
                                    allowed_deviation_theta_rad=SWAP_DEVIATION_THETA_RAD,
                                    pass_through_deviation_xy_m=PASS_THROUGH_DEVIATION_XY_M)
        return build

    def _swap_route(self, serial: str, start: str | None, station: str) -> list[str] | None:
        """To the station node, then on to a free neighbour: the dock is clear for the next vehicle when
        this one is done."""
        if start is None:
            return None
        nodes, lanes = self.reservations.blocked_for(serial)
        path = self.graph.shortest_path(start, station, nodes, lanes)
        if path is None:
            return None
        exits = [n for n in sorted(self.graph.neighbors(station)) if n not in nodes
                 and self.graph.lane_id(station, n) not in lanes]
        exits.sort(key=lambda n: n in path)  # prefer not to go back the way it came
        return path + exits[:1]

    def _follow_swap(self, swap: _Swap, now_us: int) -> None:
        if swap.order_id is None:
            return
        view = self.tracker.get(swap.vehicle)
        state = None if view is None else view.last_state
        limit_us = (self.config.order_timeout_s + self._stations[swap.station].spec.swap_time_s) * _US_PER_S
        if view is None or state is None:
            if now_us - swap.started_us > limit_us:
                self._end_swap(swap, view, "timeout")
            return
        ours = state.order_id == swap.order_id
        status = _action_status(state, swap_action_id(swap.order_id)) if ours else None
        if ours:
            swap.acknowledged = True
            self._progress(swap.vehicle, view.manufacturer, swap.release, state, now_us)
            if not state.node_states and status == ActionStatus.FINISHED:
                self._end_swap(swap, view, None)
                return
        reason = "batterySwap FAILED" if status == ActionStatus.FAILED else \
            self._side_order_failure(swap.acknowledged, ours, view, state, swap.started_us, limit_us, now_us)
        if reason is not None:
            self._end_swap(swap, view, reason)

    def _side_order_failure(self, acknowledged: bool, ours: bool, view: VehicleView, state: State, started_us: int,
                            limit_us: float, now_us: int) -> str | None:
        """Why an order the manager sends outside the task queue (a move, a battery swap) has failed, or
        None while it still stands."""
        if acknowledged and not ours:
            return f"vehicle dropped it for order {state.order_id!r}"
        if view.connection_state in _LOST_LINK or (view.has_fatal_error and view.serial_number not in self._resuming):
            return "vehicle lost"
        if now_us - started_us > limit_us:
            return "timeout"
        if not acknowledged and now_us - started_us > self.config.order_ack_timeout_s * _US_PER_S \
                and view.last_state_us is not None and view.last_state_us > started_us:
            return "not acknowledged"
        return None

    def _end_swap(self, swap: _Swap, view: VehicleView | None, failure: str | None) -> None:
        del self._swaps[swap.vehicle]
        self._stations[swap.station].release(swap.vehicle)
        self._release(swap.vehicle, None if view is None else view.last_node_id)
        if failure is None:
            self.stats["swaps_done"] += 1
            log.info("vehicle %s: battery swapped at %s (order %s)", swap.vehicle, swap.station, swap.order_id)
            return
        self.stats["swaps_failed"] += 1
        log.warning("vehicle %s: battery swap order %s given up: %s", swap.vehicle, swap.order_id, failure)
        if view is not None and swap.order_id is not None:
            self._abandoned[swap.vehicle] = (swap.order_id, None)

    def swap_bookings(self) -> dict[str, dict[str, list[str]]]:
        """station node -> {"active": [...], "waiting": [...]} (for observers and the daemon)."""
        return {node: {"active": list(q.active), "waiting": list(q.waiting)} for node, q in self._stations.items()}

    # ---------------------------------------------------------------------------------------------
    # messages out

    def _next_header_id(self, serial: str, topic: Topic) -> int:
        ids = self._header_ids.setdefault(serial, HeaderIds())
        return ids.next(topic)

    def _outlet(self, key: str) -> Outlet:
        outlet = self._outlets.get(key)
        if outlet is None:
            outlet = self._outlets[key] = self.transport.publisher(key)
        return outlet


def _stops(via: str | None) -> Callable[[list[str]], list[int]]:
    """The indices a route must keep when it is re-planned: the first visit of `via` (a pick, a swap
    station) and the end."""
    def stops(path: list[str]) -> list[int]:
        first = [path.index(via)] if via is not None and via in path else []
        return [*first, len(path) - 1]
    return stops


def _action_status(state: State, action_id: str) -> str | None:
    for action in state.action_states:
        if action.action_id == action_id:
            return action.action_status
    return None


def _order_unfinished(view: VehicleView, order_id: str) -> bool:
    """The vehicle still works on (or holds) this order: worth a cancelOrder."""
    s = view.last_state
    if s is None or s.order_id != order_id:
        return False
    settled = {ActionStatus.FINISHED.value, ActionStatus.FAILED.value}
    return bool(s.node_states) or any(a.action_status not in settled for a in s.action_states)
