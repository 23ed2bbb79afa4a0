"""The fleet manager core: deterministic and step-driven.

Each `step()` reads what arrived (liveliness, connection, state), follows the orders in flight
(progress, completion, failure) and dispatches pending tasks. Time comes only from the injected Clock
and every collection is walked in a fixed order, so the lockstep bench gets the same run twice.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from fleet_manager.battery import BatteryPlanner, StationQueue
from fleet_manager.config import FleetConfig, load_fleet_config
from fleet_manager.dispatcher import DISPATCHERS
from fleet_manager.graph import RoadGraph
from fleet_manager.order_builder import (
    build_cancel_order,
    build_instant_action,
    build_order,
    build_swap_order,
    drop_action_id,
    pick_action_id,
    swap_action_id,
)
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
)

_US_PER_S = 1_000_000
# build_swap_order's defaults: the dock takes the 5 cm of any stop; nodes passed through 0.3 m
SWAP_DEVIATION_XY_M = 0.05
SWAP_DEVIATION_THETA_RAD = 0.1
PASS_THROUGH_DEVIATION_XY_M = 0.3
DEFAULT_FLEET_CONFIG = FleetConfig()
_LOST_LINK = frozenset({ConnectionState.CONNECTIONBROKEN.value, ConnectionState.OFFLINE.value})


@dataclass
class _OrderInFlight:
    task_id: str
    seq: int
    vehicle: str  # serial number
    order_id: str
    started_us: int  # when this manager sent it, or took it over from the store after a restart
    recovered: bool  # taken over from the store: route unknown until the vehicle's state tells it
    routed: bool  # the reservation table holds this order's route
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
        self.reservations = ReservationTable()
        self.dispatcher = DISPATCHERS[config.dispatcher]()
        self.battery = BatteryPlanner(config, self.graph)
        self._stations = {st.node_id: StationQueue(st) for st in config.swap_stations}
        self._swaps: dict[str, _Swap] = {}  # vehicle -> its booking (in memory: a restart forgets the queue)
        self._battery_logged: set[str] = set()  # vehicles whose "no station" was logged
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
                task.task_id, task.seq, task.vehicle, task.order_id, now_us, recovered=True, routed=False
            )
            self.stats["tasks_recovered"] += 1
            log.info("recovered task %s: order %s on vehicle %s", task.task_id, task.order_id, task.vehicle)
        # Dispatch waits (this long at most) for recovered vehicles to report, so that no new route is
        # planned through a route still unknown.
        self._recovery_deadline_us = now_us + int(config.state_timeout_s * _US_PER_S)

    # ---------------------------------------------------------------------------------------------
    # public API

    def submit_task(self, from_node: str, to_node: str, task_id: str | None = None) -> TaskRecord:
        for what, node in (("from", from_node), ("to", to_node)):
            if not self.graph.has_node(node):
                raise ValueError(f"task {what} node {node!r} is not in layout {self.layout.name!r}")
        task = self.store.add(from_node, to_node, self.clock.now_us(), task_id)
        log.info("task %s submitted: %s -> %s", task.task_id, from_node, to_node)
        return task

    def send_instant_action(self, serial_number: str, action_type: str) -> str:
        """An operator's instant action (e.g. `resume` after an e-stop) to a known vehicle; returns its
        action id. The vehicle's state reports whether it was done."""
        view = next((v for v in self.tracker.vehicles() if v.serial_number == serial_number), None)
        if view is None:
            raise ValueError(f"vehicle {serial_number!r} has never reported to this fleet manager")
        header_id = self._next_header_id(serial_number, Topic.INSTANT_ACTIONS)
        action_id = f"operator-{action_type}-{header_id}"
        message = build_instant_action(header_id, iso_timestamp(self.clock.utc()), view.manufacturer, serial_number,
                                       action_type, action_id)
        self._outlet(topic_key(view.manufacturer, serial_number, Topic.INSTANT_ACTIONS)).put(encode(message))
        self.stats["instant_actions_sent"] += 1
        log.info("instant action %s sent to vehicle %s", action_type, serial_number)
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
        for order in sorted(self._in_flight.values(), key=lambda o: o.seq):
            self._follow(order, now_us)
        for vehicle in sorted(self._swaps):
            self._follow_swap(self._swaps[vehicle], now_us)
        self._chase_abandoned(now_us)
        self._park_vehicles()
        self._dispatch(now_us)

    def tasks(self) -> list[TaskRecord]:
        return self.store.all()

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
            if state.last_node_id:
                self.reservations.release_passed(order.vehicle, state.last_node_id)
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
            refs = error.error_references
            if any(r.reference_key == "orderId" and r.reference_value == order.order_id for r in refs):
                detail = f": {error.error_description}" if error.error_description else ""
                return f"vehicle reported {error.error_level} {error.error_type}{detail}"
        if order.acknowledged and not ours:
            return f"vehicle dropped it and now reports order {state.order_id!r}"
        if view.connection_state in _LOST_LINK:
            return f"vehicle connection {view.connection_state}"
        if view.has_fatal_error:
            types = ", ".join(sorted(e.error_type for e in state.errors if e.error_level == ErrorLevel.FATAL))
            return f"vehicle FATAL error ({types})"
        elapsed_us = now_us - order.started_us
        if order.active_us(now_us) > self.config.order_timeout_s * _US_PER_S:
            return f"order timeout ({self.config.order_timeout_s} s)"
        newer_state = view.last_state_us is not None and view.last_state_us > order.started_us
        ack_overdue = elapsed_us > self.config.order_ack_timeout_s * _US_PER_S
        if not order.acknowledged and newer_state and ack_overdue:
            return f"order not acknowledged: vehicle reports order {state.order_id!r}"
        return None

    def _reserve_from_state(self, order: _OrderInFlight, state: State) -> None:
        """Rebuild a recovered order's remaining route from the vehicle's node states and the layout."""
        order.routed = True
        path: list[str] = [state.last_node_id] if state.last_node_id else []
        for node_state in sorted(state.node_states, key=lambda n: n.sequence_id):
            if not path or node_state.node_id != path[-1]:
                path.append(node_state.node_id)
        try:
            lanes = self.graph.lanes_of(path)
            self.reservations.reserve_route(order.vehicle, path, lanes)
            log.info("order %s: route re-reserved from vehicle state: %s", order.order_id, path)
            return
        except (ValueError, ReservationConflictError) as exc:
            self.stats["reservation_conflicts"] += 1
            log.error("order %s: remaining route %s cannot be reserved (%s)", order.order_id, path, exc)
        if state.last_node_id and self.graph.has_node(state.last_node_id):
            self._park(order.vehicle, state.last_node_id)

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
    # reservations of vehicles without a route

    def _release(self, vehicle: str, keep_node: str | None) -> None:
        self.reservations.forget(vehicle)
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
        routed |= {s.vehicle for s in self._swaps.values() if s.order_id is not None}
        for view in self.tracker.vehicles():
            node = view.last_node_id
            if view.serial_number in routed or node is None or not self.graph.has_node(node):
                continue
            self._park(view.serial_number, node)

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
        busy = {o.vehicle for o in self._in_flight.values()} | set(self._swaps)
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
        """Vehicle's node -> pick -> drop, both legs clear of what other vehicles hold."""
        start = vehicle.last_node_id
        if start is None:
            return None
        nodes, lanes = self.reservations.blocked_for(vehicle.serial_number)
        to_pick = self.graph.shortest_path(start, task.from_node, nodes, lanes)
        if to_pick is None:
            return None
        to_drop = self.graph.shortest_path(task.from_node, task.to_node, nodes, lanes)
        if to_drop is None:
            return None
        return to_pick + to_drop[1:]

    def _send_order(self, task: TaskRecord, vehicle: VehicleView, route: list[str], now_us: int) -> None:
        serial = vehicle.serial_number
        order_id = f"{task.task_id}-{task.attempts}"
        self.reservations.reserve_route(serial, route, self.graph.lanes_of(route))
        # Stored before it is sent: a crash in between leaves an order the vehicle never saw, which the
        # acknowledge timeout requeues; the other way round the task could be done twice.
        self.store.assign(task.task_id, serial, order_id, now_us)
        order = build_order(
            self._next_header_id(serial, Topic.ORDER),
            iso_timestamp(self.clock.utc()),
            vehicle.manufacturer,
            serial,
            order_id,
            0,
            route,
            self.layout,
            pick_node=task.from_node,
            drop_node=task.to_node,
            max_speed_m_s=self.config.max_speed_m_s,
        )
        self._outlet(topic_key(vehicle.manufacturer, serial, Topic.ORDER)).put(encode(order))
        self._in_flight[task.task_id] = _OrderInFlight(
            task.task_id, task.seq, serial, order_id, now_us, recovered=False, routed=True
        )
        self.stats["orders_sent"] += 1
        log.info("task %s -> vehicle %s: order %s via %s", task.task_id, serial, order_id, route)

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
        busy = {o.vehicle for o in self._in_flight.values()} | set(self._swaps)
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
            self.reservations.reserve_route(serial, path, self.graph.lanes_of(path))
            order = self._swap_order(serial, view.manufacturer, order_id, path, swap.station)
            self._outlet(topic_key(view.manufacturer, serial, Topic.ORDER)).put(encode(order))
            swap.order_id, swap.started_us = order_id, now_us
            self.stats["orders_sent"] += 1
            log.info("vehicle %s -> battery swap at %s: order %s via %s", serial, swap.station, order_id, path)

    def _swap_order(self, serial: str, manufacturer: str, order_id: str, path: list[str], station: str) -> Order:
        """The swap on the station node, a stop, then the lane off the dock (the path's end)."""
        spec = self._stations[station].spec
        return build_swap_order(self._next_header_id(serial, Topic.ORDER), iso_timestamp(self.clock.utc()),
                                manufacturer, serial, order_id, path, self.layout, swap_time_s=spec.swap_time_s,
                                max_speed_m_s=self.config.max_speed_m_s, station_index=path.index(station),
                                allowed_deviation_xy_m=SWAP_DEVIATION_XY_M,
                                allowed_deviation_theta_rad=SWAP_DEVIATION_THETA_RAD,
                                pass_through_deviation_xy_m=PASS_THROUGH_DEVIATION_XY_M)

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
            if state.last_node_id:
                self.reservations.release_passed(swap.vehicle, state.last_node_id)
            if not state.node_states and status == ActionStatus.FINISHED:
                self._end_swap(swap, view, None)
                return
        reason: str | None = None
        if status == ActionStatus.FAILED:
            reason = "batterySwap FAILED"
        elif swap.acknowledged and not ours:
            reason = f"vehicle dropped it for order {state.order_id!r}"
        elif view.connection_state in _LOST_LINK or view.has_fatal_error:
            reason = "vehicle lost"
        elif now_us - swap.started_us > limit_us:
            reason = "timeout"
        elif not swap.acknowledged and now_us - swap.started_us > self.config.order_ack_timeout_s * _US_PER_S \
                and view.last_state_us is not None and view.last_state_us > swap.started_us:
            reason = "not acknowledged"
        if reason is not None:
            self._end_swap(swap, view, reason)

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
