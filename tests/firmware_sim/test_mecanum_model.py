"""The Mecanum wheel-floor contact model, as pure arithmetic (no physics engine)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_sim.mecanum_model import ROLLER_DIRECTIONS_BODY, MecanumContactModel, wheel_positions_body
from interfaces.vehicle import VehicleSpec, load_vehicle

UNLOCKED = (False, False, False, False)
LOCKED = (True, True, True, True)
HUGE = (1e9, 1e9, 1e9, 1e9)


@pytest.fixture(scope="module")
def vehicle() -> VehicleSpec:
    return load_vehicle()


@pytest.fixture
def model(vehicle: VehicleSpec) -> MecanumContactModel:
    c, w = vehicle.chassis, vehicle.wheels
    return MecanumContactModel(w.radius_m, w.half_wheelbase_m, w.half_track_m, w.inertia_kg_m2, c.mass_kg,
                               _yaw_inertia(vehicle))


def _yaw_inertia(vehicle: VehicleSpec) -> float:
    c = vehicle.chassis
    return c.mass_kg * (c.length_m**2 + c.width_m**2) / 12.0


def ros2_inverse_kinematics(vehicle: VehicleSpec, vx: float, vy: float, wz: float) -> tuple[float, ...]:
    """ros2_controllers mecanum_drive_controller, written out from docs/architecture.md."""
    k, r = vehicle.wheels.k_m, vehicle.wheels.radius_m
    return ((vx - vy - k * wz) / r, (vx + vy + k * wz) / r, (vx + vy - k * wz) / r, (vx - vy + k * wz) / r)


def _after(model: MecanumContactModel, vehicle: VehicleSpec, speeds: tuple[float, ...],
           twist: tuple[float, float, float], impulses: list[float], locked: tuple[bool, ...] = UNLOCKED
           ) -> tuple[tuple[float, float, float, float], tuple[float, float, float]]:
    """Wheel speeds and chassis twist after the impulses act (Newton's third law, by hand)."""
    m, iz = vehicle.chassis.mass_kg, _yaw_inertia(vehicle)
    positions = wheel_positions_body(vehicle.wheels.half_wheelbase_m, vehicle.wheels.half_track_m)
    fx = sum(j * u[0] for j, u in zip(impulses, ROLLER_DIRECTIONS_BODY, strict=True))
    fy = sum(j * u[1] for j, u in zip(impulses, ROLLER_DIRECTIONS_BODY, strict=True))
    tz = sum(j * (p[0] * u[1] - p[1] * u[0]) for j, u, p in zip(impulses, ROLLER_DIRECTIONS_BODY, positions,
                                                                  strict=True))
    new_twist = (twist[0] + fx / m, twist[1] + fy / m, twist[2] + tz / iz)
    new_speeds = tuple(0.0 if lk else w + model.wheel_speed_change_rad_s(j)
                       for w, j, lk in zip(speeds, impulses, locked, strict=True))
    return new_speeds, new_twist  # type: ignore[return-value]


def test_geometry(vehicle: VehicleSpec) -> None:
    s = 1 / math.sqrt(2)
    assert [c for u in ROLLER_DIRECTIONS_BODY for c in u] == pytest.approx([s, -s, s, s, s, s, s, -s])
    for ux, uy in ROLLER_DIRECTIONS_BODY:
        assert math.hypot(ux, uy) == pytest.approx(1.0)
    assert wheel_positions_body(0.3, 0.25) == ((0.3, 0.25), (0.3, -0.25), (-0.3, 0.25), (-0.3, -0.25))


def test_effective_radius(model: MecanumContactModel, vehicle: VehicleSpec) -> None:
    assert model.rho_m == pytest.approx(vehicle.wheels.radius_m / math.sqrt(2))


@pytest.mark.parametrize("twist", [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (0.5, -0.3, 0.4),
                                   (-0.8, 0.2, -1.1)])
def test_the_slip_constraint_is_the_ros2_inverse_kinematics(model: MecanumContactModel, vehicle: VehicleSpec,
                                                            twist: tuple[float, float, float]) -> None:
    speeds = ros2_inverse_kinematics(vehicle, *twist)
    assert model.roller_slip_m_s(speeds, twist) == pytest.approx((0, 0, 0, 0), abs=1e-12)  # type: ignore[arg-type]
    assert model.contact_impulses(speeds, twist, HUGE, UNLOCKED) == pytest.approx([0, 0, 0, 0], abs=1e-12)  # type: ignore[arg-type]
    assert model.contact_impulses(speeds, twist, (1e-6,) * 4, UNLOCKED) == pytest.approx([0, 0, 0, 0], abs=1e-12)  # type: ignore[arg-type]


def test_consistent_pairs_over_random_twists(model: MecanumContactModel, vehicle: VehicleSpec) -> None:
    rng = np.random.default_rng(402)
    for vx, vy, wz in rng.uniform(-2.0, 2.0, size=(200, 3)):
        twist = (float(vx), float(vy), float(wz))
        speeds = ros2_inverse_kinematics(vehicle, *twist)
        slip = model.roller_slip_m_s(speeds, twist)  # type: ignore[arg-type]
        assert max(abs(s) for s in slip) < 1e-12
        assert max(abs(j) for j in model.contact_impulses(speeds, twist, HUGE, UNLOCKED)) < 1e-9  # type: ignore[arg-type]


def test_slip_sign_and_magnitude(model: MecanumContactModel) -> None:
    # chassis still, every wheel turning forward at 10 rad/s: the roller slips forward at rho * omega
    slip = model.roller_slip_m_s((10.0, 10.0, 10.0, 10.0), (0.0, 0.0, 0.0))
    assert slip == pytest.approx((10 * model.rho_m,) * 4)
    # wheels still, chassis forward: contact moves forward relative to the roller, slip negative
    slip = model.roller_slip_m_s((0.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    assert slip == pytest.approx((-1 / math.sqrt(2),) * 4)


def _a_matrix(model: MecanumContactModel, vehicle: VehicleSpec, locked: tuple[bool, ...]) -> np.ndarray:
    """A = rho^2 / I_w (unlocked wheels) + G M^-1 G^T, built here from its definition."""
    g = np.array(model.G)
    m_inv = np.diag([1 / vehicle.chassis.mass_kg, 1 / vehicle.chassis.mass_kg, 1 / _yaw_inertia(vehicle)])
    wheel = [0.0 if lk else model.rho_m**2 / vehicle.wheels.inertia_kg_m2 for lk in locked]
    return np.diag(wheel) + g @ m_inv @ g.T


@pytest.mark.parametrize(
    ("speeds", "twist"),
    [((10.0, 10.0, 10.0, 10.0), (0.0, 0.0, 0.0)), ((-5.0, 5.0, 5.0, -5.0), (0.0, 0.0, 0.0)),
     ((3.0, -1.0, 2.0, 0.0), (0.4, -0.2, 0.3)), ((0.0, 0.0, 0.0, 0.0), (1.0, 0.5, -0.5))],
)
def test_unlimited_impulses_cancel_the_slip_exactly(model: MecanumContactModel, vehicle: VehicleSpec,
                                                    speeds: tuple[float, float, float, float],
                                                    twist: tuple[float, float, float]) -> None:
    slip = np.array(model.roller_slip_m_s(speeds, twist))
    impulses = model.contact_impulses(speeds, twist, HUGE, UNLOCKED)
    assert _a_matrix(model, vehicle, UNLOCKED) @ np.array(impulses) == pytest.approx(slip, abs=1e-12)
    new_speeds, new_twist = _after(model, vehicle, speeds, twist, impulses)
    assert model.roller_slip_m_s(new_speeds, new_twist) == pytest.approx((0, 0, 0, 0), abs=1e-12)


def test_spinning_wheels_push_the_chassis_along_their_rollers(model: MecanumContactModel,
                                                             vehicle: VehicleSpec) -> None:
    speeds = (10.0, 10.0, 10.0, 10.0)
    impulses = model.contact_impulses(speeds, (0.0, 0.0, 0.0), HUGE, UNLOCKED)
    assert all(j > 0 for j in impulses)
    assert impulses == pytest.approx([impulses[0]] * 4)
    new_speeds, new_twist = _after(model, vehicle, speeds, (0.0, 0.0, 0.0), impulses)
    assert new_twist[0] > 0 and new_twist[1:] == pytest.approx((0.0, 0.0), abs=1e-12)
    assert all(0 < w < 10.0 for w in new_speeds)  # the floor's reaction slows the wheels


def test_wheel_speed_change_opposes_the_impulse(model: MecanumContactModel, vehicle: VehicleSpec) -> None:
    assert model.wheel_speed_change_rad_s(0.5) == pytest.approx(-model.rho_m * 0.5 / vehicle.wheels.inertia_kg_m2)
    assert model.wheel_speed_change_rad_s(-0.5) == -model.wheel_speed_change_rad_s(0.5)
    assert model.wheel_speed_change_rad_s(0.0) == 0.0


def test_impulses_respect_friction_limits(model: MecanumContactModel) -> None:
    limit = 0.05
    impulses = model.contact_impulses((30.0, 30.0, 30.0, 30.0), (0.0, 0.0, 0.0), (limit,) * 4, UNLOCKED)
    assert impulses == pytest.approx([limit] * 4)  # all four slip at the Coulomb limit, pushing forward
    impulses = model.contact_impulses((-30.0, 30.0, 30.0, -30.0), (0.0, 0.0, 0.0), (limit,) * 4, UNLOCKED)
    assert impulses == pytest.approx([-limit, limit, limit, -limit])


def test_one_low_friction_wheel_slips_while_the_others_grip(model: MecanumContactModel,
                                                            vehicle: VehicleSpec) -> None:
    speeds, twist = (10.0, 10.0, 10.0, 10.0), (0.0, 0.0, 0.0)
    free = model.contact_impulses(speeds, twist, HUGE, UNLOCKED)
    limits = (20.0, 20.0, 1.0, 20.0)
    assert free[2] > limits[2] and all(abs(free[i]) < limits[i] for i in (0, 1, 3))
    impulses = model.contact_impulses(speeds, twist, limits, UNLOCKED)
    for j, lim in zip(impulses, limits, strict=True):
        assert abs(j) <= lim + 1e-12
    assert impulses[2] == pytest.approx(1.0)
    # the gripping wheels still satisfy their rows of A J = s: projected Gauss-Seidel converged
    residual = np.array(model.roller_slip_m_s(speeds, twist)) - _a_matrix(model, vehicle, UNLOCKED) @ impulses
    assert np.abs(residual[[0, 1, 3]]).max() < 1e-6
    assert residual[2] > 0  # the limited wheel keeps slipping forward


def test_random_cases_never_exceed_the_limits(model: MecanumContactModel) -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        speeds = tuple(float(v) for v in rng.uniform(-30, 30, 4))
        twist = tuple(float(v) for v in rng.uniform(-2, 2, 3))
        limits = tuple(float(v) for v in rng.uniform(0.001, 0.5, 4))
        locked = tuple(bool(b) for b in rng.integers(0, 2, 4))
        impulses = model.contact_impulses(speeds, twist, limits, locked)  # type: ignore[arg-type]
        assert all(abs(j) <= lim + 1e-12 for j, lim in zip(impulses, limits, strict=True))


def test_a_locked_wheel_counts_as_not_turning(model: MecanumContactModel) -> None:
    locked = (False, True, False, False)
    twist = (0.3, 0.1, 0.0)
    a = model.contact_impulses((5.0, 99.0, 5.0, 5.0), twist, HUGE, locked)
    b = model.contact_impulses((5.0, 0.0, 5.0, 5.0), twist, HUGE, locked)
    assert a == b
    c = model.contact_impulses((5.0, 0.0, 5.0, 5.0), twist, HUGE, UNLOCKED)
    assert a != pytest.approx(c)  # locked means infinite inertia, not just zero speed


def test_one_locked_wheel_unlimited_zeroes_its_slip_without_turning(model: MecanumContactModel,
                                                                     vehicle: VehicleSpec) -> None:
    locked = (True, False, False, False)
    speeds, twist = (0.0, 4.0, 4.0, 4.0), (0.2, 0.0, 0.0)
    impulses = model.contact_impulses(speeds, twist, HUGE, locked)
    new_speeds, new_twist = _after(model, vehicle, speeds, twist, impulses, locked)
    assert new_speeds[0] == 0.0
    assert model.roller_slip_m_s(new_speeds, new_twist) == pytest.approx((0, 0, 0, 0), abs=1e-12)


@pytest.mark.parametrize("twist", [(1.0, 0.0, 0.0), (1e-3, 0.0, 0.0), (0.0, 1e-4, 0.0), (0.0, 0.0, 1e-3),
                                   (0.3, -0.2, 0.5), (1e-9, 1e-9, 0.0)])
def test_all_wheels_locked_stop_the_chassis_without_side_effects(model: MecanumContactModel, vehicle: VehicleSpec,
                                                                  twist: tuple[float, float, float]) -> None:
    """Four locked wheels: A = G M^-1 G^T is singular (rank 3); the impulses must still stop the chassis
    exactly, and must not turn a push in one direction into motion in another."""
    impulses = model.contact_impulses((0.0, 0.0, 0.0, 0.0), twist, HUGE, LOCKED)
    assert max(abs(j) for j in impulses) < 1e3 * max(abs(v) for v in twist) + 1e-9
    _, new_twist = _after(model, vehicle, (0.0,) * 4, twist, impulses, LOCKED)
    scale = max(abs(v) for v in twist)
    assert new_twist == pytest.approx((0.0, 0.0, 0.0), abs=1e-9 * scale)


def test_all_wheels_locked_with_friction_limit_decelerate_without_reversing(model: MecanumContactModel,
                                                                            vehicle: VehicleSpec) -> None:
    limit = 0.6 * vehicle.chassis.mass_kg * 9.81 / 4 * 0.002  # mu N dt for one 2 ms step
    twist = (1.0, 0.0, 0.0)
    for _ in range(1000):
        impulses = model.contact_impulses((0.0,) * 4, twist, (limit,) * 4, LOCKED)
        assert all(abs(j) <= limit + 1e-12 for j in impulses)
        _, twist = _after(model, vehicle, (0.0,) * 4, twist, impulses, LOCKED)
        assert twist[0] >= -1e-12
        assert abs(twist[1]) < 1e-9 and abs(twist[2]) < 1e-9
    assert twist == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_set_mass_changes_the_response(model: MecanumContactModel, vehicle: VehicleSpec) -> None:
    speeds, twist = (10.0,) * 4, (0.0, 0.0, 0.0)
    light = model.contact_impulses(speeds, twist, HUGE, UNLOCKED)
    model.set_mass(vehicle.chassis.mass_kg * 3, _yaw_inertia(vehicle) * 3)
    heavy = model.contact_impulses(speeds, twist, HUGE, UNLOCKED)
    assert heavy[0] > light[0]  # a heavier chassis takes more impulse to match the wheels
    m3 = vehicle.chassis.mass_kg * 3
    dv = sum(j * u[0] for j, u in zip(heavy, ROLLER_DIRECTIONS_BODY, strict=True)) / m3
    rim = (10.0 + model.wheel_speed_change_rad_s(heavy[0])) * vehicle.wheels.radius_m
    assert dv == pytest.approx(rim)  # rolling: chassis speed equals rim speed after the step
