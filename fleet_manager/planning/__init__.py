"""Conflict-free multi-vehicle planning in space and time (issue 6), for the daemon to adopt.

Plain node ids and lane lengths (`lane_graph.LaneGraph`, built from a `RoadGraph` or from the
`grid_graph` generator); integer time ticks (`lane_graph.TimeModel`); a space-time reservation table
(`reservations`), Safe Interval Path Planning (`sipp`), prioritised planning over a fleet
(`prioritized`), wait-for-graph deadlock detection and resolution (`deadlock`), and an independent
conflict checker over timed paths (`validate`). Decision 39 in docs/decisions.md has the details.
"""

from fleet_manager.planning.pibt import Move, Pibt, PibtResult, bridges, solve_pibt

__all__ = ["Move", "Pibt", "PibtResult", "bridges", "solve_pibt"]
