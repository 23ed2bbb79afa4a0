"""Step-response metrics against responses whose metrics are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tools.step_response import step_metrics

TAU_S = 0.05


def _first_order(t: np.ndarray, tau_s: float = TAU_S) -> np.ndarray:
    return 1.0 - np.exp(-t / tau_s)


def _second_order(t: np.ndarray, zeta: float, wn_rad_s: float) -> np.ndarray:
    wd = wn_rad_s * math.sqrt(1.0 - zeta**2)
    phi = math.acos(zeta)
    return 1.0 - np.exp(-zeta * wn_rad_s * t) / math.sqrt(1.0 - zeta**2) * np.sin(wd * t + phi)


def test_a_first_order_response_rises_in_tau_ln9_and_settles_in_tau_ln50() -> None:
    t = np.linspace(0.0, 1.0, 20_001)
    m = step_metrics(t, _first_order(t), 0.0, 1.0)
    assert m.rise_time_s == pytest.approx(TAU_S * math.log(9.0), rel=1e-4)
    assert m.settling_time_s == pytest.approx(TAU_S * math.log(50.0), rel=1e-4)
    assert m.overshoot_percent == 0.0
    assert m.steady_state_error == pytest.approx(0.0, abs=1e-6)  # e^-18 at the end of the record


def test_an_underdamped_second_order_response_overshoots_by_exp_minus_zeta_pi_over_sqrt_one_minus_zeta2() -> None:
    zeta, wn = 0.3, 20.0
    t = np.linspace(0.0, 2.0, 40_001)
    m = step_metrics(t, _second_order(t, zeta, wn), 0.0, 1.0)
    assert m.overshoot_percent == pytest.approx(100.0 * math.exp(-zeta * math.pi / math.sqrt(1.0 - zeta**2)),
                                                rel=1e-4)
    assert m.peak_time_s == pytest.approx(math.pi / (wn * math.sqrt(1.0 - zeta**2)), rel=1e-3)
    # Settled no later than the envelope e^(-zeta wn t) / sqrt(1 - zeta^2) falls to 2 %, and after the peak.
    envelope_s = math.log(1.0 / (0.02 * math.sqrt(1.0 - zeta**2))) / (zeta * wn)
    assert m.settling_time_s is not None
    assert m.peak_time_s < m.settling_time_s <= envelope_s
    assert m.rise_time_s is not None and m.rise_time_s < m.peak_time_s


def test_a_step_down_from_an_offset_gives_the_metrics_of_the_same_step_up() -> None:
    t = np.linspace(0.0, 1.0, 20_001)
    up = step_metrics(t, _first_order(t), 0.0, 1.0)
    down = step_metrics(t, 2.0 + 8.0 * np.exp(-t / TAU_S), 10.0, 2.0)
    assert down.rise_time_s == pytest.approx(up.rise_time_s, rel=1e-9)
    assert down.settling_time_s == pytest.approx(up.settling_time_s, rel=1e-9)
    assert down.overshoot_percent == 0.0
    # and an undershoot below the lower setpoint counts as overshoot
    t2 = np.linspace(0.0, 2.0, 40_001)
    dip = step_metrics(t2, 10.0 - 8.0 * _second_order(t2, 0.5, 20.0), 10.0, 2.0)
    assert dip.overshoot_percent == pytest.approx(100.0 * math.exp(-0.5 * math.pi / math.sqrt(0.75)), rel=1e-4)


def test_crossings_are_interpolated_between_coarse_samples() -> None:
    # A ramp to 1 over 1 s, sampled every 0.25 s: 10 % at 0.1 s, 90 % at 0.9 s, inside 2 % from 0.98 s.
    t = np.array([0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5])
    y = np.minimum(t, 1.0)
    m = step_metrics(t, y, 0.0, 1.0)
    assert m.rise_time_s == pytest.approx(0.8)
    assert m.settling_time_s == pytest.approx(0.98)
    assert m.peak_time_s == pytest.approx(1.0)


def test_settling_counts_from_the_last_exit_from_the_band() -> None:
    t = np.linspace(0.0, 1.0, 11)  # 0.1 s apart
    y = np.array([0.0, 0.5, 1.0, 1.0, 1.0, 1.0, 1.1, 1.0, 1.0, 1.0, 1.0])  # a kick out of the band at 0.6 s
    m = step_metrics(t, y, 0.0, 1.0)
    # back inside 1.02 on the line from (0.6, 1.1) to (0.7, 1.0): 0.6 + 0.08 / 0.1 * 0.1
    assert m.settling_time_s == pytest.approx(0.68)
    assert m.overshoot_percent == pytest.approx(10.0)


def test_a_response_short_of_its_setpoint_has_a_steady_state_error_and_never_settles() -> None:
    t = np.linspace(0.0, 1.0, 20_001)
    m = step_metrics(t, 4.75 * _first_order(t), 0.0, 5.0)  # ends 5 % short
    assert m.steady_state_error == pytest.approx(0.25, rel=1e-5)
    assert m.settling_time_s is None
    assert m.rise_time_s is not None  # 90 % is reached
    half = step_metrics(t, 2.5 * _first_order(t), 0.0, 5.0)
    assert half.rise_time_s is None and half.steady_state_error == pytest.approx(2.5, rel=1e-5)


def test_the_steady_state_is_the_mean_of_the_last_tenth_of_the_record() -> None:
    t = np.linspace(0.0, 1.0, 1001)
    y = np.where(t < 0.5, 1.0, np.where(np.arange(t.size) % 2 == 0, 1.01, 0.97))  # a ripple at the end
    m = step_metrics(t, y, 0.0, 1.0)
    tail = y[t >= 0.9]
    assert m.steady_state_error == pytest.approx(1.0 - float(np.mean(tail)))
    assert m.steady_state_error == pytest.approx(0.01, abs=1e-3)


@pytest.mark.parametrize(("time_s", "values", "initial", "setpoint", "message"), [
    ([], [], 0.0, 1.0, "empty"),
    ([0.0, 0.1, 0.2], [0.0, 0.5], 0.0, 1.0, "differ in length"),
    ([0.0, 0.1], [0.0, 0.5], 2.0, 2.0, "zero step"),
    ([0.0], [0.0], 0.0, 1.0, "at least two"),
    ([0.0, 0.1, 0.1], [0.0, 0.5, 1.0], 0.0, 1.0, "increase strictly"),
    ([0.0, 0.1], [0.0, math.nan], 0.0, 1.0, "finite"),
    ([[0.0, 0.1]], [[0.0, 1.0]], 0.0, 1.0, "1-D"),
    ([0.0, 0.1], [0.0, 1.0], 0.0, math.inf, "finite"),
])
def test_bad_records_are_refused_with_a_reason(time_s: list[float], values: list[float], initial: float,
                                               setpoint: float, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        step_metrics(time_s, values, initial, setpoint)
