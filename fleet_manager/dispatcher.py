"""Which idle vehicle gets a task. Dispatchers are chosen by name in the fleet configuration."""

from __future__ import annotations

from typing import Protocol

from fleet_manager.graph import RoadGraph
from fleet_manager.task_store import TaskRecord
from fleet_manager.vehicle_tracker import VehicleView


class Dispatcher(Protocol):
    def choose(self, task: TaskRecord, idle: list[VehicleView], graph: RoadGraph) -> VehicleView | None: ...


class NearestIdleDispatcher:
    """The idle vehicle with the shortest route (unblocked graph) to the task's pick node; ties by serial."""

    def choose(self, task: TaskRecord, idle: list[VehicleView], graph: RoadGraph) -> VehicleView | None:
        best: tuple[float, str] | None = None
        chosen: VehicleView | None = None
        for vehicle in idle:
            start = vehicle.last_node_id
            if start is None or not graph.has_node(start):
                continue
            path = graph.shortest_path(start, task.from_node)
            if path is None:
                continue
            key = (graph.path_length_m(path), vehicle.serial_number)
            if best is None or key < best:
                best, chosen = key, vehicle
        return chosen


DISPATCHERS: dict[str, type[Dispatcher]] = {"nearest_idle": NearestIdleDispatcher}
