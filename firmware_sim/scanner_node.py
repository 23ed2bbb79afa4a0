"""Firmware of the safety laser scanner: a planar fan of beams cast into the plant, one scan per period
sent as a burst of multiplexed SCANNER_SCAN frames (header, then four ranges per frame; sensors.dbc).

The scanner origin (the mount point of the vehicle file) lies inside the chassis box. Bullet happens to
ignore a convex shape that a ray starts inside, but a mesh chassis or a ray starting on the surface
would be hit at once; so that the scan does not rest on that detail, each beam starts where it leaves
the chassis footprint, computed from the box half extents in the body frame (plus a 1 mm clearance),
and that stretch is added back: a reported range is measured from the scanner origin, as on the real
part. The chassis is taken as level (the plant has no pitch or roll to speak of), so the fan stays
horizontal at `mount_height_m`. One `rayTestBatch` call per scan (`Plant.cast_rays`).

Faults a bench injects:
- `blind()`: the window is covered. A safety scanner's window monitor notices: the scan says
  "contaminated" and "fault" (its safety outputs go off) and every range reads 0 (an echo at the
  window), so a reader that ignores the status still sees an obstacle on every beam: fail-safe.
- `stick()`: the measurement pipeline freezes while the interface keeps talking. By default the last
  scan's frames are sent again byte for byte (a frozen scan number: onboard counts them as stale);
  `stick(freeze_counter=False)` is the nastier variant where the number still advances over the
  frozen ranges, which only a data check (onboard's `frozen` count) can catch.
- `restore()` clears both. `silenced` stops all frames (a dead node), as on the other sensors.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from firmware_sim.device_bus import DeviceBus
from firmware_sim.plant import AgvBody
from interfaces.can import layout
from interfaces.can.layout import (
    SCAN_MAX_BEAMS,
    SCAN_RANGES_PER_FRAME,
    SCAN_RAW_NO_RETURN,
    SCAN_RAW_TOO_NEAR,
    SCAN_STATUS_CONTAMINATED,
    SCAN_STATUS_FAULT,
)
from interfaces.vehicle import ScannerSpec

_CHASSIS_CLEARANCE_M = 0.001


def chassis_exit_distances_m(spec: ScannerSpec, half_length_m: float, half_width_m: float) -> np.ndarray:
    """Per beam, the distance from the scanner origin to where the beam leaves the chassis footprint
    (0 for a scanner on a bracket outside it, whose beams back across the chassis then see it)."""
    angles = np.asarray(spec.beam_angles_rad())
    dx, dy = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore"):
        # distance along the beam to the box side it points at, per axis; a beam parallel to an axis
        # never reaches that axis' sides
        tx = np.where(dx != 0.0, (half_length_m - np.sign(dx) * spec.mount_x_m) / np.abs(dx), np.inf)
        ty = np.where(dy != 0.0, (half_width_m - np.sign(dy) * spec.mount_y_m) / np.abs(dy), np.inf)
    inside = abs(spec.mount_x_m) < half_length_m and abs(spec.mount_y_m) < half_width_m
    exit_m: np.ndarray = np.minimum(tx, ty) if inside else np.zeros_like(angles)
    return exit_m


class ScannerNode:
    def __init__(self, body: AgvBody, spec: ScannerSpec, rng: np.random.Generator, range_noise_m: float | None = None,
                 boot_delay_us: int = 20_000) -> None:
        self._message: Any = layout.sensor_database().get_message_by_name(layout.SCANNER_FRAME)
        self._range_step_m: float = self._message.get_signal_by_name("range_0").scale
        max_range_m = (SCAN_RAW_NO_RETURN - 1) * self._range_step_m
        if spec.beam_count > SCAN_MAX_BEAMS:
            raise ValueError(f"SCANNER_SCAN carries at most {SCAN_MAX_BEAMS} beams, the scanner has {spec.beam_count}")
        if spec.range_max_m > max_range_m:
            raise ValueError(f"SCANNER_SCAN carries ranges up to {max_range_m:.3f} m, range_max_m is "
                             f"{spec.range_max_m}")
        self.name = "scanner"
        self.spec = spec
        self.period_us = round(1e6 / spec.rate_hz)
        self.range_noise_m = spec.range_noise_m if range_noise_m is None else range_noise_m  # a scenario may override
        self._body = body
        self._rng = rng
        self._next_us = boot_delay_us
        self._bus: DeviceBus | None = None
        c = body.spec.chassis
        angles = np.asarray(spec.beam_angles_rad())
        directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        mount = np.array([spec.mount_x_m, spec.mount_y_m])
        # where each ray starts, as a distance from the origin along the beam
        self._start_m = chassis_exit_distances_m(spec, c.length_m / 2, c.width_m / 2) + _CHASSIS_CLEARANCE_M
        self._starts_body = mount + directions * self._start_m[:, None]
        self._ends_body = mount + directions * spec.range_max_m
        self._span_m = spec.range_max_m - self._start_m
        self.scan_number = 0  # the number the next scan carries
        self.scans_sent = 0
        self.last_ranges_m: tuple[float | None, ...] = ()  # the last measured scan (None: no return)
        self.blinded = False
        self.stuck = False
        self._freeze_counter = True
        self._last_frames: list[bytes] = []
        self._last_raw: list[int] = []
        self._last_status = 0
        self.silenced = False

    # -- faults -------------------------------------------------------------------------------------
    def blind(self) -> None:
        self.blinded = True

    def stick(self, freeze_counter: bool = True) -> None:
        self.stuck = True
        self._freeze_counter = freeze_counter

    def restore(self) -> None:
        self.blinded = False
        self.stuck = False

    # -- FirmwareNode ---------------------------------------------------------------------------------
    def attach(self, bus: DeviceBus) -> None:
        self._bus = bus

    def tick(self, now_us: int) -> None:
        if now_us < self._next_us:
            return
        self._next_us += self.period_us
        bus = self._bus
        if self.silenced or bus is None:
            return  # a dead node: nothing measured, nothing numbered (as the other sensors' counters)
        if self.stuck and self._last_frames:
            if self._freeze_counter:
                self._send(bus, self._last_frames)
            else:
                self._send(bus, self._encode(self._last_raw, self._last_status))
            return
        if self.blinded:
            self.last_ranges_m = (0.0,) * self.spec.beam_count
            raw = [SCAN_RAW_TOO_NEAR] * self.spec.beam_count
            status = SCAN_STATUS_CONTAMINATED | SCAN_STATUS_FAULT
        else:
            self.last_ranges_m = self.measure()
            step = self._range_step_m
            raw = [SCAN_RAW_NO_RETURN if r is None else round(r / step) for r in self.last_ranges_m]
            status = 0
        self._last_raw, self._last_status = raw, status
        self._last_frames = self._encode(raw, status)
        self._send(bus, self._last_frames)

    # -- measurement ------------------------------------------------------------------------------------
    def measure(self) -> tuple[float | None, ...]:
        """One scan from the chassis' present pose: ranges from the scanner origin with noise, None
        where nothing is within range_max_m."""
        spec = self.spec
        x, y, yaw = self._body.pose()
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, s], [-s, c]])  # row vectors times this = rotated by yaw
        z = np.full((spec.beam_count, 1), spec.mount_height_m)
        origin = np.array([x, y])
        starts = np.hstack([self._starts_body @ rot + origin, z])
        ends = np.hstack([self._ends_body @ rot + origin, z])
        hits = self._body.plant.cast_rays(starts.tolist(), ends.tolist())
        noise = self._rng.standard_normal(spec.beam_count) * self.range_noise_m  # drawn for every beam: stable stream
        ranges: list[float | None] = []
        for (body_id, fraction), start_m, span_m, e in zip(hits, self._start_m, self._span_m, noise, strict=True):
            if body_id < 0:
                ranges.append(None)
                continue
            r = float(start_m + fraction * span_m + e)
            ranges.append(0.0 if r < spec.range_min_m else min(r, spec.range_max_m))
        return tuple(ranges)

    # -- frames -------------------------------------------------------------------------------------------
    def _encode(self, raw: list[int], status: int) -> list[bytes]:
        number = self.scan_number
        self.scan_number = (number + 1) & 0xFFFF
        tag = number & 0x0F
        encode = self._message.encode  # raw codes, in range by construction: no strict check (half the cost)
        frames = [encode({"frame_index": 0, "scan_tag": tag, "scan_number": number, "status": status,
                          "beam_count": len(raw)}, scaling=False, strict=False)]
        for i in range(0, len(raw), SCAN_RANGES_PER_FRAME):
            chunk = raw[i:i + SCAN_RANGES_PER_FRAME]
            chunk += [SCAN_RAW_NO_RETURN] * (SCAN_RANGES_PER_FRAME - len(chunk))
            frames.append(encode({"frame_index": i // SCAN_RANGES_PER_FRAME + 1, "scan_tag": tag, "range_0": chunk[0],
                                  "range_1": chunk[1], "range_2": chunk[2], "range_3": chunk[3]},
                                 scaling=False, strict=False))
        return frames

    def _send(self, bus: DeviceBus, frames: list[bytes]) -> None:
        frame_id = self._message.frame_id
        for data in frames:
            bus.send(frame_id, data)
        self.scans_sent += 1
