"""The motion layer's twist stays within the vehicle's MotionLimits in a logged SIL run.

Every motion period of every AGV is logged: which TwistProfile call made it (ruckig `step`, the
protective `brake`, or `stop_immediately` outside AUTO), the commanded twist and acceleration, and the
wheel setpoints after saturation. Ruckig's periods must keep speed, acceleration and jerk (the
difference of consecutive accelerations) within the limits; braking periods the safety stop's
deceleration instead. The limits are per axis for vx and vy (onboard/motion.py), so a diagonal may be
sqrt(2) faster in magnitude. Saturation by wheel speed must scale the twist, never turn it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.scenario import SCENARIOS_DIR, Scenario, load_scenario
from hil.sil_bench import SilBench
from interfaces import rates
from interfaces.vehicle import VehicleSpec
from onboard.kinematics import MecanumKinematics
from onboard.motion import TwistProfile

DT_S = rates.RATES["motion"].period_us / 1e6
REL_TOL = 1e-6  # of each limit: ruckig meets its limits to floating-point accuracy
SATURATION_SHARE = 0.9  # the motion group saturates at 90 % of the drives' top speed


@dataclass
class MotionLog:
    t_us: np.ndarray  # (n,)
    kind: list[str]  # "step", "brake" or "stop"
    twist: np.ndarray  # (n, 3) vx, vy, yaw rate after the profile
    accel: np.ndarray  # (n, 3)
    wheels_rad_s: np.ndarray  # (n, 4) setpoints after saturation

    def mask(self, kind: str) -> np.ndarray:
        return np.array([k == kind for k in self.kind])


def _spy(profile: TwistProfile, name: str, calls: list[str]) -> None:
    """Wrap the real profile's method so the log knows which call produced the period's twist."""
    method: Callable[..., Any] = getattr(profile, name)

    def recorded(*args: Any) -> Any:
        calls.append(name)
        return method(*args)

    setattr(profile, name, recorded)


class LimitExceededError(AssertionError):
    """A logged period outside the limits (not a broken precondition of a test)."""


ProbeFn = Callable[[SilBench, int], None]


def logged_run(scenario: Scenario, until_s: float | None, tmp_path: Path,
               probe: ProbeFn | None = None) -> tuple[SilBench, dict[str, MotionLog]]:
    """Run the scenario with every AGV's motion periods logged; `probe(bench, now_us)` runs after the
    motion groups of each period, where a test may act on the run (as a fault would)."""
    bench = SilBench(scenario, db_path=tmp_path / "fleet.sqlite")
    calls: dict[str, list[str]] = {}
    rows: dict[str, list[tuple[Any, ...]]] = {}
    for rig in bench.agvs:
        calls[rig.serial], rows[rig.serial] = [], []
        for name in ("step", "brake", "stop_immediately"):
            _spy(rig.computer.profile, name, calls[rig.serial])

    def record(now_us: int) -> None:  # added after the onboard tasks: runs after every AGV's motion group
        for rig in bench.agvs:
            made = calls[rig.serial]
            assert len(made) == 1, f"{rig.serial} at {now_us} us: {made}"
            kind = {"step": "step", "brake": "brake", "stop_immediately": "stop"}[made.pop()]
            p = rig.computer.profile
            rows[rig.serial].append((now_us, kind, p.current, p.accel, rig.computer.wheel_setpoints_rad_s))
        if probe is not None:
            probe(bench, now_us)

    bench.scheduler.add("motion", "test.motion_log", record)
    try:
        bench.run(until_s=until_s)
    except BaseException:
        bench.close()
        raise
    logs = {serial: MotionLog(np.array([r[0] for r in rs]), [r[1] for r in rs], np.array([r[2] for r in rs]),
                              np.array([r[3] for r in rs]), np.array([r[4] for r in rs]))
            for serial, rs in rows.items()}
    return bench, logs


def limit_violations(log: MotionLog, spec: VehicleSpec) -> list[str]:
    """Every period where the log leaves the limits, described; empty when the run kept them."""
    lim, safety = spec.limits, spec.safety
    out: list[str] = []

    def over(values: np.ndarray, limit: float, what: str, where: np.ndarray) -> None:
        bad = where & (np.abs(values) > limit * (1.0 + REL_TOL))
        if bad.any():
            i = int(np.argmax(np.where(bad, np.abs(values), -1.0)))
            out.append(f"{what}: {int(bad.sum())} periods above {limit:g}, worst {values[i]:+.4f} "
                       f"at t = {log.t_us[i] / 1e6:.2f} s ({log.kind[i]})")

    step, brake = log.mask("step"), log.mask("brake")
    v, a = log.twist, log.accel
    for axis, name in ((0, "vx"), (1, "vy")):
        over(v[:, axis], lim.max_speed_m_s, f"{name} speed", step | brake)
        over(a[:, axis], lim.max_accel_m_s2, f"{name} acceleration", step)
    over(v[:, 2], lim.max_yaw_rate_rad_s, "yaw rate", step | brake)
    over(a[:, 2], lim.max_yaw_accel_rad_s2, "yaw acceleration", step)
    # Jerk between two consecutive ruckig periods (a brake starts and ends without a jerk limit).
    both = step[1:] & step[:-1]
    jerk = np.diff(a, axis=0) / DT_S
    over(jerk[:, 0], lim.max_jerk_m_s3, "vx jerk", both)
    over(jerk[:, 1], lim.max_jerk_m_s3, "vy jerk", both)
    over(jerk[:, 2], lim.max_yaw_jerk_rad_s3, "yaw jerk", both)
    # The velocity change over a ruckig period is the mean acceleration: within the limit too.
    mean_accel = np.diff(v, axis=0) / DT_S
    over(mean_accel[:, 0], lim.max_accel_m_s2, "vx mean acceleration", both)
    over(mean_accel[:, 1], lim.max_accel_m_s2, "vy mean acceleration", both)
    # Braking slows the translation along its direction at the stop deceleration, the yaw rate at the
    # deceleration that loads the wheels as much.
    over(np.hypot(a[:, 0], a[:, 1]), safety.stop_decel_m_s2, "braking deceleration", brake)
    over(a[:, 2], safety.stop_decel_m_s2 / spec.wheels.k_m, "braking yaw deceleration", brake)
    return out


def assert_saturation_keeps_direction(log: MotionLog, kinematics: MecanumKinematics, max_wheel_rad_s: float) -> int:
    """The wheel setpoints are the inverse kinematics of the profile's twist times one factor in (0, 1];
    returns how many periods were scaled down."""
    scaled = 0
    for twist, wheels in zip(log.twist, log.wheels_rad_s, strict=True):
        assert np.max(np.abs(wheels)) <= max_wheel_rad_s * (1.0 + REL_TOL)
        out = np.array(kinematics.forward(wheels))
        norm = float(np.linalg.norm(twist))
        if norm == 0.0:
            assert np.allclose(out, 0.0, atol=1e-12)
            continue
        factor = float(out @ twist) / norm**2
        assert 0.0 < factor <= 1.0 + 1e-9
        np.testing.assert_allclose(out, factor * twist, rtol=0.0, atol=1e-9 * max(1.0, norm))
        scaled += factor < 1.0 - 1e-9
    return scaled


@pytest.mark.slow
def test_ruckig_keeps_speed_acceleration_and_jerk_within_the_limits_in_the_smoke_run(tmp_path: Path) -> None:
    bench, logs = logged_run(load_scenario(SCENARIOS_DIR / "smoke.yaml"), None, tmp_path)
    try:
        assert bench.ended_by == "all tasks done"
        spec = bench.scenario.vehicle
        kinematics = MecanumKinematics.from_spec(spec.wheels)
        for serial, log in logs.items():
            assert np.all(np.diff(log.t_us) == rates.RATES["motion"].period_us)  # every period logged
            step = log.mask("step")
            assert step.sum() > 2000  # the run drives: 20 s and more under ruckig
            # The log reaches the limits, so the check below checks something.
            assert np.max(np.abs(log.twist[step, :2])) > 0.99 * spec.limits.max_speed_m_s
            assert np.max(np.abs(log.accel[step, :2])) > 0.99 * spec.limits.max_accel_m_s2
            both = step[1:] & step[:-1]
            jerk = np.diff(log.accel[:, :2], axis=0)[both] / DT_S
            assert np.max(np.abs(jerk)) > 0.99 * spec.limits.max_jerk_m_s3
            assert limit_violations(log, spec) == [], serial
            stop = log.mask("stop")
            assert np.all(log.twist[stop] == 0.0) and np.all(log.accel[stop] == 0.0)
            assert_saturation_keeps_direction(log, kinematics, spec.drive.max_speed_rad_s * SATURATION_SHARE)
    finally:
        bench.close()


@pytest.mark.slow
def test_the_limits_hold_after_a_protective_brake_to_the_warning_speed(tmp_path: Path) -> None:
    """The smoke run with one pedestrian, who steps into agv1's path 2 m ahead once it drives at 0.9 m/s:
    the warning field brakes it to 0.3 m/s, then ruckig takes over again."""
    scenario = replace(load_scenario(SCENARIOS_DIR / "smoke.yaml"), pedestrians=1)
    stepped_in_us: list[int] = []

    def step_in_at_speed(bench: SilBench, now_us: int) -> None:
        body = bench.rig("agv1").firmware.body
        if not stepped_in_us and math.hypot(*body.velocity_world) > 0.9:
            bench.crowd_for_faults().step_into_path(body, 2.0)
            stepped_in_us.append(now_us)

    bench, logs = logged_run(scenario, 7.5, tmp_path, step_in_at_speed)  # steps in near 5.7 s
    try:
        assert stepped_in_us, "agv1 never reached 0.9 m/s"
        log = logs["agv1"]
        after = log.t_us >= stepped_in_us[0]
        brake, step = log.mask("brake") & after, log.mask("step") & after
        assert np.any(brake[:-1] & step[1:]), "no protective brake that ruckig took over from"
        assert np.any(np.abs(log.twist[brake, :2]).max(axis=1) > 0.5)  # it braked from well above the cap
        problems = limit_violations(log, bench.scenario.vehicle)
        if problems:
            raise LimitExceededError("\n".join(problems))
    finally:
        bench.close()


def test_saturation_scales_the_twist_and_keeps_its_direction() -> None:
    """Twists far beyond what the wheels can do come back as the same twist times one factor, with the
    fastest wheel exactly at the limit; twists within the limit come back unchanged."""
    spec = load_scenario(SCENARIOS_DIR / "smoke.yaml").vehicle
    kinematics = MecanumKinematics.from_spec(spec.wheels)
    limit = spec.drive.max_speed_rad_s * SATURATION_SHARE
    rng = np.random.default_rng(5)
    for twist in rng.normal(0.0, [1.5, 1.5, 2.0], size=(500, 3)):
        out = np.array(kinematics.saturate(*twist, limit))
        fastest = float(np.max(np.abs(kinematics.inverse(*twist))))
        if fastest <= limit:
            assert np.array_equal(out, twist)
            continue
        np.testing.assert_allclose(out, twist * (limit / fastest), rtol=1e-12)
        assert math.isclose(float(np.max(np.abs(kinematics.inverse(*out)))), limit, rel_tol=1e-12)
        assert math.isclose(math.atan2(out[1], out[0]), math.atan2(twist[1], twist[0]), abs_tol=1e-12)
