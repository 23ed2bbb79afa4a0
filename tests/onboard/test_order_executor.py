"""OrderExecutor: the vehicle side of a VDA 5050 2.1 order (§6.6): acceptance and rejection, updates
stitched on the decision point, traversal, node actions, cancellation."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import pytest

from interfaces.vda5050 import (
    PROTOCOL_VERSION,
    Action,
    ActionParameter,
    ActionStatus,
    BlockingType,
    Edge,
    Error,
    ErrorLevel,
    Node,
    NodePosition,
    Order,
    actions,
    check_order,
)
from onboard.order_executor import (
    DEFAULT_DEVIATION_THETA_RAD,
    DEFAULT_DEVIATION_XY_M,
    ActionOutcome,
    OrderExecutor,
    within_deviation,
)

MAP = "m"
HEADER = (1, "2026-01-01T00:00:00.000Z", PROTOCOL_VERSION, "agv-stack", "mx1-001")
# Nodes on a line, 1 m apart: A at the origin.
XY = {name: (float(i), 0.0) for i, name in enumerate("ABCDEFG")}
T0 = 1_000_000


def pick(action_id: str, duration_s: float | None = None, blocking: str = BlockingType.HARD,
         action_type: str = actions.PICK) -> Action:
    params = [ActionParameter("duration", duration_s)] if duration_s is not None else []
    return Action(action_type, action_id, blocking, action_parameters=params)


def node(name: str, seq: int, released: bool = True, node_actions: Sequence[Action] = (),
         position: NodePosition | None = None, no_position: bool = False) -> Node:
    x, y = XY[name]
    if position is None and not no_position:
        position = NodePosition(x, y, MAP)
    return Node(name, seq, released, list(node_actions), node_position=position)


def edge(start: str, end: str, seq: int, released: bool = True, edge_actions: Sequence[Action] = ()) -> Edge:
    return Edge(f"{start}{end}", seq, released, start, end, list(edge_actions))


def order(order_id: str, update_id: int, names: str, first_seq: int = 0, released: int | None = None,
          node_actions: dict[str, list[Action]] | None = None, **node_kwargs: dict[str, object]) -> Order:
    """An order over `names` (one letter per node), the first `released` nodes in the base."""
    released = len(names) if released is None else released
    node_actions = node_actions or {}
    nodes = [node(n, first_seq + 2 * i, i < released, node_actions.get(n, []), **node_kwargs.get(n, {}))  # type: ignore[arg-type]
             for i, n in enumerate(names)]
    edges = [edge(a, b, first_seq + 2 * i + 1, i + 1 < released) for i, (a, b) in enumerate(itertools.pairwise(names))]
    o = Order(*HEADER, order_id=order_id, order_update_id=update_id, nodes=nodes, edges=edges)
    assert check_order(o) == []
    return o


def at(name: str) -> tuple[float, float, float]:
    x, y = XY[name]
    return x, y, 0.0


def accept(ex: OrderExecutor, o: Order, where: str = "A", now_us: int = T0) -> None:
    assert ex.receive_order(o, *at(where), now_us), ex.order_errors


def refs(error: Error) -> dict[str, str]:
    return {r.reference_key: r.reference_value for r in error.error_references}


def only_error(ex: OrderExecutor) -> Error:
    assert len(ex.order_errors) == 1
    error = ex.order_errors[0]
    assert error.error_level == ErrorLevel.WARNING
    return error


# -- acceptance -------------------------------------------------------------------------------------
def test_new_order_on_its_first_node_is_accepted_and_the_first_node_traversed() -> None:
    ex = OrderExecutor(MAP)
    events = ex.events
    o = order("o1", 0, "ABC")
    accept(ex, o)
    assert (ex.order_id, ex.order_update_id, ex.last_node_id, ex.last_node_sequence_id) == ("o1", 0, "A", 0)
    assert [n.node_id for n in ex.nodes] == ["B", "C"]
    assert [e.edge_id for e in ex.edges] == ["AB", "BC"]  # the edge to B is still to drive
    assert [s.node_id for s in ex.node_states()] == ["B", "C"]
    assert [s.edge_id for s in ex.edge_states()] == ["AB", "BC"]
    assert ex.active and ex.order_errors == [] and ex.events > events
    assert ex.next_node() is o.nodes[1]


def test_new_order_within_the_deviation_range_of_its_first_node() -> None:
    ex = OrderExecutor(MAP)
    assert ex.receive_order(order("o1", 0, "AB"), 0.05, -0.05, 0.0, T0)
    ex2 = OrderExecutor(MAP)
    assert not ex2.receive_order(order("o1", 0, "AB"), 0.08, 0.08, 0.0, T0)  # 0.113 m > 0.1 m


def test_first_node_far_away_is_an_order_error() -> None:
    ex = OrderExecutor(MAP)
    assert not ex.receive_order(order("o1", 0, "CD"), *at("A"), T0)
    error = only_error(ex)
    assert error.error_type == "orderError"
    assert refs(error) == {"orderId": "o1", "orderUpdateId": "0", "nodeId": "C"}
    assert ex.order_id == "" and not ex.active


def test_first_node_that_is_the_last_node_is_accepted_even_off_position() -> None:
    ex = OrderExecutor(MAP, last_node_id="C")
    accept(ex, order("o1", 0, "CD"), where="A")  # the pose estimate is off, the last node is known
    assert ex.last_node_id == "C"


def test_check_order_violations_are_validation_errors() -> None:
    ex = OrderExecutor(MAP)
    bad = order("o1", 0, "ABC")
    bad.nodes[2].sequence_id = 6  # expected 4
    assert not ex.receive_order(bad, *at("A"), T0)
    error = only_error(ex)
    assert error.error_type == "validationError"
    assert "nodes[2].sequenceId" in (error.error_description or "")
    assert refs(error) == {"orderId": "o1", "orderUpdateId": "0"}
    no_edges = Order(*HEADER, order_id="o2", order_update_id=0, nodes=order("x", 0, "AB").nodes, edges=[])
    assert not ex.receive_order(no_edges, *at("A"), T0)
    assert only_error(ex).error_type == "validationError"
    assert ex.order_id == "" and ex.nodes == []


def test_node_without_position_is_an_order_error() -> None:
    ex = OrderExecutor(MAP)
    assert not ex.receive_order(order("o1", 0, "ABC", B={"no_position": True}), *at("A"), T0)
    error = only_error(ex)
    assert error.error_type == "orderError" and "nodePosition" in (error.error_description or "")
    assert refs(error)["nodeId"] == "B"


def test_node_on_another_map_is_an_order_error() -> None:
    ex = OrderExecutor(MAP)
    other = NodePosition(2.0, 0.0, "other_map")
    assert not ex.receive_order(order("o1", 0, "ABC", C={"position": other}), *at("A"), T0)
    error = only_error(ex)
    assert error.error_type == "orderError" and "other_map" in (error.error_description or "")
    assert refs(error)["nodeId"] == "C"


@pytest.mark.parametrize("on", ["node", "edge"])
def test_unsupported_action_is_an_order_error(on: str) -> None:
    ex = OrderExecutor(MAP)
    o = order("o1", 0, "ABC")
    unsupported = Action("charge", "act-9", BlockingType.HARD)
    (o.nodes[1].actions if on == "node" else o.edges[0].actions).append(unsupported)
    assert not ex.receive_order(o, *at("A"), T0)
    error = only_error(ex)
    assert error.error_type == "orderError" and "charge" in (error.error_description or "")
    assert refs(error)["actionId"] == "act-9"


def test_new_order_id_while_active_is_an_order_error_and_keeps_the_order() -> None:
    ex = OrderExecutor(MAP)
    accept(ex, order("o1", 0, "ABC"))
    nodes, edges = list(ex.nodes), list(ex.edges)
    assert not ex.receive_order(order("o2", 0, "AB"), *at("A"), T0 + 1)
    error = only_error(ex)
    assert error.error_type == "orderError" and "o1" in (error.error_description or "")
    assert refs(error) == {"orderId": "o2", "orderUpdateId": "0"}
    assert (ex.order_id, ex.nodes, ex.edges) == ("o1", nodes, edges)


def test_new_order_after_the_previous_one_is_done() -> None:
    ex = OrderExecutor(MAP)
    accept(ex, order("o1", 0, "AB"))
    ex.traverse(ex.nodes[0], T0 + 1)
    assert not ex.active
    accept(ex, order("o2", 0, "BCD"), where="B")
    assert (ex.order_id, [n.node_id for n in ex.nodes]) == ("o2", ["C", "D"])


# -- updates ----------------------------------------------------------------------------------------
def test_older_update_is_an_order_update_error_and_the_order_kept() -> None:
    ex = OrderExecutor(MAP)
    accept(ex, order("o1", 3, "ABC"))
    nodes = list(ex.nodes)
    assert not ex.receive_order(order("o1", 2, "CD", first_seq=4), *at("A"), T0)
    error = only_error(ex)
    assert error.error_type == "orderUpdateError"
    assert refs(error) == {"orderId": "o1", "orderUpdateId": "2"}
    assert (ex.order_update_id, ex.nodes) == (3, nodes)


def test_same_update_id_is_ignored() -> None:
    ex = OrderExecutor(MAP)
    accept(ex, order("o1", 1, "ABC"))
    nodes, edges, events = list(ex.nodes), list(ex.edges), ex.events
    assert ex.receive_order(order("o1", 1, "CDE", first_seq=4), *at("A"), T0) is True
    assert (ex.nodes, ex.edges, ex.events, ex.order_errors) == (nodes, edges, events, [])


def test_update_stitching_on_the_decision_point_extends_the_order() -> None:
    ex = OrderExecutor(MAP)
    first = order("o1", 0, "ABCDE", released=3)  # base A B C, horizon D E
    accept(ex, first)
    assert ex.route_to_next_stop() == first.nodes[1:3]
    drop = pick("drop-E", action_type=actions.DROP)
    update = order("o1", 1, "CDE", first_seq=4, node_actions={"E": [drop], "C": [pick("ignored-C")]})
    accept(ex, update)
    assert ex.order_update_id == 1 and ex.order_errors == []
    assert [(n.node_id, n.sequence_id, n.released) for n in ex.nodes] == [
        ("B", 2, True), ("C", 4, True), ("D", 6, True), ("E", 8, True)]
    assert ex.nodes[1] is first.nodes[2]  # the stitching node keeps its content from the first order
    assert [(e.edge_id, e.sequence_id, e.released) for e in ex.edges] == [
        ("AB", 1, True), ("BC", 3, True), ("CD", 5, True), ("DE", 7, True)]
    assert ex.edges[2] is update.edges[0]  # the horizon edge was replaced by the released one
    assert ex.action_states["drop-E"].action_status == ActionStatus.WAITING
    assert "ignored-C" not in ex.action_states
    assert ex.route_to_next_stop() == ex.nodes  # up to E, the last released node with the drop


def test_update_not_on_the_decision_point_is_rejected() -> None:
    ex = OrderExecutor(MAP)
    accept(ex, order("o1", 0, "ABCDE", released=3))
    nodes = list(ex.nodes)
    for bad in (order("o1", 1, "BCD", first_seq=2), order("o1", 1, "CDE", first_seq=6),
                order("o1", 1, "DE", first_seq=6)):
        assert not ex.receive_order(bad, *at("A"), T0)
        error = only_error(ex)
        assert error.error_type == "orderUpdateError" and "decision point is C/4" in (error.error_description or "")
        assert refs(error)["nodeId"] == bad.nodes[0].node_id
        assert (ex.order_update_id, ex.nodes) == (0, nodes)


def test_update_after_completion_continues_from_the_last_node() -> None:
    ex = OrderExecutor(MAP)
    accept(ex, order("o1", 0, "ABC"))
    ex.traverse(ex.nodes[0], T0 + 1)
    ex.traverse(ex.nodes[0], T0 + 2)
    assert not ex.active and (ex.last_node_id, ex.last_node_sequence_id) == ("C", 4)
    assert not ex.receive_order(order("o1", 1, "BC", first_seq=2), *at("C"), T0 + 3)
    assert only_error(ex).error_type == "orderUpdateError"
    accept(ex, order("o1", 1, "CDE", first_seq=4), where="C")
    assert [(n.node_id, n.sequence_id) for n in ex.nodes] == [("D", 6), ("E", 8)]
    assert [e.edge_id for e in ex.edges] == ["CD", "DE"]
    assert ex.active and ex.order_errors == []


# -- progress ---------------------------------------------------------------------------------------
def test_traversal_removes_the_node_and_the_edge_to_it_and_starts_its_actions() -> None:
    ex = OrderExecutor(MAP)
    o = order("o1", 0, "ABCD", node_actions={"C": [pick("pick-C", 1.5), pick("note-C", 0.5, BlockingType.NONE)]})
    accept(ex, o)
    with pytest.raises(ValueError, match="not the next node"):
        ex.traverse(o.nodes[2], T0)
    ex.traverse(o.nodes[1], T0 + 10)
    assert (ex.last_node_id, ex.last_node_sequence_id) == ("B", 2)
    assert [n.node_id for n in ex.nodes] == ["C", "D"] and [e.edge_id for e in ex.edges] == ["BC", "CD"]
    assert ex.action_states["pick-C"].action_status == ActionStatus.WAITING and not ex.blocking
    t = 2_000_000
    ex.traverse(o.nodes[2], t)
    assert [e.edge_id for e in ex.edges] == ["CD"]
    assert ex.action_states["pick-C"].action_status == ActionStatus.RUNNING
    assert ex.action_states["note-C"].action_status == ActionStatus.RUNNING
    assert ex.blocking
    ex.step(t + 499_999)
    assert ex.action_states["note-C"].action_status == ActionStatus.RUNNING
    ex.step(t + 500_000)
    assert ex.action_states["note-C"].action_status == ActionStatus.FINISHED
    assert ex.blocking  # the HARD pick still runs
    ex.step(t + 1_499_999)
    assert ex.action_states["pick-C"].action_status == ActionStatus.RUNNING
    ex.step(t + 1_500_000)
    state = ex.action_states["pick-C"]
    assert state.action_status == ActionStatus.FINISHED and state.result_description == "pick done at C"
    assert not ex.blocking and ex.active  # D is still to come


def test_action_on_the_first_node_starts_at_acceptance_with_its_default_duration() -> None:
    ex = OrderExecutor(MAP)
    accept(ex, order("o1", 0, "AB", node_actions={"A": [pick("pick-A")]}), now_us=T0)
    assert ex.action_states["pick-A"].action_status == ActionStatus.RUNNING and ex.blocking
    ex.step(T0 + 1_999_999)
    assert ex.blocking
    ex.step(T0 + 2_000_000)  # pick defaults to 2 s
    assert ex.action_states["pick-A"].action_status == ActionStatus.FINISHED and not ex.blocking


def test_soft_action_blocks_none_does_not() -> None:
    ex = OrderExecutor(MAP)
    accept(ex, order("o1", 0, "AB", node_actions={"A": [pick("soft", 1.0, BlockingType.SOFT)]}))
    assert ex.blocking
    ex2 = OrderExecutor(MAP)
    accept(ex2, order("o1", 0, "AB", node_actions={"A": [pick("none", 1.0, BlockingType.NONE)]}))
    assert not ex2.blocking and ex2.action_states["none"].action_status == ActionStatus.RUNNING


def test_route_to_next_stop_ends_at_blocking_actions_or_the_last_released_node() -> None:
    ex = OrderExecutor(MAP)
    o = order("o1", 0, "ABCDEF", released=5,
              node_actions={"C": [pick("note", 1.0, BlockingType.NONE)], "D": [pick("pick-D", 1.0)]})
    accept(ex, o)
    assert [n.node_id for n in ex.route_to_next_stop()] == ["B", "C", "D"]  # NONE at C does not stop
    for _ in range(3):
        ex.traverse(ex.nodes[0], T0 + 1)
    assert [n.node_id for n in ex.route_to_next_stop()] == ["E"]  # F is horizon
    ex.traverse(ex.nodes[0], T0 + 2)
    assert ex.route_to_next_stop() == [] and ex.next_node() is None  # only the horizon is left
    assert ex.active and [n.node_id for n in ex.nodes] == ["F"]
    assert [(s.node_id, s.released) for s in ex.node_states()] == [("F", False)]
    assert [(s.edge_id, s.released) for s in ex.edge_states()] == [("EF", False)]


# -- cancel -----------------------------------------------------------------------------------------
def test_cancel_fails_open_actions_and_clears_the_order() -> None:
    ex = OrderExecutor(MAP)
    o = order("o1", 0, "ABCD", node_actions={"A": [pick("done-A", 0.0)], "B": [pick("run-B", 5.0)],
                                             "D": [pick("wait-D", action_type=actions.DROP)]})
    accept(ex, o)
    ex.step(T0)
    ex.traverse(ex.nodes[0], T0 + 1)
    assert ex.blocking
    assert ex.cancel("cancel-1", T0 + 2) is None
    states = {k: s.action_status for k, s in ex.action_states.items()}
    assert states == {"done-A": ActionStatus.FINISHED, "run-B": ActionStatus.FAILED, "wait-D": ActionStatus.FAILED}
    assert ex.action_states["run-B"].result_description == "cancelled by cancelOrder"
    assert (ex.nodes, ex.edges, ex.active, ex.blocking) == ([], [], False, False)
    assert ex.order_id == "o1" and ex.last_node_id == "B"
    ex.step(T0 + 10_000_000)  # nothing left to finish
    assert ex.action_states["run-B"].action_status == ActionStatus.FAILED


def test_cancel_without_an_order_is_a_no_order_to_cancel_warning() -> None:
    ex = OrderExecutor(MAP)
    warning = ex.cancel("cancel-7", T0)
    assert warning is not None
    assert (warning.error_type, warning.error_level) == ("noOrderToCancel", ErrorLevel.WARNING)
    assert refs(warning) == {"actionId": "cancel-7"}
    accept(ex, order("o1", 0, "AB"))
    ex.traverse(ex.nodes[0], T0)
    warning = ex.cancel("cancel-8", T0)  # done: nothing to cancel either
    assert warning is not None and refs(warning) == {"actionId": "cancel-8"}


# -- errors -----------------------------------------------------------------------------------------
def test_rejection_warnings_are_cleared_by_the_next_accepted_order() -> None:
    ex = OrderExecutor(MAP)
    assert not ex.receive_order(order("o1", 0, "CD"), *at("A"), T0)
    assert ex.order_errors and all(e.error_level == ErrorLevel.WARNING for e in ex.order_errors)
    ex.reject_malformed(["nodes: is a required property", "x" * 600])
    error = only_error(ex)
    assert error.error_type == "validationError" and refs(error) == {"topic": "order"}
    assert len(error.error_description or "") == 500
    accept(ex, order("o2", 0, "AB"))
    assert ex.order_errors == []
    ex.receive_order(order("o2", 0, "AB"), *at("A"), T0)  # a resend: ignored, nothing to report
    assert not ex.receive_order(order("o2", 1, "CD", first_seq=4), *at("A"), T0)
    accept(ex, order("o2", 2, "BC", first_seq=2))
    assert ex.order_errors == []


def test_reset_position_sets_the_last_node() -> None:
    ex = OrderExecutor(MAP, last_node_id="A")
    ex.reset_position("C")
    assert (ex.last_node_id, ex.last_node_sequence_id) == ("C", 0)
    accept(ex, order("o1", 0, "CD"), where="C")


# -- deviation --------------------------------------------------------------------------------------
def _at(x: float, y: float, theta: float | None = None, dev_xy: float | None = None,
        dev_theta: float | None = None) -> Node:
    return Node("N", 0, True, [], node_position=NodePosition(x, y, MAP, theta=theta, allowed_deviation_xy=dev_xy,
                                                              allowed_deviation_theta=dev_theta))


def test_within_deviation_defaults() -> None:
    n = _at(2.0, 3.0)
    assert within_deviation(n, 2.0 + DEFAULT_DEVIATION_XY_M - 1e-9, 3.0, 1.0)  # no theta: any heading
    assert not within_deviation(n, 2.0 + DEFAULT_DEVIATION_XY_M + 1e-6, 3.0, 0.0)
    t = _at(2.0, 3.0, theta=0.5)
    assert within_deviation(t, 2.0, 3.0, 0.5 + DEFAULT_DEVIATION_THETA_RAD - 1e-9)
    assert not within_deviation(t, 2.0, 3.0, 0.5 + DEFAULT_DEVIATION_THETA_RAD + 1e-6)
    assert not within_deviation(Node("N", 0, True, []), 0.0, 0.0, 0.0)  # no position


def test_within_deviation_honours_the_node_ranges() -> None:
    wide = _at(0.0, 0.0, dev_xy=0.5)
    assert within_deviation(wide, 0.3, 0.39, 0.0) and not within_deviation(wide, 0.3, 0.41, 0.0)
    tight = _at(0.0, 0.0, dev_xy=0.01)
    assert within_deviation(tight, 0.007, 0.007, 0.0) and not within_deviation(tight, 0.02, 0.0, 0.0)
    heading = _at(0.0, 0.0, theta=math.pi, dev_theta=0.05)
    assert within_deviation(heading, 0.0, 0.0, -math.pi + 0.04)  # across the ±π wrap
    assert not within_deviation(heading, 0.0, 0.0, math.pi - 0.06)
    assert within_deviation(_at(0.0, 0.0, theta=0.0, dev_theta=1.0), 0.0, 0.0, -0.9)


def test_zero_deviation_means_the_vehicles_normal_tolerance() -> None:
    # order.schema: "If = 0: no deviation is allowed (no deviation means within the normal tolerance of
    # the AGV manufacturer)". A pose a millimetre off the node must still count as on it.
    n = _at(1.0, 1.0, dev_xy=0.0)
    assert within_deviation(n, 1.001, 1.0, 0.0)
    assert not within_deviation(n, 1.0 + DEFAULT_DEVIATION_XY_M + 0.01, 1.0, 0.0)
    ex = OrderExecutor(MAP)
    assert ex.receive_order(order("o1", 0, "AB", A={"position": NodePosition(0.0, 0.0, MAP, allowed_deviation_xy=0.0)}),
                            0.002, -0.001, 0.0, T0)


# -- pick and drop on a load-handling device ------------------------------------------------------------
class FakeLoadDevice:
    """A LoadDevice whose outcomes the test decides."""

    def __init__(self) -> None:
        self.begun: list[tuple[str, str, str, int]] = []
        self.pending: list[ActionOutcome] = []
        self.steps = 0
        self.cancelled = 0

    def begin(self, action_id: str, action_type: str, node_id: str, now_us: int) -> None:
        self.begun.append((action_id, action_type, node_id, now_us))

    def step(self, now_us: int) -> list[ActionOutcome]:
        self.steps += 1
        out, self.pending = self.pending, []
        return out

    def cancel(self) -> None:
        self.cancelled += 1


def test_pick_and_drop_go_to_the_load_device_and_end_as_it_reports() -> None:
    device = FakeLoadDevice()
    ex = OrderExecutor(MAP, load_device=device)
    o = order("o1", 0, "ABC",
              node_actions={"B": [pick("pick-B", 1.0)], "C": [pick("drop-C", action_type=actions.DROP)]})
    accept(ex, o)
    ex.traverse(o.nodes[1], T0 + 5)
    assert device.begun == [("pick-B", actions.PICK, "B", T0 + 5)]
    ex.step(T0 + 60_000_000)  # far past its duration: the device decides, not the clock
    assert ex.action_states["pick-B"].action_status == ActionStatus.RUNNING and ex.blocking
    events = ex.events
    device.pending = [ActionOutcome("pick-B", True, "picked 40.0 kg at B")]
    ex.step(T0 + 60_050_000)
    state = ex.action_states["pick-B"]
    assert (state.action_status, state.result_description) == (ActionStatus.FINISHED, "picked 40.0 kg at B")
    assert not ex.blocking and ex.events == events + 1
    ex.traverse(o.nodes[2], T0 + 70_000_000)
    assert device.begun[-1] == ("drop-C", actions.DROP, "C", T0 + 70_000_000)
    device.pending = [ActionOutcome("drop-C", False, "drop at C: lift fault overload")]
    ex.step(T0 + 70_050_000)
    state = ex.action_states["drop-C"]
    assert (state.action_status, state.result_description) == (ActionStatus.FAILED, "drop at C: lift fault overload")
    assert not ex.active


def test_the_executor_steps_the_device_every_cycle_and_cancel_cancels_it() -> None:
    device = FakeLoadDevice()
    ex = OrderExecutor(MAP, load_device=device)
    accept(ex, order("o1", 0, "AB", node_actions={"A": [pick("pick-A")]}))
    ex.step(T0)
    ex.step(T0 + 50_000)
    assert device.steps == 2
    assert ex.cancel("c1", T0 + 60_000) is None
    assert device.cancelled == 1
    assert ex.action_states["pick-A"].action_status == ActionStatus.FAILED
    device.pending = [ActionOutcome("pick-A", True, "too late")]  # a stale report after the cancel changes nothing
    ex.step(T0 + 100_000)
    assert ex.action_states["pick-A"].action_status == ActionStatus.FAILED


def test_without_a_load_device_pick_and_drop_keep_their_duration() -> None:
    ex = OrderExecutor(MAP)
    both = [pick("pick-A", 0.5), pick("drop-A", 0.5, action_type=actions.DROP)]
    accept(ex, order("o1", 0, "AB", node_actions={"A": both}))
    ex.step(T0 + 500_000)
    assert [ex.action_states[a].result_description for a in ("pick-A", "drop-A")] == ["pick done at A",
                                                                                       "drop done at A"]


def test_orders_and_updates_are_counted_apart_and_a_validation_warning_outlives_updates() -> None:
    ex = OrderExecutor(MAP)
    accept(ex, order("o1", 0, "ABCDE", released=3))
    ex.reject_malformed(["nodes: not a list"])  # a malformed message on the order topic (§6.6.4.1)
    accept(ex, order("o1", 1, "CDE", first_seq=4))
    assert (ex.orders_started, ex.updates_accepted) == (1, 1)
    # Held until a new order is accepted, not dropped by an update of the running one.
    assert [e.error_type for e in ex.order_errors] == ["validationError"]
    assert ex.receive_order(order("o1", 1, "CDE", first_seq=4), *at("A"), T0)  # a resend: counted nowhere
    assert (ex.orders_started, ex.updates_accepted) == (1, 1)
    # A refused update is reported in its place (orderUpdateError, referencing the update).
    assert not ex.receive_order(order("o1", 2, "DE", first_seq=6), *at("A"), T0)
    assert [e.error_type for e in ex.order_errors] == ["orderUpdateError"]
    ex.cancel("c1", T0)
    accept(ex, order("o2", 0, "AB"))
    assert (ex.orders_started, ex.updates_accepted, ex.order_errors) == (2, 1, [])
