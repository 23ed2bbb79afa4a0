"""Seeded safety trials in the SIL bench: a pedestrian stepping into the path, and the e-stop.

Each trial is one MX-1 in warehouse A carrying a load along the 14 m north lane (PW3 -> PE3) at its
full 1.0 m/s. Pedestrian trials: at a seeded moment of the cruise a person steps into the path 2 m
ahead of the vehicle (`pedestrian_step_in`); the trial passes when the vehicle stops or lets the
person pass without any contact. E-stop trials: the e-stop is pressed at a seeded moment of the
cruise; the trial passes when the vehicle stands within the configured e-stop distance. Every trial
has its own seed (sensor noise, the person's walking speed and timing).

    .venv/bin/python bench/safety_trials.py [--pedestrian 100] [--estop 20] [--write]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from hil.faults import FaultSpec
from hil.scenario import Scenario, TaskSpec, load_scenario
from hil.sil_bench import SilBench
from tools.benchmarks_md import write_section

ROOT = Path(__file__).resolve().parents[1]
CRUISE_FROM_S, CRUISE_TO_S = 7.0, 12.0  # the vehicle cruises at full speed on the lane in this window
AFTER_S = 6.0  # each trial runs this long after its fault


def base_scenario() -> Scenario:
    s = load_scenario(ROOT / "hil" / "scenarios" / "default.yaml")
    start = dataclasses.replace(s.agvs[0], start_node="PW3")
    return dataclasses.replace(s, name="safety_trial", agvs=(start,), tasks=(TaskSpec("PW3", "PE3", 0.0),),
                               pedestrians=0, time_limit_s=60.0)


def trial(kind: str, seed: int) -> dict[str, Any]:
    at_s = CRUISE_FROM_S + (CRUISE_TO_S - CRUISE_FROM_S) * ((seed * 0.6180339887) % 1.0)
    params: dict[str, Any] = {"distance_ahead_m": 2.0} if kind == "pedestrian" else {"resume": False}
    fault = FaultSpec(0, "pedestrian_step_in" if kind == "pedestrian" else "estop", round(at_s, 3), "agv1", None,
                      params)
    scenario = dataclasses.replace(base_scenario(), seed=seed, faults=(fault,))
    with tempfile.TemporaryDirectory(prefix="agv-safety-") as tmp:
        bench = SilBench(scenario, db_path=Path(tmp) / "fleet.sqlite")
        try:
            bench.run(until_s=fault.at_s)
            body = bench.rig("agv1").firmware.body
            speed_at_fault = math.hypot(*body.velocity_world)
            x0, y0 = body.x_m, body.y_m
            bench.run(until_s=fault.at_s + AFTER_S)
            summary = bench.summary()
            stop_distance = math.hypot(body.x_m - x0, body.y_m - y0)
            contacts = [c for c in summary["collision_events"] if c["agv"] == "agv1"]
            latch = bench.rig("agv1").computer.field_latch
            return {"seed": seed, "at_s": fault.at_s, "speed_m_s": speed_at_fault, "contacts": len(contacts),
                    "stop_distance_m": stop_distance, "protective_stops": latch.protective_stops,
                    "closest_m": summary["pedestrian_closest_approach_m"]["agv1"],
                    "standing": math.hypot(*body.velocity_world) < 0.01}
        finally:
            bench.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pedestrian", type=int, default=100, help="pedestrian trials")
    parser.add_argument("--estop", type=int, default=20, help="e-stop trials")
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    spec = base_scenario().vehicle.safety
    started = time.perf_counter()
    peds = []
    for seed in range(1, args.pedestrian + 1):
        peds.append(trial("pedestrian", seed))
        r = peds[-1]
        print(f"  pedestrian {seed:3d}: at {r['at_s']:.2f} s, {r['speed_m_s']:.2f} m/s, contacts {r['contacts']}, "
              f"protective stops {r['protective_stops']}, closest {r['closest_m']} m", flush=True)
    stops = []
    for seed in range(1, args.estop + 1):
        stops.append(trial("estop", 1000 + seed))
        r = stops[-1]
        print(f"  e-stop {seed:3d}: at {r['at_s']:.2f} s, {r['speed_m_s']:.2f} m/s, stopped in "
              f"{r['stop_distance_m']:.3f} m", flush=True)
    wall_s = time.perf_counter() - started
    ok_peds = sum(1 for r in peds if r["contacts"] == 0)
    ok_stops = sum(1 for r in stops if r["standing"] and r["stop_distance_m"] <= spec.estop_distance_m)
    lines = [
        f"Command: `.venv/bin/python bench/safety_trials.py --pedestrian {args.pedestrian} --estop {args.estop}` "
        f"({platform.processor() or platform.machine()}, {os.cpu_count()} cores; {wall_s:.0f} s wall).",
        "",
        "| trials | passed | speed at the event (m/s, min / median) | detail |",
        "| --- | ---: | ---: | --- |",
    ]
    if peds:
        closest = [r["closest_m"] for r in peds if r["closest_m"] is not None]
        lines.append(
            f"| pedestrian steps in 2 m ahead | {ok_peds} / {len(peds)} without contact | "
            f"{min(r['speed_m_s'] for r in peds):.2f} / {statistics.median(r['speed_m_s'] for r in peds):.2f} | "
            f"protective stop in {sum(1 for r in peds if r['protective_stops'])}; closest approach (centres) "
            f"min {min(closest):.2f} m, median {statistics.median(closest):.2f} m |")
    if stops:
        d = [r["stop_distance_m"] for r in stops]
        lines.append(
            f"| e-stop pressed | {ok_stops} / {len(stops)} within {spec.estop_distance_m:.2f} m | "
            f"{min(r['speed_m_s'] for r in stops):.2f} / {statistics.median(r['speed_m_s'] for r in stops):.2f} | "
            f"stop distance max {max(d):.3f} m, median {statistics.median(d):.3f} m |")
    table = "\n".join(lines)
    print(table)
    if args.write:
        print(f"updated {write_section('safety-trials', 'Safety trials', table)}")
    return 0 if ok_peds == len(peds) and ok_stops == len(stops) else 1


if __name__ == "__main__":
    raise SystemExit(main())
