"""The learned local planner onboard (issue 5): the navigation policy of `onboard/nav_policy.py` between
the route nodes of the current order, inside a time budget, with the route follower as its fallback.

Rate: the policy decides at 10 Hz, on every second cycle of the 20 Hz `navigation` rate group (a new
100 ms slot of simulated or real time starts a decision; decision 55): the policy was trained at
10 Hz with its command held between steps, so between decisions its twist is held (the residual
variant's too: the sum, as in training).

Each decision builds the observation (`nav_policy.build_observation`: the newest complete scan, the
EKF's pose and body velocity, the next route node as the goal, the twist sent at the previous decision;
the residual variant's also holds the follower's twist, which its action corrects) and runs the actor in
torch (one thread, inference mode). Observation and inference are timed together (perf_counter_ns):
past the budget (100 ms by default) or on an exception the follower's twist is used for that decision,
and the miss is counted. The follower also drives with no fresh scan, and the last `handover_m` to the
leg's stop node, where the node needs the vehicle at rest inside its deviation range (the policy was
trained to come within 0.3 m, not to stop there).

The residual (hybrid) variant's twist then passes the predictive guard (`onboard/nav_guard.py`, decision 64),
the same code as the fast environment's `HybridController`: fed each decision with the scan, the EKF's pose
and body velocity, the next and the last route node; its lane test is the protective field's (a candidate the
field would stop is not admissible). It needs the site's map (`static_map`, to tell people from shelves);
without one the hybrid drives unguarded. Its choices are counted in the summary and the state entry.

The twist goes to the motion layer in place of the follower's (`OnboardComputer.navigation`); the
supervisor's reaction and the scanner's fields act below it, in `OnboardComputer.motion`, as for the
follower.

Where the decision runs (`NavigationConfig.decision`, `onboard/nav_decision.py`, decision 67): "inline", in
this cycle, the lockstep bench's deterministic mode; or "process", in a decision process one real-time
priority below the wheel loop's: the request goes out at the slot's first cycle, and the result drives from
the first cycle that finds it in (the next one, 50 ms later), held until the next result. The real-time
`agv onboard run` uses "process".

torch is imported when a policy is loaded, not with this module: the follower (the default) runs in
processes that never pay torch's import (~1.5 s, some 300 MB).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from interfaces.vda5050 import ErrorReference, InfoLevel, Information
from interfaces.vehicle import VehicleSpec
from onboard.nav_decision import (
    DECISION_MODES,
    GUARD_ACTUATION_DELAY_S,
    POLICY_PERIOD_US,
    DecisionMaker,
    DecisionProcess,
    DecisionRequest,
    DecisionResult,
    Policy,
    Twist,
)
from onboard.nav_guard import GUARD_CHOICES, GuardConfig, NavGuard
from onboard.static_map import StaticMap
from onboard.timing import LogHistogram

__all__ = ["DEFAULT_BUDGET_MS", "DEFAULT_HANDOVER_M", "GUARD_ACTUATION_DELAY_S", "NAV_MODES", "NAV_POLICY_INFO_TYPE",
           "POLICY_PERIOD_US", "NavNode", "NavigationConfig", "Policy"]

NAV_MODES = ("follower", "policy")
DEFAULT_BUDGET_MS = 100.0  # issue 5: the hard budget of one decision
DEFAULT_HANDOVER_M = 0.5  # the follower brings the vehicle to rest at the leg's stop node
DEFAULT_WARM_UP_MS = 2.0  # decision process: caches warm and the CPU awake when the request comes (decision 67)
NAV_POLICY_INFO_TYPE = "navigationPolicy"  # state.information: inferences, misses, latency


@dataclass(frozen=True)
class NavigationConfig:
    """How the vehicle navigates between route nodes (onboard configuration `navigation:`)."""

    mode: str = "follower"  # "follower" (the classical route follower) or "policy" (the learned planner)
    weights: Path | None = None  # the policy's weights file (`agv train nav`); required for "policy"
    budget_ms: float = DEFAULT_BUDGET_MS
    variant: str | None = None  # when given, the weights file must be of this variant
    handover_m: float = DEFAULT_HANDOVER_M
    decision: str = "inline"  # where a decision runs: "inline" (lockstep) or "process" (real time; nav_decision)
    warm_up_ms: float = DEFAULT_WARM_UP_MS  # process: warm the forward pass up this long before a request is due

    def __post_init__(self) -> None:
        if self.mode not in NAV_MODES:
            raise ValueError(f"navigation mode {self.mode!r}: expected one of {NAV_MODES}")
        if self.mode == "policy" and self.weights is None:
            raise ValueError("navigation mode 'policy' needs a weights file")
        if not (math.isfinite(self.budget_ms) and self.budget_ms > 0.0):
            raise ValueError(f"navigation budget_ms must be positive, got {self.budget_ms}")
        if not (math.isfinite(self.handover_m) and self.handover_m >= 0.0):
            raise ValueError(f"navigation handover_m must be >= 0, got {self.handover_m}")
        if not (math.isfinite(self.warm_up_ms) and 0.0 <= self.warm_up_ms < POLICY_PERIOD_US / 2e3):
            raise ValueError(f"navigation warm_up_ms must be in [0, {POLICY_PERIOD_US / 2e3:g}), got {self.warm_up_ms}")
        if self.decision not in DECISION_MODES:
            raise ValueError(f"navigation decision {self.decision!r}: expected one of {DECISION_MODES}")


class NavNode:
    """The learned planner with its budget and its fallback, for one vehicle."""

    def __init__(self, config: NavigationConfig, spec: VehicleSpec, policy: Policy | None = None,
                 clock_ns: Callable[[], int] = time.perf_counter_ns, static_map: StaticMap | None = None,
                 guard: GuardConfig | None = GuardConfig()) -> None:  # noqa: B008  # frozen: shared safely
        """policy: an already loaded policy (tests inject slow or failing ones; inline decisions only); None
        loads `config.weights`, so a missing, corrupt or mis-shaped file fails here, before the first cycle.
        static_map: the site's (the guard needs it); guard: the residual variant's guard (None: none)."""
        if config.mode != "policy":
            raise ValueError(f"NavNode runs the policy; navigation mode is {config.mode!r}")
        self.config = config
        self.spec = spec
        self.guard_config = guard
        self._maker: DecisionMaker | None = None
        self._process: DecisionProcess | None = None
        if config.decision == "process":
            if policy is not None:
                raise ValueError("a decision process loads its policy from the weights file; pass none")
            assert config.weights is not None  # NavigationConfig requires it for mode "policy"
            self._process = DecisionProcess(config.weights, config.budget_ms, spec, config.variant, guard,
                                            config.warm_up_ms)
            self._variant = self._process.variant
        else:
            self._maker = DecisionMaker(config.weights, config.budget_ms, spec, policy, config.variant, clock_ns, guard)
            self._variant = self._maker.variant
        self._budget_ns = round(config.budget_ms * 1e6)
        self._slot: int | None = None  # the 100 ms slot of the last decision
        self._held: Twist | None = None  # the policy's twist in effect; None: the follower drives
        self._previous_command: Twist = (0.0, 0.0, 0.0)
        self._last_decision_us: int | None = None
        self._generation = 0  # counts resets: a decision of a new generation starts the guard's tracks afresh
        self._job = 0
        self._sent_ns: int | None = None  # process: when the job in flight was sent (time.monotonic_ns)
        self.cycles = 0  # navigation cycles the node was asked for a twist
        self.decisions = 0  # 10 Hz slots decided
        self.inferences = 0  # policy calls that returned (in budget or not)
        self.budget_misses = 0
        self.exceptions = 0
        self.follower_decisions = 0  # decisions left to the follower by design: no scan yet, or the handover
        self.busy_slots = 0  # process: slots whose decision could not start, the previous one still running
        self.last_exception: str | None = None
        self.min_decision_interval_us: int | None = None
        self.latency_ns = LogHistogram()  # observation + forward pass
        self.response_ns = LogHistogram()  # process: request sent -> result in (the decision, guard included)
        self.inference_cpu_ns = LogHistogram()  # process: the decision thread's CPU time in latency_ns
        # Told each inference's time and whether it met the budget (an MCAP recorder, hil/mcap_log.py).
        self.inference_hook: Callable[[int, bool], None] | None = None
        self.guarded = False
        self.guard_steps = 0  # decisions the guard saw
        self.guard_replaced = 0  # ... where it changed the proposal
        self.guard_choices = dict.fromkeys(GUARD_CHOICES, 0)
        self.guard_warnings = 0  # ... where a moving object ahead capped the speed
        self.guard_backoffs = 0  # watchdog triggers (no progress in its window)
        self.guard_repeated_scans = 0  # decisions that saw the previous decision's scan again
        self._guard_scan: Sequence[float | None] | None = None
        if static_map is not None:
            self.use_site_map(static_map)

    def use_site_map(self, static_map: StaticMap | None) -> None:
        """The site's map for the guard (the residual variant's; None: no guard)."""
        if self._process is not None:
            self.guarded = self._process.use_site_map(static_map)
        else:
            assert self._maker is not None
            self.guarded = self._maker.use_site_map(static_map)

    @property
    def policy(self) -> Policy:
        """The loaded policy (inline decisions; a decision process holds its own)."""
        if self._maker is None:
            raise AttributeError("the policy is loaded in the decision process")
        return self._maker.policy

    @policy.setter
    def policy(self, policy: Policy) -> None:
        if self._maker is None:
            raise AttributeError("the policy is loaded in the decision process")
        self._maker.policy = policy

    @property
    def guard(self) -> NavGuard | None:
        """The guard of inline decisions (None: none runs, or it runs in the decision process)."""
        return None if self._maker is None else self._maker.guard

    @property
    def variant(self) -> str:
        return self._variant

    @property
    def decision_pid(self) -> int | None:
        """The decision process's pid (None: decisions run inline)."""
        return None if self._process is None else self._process.pid

    def decision_ready(self, timeout_s: float = 0.0) -> bool:
        """Whether the next cycle finds the decision in flight answered (inline decisions: always); waits up to
        `timeout_s` for it (tests, and a caller that would rather wait than hand a cycle to the follower)."""
        return self._process is None or self._process.wait(timeout_s)

    def reset(self) -> None:
        """No route to drive (standing, paused, stopped): the next decision starts afresh, from rest."""
        self._slot = None
        self._held = None
        self._previous_command = (0.0, 0.0, 0.0)
        self._generation += 1
        self._guard_scan = None

    def observation(self, ranges_m: Sequence[float | None], pose: Twist, velocity_body: Twist,
                    goal_xy_m: tuple[float, float], follower_twist: Twist) -> Any:
        """The observation of the next decision (the layout is nav_policy's); the residual variant's also
        holds the follower's twist, to which its action is a correction."""
        if self._maker is None:
            raise AttributeError("observations are built in the decision process")
        return self._maker.observation(ranges_m, pose, velocity_body, goal_xy_m, self._previous_command,
                                       follower_twist)

    def command(self, now_us: int, ranges_m: Sequence[float | None] | None, pose: Twist, velocity_body: Twist,
                goal_xy_m: tuple[float, float], stop_xy_m: tuple[float, float], follower_twist: Twist,
                speed_limit_m_s: float | None = None) -> Twist:
        """The body twist for this navigation cycle: the policy's (held between its 10 Hz decisions), or
        `follower_twist` where the follower drives. ranges_m: the newest complete scan (None: none yet);
        goal_xy_m: the next route node; stop_xy_m: the leg's last node; speed_limit_m_s: the edge's."""
        self.cycles += 1
        if self._process is not None:
            self._collect()
        slot = now_us // POLICY_PERIOD_US
        new_slot = slot != self._slot
        if new_slot:
            self._slot = slot
            self._start_decision(now_us, ranges_m, pose, velocity_body, goal_xy_m, stop_xy_m, follower_twist)
        twist = follower_twist if self._held is None else self._capped(self._held, speed_limit_m_s)
        if new_slot or self._process is not None:
            self._previous_command = twist  # the twist sent at this decision (process: since the last request)
        return twist

    def _start_decision(self, now_us: int, ranges_m: Sequence[float | None] | None, pose: Twist,
                        velocity_body: Twist, goal_xy_m: tuple[float, float], stop_xy_m: tuple[float, float],
                        follower_twist: Twist) -> None:
        self.decisions += 1
        if self._last_decision_us is not None:
            interval = now_us - self._last_decision_us
            if self.min_decision_interval_us is None or interval < self.min_decision_interval_us:
                self.min_decision_interval_us = interval
        self._last_decision_us = now_us
        if ranges_m is None or math.dist(pose[:2], stop_xy_m) < self.config.handover_m:
            self.follower_decisions += 1
            self._held = None
            self._job += 1  # a result still in flight is for an older decision: it is not used
            return
        repeated = False
        if self.guarded:
            repeated = ranges_m is self._guard_scan  # tracked as if a new scan: its objects' velocities are underrated
            self.guard_repeated_scans += int(repeated)
            self._guard_scan = ranges_m
        self._job += 1
        req = DecisionRequest(self._job, self._generation, tuple(ranges_m), pose, velocity_body, goal_xy_m, stop_xy_m,
                              follower_twist, self._previous_command, repeated)
        if self._maker is not None:
            result = self._maker.decide(req)
            self._account(result, result.in_budget)
            self._held = result.twist
            return
        process = self._process
        assert process is not None
        if process.failure is not None:
            self._fail(process.failure)
            return
        if process.in_flight is not None:
            # The previous decision is still running a whole slot later: past any budget up to 100 ms. The
            # follower drives until a decision is in again; its result, when it comes, is counted and dropped.
            self.busy_slots += 1
            self._held = None
            return
        if not process.submit(req):
            self._fail(process.failure or "the decision process refused the request")
            return
        self._sent_ns = time.monotonic_ns()

    def _collect(self) -> None:
        """Process decisions: take a result that is in; hand over to the follower if one is overdue."""
        process = self._process
        assert process is not None
        result = process.poll()
        if result is None:
            if process.failure is not None:
                self._held = None
            elif (process.in_flight is not None and self._sent_ns is not None
                  and time.monotonic_ns() - self._sent_ns > self._budget_ns):
                self._held = None  # overdue: the follower drives meanwhile
            return
        sent_ns = self._sent_ns if self._sent_ns is not None else result.finished_ns
        response_ns = result.finished_ns - sent_ns
        self.response_ns.record(response_ns)
        in_time = response_ns <= self._budget_ns
        self._account(result, result.in_budget and in_time)
        if result.job != self._job:
            return  # superseded by a reset or a follower's decision meanwhile
        self._held = result.twist if in_time else None

    def _fail(self, why: str) -> None:
        self.exceptions += 1
        self.last_exception = why[:200]
        self._held = None

    def _account(self, result: DecisionResult, in_budget: bool) -> None:
        """The counters of one decision's result (the main thread's: the MCAP hook writes from it)."""
        if result.inference_ns is not None:
            self.inferences += 1
            self.latency_ns.record(result.inference_ns)
            if result.inference_cpu_ns is not None and self._process is not None:
                self.inference_cpu_ns.record(result.inference_cpu_ns)
            if self.inference_hook is not None:
                self.inference_hook(result.inference_ns, in_budget)
            if not in_budget:
                self.budget_misses += 1
        if result.exception is not None:
            self.exceptions += 1
            self.last_exception = result.exception
        g = result.guard
        if g is not None:
            self.guard_steps += 1
            self.guard_warnings += int(g.warned)
            self.guard_backoffs = g.backoffs
            self.guard_choices[g.choice] += 1
            if not g.kept:
                self.guard_replaced += 1

    def close(self) -> None:
        """Stop the decision process, if any."""
        if self._process is not None:
            self._process.close()

    @staticmethod
    def _capped(twist: Twist, speed_limit_m_s: float | None) -> Twist:
        """The edge's speed limit on the planar speed (the follower observes it too)."""
        vx, vy, wz = twist
        speed = math.hypot(vx, vy)
        if speed_limit_m_s is None or speed <= speed_limit_m_s:
            return twist
        scale = max(speed_limit_m_s, 0.0) / speed
        return vx * scale, vy * scale, wz

    # -- telemetry -----------------------------------------------------------------------------------
    @property
    def fallbacks(self) -> int:
        """Decisions the policy should have made and the follower made instead."""
        return self.budget_misses + self.exceptions

    def latency_us(self) -> dict[str, float]:
        return _percentiles_us(self.latency_ns)

    def summary(self) -> dict[str, Any]:
        """For the run summary (`agvs.*.navigation_policy`); latency and misses are wall-clock figures."""
        return {
            "variant": self.variant, "weights": None if self.config.weights is None else str(self.config.weights),
            "budget_ms": self.config.budget_ms, "cycles": self.cycles, "decisions": self.decisions,
            "inferences": self.inferences, "budget_misses": self.budget_misses, "exceptions": self.exceptions,
            "fallbacks": self.fallbacks, "follower_decisions": self.follower_decisions,
            "last_exception": self.last_exception,
            "min_decision_interval_ms": (None if self.min_decision_interval_us is None
                                         else self.min_decision_interval_us / 1e3),
            "latency_us": self.latency_us(), "decision": self.config.decision,
            **({} if self._process is None else {
                "decision_process": {"busy_slots": self.busy_slots, "failure": self._process.failure,
                                     "priority": self._process.priority, "pid": self._process.pid,
                                     "warm_up_ms": self.config.warm_up_ms,
                                     "response_us": _percentiles_us(self.response_ns),
                                     "inference_on_cpu_us": _percentiles_us(self.inference_cpu_ns)}}),
            "guard": None if not self.guarded else {
                "steps": self.guard_steps, "replaced": self.guard_replaced, "choices": dict(self.guard_choices),
                "warnings": self.guard_warnings, "backoffs": self.guard_backoffs,
                "repeated_scans": self.guard_repeated_scans},
        }

    def information(self) -> Information:
        """The VDA 5050 state entry (beside `estimatorHealth`). Unlike the rate groups' entries it carries
        wall-clock latency: the budget is a wall-clock fact, so a policy run's states do not repeat bit
        for bit in lockstep (its summary's deterministic part does, while no inference misses the budget)."""
        lat = self.latency_us()
        refs: dict[str, object] = {
            "variant": self.variant, "budgetMs": self.config.budget_ms, "decisions": self.decisions,
            "inferences": self.inferences, "budgetMisses": self.budget_misses, "exceptions": self.exceptions,
            "followerDecisions": self.follower_decisions, "latencyP50Us": lat["p50"], "latencyP99Us": lat["p99"],
            "latencyMaxUs": lat["max"],
        }
        if self.guarded:
            refs.update({"guardSteps": self.guard_steps, "guardReplaced": self.guard_replaced,
                         "guardWarnings": self.guard_warnings, "guardBackoffs": self.guard_backoffs,
                         **{f"guard{k.capitalize()}": v for k, v in self.guard_choices.items() if k != "proposal"}})
        description = (f"navigation policy ({self.variant}): {self.inferences} inferences, p50 {lat['p50']} us, "
                       f"p99 {lat['p99']} us, max {lat['max']} us; fell back to the follower {self.fallbacks} "
                       f"times ({self.budget_misses} past the {self.config.budget_ms:g} ms budget, "
                       f"{self.exceptions} exceptions)")
        return Information(NAV_POLICY_INFO_TYPE, InfoLevel.INFO, description,
                           [ErrorReference(key, str(value)) for key, value in refs.items()])


def _percentiles_us(h: LogHistogram) -> dict[str, float]:
    return {"p50": round(h.percentile(50) / 1e3, 2), "p99": round(h.percentile(99) / 1e3, 2),
            "max": round(h.max / 1e3, 2), "mean": round(h.mean / 1e3, 2)}
