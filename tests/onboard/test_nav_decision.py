"""onboard/nav_decision.py: decisions in a decision process give the inline decision's twist one navigation
cycle later; its budget, a dead process and a bad weights file, the warm-up (the guard in the process:
tests/onboard/test_nav_node.py, beside the inline guard's tests)."""

from __future__ import annotations

import math
import multiprocessing
import os
import signal
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from interfaces.vehicle import load_vehicle
from onboard.nav_decision import POLICY_PERIOD_US, DecisionMaker, DecisionRequest, warm_before
from onboard.nav_node import NavigationConfig, NavNode
from onboard.nav_policy import PolicyLoadError, load_policy
from onboard.route_follower import RouteFollower, Waypoint

REPO = Path(__file__).resolve().parents[2]
WEIGHTS = REPO / "models" / "nav_sac_holonomic.pt"
SPEC = load_vehicle()
NAV_PERIOD_US = POLICY_PERIOD_US // 2
POSE, VELOCITY, GOAL, STOP = (2.0, 3.0, math.pi / 2), (0.4, -0.1, 0.2), (-1.0, 7.0), (-1.0, 12.0)
ANSWER_WAIT_S = 30.0  # a loaded machine: the decision itself takes well under a millisecond


def _scan() -> list[float | None]:
    ranges: list[float | None] = [6.0 + 0.1 * i for i in range(24)]
    ranges[12] = 1.5
    return ranges


def _follower_twist() -> tuple[float, float, float]:
    follower = RouteFollower(SPEC.limits)
    follower.set_path([Waypoint(POSE[0], POSE[1], None), Waypoint(*GOAL, None), Waypoint(*STOP, None)])
    return follower.command(*POSE)


def _node(decision: str, budget_ms: float = 100.0, weights: Path = WEIGHTS) -> NavNode:
    return NavNode(NavigationConfig(mode="policy", weights=weights, budget_ms=budget_ms, decision=decision), SPEC)


def test_a_process_decision_drives_from_the_next_cycle_with_the_inline_twist() -> None:
    base = _follower_twist()
    inline = _node("inline")
    expected = inline.command(0, _scan(), POSE, VELOCITY, GOAL, STOP, base)
    node = _node("process")
    try:
        assert node.decision_pid is not None and node.decision_pid != os.getpid()
        # The request goes out at the slot's first cycle; the follower drives until the result is in.
        assert node.command(0, _scan(), POSE, VELOCITY, GOAL, STOP, base) == base
        assert node.decision_ready(ANSWER_WAIT_S)
        np.testing.assert_allclose(node.command(NAV_PERIOD_US, _scan(), POSE, VELOCITY, GOAL, STOP, base), expected,
                                   rtol=1e-6, atol=1e-9)
        # held into the next slot's first cycle, which sends the next request
        held = node.command(2 * NAV_PERIOD_US, _scan(), POSE, VELOCITY, GOAL, STOP, base)
        np.testing.assert_allclose(held, expected, rtol=1e-6, atol=1e-9)
        assert node.decision_ready(ANSWER_WAIT_S)
        node.command(3 * NAV_PERIOD_US, _scan(), POSE, VELOCITY, GOAL, STOP, base)
        summary = node.summary()
        assert (summary["decisions"], summary["inferences"], summary["fallbacks"]) == (2, 2, 0)
        assert summary["decision"] == "process" and summary["decision_process"]["failure"] is None
        assert 0.0 < summary["decision_process"]["response_us"]["max"] < ANSWER_WAIT_S * 1e6
        # the decision thread's CPU time within the timed observation + forward pass: never more than it
        on_cpu, wall = summary["decision_process"]["inference_on_cpu_us"], summary["latency_us"]
        # read inside the wall span; two clocks (NTP may slew the monotonic one by up to 500 ppm)
        assert 0.0 < on_cpu["max"] <= wall["max"] * 1.001 + 1.0
    finally:
        node.close()


def test_a_process_decision_past_the_budget_leaves_the_slot_to_the_follower() -> None:
    node = _node("process", budget_ms=1e-6)  # 1 ns: no forward pass meets it
    base = _follower_twist()
    try:
        node.command(0, _scan(), POSE, VELOCITY, GOAL, STOP, base)
        assert node.decision_ready(ANSWER_WAIT_S)
        assert node.command(NAV_PERIOD_US, _scan(), POSE, VELOCITY, GOAL, STOP, base) == base
        assert (node.inferences, node.budget_misses, node.fallbacks) == (1, 1, 1)
    finally:
        node.close()


def test_a_dead_decision_process_is_detected_and_the_follower_drives() -> None:
    node = _node("process")
    base = _follower_twist()
    try:
        pid = node.decision_pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + ANSWER_WAIT_S
        t_us = 0
        while node.summary()["decision_process"]["failure"] is None and time.monotonic() < deadline:
            assert node.command(t_us, _scan(), POSE, VELOCITY, GOAL, STOP, base) == base  # never waits on it
            t_us += NAV_PERIOD_US
            time.sleep(0.01)
        failure = node.summary()["decision_process"]["failure"]
        assert failure is not None and "exited" in failure
        assert node.command(t_us + POLICY_PERIOD_US, _scan(), POSE, VELOCITY, GOAL, STOP, base) == base
        assert node.exceptions >= 1 and node.last_exception is not None and "exited" in node.last_exception
    finally:
        node.close()


def test_a_bad_weights_file_fails_the_process_start_naming_it(tmp_path: Path) -> None:
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a torch archive")
    with pytest.raises(PolicyLoadError, match=r"corrupt\.pt"):
        _node("process", weights=corrupt)
    with pytest.raises(ValueError, match="decision"):
        NavigationConfig(mode="policy", weights=WEIGHTS, decision="thread")


class _CountingPolicy:
    """The shipped policy, counting its forward passes."""

    def __init__(self) -> None:
        self.inner = load_policy(WEIGHTS, SPEC.limits)
        self.act = self.inner.act
        self.calls = 0

    def twist(self, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]:
        self.calls += 1
        return self.inner.twist(obs)


def test_the_warm_up_runs_a_forward_pass_before_the_request_is_due_and_waits_for_it() -> None:
    policy = _CountingPolicy()
    maker = DecisionMaker(WEIGHTS, 100.0, SPEC, policy)
    maker.warm_up()
    assert policy.calls == 0  # nothing to warm before the first decision
    req = DecisionRequest(1, 0, tuple(_scan()), POSE, VELOCITY, GOAL, STOP, _follower_twist(), (0.0, 0.0, 0.0), False)
    first = maker.decide(req)
    assert policy.calls == 1
    ours, theirs = multiprocessing.Pipe()
    try:
        # No request comes: the forward pass runs at due - lead, then it polls until due + lead and gives up.
        start = time.monotonic_ns()
        warm_before(ours, maker, due_ns=start + 20_000_000, lead_ns=5_000_000)
        waited_ms = (time.monotonic_ns() - start) / 1e6
        assert policy.calls == 2 and 24.0 <= waited_ms < 1000.0
        assert maker.decide(replace(req, job=2)).twist == first.twist  # the warm-up changed nothing
        # A request already waiting: no warm-up, it is taken at once.
        theirs.send("request")
        warm_before(ours, maker, due_ns=time.monotonic_ns() + 20_000_000, lead_ns=5_000_000)
        assert policy.calls == 3 and ours.recv() == "request"
    finally:
        ours.close()
        theirs.close()
