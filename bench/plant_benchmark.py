"""Benchmark of the plant step: wall time per physics step for 1, 10 and 50 AGVs, standing still and
driving with constant wheel torques, without and with 5 pedestrians, all measured side by side in one
run (configurations interleaved, so that machine noise hits each alike).

The floor is a 40 x 40 m empty hall built here: AGVs on a 3.5 x 4 m grid facing east, pedestrians
walking between nine pick points on a 15 m grid. The crowd's own share is timed around `Crowd.step`.

    .venv/bin/python bench/plant_benchmark.py [--runs N] [--steps N] [--write]

--write replaces the 'Plant step cost' section of BENCHMARKS.md with the results.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from firmware_sim.pedestrians import Crowd, Vehicle
from firmware_sim.plant import Plant
from interfaces.layout import GraphEdge, GraphNode, Layout
from interfaces.vehicle import load_vehicle
from tools.benchmarks_md import write_section

ROOT = Path(__file__).resolve().parents[1]
SECTION, HEADING = "plant-bench", "Plant step cost"  # its part of BENCHMARKS.md
PHYSICS_DT_S = 0.002  # the physics rate group (500 Hz)
HALL_M = 40.0
AGV_COUNTS = (1, 10, 50)
PEDESTRIANS = 5
DRIVE_TORQUE_NM = 4.0
WARM_UP_STEPS = 100


class TimedCrowd(Crowd):
    """A crowd that adds up the wall time of its own steps."""

    wall_s = 0.0
    calls = 0

    def step(self, dt_s: float, vehicles: Sequence[Vehicle] = ()) -> None:
        start = time.perf_counter()
        super().step(dt_s, vehicles)
        self.wall_s += time.perf_counter() - start
        self.calls += 1


def hall() -> Layout:
    """An empty 40 x 40 m floor with a 3 x 3 grid of pick points 15 m apart, joined as a grid."""
    coords = (5.0, 20.0, 35.0)
    nodes = {f"K{i}{j}": GraphNode(f"K{i}{j}", x, y, 0.0, f"pick {i}{j}")
             for i, x in enumerate(coords) for j, y in enumerate(coords)}
    edges = [GraphEdge(f"K{i}{j}-K{i + 1}{j}", f"K{i}{j}", f"K{i + 1}{j}", 15.0) for i in range(2) for j in range(3)]
    edges += [GraphEdge(f"K{i}{j}-K{i}{j + 1}", f"K{i}{j}", f"K{i}{j + 1}", 15.0) for i in range(3) for j in range(2)]
    return Layout(name="bench hall", map_id="bench_hall", floor_size_m=(HALL_M, HALL_M), wall_thickness_m=0.2,
                  wall_height_m=1.0, shelves=(), nodes=nodes, edges=tuple(edges), source="bench/plant_benchmark.py")


def one_measurement(agvs: int, driving: bool, pedestrians: int, steps: int, seed: int) -> dict[str, float]:
    layout = hall()
    plant = Plant(layout, PHYSICS_DT_S)
    spec = load_vehicle()
    try:
        for k in range(agvs):
            agv = plant.add_agv(f"agv{k + 1}", spec, 2.0 + 3.5 * (k % 10), 4.0 + 4.0 * (k // 10), 0.0)
            if driving:
                for port in agv.wheels:
                    port.brake_engaged = False
                    port.motor_torque_nm = DRIVE_TORQUE_NM
        crowd = TimedCrowd(layout, np.random.default_rng(seed), pedestrians)
        if pedestrians:
            plant.add_pedestrians(crowd)
        for _ in range(WARM_UP_STEPS):
            plant.step()
        crowd.wall_s, crowd.calls = 0.0, 0
        start = time.perf_counter()
        for _ in range(steps):
            plant.step()
        elapsed = time.perf_counter() - start
        return {"us_per_step": elapsed / steps * 1e6, "crowd_us_per_step": crowd.wall_s / steps * 1e6,
                "crowd_us_per_call": crowd.wall_s / max(crowd.calls, 1) * 1e6, "collisions": len(plant.collisions)}
    finally:
        plant.close()


CONFIGS = [(n, driving, peds) for n in AGV_COUNTS for driving in (False, True) for peds in (0, PEDESTRIANS)]


def key(agvs: int, driving: bool, pedestrians: int) -> str:
    return f"{agvs} agv {'driving' if driving else 'standing'} {pedestrians} ped"


def markdown(results: dict[str, list[dict[str, float]]], runs: int, steps: int, command: str) -> str:
    def median(k: str, field: str = "us_per_step") -> float:
        return statistics.median(r[field] for r in results[k])

    lines = [
        f"Command: `{command}`  ",
        f"Machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}; "
        f"{runs} run(s) of {steps} physics steps ({steps * PHYSICS_DT_S:.0f} s simulated) per configuration, "
        "interleaved; medians.",
        "",
        f"Wall time per physics step ({PHYSICS_DT_S * 1000:.0f} ms, 500 Hz), µs, in a {HALL_M:.0f} x {HALL_M:.0f} m "
        f"empty hall; driving: {DRIVE_TORQUE_NM:.0f} N m on every wheel from standstill; the crowd of "
        f"{PEDESTRIANS} steps at 50 Hz (every 10th physics step):",
        "",
        f"| AGVs | standing | standing + {PEDESTRIANS} ped | driving | driving + {PEDESTRIANS} ped "
        "| µs per AGV (driving + ped) | crowd, µs per crowd step |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for n in AGV_COUNTS:
        cells = [median(key(n, d, p)) for d in (False, True) for p in (0, PEDESTRIANS)]
        crowd = median(key(n, True, PEDESTRIANS), "crowd_us_per_call")
        lines.append(f"| {n} | " + " | ".join(f"{c:.1f}" for c in cells) + f" | {cells[3] / n:.1f} | {crowd:.0f} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    args = parser.parse_args()
    results: dict[str, list[dict[str, float]]] = {key(*c): [] for c in CONFIGS}
    for run in range(args.runs):
        for config in CONFIGS:
            results[key(*config)].append(one_measurement(*config, steps=args.steps, seed=run))
        print(f"run {run + 1}/{args.runs} done", flush=True)
    command = "python bench/plant_benchmark.py" + (" --write" if args.write else "")
    text = markdown(results, args.runs, args.steps, command)
    print(text)
    (ROOT / "bench" / "results").mkdir(exist_ok=True)
    raw: dict[str, Any] = {"physics_dt_s": PHYSICS_DT_S, "steps": args.steps, "results": results}
    (ROOT / "bench" / "results" / "plant_step.json").write_text(json.dumps(raw, indent=2) + "\n")
    if args.write:
        print(f"updated {write_section(SECTION, HEADING, text)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
