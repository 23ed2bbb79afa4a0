"""check_order: the order rules of VDA 5050 2.1 §6.6 that the JSON schema does not express."""

from __future__ import annotations

from interfaces.vda5050 import Action, BlockingType, Edge, Node, Order, Topic, check_order, decode, encode


def test_valid_three_node_order_has_no_reasons(three_node_order: Order) -> None:
    assert check_order(three_node_order) == []


def test_fully_populated_order_has_no_reasons(full_order: Order) -> None:
    assert check_order(full_order) == []
    assert check_order(decode(Topic.ORDER, encode(full_order))) == []


def test_single_node_order_is_valid(three_node_order: Order) -> None:
    three_node_order.nodes = three_node_order.nodes[:1]
    three_node_order.edges = []
    assert check_order(three_node_order) == []


def test_order_without_horizon_is_valid(three_node_order: Order) -> None:
    three_node_order.nodes[2].released = True
    three_node_order.edges[1].released = True
    assert check_order(three_node_order) == []


def test_order_update_starts_at_the_stitching_nodes_sequence_id(three_node_order: Order) -> None:
    for i, node in enumerate(three_node_order.nodes):
        node.sequence_id = 8 + 2 * i
    for i, edge in enumerate(three_node_order.edges):
        edge.sequence_id = 9 + 2 * i
    assert check_order(three_node_order) == []


def test_no_nodes() -> None:
    order = Order(0, "2026-01-01T00:00:00Z", "2.1.0", "m", "s", "o", 0, [], [])
    assert check_order(order) == ["nodes: an order needs at least one node"]


def test_edge_not_connecting_its_nodes(three_node_order: Order) -> None:
    three_node_order.edges[0].end_node_id = "C"
    three_node_order.edges[1].start_node_id = "X"
    assert check_order(three_node_order) == [
        "edges[0].endNodeId: 'C', expected 'B' (nodes[1].nodeId)",
        "edges[1].startNodeId: 'X', expected 'B' (nodes[1].nodeId)",
    ]


def test_wrong_node_sequence_id(three_node_order: Order) -> None:
    three_node_order.nodes[1].sequence_id = 6
    assert check_order(three_node_order) == ["nodes[1].sequenceId: 6, expected 2 (nodes[0] + 2)"]


def test_odd_node_sequence_ids(three_node_order: Order) -> None:
    for node in three_node_order.nodes:
        node.sequence_id += 1
    for edge in three_node_order.edges:
        edge.sequence_id += 1
    assert check_order(three_node_order) == [
        "nodes[0].sequenceId: 1 is odd; nodes take even sequenceIds",
        "edges[0].sequenceId: 2 is even; edges take odd sequenceIds",
        "edges[1].sequenceId: 4 is even; edges take odd sequenceIds",
    ]


def test_edge_sequence_id_not_between_its_nodes(three_node_order: Order) -> None:
    three_node_order.edges[0].sequence_id = 3
    three_node_order.edges[1].sequence_id = 1
    assert check_order(three_node_order) == [
        "edges[0].sequenceId: 3, expected 1 (between nodes[0] and nodes[1])",
        "edges[1].sequenceId: 1, expected 3 (between nodes[1] and nodes[2])",
    ]


def test_even_edge_sequence_id(three_node_order: Order) -> None:
    three_node_order.edges[1].sequence_id = 2
    assert check_order(three_node_order) == ["edges[1].sequenceId: 2 is even; edges take odd sequenceIds"]


def test_released_after_unreleased(three_node_order: Order) -> None:
    three_node_order.nodes[2].released = True  # A e1 B are released, e2 is not, C is again
    assert check_order(three_node_order) == [
        "nodes[2].released: released after the unreleased edges[1]; the base must precede the horizon"
    ]


def test_released_edge_after_unreleased_node(three_node_order: Order) -> None:
    three_node_order.nodes[1].released = False
    three_node_order.edges[1].released = True
    three_node_order.nodes[2].released = True
    assert check_order(three_node_order) == [
        "edges[1].released: released after the unreleased nodes[1]; the base must precede the horizon"
    ]


def test_base_ending_on_an_edge(three_node_order: Order) -> None:
    three_node_order.edges[1].released = True  # e2 released, its end node C is not
    assert check_order(three_node_order) == [
        "edges[1].released: the base ends on this edge; it must end on a node "
        "(an edge is released only with both its nodes)"
    ]


def test_edge_released_with_an_unreleased_end_node(three_node_order: Order) -> None:
    three_node_order.nodes[1].released = False  # e1 released but B is not
    assert check_order(three_node_order) == [
        "edges[0].released: the base ends on this edge; it must end on a node "
        "(an edge is released only with both its nodes)"
    ]


def test_duplicate_action_ids_across_nodes_and_edges(three_node_order: Order) -> None:
    three_node_order.nodes[1].actions[0].action_id = "a1"
    three_node_order.edges[0].actions.append(Action("beep", "a1", BlockingType.NONE))
    assert check_order(three_node_order) == [
        "edges[0].actions[1].actionId: 'a1' is already used by nodes[0].actions[0]; "
        "actionIds are unique within an order",
        "nodes[1].actions[0].actionId: 'a1' is already used by nodes[0].actions[0]; "
        "actionIds are unique within an order",
    ]


def test_duplicate_action_id_within_one_node(three_node_order: Order) -> None:
    three_node_order.nodes[0].actions.append(Action("drop", "a1", BlockingType.HARD))
    assert check_order(three_node_order) == [
        "nodes[0].actions[1].actionId: 'a1' is already used by nodes[0].actions[0]; "
        "actionIds are unique within an order"
    ]


def test_too_few_edges(three_node_order: Order) -> None:
    three_node_order.edges.pop()
    assert check_order(three_node_order) == ["edges: 3 nodes need 2 edges, got 1"]


def test_too_many_edges(three_node_order: Order) -> None:
    three_node_order.edges.append(Edge("e3", 5, False, "C", "D", []))
    assert check_order(three_node_order) == ["edges: 3 nodes need 2 edges, got 3"]


def test_invalid_blocking_type(three_node_order: Order) -> None:
    three_node_order.edges[0].actions[0].blocking_type = "LOUD"
    assert check_order(three_node_order) == [
        "edges[0].actions[0].blockingType: 'LOUD' is not one of NONE, SOFT, HARD"
    ]


def test_several_violations_are_all_reported(three_node_order: Order) -> None:
    three_node_order.nodes.append(Node("D", 6, False, [Action("pick", "a2", BlockingType.HARD)]))
    three_node_order.edges[1].end_node_id = "D"
    reasons = check_order(three_node_order)
    assert reasons == [
        "edges: 4 nodes need 3 edges, got 2",
        "edges[1].endNodeId: 'D', expected 'C' (nodes[2].nodeId)",
        "nodes[3].actions[0].actionId: 'a2' is already used by nodes[1].actions[0]; "
        "actionIds are unique within an order",
    ]
