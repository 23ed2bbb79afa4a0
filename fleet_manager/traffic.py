"""Incremental reservations: a vehicle holds the stretch of its route released to it, not the whole route.

Each routed vehicle holds its route from the node it last reported (`index`) to the end of its base
(`held_end`, the decision point): those nodes and the lanes between them. `extend` adds the next nodes,
up to `max_ahead` past the vehicle, as long as no other vehicle holds them; `advance` drops what lies
behind the vehicle. An idle vehicle holds the node it stands on. A node is refused when another vehicle
holds it (node conflict); a lane when another vehicle holds it in either direction (edge swap
conflict). A vehicle marked hazardous also keeps its separation zone: no other vehicle may reserve a
node within the zone of a node it holds, and it may not reserve a node whose zone holds another routed
vehicle (the zones are symmetric, so one test serves both directions).

Holdings are kept per vehicle (not as one node -> holder map), so `overlaps()` is a real check that no
two vehicles ever hold one node: the manager runs it every step and counts what it finds.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass


class ReservationConflictError(RuntimeError):
    """A reservation that would let two vehicles hold the same node or lane."""


@dataclass
class HeldRoute:
    path: list[str]
    lanes: list[str]  # lanes[i] joins path[i] and path[i + 1]
    index: int = 0  # position in path of the node the vehicle last reported
    held_end: int = 0  # last position held: the decision point (end of the base)
    waiting_on: str | None = None  # the vehicle that refused the last extension, if any
    # A vehicle that gave way into a siding (path[yield_at]) goes on only once the vehicles it gave way
    # to no longer need the node after it: else it would take that node straight back.
    yield_at: int | None = None
    yield_to: frozenset[str] = frozenset()

    @property
    def complete(self) -> bool:
        """The whole route is held (nothing left in the horizon)."""
        return self.held_end == len(self.path) - 1


@dataclass(frozen=True)
class Blocker:
    """Why a node or lane cannot be reserved: who holds it, and how."""

    vehicle: str
    reason: str  # "node", "lane" or "separation"


class ReservationTable:
    def __init__(self, zones: Mapping[str, frozenset[str]] | None = None) -> None:
        # node -> nodes within the hazardous separation (itself included); none: no separation known
        self._zones: Mapping[str, frozenset[str]] = zones or {}
        self._routes: dict[str, HeldRoute] = {}
        self._parked: dict[str, str] = {}
        self._hazardous: set[str] = set()

    # -- routes --------------------------------------------------------------------------------------

    def start_route(self, vehicle: str, path: list[str], lanes: list[str], max_ahead: int) -> int:
        """Hold `path[0]` (where the vehicle stands) and as much of the rest as is free, up to
        `max_ahead` nodes; replaces whatever the vehicle held. Returns the decision point's index."""
        if not path:
            raise ValueError(f"vehicle {vehicle}: a route needs at least one node")
        if len(lanes) != len(path) - 1:
            raise ValueError(f"vehicle {vehicle}: {len(path)} node(s) need {len(path) - 1} lane(s), got {len(lanes)}")
        holder = self._node_holder(path[0], vehicle)
        if holder is not None:
            raise ReservationConflictError(f"vehicle {vehicle}: node {path[0]} is held by vehicle {holder}")
        self._drop(vehicle)
        self._routes[vehicle] = HeldRoute(list(path), list(lanes))
        return self.extend(vehicle, max_ahead)

    def resume_route(self, vehicle: str, path: list[str], lanes: list[str], held_end: int) -> None:
        """Hold a route a vehicle already has released up to `held_end` (a restarted manager takes
        over): the base is the vehicle's, whatever else is held."""
        if len(lanes) != len(path) - 1 or not 0 <= held_end < len(path):
            raise ValueError(f"vehicle {vehicle}: inconsistent route {path} / {lanes} / base end {held_end}")
        for node in path[: held_end + 1]:
            holder = self._node_holder(node, vehicle)
            if holder is not None:
                raise ReservationConflictError(f"vehicle {vehicle}: node {node} is held by vehicle {holder}")
        self._drop(vehicle)
        self._routes[vehicle] = HeldRoute(list(path), list(lanes), 0, held_end)

    def extend(self, vehicle: str, max_ahead: int) -> int:
        """Reserve further nodes while they are free, up to `max_ahead` past the vehicle's node.
        Returns the decision point's index; `waiting_on` names whoever refused the next node."""
        route = self._routes[vehicle]
        route.waiting_on = None
        limit = min(route.index + max(1, max_ahead), len(route.path) - 1)
        while route.held_end < limit:
            nxt = route.held_end + 1
            if route.yield_at is not None and route.held_end >= route.yield_at:
                waiting_for = self._yielded_to(route, route.path[nxt])
                if waiting_for is not None:
                    route.waiting_on = waiting_for
                    break
                route.yield_at, route.yield_to = None, frozenset()
            blocker = self.blocker(vehicle, route.path[nxt], route.lanes[route.held_end])
            if blocker is not None:
                route.waiting_on = blocker.vehicle
                break
            route.held_end = nxt
        return route.held_end

    def advance(self, vehicle: str, index: int) -> None:
        """The vehicle reported path[index]: what lies behind it is released (never past the base)."""
        route = self._routes.get(vehicle)
        if route is not None and route.index <= index <= route.held_end:
            route.index = index

    def replace_horizon(self, vehicle: str, tail: list[str], lanes: list[str]) -> None:
        """A new route after the decision point (a re-route): `tail` starts at the decision point."""
        route = self._routes[vehicle]
        if not tail or tail[0] != route.path[route.held_end] or len(lanes) != len(tail) - 1:
            raise ValueError(f"vehicle {vehicle}: a new horizon must start at the decision point "
                             f"{route.path[route.held_end]}")
        route.path = route.path[: route.held_end] + list(tail)
        route.lanes = route.lanes[: route.held_end] + list(lanes)
        route.waiting_on, route.yield_at, route.yield_to = None, None, frozenset()

    def give_way(self, vehicle: str, siding_index: int, to: frozenset[str]) -> None:
        """After a re-route through the siding path[siding_index]: wait there for `to` to pass."""
        route = self._routes[vehicle]
        route.yield_at, route.yield_to = siding_index, frozenset(to)

    def _yielded_to(self, route: HeldRoute, node: str) -> str | None:
        for other in sorted(route.yield_to):
            theirs = self._routes.get(other)
            if theirs is not None and node in theirs.path[theirs.index :]:
                return other
        return None

    def route(self, vehicle: str) -> HeldRoute | None:
        return self._routes.get(vehicle)

    def has_route(self, vehicle: str) -> bool:
        return vehicle in self._routes

    # -- parked vehicles, hazards --------------------------------------------------------------------

    def set_parked(self, vehicle: str, node_id: str) -> None:
        """An idle vehicle holds the node it stands on, and nothing else."""
        if self._parked.get(vehicle) == node_id and vehicle not in self._routes:
            return
        holder = self._node_holder(node_id, vehicle)
        if holder is not None:
            raise ReservationConflictError(f"vehicle {vehicle}: node {node_id} is held by vehicle {holder}")
        self._drop(vehicle)
        self._parked[vehicle] = node_id

    def release_all(self, vehicle: str, keep_node: str | None) -> None:
        """Drop the vehicle's route; with `keep_node` it stays parked there."""
        self._drop(vehicle)
        if keep_node is not None:
            self.set_parked(vehicle, keep_node)

    def forget(self, vehicle: str) -> None:
        """The vehicle holds nothing at all any more."""
        self._drop(vehicle)
        self._hazardous.discard(vehicle)

    def set_hazardous(self, vehicle: str, hazardous: bool) -> None:
        if hazardous:
            self._hazardous.add(vehicle)
        else:
            self._hazardous.discard(vehicle)

    def is_hazardous(self, vehicle: str) -> bool:
        return vehicle in self._hazardous

    def zone(self, node: str) -> frozenset[str]:
        return self._zones.get(node, frozenset({node}))

    # -- queries -------------------------------------------------------------------------------------

    def nodes_of(self, vehicle: str) -> frozenset[str]:
        route = self._routes.get(vehicle)
        if route is not None:
            return frozenset(route.path[route.index : route.held_end + 1])
        parked = self._parked.get(vehicle)
        return frozenset() if parked is None else frozenset({parked})

    def lanes_of(self, vehicle: str) -> frozenset[str]:
        route = self._routes.get(vehicle)
        return frozenset() if route is None else frozenset(route.lanes[route.index : route.held_end])

    def separation_of(self, vehicle: str) -> frozenset[str]:
        """The nodes a hazardous vehicle keeps others off (its held nodes' zones); empty otherwise."""
        if vehicle not in self._hazardous:
            return frozenset()
        return frozenset().union(*(self.zone(n) for n in self.nodes_of(vehicle)))

    def vehicles(self) -> list[str]:
        return sorted(set(self._routes) | set(self._parked))

    def parked_node(self, vehicle: str) -> str | None:
        return self._parked.get(vehicle)

    def holder_of_node(self, node: str) -> str | None:
        return self._node_holder(node, None)

    def holder_of_lane(self, lane: str) -> str | None:
        return next((v for v in self.vehicles() if lane in self.lanes_of(v)), None)

    def blocker(self, vehicle: str, node: str, lane: str | None) -> Blocker | None:
        """Who keeps `vehicle` from reserving `node` (entered over `lane`), or None when it may."""
        hazardous = vehicle in self._hazardous
        zone = self.zone(node)
        for other in self.vehicles():
            if other == vehicle:
                continue
            held = self.nodes_of(other)
            if node in held:
                return Blocker(other, "node")
            if lane is not None and lane in self.lanes_of(other):
                return Blocker(other, "lane")
            # A parked vehicle keeps no separation and is not kept from (decision 53): it stands still.
            routed = other in self._routes
            if routed and (hazardous or other in self._hazardous) and zone & held:
                return Blocker(other, "separation")
        return None

    def blocked_for(self, vehicle: str) -> tuple[frozenset[str], frozenset[str]]:
        """Nodes and lanes held by vehicles other than `vehicle` (hazard zones included)."""
        nodes: set[str] = set()
        lanes: set[str] = set()
        for other in self.vehicles():
            if other != vehicle:
                nodes |= self.nodes_of(other) | self.separation_of(other)
                lanes |= self.lanes_of(other)
        return frozenset(nodes), frozenset(lanes)

    def overlaps(self) -> list[tuple[str, str, str]]:
        """(node or lane, vehicle, vehicle) for every pair of vehicles holding the same thing: always
        empty unless the table has a bug; the manager counts it every step."""
        found: list[tuple[str, str, str]] = []
        vehicles = self.vehicles()
        held = {v: (self.nodes_of(v), self.lanes_of(v)) for v in vehicles}
        for i, a in enumerate(vehicles):
            for b in vehicles[i + 1 :]:
                for item in sorted((held[a][0] & held[b][0]) | (held[a][1] & held[b][1])):
                    found.append((item, a, b))
        return found

    # -- internals -----------------------------------------------------------------------------------

    def _node_holder(self, node: str, excluding: str | None) -> str | None:
        return next((v for v in self.vehicles() if v != excluding and node in self.nodes_of(v)), None)

    def _drop(self, vehicle: str) -> None:
        self._routes.pop(vehicle, None)
        self._parked.pop(vehicle, None)
