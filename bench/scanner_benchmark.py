"""Benchmark of the safety laser scanner and the floor-marker reader firmware.

Measures, on one layout: the wall time of one scan (the `rayTestBatch` call alone, the measurement
with its geometry and noise, and the whole scan with its seven frames encoded and sent) with 1 and
with 10 AGVs in the plant; the onboard cost of assembling one scan from its frames; and the cost of
one marker-reader sample (a sample alone, and with its frame encoded and sent), on a node and between
nodes. Each figure is the best of several repeats of many calls, over rounds that alternate the cases
so that they are measured side by side (these machines are shared and noisy).

    .venv/bin/python bench/scanner_benchmark.py [--layout FILE] [--scans N] [--write]

--write replaces the 'scanner-bench' section of BENCHMARKS.md with the results.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np

from firmware_sim.device_bus import DeviceBus
from firmware_sim.marker_reader_node import MarkerReaderNode
from firmware_sim.plant import AgvBody, Plant
from firmware_sim.scanner_node import ScannerNode
from hil.lockstep_can import LockstepCanChannel
from interfaces.layout import Layout, load_layout
from interfaces.vehicle import load_vehicle
from onboard.sensor_frames import SensorFrames
from tools.benchmarks_md import write_section

ROOT = Path(__file__).resolve().parents[1]
SECTION, HEADING = "scanner-bench", "Scanner and marker reader"  # its part of BENCHMARKS.md
LAYOUTS = (ROOT / "hil" / "layouts" / "warehouse_a.yaml", ROOT / "hil" / "layouts" / "small_warehouse.yaml")
REPEATS = 5
ROUNDS = 3


def best_us_per_call(fn: Callable[[], object], calls: int) -> float:
    """The best of REPEATS means over `calls` calls, in microseconds."""
    best = float("inf")
    for _ in range(REPEATS):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - start) / calls * 1e6)
    return best


class _Rig:
    """A plant with `agvs` AGVs standing on the first graph nodes; a lockstep CAN channel with an onboard
    end to read the frames from, and a sink (a channel with no receiver: what is sent is built and
    dropped, so that timed loops do not pile up frames)."""

    def __init__(self, layout: Layout, agvs: int) -> None:
        spec = load_vehicle()
        self.spec = spec
        self.plant = Plant(layout, 0.002)
        nodes = list(layout.nodes.values())
        if len(nodes) < agvs:
            raise SystemExit(f"{layout.name} has {len(nodes)} nodes, fewer than {agvs} AGVs")
        self.bodies: list[AgvBody] = [self.plant.add_agv(f"agv{i}", spec, n.x_m, n.y_m, n.theta_rad)
                                      for i, n in enumerate(nodes[:agvs])]
        for _ in range(10):
            self.plant.step()  # let the chassis settle on the floor
        self.channel = f"scanner-bench-{time.monotonic_ns()}"
        self.now_us = 0
        LockstepCanChannel.get(self.channel, lambda: self.now_us / 1e6)
        self.onboard = can.Bus(interface="agv_lockstep", channel=self.channel)
        self.device = DeviceBus(can.Bus(interface="agv_lockstep", channel=self.channel))
        LockstepCanChannel.get(self.channel + "-sink", lambda: self.now_us / 1e6)
        self.sink = DeviceBus(can.Bus(interface="agv_lockstep", channel=self.channel + "-sink"))

    def close(self) -> None:
        self.onboard.shutdown()
        self.device.close()
        self.sink.close()
        LockstepCanChannel.remove(self.channel)
        LockstepCanChannel.remove(self.channel + "-sink")
        self.plant.close()


def scanner_costs(layout: Layout, agvs: int, scans: int) -> dict[str, float]:
    rig = _Rig(layout, agvs)
    try:
        body = rig.bodies[0]
        node = ScannerNode(body, rig.spec.scanner, np.random.default_rng(1), boot_delay_us=0)
        node.attach(rig.sink)
        cast = rig.plant.cast_rays
        batch: list[list[list[float]]] = []

        def record(starts_m: list[list[float]], ends_m: list[list[float]]) -> list[tuple[int, float]]:
            batch[:] = [starts_m, ends_m]
            return cast(starts_m, ends_m)

        rig.plant.cast_rays = record  # type: ignore[method-assign]  # once, to get the scan's rays
        node.measure()
        rig.plant.cast_rays = cast  # type: ignore[method-assign]
        ray_us = best_us_per_call(lambda: cast(batch[0], batch[1]), scans)
        measure_us = best_us_per_call(node.measure, scans)

        def one_scan() -> None:
            node.tick(rig.now_us)
            rig.now_us += node.period_us

        scan_us = best_us_per_call(one_scan, scans)
        node.attach(rig.device)
        frames: list[bytes] = []
        node.tick(rig.now_us)
        rig.now_us += node.period_us
        while (m := rig.onboard.recv(0.0)) is not None:
            frames.append(bytes(m.data))
        sensors = SensorFrames()
        frame_id = sensors.scanner.frame_id

        def decode_scan() -> None:
            sensors.scanner.latest_scan = None  # so that the same frames make a new scan, not a stale one
            for data in frames:
                sensors.handle(frame_id, data, 0)

        decode_us = best_us_per_call(decode_scan, scans)
        hits = sum(r is not None for r in node.measure())
        return {"agvs": agvs, "beams": node.spec.beam_count, "returns": hits, "frames_per_scan": len(frames),
                "ray_test_batch_us": ray_us, "measure_us": measure_us, "scan_us": scan_us,
                "onboard_decode_us": decode_us}
    finally:
        rig.close()


def marker_costs(layout: Layout, samples: int) -> dict[str, float]:
    rig = _Rig(layout, 1)
    try:
        body = rig.bodies[0]  # standing on a node: its code is in view
        node = MarkerReaderNode(body, rig.spec.marker_reader, layout.markers, np.random.default_rng(1),
                                boot_delay_us=0)
        node.attach(rig.sink)
        on_node_us = best_us_per_call(node.sample, samples)
        assert node.in_view is not None

        def one_sample() -> None:
            node.tick(rig.now_us)
            rig.now_us += node.period_us

        tick_us = best_us_per_call(one_sample, samples)
        a, b = (layout.nodes[e] for e in (layout.edges[0].node_a, layout.edges[0].node_b))
        between = (a.x_m + b.x_m) / 2, (a.y_m + b.y_m) / 2
        between_us = best_us_per_call(lambda: node.marker_in_view(*between), samples)
        return {"markers": len(layout.markers), "sample_on_node_us": on_node_us, "lookup_between_nodes_us": between_us,
                "sample_and_frame_us": tick_us}
    finally:
        rig.close()


def _best(a: dict[str, float], b: dict[str, float]) -> dict[str, float]:
    """Per timing, the better of two rounds (counts are equal in both)."""
    return {k: min(a[k], b[k]) if k.endswith("_us") else a[k] for k in a}


def markdown(layout: Layout, scanner: list[dict[str, float]], marker: dict[str, float], command: str,
             load: float) -> str:
    one = scanner[0]
    rate_hz = load_vehicle().scanner.rate_hz
    reader_hz = load_vehicle().marker_reader.rate_hz
    lines = [
        f"Command: `{command}`  ",
        f"Machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}; layout "
        f"`{layout.name}` ({layout.floor_size_m[0]:g} x {layout.floor_size_m[1]:g} m, {len(layout.shelves)} shelves, "
        f"{marker['markers']:.0f} floor markers); best of {ROUNDS} rounds x {REPEATS} repeats; load average up to "
        f"{load:.1f} during the run.",
        "",
        f"Laser scanner, {one['beams']:.0f} beams ({one['returns']:.0f} with a return), one scan = "
        f"{one['frames_per_scan']:.0f} frames, µs per scan:",
        "",
        "| AGVs in the plant | rayTestBatch alone | measure (rays, geometry, noise) | whole scan (+ 7 frames encoded, "
        "sent) | onboard assembly of one scan |",
        "| ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in scanner:
        lines.append(f"| {r['agvs']:.0f} | {r['ray_test_batch_us']:.1f} | {r['measure_us']:.1f} | {r['scan_us']:.1f} | "
                     f"{r['onboard_decode_us']:.1f} |")
    lines += [
        "",
        f"At {rate_hz:g} Hz a scan costs {one['scan_us'] * rate_hz / 1000:.2f} ms of wall time per simulated second "
        f"per AGV on the firmware side, {one['onboard_decode_us'] * rate_hz / 1000:.2f} ms onboard.",
        "",
        "Floor-marker reader, µs per sample:",
        "",
        "| case | µs |",
        "| --- | ---: |",
        f"| sample on a node (grid lookup, geometry, noise) | {marker['sample_on_node_us']:.2f} |",
        f"| grid lookup between nodes (nothing in view) | {marker['lookup_between_nodes_us']:.2f} |",
        f"| sample + frame encoded and sent | {marker['sample_and_frame_us']:.2f} |",
        "",
        f"At {reader_hz:g} Hz: {marker['sample_and_frame_us'] * reader_hz / 1000:.2f} ms per simulated second per AGV.",
    ]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = next((p for p in LAYOUTS if p.exists()), LAYOUTS[-1])
    parser.add_argument("--layout", type=Path, default=default)
    parser.add_argument("--scans", type=int, default=2000, help="calls per repeat")
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    args = parser.parse_args()
    layout = load_layout(args.layout)
    scanner: list[dict[str, float]] = []
    marker: dict[str, float] = {}
    load = os.getloadavg()[0]
    for _ in range(ROUNDS):
        rounds = [scanner_costs(layout, n, args.scans) for n in (1, 10)]
        scanner = rounds if not scanner else [_best(a, b) for a, b in zip(scanner, rounds, strict=True)]
        m = marker_costs(layout, args.scans * 5)
        marker = _best(marker, m) if marker else m
    load = max(load, os.getloadavg()[0])
    command = "python bench/scanner_benchmark.py" + (" --write" if args.write else "")
    text = markdown(layout, scanner, marker, command, load)
    print(text)
    (ROOT / "bench" / "results").mkdir(exist_ok=True)
    result: dict[str, Any] = {"layout": str(args.layout.relative_to(ROOT) if args.layout.is_relative_to(ROOT)
                                             else args.layout), "scanner": scanner, "marker_reader": marker}
    (ROOT / "bench" / "results" / "scanner.json").write_text(json.dumps(result, indent=2) + "\n")
    if args.write:
        write_section(SECTION, HEADING, text)
        print(f"updated {ROOT / 'BENCHMARKS.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
