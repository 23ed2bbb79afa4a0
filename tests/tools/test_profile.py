"""`agv profile` and `agv profile compare`: the profile of recorded runs, and compare catching a
navigation group made 20 ms slower (the `onboard_group_delay` fault) while passing a rerun."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from hil.faults import FaultSpec
from hil.mcap_log import McapRecorder
from hil.realtime import RealtimeScheduler
from hil.scenario import SCENARIOS_DIR, load_scenario
from hil.sil_bench import SilBench
from interfaces.rates import RATE_GROUPS
from tools.cli import main
from tools.profile import (
    NOT_RECORDED,
    POLICY_NOTE,
    _end_to_end,
    _match,
    compare,
    format_table,
    load_profile,
    parse_threshold,
    profile_summary,
    tracked_metrics,
)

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


# -- policy inference slot (a lockstep run with the learned planner) ------------------------------------

def record_policy_run(tmp: Path, name: str, budget_ms: float) -> tuple[Path, dict[str, Any]]:
    scenario = load_scenario(SCENARIOS_DIR / "nav_policy_smoke.yaml")
    scenario = replace(scenario, navigation=replace(scenario.navigation, budget_ms=budget_ms))
    path = tmp / f"{name}.mcap"
    recorder = McapRecorder.for_scenario(path, scenario)
    bench = SilBench(scenario, db_path=tmp / f"{name}.sqlite", recorder=recorder)
    try:
        bench.run(until_s=POLICY_RUN_S)
        summary = bench.summary()
        recorder.close(summary)
    finally:
        bench.close()
    return path, summary


POLICY_RUN_S = 3.0


@pytest.mark.slow
def test_policy_inference_is_profiled_from_every_recorded_inference(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    path, summary = record_policy_run(tmp_path, "policy", 100.0)
    nav = summary["agvs"]["agv1"]["navigation_policy"]
    assert nav["inferences"] > 5, nav  # the policy drove: the order came at once, the scanner is up
    assert main(["profile", str(path), "--plots", str(tmp_path / "plots")]) == 0
    table = capsys.readouterr().out
    assert "policy inference latency: " in table and "inferences, p50" in table
    profile = load_profile(path)[0]
    inference = profile["agvs"]["agv1"]["policy_inference"]
    # One record per inference, the same count as the node's own histogram; the order statistics hold.
    assert inference["count"] == nav["inferences"]
    assert 0 < inference["p50"] <= inference["p99"] <= inference["p99_9"] <= inference["max"]
    assert inference["budget_misses"] == nav["budget_misses"] and inference["budget_ms"] == 100.0
    # The node's log histogram (bucketed) and the exact samples agree on the maximum to a bucket.
    assert inference["max"] == pytest.approx(nav["latency_us"]["max"], rel=0.2)
    assert tracked_metrics(profile)["agv1.policy_inference_p99_us"] == inference["p99"]
    assert (tmp_path / "plots" / "profile_policy_inference.png").exists()
    # A budget no inference can meet: every one is a miss (the follower drove them), and the log says so.
    tight, tight_summary = record_policy_run(tmp_path, "tight", 0.001)
    missed = load_profile(tight)[0]["agvs"]["agv1"]["policy_inference"]
    assert missed["count"] > 5 and missed["budget_misses"] == missed["count"]
    assert tight_summary["agvs"]["agv1"]["navigation_policy"]["budget_misses"] == missed["count"]


def test_a_follower_run_has_no_inference_slot_filled() -> None:
    profile = profile_summary({"agvs": {"agv1": {}}, "timing": {}}, "x")
    assert profile["agvs"]["agv1"]["policy_inference"] == POLICY_NOTE
    assert "agv1.policy_inference_p99_us" not in tracked_metrics(profile)


def test_a_real_time_summary_shows_its_stalls_by_cause() -> None:
    """A real-time scheduler's stalls (hil.realtime.RealtimeScheduler) reach the profile and its table."""
    scheduler = RealtimeScheduler(RATE_GROUPS, spin_us=200)
    runs = [0]

    def task(_now_us: int) -> None:
        runs[0] += 1
        if runs[0] == 5:
            time.sleep(0.004)  # 1.5 ms over the wheel loop's 2.5 ms deadline, blocked
    scheduler.add("wheel_loop", "test", task)
    scheduler.run(duration_s=0.1)
    summary = {"mode": "realtime", "process": "onboard", "agvs": {"agv1": {}},
               "timing": {"realtime_scheduler": scheduler.summary()}}
    profile = profile_summary(summary, "onboard.json")
    stalls = profile["stalls"]["onboard"]
    assert stalls["by_cause"]["unexplained"] >= 1
    table = format_table(profile)
    assert "onboard process: stalls" in table and "overrun" in table and "unexplained" in table


# -- end-to-end latency: the definition, on frames built for it ------------------------------------------

def _rpdo(t_us: int, node: int, torque: int) -> tuple[int, int, bytes, str]:
    return t_us, 0x200 + node, (15).to_bytes(2, "little") + torque.to_bytes(2, "little", signed=True), "tx"


def _tpdo(t_us: int, node: int, counts_s: int) -> tuple[int, int, bytes, str]:
    return t_us, 0x180 + node, (0).to_bytes(4, "little") + counts_s.to_bytes(4, "little", signed=True), "rx"


def test_end_to_end_runs_from_the_order_to_the_first_torque_that_turns_its_wheel() -> None:
    frames: list[tuple[int, int, bytes, str]] = []
    for k in range(100):  # 200 Hz for 0.5 s: standing, the holding drives dithering by +-30 per mille
        t = k * 5000
        for node in range(1, 5):
            frames.append(_rpdo(t, node, 60 if t >= 212_000 else (30 if k % 2 else -30)))
            frames.append(_tpdo(t + 400, node, 4000 if t >= 300_000 else (150 if k % 2 else -150)))
    orders = [{"received_us": 150_000}, {"received_us": 400_000}]  # one standing, one while driving
    e2e = _end_to_end(sorted(frames), orders)
    assert isinstance(e2e, dict)
    # The dither (30 per mille, its wheel never at 1000 counts/s) starts nothing; the 60 per mille sent at
    # 215 ms turns the wheels within 250 ms: 65 ms after the order.
    assert e2e["count"] == 1 and e2e["p50"] == 65.0 and e2e["arrived_while_driving"] == 1 and e2e["orders"] == 2
    # An order to a vehicle that then never moves has no end-to-end figure, and is counted as such.
    standing = [f for f in frames if f[0] < 200_000]
    assert _end_to_end(standing, orders[:1]) == {"count": 0, "orders": 1, "arrived_while_driving": 0,
                                                 "waited_on_action": 0, "never_moved": 1, "unit": "ms"}
    assert _end_to_end(sorted(frames), []) == NOT_RECORDED


def test_an_order_that_waits_for_a_running_action_is_not_a_latency() -> None:
    # Standing at a pick node: the update arrives while the pick runs, the wheels turn once it is done.
    frames: list[tuple[int, int, bytes, str]] = []
    for k in range(300):
        t = k * 5000
        for node in range(1, 5):
            frames.append(_rpdo(t, node, 60 if t >= 1_200_000 else 0))
            frames.append(_tpdo(t + 400, node, 4000 if t >= 1_250_000 else 0))
    orders = [{"received_us": 150_000}]
    picking = [(100_000, True), (1_190_000, False)]  # the last state before the order shows the pick
    e2e = _end_to_end(sorted(frames), orders, picking)
    assert isinstance(e2e, dict) and e2e["count"] == 0 and e2e["waited_on_action"] == 1
    # The same order with the pick already done is a latency, from the order to the push at 1.2 s.
    done = _end_to_end(sorted(frames), orders, [(100_000, False)])
    assert isinstance(done, dict) and done["count"] == 1 and done["p50"] == 1050.0 and done["waited_on_action"] == 0


# -- real-time CAN latency: receipts matched to sends --------------------------------------------------

def test_can_receipts_are_matched_to_their_sends_in_order_across_a_late_start_and_a_lost_frame() -> None:
    sends = [(k * 5_000_000, 0x080, b"", "tx") for k in range(100)]  # SYNC: no data, every 5 ms
    sends += [(k * 5_000_000 + 100, 0x181, bytes([k % 3]), "rx") for k in range(100)]  # data repeating
    # The receiver joins at frame 20; TPDO1 frame 60 is lost (a lost SYNC, without data, would go unseen:
    # docs/profiling.md); every frame takes 700 us, and after a stall (70-75) the receiver reads six at once.
    receipts = [(max(t + 700_000, 76 * 5_000_000 if 70 <= t // 5_000_000 <= 75 else 0), i, d, k)
                for t, i, d, k in sends if t >= 20 * 5_000_000 and not (i == 0x181 and t // 5_000_000 == 60)]
    latencies, unmatched, lost = _match(sends, receipts)
    assert unmatched == 0 and lost == 1
    stalled = [(76 - k) * 5000.0 for k in range(70, 76)]
    assert latencies[0x080] == pytest.approx([700.0] * 50 + stalled + [700.0] * 24)
    assert latencies[0x181] == pytest.approx([700.0] * 40 + [700.0] * 9 + [s - 100 / 1000 for s in stalled]
                                             + [700.0] * 24)
