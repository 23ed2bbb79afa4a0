"""An independent check of timed paths: where every vehicle is at every tick and half tick.

It does not use the reservation table's interval logic: it samples positions (a node, or a lane with a
direction) at t and t + 0.5 for every tick t and reports two vehicles on one node (vertex conflict) or
on one lane (edge conflict; a swap when their directions are opposite). Half ticks catch two vehicles
that exchange nodes over a one-tick lane, which the ticks alone would not see.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from fleet_manager.planning.lane_graph import lane_key
from fleet_manager.planning.reservations import TimedPath


@dataclass(frozen=True)
class Conflict:
    kind: str  # "vertex", "swap" or "follow" (same lane, same direction)
    time: float  # ticks
    where: str
    vehicles: tuple[str, str]


def position_at(path: TimedPath, time: float) -> tuple[str, str | None]:
    """(node, None) standing on a node, (from, to) on a lane; before its first step a vehicle is at it."""
    steps = path.steps
    if time <= steps[0].arrive:
        return (steps[0].node, None)
    for i, s in enumerate(steps):
        if s.arrive <= time <= s.depart:
            return (s.node, None)
        if i + 1 < len(steps) and s.depart < time < steps[i + 1].arrive:
            return (s.node, steps[i + 1].node)
    return (steps[-1].node, None)


def find_conflicts(paths: Iterable[TimedPath], until_tick: int | None = None) -> list[Conflict]:
    """Every conflict among `paths` up to `until_tick` (default: one tick past the last arrival)."""
    paths = list(paths)
    horizon = until_tick if until_tick is not None else max((p.arrival for p in paths), default=0) + 1
    last_half = 2 * horizon + 1  # half-tick samples 0 .. 2 * horizon + 1
    conflicts: list[Conflict] = []
    on_node: dict[tuple[int, str], str] = {}
    on_lane: dict[tuple[int, tuple[str, str]], tuple[str, str]] = {}
    for p in paths:
        for s in p.steps:
            first = 0 if s is p.steps[0] else 2 * s.arrive
            for half in range(first, min(2 * s.depart, last_half) + 1):
                other = on_node.setdefault((half, s.node), p.vehicle)
                if other != p.vehicle:
                    conflicts.append(Conflict("vertex", half / 2, s.node, (other, p.vehicle)))
        for a, b, dep, arr in p.traversals():
            key = lane_key(a, b)
            for half in range(2 * dep + 1, min(2 * arr - 1, last_half) + 1):
                held = on_lane.setdefault((half, key), (p.vehicle, a))
                if held[0] != p.vehicle:
                    kind = "follow" if held[1] == a else "swap"
                    conflicts.append(Conflict(kind, half / 2, f"{key[0]}-{key[1]}", (held[0], p.vehicle)))
    return sorted(conflicts, key=lambda c: (c.time, c.where, c.vehicles))
