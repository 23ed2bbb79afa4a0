"""The MCAP log of a SIL run: every channel and schema there, read back with the mcap library; each
channel's messages valid against their own schema; and recording does not change the run. The MCAP logs
of a real-time run (`agv plant serve --mcap`, `agv onboard run --mcap`): the same channels and schemas,
wall-clock times, and `agv profile` merging them into CAN latencies between the two processes."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from jsonschema import Draft202012Validator
from mcap.reader import make_reader

from hil.mcap_log import RUN_METADATA, SIM_EPOCH_NS, SUMMARY_ATTACHMENT, McapRecorder
from hil.report import deterministic_part
from hil.scenario import LAYOUTS_DIR, SCENARIOS_DIR, load_scenario
from hil.sil_bench import SilBench
from interfaces.vda5050 import Topic
from interfaces.zenoh_transport import free_loopback_endpoint
from tools.profile import load_profile

pytestmark = pytest.mark.slow

RUN_S = 3.0  # long enough for both vehicles' first order and their first torque


def run(tmp: Path, mcap: Path | None) -> dict[str, Any]:
    scenario = load_scenario(SCENARIOS_DIR / "smoke.yaml")
    recorder = None if mcap is None else McapRecorder.for_scenario(mcap, scenario)
    bench = SilBench(scenario, db_path=tmp / "fleet.sqlite", recorder=recorder)
    try:
        bench.run(until_s=RUN_S)
        summary = bench.summary()
        if recorder is not None:
            recorder.close(summary)
    finally:
        bench.close()
    return summary


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, dict[str, Any]]]:
    tmp = tmp_path_factory.mktemp("mcap")
    path = tmp / "run.mcap"
    yield path, run(tmp, path)


def test_every_channel_and_schema_is_in_the_log_and_each_message_fits_its_schema(
        recorded: tuple[Path, dict[str, Any]]) -> None:
    path, summary = recorded
    with path.open("rb") as f:
        reader = make_reader(f)
        s = reader.get_summary()
        assert s is not None and s.statistics is not None
        channels = {ch.topic: (s.schemas[ch.schema_id], cid) for cid, ch in s.channels.items()}
        counts = s.statistics.channel_message_counts
        expected = {"/tf": "foxglove.FrameTransform", "/zenoh/received": "agv.ZenohDelivery"}
        for agv in ("agv1", "agv2"):
            expected |= {f"/{agv}/can": "agv.CanFrame", f"/{agv}/ground_truth": "foxglove.PoseInFrame",
                         f"/{agv}/ekf/pose": "foxglove.PoseInFrame",
                         f"/{agv}/ekf/covariance": "agv.EkfCovarianceDiagonal",
                         f"/{agv}/rate_groups": "agv.RateGroupRun"}
            for topic in (Topic.STATE, Topic.CONNECTION, Topic.VISUALIZATION, Topic.FACTSHEET, Topic.ORDER):
                expected[f"/vda5050/{agv}/{topic.value}"] = f"vda5050.{topic.value}"
        for topic, schema_name in expected.items():
            assert topic in channels, f"no channel {topic}"
            schema, cid = channels[topic]
            assert schema.name == schema_name and schema.encoding == "jsonschema"
            assert s.channels[cid].message_encoding == "json"
            assert counts[cid] > 0, topic
        # instantActions has its schema registered although this run sent none
        assert {sc.name for sc in s.schemas.values()} >= {f"vda5050.{t.value}" for t in Topic}
        validators = {cid: Draft202012Validator(json.loads(schema.data)) for _, (schema, cid) in channels.items()}
        checked: set[str] = set()
        for _schema, channel, message in reader.iter_messages():
            if channel.topic not in checked:  # the first message of each channel
                checked.add(channel.topic)
                errors = list(validators[channel.id].iter_errors(json.loads(message.data)))
                assert not errors, f"{channel.topic}: {errors[0].message}"
        assert checked == set(channels)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta[RUN_METADATA]["clock"] == "simulated" and meta[RUN_METADATA]["agvs"] == "agv1,agv2"
        (attachment,) = [a for a in reader.iter_attachments() if a.name == SUMMARY_ATTACHMENT]
        assert json.loads(attachment.data)["agvs"]["agv1"]["can_frames"] == summary["agvs"]["agv1"]["can_frames"]


def test_can_frames_are_every_frame_with_simulated_log_times(recorded: tuple[Path, dict[str, Any]]) -> None:
    path, summary = recorded
    frames: list[dict[str, Any]] = []
    with path.open("rb") as f:
        for _s, _c, message in make_reader(f).iter_messages(topics=["/agv1/can"]):
            frame = json.loads(message.data)
            assert message.log_time == SIM_EPOCH_NS + frame["t_us"] * 1000
            frames.append(frame)
    bus = summary["agvs"]["agv1"]["can_bus"]
    assert len(frames) == bus["frames_delivered"]  # every frame that reached the other end
    assert {f["dir"] for f in frames if f["id"] == 0x080} == {"tx"}  # SYNC: from the onboard master
    assert {f["dir"] for f in frames if f["id"] == 0x181} == {"rx"}  # a drive's TPDO1
    assert all(f["dlc"] == len(f["data"]) for f in frames)
    assert max(f["t_us"] for f in frames) <= RUN_S * 1e6


def test_recording_does_not_change_the_run(recorded: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    _, with_log = recorded
    without = run(tmp_path, None)
    assert deterministic_part(with_log) == deterministic_part(without)


# -- real time -------------------------------------------------------------------------------------------

REPO = Path(__file__).resolve().parents[2]
AGV = Path(sys.executable).with_name("agv")
ONBOARD_S = 5.0
RT_SCENARIO = """\
scenario:
  name: realtime_mcap
  layout: small_warehouse
  vehicle: mx1
  seed: 3
  time_limit_s: 600
  agvs:
    - {serial: agv1, start_node: P1}
  tasks:
    - {from: A2, to: B2, release_s: 0.5}
"""


def _agv(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen([str(AGV), *args], cwd=REPO, stdout=log.open("wb"), stderr=subprocess.STDOUT,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


@pytest.fixture(scope="module")
def realtime_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, float, float]]:
    """plant, onboard and fleet as processes, the first two recording; (folder, wall start, wall end)."""
    tmp = tmp_path_factory.mktemp("rt_mcap")
    (tmp / "scenario.yaml").write_text(RT_SCENARIO, encoding="utf-8")
    fleet_ep, can = free_loopback_endpoint(), f"agv_tcp:127.0.0.1:{_free_port()}"
    (tmp / "fleet.yaml").write_text(json.dumps({"daemon": {
        "layout_path": str(LAYOUTS_DIR / "small_warehouse.yaml"), "db_path": str(tmp / "fleet.sqlite"),
        "listen": [fleet_ep], "connect": [], "rate_hz": 10.0}}), encoding="utf-8")
    scenario = str(tmp / "scenario.yaml")
    start = time.time()
    procs = [_agv(["fleet", "serve", "--config", str(tmp / "fleet.yaml")], tmp / "fleet.log"),
             _agv(["plant", "serve", "--scenario", scenario, "--can", can, "--fleet", fleet_ep,
                   "--mcap", str(tmp / "plant.mcap")], tmp / "plant.log")]
    try:
        onboard = _agv(["onboard", "run", "--can", can, "--zenoh", fleet_ep, "--agv-id", "agv1", "--scenario",
                        scenario, "--duration-s", str(ONBOARD_S), "--mcap", str(tmp / "onboard.mcap"),
                        "--summary", str(tmp / "onboard.json")], tmp / "onboard.log")
        procs.append(onboard)
        assert onboard.wait(timeout=60) == 0, (tmp / "onboard.log").read_text()[-2000:]
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in procs:
            proc.wait(timeout=20)
    yield tmp, start, time.time()


def _channels(path: Path) -> tuple[dict[str, str], dict[str, str], dict[str, int]]:
    """topic -> schema name, the `agv.run` metadata, topic -> message count; each channel's first message
    checked against its schema."""
    with path.open("rb") as f:
        reader = make_reader(f)
        s = reader.get_summary()
        assert s is not None and s.statistics is not None
        topics = {ch.topic: s.schemas[ch.schema_id].name for ch in s.channels.values()}
        counts = {s.channels[cid].topic: n for cid, n in s.statistics.channel_message_counts.items()}
        validators = {ch.id: Draft202012Validator(json.loads(s.schemas[ch.schema_id].data))
                      for ch in s.channels.values()}
        checked: set[int] = set()
        for _schema, channel, message in reader.iter_messages():
            if channel.id not in checked:
                checked.add(channel.id)
                errors = list(validators[channel.id].iter_errors(json.loads(message.data)))
                assert not errors, f"{path.name} {channel.topic}: {errors[0].message}"
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}[RUN_METADATA]
    return topics, meta, counts


def test_realtime_processes_record_the_same_channels_on_the_wall_clock(realtime_run: tuple[Path, float, float]) -> None:
    tmp, start_s, end_s = realtime_run
    plant, plant_meta, plant_counts = _channels(tmp / "plant.mcap")
    onboard, onboard_meta, onboard_counts = _channels(tmp / "onboard.mcap")
    assert plant_meta["clock"] == onboard_meta["clock"] == "wall"
    assert (plant_meta["process"], onboard_meta["process"]) == ("plant", "onboard")
    assert plant.items() >= {"/agv1/can": "agv.CanFrame", "/agv1/ground_truth": "foxglove.PoseInFrame",
                             "/tf": "foxglove.FrameTransform"}.items()
    assert onboard.items() >= {
        "/agv1/can": "agv.CanFrame", "/agv1/ekf/pose": "foxglove.PoseInFrame",
        "/agv1/ekf/covariance": "agv.EkfCovarianceDiagonal", "/agv1/rate_groups": "agv.RateGroupRun",
        "/vda5050/agv1/state": "vda5050.state", "/vda5050/agv1/order": "vda5050.order",  # sent and received
        "/zenoh/received": "agv.ZenohDelivery"}.items()
    # 50 Hz poses for the run; a rate-group record for every wheel loop.
    assert plant_counts["/agv1/ground_truth"] > 0.8 * 50 * ONBOARD_S
    assert onboard_counts["/agv1/ekf/pose"] > 0.8 * 50 * ONBOARD_S
    summary = json.loads((tmp / "onboard.json").read_text())
    # Log times are the host's wall clock, inside the run.
    with (tmp / "onboard.mcap").open("rb") as f:
        times = [m.log_time for _s, _c, m in make_reader(f).iter_messages(topics=["/agv1/can"])]
    assert start_s * 1e9 < min(times) and max(times) < end_s * 1e9
    assert len(times) <= summary["agvs"]["agv1"]["can_frames"] + summary["agvs"]["agv1"]["can_frames_received"]


def test_profile_merges_a_realtime_runs_files_into_latencies_between_the_processes(
        realtime_run: tuple[Path, float, float]) -> None:
    tmp, _, _ = realtime_run
    profile = load_profile([tmp / "plant.mcap", tmp / "onboard.mcap"])[0]
    assert profile["clock"] == "wall" and profile["processes"] == ["onboard", "plant"]
    agv = profile["agvs"]["agv1"]
    wheel = agv["rate_groups"]["wheel_loop"]
    assert wheel["execution_us"]["count"] > 0.8 * 200 * ONBOARD_S
    assert wheel["period_error_us"]["count"] == wheel["execution_us"]["count"] - 1  # the real clock's, not 0
    can = agv["can_bus"]
    tpdo, sync = can["per_id"]["0x181"], can["per_id"]["0x080"]
    assert tpdo["direction"] == "device->onboard" and sync["direction"] == "onboard->device"
    # One SYNC per wheel loop, each matched to its send; a frame crosses the hub in well under a period
    # at the median (the receiver polls at 200 Hz and 1 kHz), never before it was sent.
    assert sync["count"] >= 0.95 * wheel["execution_us"]["count"]
    for s in (tpdo, sync):
        assert 0 < s["p50_us"] < 5000 and s["p50_us"] <= s["p99_us"] <= s["max_us"]
    assert can["lost"] == 0 and can["unmatched_receipts"] == 0
    assert 5 < can["load_percent"] < 60
    order = agv["zenoh"]["order"]
    assert order["count"] >= 1 and order["sent_from"] == "header" and 0 <= order["p50"] < 100
    # From the same folder, all its files: the same profile.
    assert load_profile(tmp)[0]["agvs"]["agv1"]["can_bus"]["per_id"]["0x181"] == tpdo
