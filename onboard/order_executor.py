"""The vehicle side of a VDA 5050 order: acceptance (§6.6.2 figure 8, §6.6.4), node traversal,
node actions, cancellation (§6.6.3), and the nodeStates / edgeStates / actionStates it reports.

It decides what the vehicle should do next; it does not drive. The navigation group asks it for the
nodes up to the next stop, tells it when a node is traversed, and steps running actions.

Actions end in one of two ways. On a vehicle with a load-handling device (a `LoadDevice`, e.g. the
lift table's `onboard.load_handler.LoadHandler`), pick and drop are handed to the device when they
start and end FINISHED or FAILED when it says so, with its result description; their `duration`
parameter is then ignored. Every other action, and pick and drop on a vehicle without such a device,
finishes after its `duration` parameter or its default duration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from interfaces.vda5050 import (
    Action,
    ActionState,
    ActionStatus,
    BlockingType,
    Edge,
    EdgeState,
    Error,
    ErrorLevel,
    ErrorReference,
    Node,
    NodeState,
    Order,
    actions,
    check_order,
)

BATTERY_SWAP = actions.BATTERY_SWAP  # the project's node action (interfaces/vda5050/actions.py)
DEFAULT_SWAP_TIME_S = 120.0  # a station's swap time when the order gives none (seed 000, Table 4)
DEFAULT_ACTION_DURATION_S = {actions.PICK: 2.0, actions.DROP: 2.0, BATTERY_SWAP: DEFAULT_SWAP_TIME_S}
NODE_ACTIONS = frozenset(DEFAULT_ACTION_DURATION_S)
LOAD_ACTIONS = frozenset({actions.PICK, actions.DROP})  # what a load-handling device executes
_DONE = (ActionStatus.FINISHED, ActionStatus.FAILED)
DEFAULT_DEVIATION_XY_M = 0.1
DEFAULT_DEVIATION_THETA_RAD = 0.2


@dataclass(frozen=True)
class ActionOutcome:
    action_id: str
    succeeded: bool
    description: str  # the action state's resultDescription


class LoadDevice(Protocol):
    """Executes pick and drop; one call to `step` per navigation cycle while the vehicle may act."""

    def begin(self, action_id: str, action_type: str, node_id: str, now_us: int) -> None: ...

    def step(self, now_us: int) -> list[ActionOutcome]:
        """The actions that ended since the last call."""
        ...

    def cancel(self) -> None:
        """Forget every action begun."""
        ...


class SwapDevice(Protocol):
    """Watches a battery swap (onboard/battery_swap.py): ends it when the BMS reports the new pack."""

    def begin(self, action_id: str, node_id: str, now_us: int, expected_s: float) -> None: ...

    def step(self, now_us: int) -> list[ActionOutcome]: ...

    def cancel(self) -> None: ...


@dataclass
class _RunningAction:
    action: Action
    node_id: str
    ends_us: int
    on_device: bool = False


def _duration_s(action: Action) -> float:
    for p in action.action_parameters:
        if p.key == "duration" and isinstance(p.value, int | float) and not isinstance(p.value, bool):
            return max(0.0, float(p.value))
    return DEFAULT_ACTION_DURATION_S.get(action.action_type, 0.0)


def _ref(key: str, value: str) -> ErrorReference:
    return ErrorReference(key, value)


def within_deviation(node: Node, x_m: float, y_m: float, yaw_rad: float) -> bool:
    """Whether a pose counts as being on the node (its allowed deviation range)."""
    p = node.node_position
    if p is None:
        return False
    # allowedDeviationXY = 0 means "no deviation beyond the vehicle's normal tolerance" (order.schema),
    # not an exact hit, which no real pose would ever make.
    tol_xy = p.allowed_deviation_xy if p.allowed_deviation_xy else DEFAULT_DEVIATION_XY_M
    if math.hypot(x_m - p.x, y_m - p.y) > tol_xy:
        return False
    if p.theta is None:
        return True
    tol_theta = p.allowed_deviation_theta if p.allowed_deviation_theta is not None else DEFAULT_DEVIATION_THETA_RAD
    return abs(math.remainder(yaw_rad - p.theta, math.tau)) <= tol_theta


class OrderExecutor:
    def __init__(self, map_id: str, last_node_id: str = "", load_device: LoadDevice | None = None,
                 swap_device: SwapDevice | None = None) -> None:
        self.map_id = map_id
        self.load_device = load_device
        self.swap_device = swap_device
        self.order_id = ""
        self.order_update_id = 0
        self.last_node_id = last_node_id
        self.last_node_sequence_id = 0
        self.nodes: list[Node] = []  # still to traverse (base and horizon)
        self.edges: list[Edge] = []
        self.action_states: dict[str, ActionState] = {}
        self.order_errors: list[Error] = []  # rejection warnings, held until an order is accepted
        self._running: list[_RunningAction] = []
        self._node_actions: dict[int, list[Action]] = {}  # sequence id -> actions, from the first order
        self.events = 0  # increments on every change the fleet should hear about at once
        self.orders_started = 0  # new orders accepted (a new orderId)
        self.updates_accepted = 0  # order updates stitched on (same orderId, higher orderUpdateId)

    # -- queries --------------------------------------------------------------------------------
    @property
    def active(self) -> bool:
        """Figure 8 step 3: still executing or waiting for an update."""
        return bool(self.nodes) or any(s.action_status not in _DONE for s in self.action_states.values())

    @property
    def blocking(self) -> bool:
        """A running SOFT or HARD action keeps the vehicle standing."""
        return any(r.action.blocking_type != BlockingType.NONE for r in self._running)

    def next_node(self) -> Node | None:
        return self.nodes[0] if self.nodes and self.nodes[0].released else None

    def route_to_next_stop(self) -> list[Node]:
        """Released nodes from the next one up to the first that stops the vehicle: one with blocking
        actions, or the last released node (the decision point)."""
        route: list[Node] = []
        for node in self.nodes:
            if not node.released:
                break
            route.append(node)
            if any(a.blocking_type != BlockingType.NONE for a in self._node_actions.get(node.sequence_id, [])):
                break
        return route

    def edge_to(self, node: Node) -> Edge | None:
        for edge in self.edges:
            if edge.sequence_id == node.sequence_id - 1:
                return edge
        return None

    def node_states(self) -> list[NodeState]:
        return [NodeState.from_node(n) for n in self.nodes]

    def edge_states(self) -> list[EdgeState]:
        return [EdgeState.from_edge(e) for e in self.edges]

    # -- orders ---------------------------------------------------------------------------------
    def receive_order(self, order: Order, x_m: float, y_m: float, yaw_rad: float, now_us: int) -> bool:
        """Accept or reject an order (already schema-valid). A rejection keeps the present order."""
        reasons = check_order(order)
        if reasons:
            return self._reject(order, "validationError", "; ".join(reasons))
        for node in order.nodes:
            if node.node_position is None:
                return self._reject(order, "orderError", f"node {node.node_id} has no nodePosition: this vehicle "
                                    "navigates freely and needs every node's position", ("nodeId", node.node_id))
            if node.node_position.map_id != self.map_id:
                return self._reject(order, "orderError", f"node {node.node_id} is on map "
                                    f"{node.node_position.map_id!r}, this vehicle knows {self.map_id!r}",
                                    ("nodeId", node.node_id))
        for action in [a for n in order.nodes for a in n.actions] + [a for e in order.edges for a in e.actions]:
            if action.action_type not in NODE_ACTIONS:
                return self._reject(order, "orderError", f"action type {action.action_type!r} is not supported "
                                    "in orders by this vehicle", ("actionId", action.action_id))
        first = order.nodes[0]
        if order.order_id != self.order_id:
            if self.active:
                return self._reject(order, "orderError", f"order {self.order_id} is still running; cancel it first")
            if not within_deviation(first, x_m, y_m, yaw_rad) and first.node_id != self.last_node_id:
                return self._reject(order, "orderError", f"first node {first.node_id} is not where the vehicle stands",
                                    ("nodeId", first.node_id))
            self._start_new(order, now_us, x_m, y_m, yaw_rad)
            return True
        if order.order_update_id < self.order_update_id:
            return self._reject(order, "orderUpdateError", f"orderUpdateId {order.order_update_id} is older than "
                                f"{self.order_update_id}")
        if order.order_update_id == self.order_update_id:
            return True  # a resend of what the vehicle holds: ignored (§6.6.4.3)
        # An update stitches on the decision point: the last base node still held, or the last node
        # traversed when the base is done.
        base = [n for n in self.nodes if n.released]
        stitch = (base[-1].node_id, base[-1].sequence_id) if base else (self.last_node_id, self.last_node_sequence_id)
        if (first.node_id, first.sequence_id) != stitch:
            return self._reject(order, "orderUpdateError", f"update starts at {first.node_id}/{first.sequence_id}, "
                                f"the decision point is {stitch[0]}/{stitch[1]}", ("nodeId", first.node_id))
        self._stitch(order)
        return True

    def _start_new(self, order: Order, now_us: int, x_m: float, y_m: float, yaw_rad: float) -> None:
        self.orders_started += 1
        self.order_id = order.order_id
        self.order_update_id = order.order_update_id
        self.nodes = list(order.nodes)
        self.edges = list(order.edges)
        self.action_states = {}
        self._node_actions = {}
        self._register_actions(order.nodes, order.edges)
        self.order_errors = []
        self.events += 1
        # The first node is where the vehicle stands: traversed at once, its actions start.
        self.traverse(self.nodes[0], now_us)

    def _stitch(self, order: Order) -> None:
        self.updates_accepted += 1
        self.order_update_id = order.order_update_id
        keep_nodes = [n for n in self.nodes if n.released]
        keep_edges = [e for e in self.edges if e.released]
        # The stitching node keeps the content of the first order (§6.6.2); only what follows is new.
        self.nodes = keep_nodes + list(order.nodes[1:]) if keep_nodes else list(order.nodes[1:])
        self.edges = keep_edges + list(order.edges)
        self._register_actions(order.nodes[1:], order.edges)
        # An update fixes an update that was refused; a malformed message's validationError stays until a
        # new order is accepted (§6.6.4.1), an update of the running one is not that.
        self.order_errors = [e for e in self.order_errors if e.error_type == "validationError"]
        self.events += 1

    def _register_actions(self, nodes: list[Node], edges: list[Edge]) -> None:
        for node in nodes:
            self._node_actions[node.sequence_id] = list(node.actions)
            for a in node.actions:
                self.action_states[a.action_id] = ActionState(a.action_id, ActionStatus.WAITING, a.action_type,
                                                              a.action_description)
        for edge in edges:
            for a in edge.actions:
                self.action_states[a.action_id] = ActionState(a.action_id, ActionStatus.WAITING, a.action_type,
                                                              a.action_description)

    def _reject(self, order: Order, error_type: str, description: str,
                reference: tuple[str, str] | None = None) -> bool:
        refs = [_ref("orderId", order.order_id), _ref("orderUpdateId", str(order.order_update_id))]
        if reference is not None:
            refs.append(_ref(*reference))
        self.order_errors = [Error(error_type, ErrorLevel.WARNING, description, error_references=refs)]
        self.events += 1
        return False

    def reject_malformed(self, reasons: list[str]) -> None:
        """A message on the order topic that is not a valid order (§6.6.4.1)."""
        self.order_errors = [Error("validationError", ErrorLevel.WARNING, "; ".join(reasons)[:500],
                                   error_references=[_ref("topic", "order")])]
        self.events += 1

    # -- progress -------------------------------------------------------------------------------
    def traverse(self, node: Node, now_us: int) -> None:
        """The vehicle reached `node` (the first node still held): report it and start its actions."""
        if not self.nodes or self.nodes[0] is not node:
            raise ValueError(f"node {node.node_id} is not the next node of order {self.order_id}")
        self.nodes.pop(0)
        self.edges = [e for e in self.edges if e.sequence_id != node.sequence_id - 1]
        self.last_node_id = node.node_id
        self.last_node_sequence_id = node.sequence_id
        for action in self._node_actions.get(node.sequence_id, []):
            state = self.action_states[action.action_id]
            if state.action_status is ActionStatus.WAITING:
                state.action_status = ActionStatus.RUNNING
                on_device = False
                if action.action_type == BATTERY_SWAP:
                    # Only the BMS can say the pack was exchanged: no timer finishes a swap.
                    if self.swap_device is None:
                        state.action_status = ActionStatus.FAILED
                        state.result_description = "batterySwap: this vehicle has no battery monitor"
                        continue
                    self.swap_device.begin(action.action_id, node.node_id, now_us, _duration_s(action))
                    on_device = True
                elif action.action_type in LOAD_ACTIONS and self.load_device is not None:
                    self.load_device.begin(action.action_id, action.action_type, node.node_id, now_us)
                    on_device = True
                self._running.append(_RunningAction(action, node.node_id, now_us + round(_duration_s(action) * 1e6),
                                                    on_device))
        self.events += 1

    def step(self, now_us: int) -> None:
        """Finish actions whose time has come, and those the load device reports ended."""
        outcomes = {o.action_id: o for o in self.load_device.step(now_us)} if self.load_device is not None else {}
        if self.swap_device is not None:
            outcomes.update({o.action_id: o for o in self.swap_device.step(now_us)})
        still: list[_RunningAction] = []
        for run in self._running:
            state = self.action_states[run.action.action_id]
            if run.on_device:
                outcome = outcomes.get(run.action.action_id)
                if outcome is None:
                    still.append(run)
                    continue
                state.action_status = ActionStatus.FINISHED if outcome.succeeded else ActionStatus.FAILED
                state.result_description = outcome.description
            elif now_us >= run.ends_us:
                state.action_status = ActionStatus.FINISHED
                state.result_description = f"{run.action.action_type} done at {run.node_id}"
            else:
                still.append(run)
                continue
            self.events += 1
        self._running = still

    def cancel(self, cancel_action_id: str, now_us: int) -> Error | None:
        """cancelOrder (§6.6.3): remaining nodes dropped, waiting and running actions FAILED.
        Returns the noOrderToCancel warning when there is nothing to cancel (§6.6.3.2)."""
        if not self.active:
            return Error("noOrderToCancel", ErrorLevel.WARNING, "cancelOrder received without an active order",
                         error_references=[_ref("actionId", cancel_action_id)])
        for state in self.action_states.values():
            if state.action_status not in _DONE:
                state.action_status = ActionStatus.FAILED
                state.result_description = "cancelled by cancelOrder"
        self._running = []
        if self.load_device is not None:
            self.load_device.cancel()
        if self.swap_device is not None:
            self.swap_device.cancel()
        self.nodes = []
        self.edges = []
        self.events += 1
        return None

    def reset_position(self, last_node_id: str) -> None:
        """initPosition: the vehicle now stands at a known node, with no order."""
        self.last_node_id = last_node_id
        self.last_node_sequence_id = 0
        self.events += 1
