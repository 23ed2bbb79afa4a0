"""The traction energy the BMS counts per metre is linear in the vehicle's total mass, with the slope of
the seed-000 energy model (docs/decisions.md, 'Energy model'): ew = v ((Ws + w) 0.007275 + 1.93645) / Vml,
ew read as the pack current in A, converted to power at the pack's nominal voltage."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from firmware_sim.plant import Plant
from firmware_sim.sensor_nodes import BmsNode
from interfaces import rates
from interfaces.layout import GraphEdge, GraphNode, Layout
from interfaces.vehicle import VehicleSpec, load_vehicle

DT_S = 0.002  # the physics rate group (500 Hz)
SPEED_M_S = 0.5  # the seed's Vml
SEED_SLOPE_A_PER_KG = 0.007275  # ew per kg of total mass at v = Vml
SEED_INTERCEPT_A = 1.93645
# Steady cruise from 4 s (the ramp to speed takes 1 s) for 20 s: 10 m. Both ends are BMS sample
# instants (boot 20 ms, then every 100 ms), so the energy between them is exactly what it counted.
WINDOW_US = (4_020_000, 24_020_000)
MASSES_KG = (120.0, 220.0, 520.0)  # the MX-1 empty, with 100 kg and with 400 kg on board


def _layout() -> Layout:
    nodes = {"a": GraphNode("a", 1.0, 1.0, 0.0, "a"), "b": GraphNode("b", 2.0, 1.0, 0.0, "b")}
    return Layout(name="energy floor", map_id="energy", floor_size_m=(20.0, 4.0), wall_thickness_m=0.2,
                  wall_height_m=1.0, shelves=(), nodes=nodes, edges=(GraphEdge("a-b", "a", "b", 1.0),),
                  source="test_energy_model.py")


def _traction_energy_per_m(spec: VehicleSpec) -> tuple[float, float]:
    """Drive straight at SPEED_M_S with a per-wheel speed PI on the motor torques; return the energy the
    BMS counted over the window less its idle load, per metre, and the distance of the window."""
    plant = Plant(_layout(), DT_S)
    try:
        return _cruise(plant, spec)
    finally:
        plant.close()


def _cruise(plant: Plant, spec: VehicleSpec) -> tuple[float, float]:
    agv = plant.add_agv("agv", spec, 2.0, 2.0, 0.0)
    bms = BmsNode(spec.battery, agv.wheels)
    target_rad_s = SPEED_M_S / spec.wheels.radius_m
    integral = [0.0] * 4
    for port in agv.wheels:
        port.brake_engaged = False
    marks: list[tuple[float, float]] = []
    firmware_us = rates.RATES["device_firmware"].period_us
    while len(marks) < 2:
        setpoint = target_rad_s * min(1.0, plant.time_s)  # 0.5 m/s^2, the MX-1's limit
        for i, port in enumerate(agv.wheels):
            error = setpoint - port.speed_rad_s
            integral[i] += error * DT_S
            port.motor_torque_nm = 20.0 * error + 200.0 * integral[i]
        plant.step()
        now_us = plant.steps * round(DT_S * 1e6)
        for t_us in range(now_us - round(DT_S * 1e6) + firmware_us, now_us + 1, firmware_us):
            bms.tick(t_us)
        if now_us in WINDOW_US:
            marks.append((bms.energy_used_j, agv.distance_m))
    assert agv.twist_body[0] == pytest.approx(SPEED_M_S, rel=1e-6)
    (e0, d0), (e1, d1) = marks
    idle_j = spec.battery.idle_power_w * (WINDOW_US[1] - WINDOW_US[0]) / 1e6
    return (e1 - e0 - idle_j) / (d1 - d0), d1 - d0


def _with_mass(spec: VehicleSpec, mass_kg: float) -> VehicleSpec:
    return dataclasses.replace(spec, chassis=dataclasses.replace(spec.chassis, mass_kg=mass_kg))


def test_energy_per_metre_is_linear_in_mass_with_the_seed_slope() -> None:
    spec = load_vehicle()
    per_m = []
    for mass in MASSES_KG:
        energy, distance = _traction_energy_per_m(_with_mass(spec, mass))
        assert distance == pytest.approx(10.0, rel=1e-3)
        per_m.append(energy)
    slope, intercept = np.polyfit(MASSES_KG, per_m, 1)
    volts = spec.battery.nominal_voltage_v
    seed_slope = SEED_SLOPE_A_PER_KG * volts / SPEED_M_S  # J per metre and kg
    assert slope == pytest.approx(seed_slope, rel=0.02)  # measured -0.8 % (decision 21)
    # linear, as the seed's model: the three points on one line
    fitted = np.polyval([slope, intercept], MASSES_KG)
    assert np.max(np.abs(fitted - per_m)) < 0.005 * min(per_m)
    # what the vehicle itself adds, mass aside: its bearing and gearbox losses 4 b w^2 through the
    # efficiency (the seed's constant, 1.93645 A, belongs to its own vehicle and is not reproduced)
    wheel_rad_s = SPEED_M_S / spec.wheels.radius_m
    viscous_j_m = 4 * spec.wheels.viscous_friction_nm_s * wheel_rad_s**2 / SPEED_M_S / spec.battery.drive_efficiency
    assert intercept == pytest.approx(viscous_j_m, rel=0.02)
    assert intercept < SEED_INTERCEPT_A * volts / SPEED_M_S
