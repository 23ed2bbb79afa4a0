"""The CAN contract of one AGV: COB-IDs, PDO layouts from the EDS, the EDS itself, the sensor DBC."""

from __future__ import annotations

import configparser
import math
import struct
from typing import Any

import cantools
import pytest

from interfaces.can import layout
from interfaces.can.layout import PdoLayout
from interfaces.vehicle import WHEEL_NAMES


@pytest.fixture(scope="module")
def eds_text() -> configparser.ConfigParser:
    """The EDS read as plain INI text, independently of the canopen library."""
    parser = configparser.ConfigParser(interpolation=None)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read(layout.EDS_PATH, encoding="utf-8")
    return parser


@pytest.fixture(scope="module")
def db() -> Any:
    return layout.sensor_database()


# -- node ids and COB-IDs ----------------------------------------------------------------------------
def test_drive_node_ids_follow_the_wheel_order() -> None:
    assert layout.DRIVE_NODE_IDS == (1, 2, 3, 4)
    assert layout.WHEEL_OF_NODE == {1: "front_left", 2: "front_right", 3: "rear_left", 4: "rear_right"}
    assert tuple(layout.WHEEL_OF_NODE.values()) == WHEEL_NAMES


def test_cob_id_bases_are_the_cia301_predefined_connection_set() -> None:
    assert (layout.COB_NMT, layout.COB_SYNC, layout.COB_EMCY_BASE) == (0x000, 0x080, 0x080)
    assert (layout.COB_TPDO1_BASE, layout.COB_RPDO1_BASE, layout.COB_TPDO2_BASE) == (0x180, 0x200, 0x280)
    assert (layout.COB_SDO_TX_BASE, layout.COB_SDO_RX_BASE, layout.COB_HEARTBEAT_BASE) == (0x580, 0x600, 0x700)


@pytest.mark.parametrize(
    ("cob_id", "split"),
    [
        (0x000, (0x000, 0)),
        (0x080, (0x080, 0)),  # SYNC: EMCY base with node id 0
        (0x081, (0x080, 1)),
        (0x181, (0x180, 1)),
        (0x202, (0x200, 2)),
        (0x283, (0x280, 3)),
        (0x584, (0x580, 4)),
        (0x604, (0x600, 4)),
        (0x704, (0x700, 4)),
        (0x77F, (0x700, 0x7F)),
        (0x5FF, (0x580, 0x7F)),
        (0x090, (0x080, 0x10)),
    ],
)
def test_node_of_splits_cob_ids(cob_id: int, split: tuple[int, int]) -> None:
    assert layout.node_of(cob_id) == split
    base, node = layout.node_of(cob_id)
    assert base + node == cob_id


def test_every_drive_cob_id_is_distinct_and_no_sensor_frame_collides() -> None:
    db = layout.sensor_database()
    bases = (layout.COB_EMCY_BASE, layout.COB_TPDO1_BASE, layout.COB_RPDO1_BASE, layout.COB_TPDO2_BASE,
             layout.COB_SDO_TX_BASE, layout.COB_SDO_RX_BASE, layout.COB_HEARTBEAT_BASE)
    drive_ids = [base + nid for base in bases for nid in layout.DRIVE_NODE_IDS]
    assert len(set(drive_ids)) == len(drive_ids)
    used = {*drive_ids, layout.COB_NMT, layout.COB_SYNC}
    for message in db.messages:
        assert message.frame_id not in used, message.name
        assert not message.is_extended_frame


# -- PDO layouts from the EDS mapping ---------------------------------------------------------------
def _entries(pdo: PdoLayout) -> list[tuple[int, int, int, bool]]:
    return [(e.index, e.subindex, e.bits, e.signed) for e in pdo.entries]


def test_rpdo1_is_controlword_and_target_torque() -> None:
    pdo = layout.rpdo1()
    assert pdo.name == "RPDO1"
    assert pdo.cob_base == 0x200
    assert pdo.transmission_type == 1  # synchronous
    assert _entries(pdo) == [(0x6040, 0, 16, False), (0x6071, 0, 16, True)]
    assert [e.name for e in pdo.entries] == ["Controlword", "Target torque"]
    assert pdo.packer.format == "<Hh"
    assert pdo.packer.size == 4


def test_tpdo1_is_position_and_velocity() -> None:
    pdo = layout.tpdo1()
    assert pdo.cob_base == 0x180
    assert pdo.transmission_type == 1  # on every SYNC
    assert pdo.event_timer_ms == 0
    assert _entries(pdo) == [(0x6064, 0, 32, True), (0x606C, 0, 32, True)]
    assert pdo.packer.format == "<ii"
    assert pdo.packer.size == 8


def test_tpdo2_is_statusword_and_mode_display_event_driven() -> None:
    pdo = layout.tpdo2()
    assert pdo.cob_base == 0x280
    assert pdo.transmission_type == 255  # event-driven (manufacturer specific)
    assert pdo.event_timer_ms == 100
    assert _entries(pdo) == [(0x6041, 0, 16, False), (0x6061, 0, 8, True)]
    assert pdo.packer.format == "<Hb"
    assert pdo.packer.size == 3


@pytest.mark.parametrize(
    ("make", "comm", "mapping"),
    [(layout.rpdo1, "1400", "1600"), (layout.tpdo1, "1800", "1A00"), (layout.tpdo2, "1801", "1A01")],
)
def test_pdo_layouts_agree_with_the_eds_text(eds_text: configparser.ConfigParser, make: Any, comm: str,
                                             mapping: str) -> None:
    pdo: PdoLayout = make()
    count = int(eds_text[f"{mapping}sub0"]["DefaultValue"], 0)
    words = [int(eds_text[f"{mapping}sub{i}"]["DefaultValue"], 0) for i in range(1, count + 1)]
    assert [(w >> 16, (w >> 8) & 0xFF, w & 0xFF) for w in words] == [(e.index, e.subindex, e.bits) for e in pdo.entries]
    assert eds_text[f"{comm}sub1"]["DefaultValue"].replace(" ", "").upper() == f"$NODEID+0X{pdo.cob_base:X}"
    assert int(eds_text[f"{comm}sub2"]["DefaultValue"], 0) == pdo.transmission_type
    assert sum(e.bits for e in pdo.entries) == pdo.packer.size * 8 <= 64
    for e in pdo.entries:  # every mapped object is declared mappable, with a type of that width and sign
        section = eds_text[f"{e.index:04X}"]
        assert section["PDOMapping"] == "1"
        data_type = int(section["DataType"], 0)
        assert {0x2: (8, True), 0x3: (16, True), 0x4: (32, True), 0x5: (8, False), 0x6: (16, False),
                0x7: (32, False)}[data_type] == (e.bits, e.signed)


@pytest.mark.parametrize(
    ("make", "values"),
    [
        (layout.rpdo1, (0x000F, 500)),
        (layout.rpdo1, (0x0006, -1000)),
        (layout.rpdo1, (0xFFFF, -32768)),
        (layout.rpdo1, (0x0000, 32767)),
        (layout.tpdo1, (123456, -98765)),
        (layout.tpdo1, (-(2**31), 2**31 - 1)),
        (layout.tpdo1, (2**31 - 1, -(2**31))),
        (layout.tpdo1, (0, -1)),
        (layout.tpdo2, (0x1637, 10)),
        (layout.tpdo2, (0xFFFF, -128)),
        (layout.tpdo2, (0x0000, 127)),
    ],
)
def test_pack_unpack_round_trip(make: Any, values: tuple[int, ...]) -> None:
    pdo: PdoLayout = make()
    data = pdo.pack(*values)
    assert len(data) == pdo.packer.size
    assert pdo.unpack(data) == values
    assert pdo.unpack(bytearray(data)) == values


def test_pack_is_little_endian_byte_exact() -> None:
    assert layout.rpdo1().pack(0x000F, -2) == b"\x0f\x00\xfe\xff"
    assert layout.rpdo1().pack(0x1234, 0x0102) == b"\x34\x12\x02\x01"
    assert layout.tpdo1().pack(-1, 0x01020304) == b"\xff\xff\xff\xff\x04\x03\x02\x01"
    assert layout.tpdo2().pack(0x0237, -1) == b"\x37\x02\xff"


@pytest.mark.parametrize(("make", "values"), [(layout.rpdo1, (0x10000, 0)), (layout.rpdo1, (0, 32768)),
                                              (layout.rpdo1, (-1, 0)), (layout.tpdo1, (2**31, 0)),
                                              (layout.tpdo2, (0, 128))])
def test_pack_refuses_values_outside_the_mapped_type(make: Any, values: tuple[int, ...]) -> None:
    with pytest.raises(struct.error):
        make().pack(*values)


def test_unpack_refuses_a_short_frame() -> None:
    with pytest.raises(struct.error):
        layout.tpdo1().unpack(b"\x00" * 7)


# -- the EDS in the canopen library ---------------------------------------------------------------
@pytest.mark.parametrize("node_id", [1, 2, 3, 4])
def test_eds_loads_in_canopen_with_nodeid_resolved(node_id: int) -> None:
    od = layout.drive_object_dictionary(node_id)
    assert od[0x1400][1].default == 0x200 + node_id
    assert od[0x1800][1].default == 0x180 + node_id
    assert od[0x1801][1].default == 0x280 + node_id
    assert od[0x1000].default == 0x00020192  # CiA 402 device profile, servo drive
    assert od[0x1018][1].default == 0x00000A65
    assert od[0x1017].default == 0
    assert od[0x6076].default == 10000
    assert od[0x608F][1].default == 16384
    assert od[0x6072].default == 1000
    assert od[0x1801][5].default == 100
    assert od[0x1000].access_type == "ro"
    assert od[0x6040].access_type == "rw"
    assert od[0x6041].access_type == "ro"
    assert layout.drive_object_dictionary(node_id) is od  # cached


def test_eds_declares_every_supported_object(eds_text: configparser.ConfigParser) -> None:
    od = layout.drive_object_dictionary(1)
    for group in ("MandatoryObjects", "OptionalObjects"):
        section = eds_text[group]
        count = int(section["SupportedObjects"], 0)
        listed = {int(section[str(i)], 0) for i in range(1, count + 1)}
        assert len(listed) == count
        for index in listed:
            assert index in od, f"0x{index:04X}"
    assert {0x1000, 0x1001, 0x1018} <= {int(eds_text["MandatoryObjects"][str(i)], 0) for i in (1, 2, 3)}


# -- the sensor DBC -----------------------------------------------------------------------------------
def test_dbc_frames(db: Any) -> None:
    imu = db.get_message_by_name(layout.IMU_FRAME)
    bms = db.get_message_by_name(layout.BMS_FRAME)
    estop = db.get_message_by_name(layout.ESTOP_FRAME)
    assert (imu.frame_id, imu.length) == (0x100, 8)
    assert (bms.frame_id, bms.length) == (0x110, 8)
    assert (estop.frame_id, estop.length) == (0x090, 2)
    assert estop.frame_id < imu.frame_id < bms.frame_id  # the e-stop wins arbitration
    assert imu.senders == ["IMU"] and bms.senders == ["BMS"] and estop.senders == ["ESTOP"]


def test_imu_frame_scaling(db: Any) -> None:
    imu = db.get_message_by_name("IMU_DATA")
    data = imu.encode({"yaw_rate": -0.0005, "accel_x": 1.0, "accel_y": -0.002, "counter": 200, "status": 3})
    assert data == bytes([0xFF, 0xFF, 0xE8, 0x03, 0xFE, 0xFF, 200, 3])
    decoded = imu.decode(data)
    assert decoded["yaw_rate"] == pytest.approx(-0.0005)
    assert decoded["accel_x"] == pytest.approx(1.0)
    assert decoded["accel_y"] == pytest.approx(-0.002)
    assert (decoded["counter"], decoded["status"]) == (200, 3)


@pytest.mark.parametrize("yaw_rate", [0.0, 1.2345, -3.14159, 16.3835, -16.384, 0.00024, 7.77777])
def test_imu_yaw_rate_round_trip_within_half_a_step(db: Any, yaw_rate: float) -> None:
    imu = db.get_message_by_name("IMU_DATA")
    data = imu.encode({"yaw_rate": yaw_rate, "accel_x": 0.0, "accel_y": 0.0, "counter": 0, "status": 0})
    assert abs(imu.decode(data)["yaw_rate"] - yaw_rate) <= 0.0005 / 2 + 1e-12


def test_imu_raw_extremes_decode_to_the_signal_range(db: Any) -> None:
    imu = db.get_message_by_name("IMU_DATA")
    top = imu.decode(bytes([0xFF, 0x7F, 0xFF, 0x7F, 0x00, 0x80, 0, 0]))
    assert top["yaw_rate"] == pytest.approx(16.3835)
    assert top["accel_x"] == pytest.approx(32.767)
    assert top["accel_y"] == pytest.approx(-32.768)
    sig = imu.get_signal_by_name("yaw_rate")
    assert (sig.minimum, sig.maximum, sig.scale, sig.unit) == (-16.384, 16.3835, 0.0005, "rad/s")


def test_bms_frame_scaling(db: Any) -> None:
    bms = db.get_message_by_name("BMS_STATUS")
    data = bms.encode({"state_of_charge": 87.65, "voltage": 51.23, "current": -12.5, "temperature": -20,
                       "counter": 255})
    assert data[0:2] == (8765).to_bytes(2, "little")
    assert data[2:4] == (5123).to_bytes(2, "little")
    assert data[4:6] == (-1250).to_bytes(2, "little", signed=True)
    assert data[6] == 0xEC and data[7] == 255
    decoded = bms.decode(data)
    assert decoded["state_of_charge"] == pytest.approx(87.65)
    assert decoded["voltage"] == pytest.approx(51.23)
    assert decoded["current"] == pytest.approx(-12.5)
    assert decoded["temperature"] == -20


def test_estop_frame(db: Any) -> None:
    estop = db.get_message_by_name("ESTOP_STATUS")
    assert estop.encode({"pressed": 1, "counter": 7}) == b"\x01\x07"
    assert estop.encode({"pressed": 0, "counter": 255}) == b"\x00\xff"
    assert str(estop.decode(b"\x01\x00")["pressed"]) == "pressed"
    assert estop.decode(b"\x01\x00", decode_choices=False)["pressed"] == 1
    assert str(estop.decode(b"\x00\x00")["pressed"]) == "released"


@pytest.mark.parametrize(
    ("frame", "signal", "value"),
    [("IMU_DATA", "yaw_rate", 16.384), ("IMU_DATA", "yaw_rate", -16.5), ("IMU_DATA", "accel_x", 40.0),
     ("BMS_STATUS", "state_of_charge", 100.5), ("BMS_STATUS", "current", 400.0),
     ("BMS_STATUS", "voltage", -1.0), ("BMS_STATUS", "temperature", 128)],
)
def test_strict_encoding_refuses_values_outside_the_signal_range(db: Any, frame: str, signal: str,
                                                                   value: float) -> None:
    message = db.get_message_by_name(frame)
    signals = {s.name: 0 for s in message.signals}
    signals[signal] = value
    with pytest.raises(cantools.database.EncodeError):
        message.encode(signals, strict=True)


def test_counter_signals_are_one_byte(db: Any) -> None:
    for name in ("IMU_DATA", "BMS_STATUS", "ESTOP_STATUS"):
        counter = db.get_message_by_name(name).get_signal_by_name("counter")
        assert (counter.length, counter.is_signed, counter.minimum, counter.maximum) == (8, False, 0, 255)


# -- the scanner and marker-reader frames ---------------------------------------------------------------
def test_scanner_and_marker_frames_fit_the_id_plan(db: Any) -> None:
    scanner = db.get_message_by_name(layout.SCANNER_FRAME)
    marker = db.get_message_by_name(layout.MARKER_FRAME)
    estop = db.get_message_by_name(layout.ESTOP_FRAME)
    imu = db.get_message_by_name(layout.IMU_FRAME)
    assert (scanner.frame_id, scanner.length, scanner.senders) == (0x0A0, 8, ["SCANNER"])
    assert (marker.frame_id, marker.length, marker.senders) == (0x120, 8, ["MARKER"])
    assert estop.frame_id < scanner.frame_id < imu.frame_id  # the safety scanner right after the e-stop
    # no CANopen function of a node this bus has (EMCY 0x081-0x084, PDOs, SDO, heartbeat)
    for frame_id in (scanner.frame_id, marker.frame_id):
        assert layout.node_of(frame_id)[1] not in layout.DRIVE_NODE_IDS


def test_scanner_frame_is_multiplexed_header_and_range_frames(db: Any) -> None:
    scanner = db.get_message_by_name(layout.SCANNER_FRAME)
    assert scanner.is_multiplexed()
    signals = {s.name: s for s in scanner.signals}
    mux = signals["frame_index"]
    assert mux.is_multiplexer and (mux.start, mux.length) == (0, 4)
    assert signals["scan_tag"].multiplexer_ids is None  # in every frame
    for name in ("scan_number", "status", "beam_count"):
        assert signals[name].multiplexer_ids == [0]
    for k in range(layout.SCAN_RANGES_PER_FRAME):
        sig = signals[f"range_{k}"]
        assert sig.multiplexer_ids == list(range(1, 16))
        assert (sig.start, sig.length, sig.scale, sig.is_signed, sig.unit) == (8 + 14 * k, 14, 0.001, False, "m")
    assert layout.SCAN_RAW_NO_RETURN == 2**14 - 1
    assert layout.SCAN_MAX_BEAMS == 15 * layout.SCAN_RANGES_PER_FRAME == signals["beam_count"].maximum


def test_scanner_frame_bytes(db: Any) -> None:
    scanner = db.get_message_by_name(layout.SCANNER_FRAME)
    header = scanner.encode({"frame_index": 0, "scan_tag": 0x0C, "scan_number": 0x123C, "status": 0x03,
                             "beam_count": 24})
    assert header == bytes([0xC0, 0x3C, 0x12, 0x03, 24, 0, 0, 0])
    ranges = scanner.encode({"frame_index": 2, "scan_tag": 0x0C, "range_0": 1.234, "range_1": 16.383, "range_2": 0.0,
                             "range_3": 0.001})
    word = int.from_bytes(ranges, "little")
    assert word & 0xFF == 0xC2
    assert [(word >> (8 + 14 * k)) & 0x3FFF for k in range(4)] == [1234, 16383, 0, 1]
    decoded = scanner.decode(ranges)
    assert decoded["range_0"] == pytest.approx(1.234) and decoded["frame_index"] == 2
    assert "scan_number" not in decoded


def test_marker_frame_scaling(db: Any) -> None:
    marker = db.get_message_by_name(layout.MARKER_FRAME)
    data = marker.encode({"marker_id": 0xBEEF, "offset_x": -0.0001, "offset_y": 0.1023, "code_valid": 1,
                          "angle": -3.1416, "counter": 200})
    word = int.from_bytes(data, "little")
    assert word & 0xFFFF == 0xBEEF
    assert (word >> 16) & 0x7FF == 0x7FF  # -1 in 11 bits
    assert (word >> 27) & 0x7FF == 1023
    assert (word >> 38) & 1 == 1
    assert (word >> 40) & 0xFFFF == (-31416) & 0xFFFF
    assert data[7] == 200
    decoded = marker.decode(data, decode_choices=False)
    assert decoded["offset_x"] == pytest.approx(-0.0001) and decoded["angle"] == pytest.approx(-3.1416)
    assert str(marker.decode(data)["code_valid"]) == "decoded"
    angle = marker.get_signal_by_name("angle")
    assert angle.maximum > math.pi and angle.minimum < -math.pi  # (-pi, pi] fits
    assert marker.get_signal_by_name("marker_id").length == 16
    counter = marker.get_signal_by_name("counter")
    assert (counter.length, counter.is_signed, counter.minimum, counter.maximum) == (8, False, 0, 255)
