"""The default tasks in every warehouse layout: one SIL run per layout scenario, one table.

    .venv/bin/python bench/layout_runs.py [--write]

Runs hil/scenarios/warehouse_{a,b,c,d}.yaml (two AGVs, six tasks each) in this process, one after
the other, and prints tasks done, simulated time, distance, contacts, estimate error, CAN load and
the real-time factor. --write replaces the section between the layout-runs markers in BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
from pathlib import Path

from hil.scenario import SCENARIOS_DIR, load_scenario
from hil.sil_bench import SilBench
from tools.benchmarks_md import write_section

LAYOUTS = ("a", "b", "c", "d")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    lines = [
        f"Command: `.venv/bin/python bench/layout_runs.py` ({platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, Python {platform.python_version()}).",
        "",
        "| layout | tasks done | sim time (s) | distance (m) | contacts | position RMSE (cm) | CAN load | "
        "real-time factor |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name in LAYOUTS:
        scenario = load_scenario(SCENARIOS_DIR / f"warehouse_{name}.yaml")
        with tempfile.TemporaryDirectory(prefix="agv-layout-") as tmp:
            bench = SilBench(scenario, db_path=Path(tmp) / "fleet.sqlite")
            try:
                bench.run()
                s = bench.summary()
            finally:
                bench.close()
        load = max(a["can_bus"]["load_percent"] for a in s["agvs"].values())
        row = (f"| {scenario.layout.name} | {s['tasks_done']} / {s['tasks_total']} | {s['sim_time_s']:.1f} | "
               f"{s['distance_driven_m']:.1f} | {s['collisions']} | {s['position_rmse_m'] * 100:.2f} | {load:.1f} % | "
               f"{s['real_time_factor']:.2f} |")
        print(row, flush=True)
        lines.append(row)
    table = "\n".join(lines)
    print(table)
    if args.write:
        print(f"updated {write_section('layout-runs', 'The default tasks in layouts A-D', table)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
