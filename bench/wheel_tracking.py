"""Wheel-speed tracking of the onboard wheel loops in the smoke scenario: how far each drive's measured
speed lags its setpoint while the vehicle moves.

    .venv/bin/python bench/wheel_tracking.py [--write]

Samples agv1's four setpoints and measured speeds every 20 ms of simulated time (whenever a setpoint
exceeds 0.5 rad/s) and reports RMS, p99 and max of the error. --write replaces the wheel-tracking
section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from hil.scenario import SCENARIOS_DIR, load_scenario
from hil.sil_bench import SilBench
from tools.benchmarks_md import write_section

SAMPLE_S = 0.02
RUN_S = 25.0
MOVING_RAD_S = 0.5


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="agv-track-") as tmp:
        bench = SilBench(load_scenario(SCENARIOS_DIR / "smoke.yaml"), db_path=Path(tmp) / "fleet.sqlite")
        try:
            computer = bench.rig("agv1").computer
            errors = []
            for i in range(1, round(RUN_S / SAMPLE_S) + 1):
                bench.run(until_s=i * SAMPLE_S)
                setpoints = np.asarray(computer.wheel_setpoints_rad_s)
                if np.any(np.abs(setpoints) > MOVING_RAD_S):
                    errors.append(setpoints - np.asarray(computer.master.wheel_speeds_rad_s()))
        finally:
            bench.close()
    e = np.abs(np.array(errors))
    table = "\n".join([
        "Command: `.venv/bin/python bench/wheel_tracking.py` (smoke scenario, agv1, the first 25 s, "
        f"{len(errors)} samples of 4 wheels while moving).",
        "",
        "| wheel-speed error | RMS | p99 | max |",
        "| --- | ---: | ---: | ---: |",
        f"| rad/s | {float(np.sqrt(np.mean(e**2))):.3f} | {float(np.percentile(e, 99)):.3f} | {float(e.max()):.3f} |",
        "",
        "Before the rolling-resistance feed-forward (decision 30) the same run gave 0.053 / 0.20 / 0.53 rad/s.",
    ])
    print(table)
    if args.write:
        print(f"updated {write_section('wheel-tracking', 'Wheel-speed tracking', table)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
