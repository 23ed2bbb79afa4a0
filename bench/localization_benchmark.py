"""Localization against ground truth, four ways in one run (issue 4): wheel odometry alone, the EKF
on odometry and gyro, the EKF on odometry and the whole IMU (slip detection), and the vehicle's EKF
with floor-code fixes.

    .venv/bin/python bench/localization_benchmark.py [--scenario FILE] [--write]

Runs hil/scenarios/localization_a.yaml (ten minutes in warehouse A with slippery patches) with the
onboard computer's shadow estimators (onboard/estimator_comparison.py): they get the same
measurements as the live EKF but never steer. --write replaces the section between the
localization-bench markers in BENCHMARKS.md.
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

NAMES = {"odometry_only": "wheel odometry only",
         "ekf_odometry_gyro": "EKF: odometry + gyro (constant-velocity prediction)",
         "ekf_odometry_imu": "EKF: odometry + gyro + accelerometer, slip detection",
         "ekf_odometry_imu_markers": "EKF: odometry + IMU + floor codes (the vehicle's)"}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", type=Path, default=SCENARIOS_DIR / "localization_a.yaml")
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    with tempfile.TemporaryDirectory(prefix="agv-loc-") as tmp:
        bench = SilBench(scenario, db_path=Path(tmp) / "fleet.sqlite", compare_estimators=True)
        try:
            bench.run(lambda t, done, total: print(f"  t = {t:6.1f} s sim, tasks {done}/{total}", flush=True),
                      progress_every_s=60.0)
            summary = bench.summary()
        finally:
            bench.close()
    agv = summary["agvs"]["agv1"]
    fixes = agv["marker_fixes"]
    lines = [
        f"Command: `.venv/bin/python bench/localization_benchmark.py` ({platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores). Scenario `{scenario.name}`: {summary['sim_time_s']:.0f} s simulated, "
        f"{agv['distance_driven_m']:.0f} m driven, {summary['tasks_done']} tasks; floor-code fixes fused "
        f"{fixes['fused']}, gated out {fixes['gated_out']}, refused by the map check {fixes['refused_by_map_check']}.",
        "",
        "| estimator | position RMSE (cm) | max error (cm) | yaw RMSE (deg) |",
        "| --- | ---: | ---: | ---: |",
    ]
    for key, name in NAMES.items():
        e = agv["estimators"][key]
        lines.append(f"| {name} | {e['position_rmse_m'] * 100:.2f} | {e['position_max_error_m'] * 100:.2f} | "
                     f"{e['yaw_rmse_deg']:.3f} |")
    lines.append("")
    lines.append("Goal for the full EKF (issue 4): RMSE under 3 cm, max under 10 cm, yaw RMSE under 1 degree.")
    table = "\n".join(lines)
    print(table)
    if args.write:
        print(f"updated {write_section('localization-bench', 'Localization', table)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
