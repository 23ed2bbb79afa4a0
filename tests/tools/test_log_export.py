"""`agv log export`: one CSV per channel of a recorded run, one row per message, columns from the schema."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from hil.mcap_log import McapRecorder
from hil.scenario import SCENARIOS_DIR, load_scenario
from hil.sil_bench import SilBench
from tools.cli import main
from tools.log_export import csv_name, schema_columns


def test_schema_columns_flatten_nested_objects_and_keep_arrays_whole() -> None:
    schema = {"properties": {"t": {"type": "integer"},
                             "pose": {"type": "object", "properties": {"position": {
                                 "type": "object", "properties": {"x": {}, "y": {}}}}},
                             "errors": {"type": "array"}}}
    assert schema_columns(schema) == ["t", "pose.position.x", "pose.position.y", "errors"]
    assert csv_name("/agv1/ekf/pose") == "agv1_ekf_pose.csv"


@pytest.mark.slow
def test_export_writes_one_csv_per_channel_with_every_message(tmp_path: Path) -> None:
    scenario = load_scenario(SCENARIOS_DIR / "smoke.yaml")
    log = tmp_path / "run.mcap"
    recorder = McapRecorder.for_scenario(log, scenario)
    bench = SilBench(scenario, db_path=tmp_path / "fleet.sqlite", recorder=recorder)
    try:
        bench.run(until_s=1.5)
        recorder.close(bench.summary())
    finally:
        bench.close()
    assert main(["log", "export", str(log), "--out", str(tmp_path / "csv")]) == 0
    with log.open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics is not None
        counts = {ch.topic: summary.statistics.channel_message_counts[cid] for cid, ch in summary.channels.items()}
        first_frame = next(json.loads(m.data) for _s, _c, m in make_reader(f).iter_messages(topics=["/agv1/can"]))
    files = sorted(p.name for p in (tmp_path / "csv").glob("*.csv"))
    assert files == sorted(csv_name(t) for t in counts)
    for topic, count in counts.items():
        with (tmp_path / "csv" / csv_name(topic)).open(encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        assert len(rows) == count, topic
    with (tmp_path / "csv" / "agv1_can.csv").open(encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0])[:8] == ["log_time_ns", "publish_time_ns", "t_us", "id", "extended", "dlc", "data", "dir"]
    first = min(rows, key=lambda r: int(r["log_time_ns"]))
    assert int(first["id"]) == first_frame["id"] and json.loads(first["data"]) == first_frame["data"]
    with (tmp_path / "csv" / "agv1_ground_truth.csv").open(encoding="utf-8") as f:
        pose = next(csv.DictReader(f))
    assert {"pose.position.x", "pose.orientation.w", "timestamp.sec"} <= set(pose)
    with (tmp_path / "csv" / "vda5050_agv1_state.csv").open(encoding="utf-8") as f:
        state = next(csv.DictReader(f))
    assert state["serialNumber"] == "agv1" and json.loads(state["errors"]) is not None
