"""`agv profile` and `agv profile compare`: the profile of recorded runs, and compare catching a
navigation group made 20 ms slower (the `onboard_group_delay` fault) while passing a rerun."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from hil.faults import FaultSpec
from hil.mcap_log import McapRecorder
from hil.scenario import SCENARIOS_DIR, load_scenario
from hil.sil_bench import SilBench
from tools.cli import main
from tools.profile import NOT_RECORDED, compare, load_profile, parse_threshold, tracked_metrics

RUN_S = 2.0
DELAY = FaultSpec(0, "onboard_group_delay", 0.0, "agv1", None, {"group": "navigation", "delay_ms": 20.0})
# Tolerance for a rerun on a loaded 2-core machine: a tracked p99 regresses only if it triples and grows
# by more than 12 ms; the fault adds 20 ms to every navigation run. (A lockstep run's execution times are
# compared as CPU time: on the wall clock, preemption on a loaded machine adds tens of ms to a few runs.)
TOLERANCE = ["--max-regression", "200%", "--min-delta-us", "12000", "--from-s", "0.5"]


def record(tmp: Path, name: str, delayed: bool = False) -> Path:
    scenario = load_scenario(SCENARIOS_DIR / "smoke.yaml")
    if delayed:
        scenario = replace(scenario, faults=(DELAY,))
    path = tmp / f"{name}.mcap"
    recorder = McapRecorder.for_scenario(path, scenario)
    bench = SilBench(scenario, db_path=tmp / f"{name}.sqlite", recorder=recorder)
    try:
        bench.run(until_s=RUN_S)
        summary = bench.summary()
        recorder.close(summary)
        (tmp / f"{name}.json").write_text(json.dumps(summary), encoding="utf-8")
    finally:
        bench.close()
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Path]]:
    tmp = tmp_path_factory.mktemp("profile")
    yield {"baseline": record(tmp, "baseline"), "rerun": record(tmp, "rerun"),
           "delayed": record(tmp, "delayed", delayed=True)}


def test_thresholds_parse_as_percentages() -> None:
    assert parse_threshold("10%") == pytest.approx(0.10)
    assert parse_threshold("25") == pytest.approx(0.25)
    with pytest.raises(ValueError):
        parse_threshold("-5%")


@pytest.mark.slow
def test_profile_of_a_recorded_run_has_every_section(runs: dict[str, Path], tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "profile.json"
    assert main(["profile", str(runs["baseline"]), "--json", str(out), "--plots", str(tmp_path / "plots")]) == 0
    table = capsys.readouterr().out
    assert "wheel_loop" in table and "policy inference latency: not recorded" in table
    profile: dict[str, Any] = json.loads(out.read_text(encoding="utf-8"))
    agv = profile["agvs"]["agv1"]
    wheel = agv["rate_groups"]["wheel_loop"]
    assert wheel["execution_us"]["count"] == RUN_S * 200  # t = 0 up to 3 s (exclusive), at 200 Hz
    e = wheel["execution_us"]
    assert 0 < e["p50"] <= e["p99"] <= e["p99_9"] <= e["max"]
    assert wheel["period_error_us"]["max"] == 0.0  # the lockstep clock is exact
    assert agv["can_bus"]["load_percent"] > 5 and agv["can_bus"]["per_id"]["0x080"]["count"] > 0
    assert agv["zenoh"]["order"]["count"] >= 1 and agv["zenoh"]["state"]["count"] >= 1
    # From the order's delivery onboard to the first torque: within a few wheel-loop periods.
    assert agv["end_to_end"]["count"] >= 1 and 0 < agv["end_to_end"]["p50"] < 50
    assert {p.name for p in (tmp_path / "plots").glob("*.png")} == {
        "profile_execution_time.png", "profile_period_error.png", "profile_can_load.png"}
    # The same run from its summary: the histograms' figures, what only the log holds not recorded.
    from_summary, _ = load_profile(runs["baseline"].with_suffix(".json"))
    assert from_summary["agvs"]["agv1"]["end_to_end"] == NOT_RECORDED
    assert from_summary["agvs"]["agv1"]["rate_groups"]["wheel_loop"]["execution_us"]["count"] == e["count"]


@pytest.mark.slow
def test_compare_catches_the_20_ms_navigation_delay_and_passes_a_rerun(
        runs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    base, rerun, delayed = (str(runs[k]) for k in ("baseline", "rerun", "delayed"))
    assert main(["profile", "compare", base, rerun, *TOLERANCE]) == 0, capsys.readouterr().out
    capsys.readouterr()
    assert main(["profile", "compare", base, delayed, *TOLERANCE]) == 1
    printed = capsys.readouterr().out
    assert "REGRESSION agv1.navigation.execution_cpu_p99_us" in printed  # the busy 20 ms: CPU time too
    assert "agv2.navigation" not in printed  # the fault is agv1's
    # From the summaries alone (the onboard histograms), the default 10 % threshold catches it too.
    a, b = load_profile(runs["baseline"].with_suffix(".json"))[0], load_profile(runs["delayed"].with_suffix(".json"))[0]
    regressions, _ = compare(a, b, parse_threshold("10%"), 12_000)
    assert any(r.startswith("agv1.navigation.execution_p99_us") for r in regressions)
    assert tracked_metrics(b)["agv1.navigation.execution_p99_us"] >= 20_000
