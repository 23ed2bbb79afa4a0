"""The real daemon (`agv fleet serve`, a subprocess) SIGKILLed mid-run and restarted on the same SQLite file.

50 tasks are submitted through the daemon's Zenoh queryable; three scripted VDA 5050 vehicles (real Zenoh
sessions in this process) carry them out. The daemon is killed with SIGKILL while orders are in flight; one
vehicle holds still while it is down, the others finish what they were driving. The restarted daemon must
finish every task exactly once: each task done by one vehicle, one order per task, none resent.
"""

from __future__ import annotations

import itertools
import json
import os
import random
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from test_fleet_fixtures import VehiclePeer

from fleet_manager.daemon import list_tasks_remote, submit_task_remote
from interfaces.vda5050 import ActionStatus
from interfaces.zenoh_transport import free_loopback_endpoint, open_session

ROOT = Path(__file__).resolve().parents[2]
COLS = "ABCDEFGH"  # 8 x 8 grid, 2 m apart: room for 50 distinct drop nodes
ROWS = range(1, 9)
STARTS = {"agv1": "A1", "agv2": "H8", "agv3": "A8"}
N_TASKS = 50
TICK_S = 0.01  # the vehicles step one node per tick


def _write_layout(path: Path) -> None:
    nodes = [{"id": f"{c}{r}", "position": [1.0 + 2.0 * i, 1.0 + 2.0 * (r - 1)], "theta_deg": 0.0}
             for i, c in enumerate(COLS) for r in ROWS]
    edges = [{"from": f"{c}{r}", "to": f"{c}{r + 1}"} for c in COLS for r in ROWS if r < ROWS[-1]]
    edges += [{"from": f"{a}{r}", "to": f"{b}{r}"} for a, b in itertools.pairwise(COLS) for r in ROWS]
    doc = {"layout": {"name": "restart_grid", "map_id": "restart_grid_map", "floor": {"size_m": [16.0, 16.0]},
                      "nodes": nodes, "edges": edges}}
    path.write_text(json.dumps(doc), encoding="utf-8")  # JSON is YAML


def _tasks() -> list[tuple[str, str]]:
    """Drops all distinct and never a start node: a vehicle parks where it dropped, so no task ever has to
    drop on a node another idle vehicle stands on (the dispatcher does not move idle vehicles aside)."""
    rng = random.Random(6)
    nodes = [f"{c}{r}" for c in COLS for r in ROWS]
    drops = rng.sample([n for n in nodes if n not in STARTS.values()], N_TASKS)
    return [(rng.choice([n for n in nodes if n != d]), d) for d in drops]


class Daemon:
    def __init__(self, config: Path, log_path: Path, endpoint: str) -> None:
        self.endpoint = endpoint
        self.log_path = log_path
        self.log_offset = log_path.stat().st_size if log_path.exists() else 0  # where this run's lines begin
        self._log = log_path.open("a", encoding="utf-8")
        self.proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "fleet", "serve", "--config", str(config)],
                                     cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: signal.Signals) -> None:
        if self.alive():
            os.kill(self.proc.pid, sig)
        self.proc.wait(timeout=30)
        self._log.close()


class Fleet:
    """The vehicles, ticked from the test thread, and what they saw: every order and every finished order."""

    def __init__(self) -> None:
        self.endpoints = {s: free_loopback_endpoint() for s in STARTS}
        self.peers = {s: VehiclePeer(s, node, listen=[self.endpoints[s]]) for s, node in STARTS.items()}
        self.finished: list[tuple[str, str]] = []  # (vehicle, order id) in the order the vehicles finished them
        for peer in self.peers.values():
            peer.come_online()
            peer.auto_drive = True

    def busy(self) -> list[str]:
        return [s for s, p in self.peers.items() if p.order is not None and not self._done(p)]

    @staticmethod
    def _done(peer: VehiclePeer) -> bool:
        assert peer.order is not None
        drop = f"{peer.order.order_id}-drop"
        return peer.index == len(peer.order.nodes) - 1 and peer.action_status.get(drop) == ActionStatus.FINISHED

    def tick(self) -> None:
        for serial, peer in self.peers.items():
            peer.tick()
            if peer.order is not None and self._done(peer) and (serial, peer.order.order_id) not in self.finished:
                self.finished.append((serial, peer.order.order_id))

    def run_until(self, condition: Callable[[], bool], timeout_s: float, daemon: Daemon | None) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            assert daemon is None or daemon.alive(), daemon.log_path.read_text(encoding="utf-8")[-3000:]
            assert time.monotonic() < deadline, f"not reached within {timeout_s} s"
            self.tick()
            time.sleep(TICK_S)

    def close(self) -> None:
        for peer in self.peers.values():
            peer.close()


def _states(db_path: Path) -> dict[str, int]:
    """Task counts per state, read from the daemon's file by a second connection (as a person would)."""
    db = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True)
    try:
        return dict(db.execute("SELECT state, COUNT(*) FROM tasks GROUP BY state").fetchall())
    finally:
        db.close()


def _ready(daemon: Daemon, fleet: Fleet, timeout_s: float = 30.0) -> float:
    """Seconds until the daemon answers a query (the vehicles keep ticking meanwhile)."""
    t0 = time.monotonic()
    while True:
        assert daemon.alive(), daemon.log_path.read_text(encoding="utf-8")
        assert time.monotonic() - t0 < timeout_s, "the daemon did not answer in time"
        fleet.tick()
        try:
            list_tasks_remote(daemon.endpoint, timeout_s=0.3)
            return time.monotonic() - t0
        except TimeoutError:
            continue


@pytest.fixture
def fleet() -> Iterator[Fleet]:
    f = Fleet()
    try:
        yield f
    finally:
        f.close()


def test_sigkill_with_50_pending_tasks_then_restart_completes_each_exactly_once(
    tmp_path: Path, fleet: Fleet
) -> None:
    _write_layout(tmp_path / "grid8.yaml")
    endpoint = free_loopback_endpoint()
    db_path = tmp_path / "tasks.sqlite"
    config = tmp_path / "fleet.yaml"
    # The daemon connects to the vehicles (as in a plant where the AGVs listen), so a restarted daemon
    # reaches them at once; clients reach it on its own endpoint.
    config.write_text(
        "daemon:\n  layout_path: grid8.yaml\n  db_path: tasks.sqlite\n"
        f"  listen: ['{endpoint}']\n  connect: {json.dumps(list(fleet.endpoints.values()))}\n  rate_hz: 20\n"
        "fleet:\n  order_ack_timeout_s: 1.0\n  state_timeout_s: 2.0\n",
        encoding="utf-8",
    )
    log_path = tmp_path / "daemon.log"
    first = Daemon(config, log_path, endpoint)
    second: Daemon | None = None
    try:
        _ready(first, fleet)
        # Submitted with the vehicles held still, so that all 50 are pending when the run starts.
        for peer in fleet.peers.values():
            peer.auto_drive = False
        tasks = _tasks()
        t_submit = time.monotonic()
        client = open_session(connect=[endpoint])  # one session for the 50 requests, as a program would
        try:
            ids = [submit_task_remote(endpoint, a, b, session=client)["task_id"] for a, b in tasks]
        finally:
            client.close()  # type: ignore[no-untyped-call]
        assert ids == [f"T{i:04d}" for i in range(1, N_TASKS + 1)]
        submit_s = time.monotonic() - t_submit
        assert _states(db_path).get("PENDING", 0) + _states(db_path).get("ASSIGNED", 0) == N_TASKS
        for peer in fleet.peers.values():
            peer.auto_drive = True

        # Kill once a third of the tasks is done and at least two vehicles are mid-order.
        fleet.run_until(lambda: _states(db_path).get("DONE", 0) >= 15 and len(fleet.busy()) >= 2, 60.0, first)
        first.stop(signal.SIGKILL)
        t_kill = time.monotonic()
        at_kill = _states(db_path)
        assert at_kill.get("DONE", 0) < N_TASKS and at_kill.get("ASSIGNED", 0) >= 2
        busy = fleet.busy()
        # One vehicle holds still while the daemon is down. The others drive on to the end of what was
        # released to them (their decision point, or the drop when the base reached it): the restarted
        # daemon must take those orders over, finished or not, release the rest and send none again.
        held = fleet.peers[busy[0]]
        held.auto_drive = False
        others = [fleet.peers[s] for s in busy[1:]]
        fleet.run_until(lambda: all(p.index == p.released_to() for p in others), 10.0, None)

        second = Daemon(config, log_path, endpoint)
        ready_s = _ready(second, fleet)
        held.auto_drive = True
        fleet.run_until(lambda: _states(db_path).get("DONE", 0) + _states(db_path).get("FAILED", 0) == N_TASKS,
                        60.0, second)
        recovery_s = time.monotonic() - t_kill

        listed = list_tasks_remote(endpoint)
        assert [(t["task_id"], t["from_node"], t["to_node"]) for t in listed] == [
            (i, a, b) for i, (a, b) in zip(ids, tasks, strict=True)]
        assert {t["state"] for t in listed} == {"DONE"}

        received = {s: [o.order_id for o in p.first_orders()] for s, p in fleet.peers.items()}
        all_orders = [o for orders in received.values() for o in orders]
        orders_of = {i: [o for o in all_orders if o.rsplit("-", 1)[0] == i] for i in ids}
        finished_of = {i: [o for _, o in fleet.finished if o.rsplit("-", 1)[0] == i] for i in ids}
        for t in listed:
            i = t["task_id"]
            # exactly one order per task reached a vehicle, and that one was done once, by the vehicle stored
            assert orders_of[i] == [t["order_id"]], (i, orders_of[i])
            assert finished_of[i] == [t["order_id"]], (i, finished_of[i])
            assert (t["vehicle"], t["order_id"]) in fleet.finished
        assert all(not p.instant_actions for p in fleet.peers.values())  # nothing given up, nothing cancelled

        log = log_path.read_text(encoding="utf-8")
        second_run = log[second.log_offset:]
        assert second_run.count("recovered task") == at_kill["ASSIGNED"]
        assert "Traceback" not in log
        print(f"\n{N_TASKS} submits {submit_s:.2f} s; restart: ready {ready_s:.2f} s after start; "
              f"kill -> all {N_TASKS} done {recovery_s:.2f} s; at kill {at_kill}")
    finally:
        for d in (first, second):
            if d is not None:
                d.stop(signal.SIGTERM)
