"""Seed 000's energy model (eqs. 17, 18, 19, 32) against values worked out by hand."""

from __future__ import annotations

import pytest

from fleet_manager.dispatch.energy import (
    can_reach_swap,
    mean_loaded_unit_energy_a,
    predicted_charge_as,
    travel_charge_as,
    unit_energy_a,
)
from fleet_manager.dispatch.shop_floor import PAPER_SHOP_FLOOR as SHOP


def test_unit_energy_empty_and_loaded() -> None:
    # 1310 * 0.007275 + 1.93645 = 9.530250 + 1.93645 at Vml
    assert unit_energy_a(SHOP, 0.0) == pytest.approx(11.466700, abs=1e-9)
    # half speed, 1000 kg: 0.25 * (2310 * 0.007275 + 1.93645) / 0.5 = 0.5 * 18.741700
    assert unit_energy_a(SHOP, 1000.0, speed_m_s=0.25) == pytest.approx(9.370850, abs=1e-9)


def test_travel_charge_and_mean_unit_energy() -> None:
    # 20 m at 0.5 m/s = 40 s with 600 kg: 40 * (1910 * 0.007275 + 1.93645) = 40 * 15.8317
    assert travel_charge_as(SHOP, 20.0, 600.0) == pytest.approx(633.268, abs=1e-6)
    assert mean_loaded_unit_energy_a(SHOP, [200.0, 1000.0]) == pytest.approx(15.8317, abs=1e-9)
    # 10 m empty (20 s) and 20 m with 600 kg from a full 6 Ah battery (21600 A s)
    assert predicted_charge_as(SHOP, 21600.0, 10.0, 20.0, 600.0) == pytest.approx(21600.0 - 229.334 - 633.268)


def test_swap_station_reachability_at_the_threshold() -> None:
    # station W1 (2, 4) to the swap station (24, 12): 30 m empty = 60 s * 11.4667 A = 688.002 A s; reserve 1080 A s
    w1 = 0
    assert SHOP.distances_m[w1][SHOP.swap_index] == 30.0
    assert SHOP.reserve_as == pytest.approx(1080.0)
    assert can_reach_swap(SHOP, 1080.0 + 688.002 + 1e-6, w1)
    assert not can_reach_swap(SHOP, 1080.0 + 688.002 - 1e-3, w1)
