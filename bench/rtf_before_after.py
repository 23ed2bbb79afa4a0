"""Real-time factor of the SIL bench at an earlier revision and now, measured side by side.

The earlier revision is checked out into a temporary git worktree and run with this venv (its
packages first on PYTHONPATH); runs alternate between the two revisions so that the machine's load
drifts over both alike. Each run is a separate `agv sil run` process.

    .venv/bin/python bench/rtf_before_after.py --before e7abbd9 [--runs 2] [--write]

Runs the earlier revision's default scenario there, and here both the same scenario
(hil/scenarios/small_warehouse.yaml, the old default) and the current default. --write replaces the
section between the rtf-bench markers in BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from tools.benchmarks_md import write_section

ROOT = Path(__file__).resolve().parents[1]


def sil_run(code_root: Path, scenario: Path, out: Path) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": str(code_root)}
    result = subprocess.run([sys.executable, "-m", "tools.cli", "sil", "run", str(scenario), "--quiet", "--out",
                             str(out)], cwd=code_root, env=env, capture_output=True, text=True, check=False)
    if result.returncode not in (0, 1):
        raise RuntimeError(f"sil run in {code_root} failed:\n{result.stdout}\n{result.stderr}")
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    return {k: summary[k] for k in ("real_time_factor", "sim_time_s", "wall_time_s", "tasks_done",
                                    "can_frames_per_sim_s_per_agv")}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", required=True, help="the earlier git revision")
    parser.add_argument("--runs", type=int, default=2)
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    rev = subprocess.run(["git", "rev-parse", "--short", args.before], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout.strip()
    here = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout.strip()
    cases = {
        f"{rev}, its default (small warehouse)": ("before", "hil/scenarios/default.yaml"),
        f"{here}, the same work (small_warehouse.yaml)": ("now", "hil/scenarios/small_warehouse.yaml"),
        f"{here}, the new default (warehouse A)": ("now", "hil/scenarios/default.yaml"),
    }
    results: dict[str, list[dict[str, float]]] = {name: [] for name in cases}
    with tempfile.TemporaryDirectory(prefix="agv-rtf-") as tmp:
        worktree = Path(tmp) / "before"
        subprocess.run(["git", "worktree", "add", "--detach", str(worktree), rev], cwd=ROOT, check=True,
                       capture_output=True)
        try:
            for i in range(args.runs):
                for case, (name, (which, scenario)) in enumerate(cases.items()):
                    code = worktree if which == "before" else ROOT
                    result = sil_run(code, code / scenario, Path(tmp) / f"run-{i}-{case}")
                    results[name].append(result)
                    print(f"  run {i + 1}: {name}: RTF {result['real_time_factor']}", flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(worktree)], cwd=ROOT, check=False)
    base = statistics.median(r["real_time_factor"] for r in next(iter(results.values())))
    lines = [
        f"Command: `.venv/bin/python bench/rtf_before_after.py --before {args.before} --runs {args.runs}` "
        f"({platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}; runs interleaved, median of {args.runs}).",
        "",
        "| revision and scenario | real-time factor | ratio to before | sim time (s) | tasks | CAN frames/s/AGV |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, runs in results.items():
        rtf = statistics.median(r["real_time_factor"] for r in runs)
        last = runs[-1]
        lines.append(f"| {name} | {rtf:.2f} | {rtf / base:.2f} | {last['sim_time_s']:.1f} | {last['tasks_done']:.0f} | "
                     f"{last['can_frames_per_sim_s_per_agv']:.0f} |")
    table = "\n".join(lines)
    print(table)
    if args.write:
        print(f"updated {write_section('rtf-bench', 'Real-time factor before and after issue 3', table)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
