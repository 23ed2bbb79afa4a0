"""The real-time bench as separate processes on loopback: `agv plant serve`, `agv onboard run`,
`agv fleet serve` (and `agv zenoh router`), CAN over the agv_tcp hub, Zenoh over plain sessions."""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh

from fleet_manager import daemon
from hil.scenario import LAYOUTS_DIR
from interfaces.zenoh_transport import free_loopback_endpoint

REPO = Path(__file__).resolve().parents[2]
AGV = Path(sys.executable).with_name("agv")
ONBOARD_S = 11.0
MIN_DISTANCE_M = 3.0  # in the ~10 s after the order (P1 towards A2 at up to 1 m/s); it faulted after 0.3-0.7 m
# SCHED_FIFO where allowed (falls back to normal priority with a warning): on a machine shared with other
# work a normal-priority process is preempted for tens of ms, and a drive faults after 50 ms without SYNC.
RT = ("--rt-priority", "10")

SCENARIO = """\
scenario:
  name: realtime_test
  layout: small_warehouse
  vehicle: mx1
  seed: 3
  time_limit_s: 600
  agvs:
    - {serial: agv1, start_node: P1}
  tasks:
    - {from: A2, to: B2, release_s: 0.5}
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _agv(*args: str, log: Path) -> subprocess.Popen[bytes]:
    out = log.open("wb")
    # The installed `agv` script: `python -m tools.cli` from the repository root would find the root's stale
    # agv_stack.egg-info first, whose entry points predate agv_tcp.
    return subprocess.Popen([str(AGV), *args], cwd=REPO, stdout=out,
                            stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})


@contextmanager
def _processes() -> Iterator[list[subprocess.Popen[bytes]]]:
    procs: list[subprocess.Popen[bytes]] = []
    try:
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


def _stop(p: subprocess.Popen[bytes]) -> int:
    p.send_signal(signal.SIGTERM)
    return p.wait(timeout=15)


def _fleet_config(tmp: Path, listen: list[str], connect: list[str], auto_resume: bool = False) -> Path:
    path = tmp / "fleet.yaml"
    path.write_text(json.dumps({"daemon": {
        "layout_path": str(LAYOUTS_DIR / "small_warehouse.yaml"), "db_path": str(tmp / "fleet.sqlite"),
        "listen": listen, "connect": connect, "rate_hz": 10.0},
        **({"fleet": {"auto_resume": {}}} if auto_resume else {})}), encoding="utf-8")
    return path


def _check_run(tmp: Path, fleet_tasks: list[dict[str, object]], drove: bool = True) -> None:
    onboard = json.loads((tmp / "onboard.json").read_text())
    plant = json.loads((tmp / "plant.json").read_text())
    agv = onboard["agvs"]["agv1"]
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in sorted(tmp.glob("*.log")))
    # The drives booted over the TCP bus: the master reached operation and exchanged PDOs all run long.
    assert agv["can_frames_received"] > 4000, logs
    assert agv["can_bus"]["per_id"]["0x181"]["count"] > 1000  # TPDO1 of drive 1, on every SYNC
    assert agv["mode"] != "BOOT", logs
    # The order came over Zenoh and the vehicle drove along it in the plant.
    assert agv["orders_accepted"] >= 1, logs
    if drove:
        # It drove its task, not a few wheel turns before a fault: the wheels held the floor (no oscillation
        # that the EKF calls slip), so no localization error and no latched fault, and it went metres.
        assert plant["agvs"]["agv1"]["distance_driven_m"] > MIN_DISTANCE_M, logs
        assert agv["mode"] != "FAULT", (agv["errors"], logs)
        assert not [e for e in agv["errors"] if e.startswith("localization")], (agv["errors"], logs)
        assert agv["estimator"]["slip_time_s"] < 0.1 * ONBOARD_S, agv["estimator"]
    assert any(t["vehicle"] == "agv1" for t in fleet_tasks), fleet_tasks
    # Both ended on SIGTERM / their duration and wrote the summary with onboard/timing.py's figures.
    assert onboard["ended_by"] == "duration" and plant["ended_by"] == "stopped"
    wheel = onboard["timing"]["onboard_rate_groups"]["agv1"]["wheel_loop"]
    assert wheel["count"] > 0.8 * ONBOARD_S * 200
    assert plant["can_hub"]["garbage_bytes"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("navigation", ["follower", "policy"])
def test_plant_onboard_and_fleet_as_three_processes(tmp_path: Path, navigation: str) -> None:
    """The route follower drives, or ("policy") the hybrid deciding in its own process. A run that ends in a
    fault that a stall of this VM explains is run once more, every check as strict: the host stalls every
    process for 20-100 ms now and then (docs/realtime.md), and an 11 s run catches one about once in ten.
    Explained: timeout faults only, or drive faults (their SYNC watchdog, 50 ms) with a stall of at least
    STALL_EXPLAINS_DRIVE_FAULT_MS in the plant's or the onboard's record."""
    for attempt in range(2):
        run = tmp_path / f"attempt{attempt}"
        run.mkdir()
        tasks = _three_processes(run, navigation)
        agv = json.loads((run / "onboard.json").read_text())["agvs"]["agv1"]
        if attempt == 0 and agv["mode"] == "FAULT" and _a_stall_explains(run, agv["errors"]):
            continue
        _check_run(run, tasks)
        break
    if navigation == "policy":
        nav = agv["navigation_policy"]
        process = nav["decision_process"]
        # Decided in a process of its own (onboard/nav_decision.py), one real-time priority below the wheel loop's.
        assert nav["decision"] == "process" and process["failure"] is None, nav
        assert process["priority"] in ("SCHED_FIFO 9", "normal (SCHED_OTHER)"), nav
        assert nav["inferences"] > 20 and nav["exceptions"] == 0 and nav["guard"]["steps"] > 20, nav


STALL_EXPLAINS_DRIVE_FAULT_MS = 40.0  # with the drives' 50 ms SYNC watchdog, the cycle around a stall


def _a_stall_explains(run: Path, errors: list[str]) -> bool:
    if all(e.endswith("Timeout") for e in errors):
        return True
    if not all(e.endswith("Timeout") or e == "driveFault" for e in errors):
        return False
    largest = [st["excess_ms"] for name in ("onboard", "plant")
               for st in json.loads((run / f"{name}.json").read_text())["timing"]["realtime_scheduler"]["stalls"]
               ["largest"]]
    return max(largest, default=0.0) >= STALL_EXPLAINS_DRIVE_FAULT_MS


def _three_processes(tmp_path: Path, navigation: str, *, duration_s: float = ONBOARD_S, auto_resume: bool = False,
                     plant_stall: tuple[float, float] | None = None) -> list[dict[str, object]]:
    """Fleet, plant and onboard for `duration_s`; with `plant_stall` (after_s, for_s) the plant process is
    stopped (SIGSTOP) `for_s` long, `after_s` after the onboard process was launched."""
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(SCENARIO + ("" if navigation == "follower" else
                                    "  navigation: {mode: policy, weights: nav_sac_residual, budget_ms: 100}\n"))
    fleet_ep = free_loopback_endpoint()
    can = f"agv_tcp:127.0.0.1:{_free_port()}"
    with _processes() as procs:
        procs.append(fleet := _agv("fleet", "serve", "--config",
                                   str(_fleet_config(tmp_path, [fleet_ep], [], auto_resume=auto_resume)),
                                   log=tmp_path / "fleet.log"))
        procs.append(plant := _agv("plant", "serve", "--scenario", str(scenario), "--can", can, "--fleet", fleet_ep,
                                   *RT, "--summary", str(tmp_path / "plant.json"), log=tmp_path / "plant.log"))
        onboard = _agv("onboard", "run", "--can", can, "--zenoh", fleet_ep, "--agv-id", "agv1", "--scenario",
                       str(scenario), "--duration-s", str(duration_s), *RT, "--summary", str(tmp_path / "onboard.json"),
                       log=tmp_path / "onboard.log")
        procs.append(onboard)
        if plant_stall is not None:
            time.sleep(plant_stall[0])
            plant.send_signal(signal.SIGSTOP)
            time.sleep(plant_stall[1])
            plant.send_signal(signal.SIGCONT)
        tasks = _watch_tasks(fleet_ep, onboard, tmp_path)
        assert _stop(plant) == 0
        assert _stop(fleet) == 0
    return tasks


STALL_AFTER_LAUNCH_S = 8.0  # the onboard process is up and the vehicle on its way by then
STALL_S = 0.15
STALLED_RUN_S = 18.0


@pytest.mark.slow
def test_a_stalled_plant_faults_the_vehicle_the_fleet_resumes_it_and_it_drives_on(tmp_path: Path) -> None:
    """The plant process stopped for 150 ms (SIGSTOP: the VM stalls of docs/realtime.md, on demand): the
    drives miss their SYNCs and fault, the master misses their PDOs; the fleet's auto_resume (decision 77)
    resumes the vehicle and it drives on, its wheel loop stable: the physics clock stayed on the release
    grid across the skipped steps (before, it fell 154 ms behind and the wheels oscillated at full torque),
    and the EKF ends the quick stop's skid once the vehicle stands. A VM stall of its own may fault the
    vehicle again: each trip must be resumed the same way. One too late in the run to see its resume gets
    the run once more."""
    for attempt in range(2):
        run = tmp_path / f"attempt{attempt}"
        run.mkdir()
        _three_processes(run, "follower", duration_s=STALLED_RUN_S, auto_resume=True,
                         plant_stall=(STALL_AFTER_LAUNCH_S, STALL_S))
        agv = json.loads((run / "onboard.json").read_text())["agvs"]["agv1"]
        trips = [t for t, name, how in agv["supervisor_events"] if how == "trip" and name == "drive"]
        if attempt == 0 and trips and trips[-1] > STALLED_RUN_S - 3.0:
            continue
        break
    events = agv["supervisor_events"]
    plant = json.loads((run / "plant.json").read_text())
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in sorted(run.glob("*.log")))
    assert trips, (events, logs)
    resumed = [t for t, name, how in events if how == "resume" and name == "drive"]
    for trip in trips:  # the fleet's after_s, then the next state shows it healthy
        assert any(1.0 <= t - trip < 3.0 for t in resumed), (trip, events)
    assert agv["mode"] in ("AUTO", "IDLE"), (agv["errors"], events)
    assert not [e for e in agv["errors"] if e.startswith("localization")], (agv["errors"], events)
    # The quick stop's skid (~0.5 s) and the restart, not an oscillation (23 s before the physics clock's
    # fix) nor a skid the EKF never ends (10 s, slip_max_s, before the rest rule).
    assert agv["estimator"]["slip_time_s"] < 2.0 * len(trips), agv["estimator"]
    # The stall in the plant's own record (its clock), and the metres driven from 3 s after it.
    stall = plant["timing"]["realtime_scheduler"]["stalls"]["largest"][0]
    assert stall["excess_ms"] > 0.8 * STALL_S * 1e3, stall
    skipped = plant["timing"]["realtime_scheduler"]["groups"]["physics"]["skipped_releases"]
    assert skipped > 50, skipped  # past the catch-up limit: the case the physics clock must survive
    after = [(x, y) for t, x, y, _ in plant["trajectories"]["agv1"] if t >= stall["t_s"] + 3.0]
    drove_m = sum(math.dist(a, b) for a, b in itertools.pairwise(after))
    assert drove_m > 2.0, (drove_m, events)


@pytest.mark.slow
def test_onboard_and_fleet_reach_each_other_only_through_a_router(tmp_path: Path) -> None:
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(SCENARIO)
    router_ep = free_loopback_endpoint()
    can = f"agv_tcp:127.0.0.1:{_free_port()}"
    with _processes() as procs:
        procs.append(router := _agv("zenoh", "router", "--listen", router_ep, log=tmp_path / "router.log"))
        # Neither the fleet manager nor the vehicle listens: the router is the only way between them (the
        # vehicle is the router's client; the fleet manager a peer connected to it).
        procs.append(fleet := _agv("fleet", "serve", "--config", str(_fleet_config(tmp_path, [], [router_ep])),
                                   log=tmp_path / "fleet.log"))
        procs.append(plant := _agv("plant", "serve", "--scenario", str(scenario), "--can", can, "--fleet",
                                   router_ep, *RT, "--summary", str(tmp_path / "plant.json"),
                                   log=tmp_path / "plant.log"))
        onboard = _agv("onboard", "run", "--can", can, "--zenoh", router_ep, "--zenoh-mode", "client",
                       "--agv-id", "agv1", "--scenario",
                       str(scenario), "--duration-s", str(ONBOARD_S), *RT, "--summary", str(tmp_path / "onboard.json"),
                       log=tmp_path / "onboard.log")
        procs.append(onboard)
        tasks = _watch_tasks(router_ep, onboard, tmp_path, check_star=True)
        assert _stop(plant) == 0
        assert _stop(fleet) == 0
        assert _stop(router) == 0
    # What crosses the router is checked (state to the fleet, the order to the vehicle), not the driving: the
    # three-process test covers that, and a fourth process on two loaded cores makes a 20 ms PDO gap likelier.
    _check_run(tmp_path, tasks, drove=False)


def _watch_tasks(endpoint: str, onboard: subprocess.Popen[bytes], tmp: Path,
                 check_star: bool = False) -> list[dict[str, object]]:
    """The fleet manager's tasks, polled while the vehicle runs (a client session of its own); the
    assignments seen on the way. With `check_star`, the client sees the router and no peer."""
    seen: list[dict[str, object]] = []
    deadline = time.monotonic() + 10.0
    while True:  # the fleet manager (or router) may still be starting
        try:
            client = zenoh.open(_client_config(endpoint))
            break
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    with client:
        while onboard.poll() is None:
            tasks = daemon.list_tasks_remote(endpoint, timeout_s=10.0, session=client)
            seen += [t for t in tasks if t.get("vehicle")]
            if check_star:
                assert len(client.info.routers_zid()) == 1 and not client.info.peers_zid()
            time.sleep(0.5)
    assert onboard.wait(timeout=ONBOARD_S + 20) == 0, (tmp / "onboard.log").read_text()
    return seen


def _client_config(endpoint: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return conf
