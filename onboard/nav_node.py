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

torch is imported when a policy is loaded, not with this module: the follower (the default) runs in
processes that never pay torch's import (~1.5 s, some 300 MB).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any, Protocol, cast

import numpy as np
import numpy.typing as npt

from interfaces import rates
from interfaces.vda5050 import ErrorReference, InfoLevel, Information
from interfaces.vehicle import VehicleSpec
from onboard.nav_guard import GUARD_CHOICES, GuardConfig, NavGuard, choice_name
from onboard.protective_field import FieldState, ProtectiveField
from onboard.static_map import StaticMap
from onboard.timing import LogHistogram

if TYPE_CHECKING:
    from onboard.nav_policy import ActionLimits, Variant

NAV_MODES = ("follower", "policy")
DEFAULT_BUDGET_MS = 100.0  # issue 5: the hard budget of one decision
DEFAULT_HANDOVER_M = 0.5  # the follower brings the vehicle to rest at the leg's stop node
POLICY_PERIOD_US = 2 * rates.RATES["navigation"].period_us  # 10 Hz: every second navigation cycle
if POLICY_PERIOD_US != 100_000:
    raise AssertionError(f"the navigation policy runs at 10 Hz, every second navigation cycle; the navigation "
                         f"group's period is now {rates.RATES['navigation'].period_us} us")
NAV_POLICY_INFO_TYPE = "navigationPolicy"  # state.information: inferences, misses, latency
# The command's actuation delay the guard's rollout assumes: the twist decided now is held for one decision,
# as the fast environment's one step of delay (learning/nav_env.py, actuation_delay_steps = 1).
GUARD_ACTUATION_DELAY_S = POLICY_PERIOD_US / 1e6

Twist = tuple[float, float, float]


@dataclass(frozen=True)
class NavigationConfig:
    """How the vehicle navigates between route nodes (onboard configuration `navigation:`)."""

    mode: str = "follower"  # "follower" (the classical route follower) or "policy" (the learned planner)
    weights: Path | None = None  # the policy's weights file (`agv train nav`); required for "policy"
    budget_ms: float = DEFAULT_BUDGET_MS
    variant: str | None = None  # when given, the weights file must be of this variant
    handover_m: float = DEFAULT_HANDOVER_M

    def __post_init__(self) -> None:
        if self.mode not in NAV_MODES:
            raise ValueError(f"navigation mode {self.mode!r}: expected one of {NAV_MODES}")
        if self.mode == "policy" and self.weights is None:
            raise ValueError("navigation mode 'policy' needs a weights file")
        if not (math.isfinite(self.budget_ms) and self.budget_ms > 0.0):
            raise ValueError(f"navigation budget_ms must be positive, got {self.budget_ms}")
        if not (math.isfinite(self.handover_m) and self.handover_m >= 0.0):
            raise ValueError(f"navigation handover_m must be >= 0, got {self.handover_m}")


class Policy(Protocol):
    """What the node needs of a loaded policy (`nav_policy.NavPolicy`)."""

    act: ActionLimits

    def twist(self, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]: ...


def _nav_policy() -> ModuleType:
    """nav_policy (and torch with it), imported when a policy is loaded: the follower-only onboard, the
    default, never pays torch's import."""
    from onboard import nav_policy  # noqa: PLC0415  # deliberately lazy: see the module docstring

    return nav_policy


class NavNode:
    """The learned planner with its budget and its fallback, for one vehicle."""

    def __init__(self, config: NavigationConfig, spec: VehicleSpec, policy: Policy | None = None,
                 clock_ns: Callable[[], int] = time.perf_counter_ns, static_map: StaticMap | None = None,
                 guard: GuardConfig | None = GuardConfig()) -> None:  # noqa: B008  # frozen: shared safely
        """policy: an already loaded policy (tests inject slow or failing ones); None loads
        `config.weights`, so a missing, corrupt or mis-shaped file fails here, before the first cycle.
        static_map: the site's (the guard needs it); guard: the residual variant's guard (None: none)."""
        if config.mode != "policy":
            raise ValueError(f"NavNode runs the policy; navigation mode is {config.mode!r}")
        nav_policy = _nav_policy()
        nav_policy.torch.set_num_threads(1)  # once, at start: the budget is for one core, not a contended pool
        self._inference_mode = nav_policy.torch.inference_mode
        self._build_observation = nav_policy.build_observation
        self.config = config
        self.scanner = spec.scanner
        if policy is None:
            if config.variant is not None and config.variant not in nav_policy.VARIANTS:
                raise nav_policy.PolicyLoadError(f"navigation policy weights {config.weights}: variant "
                                                 f"{config.variant!r} is not one of {nav_policy.VARIANTS}")
            assert config.weights is not None  # NavigationConfig requires it for mode "policy"
            # Every problem with the file (missing, corrupt, wrong shape or variant) is a PolicyLoadError here.
            policy = nav_policy.load_policy(config.weights, spec.limits, cast("Variant | None", config.variant))
        self.policy = policy
        variant = self.policy.act.variant
        if variant not in ("holonomic", "differential", "residual"):
            # A variant that needs other inputs than these must be wired here before it can drive.
            raise ValueError(f"navigation policy {config.weights}: variant {variant!r} is not supported onboard "
                             f"(holonomic, differential and residual are)")
        self._build_residual_observations = nav_policy.build_residual_observations
        if spec.scanner.beam_count != nav_policy.BEAM_COUNT:
            raise ValueError(f"navigation policy {config.weights}: trained on {nav_policy.BEAM_COUNT} beams, the "
                             f"vehicle's scanner has {spec.scanner.beam_count}")
        self._clock_ns = clock_ns
        self._budget_ns = round(config.budget_ms * 1e6)
        self._slot: int | None = None  # the 100 ms slot of the last decision
        self._held: Twist | None = None  # the policy's twist of this slot; None: the follower drives it
        self._previous_command: Twist = (0.0, 0.0, 0.0)
        self._last_decision_us: int | None = None
        self.cycles = 0  # navigation cycles the node was asked for a twist
        self.decisions = 0  # 10 Hz slots decided
        self.inferences = 0  # policy calls that returned (in budget or not)
        self.budget_misses = 0
        self.exceptions = 0
        self.follower_decisions = 0  # decisions left to the follower by design: no scan yet, or the handover
        self.last_exception: str | None = None
        self.min_decision_interval_us: int | None = None
        self.latency_ns = LogHistogram()
        # Told each inference's time and whether it met the budget (an MCAP recorder, hil/mcap_log.py).
        self.inference_hook: Callable[[int, bool], None] | None = None
        self.spec = spec
        self.guard_config = guard
        self.guard: NavGuard | None = None
        self._field = ProtectiveField(spec.safety, spec.chassis, spec.scanner, spec.limits.max_speed_m_s)
        self._mount = (spec.scanner.mount_x_m, spec.scanner.mount_y_m)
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
        if static_map is None or self.guard_config is None or self.policy.act.variant != "residual":
            self.guard = None
            return
        spec = self.spec
        half = np.array([spec.chassis.length_m / 2, spec.chassis.width_m / 2])
        self.guard = NavGuard(self.guard_config, static_map, np.asarray(spec.scanner.beam_angles_rad()), half,
                              spec.limits, spec.safety, POLICY_PERIOD_US / 1e6, GUARD_ACTUATION_DELAY_S)

    @property
    def variant(self) -> str:
        return str(self.policy.act.variant)

    def reset(self) -> None:
        """No route to drive (standing, paused, stopped): the next decision starts afresh, from rest."""
        self._slot = None
        self._held = None
        self._previous_command = (0.0, 0.0, 0.0)
        if self.guard is not None:
            self.guard.reset()
        self._guard_scan = None

    def observation(self, ranges_m: Sequence[float | None], pose: Twist, velocity_body: Twist,
                    goal_xy_m: tuple[float, float], follower_twist: Twist) -> npt.NDArray[np.float32]:
        """The observation of the next decision (the layout is nav_policy's); the residual variant's also
        holds the follower's twist, to which its action is a correction."""
        act = self.policy.act
        obs = self._build_observation(ranges_m, pose, velocity_body, goal_xy_m, self._previous_command,
                                      self.scanner, act)
        if act.variant == "residual":
            obs = self._build_residual_observations(obs, np.array(follower_twist), act)[0]
        return np.asarray(obs, dtype=np.float32)

    def command(self, now_us: int, ranges_m: Sequence[float | None] | None, pose: Twist, velocity_body: Twist,
                goal_xy_m: tuple[float, float], stop_xy_m: tuple[float, float], follower_twist: Twist,
                speed_limit_m_s: float | None = None) -> Twist:
        """The body twist for this navigation cycle: the policy's (held between its 10 Hz decisions), or
        `follower_twist` where the follower drives. ranges_m: the newest complete scan (None: none yet);
        goal_xy_m: the next route node; stop_xy_m: the leg's last node; speed_limit_m_s: the edge's."""
        self.cycles += 1
        slot = now_us // POLICY_PERIOD_US
        if slot == self._slot:
            return follower_twist if self._held is None else self._capped(self._held, speed_limit_m_s)
        self._slot = slot
        self.decisions += 1
        if self._last_decision_us is not None:
            interval = now_us - self._last_decision_us
            if self.min_decision_interval_us is None or interval < self.min_decision_interval_us:
                self.min_decision_interval_us = interval
        self._last_decision_us = now_us
        self._held = None
        if ranges_m is None or math.dist(pose[:2], stop_xy_m) < self.config.handover_m:
            self.follower_decisions += 1
        else:
            self._held = self._decide(ranges_m, pose, velocity_body, goal_xy_m, follower_twist)
            if self.guard is not None:
                proposal = follower_twist if self._held is None else self._held
                guarded = self._guarded(proposal, ranges_m, pose, velocity_body, goal_xy_m, stop_xy_m)
                if guarded is not None:
                    self._held = guarded
        twist = follower_twist if self._held is None else self._capped(self._held, speed_limit_m_s)
        self._previous_command = twist
        return twist

    def _decide(self, ranges_m: Sequence[float | None], pose: Twist, velocity_body: Twist,
                goal_xy_m: tuple[float, float], follower_twist: Twist) -> Twist | None:
        """The policy's twist, or None (fallback) past the budget or on an exception."""
        start_ns = self._clock_ns()
        try:
            obs = self.observation(ranges_m, pose, velocity_body, goal_xy_m, follower_twist)
            with self._inference_mode():
                out = np.asarray(self.policy.twist(obs), dtype=np.float64).reshape(-1)
            if out.shape != (3,) or not np.isfinite(out).all():
                raise ValueError(f"the policy returned {out!r}, not a finite twist (vx, vy, yaw rate)")
        except Exception as exc:  # any failure of the learned part leaves the vehicle to the follower
            self.exceptions += 1
            self.last_exception = f"{type(exc).__name__}: {exc}"[:200]
            return None
        elapsed_ns = self._clock_ns() - start_ns
        self.inferences += 1
        self.latency_ns.record(elapsed_ns)
        if self.inference_hook is not None:
            self.inference_hook(elapsed_ns, elapsed_ns <= self._budget_ns)
        if elapsed_ns > self._budget_ns:
            self.budget_misses += 1
            return None
        return float(out[0]), float(out[1]), float(out[2])

    def _guarded(self, proposal: Twist, ranges_m: Sequence[float | None], pose: Twist, velocity_body: Twist,
                 goal_xy_m: tuple[float, float], stop_xy_m: tuple[float, float]) -> Twist | None:
        """The guard's twist for this decision, or None where it keeps the proposal."""
        guard = self.guard
        assert guard is not None
        if ranges_m is self._guard_scan:
            self.guard_repeated_scans += 1  # tracked as if a new scan: its objects' velocities are underrated
        self._guard_scan = ranges_m
        ranges = np.array([[math.nan if r is None else r for r in ranges_m]], dtype=np.float64)
        x, y, yaw = pose
        c, s = math.cos(yaw), math.sin(yaw)
        scan_pose = np.array([[x + c * self._mount[0] - s * self._mount[1], y + s * self._mount[0] + c * self._mount[1],
                               yaw]])

        def lane_blocked(twists: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
            # The supervisor's protective field on the candidate: what it would stop would stand the vehicle still.
            tw = twists[0]
            verdict = self._field.evaluate(ranges_m, velocity_body, (float(tw[0]), float(tw[1]), float(tw[2])))
            return np.array([verdict.state is FieldState.PROTECTIVE])

        out = guard(np.array([pose]), np.array([velocity_body]), np.array([goal_xy_m]), np.array([stop_xy_m]),
                    np.array([proposal]), ranges, lane_blocked, scan_pose)
        self.guard_steps += 1
        self.guard_warnings += int(guard.last_warned[0])
        self.guard_backoffs = guard.backoffs
        kept = bool(guard.last_kept[0])
        self.guard_choices[choice_name(int(guard.last_choice[0]), kept, bool(guard.last_warned[0]),
                                       bool(guard.last_backing[0]))] += 1
        if kept:
            return None
        self.guard_replaced += 1
        return float(out[0, 0]), float(out[0, 1]), float(out[0, 2])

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
        h = self.latency_ns
        return {"p50": round(h.percentile(50) / 1e3, 2), "p99": round(h.percentile(99) / 1e3, 2),
                "max": round(h.max / 1e3, 2), "mean": round(h.mean / 1e3, 2)}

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
            "latency_us": self.latency_us(),
            "guard": None if self.guard is None else {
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
        if self.guard is not None:
            refs.update({"guardSteps": self.guard_steps, "guardReplaced": self.guard_replaced,
                         "guardWarnings": self.guard_warnings, "guardBackoffs": self.guard_backoffs,
                         **{f"guard{k.capitalize()}": v for k, v in self.guard_choices.items() if k != "proposal"}})
        description = (f"navigation policy ({self.variant}): {self.inferences} inferences, p50 {lat['p50']} us, "
                       f"p99 {lat['p99']} us, max {lat['max']} us; fell back to the follower {self.fallbacks} "
                       f"times ({self.budget_misses} past the {self.config.budget_ms:g} ms budget, "
                       f"{self.exceptions} exceptions)")
        return Information(NAV_POLICY_INFO_TYPE, InfoLevel.INFO, description,
                           [ErrorReference(key, str(value)) for key, value in refs.items()])
