"""Seed 000's energy model, eqs. (17)-(19), and the state-of-charge prediction of eq. (32). Charge is in A s
(ew read as pack current, decision 21); the model draws nothing at rest, so only travel costs charge."""

from __future__ import annotations

from collections.abc import Sequence

from fleet_manager.dispatch.shop_floor import ShopFloor


def unit_energy_a(shop: ShopFloor, payload_kg: float, speed_m_s: float | None = None) -> float:
    """Eq. (17): ew = v ((Ws + w) 0.007275 + 1.93645) / Vml, at `speed_m_s` (default Vml)."""
    v = shop.speed_m_s if speed_m_s is None else speed_m_s
    per_kg = shop.energy_slope_a_per_kg
    return v * ((shop.vehicle_mass_kg + payload_kg) * per_kg + shop.energy_constant_a) / shop.speed_m_s


def mean_loaded_unit_energy_a(shop: ShopFloor, payloads_kg: Sequence[float]) -> float:
    """Eq. (18): ewa, the unit energy at the mean part weight (what the paper's estimate (32) uses)."""
    mean_kg = sum(payloads_kg) / len(payloads_kg) if payloads_kg else 0.0
    return (shop.vehicle_mass_kg + mean_kg) * shop.energy_slope_a_per_kg + shop.energy_constant_a


def travel_charge_as(shop: ShopFloor, distance_m: float, payload_kg: float) -> float:
    """Eq. (19) for a leg driven at Vml: ew x travel time."""
    return unit_energy_a(shop, payload_kg) * distance_m / shop.speed_m_s


def predicted_charge_as(shop: ShopFloor, charge_as: float, empty_m: float, loaded_m: float, payload_kg: float) -> float:
    """Eq. (32): the charge left after driving `empty_m` unloaded and `loaded_m` with the part."""
    return charge_as - travel_charge_as(shop, empty_m, 0.0) - travel_charge_as(shop, loaded_m, payload_kg)


def can_reach_swap(shop: ShopFloor, charge_as: float, position: int) -> bool:
    """Constraint (6) kept for ever: from `position` the vehicle still reaches the swap station above Bc x Bl."""
    return charge_as - travel_charge_as(shop, shop.distances_m[position][shop.swap_index], 0.0) >= shop.reserve_as
