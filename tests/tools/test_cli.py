"""The `agv` command as a user runs it: a SIL run producing its run folder, clear errors for bad
input, and the fleet daemon surviving SIGKILL with its tasks (SQLite)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.report import deterministic_part
from hil.scenario import LAYOUTS_DIR, SCENARIOS_DIR
from interfaces.zenoh_transport import free_loopback_endpoint

AGV = [sys.executable, "-m", "tools.cli"]
ROOT = Path(__file__).resolve().parents[2]


def agv(*args: str, timeout: float = 300, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*AGV, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout, check=False,
                          env=None if env is None else {**os.environ, **env})


def test_help_lists_the_subcommands() -> None:
    result = agv("--help")
    assert result.returncode == 0
    assert "sil" in result.stdout and "fleet" in result.stdout


@pytest.mark.slow
def test_sil_run_writes_the_run_folder_and_repeats_in_another_process(tmp_path: Path) -> None:
    out = tmp_path / "run"
    # Each process hashes strings with its own seed: a result that hung on set or dict order of
    # strings would differ between these two runs.
    result = agv("sil", "run", str(SCENARIOS_DIR / "smoke.yaml"), "--out", str(out), "--quiet",
                 env={"PYTHONHASHSEED": "1"})
    assert result.returncode == 0, result.stdout + result.stderr
    again = agv("sil", "run", str(SCENARIOS_DIR / "smoke.yaml"), "--out", str(tmp_path / "again"), "--quiet",
                env={"PYTHONHASHSEED": "2"})
    assert again.returncode == 0, again.stdout + again.stderr
    first, second = (json.loads((d / "summary.json").read_text()) for d in (out, tmp_path / "again"))
    assert deterministic_part(first) == deterministic_part(second)
    assert (out / "trajectories.csv").read_bytes() == (tmp_path / "again" / "trajectories.csv").read_bytes()
    assert re.search(r"tasks done / total +2 / 2\n", result.stdout), result.stdout
    assert "real-time factor" in result.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["tasks_done"] == 2 and summary["collisions"] == 0
    assert (out / "scenario.yaml").read_text() == (SCENARIOS_DIR / "smoke.yaml").read_text()
    assert (out / "paths.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    header = (out / "trajectories.csv").read_text().splitlines()[0]
    assert header.startswith("t_s,agv,truth_x_m")
    assert (out / "fleet.sqlite").is_file()
    assert (out / "events.jsonl").read_text().count('"source": "fleet"') >= 4
    # A second run into the same folder would inherit this run's tasks: refused, nothing overwritten.
    before = (out / "summary.json").read_bytes()
    refused = agv("sil", "run", str(SCENARIOS_DIR / "smoke.yaml"), "--out", str(out), "--quiet")
    assert refused.returncode == 2 and "already holds a run" in refused.stderr
    assert (out / "summary.json").read_bytes() == before


def test_a_malformed_scenario_exits_2_naming_file_and_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text((SCENARIOS_DIR / "smoke.yaml").read_text().replace("time_limit_s: 120", "time_limit_s: -1"))
    result = agv("sil", "run", str(bad), "--out", str(tmp_path / "run"))
    assert result.returncode == 2
    assert f"{bad}: field 'scenario.time_limit_s': expected a number > 0.0, got -1" in result.stderr


def test_a_bad_endpoint_is_refused_by_the_parser() -> None:
    result = agv("fleet", "list", "--connect", "udp/127.0.0.1:7446")  # not tcp: refused before any I/O
    assert result.returncode == 2
    assert "expected tcp/<host>:<port>" in result.stderr


def test_a_client_without_daemon_times_out_clearly() -> None:
    result = agv("fleet", "list", "--connect", free_loopback_endpoint(), "--timeout", "1", timeout=60)
    assert result.returncode == 3
    assert "no fleet manager answers agv/fleet/tasks" in result.stderr


def _daemon_config(tmp_path: Path, endpoint: str) -> Path:
    config = tmp_path / "fleet.yaml"
    config.write_text(
        "daemon:\n"
        f"  layout_path: {LAYOUTS_DIR / 'small_warehouse.yaml'}\n"
        f"  db_path: {tmp_path / 'tasks.sqlite'}\n"
        f"  listen: ['{endpoint}']\n"
        "  rate_hz: 20\n"
    )
    return config


def _start_daemon(config: Path, endpoint: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen([*AGV, "fleet", "serve", "--config", str(config)], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if agv("fleet", "list", "--connect", endpoint, "--timeout", "1", timeout=60).returncode == 0:
            return proc
        assert proc.poll() is None, proc.stdout.read() if proc.stdout else "daemon exited"
    proc.kill()
    raise AssertionError("the daemon did not answer within 30 s")


def test_the_fleet_daemon_keeps_its_tasks_across_sigkill(tmp_path: Path) -> None:
    endpoint = free_loopback_endpoint()
    config = _daemon_config(tmp_path, endpoint)
    daemon = _start_daemon(config, endpoint)
    try:
        submitted = agv("fleet", "submit", "--from", "A2", "--to", "C4", "--connect", endpoint)
        assert submitted.returncode == 0, submitted.stdout + submitted.stderr
        task_id = json.loads(submitted.stdout)["task_id"]
        refused = agv("fleet", "submit", "--from", "A2", "--to", "Z9", "--connect", endpoint)
        assert refused.returncode == 1 and "Z9" in json.loads(refused.stdout)["error"]
    finally:
        os.kill(daemon.pid, signal.SIGKILL)
        daemon.wait(timeout=30)
    daemon = _start_daemon(config, endpoint)
    try:
        listed = agv("fleet", "list", "--connect", endpoint)
        tasks = json.loads(listed.stdout)
        assert [(t["task_id"], t["from_node"], t["to_node"], t["state"]) for t in tasks] == [
            (task_id, "A2", "C4", "PENDING")]
        vehicles = agv("fleet", "status", "--connect", endpoint)
        assert vehicles.returncode == 0 and json.loads(vehicles.stdout) == []
    finally:
        daemon.terminate()
        daemon.wait(timeout=30)
