"""Per-call cost of the VDA 5050 codec on the onboard computer: the state's build + encode with the
generated encoder (`encode`) against `encode_reference` (json.dumps of `to_dict()`, decision 59), and the
receive side, an order's schema validation with the fast validator against jsonschema (decision 65).

    .venv/bin/python bench/vda5050_codec.py [--scenario PATH] [--calls N] [--write]

Runs the lockstep bench (default.yaml) and stops at 35, 65 and 95 s of simulated time, vehicles mid-order.
At each stop, on each vehicle's live computer, times N calls of each path, alternating the paths call by
call (so a burst of load on the shared machine hits both alike), on the thread's CPU clock
(`time.thread_time_ns`) and the wall clock (perf_counter_ns). The orders are the ones the fleet manager
sent in that run (captured from the bench's ledger). Reports the median and p99 per call and the ratio of
medians. The headerId counters the timed build_state calls advance are put back, so the run goes on as
it would have. --write replaces the vda5050-codec section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hil.scenario import SCENARIOS_DIR, load_scenario
from hil.sil_bench import SilBench
from interfaces.vda5050 import Topic, encode
from interfaces.vda5050.codec import decode, encode_reference
from interfaces.vda5050.validation import fast_accepts, reference_reasons
from tools.benchmarks_md import write_section

STOPS_S = (35.0, 65.0, 95.0)

Timed = dict[str, tuple[list[float], list[float]]]  # path -> (cpu us, wall us) per call


def _time_alternating(paths: dict[str, Callable[[], object]], calls: int, out: Timed) -> None:
    cpu, wall = time.thread_time_ns, time.perf_counter_ns
    for _ in range(calls):
        for name, fn in paths.items():
            c0, w0 = cpu(), wall()
            fn()
            w1, c1 = wall(), cpu()
            cpu_us, wall_us = out.setdefault(name, ([], []))
            cpu_us.append((c1 - c0) / 1e3)
            wall_us.append((w1 - w0) / 1e3)


def measure(scenario_path: Path, calls: int) -> tuple[Timed, dict[str, Any]]:
    timed: Timed = {}
    info: dict[str, Any] = {"state_bytes": [], "orders": 0}
    with tempfile.TemporaryDirectory(prefix="agv-codec-") as tmp:
        bench = SilBench(load_scenario(scenario_path), db_path=Path(tmp) / "fleet.sqlite")
        try:
            captured: list[tuple[str, bytes]] = []
            bench.ledger.captured = captured
            for stop_s in STOPS_S:
                bench.run(until_s=stop_s)
                for rig in bench.agvs:
                    computer = rig.computer
                    headers = copy.deepcopy(computer.link._headers)  # build_state takes a headerId per call
                    errors = computer.errors()
                    state = computer.build_state(errors)
                    info["state_bytes"].append(len(encode(state)))
                    if encode(state) != encode_reference(state):
                        raise AssertionError("encode and encode_reference disagree: the comparison is void")
                    _time_alternating({
                        "state: build_state": lambda c=computer, e=errors: c.build_state(e),
                        "state: encode": lambda s=state: encode(s),
                        "state: encode_reference": lambda s=state: encode_reference(s),
                        "state: build + encode": lambda c=computer, e=errors: encode(c.build_state(e)),
                        "state: build + encode_reference":
                            lambda c=computer, e=errors: encode_reference(c.build_state(e)),
                    }, calls, timed)
                    computer.link._headers = headers
            orders = [json.loads(p) for key, p in captured if key.endswith("/order")]
            if not orders:
                raise AssertionError("the run sent no order")
            info["orders"] = len(orders)
            payloads = [json.dumps(o, separators=(",", ":")).encode() for o in orders]
            for document, payload in zip(orders, payloads, strict=True):
                if not fast_accepts(Topic.ORDER, document) or reference_reasons(Topic.ORDER, document):
                    raise AssertionError("an order the fleet sent does not validate")
                _time_alternating({
                    "order: validate, fast path": lambda d=document: fast_accepts(Topic.ORDER, d),
                    "order: validate, jsonschema": lambda d=document: reference_reasons(Topic.ORDER, d),
                    "order: decode (parse + validate + build)": lambda p=payload: decode(Topic.ORDER, p),
                }, max(1, calls // len(orders)), timed)
        finally:
            bench.close()
    return timed, info


def _med_p99(values: list[float]) -> tuple[float, float]:
    a = np.asarray(values)
    return float(np.median(a)), float(np.percentile(a, 99))


def markdown(timed: Timed, info: dict[str, Any], command: str) -> str:
    load = " / ".join(f"{x:.1f}" for x in os.getloadavg())
    lines = [
        f"Command: `{command}`  ",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}; load average after the run {load} (1 / 5 / 15 min). States of "
        f"{min(info['state_bytes'])}-{max(info['state_bytes'])} bytes (both vehicles at "
        f"{', '.join(f'{s:.0f}' for s in STOPS_S)} s); {info['orders']} orders the fleet sent in the run.",
        "",
        "Per call, µs (paths alternated call by call):",
        "",
        "| path | calls | CPU median | CPU p99 | wall median | wall p99 |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, (cpu_us, wall_us) in timed.items():
        lines.append(f"| {name} | {len(cpu_us)} | {_med_p99(cpu_us)[0]:.1f} | {_med_p99(cpu_us)[1]:.1f} | "
                     f"{_med_p99(wall_us)[0]:.1f} | {_med_p99(wall_us)[1]:.1f} |")

    def ratio(slow: str, fast: str) -> str:
        return (f"| {slow} / {fast} | {_med_p99(timed[slow][0])[0] / _med_p99(timed[fast][0])[0]:.2f} | "
                f"{_med_p99(timed[slow][1])[0] / _med_p99(timed[fast][1])[0]:.2f} |")

    lines += ["", "Ratio of medians (reference / fast):", "", "| paths | CPU | wall |", "| --- | ---: | ---: |",
              ratio("state: encode_reference", "state: encode"),
              ratio("state: build + encode_reference", "state: build + encode"),
              ratio("order: validate, jsonschema", "order: validate, fast path")]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", type=Path, default=SCENARIOS_DIR / "default.yaml")
    parser.add_argument("--calls", type=int, default=400, help="calls per path, per vehicle and stop")
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    timed, info = measure(args.scenario, args.calls)
    shown = [".venv/bin/python", "bench/vda5050_codec.py", *(a for a in sys.argv[1:] if a != "--write")]
    body = markdown(timed, info, " ".join(shown))
    print(body)
    if args.write:
        print(f"updated {write_section('vda5050-codec', 'VDA 5050 codec cost per call', body)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
