"""SensorFrames: the DBC frames (IMU, BMS, e-stop) decoded, with loss, staleness and malformed counts."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from firmware_sim.device_bus import DeviceBus
from firmware_sim.sensor_nodes import EstopNode
from interfaces import rates
from interfaces.can import layout
from onboard.sensor_frames import SensorFrames


def _message(name: str) -> Any:
    return layout.sensor_database().get_message_by_name(name)


def imu_frame(counter: int, yaw_rate: float = 0.25, accel_x: float = -1.5, accel_y: float = 0.75,
              status: int = 0) -> bytes:
    data: bytes = _message(layout.IMU_FRAME).encode(
        {"yaw_rate": yaw_rate, "accel_x": accel_x, "accel_y": accel_y, "counter": counter, "status": status})
    return data


IMU_ID = 0x100
BMS_ID = 0x110
ESTOP_ID = 0x090


def test_frame_ids_match_the_dbc() -> None:
    sensors = SensorFrames()
    assert (sensors.imu.frame_id, sensors.bms.frame_id, sensors.estop.frame_id) == (IMU_ID, BMS_ID, ESTOP_ID)
    assert (sensors.imu.name, sensors.bms.name, sensors.estop.name) == ("IMU_DATA", "BMS_STATUS", "ESTOP_STATUS")
    assert set(sensors.channels) == {IMU_ID, BMS_ID, ESTOP_ID}


def test_imu_frame_decodes_to_scaled_values() -> None:
    sensors = SensorFrames()
    assert sensors.handle(IMU_ID, imu_frame(7, yaw_rate=-0.5005, accel_x=9.81, accel_y=-0.002, status=2), 1_000)
    imu = sensors.imu
    assert imu.values["yaw_rate"] == pytest.approx(-0.5005, abs=0.00025)
    assert imu.values["accel_x"] == pytest.approx(9.81, abs=0.0005)
    assert imu.values["accel_y"] == pytest.approx(-0.002, abs=0.0005)
    assert (imu.values["counter"], imu.values["status"]) == (7, 2)
    assert (imu.received, imu.last_us, imu.lost, imu.malformed) == (1, 1_000, 0, 0)


def test_imu_raw_bytes_little_endian_signed() -> None:
    # yaw_rate raw -1000 (x 0.0005 = -0.5 rad/s), accel_x raw 1500, accel_y raw -1, counter 9, status 1
    data = (-1000).to_bytes(2, "little", signed=True) + (1500).to_bytes(2, "little") + b"\xff\xff\x09\x01"
    sensors = SensorFrames()
    sensors.handle(IMU_ID, data, 0)
    assert sensors.imu.values == pytest.approx(
        {"yaw_rate": -0.5, "accel_x": 1.5, "accel_y": -0.001, "counter": 9, "status": 1})


def test_bms_and_estop_frames_decode() -> None:
    sensors = SensorFrames()
    bms = _message(layout.BMS_FRAME).encode(
        {"state_of_charge": 87.5, "voltage": 51.23, "current": -4.2, "temperature": 31, "counter": 3})
    assert sensors.handle(BMS_ID, bms, 5_000)
    assert sensors.bms.values == pytest.approx(
        {"state_of_charge": 87.5, "voltage": 51.23, "current": -4.2, "temperature": 31, "counter": 3})
    estop = _message(layout.ESTOP_FRAME)
    assert sensors.handle(ESTOP_ID, estop.encode({"pressed": 1, "counter": 0}), 6_000)
    assert sensors.estop.values["pressed"] == 1  # a number, not the DBC's "pressed" choice
    assert sensors.handle(ESTOP_ID, estop.encode({"pressed": 0, "counter": 1}), 7_000)
    assert sensors.estop.values["pressed"] == 0
    assert (sensors.bms.received, sensors.estop.received, sensors.imu.received) == (1, 2, 0)


def test_counter_gaps_count_lost_frames_across_the_wrap() -> None:
    sensors = SensorFrames()
    for t, counter in enumerate([0, 1, 2, 5, 6, 254, 255, 0, 1, 3]):
        sensors.handle(IMU_ID, imu_frame(counter), t)
    # 2 -> 5: 2 lost; 6 -> 254: 247 lost; 255 -> 0 -> 1: none; 1 -> 3: 1 lost
    assert sensors.imu.lost == 2 + 247 + 1
    assert sensors.imu.received == 10


def test_repeated_counter_is_a_stale_sample_not_255_lost() -> None:
    sensors = SensorFrames()
    sensors.handle(IMU_ID, imu_frame(4, yaw_rate=0.1), 0)
    sensors.handle(IMU_ID, imu_frame(4, yaw_rate=0.3), 50_000)  # a stuck sender repeating its last counter
    imu = sensors.imu
    assert (imu.lost, imu.stale, imu.received, imu.last_us) == (0, 1, 1, 0)
    assert imu.values["yaw_rate"] == pytest.approx(0.1)
    assert not imu.fresh(120_000)  # repeats do not keep a sensor alive
    sensors.handle(IMU_ID, imu_frame(5), 130_000)
    assert (imu.lost, imu.received, imu.last_us) == (0, 2, 130_000)


def test_wrong_dlc_is_malformed_and_ignored() -> None:
    sensors = SensorFrames()
    sensors.handle(IMU_ID, imu_frame(1), 0)
    assert sensors.handle(IMU_ID, imu_frame(2)[:7], 10_000) is True
    assert sensors.handle(ESTOP_ID, b"\x01", 10_000) is True
    assert sensors.handle(BMS_ID, bytes(9), 10_000) is True
    assert (sensors.imu.malformed, sensors.estop.malformed, sensors.bms.malformed) == (1, 1, 1)
    assert (sensors.imu.received, sensors.imu.last_us, sensors.imu.values["counter"]) == (1, 0, 1)
    assert sensors.estop.values == {} and sensors.estop.last_us is None
    sensors.handle(IMU_ID, imu_frame(2), 20_000)
    assert sensors.imu.lost == 0  # the malformed frame did not move the counter


def test_freshness_timeout() -> None:
    sensors = SensorFrames()
    assert not sensors.imu.fresh(0)  # never heard
    sensors.handle(IMU_ID, imu_frame(0), 1_000_000)
    timeout_us = rates.SENSOR_STALE_TIMEOUT_MS * 1000
    assert sensors.imu.fresh(1_000_000)
    assert sensors.imu.fresh(1_000_000 + timeout_us)
    assert not sensors.imu.fresh(1_000_000 + timeout_us + 1)
    assert sensors.imu.fresh(1_030_000, timeout_ms=30)
    assert not sensors.imu.fresh(1_030_001, timeout_ms=30)
    assert not sensors.bms.fresh(1_000_000)


def test_unknown_ids_are_not_consumed() -> None:
    sensors = SensorFrames()
    assert sensors.handle(0x123, bytes(8), 0) is False
    assert sensors.handle(0x181, bytes(8), 0) is False
    assert all(c.received == 0 and c.malformed == 0 for c in sensors.channels.values())


class _Collect:
    def __init__(self) -> None:
        self.frames: list[tuple[int, bytes]] = []

    def send(self, msg: Any) -> None:
        self.frames.append((msg.arbitration_id, bytes(msg.data)))


def test_estop_node_frames_from_the_firmware_decode() -> None:
    wire = _Collect()
    bus = DeviceBus(wire)  # type: ignore[arg-type]
    node = EstopNode(boot_delay_us=0)
    bus.add(node)
    sensors = SensorFrames()
    for t in range(0, 100_001, 1_000):
        if t == 40_000:
            node.pressed = True
        node.tick(t)
        for cob_id, data in wire.frames:
            assert sensors.handle(cob_id, data, t)
        wire.frames.clear()
    estop = sensors.estop
    assert estop.received == 100 // rates.ESTOP_PERIOD_MS + 1
    assert (estop.lost, estop.malformed, estop.values["pressed"], estop.last_us) == (0, 0, 1, 100_000)
    assert np.isclose(estop.values["counter"], estop.received - 1)
