"""Firmware of the plain-frame sensor nodes: IMU, battery management system, e-stop chain monitor.

Each samples its physical input at its own rate, adds the errors of the real part (noise, bias and its
random walk, quantisation by the DBC scaling, saturation, voltage sag) and sends one frame described
in sensors.dbc. The faults a bench injects are methods of the node (`inject_bias_step`, `inject_sag`).
"""

from __future__ import annotations

import math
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
    """The error model of a MEMS IMU of this class (an industrial 6-axis part). Noise is per sample at
    the node's rate; a bias random walk is given per square root of a second and integrated at each
    sample, so its spread after T seconds is sigma * sqrt(T)."""

    gyro_noise_rad_s: float = 0.002  # white noise per sample, 1 sigma
    gyro_bias_rad_s: float = 0.004  # turn-on bias of this unit
    gyro_bias_walk_rad_s_sqrt_s: float = 4e-5  # rate random walk: about 0.14 deg/s of drift in an hour
    accel_noise_m_s2: float = 0.02
    accel_bias_m_s2: tuple[float, float] = (0.0, 0.0)  # turn-on bias (x, y)
    accel_bias_walk_m_s2_sqrt_s: float = 4e-4
    gyro_range_rad_s: float = 16.0  # saturation
    accel_range_m_s2: float = 32.0


class ImuNode(_PeriodicFrameNode):
    """Gyro z and planar accelerometer. Like a MEMS part's decimation filter (and PX4's delta angle and
    delta velocity), each sample is the mean of the truth over its period, taken at every firmware
    tick: a single instant would alias the contact jolts of the rollers (a 2 ms spike of 2 m/s^2 read
    as 10 ms of it, or missed), and an integrating estimator would carry that error on."""

    frame_name = layout.IMU_FRAME

    def __init__(self, source: InertialSource, rng: np.random.Generator, errors: ImuErrors = ImuErrors(),
                 boot_delay_us: int = 20_000, period_ms: int = rates.IMU_PERIOD_MS) -> None:
        super().__init__("imu", period_ms, boot_delay_us)
        self._source = source
        self._rng = rng
        self.errors = errors
        # the biases now: turn-on value, then random walk and injected steps
        self.gyro_bias_rad_s = errors.gyro_bias_rad_s
        self.accel_bias_m_s2 = errors.accel_bias_m_s2
        self._walk_scale = np.array([errors.gyro_bias_walk_rad_s_sqrt_s, errors.accel_bias_walk_m_s2_sqrt_s,
                                     errors.accel_bias_walk_m_s2_sqrt_s]) * (self.period_us * 1e-6) ** 0.5
        self._sum = [0.0, 0.0, 0.0]  # yaw rate, ax, ay summed over the ticks of this period
        self._ticks = 0

    def tick(self, now_us: int) -> None:
        ax, ay = self._source.accel_body_m_s2()
        self._sum[0] += self._source.yaw_rate_rad_s()
        self._sum[1] += ax
        self._sum[2] += ay
        self._ticks += 1
        super().tick(now_us)

    def _period_mean(self) -> tuple[float, float, float]:
        if self._ticks == 0:  # sampled without ticks (a direct call): the truth now
            ax, ay = self._source.accel_body_m_s2()
            return self._source.yaw_rate_rad_s(), ax, ay
        n = self._ticks
        mean = (self._sum[0] / n, self._sum[1] / n, self._sum[2] / n)
        self._sum = [0.0, 0.0, 0.0]
        self._ticks = 0
        return mean

    def inject_bias_step(self, gyro_rad_s: float, accel_m_s2: tuple[float, float] = (0.0, 0.0)) -> None:
        """The biases jump by these amounts (a shock, a temperature step) and walk on from there."""
        self.gyro_bias_rad_s += gyro_rad_s
        self.accel_bias_m_s2 = (self.accel_bias_m_s2[0] + accel_m_s2[0], self.accel_bias_m_s2[1] + accel_m_s2[1])

    def sample(self, now_us: int, dt_s: float) -> dict[str, float]:
        e = self.errors
        # one draw per sample: white noise (gyro, ax, ay), then the walk increments (gyro, ax, ay)
        draws = self._rng.standard_normal(6)
        yaw_rate, ax, ay = self._period_mean()
        gyro = yaw_rate + self.gyro_bias_rad_s + e.gyro_noise_rad_s * float(draws[0])
        bx, by = self.accel_bias_m_s2
        ax += bx + e.accel_noise_m_s2 * float(draws[1])
        ay += by + e.accel_noise_m_s2 * float(draws[2])
        walk = self._walk_scale * draws[3:]
        self.gyro_bias_rad_s += float(walk[0])
        self.accel_bias_m_s2 = (bx + float(walk[1]), by + float(walk[2]))
        status = 0
        if abs(gyro) > e.gyro_range_rad_s:
            status |= 0x01
        if max(abs(ax), abs(ay)) > e.accel_range_m_s2:
            status |= 0x02
        g, a = e.gyro_range_rad_s, e.accel_range_m_s2
        return {
            "yaw_rate": min(max(gyro, -g), g),
            "accel_x": min(max(ax, -a), a),
            "accel_y": min(max(ay, -a), a),
            "status": status,
        }


class BmsNode(_PeriodicFrameNode):
    """Battery: open-circuit voltage linear in state of charge; terminal voltage sags by the ohmic drop
    and one RC polarisation element; charge counted from the current drawn (drives' mechanical power /
    efficiency, plus the idle load); pack temperature from I^2 R heating into a thermal mass cooling
    to ambient. Each sample advances the model by one period with the load seen at that instant."""

    frame_name = layout.BMS_FRAME

    def __init__(self, spec: BatterySpec, wheels: Sequence[WheelPort], initial_soc: float = 0.9,
                 boot_delay_us: int = 20_000, ambient_c: float = 25.0) -> None:
        super().__init__("bms", rates.BMS_PERIOD_MS, boot_delay_us)
        self.spec = spec
        self._wheels = wheels
        self.soc = initial_soc
        self.current_a = 0.0
        self.polarisation_v = 0.0  # across the RC element
        self.ambient_c = ambient_c
        self.temperature_c = ambient_c
        self.energy_used_j = 0.0  # at the terminals: what the loads drew
        self.charge_used_c = 0.0
        self.sag_v = 0.0  # injected: a weak cell lowers the open-circuit voltage
        self.extra_resistance_ohm = 0.0  # injected: a corroded connector, a cell with high resistance
        self.voltage_v = self._ocv()
        self.pack_serial = "pack-0"
        self.swaps = 0
        dt_s = self.period_us * 1e-6
        self._rc_decay = math.exp(-dt_s / spec.polarisation_time_constant_s)
        self._thermal_decay = math.exp(-dt_s / (spec.heat_capacity_j_k * spec.thermal_resistance_k_w))

    def swap_battery(self, serial: str, soc: float = 1.0) -> None:
        """A swap station exchanged the pack: from now on this BMS reports the new pack (its own SoC, rested,
        at ambient temperature, without the old pack's injected sag). What the vehicle drew stays counted."""
        if not 0.0 <= soc <= 1.0:
            raise ValueError(f"state of charge {soc} is not within 0..1")
        self.pack_serial = serial
        self.soc = soc
        self.polarisation_v = 0.0
        self.temperature_c = self.ambient_c
        self.sag_v = 0.0
        self.extra_resistance_ohm = 0.0
        self.voltage_v = self._ocv()
        self.swaps += 1

    def inject_sag(self, voltage_drop_v: float = 0.0, extra_resistance_ohm: float = 0.0) -> None:
        """Battery sag until the next call: the open-circuit voltage `voltage_drop_v` lower and the series
        resistance `extra_resistance_ohm` higher. `inject_sag()` ends it."""
        self.sag_v = voltage_drop_v
        self.extra_resistance_ohm = extra_resistance_ohm

    def _ocv(self) -> float:
        s = self.spec
        return s.empty_voltage_v + (s.full_voltage_v - s.empty_voltage_v) * self.soc - self.sag_v

    def electrical_power_w(self) -> float:
        mechanical = sum(w.motor_torque_nm * w.speed_rad_s for w in self._wheels)
        # Motoring draws through the efficiency; braking is dissipated (no regeneration on this pack).
        return self.spec.idle_power_w + max(mechanical, 0.0) / self.spec.drive_efficiency

    def sample(self, now_us: int, dt_s: float) -> dict[str, float]:
        s = self.spec
        power = self.electrical_power_w()
        source_v = self._ocv() - self.polarisation_v
        r = s.internal_resistance_ohm + self.extra_resistance_ohm
        # P = V I with V = source - I R  ->  R I^2 - source I + P = 0, take the physical root (past the
        # pack's maximum power the loads get what it can give: I = source / 2R)
        if r > 0:
            disc = max(source_v * source_v - 4.0 * r * power, 0.0)
            current = (source_v - disc**0.5) / (2.0 * r)
        else:
            current = power / source_v
        self.current_a = current
        self.voltage_v = source_v - current * r
        # polarisation and temperature: exact first-order steps with this period's current
        rp = s.polarisation_resistance_ohm
        self.polarisation_v = current * rp + (self.polarisation_v - current * rp) * self._rc_decay
        heat_w = current * current * r + (self.polarisation_v**2 / rp if rp > 0 else 0.0)
        steady_c = self.ambient_c + heat_w * s.thermal_resistance_k_w
        self.temperature_c = steady_c + (self.temperature_c - steady_c) * self._thermal_decay
        self.soc = max(0.0, self.soc - current * dt_s / (3600.0 * s.capacity_ah))
        self.charge_used_c += current * dt_s
        self.energy_used_j += self.voltage_v * current * dt_s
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
