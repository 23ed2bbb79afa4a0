"""PID with derivative on measurement, a filtered derivative, feed-forward and clamping anti-windup."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PidGains:
    kp: float
    ki: float
    kd: float
    feedforward_gain: float = 0.0  # times the setpoint, e.g. the viscous friction b for a wheel
    output_limit: float = math.inf  # symmetric: the output stays within ±output_limit
    derivative_filter_s: float = 0.0  # first-order low-pass time constant on the D term; 0 = none

    def __post_init__(self) -> None:
        if not self.output_limit > 0.0:
            raise ValueError(f"output_limit must be positive, got {self.output_limit}")
        if self.derivative_filter_s < 0.0:
            raise ValueError(f"derivative_filter_s must be >= 0, got {self.derivative_filter_s}")


class PidController:
    """One loop. Output = kp e + ki ∫e + kd d(-measurement)/dt + feedforward_gain setpoint + feedforward.

    The derivative acts on the measurement, so a setpoint step gives no derivative kick. Anti-windup is
    conditional integration: while the output is saturated, the integrator does not move further in the
    direction of the saturation, so it never stores error that must later be unwound as overshoot.
    """

    def __init__(self, gains: PidGains) -> None:
        self.gains = gains
        self._integral = 0.0
        self._previous_measurement: float | None = None
        self._derivative = 0.0

    @property
    def integral(self) -> float:
        """The integral of the error (error unit × s); the I term is ki times this."""
        return self._integral

    def reset(self) -> None:
        self._integral = 0.0
        self._previous_measurement = None
        self._derivative = 0.0

    def update(self, setpoint: float, measurement: float, dt_s: float, feedforward: float = 0.0) -> float:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        g = self.gains
        error = setpoint - measurement

        # The first call has no previous measurement: no derivative rather than a spike from zero.
        raw_derivative = 0.0
        previous = self._previous_measurement
        if previous is not None:
            raw_derivative = -(measurement - previous) / dt_s
        self._previous_measurement = measurement
        # Backward-Euler first-order filter; alpha = 1 (no filtering) when the time constant is 0.
        alpha = dt_s / (g.derivative_filter_s + dt_s)
        derivative = self._derivative = self._derivative + alpha * (raw_derivative - self._derivative)

        ki, limit = g.ki, g.output_limit
        rest = g.kp * error + g.kd * derivative + g.feedforward_gain * setpoint + feedforward
        candidate_integral = self._integral + error * dt_s
        unclamped = rest + ki * candidate_integral
        pushing_further = (unclamped > limit and ki * error > 0.0) or (unclamped < -limit and ki * error < 0.0)
        if not pushing_further:
            self._integral = candidate_integral
        output = rest + ki * self._integral
        return min(max(output, -limit), limit)


class WheelPidBank:
    """Four speed loops, one per wheel in the order FL, FR, RL, RR: speeds in rad/s, output torques in N·m."""

    def __init__(self, gains: PidGains | Sequence[PidGains]) -> None:
        per_wheel = [gains] * 4 if isinstance(gains, PidGains) else list(gains)
        if len(per_wheel) != 4:
            raise ValueError(f"expected one PidGains or four, got {len(per_wheel)}")
        self._controllers = tuple(PidController(g) for g in per_wheel)

    @property
    def controllers(self) -> tuple[PidController, ...]:
        return self._controllers

    def reset(self) -> None:
        for controller in self._controllers:
            controller.reset()

    def update(
        self,
        setpoints_rad_s: np.ndarray,
        measured_rad_s: np.ndarray,
        dt_s: float,
        feedforward_nm: np.ndarray | None = None,
    ) -> np.ndarray:
        setpoints = _four(setpoints_rad_s, "setpoints_rad_s")
        measured = _four(measured_rad_s, "measured_rad_s")
        feedforward = np.zeros(4) if feedforward_nm is None else _four(feedforward_nm, "feedforward_nm")
        return np.array(self.update_floats(setpoints.tolist(), measured.tolist(), dt_s, feedforward.tolist()),
                        dtype=np.float64)

    def update_floats(self, setpoints_rad_s: Sequence[float], measured_rad_s: Sequence[float], dt_s: float,
                      feedforward_nm: Sequence[float]) -> list[float]:
        """`update` on four plain floats each, without numpy (the wheel loop's path: a 4-element array
        costs more in numpy's call overhead than the arithmetic). The same results, bit for bit."""
        if not len(setpoints_rad_s) == len(measured_rad_s) == len(feedforward_nm) == 4:
            raise ValueError("expected 4 setpoints, measurements and feed-forwards (FL, FR, RL, RR)")
        loops = zip(self._controllers, setpoints_rad_s, measured_rad_s, feedforward_nm, strict=True)
        return [c.update(sp, m, dt_s, ff) for c, sp, m, ff in loops]


def _four(values: np.ndarray, name: str) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64)
    if array.shape != (4,):
        raise ValueError(f"{name}: expected 4 values (FL, FR, RL, RR), got shape {array.shape}")
    return array
