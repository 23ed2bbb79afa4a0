"""The real-time daemon: YAML config, run_daemon in a thread, task submission over Zenoh queryables."""

from __future__ import annotations

import json
import os
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from test_fleet_fixtures import VehiclePeer, write_grid_layout

import fleet_manager
from fleet_manager.daemon import (
    DaemonConfig,
    list_tasks_remote,
    list_vehicles_remote,
    load_daemon_config,
    run_daemon,
    stations_remote,
    submit_task_remote,
)
from fleet_manager.task_store import TaskState, TaskStore
from interfaces.config_loading import ConfigError
from interfaces.zenoh_transport import free_loopback_endpoint, open_session
from tools.cli import main as agv_main


def _write_config(folder: Path, daemon: str, fleet: str = "") -> Path:
    path = folder / "fleet.yaml"
    path.write_text(f"daemon:\n{daemon}" + (f"fleet:\n{fleet}" if fleet else ""), encoding="utf-8")
    return path


@dataclass
class RunningDaemon:
    endpoint: str
    config: DaemonConfig
    stop: threading.Event
    thread: threading.Thread


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[RunningDaemon]:
    write_grid_layout(tmp_path / "layouts")
    endpoint = free_loopback_endpoint()
    (tmp_path / "conf").mkdir()
    path = _write_config(
        tmp_path / "conf",
        f"  layout_path: ../layouts/grid.yaml\n  db_path: ../db/tasks.sqlite\n"
        f"  listen: ['{endpoint}']\n  rate_hz: 20\n",
    )
    config = load_daemon_config(path)
    stop = threading.Event()
    thread = threading.Thread(target=run_daemon, args=(config, stop), name="fleet-daemon", daemon=True)
    thread.start()
    try:
        yield RunningDaemon(endpoint, config, stop, thread)
    finally:
        stop.set()
        thread.join(timeout=10.0)


def test_submit_and_list_over_zenoh_then_stop(daemon: RunningDaemon, tmp_path: Path) -> None:
    assert daemon.config.layout_path == (tmp_path / "layouts" / "grid.yaml").resolve()
    assert daemon.config.db_path == (tmp_path / "db" / "tasks.sqlite").resolve()

    reply = submit_task_remote(daemon.endpoint, "A1", "C3")
    assert reply == {"task_id": "T0001", "state": "PENDING"}
    assert submit_task_remote(daemon.endpoint, "B1", "B3", hazardous=True) == {"task_id": "T0002", "state": "PENDING"}
    refused = submit_task_remote(daemon.endpoint, "A1", "Z9")
    assert "Z9" in refused["error"]

    tasks = list_tasks_remote(daemon.endpoint)
    assert [(t["task_id"], t["from_node"], t["to_node"], t["state"], t["hazardous"]) for t in tasks] == [
        ("T0001", "A1", "C3", "PENDING", False), ("T0002", "B1", "B3", "PENDING", True)
    ]
    assert list_vehicles_remote(daemon.endpoint) == []

    daemon.stop.set()
    daemon.thread.join(timeout=5.0)
    assert not daemon.thread.is_alive()
    store = TaskStore(daemon.config.db_path)  # the task is on disk
    try:
        assert [(t.task_id, t.state, t.hazardous) for t in store.all()] == [
            ("T0001", TaskState.PENDING, False), ("T0002", TaskState.PENDING, True)]
    finally:
        store.close()


def test_client_times_out_without_a_daemon() -> None:
    t0 = time.monotonic()
    with pytest.raises(TimeoutError, match="no fleet manager answers agv/fleet/tasks"):
        list_tasks_remote(free_loopback_endpoint(), timeout_s=0.5)
    assert time.monotonic() - t0 < 3.0


def test_example_config_is_valid(tmp_path: Path) -> None:
    example = Path(fleet_manager.__file__).parent / "fleet.example.yaml"
    (tmp_path / "fleet_manager").mkdir()
    shutil.copy(example, tmp_path / "fleet_manager" / "fleet.example.yaml")
    write_grid_layout(tmp_path / "hil" / "layouts", "small_warehouse.yaml")
    config = load_daemon_config(tmp_path / "fleet_manager" / "fleet.example.yaml")
    assert config.layout_path == (tmp_path / "hil" / "layouts" / "small_warehouse.yaml").resolve()
    assert config.listen == ["tcp/127.0.0.1:7447"] and config.rate_hz == 10.0
    assert config.fleet.dispatcher == "nearest_idle" and config.fleet.max_attempts == 3
    assert (config.fleet.base_nodes, config.fleet.hazard_separation_hops, config.fleet.hazard_separation_m) == (
        3, 2, None)


@pytest.mark.parametrize(
    ("daemon_text", "fleet_text", "field"),
    [
        (
            "  layout_path: grid.yaml\n  db_path: t.sqlite\n  listen: [tcp/127.0.0.1:7447]\n  rate_hz: x\n",
            "",
            "daemon.rate_hz",
        ),
        (
            "  layout_path: missing.yaml\n  db_path: t.sqlite\n  listen: [tcp/127.0.0.1:7447]\n",
            "",
            "daemon.layout_path",
        ),
        (
            "  layout_path: grid.yaml\n  db_path: t.sqlite\n  listen: [udp/224.0.0.1:7446]\n",
            "",
            "daemon.listen[0]",
        ),
        ("  layout_path: grid.yaml\n  db_path: t.sqlite\n", "", "daemon.listen"),
        (
            "  layout_path: grid.yaml\n  db_path: t.sqlite\n  listen: [tcp/127.0.0.1:7447]\n  rate: 5\n",
            "",
            "daemon.rate",
        ),
        (
            "  layout_path: grid.yaml\n  db_path: t.sqlite\n  listen: [tcp/127.0.0.1:7447]\n",
            "  dispatcher: random\n",
            "fleet.dispatcher",
        ),
        (
            "  layout_path: grid.yaml\n  db_path: t.sqlite\n  listen: [tcp/127.0.0.1:7447]\n",
            "  max_speed_m_s: -1\n",
            "fleet.max_speed_m_s",
        ),
        (
            "  layout_path: grid.yaml\n  db_path: t.sqlite\n  listen: [tcp/127.0.0.1:7447]\n",
            "  max_attempts: 0\n",
            "fleet.max_attempts",
        ),
        (
            "  layout_path: grid.yaml\n  db_path: t.sqlite\n  listen: [tcp/127.0.0.1:7447]\n",
            "  base_nodes: 0\n",
            "fleet.base_nodes",
        ),
        (
            "  layout_path: grid.yaml\n  db_path: t.sqlite\n  listen: [tcp/127.0.0.1:7447]\n",
            "  hazard_separation_hops: 2\n  hazard_separation_m: 3.0\n",
            "fleet.hazard_separation_m",
        ),
        (
            "  layout_path: grid.yaml\n  db_path: t.sqlite\n  listen: [tcp/127.0.0.1:7447]\n",
            "  hazard_separation_m: -1\n",
            "fleet.hazard_separation_m",
        ),
        ("  layout_path: grid.yaml\n  listen: [tcp/127.0.0.1:7447]\n", "", "daemon.db_path"),
        ("  layout_path: grid.yaml\n  db_path: t.sqlite\n  listen: tcp/127.0.0.1:7447\n", "", "daemon.listen"),
    ],
)
def test_bad_config_names_file_and_field(
    tmp_path: Path, daemon_text: str, fleet_text: str, field: str
) -> None:
    write_grid_layout(tmp_path)
    path = _write_config(tmp_path, daemon_text, fleet_text)
    with pytest.raises(ConfigError) as err:
        load_daemon_config(path)
    assert err.value.field == field
    assert str(path) in str(err.value) and f"'{field}'" in str(err.value)


def _wait_for(condition: Callable[[], bool], peer: VehiclePeer, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not reached in time"
        peer.tick()
        time.sleep(0.05)


def test_daemon_drives_a_vehicle_peer_to_done(daemon: RunningDaemon) -> None:
    peer = VehiclePeer("agv1", "A1", connect=[daemon.endpoint])
    try:
        peer.come_online()

        def idle() -> bool:
            return [(v["serial_number"], v["idle"]) for v in list_vehicles_remote(daemon.endpoint)] == [
                ("agv1", True)
            ]

        _wait_for(idle, peer)
        assert submit_task_remote(daemon.endpoint, "B1", "B2")["task_id"] == "T0001"
        _wait_for(lambda: len(peer.orders_raw) == 1, peer)
        peer.auto_drive = True
        _wait_for(lambda: list_tasks_remote(daemon.endpoint)[0]["state"] == "DONE", peer)
        assert len(peer.orders_raw) == 1  # A1 B1 B2: within the base, no update needed
        (status,) = list_vehicles_remote(daemon.endpoint)
        assert status["traffic"]["held_nodes"] == ["B2"] and status["traffic"]["decision_point"] is None
        assert status["traffic"]["counters"]["reservation_overlaps"] == 0
    finally:
        peer.close()


def test_sigterm_stops_a_daemon_on_the_main_thread(tmp_path: Path) -> None:
    write_grid_layout(tmp_path)
    path = _write_config(
        tmp_path, f"  layout_path: grid.yaml\n  db_path: t.sqlite\n  listen: ['{free_loopback_endpoint()}']\n"
    )
    before = signal.getsignal(signal.SIGTERM)
    timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGTERM))
    timer.start()
    t0 = time.monotonic()
    run_daemon(load_daemon_config(path))
    assert time.monotonic() - t0 < 5.0
    assert signal.getsignal(signal.SIGTERM) is before


def test_stations_marked_broken_over_zenoh_and_the_cli(
    daemon: RunningDaemon, capsys: pytest.CaptureFixture[str]
) -> None:
    assert stations_remote(daemon.endpoint) == {"broken": {}}
    assert stations_remote(daemon.endpoint, "B2", True, "conveyor jammed") == {"broken": {"B2": "conveyor jammed"}}
    assert "'Z9'" in stations_remote(daemon.endpoint, "Z9", True)["error"]
    session = open_session(connect=[daemon.endpoint])
    try:  # a malformed request is answered with the expected shape, the daemon carries on
        replies = list(session.get("agv/fleet/stations", payload=b'{"node": "B2"}', timeout=5.0))
        assert replies[0].ok is not None and "JSON object" in replies[0].ok.payload.to_string()
    finally:
        session.close()  # type: ignore[no-untyped-call]

    connect = ["--connect", daemon.endpoint]
    assert agv_main(["fleet", "station", "A1", "--broken", "--reason", "machine down", *connect]) == 0
    assert json.loads(capsys.readouterr().out) == {"broken": {"A1": "machine down", "B2": "conveyor jammed"}}
    assert agv_main(["fleet", "station", "B2", "--repaired", *connect]) == 0
    assert json.loads(capsys.readouterr().out) == {"broken": {"A1": "machine down"}}
    assert agv_main(["fleet", "station", "B2", *connect]) == 2  # a node needs --broken or --repaired
    assert "--broken or --repaired" in capsys.readouterr().err

    assert agv_main(["fleet", "submit", "--from", "A1", "--to", "C3", *connect]) == 0
    assert json.loads(capsys.readouterr().out) == {"task_id": "T0001", "state": "PENDING"}
    assert agv_main(["fleet", "list", *connect]) == 0
    assert [(t["task_id"], t["state"]) for t in json.loads(capsys.readouterr().out)] == [("T0001", "PENDING")]
    assert agv_main(["fleet", "status", *connect]) == 0
    assert json.loads(capsys.readouterr().out) == []


def test_serve_with_a_bad_config_exits_2_naming_file_and_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "nowhere.yaml"
    assert agv_main(["fleet", "serve", "--config", str(missing)]) == 2
    assert f"{missing}: cannot be read" in capsys.readouterr().err
    write_grid_layout(tmp_path)
    path = tmp_path / "fleet.yaml"
    path.write_text("daemon:\n  layout_path: grid.yaml\n  db_path: t.sqlite\n  listen: [tcp/127.0.0.1:7447]\n"
                    "fleets: {}\n", encoding="utf-8")
    assert agv_main(["fleet", "serve", "--config", str(path)]) == 2
    assert f"{path}: field 'fleets': expected one of the known fields ['daemon', 'fleet']" in capsys.readouterr().err
    assert not (tmp_path / "t.sqlite").exists()  # refused before anything was opened
