"""SensorFrames: the DBC frames (IMU, BMS, e-stop) decoded, with loss, staleness and malformed counts."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from firmware_sim.device_bus import DeviceBus
from firmware_sim.sensor_nodes import EstopNode
from interfaces import rates
from interfaces.can import layout
from onboard.sensor_frames import FrameDecoder, SensorFrames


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
SCANNER_ID = 0x0A0
MARKER_ID = 0x120


def test_frame_ids_match_the_dbc() -> None:
    sensors = SensorFrames()
    assert (sensors.imu.frame_id, sensors.bms.frame_id, sensors.estop.frame_id) == (IMU_ID, BMS_ID, ESTOP_ID)
    assert (sensors.imu.name, sensors.bms.name, sensors.estop.name) == ("IMU_DATA", "BMS_STATUS", "ESTOP_STATUS")
    assert set(sensors.channels) == {IMU_ID, BMS_ID, ESTOP_ID, MARKER_ID}
    assert (sensors.marker.frame_id, sensors.scanner.frame_id) == (MARKER_ID, SCANNER_ID)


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


# -- laser scanner: scans assembled from a header and range frames ----------------------------------------
def scan_frames(number: int, ranges_raw: list[int], status: int = 0) -> list[bytes]:
    """One scan as the scanner sends it, encoded from the DBC (raw range codes, 1 mm each)."""
    message = _message(layout.SCANNER_FRAME)
    tag = number & 0x0F
    frames = [message.encode({"frame_index": 0, "scan_tag": tag, "scan_number": number, "status": status,
                              "beam_count": len(ranges_raw)}, scaling=False)]
    for i in range(0, len(ranges_raw), 4):
        chunk = ranges_raw[i:i + 4] + [16383] * (4 - len(ranges_raw[i:i + 4]))
        frames.append(message.encode({"frame_index": i // 4 + 1, "scan_tag": tag, **{f"range_{k}": chunk[k]
                                                                                     for k in range(4)}},
                                     scaling=False))
    return frames


RAW_24 = [1000 + 37 * i for i in range(24)]


def _feed(sensors: SensorFrames, frames: list[bytes], now_us: int) -> None:
    for data in frames:
        assert sensors.handle(SCANNER_ID, data, now_us)


def test_a_complete_scan_decodes_to_metres_with_no_returns_as_none() -> None:
    sensors = SensorFrames()
    raw = list(RAW_24)
    raw[3], raw[20], raw[5] = 16383, 16383, 0
    frames = scan_frames(41, raw)
    assert len(frames) == 7
    _feed(sensors, frames[:6], 5_000)
    assert sensors.scanner.latest_scan is None  # not before its last frame
    _feed(sensors, frames[6:], 6_000)  # the rest in a later poll (a timed bus spreads a burst)
    scan = sensors.scanner.latest_scan
    assert scan is not None
    assert (scan.scan_number, scan.time_us, scan.status, scan.usable) == (41, 5_000, 0, True)
    expected = [None if r == 16383 else r / 1000 for r in raw]
    assert scan.ranges_m == pytest.approx(expected)
    assert scan.ranges_m[5] == 0.0  # too near to measure: an obstacle, not a gap
    assert sensors.scanner.received == 1 and sensors.scanner.fresh(6_000)
    assert not sensors.scanner.fresh(5_000 + 250_001)
    assert sensors.imu.received == 0 and sensors.marker.received == 0


def test_a_beam_count_that_is_not_a_multiple_of_four() -> None:
    sensors = SensorFrames()
    frames = scan_frames(0, RAW_24[:22])
    assert len(frames) == 7
    _feed(sensors, frames, 0)
    scan = sensors.scanner.latest_scan
    assert scan is not None and len(scan.ranges_m) == 22
    assert scan.ranges_m == pytest.approx([r / 1000 for r in RAW_24[:22]])


def test_scan_status_bits() -> None:
    sensors = SensorFrames()
    _feed(sensors, scan_frames(1, [0] * 24, status=0x03), 0)
    scan = sensors.scanner.latest_scan
    assert scan is not None and scan.contaminated and scan.fault and not scan.usable
    _feed(sensors, scan_frames(2, RAW_24, status=0x01), 100_000)
    scan = sensors.scanner.latest_scan
    assert scan is not None and scan.contaminated and not scan.fault and not scan.usable


def test_missing_frames_make_incomplete_scans_and_lost_numbers() -> None:
    sensors = SensorFrames()
    scans = [scan_frames(n, RAW_24) for n in range(6)]
    _feed(sensors, scans[0], 0)
    _feed(sensors, scans[1][:4] + scans[1][5:], 100_000)  # a range frame lost
    _feed(sensors, scans[2][1:], 200_000)  # the header lost
    _feed(sensors, scans[3][:6], 300_000)  # the last frame lost
    _feed(sensors, scans[4], 400_000)
    ch = sensors.scanner
    assert ch.latest_scan is not None and ch.latest_scan.scan_number == 4
    assert (ch.received, ch.incomplete, ch.lost, ch.malformed) == (2, 3, 3, 0)
    _feed(sensors, scans[5][:1], 500_000)  # a header alone is not counted until the next scan starts
    assert ch.incomplete == 3
    _feed(sensors, scan_frames(6, RAW_24), 600_000)
    assert (ch.received, ch.incomplete, ch.lost) == (3, 4, 4)


def test_scan_numbers_wrap_at_16_bits() -> None:
    sensors = SensorFrames()
    _feed(sensors, scan_frames(65534, RAW_24), 0)
    _feed(sensors, scan_frames(65535, RAW_24[::-1]), 1)
    _feed(sensors, scan_frames(1, RAW_24), 2)
    assert (sensors.scanner.received, sensors.scanner.lost) == (3, 1)


def test_repeated_and_frozen_scans() -> None:
    sensors = SensorFrames()
    first = scan_frames(7, RAW_24)
    _feed(sensors, first, 0)
    _feed(sensors, first, 100_000)  # the same scan again: stale, not used, not fresh
    ch = sensors.scanner
    assert (ch.received, ch.stale, ch.incomplete, ch.latest_scan.time_us if ch.latest_scan else None) == (1, 1, 0, 0)
    assert not ch.fresh(300_000)
    _feed(sensors, scan_frames(8, RAW_24), 300_000)  # a new number over the very same ranges: frozen
    assert (ch.received, ch.frozen, ch.lost) == (2, 1, 0)
    _feed(sensors, scan_frames(9, [16383] * 24), 400_000)
    _feed(sensors, scan_frames(10, [16383] * 24), 500_000)  # an empty hall repeats exactly: not frozen
    assert (ch.received, ch.frozen) == (4, 1)


def test_malformed_scanner_frames_are_counted_and_ignored() -> None:
    sensors = SensorFrames()
    message = _message(layout.SCANNER_FRAME)
    frames = scan_frames(3, RAW_24)
    assert sensors.handle(SCANNER_ID, frames[0][:7], 0)  # short frame
    bad_count = bytearray(frames[0])
    bad_count[4] = 0  # beam_count 0
    assert sensors.handle(SCANNER_ID, bytes(bad_count), 0)
    bad_count[4] = 61  # more than 15 range frames can carry
    assert sensors.handle(SCANNER_ID, bytes(bad_count), 0)
    bad_tag = message.encode({"frame_index": 0, "scan_tag": 5, "scan_number": 3, "status": 0, "beam_count": 24},
                             scaling=False)
    assert sensors.handle(SCANNER_ID, bad_tag, 0)
    assert sensors.scanner.malformed == 4
    _feed(sensors, frames[:1], 0)
    beyond = message.encode({"frame_index": 7, "scan_tag": 3, "range_0": 1, "range_1": 1, "range_2": 1,
                             "range_3": 1}, scaling=False)  # a seventh range frame for 24 beams
    _feed(sensors, [beyond], 0)
    _feed(sensors, frames[1:], 0)
    ch = sensors.scanner
    assert ch.malformed == 5 and ch.received == 1 and ch.incomplete == 0
    assert ch.latest_scan is not None and ch.latest_scan.ranges_m == pytest.approx([r / 1000 for r in RAW_24])


# -- floor-marker reader ---------------------------------------------------------------------------------
def marker_frame(counter: int, marker_id: int = 0, offset_x: float = 0.0, offset_y: float = 0.0, angle: float = 0.0,
                 code_valid: int = 1) -> bytes:
    data: bytes = _message(layout.MARKER_FRAME).encode(
        {"marker_id": marker_id, "offset_x": offset_x, "offset_y": offset_y, "code_valid": code_valid,
         "angle": angle, "counter": counter})
    return data


def test_marker_readings_decode_and_frames_without_a_code_keep_only_the_channel_fresh() -> None:
    sensors = SensorFrames()
    assert sensors.latest_marker is None
    assert sensors.handle(MARKER_ID, marker_frame(0, 513, -0.0123, 0.0456, -3.1, 1), 20_000)
    reading = sensors.latest_marker
    assert reading is not None
    assert (reading.marker_id, reading.time_us) == (513, 20_000)
    assert (reading.offset_x_m, reading.offset_y_m, reading.angle_rad) == pytest.approx((-0.0123, 0.0456, -3.1))
    assert sensors.handle(MARKER_ID, marker_frame(1, code_valid=0), 40_000)
    assert sensors.latest_marker == reading  # no code in view: the last reading stays, with its time
    assert sensors.marker.fresh(40_000) and sensors.marker.values["code_valid"] == 0
    assert sensors.handle(MARKER_ID, marker_frame(1, 77), 60_000)  # a repeated counter: stale, ignored
    assert sensors.marker.stale == 1 and sensors.latest_marker == reading
    assert sensors.handle(MARKER_ID, marker_frame(3, 77, 0.001), 80_000)
    assert sensors.marker.lost == 1
    assert sensors.latest_marker is not None and sensors.latest_marker.marker_id == 77
    assert sensors.handle(MARKER_ID, marker_frame(4)[:5], 100_000)
    assert sensors.marker.malformed == 1


@pytest.mark.parametrize("scaling", [True, False])
def test_the_frame_decoder_gives_cantools_values_types_and_order(scaling: bool) -> None:
    # Every frame of the DBC, random payloads plus all-zero and all-one ones: the same dict as cantools'
    # decode (the onboard values feed the EKF and the fields, so the bits matter), on the fast path.
    rng = np.random.default_rng(7)
    for message in layout.sensor_database().messages:
        decoder = FrameDecoder(message, scaling=scaling)
        assert decoder.fast, message.name
        payloads = [bytes(message.length), b"\xff" * message.length] + [
            rng.integers(0, 256, message.length, dtype=np.uint8).tobytes() for _ in range(300)]
        for data in payloads:
            expected = message.decode(data, decode_choices=False, scaling=scaling)
            got = decoder.decode(data)
            assert list(got) == list(expected), message.name
            assert [(type(v), repr(v)) for v in got.values()] == [(type(v), repr(v)) for v in expected.values()]
