"""The foundation traffic rule: a vehicle's order holds every node and lane of its route.

A holding is released as the vehicle reports the node passed; an idle vehicle holds the node it stands
on; a route may use nothing another vehicle holds. Two vehicles never hold the same node or lane.
"""

from __future__ import annotations

from dataclasses import dataclass


class ReservationConflictError(RuntimeError):
    """A reservation that would let two vehicles hold the same node or lane."""


@dataclass
class _Route:
    path: list[str]
    lanes: list[str]  # lanes[i] joins path[i] and path[i + 1]
    index: int = 0  # position in path of the node the vehicle last reported


class ReservationTable:
    def __init__(self) -> None:
        self._node_holder: dict[str, str] = {}
        self._lane_holder: dict[str, str] = {}
        self._routes: dict[str, _Route] = {}
        self._parked: dict[str, str] = {}

    def reserve_route(self, vehicle: str, path: list[str], lanes: list[str]) -> None:
        """Hold a whole route for `vehicle`, replacing whatever it held before (its parked node included)."""
        if not path:
            raise ValueError(f"vehicle {vehicle}: a route needs at least one node")
        if len(lanes) != len(path) - 1:
            raise ValueError(
                f"vehicle {vehicle}: {len(path)} node(s) need {len(path) - 1} lane(s), got {len(lanes)}"
            )
        self._check_free(vehicle, set(path), set(lanes))
        self._drop(vehicle)
        self._routes[vehicle] = _Route(list(path), list(lanes))
        self._hold(vehicle, path, lanes)

    def release_passed(self, vehicle: str, passed_node_id: str) -> None:
        """Release the route behind the node the vehicle just reported, keeping that node.

        The node is looked up from the last reported position onwards, so a route that visits a node
        twice releases the right stretch; anything the rest of the route still needs stays held.
        """
        route = self._routes.get(vehicle)
        if route is None:
            return
        try:
            at = route.path.index(passed_node_id, route.index)
        except ValueError:
            return  # not on the remaining route (e.g. a stale state): nothing to release
        ahead_nodes = set(route.path[at:])
        ahead_lanes = set(route.lanes[at:])
        for node in route.path[route.index : at]:
            if node not in ahead_nodes and self._node_holder.get(node) == vehicle:
                del self._node_holder[node]
        for lane in route.lanes[route.index : at]:
            if lane not in ahead_lanes and self._lane_holder.get(lane) == vehicle:
                del self._lane_holder[lane]
        route.index = at

    def release_all(self, vehicle: str, keep_node: str | None) -> None:
        """Drop the vehicle's route; with `keep_node` it stays parked there."""
        self._drop(vehicle)
        if keep_node is not None:
            self.set_parked(vehicle, keep_node)

    def set_parked(self, vehicle: str, node_id: str) -> None:
        """An idle vehicle holds the node it stands on, and nothing else."""
        if self._parked.get(vehicle) == node_id and vehicle not in self._routes:
            return
        self._check_free(vehicle, {node_id}, set())
        self._drop(vehicle)
        self._parked[vehicle] = node_id
        self._node_holder[node_id] = vehicle

    def forget(self, vehicle: str) -> None:
        """The vehicle holds nothing at all any more."""
        self._drop(vehicle)

    def blocked_for(self, vehicle: str) -> tuple[frozenset[str], frozenset[str]]:
        """Nodes and lanes held by vehicles other than `vehicle`."""
        nodes = frozenset(n for n, v in self._node_holder.items() if v != vehicle)
        lanes = frozenset(lane for lane, v in self._lane_holder.items() if v != vehicle)
        return nodes, lanes

    def holder_of_node(self, node: str) -> str | None:
        return self._node_holder.get(node)

    def holder_of_lane(self, lane: str) -> str | None:
        return self._lane_holder.get(lane)

    def nodes_of(self, vehicle: str) -> frozenset[str]:
        return frozenset(n for n, v in self._node_holder.items() if v == vehicle)

    def lanes_of(self, vehicle: str) -> frozenset[str]:
        return frozenset(lane for lane, v in self._lane_holder.items() if v == vehicle)

    def parked_node(self, vehicle: str) -> str | None:
        return self._parked.get(vehicle)

    def has_route(self, vehicle: str) -> bool:
        return vehicle in self._routes

    def vehicles(self) -> list[str]:
        return sorted(set(self._node_holder.values()) | set(self._lane_holder.values()))

    def _check_free(self, vehicle: str, nodes: set[str], lanes: set[str]) -> None:
        for node in sorted(nodes):
            holder = self._node_holder.get(node)
            if holder is not None and holder != vehicle:
                raise ReservationConflictError(f"vehicle {vehicle}: node {node} is held by vehicle {holder}")
        for lane in sorted(lanes):
            holder = self._lane_holder.get(lane)
            if holder is not None and holder != vehicle:
                raise ReservationConflictError(f"vehicle {vehicle}: lane {lane} is held by vehicle {holder}")

    def _hold(self, vehicle: str, nodes: list[str], lanes: list[str]) -> None:
        for node in nodes:
            self._node_holder[node] = vehicle
        for lane in lanes:
            self._lane_holder[lane] = vehicle

    def _drop(self, vehicle: str) -> None:
        self._routes.pop(vehicle, None)
        self._parked.pop(vehicle, None)
        self._node_holder = {n: v for n, v in self._node_holder.items() if v != vehicle}
        self._lane_holder = {lane: v for lane, v in self._lane_holder.items() if v != vehicle}
