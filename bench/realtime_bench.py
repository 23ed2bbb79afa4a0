"""The real-time bench: plant, one onboard computer and the fleet manager as three processes on the wall
clock (CAN over the agv_tcp hub, Zenoh over plain sessions), and the pacing on its own.

    .venv/bin/python bench/realtime_bench.py [--duration-s 60 | --seconds 60] [--rt-priority 10] [--write]

1. Pacing alone (`--pacing-s` per setting, 0 to skip): a 200 Hz task that burns 300 us, paced by
   hil/realtime.py with spin 0 / 200 / 500 us, side by side: start lateness p50 / p99 / max and CPU.
2. The three processes for `--duration-s` on a one-vehicle scenario of small_warehouse whose tasks keep
   the vehicle driving; the wheel loop's start-to-start period error (onboard/timing.py, wall clock)
   p50 / p99 / max, its overruns (execution past the 2.5 ms deadline) and skipped releases; the Zenoh
   state latency, publisher send to an observer's receipt, from the publisher's HLC timestamp (same
   host: one clock), p50 / p99 / max.

--write replaces the "Real-time bench" section of BENCHMARKS.md (run it on a quiet machine).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from fleet_manager import daemon
from hil.mcap_log import McapRecorder
from hil.realtime import RealtimeScheduler, set_realtime_priority
from hil.scenario import LAYOUTS_DIR
from interfaces.rates import RATE_GROUPS
from interfaces.vda5050 import Topic, topic_key
from interfaces.zenoh_transport import free_loopback_endpoint, session_config
from tools.benchmarks_md import write_section

REPO = Path(__file__).resolve().parents[1]
AGV = Path(sys.executable).with_name("agv")
BURN_US = 300
SCENARIO = """\
scenario:
  name: realtime_bench
  layout: small_warehouse
  vehicle: mx1
  seed: 3
  time_limit_s: 100000
  agvs:
    - {serial: agv1, start_node: P1}
  tasks:
"""
# Back and forth between the two aisles, one task every 30 s: the vehicle keeps driving for the whole run.
TASK_PAIRS = (("A2", "B2"), ("B4", "A4"), ("A3", "B3"), ("B2", "A2"), ("A4", "B4"), ("B3", "A3"))


def _pct(values: list[float]) -> tuple[float, float, float]:
    a = np.asarray(values, dtype=float)
    if not a.size:
        return (float("nan"),) * 3  # type: ignore[return-value]
    return float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.max())


# -- 1. pacing alone ------------------------------------------------------------------------------------
def pacing(seconds: float, spins: tuple[int, ...]) -> list[dict[str, Any]]:
    rows = []
    for spin_us in spins:
        scheduler = RealtimeScheduler(RATE_GROUPS, spin_us=spin_us)

        def burn(_t: int) -> None:
            end = time.perf_counter_ns() + BURN_US * 1000
            while time.perf_counter_ns() < end:
                pass

        scheduler.add("wheel_loop", "bench", burn)
        scheduler.run(seconds)
        s = scheduler.summary()
        w = s["groups"]["wheel_loop"]
        rows.append({"spin_us": spin_us, "lateness_p50_us": w["lateness_p50_us"],
                     "lateness_p99_us": w["lateness_p99_us"], "lateness_max_us": w["lateness_max_us"],
                     "period_error_p99_us": w["period_wall_clock"]["error_p99_us"], "cpu_percent": s["cpu_percent"],
                     "releases": w["releases_run"], "skipped": w["skipped_releases"],
                     "stalls": s["stalls"]["by_cause"]})
    return rows


# -- 2. three processes ---------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class StateLatency:
    """Subscribes to the vehicle's state on a session of its own connected to the vehicle's endpoint."""

    def __init__(self, endpoint: str, key: str, mcap: Path | None = None) -> None:
        self.samples_us: list[float] = []
        # hil/mcap_log.py: each state as it reaches this observer, for `agv profile` (Zenoh state latency)
        self.recorder = None if mcap is None else McapRecorder.realtime(mcap, "observer", agvs=["agv1"])
        self.untimestamped = 0
        self._lock = threading.Lock()
        self._session = zenoh.open(session_config(connect=[endpoint]))
        self._sub = self._session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        now_s = time.time()
        ts = sample.timestamp
        if self.recorder is not None:
            self.recorder.zenoh_sample(str(sample.key_expr), sample.payload.to_bytes(), ts, "observer")
        if ts is None:
            self.untimestamped += 1
            return
        with self._lock:
            self.samples_us.append((now_s - ts.get_time().timestamp()) * 1e6)

    def close(self) -> None:
        self._sub.undeclare()  # type: ignore[no-untyped-call]
        self._session.close()  # type: ignore[no-untyped-call]
        if self.recorder is not None:
            self.recorder.close()


def _observer(endpoint: str, key: str, rt_priority: int, mcap: Path | None = None) -> StateLatency:
    """The observer's session opened on a thread at the processes' priority: Zenoh's runtime threads are
    made with this process's first session and inherit it (a fleet manager on its own host is not
    preempted by five other engineers' jobs either)."""
    made: list[StateLatency] = []

    def open_it() -> None:
        set_realtime_priority(rt_priority)
        made.append(StateLatency(endpoint, key, mcap))

    t = threading.Thread(target=open_it)
    t.start()
    t.join()
    return made[0]


def processes(duration_s: float, rt_priority: int, spin_us: int | None, out: Path,
              mcap_dir: Path | None = None, weights: str | None = None,
              nav_decision: str = "process", nav_warm_up_ms: float = 2.0,
              cpu_wakeup_latency_us: int | None = 0, auto_resume: bool = False) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    scenario = out / "scenario.yaml"
    tasks = []
    for i in range(max(1, int(duration_s // 30) + 1)):
        a, b = TASK_PAIRS[i % len(TASK_PAIRS)]
        tasks.append(f"    - {{from: {a}, to: {b}, release_s: {1 + 30 * i}}}")
    # With weights, the navigation node drives between route nodes (its inference timed on the wall clock).
    navigation = "" if weights is None else f"  navigation: {{mode: policy, weights: {weights}, budget_ms: 100}}\n"
    scenario.write_text(SCENARIO + "\n".join(tasks) + "\n" + navigation)
    fleet_ep, onboard_ep = free_loopback_endpoint(), free_loopback_endpoint()
    can = f"agv_tcp:127.0.0.1:{_free_port()}"
    fleet_cfg = out / "fleet.yaml"
    (out / "fleet.sqlite").unlink(missing_ok=True)  # a reused --out folder: the fleet manager starts with no tasks
    # auto_resume: the fleet resumes a vehicle latched by a communication fault (decision 77): a VM stall
    # that faults the vehicle then costs its seconds, not the rest of the run.
    fleet_cfg.write_text(json.dumps({"daemon": {
        "layout_path": str(LAYOUTS_DIR / "small_warehouse.yaml"), "db_path": str(out / "fleet.sqlite"),
        "listen": [fleet_ep], "connect": [], "rate_hz": 10.0},
        **({"fleet": {"auto_resume": {}}} if auto_resume else {})}))
    rt = ["--rt-priority", str(rt_priority)] + ([] if spin_us is None else ["--spin-us", str(spin_us)])
    if cpu_wakeup_latency_us is not None:
        rt += ["--cpu-wakeup-latency-us", str(cpu_wakeup_latency_us)]
    if mcap_dir is not None:
        mcap_dir.mkdir(parents=True, exist_ok=True)
    mcap = {name: [] if mcap_dir is None else ["--mcap", str(mcap_dir / f"{name}.mcap")]
            for name in ("plant", "onboard")}
    commands = {
        "fleet": ["fleet", "serve", "--config", str(fleet_cfg)],
        "plant": ["plant", "serve", "--scenario", str(scenario), "--can", can, "--fleet", fleet_ep, *rt,
                  "--summary", str(out / "plant.json"), *mcap["plant"]],
        "onboard": ["onboard", "run", "--can", can, "--zenoh", fleet_ep, "--zenoh-listen", onboard_ep, "--agv-id",
                    "agv1", "--scenario", str(scenario), "--duration-s", str(duration_s), *rt,
                    "--summary", str(out / "onboard.json"), *mcap["onboard"], "--nav-decision", nav_decision,
                    "--nav-warm-up-ms", str(nav_warm_up_ms)],
    }
    procs: dict[str, subprocess.Popen[bytes]] = {}
    observer: StateLatency | None = None
    try:
        for name in ("fleet", "plant", "onboard"):
            log = (out / f"{name}.log").open("wb")
            procs[name] = subprocess.Popen([str(AGV), *commands[name]], cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                                           env={**os.environ, "PYTHONUNBUFFERED": "1"})
            time.sleep(1.0)
        observer = _observer(onboard_ep, topic_key("agv-stack", "agv1", Topic.STATE), rt_priority,
                             None if mcap_dir is None else mcap_dir / "observer.mcap")
        if procs["onboard"].wait(timeout=duration_s + 60) != 0:
            raise RuntimeError(f"onboard run failed: {(out / 'onboard.log').read_text()[-2000:]}")
        fleet_tasks = daemon.list_tasks_remote(fleet_ep, timeout_s=10.0)  # what the fleet manager saw done
    finally:
        if observer is not None:
            observer.close()
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs.values():
            p.wait(timeout=20)
    onboard = json.loads((out / "onboard.json").read_text())
    plant = json.loads((out / "plant.json").read_text())
    wheel = onboard["timing"]["onboard_rate_groups"]["agv1"]["wheel_loop"]
    sched = onboard["timing"]["realtime_scheduler"]
    assert observer is not None
    return {"onboard": onboard, "plant": plant, "wheel": wheel, "wheel_sched": sched["groups"]["wheel_loop"],
            "onboard_cpu_percent": sched["cpu_percent"],
            "plant_cpu_percent": plant["timing"]["realtime_scheduler"]["cpu_percent"],
            "state_latency_us": _pct(observer.samples_us), "state_messages": len(observer.samples_us),
            "state_untimestamped": observer.untimestamped, "command": commands,
            "tasks_done": len({t.get("task_id") for t in fleet_tasks if t.get("state") == "DONE"}),
            "tasks_known": len({t.get("task_id") for t in fleet_tasks})}


def _faults_line(agv: dict[str, Any], duration_s: float, auto_resume: bool) -> str:
    """The run's faults as the supervisor saw them: each latched trip, and whether the fleet's resume ended it."""
    events = agv.get("supervisor_events", [])
    trips = [(t, name) for t, name, how in events if how in ("trip", "escalate")]
    resumes = [t for t, _, how in events if how == "resume"]
    modes = agv.get("mode_time_s", {})
    policy = "auto_resume on: the fleet resumes communication faults" if auto_resume else "auto_resume off"
    if not trips:
        return f"Faults: none ({policy})."
    first = ", ".join(f"{name} at {t:.1f} s" for t, name in trips[:8]) + (" ..." if len(trips) > 8 else "")
    return (f"Faults: {len(trips)} watchdog trips ({first}); {len(resumes)} cleared by a resume ({policy}); time in "
            f"FAULT {modes.get('FAULT', 0.0):.1f} s and re-enabling (BOOT) {modes.get('BOOT', 0.0):.1f} s of "
            f"{duration_s:g} s, AUTO {modes.get('AUTO', 0.0):.1f} s, IDLE {modes.get('IDLE', 0.0):.1f} s.")


def _fleet_link_line(phases: dict[str, Any]) -> str:
    """The fleet link's runs by phase (onboard/timing.PhaseTimer), and where its slowest run went."""
    parts = [f"{name} p99 {v['p99_us']:.0f} / max {v['max_us']:.0f}" for name, v in phases.items()
             if name != "slowest_run"]
    line = "Fleet link by phase (us): " + "; ".join(parts) + "."
    slow = phases.get("slowest_run")
    if slow:
        where = ", ".join(f"{name} {v['wall_us'] / 1e3:.2f} ms (CPU {v['cpu_us'] / 1e3:.2f})"
                          for name, v in slow["phases"].items())
        line += f" Its slowest run, {slow['total_us'] / 1e3:.2f} ms at {slow['at_s']:.1f} s: {where}."
    return line


def _pacing_thread(prio: int, seconds: float, result: list[list[dict[str, Any]]]) -> None:
    policy = set_realtime_priority(prio)  # this thread only
    rows = pacing(seconds, (0, 200, 500))
    for row in rows:
        row["policy"] = policy
    result.append(rows)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", "--seconds", dest="duration_s", type=float, default=60.0,
                        help="how long the vehicle runs (s)")
    parser.add_argument("--rt-priority", type=int, default=10,
                        help="SCHED_FIFO priority of plant and onboard (0: normal)")
    parser.add_argument("--spin-us", type=int, help="override the processes' spin (default: theirs)")
    parser.add_argument("--pacing-s", type=float, default=10.0, help="seconds per pacing setting (0: skip)")
    parser.add_argument("--out", type=Path, help="run folder (default: a temporary one)")
    parser.add_argument("--write", action="store_true", help="rewrite BENCHMARKS.md's Real-time bench section")
    parser.add_argument("--navigation-weights", metavar="NAME", help="drive with the navigation node and these "
                        "weights (a name in models/, e.g. nav_sac_residual): policy inference on the wall clock")
    parser.add_argument("--nav-decision", choices=("process", "inline"), default="process",
                        help="with --navigation-weights: where the policy decides (agv onboard run --nav-decision)")
    parser.add_argument("--nav-warm-up-ms", type=float, default=2.0,
                        help="with --navigation-weights: agv onboard run --nav-warm-up-ms (0: off)")
    parser.add_argument("--cpu-wakeup-latency-us", type=int, default=0, metavar="US",
                        help="plant and onboard hold /dev/cpu_dma_latency at US (default 0, as cyclictest: no CPU "
                        "halts while they run; -1: leave the idle states alone)")
    parser.add_argument("--no-auto-resume", action="store_true", help="the fleet leaves a faulted vehicle faulted "
                        "(default: it resumes communication faults, fleet_manager/auto_resume.py, decision 77)")
    parser.add_argument("--mcap-dir", type=Path, help="record plant.mcap, onboard.mcap and observer.mcap here "
                        "(then: agv profile DIR/*.mcap; docs/profiling.md)")
    args = parser.parse_args()
    command = " ".join(["bench/realtime_bench.py", *sys.argv[1:]])
    load_before = os.getloadavg()
    pace: list[dict[str, Any]] = []
    if args.pacing_s > 0:
        for prio in sorted({0, args.rt_priority}):
            # In a thread of its own so that SCHED_FIFO does not stick to this process's main thread.
            result: list[list[dict[str, Any]]] = []
            t = threading.Thread(target=_pacing_thread, args=(prio, args.pacing_s, result))
            t.start()
            t.join()
            pace += result[0]
    with tempfile.TemporaryDirectory(prefix="agv-rt-") as tmp:
        r = processes(args.duration_s, args.rt_priority, args.spin_us, args.out or Path(tmp), args.mcap_dir,
                      args.navigation_weights, args.nav_decision, args.nav_warm_up_ms,
                      None if args.cpu_wakeup_latency_us < 0 else args.cpu_wakeup_latency_us,
                      auto_resume=not args.no_auto_resume)
    load_after = os.getloadavg()
    wheel, ws = r["wheel"], r["wheel_sched"]
    p = wheel["period_wall_clock"]
    overrun_pct = 100.0 * wheel["overruns"] / wheel["count"] if wheel["count"] else 0.0
    lat = r["state_latency_us"]
    agv = r["onboard"]["agvs"]["agv1"]
    lines = [
        f"Command: `.venv/bin/python {command}`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; load average "
        f"{load_before[0]:.1f} before, {load_after[0]:.1f} after (1 min); priority {r['onboard']['priority']}; "
        f"CPU wake-up latency {r['onboard'].get('cpu_wakeup_latency', 'not requested')}.",
        "",
        f"Three processes (`agv plant serve`, `agv onboard run`, `agv fleet serve`) for {args.duration_s:g} s, one "
        f"vehicle driving tasks in small_warehouse: {r['tasks_done']} of {r['tasks_known']} tasks done (fleet "
        "manager), "
        f"{agv['orders_accepted']} orders, {agv['nodes_traversed']} nodes, "
        f"{r['plant']['agvs']['agv1']['distance_driven_m']:.1f} m, final mode {agv['mode']}, errors {agv['errors']}, "
        f"EKF slip {agv['estimator']['slip_time_s']:.1f} s in {agv['estimator']['slip_events']} events; "
        f"the plant handed {r['plant']['agvs']['agv1'].get('frames_held_to_send_time', 0)} frames over at their send "
        "time rather than early (hil.realtime.SendTimeGate). "
        f"CPU: onboard {r['onboard_cpu_percent']:.0f} %, plant {r['plant_cpu_percent']:.0f} % of one core.",
        "",
        "| metric | p50 | p99 | max | goal |",
        "| --- | ---: | ---: | ---: | --- |",
        f"| wheel loop (200 Hz) period error, wall clock (us) | {p['error_p50_us']:.1f} | {p['error_p99_us']:.1f} | "
        f"{p['error_max_us']:.1f} | p99 < 1000 |",
        f"| wheel loop start lateness against its release (us) | {ws['lateness_p50_us']:.1f} | "
        f"{ws['lateness_p99_us']:.1f} | {ws['lateness_max_us']:.1f} | |",
        f"| wheel loop execution (us) | {wheel['p50_us']:.1f} | {wheel['p99_us']:.1f} | {wheel['max_us']:.1f} | |",
        f"| Zenoh state latency, send to receipt (us), {r['state_messages']} messages | {lat[0]:.0f} | {lat[1]:.0f} | "
        f"{lat[2]:.0f} | p99 < 2000 |",
        "",
        f"Wheel loop: {wheel['count']} runs, {wheel['overruns']} overruns of the 2.5 ms deadline "
        f"({overrun_pct:.3f} %, goal < 0.1 %), {p['late']} late periods, {ws['skipped_releases']} skipped releases.",
    ]
    nav = agv.get("navigation_policy")
    if isinstance(nav, dict) and nav.get("inferences"):
        nl = nav["latency_us"]
        inference_row = len(lines) - 3  # in the table, before the state latency's row
        lines[-3:-3] = [f"| policy inference, observation + forward pass (us), {nav['inferences']} calls, "
                        f"{Path(str(nav['weights'])).stem} | {nl['p50']:.0f} | {nl['p99']:.0f} | {nl['max']:.0f} | "
                        "p99 < 2000 |"]
        lines.append(f"Navigation node: {nav['budget_misses']} budget misses ({nav['budget_ms']:g} ms), "
                     f"{nav['exceptions']} exceptions, {nav['fallbacks']} fallbacks to the follower.")
        group = r["onboard"]["timing"]["onboard_rate_groups"]["agv1"]["navigation"]
        where = nav.get("decision", "inline")
        if where == "process":
            dp = nav["decision_process"]
            resp = dp["response_us"]
            cpu = dp.get("inference_on_cpu_us")
            if cpu:  # wall time less CPU time: what the preemptions by plant and wheel loop add
                lines[inference_row + 1:inference_row + 1] = [
                    f"| of which on the CPU (thread time; the rest preempted or woken late) | "
                    f"{cpu['p50']:.0f} | {cpu['p99']:.0f} | {cpu['max']:.0f} | |"]
            lines.append(f"Decisions in their own process (`--nav-decision process`, decision 67): response, request "
                         f"to result, p50 {resp['p50'] / 1e3:.2f} ms, p99 {resp['p99'] / 1e3:.2f} ms, max "
                         f"{resp['max'] / 1e3:.2f} ms; {dp['busy_slots']} slots found the previous decision still "
                         f"running; failure: {dp['failure'] or 'none'}; priority {dp['priority']}, warm-up "
                         f"{dp['warm_up_ms']:g} ms before each request. The navigation group in the wheel loop's "
                         f"process: p99 {group['p99_us']:.0f} us, max {group['max_us']:.0f} us.")
        else:
            lines.append(f"Decisions inline (`--nav-decision inline`): the navigation group, decision included, in "
                         f"the wheel loop's thread: p99 {group['p99_us']:.0f} us, max {group['max_us']:.0f} us.")
    elif args.navigation_weights is None:
        lines.append("Policy inference: not in this run (the route follower drives; --navigation-weights NAME).")
    else:
        lines.append(f"Policy inference: the navigation node made no inference ({nav!r}).")
    # After the navigation lines: those insert their table rows at a fixed distance from the end.
    lines += ["", _faults_line(agv, args.duration_s, not args.no_auto_resume)]
    phases = r["onboard"]["timing"].get("fleet_link_phases")
    if phases:
        lines.append(_fleet_link_line(phases))
    for name in ("onboard", "plant"):
        st = r[name]["timing"]["realtime_scheduler"].get("stalls")
        if st:
            causes = st["by_cause"]
            worst = st["largest"][0] if st["largest"] else None
            largest = "" if worst is None else (
                f"; the largest {worst['excess_ms']:.1f} ms ({worst['kind']}, {worst['group']}, at {worst['t_s']:.1f}"
                f" s: {worst['cause']}, runqueue {worst['runqueue_wait_ms']:.1f} ms, gc {worst['gc_ms']:.1f} ms)")
            lines.append(f"Stalls of the {name} process (a start {st['late_start_ms']:g} ms late or a run over its "
                         f"deadline; hil.realtime.Stall): {causes['backlog']} behind earlier groups, {causes['gc']} "
                         f"garbage collection, {causes['runqueue']} runqueue wait (another task had the CPU), "
                         f"{causes['compute']} compute, "
                         f"{causes['unexplained']} unexplained (neither: the hypervisor or a blocking call); host "
                         f"steal {st['host_steal_s']:.2f} s{largest}.")
    if pace:
        lines += ["", f"Pacing alone (hil/realtime.py): a 200 Hz task burning {BURN_US} us, {args.pacing_s:g} s per "
                  "row, side by side:", "",
                  "| policy | spin (us) | lateness p50 (us) | p99 | max | period error p99 (us) | CPU % | skipped | "
                  "starts 1 ms late: runqueue / unexplained |",
                  "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        lines += [f"| {row['policy']} | {row['spin_us']} | {row['lateness_p50_us']:.1f} | "
                  f"{row['lateness_p99_us']:.1f} | {row['lateness_max_us']:.1f} | {row['period_error_p99_us']:.1f} | "
                  f"{row['cpu_percent']:.1f} | {row['skipped']} | {row['stalls']['runqueue']} / "
                  f"{row['stalls']['unexplained']} |" for row in pace]
    body = "\n".join(lines)
    print(body)
    if args.write:
        # The follower's run and the policy's each keep their section: a policy run does not replace the other.
        section = ("realtime-bench", "Real-time bench") if args.navigation_weights is None else (
            "realtime-bench-policy", "Real-time bench, the navigation policy driving")
        print(f"updated {write_section(*section, body)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
