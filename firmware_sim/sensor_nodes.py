"""Firmware of the plain-frame sensor nodes: IMU, battery management system, e-stop chain monitor.

Each samples its physical input at its own rate, adds the errors of the real part (noise, bias,
quantisation by the DBC scaling, saturation) and sends one frame described in sensors.dbc.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from firmware_sim.device_bus import DeviceBus
from firmware_sim.wheel_port import WheelPort
from interfaces import rates
from interfaces.can import layout
from interfaces.vehicle import BatterySpec


class InertialSource(Protocol):
    """What the IMU measures: the chassis' true motion, body frame."""

    def yaw_rate_rad_s(self) -> float: ...

    def accel_body_m_s2(self) -> tuple[float, float]: ...


class _PeriodicFrameNode:
    """A node that sends one DBC frame every `period_ms`, starting after `boot_delay_us`."""

    frame_name: str

    def __init__(self, name: str, period_ms: int, boot_delay_us: int) -> None:
        self.name = name
        self.period_us = period_ms * 1000
        self._next_us = boot_delay_us
        self._bus: DeviceBus | None = None
        self._message: Any = layout.sensor_database().get_message_by_name(self.frame_name)
        # A field saturates at the range its DBC signal can carry (cantools refuses a value beyond it).
        self._ranges: dict[str, tuple[float, float]] = {
            sig.name: (sig.minimum, sig.maximum) for sig in self._message.signals
            if sig.minimum is not None and sig.maximum is not None
        }
        self.counter = 0
        self.silenced = False

    def attach(self, bus: DeviceBus) -> None:
        self._bus = bus

    def tick(self, now_us: int) -> None:
        if now_us < self._next_us:
            return
        dt_s = self.period_us / 1e6
        self._next_us += self.period_us
        signals = self.sample(now_us, dt_s)
        if self.silenced or self._bus is None:
            return
        signals["counter"] = self.counter
        self.counter = (self.counter + 1) & 0xFF
        for key, (low, high) in self._ranges.items():
            if key in signals:
                signals[key] = min(max(signals[key], low), high)
        self._bus.send(self._message.frame_id, self._message.encode(signals, scaling=True, strict=False))

    def sample(self, now_us: int, dt_s: float) -> dict[str, float]:
        raise AssertionError("subclasses define sample()")


@dataclass(frozen=True)
class ImuErrors:
    gyro_noise_rad_s: float = 0.002  # per sample, 1 sigma
    gyro_bias_rad_s: float = 0.004  # turn-on bias, constant over a run
    accel_noise_m_s2: float = 0.02
    gyro_range_rad_s: float = 16.0
    accel_range_m_s2: float = 32.0


class ImuNode(_PeriodicFrameNode):
    frame_name = layout.IMU_FRAME

    def __init__(self, source: InertialSource, rng: np.random.Generator, errors: ImuErrors = ImuErrors(),
                 boot_delay_us: int = 20_000) -> None:
        super().__init__("imu", rates.IMU_PERIOD_MS, boot_delay_us)
        self._source = source
        self._rng = rng
        self.errors = errors

    def sample(self, now_us: int, dt_s: float) -> dict[str, float]:
        e = self.errors
        gyro = self._source.yaw_rate_rad_s() + e.gyro_bias_rad_s + e.gyro_noise_rad_s * self._rng.standard_normal()
        ax, ay = self._source.accel_body_m_s2()
        ax += e.accel_noise_m_s2 * self._rng.standard_normal()
        ay += e.accel_noise_m_s2 * self._rng.standard_normal()
        status = 0
        if abs(gyro) > e.gyro_range_rad_s:
            status |= 0x01
        if max(abs(ax), abs(ay)) > e.accel_range_m_s2:
            status |= 0x02
        clip = np.clip
        return {
            "yaw_rate": float(clip(gyro, -e.gyro_range_rad_s, e.gyro_range_rad_s)),
            "accel_x": float(clip(ax, -e.accel_range_m_s2, e.accel_range_m_s2)),
            "accel_y": float(clip(ay, -e.accel_range_m_s2, e.accel_range_m_s2)),
            "status": status,
        }


class BmsNode(_PeriodicFrameNode):
    """Battery: open-circuit voltage linear in state of charge, ohmic sag under load, charge counted
    from the current drawn by the drives (mechanical power / efficiency) and the idle load."""

    frame_name = layout.BMS_FRAME

    def __init__(self, spec: BatterySpec, wheels: Sequence[WheelPort], initial_soc: float = 0.9,
                 boot_delay_us: int = 20_000) -> None:
        super().__init__("bms", rates.BMS_PERIOD_MS, boot_delay_us)
        self.spec = spec
        self._wheels = wheels
        self.soc = initial_soc
        self.current_a = 0.0
        self.voltage_v = self._ocv()
        self.energy_used_j = 0.0
        self.temperature_c = 25.0

    def _ocv(self) -> float:
        s = self.spec
        return s.empty_voltage_v + (s.full_voltage_v - s.empty_voltage_v) * self.soc

    def electrical_power_w(self) -> float:
        mechanical = sum(w.motor_torque_nm * w.speed_rad_s for w in self._wheels)
        # Motoring draws through the efficiency; braking is dissipated (no regeneration on this pack).
        return self.spec.idle_power_w + max(mechanical, 0.0) / self.spec.drive_efficiency

    def sample(self, now_us: int, dt_s: float) -> dict[str, float]:
        s = self.spec
        power = self.electrical_power_w()
        ocv = self._ocv()
        # P = V I with V = ocv - I R  ->  R I^2 - ocv I + P = 0, take the physical root
        if s.internal_resistance_ohm > 0:
            disc = max(ocv * ocv - 4.0 * s.internal_resistance_ohm * power, 0.0)
            self.current_a = (ocv - disc**0.5) / (2.0 * s.internal_resistance_ohm)
        else:
            self.current_a = power / ocv
        self.voltage_v = ocv - self.current_a * s.internal_resistance_ohm
        self.soc = max(0.0, self.soc - self.current_a * dt_s / (3600.0 * s.capacity_ah))
        self.energy_used_j += power * dt_s
        return {
            "state_of_charge": self.soc * 100.0,
            "voltage": self.voltage_v,
            "current": self.current_a,
            "temperature": self.temperature_c,
        }


class EstopNode(_PeriodicFrameNode):
    frame_name = layout.ESTOP_FRAME

    def __init__(self, is_pressed: Callable[[], bool] | None = None, boot_delay_us: int = 20_000) -> None:
        super().__init__("estop", rates.ESTOP_PERIOD_MS, boot_delay_us)
        self.pressed = False
        self._is_pressed = is_pressed

    def sample(self, now_us: int, dt_s: float) -> dict[str, float]:
        pressed = self.pressed or (self._is_pressed is not None and self._is_pressed())
        return {"pressed": 1 if pressed else 0}
