"""The plain-frame sensor nodes (IMU, BMS, e-stop) on a lockstep bus, decoded with the DBC."""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import can
import numpy as np
import pytest

from firmware_sim.device_bus import DeviceBus, FirmwareNode
from firmware_sim.sensor_nodes import BmsNode, EstopNode, ImuErrors, ImuNode
from firmware_sim.wheel_port import WheelPort
from hil.lockstep_can import LockstepCanChannel
from interfaces import rates
from interfaces.can import layout
from interfaces.vehicle import BatterySpec, load_vehicle

_names = itertools.count()
NO_ERRORS = ImuErrors(gyro_noise_rad_s=0.0, gyro_bias_rad_s=0.0, gyro_bias_walk_rad_s_sqrt_s=0.0,
                      accel_noise_m_s2=0.0, accel_bias_m_s2=(0.0, 0.0), accel_bias_walk_m_s2_sqrt_s=0.0)


@dataclass
class Motion:
    """An InertialSource with settable truth."""

    yaw_rate: float = 0.0
    accel: tuple[float, float] = (0.0, 0.0)

    def yaw_rate_rad_s(self) -> float:
        return self.yaw_rate

    def accel_body_m_s2(self) -> tuple[float, float]:
        return self.accel


@dataclass(frozen=True)
class Sample:
    t_us: int
    frame_id: int
    signals: dict[str, Any]


class Rig:
    def __init__(self) -> None:
        self.now_us = 0
        self.channel = f"test-sensors-{next(_names)}"
        LockstepCanChannel.get(self.channel, lambda: self.now_us / 1e6)
        self.master = can.Bus(interface="agv_lockstep", channel=self.channel)
        self.device = DeviceBus(can.Bus(interface="agv_lockstep", channel=self.channel))
        self.db = layout.sensor_database()

    def add(self, node: FirmwareNode) -> None:
        self.device.add(node)

    def run(self, ms: int, step_ms: int = 1) -> list[Sample]:
        for _ in range(ms // step_ms):
            self.now_us += step_ms * 1000
            self.device.step(self.now_us)
        out = []
        while (m := self.master.recv(0)) is not None:
            message = self.db.get_message_by_frame_id(m.arbitration_id)
            assert len(m.data) == message.length
            out.append(Sample(round(m.timestamp * 1e6), m.arbitration_id,
                              message.decode(bytes(m.data), decode_choices=False)))
        return out

    def close(self) -> None:
        self.master.shutdown()
        self.device.close()
        LockstepCanChannel.remove(self.channel)


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    yield r
    r.close()


@pytest.fixture(scope="module")
def battery() -> BatterySpec:
    return load_vehicle().battery


# -- IMU -------------------------------------------------------------------------------------------------
def test_imu_frame_every_10_ms_with_a_rolling_counter(rig: Rig) -> None:
    imu = ImuNode(Motion(0.1), np.random.default_rng(1), NO_ERRORS)
    rig.add(imu)
    samples = rig.run(19)
    assert samples == []  # boot delay 20 ms
    samples = rig.run(2600 - 19)
    assert rates.IMU_PERIOD_MS == 10
    assert {s.frame_id for s in samples} == {0x100}
    assert [s.t_us for s in samples] == list(range(20_000, 2_600_001, 10_000))
    counters = [s.signals["counter"] for s in samples]
    assert counters[:3] == [0, 1, 2]
    assert counters == [i % 256 for i in range(len(samples))]  # rolls over after 255
    assert len(samples) > 256


def test_imu_without_errors_reports_the_truth_quantised(rig: Rig) -> None:
    motion = Motion(0.3, (1.5, -0.25))
    rig.add(ImuNode(motion, np.random.default_rng(1), NO_ERRORS))
    (sample, *_) = rig.run(30)
    assert sample.signals["yaw_rate"] == pytest.approx(0.3, abs=0.0005 / 2)
    assert sample.signals["accel_x"] == pytest.approx(1.5, abs=0.0005)
    assert sample.signals["accel_y"] == pytest.approx(-0.25, abs=0.0005)
    assert sample.signals["status"] == 0


def test_imu_yaw_rate_is_truth_plus_bias_plus_noise(rig: Rig) -> None:
    errors = dataclasses.replace(NO_ERRORS, gyro_noise_rad_s=0.002, gyro_bias_rad_s=0.004, accel_noise_m_s2=0.02)
    truth = 0.3
    rig.add(ImuNode(Motion(truth, (0.5, 0.0)), np.random.default_rng(2026), errors))
    samples = rig.run(30_000, step_ms=10)
    gyro = np.array([s.signals["yaw_rate"] for s in samples])
    n = len(gyro)
    assert n == 2999
    # quantisation (0.0005 rad/s) adds a uniform error of variance q^2 / 12
    sigma = math.sqrt(errors.gyro_noise_rad_s**2 + 0.0005**2 / 12)
    assert abs(gyro.mean() - (truth + errors.gyro_bias_rad_s)) < 3 * sigma / math.sqrt(n)
    assert gyro.std(ddof=1) == pytest.approx(sigma, rel=0.05)
    ax = np.array([s.signals["accel_x"] for s in samples])
    assert abs(ax.mean() - 0.5) < 3 * 0.02 / math.sqrt(n)
    assert ax.std(ddof=1) == pytest.approx(0.02, rel=0.05)


def test_imu_is_deterministic_for_a_seed(rig: Rig) -> None:
    def frames(seed: int) -> list[bytes]:
        r = Rig()
        try:
            r.add(ImuNode(Motion(0.2), np.random.default_rng(seed)))
            return [bytes(str(s.signals), "ascii") for s in r.run(500)]
        finally:
            r.close()

    assert frames(5) == frames(5)
    assert frames(5) != frames(6)


@pytest.mark.parametrize(("yaw_rate", "accel", "status", "reported"),
                         [(20.0, (0.0, 0.0), 0x01, (16.0, 0.0)), (-20.0, (0.0, 0.0), 0x01, (-16.0, 0.0)),
                          (0.0, (40.0, 0.0), 0x02, (0.0, 32.0)), (0.0, (0.0, -33.0), 0x02, (0.0, 0.0)),
                          (17.0, (-50.0, 0.0), 0x03, (16.0, -32.0)), (15.9, (31.9, 0.0), 0x00, (15.9, 31.9))])
def test_imu_saturation_flags_and_clipping(rig: Rig, yaw_rate: float, accel: tuple[float, float], status: int,
                                           reported: tuple[float, float]) -> None:
    rig.add(ImuNode(Motion(yaw_rate, accel), np.random.default_rng(1), NO_ERRORS))
    (sample, *_) = rig.run(30)
    assert sample.signals["status"] == status
    assert sample.signals["yaw_rate"] == pytest.approx(reported[0], abs=0.0005)
    assert sample.signals["accel_x"] == pytest.approx(reported[1], abs=0.001)
    if accel[1] < -32.0:
        assert sample.signals["accel_y"] == pytest.approx(-32.0, abs=0.001)


def test_imu_bias_random_walk_grows_as_sigma_sqrt_t() -> None:
    """The true bias state over one long run (2000 s): its increments over non-overlapping windows of
    T seconds spread as sigma sqrt(T), for the gyro and both accelerometer axes. The tolerance is four
    standard errors of a standard deviation estimated from N windows, 1 / sqrt(2 N)."""
    errors = ImuErrors()
    imu = ImuNode(Motion(), np.random.default_rng(42), errors)
    dt_s = imu.period_us / 1e6
    n = 200_000
    gyro = np.empty(n + 1)
    accel = np.empty((n + 1, 2))
    gyro[0], accel[0] = imu.gyro_bias_rad_s, imu.accel_bias_m_s2
    for k in range(n):
        imu.sample(k * imu.period_us, dt_s)
        gyro[k + 1], accel[k + 1] = imu.gyro_bias_rad_s, imu.accel_bias_m_s2
    assert gyro[0] == errors.gyro_bias_rad_s  # the turn-on bias is where the walk starts
    for window_s in (1.0, 10.0):
        step = round(window_s / dt_s)
        walks = [(gyro, errors.gyro_bias_walk_rad_s_sqrt_s), (accel[:, 0], errors.accel_bias_walk_m_s2_sqrt_s),
                 (accel[:, 1], errors.accel_bias_walk_m_s2_sqrt_s)]
        for series, sigma in walks:
            increments = np.diff(series[::step])
            tolerance = 4.0 / math.sqrt(2 * len(increments))
            assert increments.std() == pytest.approx(sigma * math.sqrt(window_s), rel=tolerance)
            assert abs(increments.mean()) < 4 * sigma * math.sqrt(window_s) / math.sqrt(len(increments))


def test_imu_output_carries_the_walking_bias(rig: Rig) -> None:
    errors = dataclasses.replace(NO_ERRORS, gyro_bias_walk_rad_s_sqrt_s=0.01, accel_bias_walk_m_s2_sqrt_s=0.05)
    imu = ImuNode(Motion(0.2, (1.0, -0.5)), np.random.default_rng(7), errors)
    rig.add(imu)
    for _ in range(5):
        rig.run(990)
        gyro_bias, (bx, by) = imu.gyro_bias_rad_s, imu.accel_bias_m_s2  # the bias of the next sample
        (sample,) = rig.run(10)
        assert sample.signals["yaw_rate"] == pytest.approx(0.2 + gyro_bias, abs=0.0005 / 2 + 1e-9)
        assert sample.signals["accel_x"] == pytest.approx(1.0 + bx, abs=0.0005 + 1e-9)
        assert sample.signals["accel_y"] == pytest.approx(-0.5 + by, abs=0.0005 + 1e-9)
    assert imu.gyro_bias_rad_s != 0.0


def test_imu_bias_step_shifts_the_output_and_reverses(rig: Rig) -> None:
    imu = ImuNode(Motion(0.1, (0.3, 0.0)), np.random.default_rng(1), NO_ERRORS)
    rig.add(imu)
    before = rig.run(50)[-1].signals
    imu.inject_bias_step(0.05, (0.2, -0.4))
    after = rig.run(20)[-1].signals
    assert after["yaw_rate"] - before["yaw_rate"] == pytest.approx(0.05, abs=0.0006)
    assert after["accel_x"] - before["accel_x"] == pytest.approx(0.2, abs=0.0011)
    assert after["accel_y"] - before["accel_y"] == pytest.approx(-0.4, abs=0.0011)
    imu.inject_bias_step(-0.05, (-0.2, 0.4))
    back = rig.run(20)[-1].signals
    assert (back["yaw_rate"], back["accel_x"], back["accel_y"]) == (before["yaw_rate"], before["accel_x"],
                                                                   before["accel_y"])
    imu.inject_bias_step(20.0)  # a step past the range saturates the output
    assert rig.run(10)[-1].signals["status"] == 0x01


def test_imu_sample_rate_is_configurable(rig: Rig) -> None:
    imu = ImuNode(Motion(), np.random.default_rng(1), period_ms=5)
    rig.add(imu)
    samples = rig.run(60)
    assert [s.t_us for s in samples] == list(range(20_000, 60_001, 5_000))
    assert imu.period_us == 5_000


# -- BMS -------------------------------------------------------------------------------------------------
def _wheels(torque_nm: float, speed_rad_s: float) -> list[WheelPort]:
    return [WheelPort(speed_rad_s=speed_rad_s, motor_torque_nm=torque_nm) for _ in range(4)]


def _expected_battery(spec: BatterySpec, power_w: float, soc: float, samples: int, dt_s: float
                      ) -> tuple[float, float, float]:
    """Integrate the battery model by hand: (soc, current, voltage) after `samples` samples. The
    polarisation voltage follows its RC element exactly over each sample (current held)."""
    current = voltage = polarisation = 0.0
    decay = math.exp(-dt_s / spec.polarisation_time_constant_s)
    for _ in range(samples):
        source = spec.empty_voltage_v + (spec.full_voltage_v - spec.empty_voltage_v) * soc - polarisation
        r = spec.internal_resistance_ohm
        current = (source - math.sqrt(source * source - 4 * r * power_w)) / (2 * r)
        voltage = source - current * r
        assert voltage * current == pytest.approx(power_w)
        rp = spec.polarisation_resistance_ohm
        polarisation = current * rp + (polarisation - current * rp) * decay
        soc -= current * dt_s / (3600 * spec.capacity_ah)
    return soc, current, voltage


def test_bms_frame_every_100_ms(rig: Rig, battery: BatterySpec) -> None:
    rig.add(BmsNode(battery, _wheels(0.0, 0.0)))
    samples = rig.run(1000)
    assert rates.BMS_PERIOD_MS == 100
    assert [s.t_us for s in samples] == list(range(20_000, 1_000_001, 100_000))
    assert {s.frame_id for s in samples} == {0x110}
    assert [s.signals["counter"] for s in samples] == list(range(10))
    assert all(s.signals["temperature"] == 25 for s in samples)


@pytest.mark.parametrize(("torque_nm", "speed_rad_s"), [(0.0, 0.0), (10.0, 20.0), (5.0, -8.0)])
def test_bms_state_of_charge_follows_the_energy_model(rig: Rig, battery: BatterySpec, torque_nm: float,
                                                      speed_rad_s: float) -> None:
    bms = BmsNode(battery, _wheels(torque_nm, speed_rad_s), initial_soc=0.8)
    rig.add(bms)
    samples = rig.run(60_000, step_ms=10)  # 600 samples, one minute
    mechanical_w = 4 * torque_nm * speed_rad_s
    power = battery.idle_power_w + max(mechanical_w, 0.0) / battery.drive_efficiency
    assert bms.electrical_power_w() == pytest.approx(power)
    soc, current, voltage = _expected_battery(battery, power, 0.8, len(samples), 0.1)
    assert bms.soc == pytest.approx(soc, rel=1e-12)
    assert bms.soc < 0.8
    last = samples[-1].signals
    assert last["state_of_charge"] == pytest.approx(soc * 100, abs=0.005)
    assert last["current"] == pytest.approx(current, abs=0.005)
    assert last["voltage"] == pytest.approx(voltage, abs=0.005)
    assert bms.energy_used_j == pytest.approx(power * 60.0)
    socs = [s.signals["state_of_charge"] for s in samples]
    assert all(b <= a for a, b in itertools.pairwise(socs))


def test_bms_voltage_sags_with_current(battery: BatterySpec) -> None:
    readings = []
    for torque in (0.0, 5.0, 10.0, 20.0):
        r = Rig()
        try:
            bms = BmsNode(battery, _wheels(torque, 25.0), initial_soc=0.9)
            r.add(bms)
            (sample,) = r.run(30)
            readings.append((sample.signals["current"], sample.signals["voltage"]))
        finally:
            r.close()
    currents = [c for c, _ in readings]
    voltages = [v for _, v in readings]
    assert currents == sorted(currents) and len(set(currents)) == 4
    assert voltages == sorted(voltages, reverse=True) and len(set(voltages)) == 4
    ocv = battery.empty_voltage_v + (battery.full_voltage_v - battery.empty_voltage_v) * 0.9
    for current, voltage in readings:
        assert voltage == pytest.approx(ocv - current * battery.internal_resistance_ohm, abs=0.01)


def test_bms_braking_is_not_regenerated(battery: BatterySpec) -> None:
    bms = BmsNode(battery, _wheels(-10.0, 20.0))
    assert bms.electrical_power_w() == battery.idle_power_w


def test_bms_frame_saturates_at_the_dbc_range(rig: Rig, battery: BatterySpec) -> None:
    """A load beyond what the frame's current field carries (327.67 A) still gives a frame."""
    strong = dataclasses.replace(battery, internal_resistance_ohm=0.001)
    bms = BmsNode(strong, _wheels(200.0, 30.0))  # 24 kW of mechanical power
    rig.add(bms)
    (sample,) = rig.run(30)
    assert bms.current_a > 327.67
    assert sample.signals["current"] == pytest.approx(327.67)


def test_bms_soc_never_below_zero(rig: Rig, battery: BatterySpec) -> None:
    bms = BmsNode(battery, _wheels(0.0, 0.0), initial_soc=1e-7)
    rig.add(bms)
    samples = rig.run(1000)
    assert bms.soc == 0.0
    assert samples[-1].signals["state_of_charge"] == 0.0


def test_bms_voltage_sags_further_through_the_polarisation_element(battery: BatterySpec) -> None:
    """A load step: the ohmic drop at once, then the RC element's I Rp (1 - e^(-t / tau))."""
    big = dataclasses.replace(battery, capacity_ah=1e6)  # the state of charge (and so the OCV) stays put
    r = Rig()
    try:
        bms = BmsNode(big, _wheels(10.0, 25.0), initial_soc=0.9)
        r.add(bms)
        first = r.run(20)[-1].signals
        ocv = big.empty_voltage_v + (big.full_voltage_v - big.empty_voltage_v) * 0.9
        current = first["current"]
        assert first["voltage"] == pytest.approx(ocv - current * big.internal_resistance_ohm, abs=0.01)
        tau_s = big.polarisation_time_constant_s
        samples = r.run(round(tau_s * 1000), step_ms=10)
        current = bms.current_a
        expected = ocv - current * big.internal_resistance_ohm - current * big.polarisation_resistance_ohm * (
            1 - math.exp(-1.0))
        assert samples[-1].signals["voltage"] == pytest.approx(expected, abs=0.02)
        assert bms.polarisation_v == pytest.approx(current * big.polarisation_resistance_ohm * (1 - math.exp(-1)),
                                                   rel=0.01)
    finally:
        r.close()


def test_bms_temperature_rises_under_load_and_cools_to_ambient(battery: BatterySpec) -> None:
    ohmic = dataclasses.replace(battery, polarisation_resistance_ohm=0.0, capacity_ah=1e6)  # constant I^2 R
    r = Rig()
    try:
        wheels = _wheels(20.0, 25.0)  # 2 kW at the wheels, about 50 A from the pack
        bms = BmsNode(ohmic, wheels, initial_soc=0.9)
        r.add(bms)
        samples = r.run(600_000, step_ms=100)  # ten minutes
        heat_w = bms.current_a**2 * ohmic.internal_resistance_ohm
        tau_s = ohmic.heat_capacity_j_k * ohmic.thermal_resistance_k_w
        rise = heat_w * ohmic.thermal_resistance_k_w * (1 - math.exp(-(600.0 - 0.02) / tau_s))
        assert bms.temperature_c - 25.0 == pytest.approx(rise, rel=0.01)
        assert rise > 3.0
        assert samples[-1].signals["temperature"] == round(bms.temperature_c)
        temps = [s.signals["temperature"] for s in samples]
        assert all(b >= a for a, b in itertools.pairwise(temps))
        hot = bms.temperature_c
        for w in wheels:
            w.motor_torque_nm = 0.0
        r.run(1_800_000, step_ms=100)  # half an hour at idle
        idle_rise = bms.current_a**2 * ohmic.internal_resistance_ohm * ohmic.thermal_resistance_k_w
        expected = 25.0 + idle_rise + (hot - 25.0 - idle_rise) * math.exp(-1800.0 / tau_s)
        assert bms.temperature_c == pytest.approx(expected, abs=0.01)
    finally:
        r.close()


def test_bms_injected_sag_lowers_the_voltage_until_ended(battery: BatterySpec) -> None:
    big = dataclasses.replace(battery, capacity_ah=1e6, polarisation_resistance_ohm=0.0)
    r = Rig()
    try:
        bms = BmsNode(big, _wheels(5.0, 20.0), initial_soc=0.9)
        r.add(bms)
        healthy = r.run(20)[-1].signals
        bms.inject_sag(3.0)  # a weak cell
        sagged = r.run(100)[-1].signals
        assert sagged["voltage"] < healthy["voltage"] - 2.9
        assert sagged["voltage"] * sagged["current"] == pytest.approx(healthy["voltage"] * healthy["current"],
                                                                      rel=1e-3)  # same load: more current
        bms.inject_sag(extra_resistance_ohm=0.2)  # a corroded connector: the sag grows with the load
        resistive = r.run(100)[-1].signals
        ocv = big.empty_voltage_v + (big.full_voltage_v - big.empty_voltage_v) * 0.9
        assert resistive["voltage"] == pytest.approx(ocv - resistive["current"] * (big.internal_resistance_ohm + 0.2),
                                                     abs=0.01)
        bms.inject_sag()
        assert r.run(100)[-1].signals["voltage"] == pytest.approx(healthy["voltage"], abs=0.011)
    finally:
        r.close()


# -- e-stop -----------------------------------------------------------------------------------------
def test_estop_frame_every_20_ms_following_pressed(rig: Rig) -> None:
    estop = EstopNode()
    rig.add(estop)
    samples = rig.run(100)
    assert rates.ESTOP_PERIOD_MS == 20
    assert [s.t_us for s in samples] == [20_000, 40_000, 60_000, 80_000, 100_000]
    assert {s.frame_id for s in samples} == {0x090}
    assert [s.signals["pressed"] for s in samples] == [0] * 5
    estop.pressed = True
    samples = rig.run(40)
    assert [s.signals["pressed"] for s in samples] == [1, 1]
    estop.pressed = False
    samples = rig.run(20)
    assert [s.signals["pressed"] for s in samples] == [0]
    assert [s.signals["counter"] for s in rig.run(40)] == [8, 9]


def test_estop_reads_the_chain_callback(rig: Rig) -> None:
    chain = {"open": False}
    rig.add(EstopNode(lambda: chain["open"]))
    assert [s.signals["pressed"] for s in rig.run(40)] == [0, 0]
    chain["open"] = True
    assert [s.signals["pressed"] for s in rig.run(40)] == [1, 1]


# -- silenced nodes ------------------------------------------------------------------------------------
def test_silenced_nodes_send_nothing_and_resume(rig: Rig, battery: BatterySpec) -> None:
    imu = ImuNode(Motion(0.1), np.random.default_rng(3))
    bms = BmsNode(battery, _wheels(10.0, 20.0))
    estop = EstopNode()
    for node in (imu, bms, estop):
        rig.add(node)
    before = rig.run(200)
    assert {s.frame_id for s in before} == {0x090, 0x100, 0x110}
    counters = (imu.counter, bms.counter, estop.counter)
    soc = bms.soc
    for node in (imu, bms, estop):
        node.silenced = True
    assert rig.run(500) == []
    assert (imu.counter, bms.counter, estop.counter) == counters  # nothing sent, nothing counted
    assert bms.soc < soc  # the battery drains whether or not its monitor talks
    imu.silenced = False
    after = rig.run(20)
    assert {s.frame_id for s in after} == {0x100}
    assert [s.signals["counter"] for s in after] == [counters[0], counters[0] + 1]
