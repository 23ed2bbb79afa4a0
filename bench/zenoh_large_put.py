"""The one-off cost of a large Zenoh put, and the warm-up that pays it early: the fleet link's slowest
real-time run was one such put (5.2 ms of CPU in the state's send, docs/realtime.md).

    .venv/bin/python bench/zenoh_large_put.py [--processes 5] [--write]

Each row runs in fresh processes (`--processes` of them), since the cost comes once per process. In each,
two peer sessions on loopback (the project's configuration: `interfaces/zenoh_transport.session_config`),
one subscribed to the key the other publishes, as the fleet manager is to a vehicle's state; the
publisher puts a payload every 50 ms, 40 times, each a new bytes object (as each encoded state is: one
object put again and again does not show the cost), each put timed on the calling thread's CPU clock
(`time.thread_time_ns`), as the onboard computer makes its puts on its own thread (decision 65). Rows:
payload sizes without a warm-up, and the largest after `warm_up_large_puts()` (what `agv onboard run`
does before its deadlines). --write replaces the zenoh-large-put section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import statistics
import subprocess
import sys
import time

from interfaces.zenoh_transport import loopback_pair, warm_up_large_puts
from tools.benchmarks_md import write_section

PUTS = 40
PERIOD_S = 0.05
SLOW_US = 2000.0
ROWS = ((2500, False), (3500, False), (8000, False), (20000, False), (8000, True))


def trial(size_b: int) -> list[float]:
    """The CPU time (us) of each of PUTS puts of `size_b` bytes to a subscribed peer, fresh sessions."""
    with loopback_pair() as (publisher_session, subscriber_session):
        subscriber_session.declare_subscriber("bench/state", lambda _sample: None)
        publisher = publisher_session.declare_publisher("bench/state")
        time.sleep(0.3)  # the subscription reaches the publisher's routing
        cpu_us: list[float] = []
        for i in range(PUTS):
            payload = bytes([i % 256]) * size_b
            start = time.thread_time_ns()
            publisher.put(payload)
            cpu_us.append((time.thread_time_ns() - start) / 1e3)
            time.sleep(PERIOD_S)
    return cpu_us


def child(size_b: int, warm: bool) -> None:
    warm_s = warm_up_large_puts() if warm else 0.0
    print(json.dumps({"warm_up_s": warm_s, "cpu_us": trial(size_b)}))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--processes", type=int, default=5, help="fresh processes per row")
    parser.add_argument("--write", action="store_true", help="rewrite BENCHMARKS.md's zenoh-large-put section")
    parser.add_argument("--child", nargs=2, metavar=("SIZE_B", "WARM"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(int(args.child[0]), args.child[1] == "1")
        return 0
    lines = []
    for size_b, warm in ROWS:
        runs = []
        for _ in range(args.processes):
            out = subprocess.run([sys.executable, __file__, "--child", str(size_b), "1" if warm else "0"],
                                 capture_output=True, text=True, check=True).stdout
            runs.append(json.loads(out.strip().splitlines()[-1]))
        worst = [max(r["cpu_us"]) for r in runs]
        which = [r["cpu_us"].index(w) + 1 for r, w in zip(runs, worst, strict=True)]
        slow = sum(w > SLOW_US for w in worst)
        median = statistics.median(v for r in runs for v in r["cpu_us"])
        warm_text = f"warm_up_large_puts() ({statistics.median(r['warm_up_s'] for r in runs) * 1e3:.0f} ms)" \
            if warm else "none"
        lines.append(f"| {size_b} | {warm_text} | {', '.join(f'{w:.0f}' for w in worst)} | "
                     f"{', '.join(map(str, which))} | {slow} of {len(runs)} | {median:.0f} |")
        print(lines[-1], flush=True)
    command = " ".join(["bench/zenoh_large_put.py", *sys.argv[1:]])
    body = "\n".join([
        f"Command: `.venv/bin/python {command}`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"eclipse-zenoh {importlib.metadata.version('eclipse-zenoh')}; load average {os.getloadavg()[0]:.1f} "
        "(1 min).",
        "",
        f"{PUTS} puts, one every {PERIOD_S * 1e3:.0f} ms, each a new payload, from a peer session to a subscribed "
        f"peer on loopback, each on the caller's CPU clock; {args.processes} fresh processes per row.",
        "",
        f"| payload (bytes) | warm-up | worst put per process, CPU us | which put | processes with a put over "
        f"{SLOW_US / 1e3:g} ms | median put, CPU us |",
        "| ---: | --- | ---: | ---: | ---: | ---: |",
        *lines,
    ])
    if args.write:
        print(f"updated {write_section('zenoh-large-put', 'Zenoh: the one-off large put', body)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
