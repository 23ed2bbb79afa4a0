"""What MCAP recording costs a SIL run: CPU time and real-time factor with and without a recorder.

Runs alternate (without, with, without, ...) in this process, so that the machine's load drifts over
both alike. On a shared machine the wall clock mostly measures the neighbours, so the figure that
counts is CPU time: the bench's process (`time.process_time`, Zenoh's threads included) per simulated
second, and the writer process's (`RUSAGE_CHILDREN`, once it has exited). Also checks that each
pair's summaries agree (recording must not change a run).

    .venv/bin/python bench/mcap_overhead.py [--scenario hil/scenarios/smoke.yaml] [--runs 3] [--write]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from hil.mcap_log import McapRecorder
from hil.report import deterministic_part
from hil.scenario import load_scenario
from hil.sil_bench import SilBench
from tools.benchmarks_md import write_section


def children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def one_run(scenario_path: str, tmp: Path, record: bool) -> dict[str, Any]:
    scenario = load_scenario(Path(scenario_path))
    recorder = McapRecorder.for_scenario(tmp / "run.mcap", scenario) if record else None
    bench = SilBench(scenario, db_path=tmp / "fleet.sqlite", recorder=recorder)
    try:
        children0, cpu0 = children_cpu_s(), time.process_time()
        bench.run()
        summary = bench.summary()
        if recorder is not None:
            recorder.close(summary)
        cpu_s = time.process_time() - cpu0
        writer_cpu_s = children_cpu_s() - children0
    finally:
        bench.close()
    out = {"summary": summary, "cpu_s": cpu_s, "writer_cpu_s": writer_cpu_s, "sim_s": summary["sim_time_s"],
           "rtf": summary["real_time_factor"]}
    if recorder is not None:
        with (tmp / "run.mcap").open("rb") as f:
            stats = make_reader(f).get_summary()
        out["messages"] = stats.statistics.message_count if stats and stats.statistics else 0
        out["size_mb"] = (tmp / "run.mcap").stat().st_size / 1e6
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="hil/scenarios/smoke.yaml")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    plain: list[dict[str, Any]] = []
    recorded: list[dict[str, Any]] = []
    same = True
    with tempfile.TemporaryDirectory(prefix="agv-mcap-") as tmp:
        for i in range(args.runs):
            for record, results in ((False, plain), (True, recorded)):
                folder = Path(tmp) / f"{'rec' if record else 'plain'}{i}"
                folder.mkdir()
                results.append(one_run(args.scenario, folder, record))
            same = same and deterministic_part(plain[-1]["summary"]) == deterministic_part(recorded[-1]["summary"])
            print(f"run {i + 1}/{args.runs}: CPU {plain[-1]['cpu_s']:.1f} s without, {recorded[-1]['cpu_s']:.1f} s "
                  f"with (+ writer {recorded[-1]['writer_cpu_s']:.1f} s); real-time factor {plain[-1]['rtf']} / "
                  f"{recorded[-1]['rtf']}; summaries {'equal' if same else 'DIFFER'}", flush=True)

    def med(rows: list[dict[str, Any]], key: str) -> float:
        return statistics.median(float(r[key]) / float(r["sim_s"]) if key != "rtf" else float(r[key]) for r in rows)

    p_cpu, r_cpu, w_cpu = med(plain, "cpu_s"), med(recorded, "cpu_s"), med(recorded, "writer_cpu_s")
    p_rtf, r_rtf = med(plain, "rtf"), med(recorded, "rtf")
    last = recorded[-1]
    command = f".venv/bin/python bench/mcap_overhead.py --scenario {args.scenario} --runs {args.runs}"
    body = "\n".join([
        f"Command: `{command} --write` ({platform.machine()}, {len(os.sched_getaffinity(0))} cores, Python "
        f"{platform.python_version()}; runs interleaved, medians of {args.runs}; a shared machine, its load average "
        f"{os.getloadavg()[0]:.1f} at the end: the real-time factors are mostly the neighbours').",
        "",
        "| | bench process CPU per sim s | writer process CPU per sim s | real-time factor |",
        "| --- | ---: | ---: | ---: |",
        f"| `agv sil run {args.scenario}` | {p_cpu * 1000:.0f} ms | - | {p_rtf:.2f} |",
        f"| the same with `--mcap` | {r_cpu * 1000:.0f} ms ({r_cpu / p_cpu:.2f} x) | {w_cpu * 1000:.0f} ms | "
        f"{r_rtf:.2f} |",
        "",
        f"Log: {last['size_mb']:.1f} MB, {last['messages']} messages for {last['sim_s']:.1f} s simulated "
        f"({last['messages'] / last['sim_s']:.0f} messages per simulated second, LZ4 chunks). Summaries with and "
        f"without the log: {'identical (wall-clock fields aside)' if same else 'DIFFERENT'}.",
    ])
    print(body)
    if args.write:
        print(f"updated {write_section('mcap-overhead', 'MCAP recording cost', body)}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
