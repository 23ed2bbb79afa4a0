"""Firmware of the floor-marker reader: a downward camera that decodes the Kiva-style code under it.

Every sample it looks for the marker nearest the camera axis within `read_radius_m` and sends one
MARKER_READING (sensors.dbc): the code's id, the offset of its centre from the camera in the vehicle
frame and its orientation relative to the vehicle heading, with Gaussian noise. The frame goes out
at every sample, decoded or not (code_valid = 0 with no code in view, as position readers that are
polled say "no position"): a reader that stops talking is then a lost one, not one between nodes.

Markers are bucketed in a grid of `read_radius_m` cells, so a sample looks at nine cells whatever the
size of the floor.

Faults a bench injects: `misread(wrong_id, count)` reports `wrong_id` for the next `count` decoded
codes; `misread_probability` replaces each decoded id by a random other one with that probability;
`restore()` clears both. `silenced` stops all frames (a dead node).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from firmware_sim.device_bus import DeviceBus
from interfaces.can import layout
from interfaces.layout import FloorMarker
from interfaces.vehicle import MarkerReaderSpec


class PoseSource(Protocol):
    def pose(self) -> tuple[float, float, float]:
        """x_m, y_m, yaw_rad of the chassis in the world frame."""
        ...


def wrap_angle_rad(a: float) -> float:
    """Into (-pi, pi]."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


class MarkerReaderNode:
    def __init__(self, body: PoseSource, spec: MarkerReaderSpec, markers: Sequence[FloorMarker],
                 rng: np.random.Generator, boot_delay_us: int = 20_000) -> None:
        self._message: Any = layout.sensor_database().get_message_by_name(layout.MARKER_FRAME)
        offset = self._message.get_signal_by_name("offset_x")
        self._offset_range_m: tuple[float, float] = (offset.minimum, offset.maximum)
        if spec.read_radius_m > offset.maximum:
            raise ValueError(f"MARKER_READING carries offsets up to {offset.maximum} m, "
                             f"read_radius_m is {spec.read_radius_m}")
        self.name = "marker_reader"
        self.spec = spec
        self.period_us = round(1e6 / spec.rate_hz)
        self._body = body
        self._rng = rng
        self._next_us = boot_delay_us
        self._bus: DeviceBus | None = None
        self._cell_m = spec.read_radius_m
        self._grid: dict[tuple[int, int], list[FloorMarker]] = {}
        for m in markers:
            self._grid.setdefault(self._cell(m.x_m, m.y_m), []).append(m)
        self.counter = 0
        self.reads = 0  # codes decoded and sent
        self.in_view: FloorMarker | None = None  # the marker under the camera at the last sample (the truth)
        self.misread_probability = 0.0
        self._misread_id = 0
        self._misreads_left = 0
        self.silenced = False

    def _cell(self, x_m: float, y_m: float) -> tuple[int, int]:
        return math.floor(x_m / self._cell_m), math.floor(y_m / self._cell_m)

    # -- faults -------------------------------------------------------------------------------------
    def misread(self, wrong_id: int, count: int = 1) -> None:
        if not 0 <= wrong_id <= 0xFFFF:
            raise ValueError(f"MARKER_READING carries a 16-bit marker id, not {wrong_id}")
        self._misread_id = wrong_id
        self._misreads_left = count

    def restore(self) -> None:
        self._misreads_left = 0
        self.misread_probability = 0.0

    # -- FirmwareNode ---------------------------------------------------------------------------------
    def attach(self, bus: DeviceBus) -> None:
        self._bus = bus

    def tick(self, now_us: int) -> None:
        if now_us < self._next_us:
            return
        self._next_us += self.period_us
        signals = self.sample()
        if self.silenced or self._bus is None:
            return
        signals["counter"] = self.counter
        self.counter = (self.counter + 1) & 0xFF
        # every field is in its DBC range by construction (offsets clamped, angle wrapped): no strict check
        self._bus.send(self._message.frame_id, self._message.encode(signals, strict=False))

    def marker_in_view(self, x_m: float, y_m: float) -> FloorMarker | None:
        """The marker nearest the camera at (x_m, y_m), world frame, if within the read radius."""
        cx, cy = self._cell(x_m, y_m)
        best: FloorMarker | None = None
        best_d2 = self.spec.read_radius_m**2
        grid = self._grid
        for i in (cx - 1, cx, cx + 1):
            for j in (cy - 1, cy, cy + 1):
                for m in grid.get((i, j), ()):
                    d2 = (m.x_m - x_m) ** 2 + (m.y_m - y_m) ** 2
                    if d2 <= best_d2:
                        best, best_d2 = m, d2
        return best

    def sample(self) -> dict[str, float]:
        spec = self.spec
        x, y, yaw = self._body.pose()
        c, s = math.cos(yaw), math.sin(yaw)
        cam_x = x + c * spec.mount_x_m - s * spec.mount_y_m
        cam_y = y + s * spec.mount_x_m + c * spec.mount_y_m
        marker = self.in_view = self.marker_in_view(cam_x, cam_y)
        if marker is None:
            return {"marker_id": 0, "offset_x": 0.0, "offset_y": 0.0, "code_valid": 0, "angle": 0.0}
        dx, dy = marker.x_m - cam_x, marker.y_m - cam_y
        noise = self._rng.standard_normal(3)
        low, high = self._offset_range_m
        offset_x = min(max(c * dx + s * dy + spec.offset_noise_m * noise[0], low), high)
        offset_y = min(max(-s * dx + c * dy + spec.offset_noise_m * noise[1], low), high)
        angle = wrap_angle_rad(marker.yaw_rad - yaw + spec.angle_noise_rad * noise[2])
        self.reads += 1
        return {"marker_id": self._reported_id(marker.marker_id), "offset_x": offset_x, "offset_y": offset_y,
                "code_valid": 1, "angle": angle}

    def _reported_id(self, true_id: int) -> int:
        if self._misreads_left > 0:
            self._misreads_left -= 1
            return self._misread_id
        if self.misread_probability > 0.0 and self._rng.random() < self.misread_probability:
            return (true_id + int(self._rng.integers(1, 0x10000))) & 0xFFFF  # any id but the true one
        return true_id
