"""One unbraked wheel's spin over a physics step, before the floor contact acts: motor torque against
viscous losses (bearings, gearbox) and rolling resistance.

Rolling resistance is a torque of constant size opposing the rotation (c_rr N r), smoothed to a
linear ramp below ROLLING_SMOOTHING_RAD_S. It is integrated implicitly: it can stop a wheel within a
step but never turns it backwards, so it stays stable at any payload and needs no stiction logic.
"""

from __future__ import annotations

import math

ROLLING_SMOOTHING_RAD_S = 0.05  # 4 mm/s at a 6 inch rim: below it the resistance falls linearly to zero


def rolling_resistance_torque_nm(coefficient: float, mass_kg: float, gravity_m_s2: float, radius_m: float) -> float:
    """c_rr N r for one of four wheels carrying a quarter of the weight each."""
    return coefficient * mass_kg * gravity_m_s2 / 4.0 * radius_m


def free_wheel_speed_rad_s(speed_rad_s: float, torque_nm: float, dt_s: float, inertia_kg_m2: float,
                           viscous_nm_s: float, rolling_nm: float) -> float:
    """The wheel's speed after `dt_s` under its motor torque and losses, the contact not yet applied."""
    predicted = speed_rad_s + dt_s * (torque_nm - viscous_nm_s * speed_rad_s) / inertia_kg_m2
    if rolling_nm == 0.0:
        return predicted
    # Solve w = p - a * sat(w / w0) for w: the full step a where |w| stays above w0, else the ramp.
    a = dt_s * rolling_nm / inertia_kg_m2
    size = abs(predicted)
    return math.copysign(max(size - a, size / (1.0 + a / ROLLING_SMOOTHING_RAD_S)), predicted)
