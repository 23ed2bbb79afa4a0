"""Benchmark of the lockstep SIL bench on the default scenario.

Measures, in one run: the real-time factor, CAN frames per simulated second per AGV, and the wall
time each lockstep node costs per simulated second and per call. Also times the two python-can buses
side by side (python-can `virtual` against the lockstep bus) so their ratio is measured on the same
machine at the same moment.

    .venv/bin/python bench/sil_benchmark.py [--scenario FILE] [--runs N] [--write]

--write replaces the 'SIL bench' section of BENCHMARKS.md with the results.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import can

from hil.lockstep_can import LockstepCanChannel
from hil.scenario import DEFAULT_SCENARIO, load_scenario
from hil.sil_bench import SilBench

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- sil-bench:begin -->", "<!-- sil-bench:end -->"
GROUPS = {
    "physics": "plant (PyBullet + Mecanum contact model)",
    "device_firmware": "device firmware (4 drives, IMU, BMS, e-stop)",
    "wheel_loop": "onboard wheel loop (CANopen master, PID, PDOs)",
    "estimation": "onboard EKF",
    "navigation": "onboard navigation (order executor, route follower)",
    "motion": "onboard motion (ruckig, kinematics)",
    "fleet_link": "onboard fleet link (VDA 5050 over Zenoh)",
    "fleet_manager": "fleet manager (+ bench bookkeeping)",
}


def bus_cost_us(interface: str, frames: int = 20_000) -> float:
    name = f"bench-{interface}-{time.monotonic_ns()}"
    if interface == "agv_lockstep":
        LockstepCanChannel.get(name, lambda: 0.0)
    a = can.Bus(interface=interface, channel=name)
    b = can.Bus(interface=interface, channel=name)
    msg = can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False)
    start = time.perf_counter()
    for _ in range(frames):
        a.send(msg)
        b.recv(0.0)
    elapsed = time.perf_counter() - start
    a.shutdown()
    b.shutdown()
    LockstepCanChannel.remove(name)
    return elapsed / frames * 1e6


def one_run(scenario_path: Path) -> dict[str, Any]:
    bench = SilBench(load_scenario(scenario_path))
    try:
        bench.run()
        summary = bench.summary()
    finally:
        bench.close()
    nodes = summary["timing"]["lockstep_nodes"]
    sim_s = summary["sim_time_s"]
    per_group: dict[str, float] = {}
    for key, entry in nodes.items():
        group = key.split(":")[1]
        per_group[group] = per_group.get(group, 0.0) + entry["wall_ms_per_sim_s"]
    n_agv = len(summary["agvs"])
    return {
        "sim_time_s": sim_s,
        "wall_time_s": summary["wall_time_s"],
        "real_time_factor": summary["real_time_factor"],
        "tasks_done": summary["tasks_done"],
        "tasks_total": summary["tasks_total"],
        "collisions": summary["collisions"],
        "position_rmse_m": summary["position_rmse_m"],
        "can_frames_per_sim_s_per_agv": summary["can_frames_per_sim_s_per_agv"],
        "agvs": n_agv,
        "lockstep_steps_per_sim_s": summary["timing"]["lockstep_steps"] / sim_s,
        "wall_ms_per_sim_s": per_group,
        "onboard_us_per_call": {
            g: statistics.mean(a[g]["mean_us"] for a in summary["timing"]["onboard_rate_groups"].values())
            for g in ("wheel_loop", "estimation", "navigation", "motion", "fleet_link")
        },
    }


def markdown(results: list[dict[str, Any]], buses: dict[str, float], command: str) -> str:
    best = min(results, key=lambda r: r["wall_time_s"])
    rtfs = [r["real_time_factor"] for r in results]
    lines = [
        BEGIN,
        "## SIL bench: default scenario",
        "",
        f"Command: `{command}`  ",
        f"Machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}, "
        f"{len(results)} run(s); tables from the fastest run.",
        "",
        "| metric | value |",
        "| --- | --- |",
        f"| tasks done | {best['tasks_done']} / {best['tasks_total']}, collisions {best['collisions']} |",
        f"| simulated time | {best['sim_time_s']:.1f} s |",
        f"| real-time factor | {min(rtfs):.2f} to {max(rtfs):.2f} (median {statistics.median(rtfs):.2f}) |",
        f"| CAN frames per simulated second per AGV | {best['can_frames_per_sim_s_per_agv']:.0f} |",
        f"| lockstep steps per simulated second | {best['lockstep_steps_per_sim_s']:.0f} (1 ms tick) |",
        f"| position RMSE (EKF vs ground truth) | {best['position_rmse_m'] * 100:.2f} cm |",
        "",
        f"Wall time per lockstep step (the {1000 / best['lockstep_steps_per_sim_s']:.0f} ms tick at which the bench "
        f"advances), by node, {best['agvs']} AGVs:",
        "",
        "| node | µs per lockstep step | share |",
        "| --- | ---: | ---: |",
    ]
    total = sum(best["wall_ms_per_sim_s"].values())
    steps = best["lockstep_steps_per_sim_s"]
    for group, label in GROUPS.items():
        ms = best["wall_ms_per_sim_s"].get(group, 0.0)
        lines.append(f"| {label} | {ms * 1000 / steps:.1f} | {ms / total * 100:.0f} % |")
    lines += [f"| **total** | **{total * 1000 / steps:.1f}** | |", "",
              "Onboard rate groups, mean execution time per call (µs):", "",
              "| group | µs per call |", "| --- | ---: |"]
    for group, us in best["onboard_us_per_call"].items():
        lines.append(f"| {group} | {us:.1f} |")
    ratio = buses["virtual"] / buses["agv_lockstep"]
    lines += ["", "CAN bus cost, one send + one poll, measured side by side:", "",
              "| python-can interface | µs per frame |", "| --- | ---: |",
              f"| `virtual` | {buses['virtual']:.2f} |", f"| `agv_lockstep` | {buses['agv_lockstep']:.2f} |",
              f"| ratio | {ratio:.1f}x |", END]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    args = parser.parse_args()
    buses = {name: bus_cost_us(name) for name in ("virtual", "agv_lockstep")}
    results = []
    for i in range(args.runs):
        r = one_run(args.scenario)
        print(f"run {i + 1}/{args.runs}: {r['sim_time_s']:.1f} s sim in {r['wall_time_s']:.1f} s wall, "
              f"real-time factor {r['real_time_factor']:.2f}", flush=True)
        results.append(r)
    command = "make bench ARGS=--write" if args.write else "make bench"
    text = markdown(results, buses, command)
    print(text)
    (ROOT / "bench" / "results").mkdir(exist_ok=True)
    (ROOT / "bench" / "results" / "sil_default.json").write_text(json.dumps(
        {"runs": results, "bus_us_per_frame": buses}, indent=2) + "\n")
    if args.write:
        path = ROOT / "BENCHMARKS.md"
        current = path.read_text(encoding="utf-8") if path.exists() else "# Benchmarks\n\n" + BEGIN + "\n" + END + "\n"
        head, _, rest = current.partition(BEGIN)
        _, _, tail = rest.partition(END)
        path.write_text(head + text + tail, encoding="utf-8")
        print(f"updated {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
