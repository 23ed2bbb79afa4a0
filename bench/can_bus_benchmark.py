"""Benchmark of the timed CAN bus model (hil/can_bus_model.py): CPU cost per frame.

Replays one AGV's bus schedule on the lockstep bus through python-can's API, as the SIL bench does
(1 ms ticks; the onboard endpoint sends 4 RPDO1 and SYNC every 5 ms, the firmware endpoint answers
each SYNC with 4 TPDO1 and sends TPDO2 and heartbeats of the 4 drives, IMU, BMS and e-stop frames at
their rates), once on an instant channel and once on timed channels, interleaved in one process, so
the ratios hold on a noisy machine. Also times `frame_bits` alone.

    .venv/bin/python bench/can_bus_benchmark.py [--sim-s S] [--runs N] [--write]

--write replaces the 'CAN bus model' section of BENCHMARKS.md and writes bench/results/can_bus.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import struct
import time
import uuid
from pathlib import Path
from typing import Any

import can

from hil.can_bus_model import frame_bits
from hil.lockstep_can import LockstepCanChannel
from hil.sim_clock import SimClock
from interfaces import rates
from interfaces.can import layout
from tools.benchmarks_md import write_section

ROOT = Path(__file__).resolve().parents[1]
SECTION, HEADING = "can-bench", "CAN bus model"  # its part of BENCHMARKS.md
DRIVES = layout.DRIVE_NODE_IDS
WHEEL_PERIOD_US = rates.RATES["wheel_loop"].period_us  # SYNC and the RPDOs
TICK_US = rates.RATES["device_firmware"].period_us


def _sensor(name: str) -> tuple[int, int]:
    message = layout.sensor_database().get_message_by_name(name)
    return int(message.frame_id), int(message.length)


# (cob id, data bytes, period us) of the frames the firmware sends on its own timers
def _timed_frames() -> list[tuple[int, int, int]]:
    tpdo2_us = layout.tpdo2().event_timer_ms * 1000
    frames = [(layout.COB_TPDO2_BASE + n, 3, tpdo2_us) for n in DRIVES]
    frames += [(layout.COB_HEARTBEAT_BASE + n, 1, rates.DRIVE_HEARTBEAT_PERIOD_MS * 1000) for n in DRIVES]
    frames += [(*_sensor(layout.IMU_FRAME), rates.IMU_PERIOD_MS * 1000),
               (*_sensor(layout.BMS_FRAME), rates.BMS_PERIOD_MS * 1000),
               (*_sensor(layout.ESTOP_FRAME), rates.ESTOP_PERIOD_MS * 1000)]
    return frames


def replay(bitrate_bit_s: int | None, sim_s: float) -> dict[str, Any]:
    """One AGV's schedule for `sim_s` simulated seconds. Timed in CPU time of this thread: on a shared
    machine other processes then only slow it through caches, not by taking its core."""
    clock = SimClock()
    name = f"bench-can-{uuid.uuid4().hex[:8]}"
    channel = LockstepCanChannel.get(name, clock.now_s, time_us_source=clock.now_us, bitrate_bit_s=bitrate_bit_s)
    onboard = can.Bus(interface="agv_lockstep", channel=name, tx_order="fifo")  # as the SIL bench's (SocketCAN)
    firmware = can.Bus(interface="agv_lockstep", channel=name)
    timed = _timed_frames()
    received = 0
    start = time.thread_time_ns()
    try:
        for tick in range(round(sim_s * 1e6) // TICK_US):
            now_us = tick * TICK_US
            clock.advance_to(now_us)
            if now_us % WHEEL_PERIOD_US == 0:
                while onboard.recv(0.0) is not None:
                    received += 1
                cycle = now_us // WHEEL_PERIOD_US
                for i, node in enumerate(DRIVES):  # controlword + torque, the torque changing every cycle
                    onboard.send(can.Message(arbitration_id=layout.COB_RPDO1_BASE + node, is_extended_id=False,
                                             data=struct.pack("<Hh", 0x0F, (cycle * 7 + i * 13) % 600 - 300)))
                onboard.send(can.Message(arbitration_id=layout.COB_SYNC, is_extended_id=False))
            syncs = 0
            while (msg := firmware.recv(0.0)) is not None:
                received += 1
                syncs += msg.arbitration_id == layout.COB_SYNC
            for _ in range(syncs):  # position and velocity, changing on every SYNC
                for node in DRIVES:
                    firmware.send(can.Message(arbitration_id=layout.COB_TPDO1_BASE + node, is_extended_id=False,
                                              data=struct.pack("<ii", now_us * node // 97, now_us % 5003 - 2500)))
            for cob_id, size, period_us in timed:
                if now_us % period_us == 0:
                    firmware.send(can.Message(arbitration_id=cob_id, is_extended_id=False,
                                              data=bytes((now_us // period_us + k) & 0xFF for k in range(size))))
        cpu_ns = time.thread_time_ns() - start
        report = channel.bus_report()
        sent = channel.frames_sent
    finally:
        onboard.shutdown()
        firmware.shutdown()
        LockstepCanChannel.remove(name)
    return {"bitrate_bit_s": bitrate_bit_s, "frames": sent, "received": received,
            "us_per_frame": cpu_ns / 1e3 / sent, "bus": report}


def frame_bits_cost_us(repeat: bool, calls: int = 50_000) -> float:
    """`frame_bits` of 8-byte TPDO1 payloads: all new (CRC and stuffing counted) or one repeated (cached)."""
    payloads = [struct.pack("<ii", 0 if repeat else i * 7919, 0 if repeat else -i) for i in range(calls)]
    start = time.thread_time_ns()
    for data in payloads:
        frame_bits(0x181, data)
    return (time.thread_time_ns() - start) / 1e3 / calls


def measure(sim_s: float, runs: int) -> dict[str, Any]:
    variants: dict[str, int | None] = {"instant": None, "1 Mbit/s": 1_000_000, "500 kbit/s": 500_000}
    best: dict[str, dict[str, Any]] = {}
    for _ in range(runs):  # interleaved, best of each: the machine's noise only ever adds time
        for label, bitrate in variants.items():
            r = replay(bitrate, sim_s)
            if label not in best or r["us_per_frame"] < best[label]["us_per_frame"]:
                best[label] = r
    return {"sim_s": sim_s, "runs": runs, "variants": best,
            "frame_bits_new_us": min(frame_bits_cost_us(False) for _ in range(runs)),
            "frame_bits_cached_us": min(frame_bits_cost_us(True) for _ in range(runs))}


def markdown(result: dict[str, Any], command: str) -> str:
    v = result["variants"]
    instant = v["instant"]["us_per_frame"]
    lines = [
        f"Command: `{command}`  ",
        f"Machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}; "
        f"one AGV's schedule ({v['instant']['frames'] / result['sim_s']:.0f} frames per simulated second), "
        f"{result['sim_s']:.0f} s simulated, best of {result['runs']} interleaved runs.",
        "",
        "CPU time per frame, building the messages, send, delivery and polls, through python-can's API. In the",
        "SIL bench the same code runs between the plant and the onboard stack, with colder caches: there it",
        "costs more per frame than in this tight loop.",
        "",
        "| channel | µs per frame | ratio to instant | model cost per frame (µs) |",
        "| --- | ---: | ---: | ---: |",
        f"| instant (no bitrate) | {instant:.2f} | 1.00 | |",
    ]
    for label in ("1 Mbit/s", "500 kbit/s"):
        us = v[label]["us_per_frame"]
        lines.append(f"| timed, {label} | {us:.2f} | {us / instant:.2f} | {us - instant:.2f} |")
    lines += ["", f"`frame_bits` alone, 8-byte frame: {result['frame_bits_new_us']:.2f} µs for a new payload "
              f"(CRC-15 and stuffing), {result['frame_bits_cached_us']:.2f} µs for one seen before (cached).",
              "", "Bus of that schedule, as the model reports it:", "",
              "| bitrate | load | peak 100 ms load | SYNC p99 | TPDO1 0x184 p99 | RPDO1 0x204 p99 | max queue |",
              "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for label in ("1 Mbit/s", "500 kbit/s"):
        bus = v[label]["bus"]
        per_id = bus["per_id"]
        lines.append(f"| {label} | {bus['load_percent']:.1f} % | {bus['peak_load_percent']:.1f} % | "
                     f"{per_id['0x080']['p99_us']:.0f} µs | {per_id['0x184']['p99_us']:.0f} µs | "
                     f"{per_id['0x204']['p99_us']:.0f} µs | {bus['max_queue_depth']} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim-s", type=float, default=10.0, help="simulated seconds per replay")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md and bench/results/can_bus.json")
    args = parser.parse_args()
    result = measure(args.sim_s, args.runs)
    command = ".venv/bin/python bench/can_bus_benchmark.py" + (" --write" if args.write else "")
    text = markdown(result, command)
    print(text)
    if args.write:
        write_section(SECTION, HEADING, text)
        (ROOT / "bench" / "results").mkdir(exist_ok=True)
        (ROOT / "bench" / "results" / "can_bus.json").write_text(json.dumps(result, indent=2) + "\n")
        print(f"updated {ROOT / 'BENCHMARKS.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
