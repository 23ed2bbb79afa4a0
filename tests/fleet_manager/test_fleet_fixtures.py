"""Shared test helpers for the fleet manager tests: a grid layout file, a hand-driven clock and a
scripted VDA 5050 vehicle peer on its own Zenoh session (test code only; the real vehicle is onboard).

Imported by the other test_fleet_*.py / test_*.py files of this folder (pytest puts the folder on
sys.path); its own tests check the helpers themselves.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import zenoh

from fleet_manager.manager import FleetManager
from interfaces.layout import Layout, load_layout
from interfaces.transport import SIM_EPOCH_UTC
from interfaces.vda5050 import (
    PROTOCOL_VERSION,
    ActionState,
    ActionStatus,
    BatteryState,
    Connection,
    ConnectionState,
    EdgeState,
    Error,
    ErrorLevel,
    ErrorReference,
    HeaderIds,
    InstantActions,
    NodeState,
    OperatingMode,
    Order,
    SafetyState,
    State,
    Topic,
    decode,
    encode,
    topic_key,
)
from interfaces.zenoh_transport import open_session

MANUFACTURER = "acme"

# 3 x 3 grid, 2 m apart, lanes between horizontal and vertical neighbours:
#   A3 B3 C3      y = 5
#   A2 B2 C2      y = 3
#   A1 B1 C1      y = 1
GRID_NODES = {
    f"{col}{row}": (1.0 + 2.0 * i, 1.0 + 2.0 * (row - 1)) for i, col in enumerate("ABC") for row in (1, 2, 3)
}


def grid_edges() -> list[tuple[str, str]]:
    edges = []
    for col in "ABC":
        edges += [(f"{col}1", f"{col}2"), (f"{col}2", f"{col}3")]
    for row in (1, 2, 3):
        edges += [(f"A{row}", f"B{row}"), (f"B{row}", f"C{row}")]
    return edges


def write_grid_layout(folder: Path, name: str = "grid.yaml") -> Path:
    """A layout file in the format of interfaces/layout.py."""
    doc = {
        "layout": {
            "name": "test_grid",
            "map_id": "test_grid_map",
            "floor": {"size_m": [6.0, 6.0]},
            "nodes": [
                {"id": n, "position": list(xy), "theta_deg": 0.0} for n, xy in sorted(GRID_NODES.items())
            ],
            "edges": [{"from": a, "to": b} for a, b in grid_edges()],
        }
    }
    path = folder / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc), encoding="utf-8")  # JSON is YAML
    return path


def grid_layout(folder: Path) -> Layout:
    return load_layout(write_grid_layout(folder))


class ManualClock:
    """Simulated time the test moves forward by hand."""

    def __init__(self, start_us: int = 0) -> None:
        self.t_us = start_us

    def now_us(self) -> int:
        return self.t_us

    def utc(self) -> dt.datetime:
        return SIM_EPOCH_UTC + dt.timedelta(microseconds=self.t_us)

    def advance(self, dt_us: int) -> None:
        self.t_us += dt_us


class VehiclePeer:
    """A scripted vehicle: publishes state/connection, holds a liveliness token, takes orders.

    Orders are accepted on `tick()`; the vehicle then moves one node per `advance()` (or per tick with
    `auto_drive`), never past the last released node. Reaching a node finishes that node's actions.
    An order update (same orderId, higher orderUpdateId) is stitched on the last released node, as
    VDA 5050 §6.6.2 asks; one that does not start there is rejected with an orderUpdateError.
    """

    def __init__(
        self, serial: str, start_node: str, *, listen: Iterable[str] = (), connect: Iterable[str] = ()
    ):
        self.serial = serial
        self.session = open_session(listen=list(listen), connect=list(connect))
        self.header_ids = HeaderIds()
        self.orders_raw: list[bytes] = []
        self.instant_actions: list[InstantActions] = []
        self.order: Order | None = None  # every node known: the first order's, stitched with its updates
        self.index = 0  # node of self.order last reached
        self.last_node_id = start_node
        self.last_node_sequence_id = 0
        self.action_status: dict[str, str] = {}
        self.errors: list[Error] = []
        self.operating_mode = OperatingMode.AUTOMATIC.value
        self.auto_accept = True
        self.auto_drive = False
        self.obey_cancel = True
        self.publishing = True
        self.token: Any = None
        self._orders = self.session.declare_subscriber(
            topic_key(MANUFACTURER, serial, Topic.ORDER), zenoh.handlers.FifoChannel(100)
        )
        self._instant = self.session.declare_subscriber(
            topic_key(MANUFACTURER, serial, Topic.INSTANT_ACTIONS), zenoh.handlers.FifoChannel(100)
        )
        self._state_pub = self.session.declare_publisher(topic_key(MANUFACTURER, serial, Topic.STATE))
        self._connection_pub = self.session.declare_publisher(
            topic_key(MANUFACTURER, serial, Topic.CONNECTION)
        )

    # -- link -----------------------------------------------------------------------------------

    def come_online(self) -> None:
        self.token = self.session.liveliness().declare_token(
            topic_key(MANUFACTURER, self.serial, Topic.CONNECTION)
        )
        self.publish_connection(ConnectionState.ONLINE)

    def drop_token(self) -> None:
        self.token.undeclare()
        self.token = None

    def publish_connection(self, state: ConnectionState) -> None:
        msg = Connection(
            self.header_ids.next(Topic.CONNECTION),
            "2026-01-01T00:00:00.000Z",
            PROTOCOL_VERSION,
            MANUFACTURER,
            self.serial,
            state.value,
        )
        self._connection_pub.put(encode(msg))

    def publish_raw_state(self, payload: bytes) -> None:
        self._state_pub.put(payload)

    def close(self) -> None:
        if self.token is not None:
            self.token.undeclare()
        self.session.close()  # type: ignore[no-untyped-call]

    # -- vehicle behaviour ------------------------------------------------------------------------

    def tick(self) -> None:
        while (sample := self._orders.try_recv()) is not None:
            raw = sample.payload.to_bytes()
            self.orders_raw.append(raw)
            if self.auto_accept:
                self.accept(decode(Topic.ORDER, raw))
        while (sample := self._instant.try_recv()) is not None:
            message = decode(Topic.INSTANT_ACTIONS, sample.payload.to_bytes())
            self.instant_actions.append(message)
            cancel = any(a.action_type == "cancelOrder" for a in message.actions)
            if cancel and self.obey_cancel and self.order is not None:
                # Stop where it stands: the rest of the route is dropped, open actions fail.
                for action_id, status in self.action_status.items():
                    if status != ActionStatus.FINISHED:
                        self.action_status[action_id] = ActionStatus.FAILED.value
                self.order = dataclasses.replace(
                    self.order, nodes=self.order.nodes[: self.index + 1], edges=self.order.edges[: self.index]
                )
        if self.auto_drive and self.order is not None and self.index < self.released_to():
            self.advance()
        if self.publishing:
            self._state_pub.put(encode(self.state()))

    def accept(self, order: Order) -> None:
        current = self.order
        if current is not None and order.order_id == current.order_id:
            if order.order_update_id > current.order_update_id:
                self._stitch(current, order)
            return
        self.order = order
        self.index = 0
        self.action_status = {a.action_id: ActionStatus.WAITING.value for n in order.nodes for a in n.actions}
        self._reach(0)

    def _stitch(self, current: Order, update: Order) -> None:
        base = [n for n in current.nodes if n.released]
        decision = base[-1]
        first = update.nodes[0]
        if (first.node_id, first.sequence_id) != (decision.node_id, decision.sequence_id):
            self.errors = [Error("orderUpdateError", ErrorLevel.WARNING, f"update starts at {first.node_id}",
                                 error_references=[ErrorReference("orderId", update.order_id)])]
            return
        keep = len(base)  # the stitching node keeps its first content
        self.order = dataclasses.replace(
            update, nodes=current.nodes[:keep] + update.nodes[1:], edges=current.edges[: keep - 1] + update.edges)
        for node in update.nodes[1:]:
            for action in node.actions:
                self.action_status[action.action_id] = ActionStatus.WAITING.value

    def first_orders(self) -> list[Order]:
        """The orders received that start an order (orderUpdateId 0), not the updates of one."""
        orders = [decode(Topic.ORDER, raw) for raw in self.orders_raw]
        return [o for o in orders if o.order_update_id == 0]

    def released_to(self) -> int:
        """Index of the last released node (the decision point)."""
        assert self.order is not None
        return max(i for i, n in enumerate(self.order.nodes) if n.released)

    def advance(self, steps: int = 1) -> None:
        assert self.order is not None
        for _ in range(steps):
            if self.index < self.released_to():
                self._reach(self.index + 1)

    def _reach(self, index: int) -> None:
        assert self.order is not None
        self.index = index
        node = self.order.nodes[index]
        self.last_node_id = node.node_id
        self.last_node_sequence_id = node.sequence_id
        for action in node.actions:
            self.action_status[action.action_id] = ActionStatus.FINISHED.value

    def state(self) -> State:
        order = self.order
        node_states: list[NodeState] = []
        edge_states: list[EdgeState] = []
        action_states: list[ActionState] = []
        if order is not None:
            node_states = [NodeState.from_node(n) for n in order.nodes[self.index + 1 :]]
            edge_states = [EdgeState.from_edge(e) for e in order.edges[self.index :]]
            action_states = [
                ActionState(action_id, status, action_type=action_id.rsplit("-", 1)[-1])
                for action_id, status in self.action_status.items()
            ]
        return State(
            header_id=self.header_ids.next(Topic.STATE),
            timestamp="2026-01-01T00:00:00.000Z",
            version=PROTOCOL_VERSION,
            manufacturer=MANUFACTURER,
            serial_number=self.serial,
            order_id="" if order is None else order.order_id,
            order_update_id=0 if order is None else order.order_update_id,
            last_node_id=self.last_node_id,
            last_node_sequence_id=self.last_node_sequence_id,
            node_states=node_states,
            edge_states=edge_states,
            driving=bool(node_states),
            action_states=action_states,
            battery_state=BatteryState(battery_charge=80.0, charging=False),
            operating_mode=self.operating_mode,
            errors=list(self.errors),
            safety_state=SafetyState(e_stop="NONE", field_violation=False),
        )


def run_until(
    manager: FleetManager,
    clock: ManualClock,
    peers: Iterable[VehiclePeer],
    done: Callable[[], bool],
    *,
    timeout_s: float = 3.0,
    dt_us: int = 100_000,
    each_step: Callable[[], None] | None = None,
) -> int:
    """Tick the peers and step the manager (simulated time moves `dt_us` a step) until `done()`.

    Returns the number of steps taken; fails the test after `timeout_s` of wall time.
    """
    peers = list(peers)
    deadline = time.monotonic() + timeout_s
    steps = 0
    while True:
        for peer in peers:
            peer.tick()
        time.sleep(0.005)  # let Zenoh carry what was just published
        clock.advance(dt_us)
        manager.step()
        steps += 1
        if each_step is not None:
            each_step()
        if done():
            return steps
        if time.monotonic() > deadline:
            raise AssertionError(f"condition not reached within {timeout_s} s ({steps} steps)")


# -- tests of the helpers themselves ---------------------------------------------------------------


def test_grid_layout_loads_with_lanes_of_2_m(tmp_path: Path) -> None:
    layout = grid_layout(tmp_path)
    assert sorted(layout.nodes) == sorted(GRID_NODES)
    assert len(layout.edges) == 12
    assert all(abs(e.length_m - 2.0) < 1e-12 for e in layout.edges)


def test_manual_clock_stamps_from_sim_epoch() -> None:
    clock = ManualClock()
    clock.advance(1_500_000)
    assert clock.now_us() == 1_500_000
    assert clock.utc() == SIM_EPOCH_UTC + dt.timedelta(seconds=1.5)
