"""Step-response metrics of a sampled response: 10-90 % rise time, percent overshoot, 2 % settling time
and steady-state error (the classical definitions, e.g. Ogata, Modern Control Engineering, 5.3).

Times are measured from the first sample, which is taken to be the instant of the step. The response is
normalised as (value - initial) / (setpoint - initial), so a step down is measured as a step up. Crossing
times are interpolated linearly between samples, so a coarse record still gives times finer than its
sampling period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

RISE_LOW = 0.1
RISE_HIGH = 0.9
SETTLING_BAND = 0.02
STEADY_STATE_FRACTION = 0.1  # the steady state is the mean over this last share of the record's duration


@dataclass(frozen=True)
class StepMetrics:
    rise_time_s: float | None  # 10 % to 90 % of the step; None if 90 % is never reached
    overshoot_percent: float  # peak beyond the setpoint, in % of the step; 0 without overshoot
    settling_time_s: float | None  # from the step until it stays within 2 % of the step; None if it never does
    steady_state_error: float  # setpoint minus the mean of the record's last 10 % (the value's unit, signed)
    peak_time_s: float  # when the normalised response is largest


def step_metrics(time_s: ArrayLike, values: ArrayLike, initial: float, setpoint: float,
                 settling_band: float = SETTLING_BAND,
                 steady_state_fraction: float = STEADY_STATE_FRACTION) -> StepMetrics:
    """Metrics of `values` (sampled at `time_s`, strictly increasing, the step at time_s[0]) answering a
    step from `initial` to `setpoint`. Raises ValueError on an empty or mismatched record, non-finite
    samples, time that does not increase, or a zero step."""
    t = np.asarray(time_s, dtype=np.float64)
    y = np.asarray(values, dtype=np.float64)
    if t.ndim != 1 or y.ndim != 1:
        raise ValueError(f"time and values must be 1-D, got shapes {t.shape} and {y.shape}")
    if t.size == 0:
        raise ValueError("an empty record has no step response")
    if t.size != y.size:
        raise ValueError(f"time and values differ in length: {t.size} and {y.size}")
    if t.size < 2:
        raise ValueError("a step response needs at least two samples")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise ValueError("time and values must be finite")
    if not np.all(np.diff(t) > 0.0):
        raise ValueError("time must increase strictly")
    if not (math.isfinite(initial) and math.isfinite(setpoint)):
        raise ValueError(f"initial and setpoint must be finite, got {initial} and {setpoint}")
    step = setpoint - initial
    if step == 0.0:
        raise ValueError(f"a zero step (initial = setpoint = {setpoint}) has no step response")
    if not 0.0 < settling_band < 1.0:
        raise ValueError(f"settling_band must be in (0, 1), got {settling_band}")
    if not 0.0 < steady_state_fraction <= 1.0:
        raise ValueError(f"steady_state_fraction must be in (0, 1], got {steady_state_fraction}")

    tau = t - t[0]
    n = (y - initial) / step
    t_low, t_high = _first_reach(tau, n, RISE_LOW), _first_reach(tau, n, RISE_HIGH)
    rise = None if t_low is None or t_high is None else t_high - t_low
    peak = int(np.argmax(n))
    tail = tau >= tau[-1] * (1.0 - steady_state_fraction)
    return StepMetrics(
        rise_time_s=rise,
        overshoot_percent=max(0.0, float(n[peak]) - 1.0) * 100.0,
        settling_time_s=_settling(tau, n, settling_band),
        steady_state_error=setpoint - float(np.mean(y[tail])),
        peak_time_s=float(tau[peak]),
    )


def _first_reach(tau: np.ndarray, n: np.ndarray, level: float) -> float | None:
    """The first time the normalised response reaches `level`, interpolated; None if it never does."""
    above = np.flatnonzero(n >= level)
    if above.size == 0:
        return None
    i = int(above[0])
    if i == 0:
        return 0.0
    return _cross(tau, n, i - 1, level)


def _settling(tau: np.ndarray, n: np.ndarray, band: float) -> float | None:
    """When the response enters the band around 1 for the last time; None if the last sample is outside."""
    outside = np.flatnonzero(np.abs(n - 1.0) > band)
    if outside.size == 0:
        return 0.0
    i = int(outside[-1])
    if i == n.size - 1:
        return None
    edge = 1.0 + band if n[i] > 1.0 else 1.0 - band
    return _cross(tau, n, i, edge)


def _cross(tau: np.ndarray, n: np.ndarray, i: int, level: float) -> float:
    """The time between samples i and i + 1 at which the straight line between them meets `level`."""
    a, b = float(n[i]), float(n[i + 1])
    fraction = 0.0 if b == a else (level - a) / (b - a)
    return float(tau[i] + min(max(fraction, 0.0), 1.0) * (tau[i + 1] - tau[i]))
