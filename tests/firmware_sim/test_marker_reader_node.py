"""The floor-marker reader: it reads a node's code within the read radius and only there, with the
offset and angle of the code in the vehicle frame; misreads reach the onboard decoder."""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Iterator

import can
import numpy as np
import pytest

from firmware_sim.device_bus import DeviceBus
from firmware_sim.marker_reader_node import MarkerReaderNode, wrap_angle_rad
from firmware_sim.plant import Plant
from interfaces.can import layout
from interfaces.layout import FloorMarker, GraphEdge, GraphNode, Layout
from interfaces.vehicle import MarkerReaderSpec, VehicleSpec, load_vehicle
from onboard.sensor_frames import MarkerReading, SensorFrames

_channels = itertools.count()
QUIET = MarkerReaderSpec(offset_noise_m=0.0, angle_noise_rad=0.0)
LINE = tuple(FloorMarker(100 + i, 1.5 + i, 1.0, yaw, f"n{i}")
             for i, yaw in enumerate((0.0, math.pi / 2, -math.pi / 2, math.pi)))


@dataclasses.dataclass
class Pose:
    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0

    def pose(self) -> tuple[float, float, float]:
        return (self.x_m, self.y_m, self.yaw_rad)


class Wire:
    def __init__(self, node: MarkerReaderNode) -> None:
        channel = f"marker-test-{next(_channels)}"
        self.onboard = can.Bus(interface="virtual", channel=channel)
        self.device = DeviceBus(can.Bus(interface="virtual", channel=channel))
        self.device.add(node)
        self.sensors = SensorFrames()
        self.now_us = 0
        self.frames: list[dict[str, float]] = []
        self.message = layout.sensor_database().get_message_by_name(layout.MARKER_FRAME)

    def step(self, ms: int = 1) -> None:
        for _ in range(ms):
            self.now_us += 1000
            self.device.step(self.now_us)
            while (m := self.onboard.recv(0.0)) is not None:
                assert m.arbitration_id == 0x120
                self.frames.append(self.message.decode(bytes(m.data), decode_choices=False))
                assert self.sensors.handle(m.arbitration_id, bytes(m.data), self.now_us)

    def close(self) -> None:
        self.onboard.shutdown()
        self.device.close()


@pytest.fixture
def wires() -> Iterator[list[Wire]]:
    made: list[Wire] = []
    yield made
    for w in made:
        w.close()


def _wire(wires: list[Wire], node: MarkerReaderNode) -> Wire:
    wires.append(Wire(node))
    return wires[-1]


def test_grid_lookup_agrees_with_brute_force() -> None:
    rng = np.random.default_rng(5)
    markers = [FloorMarker(i + 1, float(x), float(y), 0.0, f"n{i}") for i, (x, y) in
               enumerate(rng.uniform(0.0, 3.0, size=(60, 2)))]
    spec = MarkerReaderSpec(read_radius_m=0.1)
    node = MarkerReaderNode(Pose(), spec, markers, np.random.default_rng(1))
    for x, y in rng.uniform(-0.2, 3.2, size=(5000, 2)):
        d = [math.hypot(m.x_m - x, m.y_m - y) for m in markers]
        nearest = int(np.argmin(d))
        want = markers[nearest] if d[nearest] <= spec.read_radius_m else None
        assert node.marker_in_view(float(x), float(y)) == want


@pytest.mark.parametrize("yaw_rad", [0.0, 0.4, -2.5, math.pi])
def test_a_sweep_along_the_line_reads_each_code_within_the_radius_and_only_there(
        wires: list[Wire], yaw_rad: float) -> None:
    pose = Pose(0.5, 1.0, yaw_rad)  # the camera passes 2 cm beside the line of codes
    spec = MarkerReaderSpec(offset_noise_m=0.002, angle_noise_rad=0.005, mount_x_m=0.1, mount_y_m=-0.02)
    wire = _wire(wires, MarkerReaderNode(pose, spec, LINE, np.random.default_rng(3), boot_delay_us=0))
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    seen: set[int] = set()
    while pose.x_m < 5.5:
        pose.x_m += 0.002
        wire.step(20)  # one sample per 2 mm of travel
        frame = wire.frames[-1]
        cam_x = pose.x_m + c * spec.mount_x_m - s * spec.mount_y_m
        cam_y = pose.y_m + s * spec.mount_x_m + c * spec.mount_y_m
        near = [m for m in LINE if math.hypot(m.x_m - cam_x, m.y_m - cam_y) <= spec.read_radius_m]
        if not near:
            assert frame["code_valid"] == 0 and frame["marker_id"] == 0  # between nodes: nothing
            continue
        (marker,) = near
        assert frame["code_valid"] == 1 and frame["marker_id"] == marker.marker_id
        seen.add(marker.marker_id)
        dx, dy = marker.x_m - cam_x, marker.y_m - cam_y
        assert abs(frame["offset_x"] - (c * dx + s * dy)) < 4 * 0.002 + 0.0001
        assert abs(frame["offset_y"] - (-s * dx + c * dy)) < 4 * 0.002 + 0.0001
        assert abs(wrap_angle_rad(frame["angle"] - (marker.yaw_rad - yaw_rad))) < 4 * 0.005 + 0.0001
        reading = wire.sensors.latest_marker
        assert reading is not None and reading.marker_id == marker.marker_id and reading.time_us == wire.now_us
    assert seen == {m.marker_id for m in LINE}
    assert wire.sensors.marker.lost == 0 and wire.sensors.marker.received == len(wire.frames)


def test_noise_free_reading_is_the_exact_geometry(wires: list[Wire]) -> None:
    marker = FloorMarker(7, 2.0, 3.0, 1.0, "n")
    pose = Pose(2.0 - 0.03, 3.0 + 0.01, 0.25)
    wire = _wire(wires, MarkerReaderNode(pose, QUIET, [marker], np.random.default_rng(1)))
    wire.step(20)
    reading = wire.sensors.latest_marker
    c, s = math.cos(0.25), math.sin(0.25)
    assert isinstance(reading, MarkerReading)
    assert (reading.marker_id, reading.time_us) == (7, 20_000)
    assert reading.offset_x_m == pytest.approx(c * 0.03 + s * -0.01, abs=0.00005)  # to the DBC resolution
    assert reading.offset_y_m == pytest.approx(-s * 0.03 + c * -0.01, abs=0.00005)
    assert reading.angle_rad == pytest.approx(0.75, abs=0.00005)


def test_a_frame_every_20_ms_decoded_or_not(wires: list[Wire]) -> None:
    pose = Pose(1.5, 1.0, 0.0)
    wire = _wire(wires, MarkerReaderNode(pose, QUIET, LINE, np.random.default_rng(1)))
    wire.step(19)
    assert wire.frames == []  # boot delay
    wire.step(81)
    assert [f["counter"] for f in wire.frames] == [0, 1, 2, 3, 4]
    assert all(f["code_valid"] == 1 and f["marker_id"] == 100 for f in wire.frames)
    pose.x_m = 2.0
    wire.step(100)
    assert [f["code_valid"] for f in wire.frames[5:]] == [0] * 5
    assert wire.sensors.marker.fresh(wire.now_us)  # a reader between nodes is alive
    assert wire.sensors.latest_marker is not None and wire.sensors.latest_marker.time_us == 100_000


def test_misreads_reach_the_onboard_decoder(wires: list[Wire]) -> None:
    pose = Pose(1.5, 1.0, 0.0)
    node = MarkerReaderNode(pose, QUIET, LINE, np.random.default_rng(9))
    wire = _wire(wires, node)
    wire.step(20)
    node.misread(999, count=2)
    wire.step(60)
    assert [f["marker_id"] for f in wire.frames] == [100, 999, 999, 100]
    node.misread_probability = 1.0
    wire.step(200)
    ids = [int(f["marker_id"]) for f in wire.frames[4:]]
    assert len(ids) == 10 and 100 not in ids
    assert wire.sensors.latest_marker is not None and wire.sensors.latest_marker.marker_id == ids[-1]
    node.restore()
    wire.step(20)
    assert wire.sensors.latest_marker is not None and wire.sensors.latest_marker.marker_id == 100


def test_a_silenced_reader_sends_nothing_and_goes_stale_onboard(wires: list[Wire]) -> None:
    node = MarkerReaderNode(Pose(1.5, 1.0, 0.0), QUIET, LINE, np.random.default_rng(1))
    wire = _wire(wires, node)
    wire.step(40)
    node.silenced = True
    wire.step(200)
    assert len(wire.frames) == 2 and node.counter == 2
    assert not wire.sensors.marker.fresh(wire.now_us)
    node.silenced = False
    wire.step(20)
    assert wire.frames[-1]["counter"] == 2 and wire.sensors.marker.lost == 0


def test_a_read_radius_the_frame_cannot_carry_is_refused() -> None:
    with pytest.raises(ValueError, match=r"offsets up to 0\.1023 m"):
        MarkerReaderNode(Pose(), MarkerReaderSpec(read_radius_m=0.2), LINE, np.random.default_rng(1))
    with pytest.raises(ValueError, match="16-bit marker id"):
        MarkerReaderNode(Pose(), QUIET, LINE, np.random.default_rng(1)).misread(0x10000)


# -- driven through the plant ------------------------------------------------------------------------
def _plant_layout() -> Layout:
    nodes = {m.node_id: GraphNode(m.node_id, m.x_m, m.y_m, m.yaw_rad, m.node_id) for m in LINE}
    edges = tuple(GraphEdge(f"{a.node_id}-{b.node_id}", a.node_id, b.node_id, 1.0) for a, b in itertools.pairwise(LINE))
    return Layout(name="marker line", map_id="test", floor_size_m=(8.0, 3.0), wall_thickness_m=0.2, wall_height_m=1.0,
                  shelves=(), nodes=nodes, edges=edges, source="test_marker_reader_node.py", markers=LINE)


@pytest.fixture(scope="module")
def spec() -> VehicleSpec:
    return load_vehicle()


def test_driving_along_the_nodes_reads_each_node_s_code_and_nothing_between(wires: list[Wire],
                                                                           spec: VehicleSpec) -> None:
    plant = Plant(_plant_layout(), 0.002)
    try:
        body = plant.add_agv("agv1", spec, 0.7, 1.0, 0.0)
        node = MarkerReaderNode(body, spec.marker_reader, plant.layout.markers, np.random.default_rng(4))
        wire = _wire(wires, node)
        truth: list[tuple[float, float]] = []  # where the camera was at each sample
        target_rad_s = 0.4 / spec.wheels.radius_m  # about 0.4 m/s: under 1 cm per sample
        for port in body.wheels:
            port.brake_engaged = False
        while body.x_m < 4.7 and wire.now_us < 20_000_000:
            for port in body.wheels:  # a plain proportional wheel-speed loop, whatever the losses
                port.motor_torque_nm = min(max(5.0 * (target_rad_s - port.speed_rad_s), -3.0), 3.0)
            sent = len(wire.frames)
            wire.step(1)
            if len(wire.frames) > sent:
                truth.append((body.x_m, body.y_m))
            if wire.now_us % 2000 == 0:
                plant.step()
        assert body.x_m >= 4.7 and abs(body.y_m - 1.0) < 1e-3
        assert len(truth) == len(wire.frames)
        reads: dict[int, int] = {}
        r = spec.marker_reader
        for (x, y), frame in zip(truth, wire.frames, strict=True):
            near = [m for m in LINE if math.hypot(m.x_m - x, m.y_m - y) <= r.read_radius_m]
            if not near:
                assert frame["code_valid"] == 0
                continue
            (marker,) = near
            assert frame["code_valid"] == 1 and frame["marker_id"] == marker.marker_id
            assert abs(frame["offset_x"] - (marker.x_m - x)) < 4 * r.offset_noise_m + 0.0002
            assert abs(frame["offset_y"] - (marker.y_m - y)) < 4 * r.offset_noise_m + 0.0002
            reads[marker.marker_id] = reads.get(marker.marker_id, 0) + 1
        assert set(reads) == {m.marker_id for m in LINE}
        assert min(reads.values()) >= 5
        assert node.reads == sum(reads.values())
    finally:
        plant.close()
