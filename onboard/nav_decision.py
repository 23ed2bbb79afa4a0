"""One decision of the learned local planner: the observation, the actor, the predictive guard; where it runs.

`DecisionMaker` is the decision itself, a pure function of a `DecisionRequest` (plus the guard's tracks, which
persist between decisions): observation and forward pass timed together against the budget, then the guard
for the residual variant. `onboard/nav_node.py` keeps the 10 Hz slots, the held twist and the counters, and
runs the decision in one of two places (`NavigationConfig.decision`, decision 67):

- "inline": in the navigation rate group, at the start of its slot; the twist drives at once. The lockstep
  bench's mode: deterministic (the order of events is the simulated clock's).
- "process": in a decision process (`DecisionProcess`), one real-time priority below its parent's (normal
  under a normal parent), on its own interpreter. The slot's
  request goes out at the slot's first navigation cycle; the result drives from the first cycle after it is
  in (the next one, 50 ms later, when the decision took less). The real-time onboard's mode: the decision
  took p99 4.4 ms, max 20 ms in the wheel loop's thread, and a thread would not help, as the decision's Python
  (the guard) holds the GIL the wheel loop needs every 5 ms. The wheel loop's process then runs only the
  navigation group's bookkeeping, and the OS preempts the decision for every wheel loop and plant tick.

The budget holds in both: inline, the observation and forward pass are timed; in a process, also the time
from the request to the result (the response), on CLOCK_MONOTONIC, which both processes share. A decision
process that dies is detected at the next poll; from then the follower drives, each decision counted as an
exception.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import multiprocessing.connection
import os
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, cast

import numpy as np
import numpy.typing as npt

from interfaces import rates
from interfaces.vehicle import VehicleSpec
from onboard.nav_guard import GuardConfig, NavGuard, choice_name
from onboard.protective_field import FieldState, ProtectiveField
from onboard.static_map import StaticMap

if TYPE_CHECKING:
    from onboard.nav_policy import ActionLimits, Variant

Twist = tuple[float, float, float]
POLICY_PERIOD_US = 2 * rates.RATES["navigation"].period_us  # 10 Hz: every second navigation cycle
if POLICY_PERIOD_US != 100_000:
    raise AssertionError(f"the navigation policy runs at 10 Hz, every second navigation cycle; the navigation "
                         f"group's period is now {rates.RATES['navigation'].period_us} us")
# The command's actuation delay the guard's rollout assumes: the twist decided now is held for one decision,
# as the fast environment's one step of delay (learning/nav_env.py, actuation_delay_steps = 1).
GUARD_ACTUATION_DELAY_S = POLICY_PERIOD_US / 1e6
DECISION_MODES = ("inline", "process")
PROCESS_START_TIMEOUT_S = 120.0  # spawning, importing torch and loading the weights: seconds on a loaded machine
PROCESS_STOP_TIMEOUT_S = 2.0


class Policy(Protocol):
    """What a decision needs of a loaded policy (`nav_policy.NavPolicy`)."""

    act: ActionLimits

    def twist(self, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]: ...


@dataclass(frozen=True)
class DecisionRequest:
    """Everything one decision sees, by value (it may cross to another process)."""

    job: int
    generation: int  # a new generation resets the guard's tracks first (the node was reset meanwhile)
    ranges_m: tuple[float | None, ...]  # the newest complete scan
    pose: Twist  # EKF x m, y m, yaw rad
    velocity_body: Twist  # EKF vx m/s, vy m/s, yaw rate rad/s
    goal_xy_m: tuple[float, float]  # the next route node
    stop_xy_m: tuple[float, float]  # the leg's last node
    follower_twist: Twist
    previous_command: Twist  # the twist sent since the previous decision
    repeated_scan: bool  # the previous decision saw this scan already (counted by the guard's statistics)


@dataclass(frozen=True)
class GuardOutcome:
    kept: bool  # the proposal passed unchanged
    choice: str  # nav_guard.choice_name
    warned: bool
    backoffs: int  # the guard's watchdog triggers so far


@dataclass(frozen=True)
class DecisionResult:
    job: int
    twist: Twist | None  # what drives until the next decision; None: the follower's
    inference_ns: int | None  # observation + forward pass; None: it raised
    in_budget: bool  # the observation and forward pass met the budget
    exception: str | None
    guard: GuardOutcome | None  # None: no guard ran
    finished_ns: int  # time.monotonic_ns when the result was ready
    inference_cpu_ns: int | None = None  # the thread's CPU time in inference_ns: the rest is waiting (preempted)


def nav_policy_module() -> Any:
    """nav_policy (and torch with it), imported when a policy is loaded: the follower-only onboard, the
    default, never pays torch's import (~1.5 s, some 300 MB)."""
    from onboard import nav_policy  # noqa: PLC0415  # deliberately lazy: see the docstring

    return nav_policy


class DecisionMaker:
    """The policy, its observation and the guard, for one vehicle; `decide` runs one decision."""

    def __init__(self, weights: Path | None, budget_ms: float, spec: VehicleSpec, policy: Policy | None = None,
                 variant: str | None = None, clock_ns: Callable[[], int] = time.perf_counter_ns,
                 guard: GuardConfig | None = GuardConfig(),  # noqa: B008  # frozen: shared safely
                 static_map: StaticMap | None = None) -> None:
        nav_policy = nav_policy_module()
        nav_policy.torch.set_num_threads(1)  # once, at start: the budget is for one core, not a contended pool
        self._inference_mode = nav_policy.torch.inference_mode
        self._build_observation = nav_policy.build_observation
        self._build_residual_observations = nav_policy.build_residual_observations
        if policy is None:
            if variant is not None and variant not in nav_policy.VARIANTS:
                raise nav_policy.PolicyLoadError(f"navigation policy weights {weights}: variant "
                                                 f"{variant!r} is not one of {nav_policy.VARIANTS}")
            assert weights is not None  # NavigationConfig requires it for mode "policy"
            # Every problem with the file (missing, corrupt, wrong shape or variant) is a PolicyLoadError here.
            policy = nav_policy.load_policy(weights, spec.limits, cast("Variant | None", variant))
        self.policy = policy
        if self.policy.act.variant not in ("holonomic", "differential", "residual"):
            # A variant that needs other inputs than these must be wired here before it can drive.
            raise ValueError(f"navigation policy {weights}: variant {self.policy.act.variant!r} is not supported "
                             f"onboard (holonomic, differential and residual are)")
        if spec.scanner.beam_count != nav_policy.BEAM_COUNT:
            raise ValueError(f"navigation policy {weights}: trained on {nav_policy.BEAM_COUNT} beams, the "
                             f"vehicle's scanner has {spec.scanner.beam_count}")
        self.spec = spec
        self.scanner = spec.scanner
        self._clock_ns = clock_ns
        self._budget_ns = round(budget_ms * 1e6)
        self.guard_config = guard
        self.guard: NavGuard | None = None
        self._generation: int | None = None
        self._last_obs: npt.NDArray[np.float32] | None = None  # for warm_up
        self._field = ProtectiveField(spec.safety, spec.chassis, spec.scanner, spec.limits.max_speed_m_s)
        self._mount = (spec.scanner.mount_x_m, spec.scanner.mount_y_m)
        self.use_site_map(static_map)

    @property
    def variant(self) -> str:
        return str(self.policy.act.variant)

    def use_site_map(self, static_map: StaticMap | None) -> bool:
        """The site's map for the guard (the residual variant's; None: no guard). Returns whether a guard runs."""
        if static_map is None or self.guard_config is None or self.variant != "residual":
            self.guard = None
            return False
        spec = self.spec
        half = np.array([spec.chassis.length_m / 2, spec.chassis.width_m / 2])
        self.guard = NavGuard(self.guard_config, static_map, np.asarray(spec.scanner.beam_angles_rad()), half,
                              spec.limits, spec.safety, POLICY_PERIOD_US / 1e6, GUARD_ACTUATION_DELAY_S)
        return True

    def observation(self, ranges_m: Sequence[float | None], pose: Twist, velocity_body: Twist,
                    goal_xy_m: tuple[float, float], previous_command: Twist,
                    follower_twist: Twist) -> npt.NDArray[np.float32]:
        """The observation of a decision (the layout is nav_policy's); the residual variant's also holds the
        follower's twist, to which its action is a correction."""
        act = self.policy.act
        obs = self._build_observation(ranges_m, pose, velocity_body, goal_xy_m, previous_command, self.scanner, act)
        if act.variant == "residual":
            obs = self._build_residual_observations(obs, np.array(follower_twist), act)[0]
        return np.asarray(obs, dtype=np.float32)

    def warm_up(self) -> None:
        """A forward pass on the last decision's observation, its result dropped: the weights and the code's
        path into the caches before the next decision (decision 67)."""
        if self._last_obs is None:
            return
        with contextlib.suppress(Exception), self._inference_mode():
            self.policy.twist(self._last_obs)

    def decide(self, req: DecisionRequest) -> DecisionResult:
        if req.generation != self._generation:
            self._generation = req.generation
            if self.guard is not None:
                self.guard.reset()
        proposal: Twist | None = None
        inference_ns: int | None = None
        in_budget = False
        exception: str | None = None
        start_ns = self._clock_ns()
        cpu_start_ns = time.thread_time_ns()
        inference_cpu_ns: int | None = None
        try:
            obs = self.observation(req.ranges_m, req.pose, req.velocity_body, req.goal_xy_m, req.previous_command,
                                   req.follower_twist)
            self._last_obs = obs
            with self._inference_mode():
                out = np.asarray(self.policy.twist(obs), dtype=np.float64).reshape(-1)
            if out.shape != (3,) or not np.isfinite(out).all():
                raise ValueError(f"the policy returned {out!r}, not a finite twist (vx, vy, yaw rate)")
        except Exception as exc:  # any failure of the learned part leaves the vehicle to the follower
            exception = f"{type(exc).__name__}: {exc}"[:200]
        else:
            inference_cpu_ns = time.thread_time_ns() - cpu_start_ns  # read inside the wall span: never longer
            inference_ns = self._clock_ns() - start_ns
            in_budget = inference_ns <= self._budget_ns
            if in_budget:
                proposal = float(out[0]), float(out[1]), float(out[2])
        twist = proposal
        outcome: GuardOutcome | None = None
        if self.guard is not None:
            try:
                guarded, outcome = self._guarded(req.follower_twist if proposal is None else proposal, req)
            except Exception as exc:  # the guard is code too: its failure leaves the vehicle to the follower
                exception = f"guard: {type(exc).__name__}: {exc}"[:200]
                twist = None
            else:
                if guarded is not None:
                    twist = guarded
        return DecisionResult(req.job, twist, inference_ns, in_budget, exception, outcome, time.monotonic_ns(),
                              inference_cpu_ns)

    def _guarded(self, proposal: Twist, req: DecisionRequest) -> tuple[Twist | None, GuardOutcome]:
        """The guard's twist for this decision (None where it keeps the proposal), and what it did."""
        guard = self.guard
        assert guard is not None
        ranges_m = req.ranges_m
        ranges = np.array([[math.nan if r is None else r for r in ranges_m]], dtype=np.float64)
        x, y, yaw = req.pose
        c, s = math.cos(yaw), math.sin(yaw)
        scan_pose = np.array([[x + c * self._mount[0] - s * self._mount[1], y + s * self._mount[0] + c * self._mount[1],
                               yaw]])
        velocity_body = req.velocity_body

        def lane_blocked(twists: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
            # The supervisor's protective field on the candidate: what it would stop would stand the vehicle still.
            tw = twists[0]
            verdict = self._field.evaluate(ranges_m, velocity_body, (float(tw[0]), float(tw[1]), float(tw[2])))
            return np.array([verdict.state is FieldState.PROTECTIVE])

        out = guard(np.array([req.pose]), np.array([velocity_body]), np.array([req.goal_xy_m]),
                    np.array([req.stop_xy_m]), np.array([proposal]), ranges, lane_blocked, scan_pose)
        kept = bool(guard.last_kept[0])
        warned = bool(guard.last_warned[0])
        outcome = GuardOutcome(kept, choice_name(int(guard.last_choice[0]), kept, warned, bool(guard.last_backing[0])),
                               warned, guard.backoffs)
        if kept:
            return None, outcome
        return (float(out[0, 0]), float(out[0, 1]), float(out[0, 2])), outcome


@dataclass(frozen=True)
class _Ready:
    variant: str
    priority: str  # the decision process's scheduling


def decision_priority() -> int | None:
    """The decision process's SCHED_FIFO priority: one below this (the parent) process's, so that every wheel
    loop and plant tick preempts a decision while the decision preempts the host's normal work (a decision at
    normal priority on a loaded 2-core machine took p99 7 ms). None: the parent runs at normal priority, or
    at FIFO 1, and so does the decision."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_FIFO:
            return None
        below = int(os.sched_getparam(0).sched_priority) - 1
    except (OSError, AttributeError):
        return None
    return below if below >= 1 else None


def _take_priority(priority: int | None) -> str:
    """The decision process, loaded, takes its real-time priority (it started at normal priority)."""
    if priority is None:
        return "normal (SCHED_OTHER)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        return f"normal (SCHED_FIFO {priority} refused: {exc})"
    return f"SCHED_FIFO {priority}"


@dataclass(frozen=True)
class _Failed:
    error: str
    load_error: bool  # a PolicyLoadError (the file), not another failure


@dataclass(frozen=True)
class _SiteMap:
    static_map: StaticMap | None


def _serve(conn: multiprocessing.connection.Connection, weights: Path, budget_ms: float, spec: VehicleSpec,
           variant: str | None, guard: GuardConfig | None, warm_up_ms: float = 0.0,
           priority: int | None = None) -> None:
    """The decision process: requests in, results out, until None or the pipe closes. With `warm_up_ms`, a
    forward pass on the last observation that long before the next request is due (one period after the
    last), then polling for it: the decision then finds the weights in the caches and the CPU awake. It
    starts at normal priority and takes `priority` (SCHED_FIFO) once loaded."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C stops the parent, which then closes this one
    try:
        maker = DecisionMaker(weights, budget_ms, spec, variant=variant, guard=guard)
    except Exception as exc:
        load_error = type(exc).__name__ == "PolicyLoadError"
        conn.send(_Failed(f"{type(exc).__name__}: {exc}" if not load_error else str(exc), load_error))
        return
    conn.send(_Ready(maker.variant, _take_priority(priority)))
    lead_ns = round(warm_up_ms * 1e6)
    last_request_ns: int | None = None
    while True:
        try:
            if lead_ns > 0 and last_request_ns is not None:
                warm_before(conn, maker, last_request_ns + POLICY_PERIOD_US * 1000, lead_ns)
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        if isinstance(msg, _SiteMap):
            conn.send(maker.use_site_map(msg.static_map))
        else:
            last_request_ns = time.monotonic_ns()
            conn.send(maker.decide(msg))


def warm_before(conn: multiprocessing.connection.Connection, maker: DecisionMaker, due_ns: int, lead_ns: int) -> None:
    """Wait for a message until `lead_ns` before `due_ns`; if none came, warm the forward pass up and poll
    (no sleep: a halted vCPU wakes late) until one comes, or for at most twice the lead, then return."""
    if conn.poll(max(due_ns - lead_ns - time.monotonic_ns(), 0) / 1e9):
        return
    maker.warm_up()
    give_up_ns = due_ns + lead_ns
    while not conn.poll(0) and time.monotonic_ns() < give_up_ns:
        pass


class DecisionProcess:
    """A `DecisionMaker` in its own process (spawned: a clean interpreter, whatever the parent's threads)."""

    def __init__(self, weights: Path, budget_ms: float, spec: VehicleSpec, variant: str | None,
                 guard: GuardConfig | None, warm_up_ms: float = 0.0,
                 start_timeout_s: float = PROCESS_START_TIMEOUT_S) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        priority = decision_priority()
        self._process = ctx.Process(target=_serve, name="agv-nav-decision", daemon=True,
                                    args=(child, weights, budget_ms, spec, variant, guard, warm_up_ms, priority))
        self._process.start()
        # Its start (a fresh interpreter importing numpy and torch: seconds of CPU) at normal priority: a
        # SCHED_FIFO parent's policy came through the fork and starved the plant's firmware by 156 ms
        # while the process loaded, which faulted the drives before the run began.
        pid = self._process.pid
        if pid is not None:  # (never 0: that would be this process)
            with contextlib.suppress(OSError, AttributeError):
                os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))
        child.close()
        self.failure: str | None = None  # why the process can no longer decide
        self.in_flight: int | None = None  # the job sent and not yet answered
        reply = self._reply(start_timeout_s, "start")
        if isinstance(reply, _Failed):
            self.close()
            if reply.load_error:
                raise nav_policy_module().PolicyLoadError(reply.error)
            raise ValueError(reply.error)
        if not isinstance(reply, _Ready):
            self.close()
            raise RuntimeError(f"navigation decision process: {self.failure or f'unexpected reply {reply!r}'}")
        self.variant = reply.variant
        self.priority = reply.priority
        self.pid = self._process.pid

    def _reply(self, timeout_s: float, what: str) -> Any:
        try:
            if self._conn.poll(timeout_s):
                return self._conn.recv()
        except (EOFError, OSError):
            pass
        self._process.join(0.1)
        code = self._process.exitcode
        self.failure = (f"the decision process exited (code {code}) at {what}" if code is not None
                        else f"the decision process did not answer within {timeout_s:g} s at {what}")
        return None

    def use_site_map(self, static_map: StaticMap | None) -> bool:
        if self.failure is not None:
            return False
        self._conn.send(_SiteMap(static_map))
        return bool(self._reply(PROCESS_START_TIMEOUT_S, "the site map"))

    def submit(self, req: DecisionRequest) -> bool:
        """Send a request; False when the process cannot take it (it failed)."""
        if self.failure is not None:
            return False
        try:
            self._conn.send(req)
        except (OSError, ValueError) as exc:
            self.failure = f"the decision process's pipe failed: {exc}"
            return False
        self.in_flight = req.job
        return True

    def wait(self, timeout_s: float) -> bool:
        """Whether the job in flight's result is in (or none is in flight), waiting up to `timeout_s`; it stays
        unread for `poll`."""
        if self.in_flight is None or self.failure is not None:
            return True
        try:
            return self._conn.poll(timeout_s)
        except (EOFError, OSError):
            return True

    def poll(self) -> DecisionResult | None:
        """The result of the job in flight if it is in (never waits); a dead process sets `failure`."""
        if self.in_flight is None or self.failure is not None:
            return None
        try:
            ready = self._conn.poll(0)
            result = self._conn.recv() if ready else None
        except (EOFError, OSError):
            result = None
            ready = True
        if result is None:
            if ready or not self._process.is_alive():
                self._process.join(0.1)
                self.failure = f"the decision process exited (code {self._process.exitcode})"
                self.in_flight = None
            return None
        self.in_flight = None
        return cast(DecisionResult, result)

    def close(self) -> None:
        if self._process.is_alive():
            with contextlib.suppress(OSError, ValueError):
                self._conn.send(None)
            self._process.join(PROCESS_STOP_TIMEOUT_S)
            if self._process.is_alive():
                self._process.terminate()
                self._process.join(PROCESS_STOP_TIMEOUT_S)
        self._conn.close()
