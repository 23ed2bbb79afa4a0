"""VDA 5050 orders (and the cancelOrder instant action) for a planned transport route.

The builders make the whole route with every node released; `release_slice` cuts from it what one
message carries: a first order (from the vehicle's node) or an order update (from the stitching node,
the last base node the vehicle holds, §6.6.2), with the base released up to the decision point and the
rest of the route as the unreleased horizon.
"""

from __future__ import annotations

import dataclasses

from interfaces.layout import Layout
from interfaces.vda5050 import (
    PROTOCOL_VERSION,
    Action,
    ActionParameter,
    BlockingType,
    Edge,
    InstantActions,
    Node,
    NodePosition,
    Order,
    actions,
)


def pick_action_id(order_id: str) -> str:
    return f"{order_id}-pick"


def drop_action_id(order_id: str) -> str:
    return f"{order_id}-drop"


BATTERY_SWAP = actions.BATTERY_SWAP  # the project's node action (interfaces/vda5050/actions.py)


def swap_action_id(order_id: str) -> str:
    return f"{order_id}-batterySwap"


def _load_action(
    action_type: str, action_id: str, duration_s: float, station_type: str, load_type: str
) -> Action:
    return Action(
        action_type=action_type,
        action_id=action_id,
        blocking_type=BlockingType.HARD.value,  # nothing else happens while the load moves
        action_parameters=[
            ActionParameter("duration", duration_s),
            ActionParameter("stationType", station_type),
            ActionParameter("loadType", load_type),
        ],
    )


def build_order(
    header_id: int,
    timestamp: str,
    manufacturer: str,
    serial_number: str,
    order_id: str,
    order_update_id: int,
    path: list[str],
    layout: Layout,
    *,
    pick_node: str | None,
    drop_node: str,
    max_speed_m_s: float,
    first_sequence_id: int = 0,
    allowed_deviation_xy_m: float = 0.05,
    allowed_deviation_theta_rad: float = 0.1,
    pass_through_deviation_xy_m: float = 0.3,
    pick_duration_s: float = 2.0,
    drop_duration_s: float = 2.0,
    station_type: str = "floor",
    load_type: str = "EPAL",
) -> Order:
    """The whole route released at once: pick on the first visit of `pick_node` (None: the pick is done
    already, e.g. a restarted manager rebuilding the rest of an order), drop at the end.

    The path starts at the node the vehicle stands on; it must end at `drop_node`. Nodes where the
    vehicle stops (actions, the end) carry the node's heading and the tight deviation range; nodes it
    drives through carry no heading (§6.6: the vehicle may plan its orientation itself) and a wider
    range, since a vehicle rounding a corner at speed passes beside the node, not over it.
    """
    if not path:
        raise ValueError(f"order {order_id}: empty path")
    for node_id in path:
        if node_id not in layout.nodes:
            raise ValueError(f"order {order_id}: node {node_id!r} is not in layout {layout.name!r}")
    if path[-1] != drop_node:
        raise ValueError(f"order {order_id}: path ends at {path[-1]!r}, not at the drop node {drop_node!r}")
    stops: dict[int, list[Action]] = {}
    if pick_node is not None:
        if pick_node not in path:
            raise ValueError(f"order {order_id}: pick node {pick_node!r} is not on the path {path}")
        stops[path.index(pick_node)] = [_load_action(actions.PICK, pick_action_id(order_id), pick_duration_s,
                                                     station_type, load_type)]
    stops.setdefault(len(path) - 1, []).append(
        _load_action(actions.DROP, drop_action_id(order_id), drop_duration_s, station_type, load_type))
    return _route_order(header_id, timestamp, manufacturer, serial_number, order_id, order_update_id, path, layout,
                        stops, max_speed_m_s, allowed_deviation_xy_m, allowed_deviation_theta_rad,
                        pass_through_deviation_xy_m, first_sequence_id)


def build_swap_order(
    header_id: int,
    timestamp: str,
    manufacturer: str,
    serial_number: str,
    order_id: str,
    path: list[str],
    layout: Layout,
    *,
    swap_time_s: float,
    max_speed_m_s: float,
    station_index: int | None = None,
    allowed_deviation_xy_m: float = 0.05,
    allowed_deviation_theta_rad: float = 0.1,
    pass_through_deviation_xy_m: float = 0.3,
) -> Order:
    """Drive to the swap station, path[station_index] (default: the path's end), and exchange the pack
    there (`batterySwap`, HARD: the vehicle stands docked), then drive on to the path's end (off the
    dock, so it is clear for the next vehicle). `duration` is the station's swap time, the vehicle's
    expectation."""
    if not path:
        raise ValueError(f"order {order_id}: empty path")
    index = len(path) - 1 if station_index is None else station_index
    if not 0 <= index < len(path):
        raise ValueError(f"order {order_id}: station index {index} outside a path of {len(path)} nodes")
    swap = Action(action_type=BATTERY_SWAP, action_id=swap_action_id(order_id),
                  blocking_type=BlockingType.HARD.value,
                  action_parameters=[ActionParameter("duration", swap_time_s)])
    return _route_order(header_id, timestamp, manufacturer, serial_number, order_id, 0, path, layout,
                        {index: [swap]}, max_speed_m_s, allowed_deviation_xy_m, allowed_deviation_theta_rad,
                        pass_through_deviation_xy_m)


def build_move_order(
    header_id: int,
    timestamp: str,
    manufacturer: str,
    serial_number: str,
    order_id: str,
    path: list[str],
    layout: Layout,
    *,
    max_speed_m_s: float,
    allowed_deviation_xy_m: float = 0.05,
    allowed_deviation_theta_rad: float = 0.1,
    pass_through_deviation_xy_m: float = 0.3,
) -> Order:
    """Drive to the path's end and stop there, no actions: an idle vehicle moved out of the way (decision 56)."""
    if not path:
        raise ValueError(f"order {order_id}: empty path")
    return _route_order(header_id, timestamp, manufacturer, serial_number, order_id, 0, path, layout, {},
                        max_speed_m_s, allowed_deviation_xy_m, allowed_deviation_theta_rad,
                        pass_through_deviation_xy_m)


def _route_order(
    header_id: int,
    timestamp: str,
    manufacturer: str,
    serial_number: str,
    order_id: str,
    order_update_id: int,
    path: list[str],
    layout: Layout,
    stops: dict[int, list[Action]],
    max_speed_m_s: float,
    allowed_deviation_xy_m: float,
    allowed_deviation_theta_rad: float,
    pass_through_deviation_xy_m: float,
    first_sequence_id: int = 0,
) -> Order:
    """The whole route released at once, `stops[i]` the actions at path index i; node i takes
    sequenceId first_sequence_id + 2 i."""
    if first_sequence_id < 0 or first_sequence_id % 2:
        raise ValueError(f"order {order_id}: first sequenceId {first_sequence_id} must be even and >= 0")
    for node_id in path:
        if node_id not in layout.nodes:
            raise ValueError(f"order {order_id}: node {node_id!r} is not in layout {layout.name!r}")
    nodes: list[Node] = []
    for i, node_id in enumerate(path):
        graph_node = layout.nodes[node_id]
        node_actions = stops.get(i, [])
        stop = bool(node_actions) or i == len(path) - 1
        nodes.append(
            Node(
                node_id=node_id,
                sequence_id=first_sequence_id + 2 * i,
                released=True,
                actions=node_actions,
                node_position=NodePosition(
                    x=graph_node.x_m,
                    y=graph_node.y_m,
                    map_id=layout.map_id,
                    theta=graph_node.theta_rad if stop else None,
                    allowed_deviation_xy=allowed_deviation_xy_m if stop else pass_through_deviation_xy_m,
                    allowed_deviation_theta=allowed_deviation_theta_rad if stop else None,
                ),
                node_description=graph_node.description,
            )
        )

    edges: list[Edge] = []
    for i in range(len(path) - 1):
        a, b = path[i], path[i + 1]
        lane = layout.edge_between(a, b)
        if lane is None:
            raise ValueError(f"order {order_id}: no lane between {a!r} and {b!r} in layout {layout.name!r}")
        edges.append(
            Edge(
                edge_id=lane.edge_id,
                sequence_id=first_sequence_id + 2 * i + 1,
                released=True,
                start_node_id=a,
                end_node_id=b,
                actions=[],
                max_speed=max_speed_m_s,
                length=lane.length_m,
            )
        )

    return Order(
        header_id=header_id,
        timestamp=timestamp,
        version=PROTOCOL_VERSION,
        manufacturer=manufacturer,
        serial_number=serial_number,
        order_id=order_id,
        order_update_id=order_update_id,
        nodes=nodes,
        edges=edges,
    )


def release_slice(
    order: Order, first_index: int, base_end: int, order_update_id: int, header_id: int, timestamp: str
) -> Order:
    """What one message of `order` (a whole route, as the builders make it) carries.

    Nodes from `first_index` on: released up to `base_end` (the decision point), the horizon after it
    unreleased; an edge is released when its end node is. `first_index` 0 with update id 0 is the first
    order; an update starts at the previous decision point, the stitching node, whose content the
    vehicle keeps from the first message (§6.6.2), and carries an incremented orderUpdateId.
    """
    if not 0 <= first_index <= base_end < len(order.nodes):
        raise ValueError(f"order {order.order_id}: base {first_index}..{base_end} outside {len(order.nodes)} nodes")
    nodes = [dataclasses.replace(n, released=first_index + i <= base_end)
             for i, n in enumerate(order.nodes[first_index:])]
    edges = [dataclasses.replace(e, released=first_index + i + 1 <= base_end)
             for i, e in enumerate(order.edges[first_index:])]
    return dataclasses.replace(order, header_id=header_id, timestamp=timestamp, order_update_id=order_update_id,
                               nodes=nodes, edges=edges)


def build_instant_action(
    header_id: int, timestamp: str, manufacturer: str, serial_number: str, action_type: str, action_id: str
) -> InstantActions:
    """One instant action without parameters, e.g. an operator's `resume` after an e-stop."""
    return InstantActions(
        header_id=header_id,
        timestamp=timestamp,
        version=PROTOCOL_VERSION,
        manufacturer=manufacturer,
        serial_number=serial_number,
        actions=[Action(action_type, action_id, BlockingType.HARD.value)],
    )


def build_cancel_order(
    header_id: int, timestamp: str, manufacturer: str, serial_number: str, order_id: str
) -> InstantActions:
    """cancelOrder for an order the fleet manager gave up on, so the vehicle does not resume it later."""
    return InstantActions(
        header_id=header_id,
        timestamp=timestamp,
        version=PROTOCOL_VERSION,
        manufacturer=manufacturer,
        serial_number=serial_number,
        actions=[Action(actions.CANCEL_ORDER, f"{order_id}-cancel", BlockingType.HARD.value)],
    )
