"""Wheel-floor forces of a Mecanum chassis, for a rigid-body engine that has no Mecanum wheel.

A Mecanum wheel's rollers turn freely, so the contact transmits force only along one direction u_i
(in the body frame FL, RR: (1, -1)/sqrt(2); FR, RL: (1, 1)/sqrt(2)), with an effective radius
rho = r / sqrt(2): the roller-direction contact velocity of a wheel that does not slip is rho * omega.
These are the ros2_controllers equations read as a constraint.

Each physics step, after the motor torques have changed the wheel speeds, we solve for the four
contact impulses J that cancel the roller slip s = rho * omega - G @ twist, coupled through the
chassis (mass and yaw inertia) and each wheel's inertia:  A J = s  with
A = rho^2 / I_w * I + G M^-1 G^T. Each |J_i| is limited by Coulomb friction mu_i N_i dt; if a limit
binds, projected Gauss-Seidel finds the rest (the wheel slips). A wheel held by its brake is treated
as locked (infinite inertia) for that step.

The hot path works on plain floats: for four wheels, Python arithmetic beats numpy's per-call cost.
"""

from __future__ import annotations

import math

import numpy as np

_S = 1.0 / math.sqrt(2.0)
ROLLER_DIRECTIONS_BODY: tuple[tuple[float, float], ...] = ((_S, -_S), (_S, _S), (_S, _S), (_S, -_S))
_PGS_ITERATIONS = 12

Vec4 = tuple[float, float, float, float]
Matrix = tuple[tuple[float, ...], ...]


def wheel_positions_body(half_wheelbase_m: float, half_track_m: float) -> tuple[tuple[float, float], ...]:
    """Contact points (x, y) in the body frame, order FL, FR, RL, RR."""
    lx, ly = half_wheelbase_m, half_track_m
    return ((lx, ly), (lx, -ly), (-lx, ly), (-lx, -ly))


class MecanumContactModel:
    def __init__(self, radius_m: float, half_wheelbase_m: float, half_track_m: float,
                 wheel_inertia_kg_m2: float, mass_kg: float, yaw_inertia_kg_m2: float) -> None:
        self.rho_m = radius_m / math.sqrt(2.0)
        self.wheel_inertia_kg_m2 = wheel_inertia_kg_m2
        p = wheel_positions_body(half_wheelbase_m, half_track_m)
        u = ROLLER_DIRECTIONS_BODY
        # Row i maps the body twist (vx, vy, wz) to wheel i's contact velocity along u_i.
        self.G: Matrix = tuple((u[i][0], u[i][1], p[i][0] * u[i][1] - p[i][1] * u[i][0]) for i in range(4))
        self.set_mass(mass_kg, yaw_inertia_kg_m2)

    def set_mass(self, mass_kg: float, yaw_inertia_kg_m2: float) -> None:
        """Payload changes the chassis mass; the cached system matrices follow."""
        g = np.array(self.G)
        self._chassis_term = g @ np.diag([1.0 / mass_kg, 1.0 / mass_kg, 1.0 / yaw_inertia_kg_m2]) @ g.T
        self._systems: dict[tuple[bool, ...], tuple[Matrix, Matrix]] = {}

    def _system(self, locked: tuple[bool, ...]) -> tuple[Matrix, Matrix]:
        cached = self._systems.get(locked)
        if cached is None:
            wheel_term = [0.0 if lk else self.rho_m**2 / self.wheel_inertia_kg_m2 for lk in locked]
            a = self._chassis_term + np.diag(wheel_term)
            # With every wheel locked A = G M^-1 G^T has rank 3 (four contacts, three chassis degrees
            # of freedom): its inverse does not exist, the pseudo-inverse gives the least-norm impulses.
            a_inv = np.linalg.pinv(a) if all(locked) else np.linalg.inv(a)
            cached = (tuple(tuple(float(v) for v in row) for row in a),
                      tuple(tuple(float(v) for v in row) for row in a_inv))
            self._systems[locked] = cached
        return cached

    def roller_slip_m_s(self, wheel_speeds_rad_s: Vec4, twist_body: tuple[float, float, float]) -> Vec4:
        vx, vy, wz = twist_body
        rho = self.rho_m
        g = self.G
        return (
            rho * wheel_speeds_rad_s[0] - (g[0][0] * vx + g[0][1] * vy + g[0][2] * wz),
            rho * wheel_speeds_rad_s[1] - (g[1][0] * vx + g[1][1] * vy + g[1][2] * wz),
            rho * wheel_speeds_rad_s[2] - (g[2][0] * vx + g[2][1] * vy + g[2][2] * wz),
            rho * wheel_speeds_rad_s[3] - (g[3][0] * vx + g[3][1] * vy + g[3][2] * wz),
        )

    def contact_impulses(self, wheel_speeds_rad_s: Vec4, twist_body: tuple[float, float, float],
                         impulse_limits_n_s: Vec4, locked: tuple[bool, ...]) -> list[float]:
        """Impulses J (N s) along each wheel's roller direction, positive pushing the chassis along u_i.
        A locked wheel's speed is taken as zero."""
        w = wheel_speeds_rad_s
        speeds = (0.0 if locked[0] else w[0], 0.0 if locked[1] else w[1], 0.0 if locked[2] else w[2],
                  0.0 if locked[3] else w[3])
        slip = self.roller_slip_m_s(speeds, twist_body)
        a, a_inv = self._system(locked)
        j = [sum(a_inv[i][k] * slip[k] for k in range(4)) for i in range(4)]
        if all(abs(j[i]) <= impulse_limits_n_s[i] for i in range(4)):
            return j
        j = [min(max(j[i], -impulse_limits_n_s[i]), impulse_limits_n_s[i]) for i in range(4)]
        for _ in range(_PGS_ITERATIONS):
            for i in range(4):
                row = a[i]
                residual = slip[i] - (row[0] * j[0] + row[1] * j[1] + row[2] * j[2] + row[3] * j[3])
                j[i] = min(max(j[i] + residual / row[i], -impulse_limits_n_s[i]), impulse_limits_n_s[i])
        return j

    def wheel_speed_change_rad_s(self, impulse_n_s: float) -> float:
        """The reaction of the floor on a wheel: its impulse slows it."""
        return -self.rho_m * impulse_n_s / self.wheel_inertia_kg_m2
