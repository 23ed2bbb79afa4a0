"""The motor behind a wheel drive's power stage: the current loop's torque lag, the phase current, the
winding temperature, and the protections that trip on them.

Everything is seen at the wheel, through the gearbox (torque in Nm at the wheel, current = torque /
torque constant). The drive firmware calls `step` once per tick; the per-tick factors are exact
discretisations of the first-order lags (1 - exp(-dt / tau)), computed once, so a tick costs a few flops.
"""

from __future__ import annotations

import math

from interfaces.can.canopen_protocol import EmcyCode
from interfaces.vehicle import DriveSpec

AMBIENT_TEMPERATURE_C = 25.0
# A fault reset is refused until the winding has cooled this far below the trip temperature (a drive
# that could be reset at the threshold would trip again at once).
TEMPERATURE_RESET_HYSTERESIS_K = 10.0
DEFAULT_SHORT_DURATION_US = 50_000  # an injected short lasts long enough to trip, then clears


class DriveMotor:
    def __init__(self, spec: DriveSpec, tick_us: int, ambient_c: float = AMBIENT_TEMPERATURE_C) -> None:
        self.spec = spec
        self.ambient_c = ambient_c
        self.torque_nm = 0.0  # what the motor produces now
        self.current_a = 0.0  # what the current sensor measures (magnitude), injected short included
        self.winding_c = ambient_c
        self._short_a = 0.0
        self._short_left_us = 0
        self._over_current_us = 0
        self._trip_us = round(spec.overcurrent_trip_time_s * 1e6)
        self._peak_a = spec.peak_current_a
        self._trip_c = spec.max_winding_temperature_c
        self._kelvin_per_a2 = spec.winding_resistance_ohm * spec.thermal_resistance_k_w  # steady rise per A^2
        self._inv_kt = 1.0 / spec.torque_constant_nm_a
        self.tick_us = tick_us
        tick_s = tick_us * 1e-6
        self._torque_gain = 1.0 - math.exp(-tick_s / spec.torque_time_constant_s)
        self._thermal_decay = math.exp(-tick_s / spec.thermal_time_constant_s)

    # -- faults a bench can inject ----------------------------------------------------------------
    def inject_short(self, extra_current_a: float, duration_us: int) -> None:
        """A phase short: while the bridge is energised the measured current rises by
        `extra_current_a` for `duration_us`, whatever the torque demand."""
        self._short_a = extra_current_a
        self._short_left_us = duration_us

    def inject_overheat(self, winding_c: float) -> None:
        """The winding is at `winding_c` (as after a long stall); it cools from there."""
        self.winding_c = max(self.winding_c, winding_c)

    # -- one tick ---------------------------------------------------------------------------------
    def step(self, demand_nm: float, energised: bool) -> EmcyCode:
        """Advance one tick: the torque follows the demand while the bridge is energised (and is zero at
        once when it is off), the winding heats by I^2 R and cools to ambient. Returns the protection
        that tripped, or NO_ERROR."""
        if energised:
            torque = self.torque_nm = self.torque_nm + self._torque_gain * (demand_nm - self.torque_nm)
        else:
            torque = self.torque_nm = 0.0
        current = abs(torque) * self._inv_kt
        if self._short_left_us > 0:
            self._short_left_us -= self.tick_us
            if energised:  # a short draws current only while the bridge drives it
                current += self._short_a
        self.current_a = current
        steady_c = self.ambient_c + current * current * self._kelvin_per_a2
        winding_c = self.winding_c = steady_c + (self.winding_c - steady_c) * self._thermal_decay
        if current > self._peak_a:
            self._over_current_us += self.tick_us
            if self._over_current_us >= self._trip_us:
                return EmcyCode.OVER_CURRENT
        else:
            self._over_current_us = 0
        if winding_c >= self._trip_c:
            return EmcyCode.OVER_TEMPERATURE
        return EmcyCode.NO_ERROR

    def cut(self) -> None:
        """The bridge switches off now (a hardware trip): no current, no torque."""
        self.torque_nm = 0.0
        self.current_a = 0.0

    def cause_present(self, code: EmcyCode) -> bool:
        """Whether the condition behind a protection's fault still holds (a fault reset is refused)."""
        if code == EmcyCode.OVER_CURRENT:
            return self._short_left_us > 0
        if code == EmcyCode.OVER_TEMPERATURE:
            return self.winding_c > self.spec.max_winding_temperature_c - TEMPERATURE_RESET_HYSTERESIS_K
        return False
