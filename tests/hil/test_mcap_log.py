"""The MCAP log of a SIL run: every channel and schema there, read back with the mcap library; each
channel's messages valid against their own schema; and recording does not change the run."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from jsonschema import Draft202012Validator
from mcap.reader import make_reader

from hil.mcap_log import RUN_METADATA, SIM_EPOCH_NS, SUMMARY_ATTACHMENT, McapRecorder
from hil.report import deterministic_part
from hil.scenario import SCENARIOS_DIR, load_scenario
from hil.sil_bench import SilBench
from interfaces.vda5050 import Topic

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
