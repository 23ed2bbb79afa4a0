"""onboard/nav_node.py: the observation it builds, its 10 Hz decisions, the budget and exception fallback to
the route follower, loading errors at construction, the scenario's `navigation:` section, and a short
lockstep SIL run with the shipped holonomic policy."""

from __future__ import annotations

import datetime as dt
import math
import time
from pathlib import Path

import can
import numpy as np
import numpy.typing as npt
import pytest
import torch

from hil.scenario import DEFAULT_SCENARIO, SCENARIOS_DIR, load_scenario
from hil.sil_bench import SilBench
from interfaces.config_loading import ConfigError
from interfaces.transport import SIM_EPOCH_UTC
from interfaces.vehicle import load_vehicle
from interfaces.zenoh_transport import ZenohTransport, free_loopback_endpoint, open_session
from onboard.nav_guard import GuardConfig
from onboard.nav_node import NAV_POLICY_INFO_TYPE, POLICY_PERIOD_US, NavigationConfig, NavNode, Policy
from onboard.nav_policy import (
    ActionLimits,
    Actor,
    NavPolicy,
    PolicyLoadError,
    action_limits,
    build_observation,
    build_residual_observations,
    load_policy,
    obs_dim,
    residual_twist,
    save_policy,
)
from onboard.route_follower import RouteFollower, Waypoint
from onboard.static_map import StaticMap
from onboard.vehicle_computer import OnboardComputer, OnboardConfig

REPO = Path(__file__).resolve().parents[2]
WEIGHTS = REPO / "models" / "nav_sac_holonomic.pt"
SPEC = load_vehicle()
NAV_PERIOD_US = POLICY_PERIOD_US // 2


def scan() -> list[float | None]:
    ranges: list[float | None] = [6.0 + 0.1 * i for i in range(24)]
    ranges[0] = None  # no return
    ranges[5] = 0.02  # below range_min_m
    ranges[12] = 1.5  # a shelf ahead
    return ranges


POSE = (2.0, 3.0, math.pi / 2)
VELOCITY = (0.4, -0.1, 0.2)
GOAL = (-1.0, 7.0)
STOP = (-1.0, 12.0)


def follower_twist() -> tuple[float, float, float]:
    """The classical follower's twist at POSE along a path through GOAL to STOP."""
    follower = RouteFollower(SPEC.limits)
    follower.set_path([Waypoint(POSE[0], POSE[1], None), Waypoint(*GOAL, None), Waypoint(*STOP, None)])
    return follower.command(*POSE)


def policy_node(budget_ms: float = 100.0, policy: Policy | None = None) -> NavNode:
    config = NavigationConfig(mode="policy", weights=WEIGHTS, budget_ms=budget_ms)
    return NavNode(config, SPEC, policy)


class SlowPolicy:
    """The shipped policy, slowed past the budget (a contended core, a page fault, a GC pause)."""

    def __init__(self, inner: NavPolicy, sleep_s: float) -> None:
        self.inner, self.sleep_s, self.act = inner, sleep_s, inner.act

    def twist(self, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]:
        time.sleep(self.sleep_s)
        return self.inner.twist(obs)


class FailingPolicy:
    def __init__(self, act: ActionLimits) -> None:
        self.act = act

    def twist(self, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]:
        raise RuntimeError("injected inference failure")


def test_the_observation_is_nav_policys_and_carries_the_command_sent() -> None:
    node = policy_node()
    act = node.policy.act
    expected = build_observation(scan(), POSE, VELOCITY, GOAL, (0.0, 0.0, 0.0), SPEC.scanner, act)
    np.testing.assert_array_equal(node.observation(scan(), POSE, VELOCITY, GOAL, follower_twist()), expected)
    sent = node.command(0, scan(), POSE, VELOCITY, GOAL, STOP, follower_twist())
    # The policy's own twist, not the follower's; the next observation holds it as the previous command.
    assert node.inferences == 1 and node.fallbacks == 0
    np.testing.assert_allclose(sent, node.policy.twist(expected), rtol=1e-6, atol=1e-9)
    assert not np.allclose(sent, follower_twist(), atol=1e-3)
    np.testing.assert_array_equal(node.observation(scan(), POSE, VELOCITY, GOAL, follower_twist()),
                                  build_observation(scan(), POSE, VELOCITY, GOAL, sent, SPEC.scanner, act))


def test_the_residual_variant_corrects_the_followers_twist(tmp_path: Path) -> None:
    act = action_limits("residual", SPEC.limits)
    torch.manual_seed(0)
    actor = Actor(act.act_dim, obs_dim=obs_dim("residual"))
    weights = tmp_path / "residual.pt"
    save_policy(weights, actor, act, {"note": "untrained, seeded"})
    node = NavNode(NavigationConfig(mode="policy", weights=weights, variant="residual"), SPEC)
    base = follower_twist()
    obs = node.observation(scan(), POSE, VELOCITY, GOAL, base)
    expected_obs = build_residual_observations(
        build_observation(scan(), POSE, VELOCITY, GOAL, (0.0, 0.0, 0.0), SPEC.scanner, act), np.array(base), act)[0]
    np.testing.assert_array_equal(obs, expected_obs)
    sent = node.command(0, scan(), POSE, VELOCITY, GOAL, STOP, base)
    assert isinstance(node.policy, NavPolicy)
    np.testing.assert_allclose(np.array(sent), residual_twist(np.array(base), node.policy.action(obs), act), atol=1e-9)
    assert not np.allclose(sent, base, atol=1e-4)  # a correction, not the follower's twist
    actor.zero_mean_output()  # the untrained residual's start: nothing added to the follower
    save_policy(weights, actor, act, {"note": "zero"})
    zero = NavNode(NavigationConfig(mode="policy", weights=weights), SPEC)
    np.testing.assert_allclose(zero.command(0, scan(), POSE, VELOCITY, GOAL, STOP, base), base, atol=1e-12)


def _zero_residual(tmp_path: Path) -> Path:
    """A residual policy that adds nothing: the hybrid's twist is the follower's, then the guard's."""
    act = action_limits("residual", SPEC.limits)
    torch.manual_seed(0)
    actor = Actor(act.act_dim, obs_dim=obs_dim("residual"))
    actor.zero_mean_output()
    weights = tmp_path / "zero_residual.pt"
    save_policy(weights, actor, act, {"note": "zero"})
    return weights


def _person_ahead(distance_m: float) -> list[float | None]:
    """A person straight ahead, on the two beams either side of body x; nothing else in range."""
    beams = np.asarray(SPEC.scanner.beam_angles_rad())
    ranges: list[float | None] = [None] * len(beams)
    for i in np.argsort(np.abs(beams))[:2]:
        ranges[int(i)] = distance_m / math.cos(float(beams[i]))
    return ranges


def test_the_hybrid_is_guarded_and_its_choices_counted(tmp_path: Path) -> None:
    weights = _zero_residual(tmp_path)
    site = StaticMap([], (20.0, 20.0))  # an empty floor: the returns ahead are nobody the map explains
    pose, velocity, goal, stop = (10.0, 10.0, 0.0), (0.8, 0.0, 0.0), (15.0, 10.0), (18.0, 10.0)
    base = (0.8, 0.0, 0.0)
    node = NavNode(NavigationConfig(mode="policy", weights=weights), SPEC, static_map=site)
    assert node.guard is not None
    sent = [node.command(k * NAV_PERIOD_US, _person_ahead(1.2), pose, velocity, goal, stop, base) for k in range(6)]
    # 1.2 m ahead at 0.8 m/s: the proposal would not stop in time; the guard's twist is held between decisions
    assert all(math.hypot(vx, vy) < 0.5 or abs(vy) > 0.1 for vx, vy, _ in sent)
    assert sent[0] == sent[1] and node.decisions == 3
    summary = node.summary()["guard"]
    assert summary["steps"] == 3 and summary["replaced"] == 3
    assert sum(summary["choices"].values()) == 3 and summary["choices"]["proposal"] == 0
    refs = {r.reference_key: r.reference_value for r in node.information().info_references}
    assert refs["guardSteps"] == "3" and refs["guardReplaced"] == "3"
    # a clear floor: the proposal passes unchanged, counted as kept
    node.reset()
    clear = node.command(10 * POLICY_PERIOD_US, [None] * SPEC.scanner.beam_count, pose, velocity, goal, stop, base)
    np.testing.assert_allclose(clear, base, atol=1e-12)
    assert node.summary()["guard"]["choices"]["proposal"] == 1
    # the handover to the follower at the stop node is not guarded (the follower brings the vehicle to rest)
    near_stop = (17.8, 10.0, 0.0)
    assert node.command(11 * POLICY_PERIOD_US, _person_ahead(1.2), near_stop, velocity, goal, stop, base) == base
    assert node.summary()["guard"]["steps"] == 4


def test_without_a_site_map_or_with_the_guard_off_the_hybrid_drives_unguarded(tmp_path: Path) -> None:
    weights = _zero_residual(tmp_path)
    pose, velocity, goal, stop = (10.0, 10.0, 0.0), (0.8, 0.0, 0.0), (15.0, 10.0), (18.0, 10.0)
    for node in (NavNode(NavigationConfig(mode="policy", weights=weights), SPEC),
                 NavNode(NavigationConfig(mode="policy", weights=weights), SPEC,
                         static_map=StaticMap([], (20.0, 20.0)), guard=None)):
        assert node.guard is None and node.summary()["guard"] is None
        sent = node.command(0, _person_ahead(1.2), pose, velocity, goal, stop, (0.8, 0.0, 0.0))
        np.testing.assert_allclose(sent, (0.8, 0.0, 0.0), atol=1e-12)
    # the holonomic variant has no guard, map or not (the guard is the hybrid's)
    holo = NavNode(NavigationConfig(mode="policy", weights=WEIGHTS), SPEC, static_map=StaticMap([], (20.0, 20.0)),
                   guard=GuardConfig())
    assert holo.guard is None


def test_the_hybrids_guard_runs_in_the_decision_process_too(tmp_path: Path) -> None:
    """decision="process" (onboard/nav_decision.py): the guard and its tracks live in the decision process."""
    pose, velocity, goal, stop, base = (10.0, 10.0, 0.0), (0.8, 0.0, 0.0), (15.0, 10.0), (18.0, 10.0), (0.8, 0.0, 0.0)
    node = NavNode(NavigationConfig(mode="policy", weights=_zero_residual(tmp_path), decision="process"), SPEC,
                   static_map=StaticMap([], (20.0, 20.0)))
    try:
        assert node.guarded and node.guard is None
        node.command(0, _person_ahead(1.2), pose, velocity, goal, stop, base)
        assert node.decision_ready(30.0)  # a loaded machine: the decision itself takes milliseconds
        vx, vy, _ = node.command(NAV_PERIOD_US, _person_ahead(1.2), pose, velocity, goal, stop, base)
        assert math.hypot(vx, vy) < 0.5 or abs(vy) > 0.1  # 1.2 m at 0.8 m/s: the proposal would not stop in time
        guard = node.summary()["guard"]
        assert guard["steps"] == 1 and guard["replaced"] == 1
    finally:
        node.close()


def test_decisions_at_10_hz_hold_the_twist_between() -> None:
    node = policy_node()
    twists = [node.command(k * NAV_PERIOD_US, scan(), POSE, VELOCITY, GOAL, STOP, follower_twist())
              for k in range(6)]
    assert node.cycles == 6 and node.decisions == 3 and node.inferences == 3
    assert node.min_decision_interval_us == 100_000
    assert twists[0] == twists[1] and twists[2] == twists[3]
    # Within handover_m of the leg's stop node the follower drives (it brings the vehicle to rest there).
    near_stop = (STOP[0], STOP[1] - 0.3, POSE[2])
    assert node.command(6 * NAV_PERIOD_US, scan(), near_stop, VELOCITY, GOAL, STOP, (0.1, 0.0, 0.0)) == (0.1, 0.0, 0.0)
    assert node.follower_decisions == 1 and node.inferences == 3


def test_a_slow_inference_falls_back_to_the_follower_and_is_counted() -> None:
    inner = load_policy(WEIGHTS, SPEC.limits)
    node = policy_node(budget_ms=5.0, policy=SlowPolicy(inner, 0.020))
    fallback = follower_twist()
    assert node.command(0, scan(), POSE, VELOCITY, GOAL, STOP, fallback) == fallback
    # the rest of the slot stays with the follower, whose twist is fresh every cycle
    assert node.command(NAV_PERIOD_US, scan(), POSE, VELOCITY, GOAL, STOP, (0.2, 0.0, 0.0)) == (0.2, 0.0, 0.0)
    assert (node.inferences, node.budget_misses, node.exceptions, node.fallbacks) == (1, 1, 0, 1)
    summary = node.summary()
    assert summary["budget_misses"] == 1 and summary["latency_us"]["max"] >= 20_000.0
    info = node.information()
    refs = {r.reference_key: r.reference_value for r in info.info_references}
    assert info.info_type == NAV_POLICY_INFO_TYPE and refs["budgetMisses"] == "1" and refs["inferences"] == "1"
    # the same policy inside a budget it meets drives again
    node.policy = inner
    assert node.command(POLICY_PERIOD_US, scan(), POSE, VELOCITY, GOAL, STOP, fallback) != fallback
    assert node.budget_misses == 1 and node.inferences == 2


def test_an_exception_falls_back_to_the_follower_and_is_counted() -> None:
    act = load_policy(WEIGHTS, SPEC.limits).act
    node = policy_node(policy=FailingPolicy(act))
    fallback = follower_twist()
    assert node.command(0, scan(), POSE, VELOCITY, GOAL, STOP, fallback) == fallback
    assert (node.inferences, node.budget_misses, node.exceptions) == (0, 0, 1)
    assert node.last_exception == "RuntimeError: injected inference failure"
    assert node.summary()["exceptions"] == 1


def test_a_bad_weights_file_fails_at_construction_naming_it(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere.pt"
    with pytest.raises(PolicyLoadError, match=r"nowhere\.pt: no such file"):
        NavNode(NavigationConfig(mode="policy", weights=missing), SPEC)
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a torch archive")
    # The onboard computer loads it in its constructor, before any rate group runs.
    session = open_session(listen=[free_loopback_endpoint()])
    bus = can.Bus(interface="virtual", channel=f"nav-node-{time.monotonic_ns()}")
    try:
        config = OnboardConfig("agv-stack", "nav1", "m", 0.0, 0.0, 0.0, "A", has_lift=False,
                               navigation=NavigationConfig(mode="policy", weights=corrupt))
        with pytest.raises(PolicyLoadError, match=r"corrupt\.pt: corrupt or not a torch file"):
            OnboardComputer(SPEC, config, bus, ZenohTransport(session), _ZeroClock())
        follower = OnboardComputer(SPEC, OnboardConfig("agv-stack", "nav2", "m", 0.0, 0.0, 0.0, "A", has_lift=False),
                                   bus, ZenohTransport(session), _ZeroClock())
        assert follower.nav_node is None  # the default: the route follower, as before
        follower.close()
    finally:
        bus.shutdown()
        session.close()  # type: ignore[no-untyped-call]  # zenoh's stub leaves close() untyped


class _ZeroClock:
    def now_us(self) -> int:
        return 0

    def utc(self) -> dt.datetime:
        return SIM_EPOCH_UTC


def _scenario_with(tmp_path: Path, navigation: str) -> Path:
    text = (SCENARIOS_DIR / "nav_policy_smoke.yaml").read_text(encoding="utf-8")
    lines = [ln for ln in text.splitlines() if not ln.strip().startswith("navigation:")]
    path = tmp_path / "scenario.yaml"
    path.write_text("\n".join(lines).replace("layout: small_warehouse", f"layout: {SCENARIOS_DIR.parent}/layouts/"
                                             "small_warehouse.yaml") + f"\n  navigation: {navigation}\n")
    return path


def test_the_scenario_navigation_section_is_validated(tmp_path: Path) -> None:
    assert load_scenario(DEFAULT_SCENARIO).navigation.mode == "follower"
    shipped = load_scenario(SCENARIOS_DIR / "nav_policy_smoke.yaml").navigation
    assert shipped.mode == "policy" and shipped.weights == WEIGHTS and shipped.budget_ms == 100.0
    path = _scenario_with(tmp_path, "{mode: policy}")
    with pytest.raises(ConfigError, match=r"scenario\.yaml: field 'scenario\.navigation\.weights'"):
        load_scenario(path)
    path = _scenario_with(tmp_path, "{mode: policy, weights: missing.pt}")
    with pytest.raises(ConfigError, match=r"navigation\.weights'.*missing\.pt"):
        load_scenario(path)
    path = _scenario_with(tmp_path, "{mode: learned, weights: nav_sac_holonomic}")
    with pytest.raises(ConfigError, match=r"navigation\.mode'.*'follower', 'policy'"):
        load_scenario(path)
    path = _scenario_with(tmp_path, "{mode: policy, weights: nav_sac_holonomic, budget_ms: 0}")
    with pytest.raises(ConfigError, match=r"navigation\.budget_ms'"):
        load_scenario(path)


@pytest.mark.slow
def test_the_policy_drives_in_the_sil_at_10_hz_and_reports_its_latency() -> None:
    bench = SilBench(load_scenario(SCENARIOS_DIR / "nav_policy_smoke.yaml"))
    try:
        bench.run(until_s=12.0)
        summary = bench.summary()
        computer = bench.rig("agv1").computer
        assert computer.nav_node is not None
        info = computer.nav_node.information()
    finally:
        bench.close()
    nav = summary["agvs"]["agv1"]["navigation_policy"]
    assert "agvs.*.navigation_policy" in summary["wall_clock_fields"]
    # every second 20 Hz navigation cycle decides, 100 ms apart; each decision ran the policy (none fell back
    # inside a 100 ms budget, none was the follower's: a scan was there and the stop node far)
    assert nav["decisions"] >= 50 and abs(nav["cycles"] - 2 * nav["decisions"]) <= 1
    assert nav["min_decision_interval_ms"] == 100.0
    assert nav["inferences"] + nav["exceptions"] + nav["follower_decisions"] == nav["decisions"]
    assert nav["exceptions"] == 0 and nav["budget_misses"] <= 2
    lat = nav["latency_us"]
    assert 0.0 < lat["p50"] <= lat["p99"] <= lat["max"]
    assert summary["agvs"]["agv1"]["distance_driven_m"] > 0.5  # it drove under the policy
    assert summary["collisions"] == 0  # the protective field stays on top of the policy's twist
    assert info.info_type == NAV_POLICY_INFO_TYPE
