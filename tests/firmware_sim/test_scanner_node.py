"""The safety laser scanner against the physics: ranges to the walls of a known room and to another
AGV, noise, the frames of a scan decoded onboard, and the faults a bench injects (blinded, stuck)."""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Iterator

import can
import numpy as np
import pytest

from firmware_sim.device_bus import DeviceBus
from firmware_sim.plant import AgvBody, Plant
from firmware_sim.scanner_node import ScannerNode, chassis_exit_distances_m
from interfaces.can import layout
from interfaces.layout import GraphEdge, GraphNode, Layout
from interfaces.vehicle import ScannerSpec, VehicleSpec, load_vehicle
from onboard.sensor_frames import SensorFrames

FLOOR_M = (20.0, 6.0)  # long enough that beams along it find nothing within 10 m
_channels = itertools.count()


def _layout() -> Layout:
    nodes = {"a": GraphNode("a", 1.0, 1.0, 0.0, "a"), "b": GraphNode("b", 2.0, 1.0, 0.0, "b")}
    return Layout(name="scanner room", map_id="test", floor_size_m=FLOOR_M, wall_thickness_m=0.2, wall_height_m=1.0,
                  shelves=(), nodes=nodes, edges=(GraphEdge("a-b", "a", "b", 1.0),), source="test_scanner_node.py")


@pytest.fixture(scope="module")
def spec() -> VehicleSpec:
    return load_vehicle()


@pytest.fixture
def plant() -> Iterator[Plant]:
    p = Plant(_layout(), 0.002)
    yield p
    p.close()


def room_distance_m(x_m: float, y_m: float, heading_rad: float) -> float:
    """From a point inside the floor rectangle, the distance along a heading to the walls' inner faces."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    w, h = FLOOR_M
    tx = (w - x_m) / c if c > 1e-12 else (-x_m / c if c < -1e-12 else math.inf)
    ty = (h - y_m) / s if s > 1e-12 else (-y_m / s if s < -1e-12 else math.inf)
    return min(tx, ty)


def expected_ranges(body: AgvBody, scanner: ScannerSpec) -> list[float | None]:
    x, y, yaw = body.pose()
    ox = x + math.cos(yaw) * scanner.mount_x_m - math.sin(yaw) * scanner.mount_y_m
    oy = y + math.sin(yaw) * scanner.mount_x_m + math.cos(yaw) * scanner.mount_y_m
    out: list[float | None] = []
    for a in scanner.beam_angles_rad():
        d = room_distance_m(ox, oy, yaw + a)
        out.append(d if d <= scanner.range_max_m else None)
    return out


def _quiet(spec: VehicleSpec, **changes: float) -> ScannerSpec:
    return dataclasses.replace(spec.scanner, range_noise_m=0.0, **changes)


# -- geometry ----------------------------------------------------------------------------------------
def test_beams_start_where_they_leave_the_chassis(spec: VehicleSpec) -> None:
    s = spec.scanner
    exit_m = chassis_exit_distances_m(s, 0.4, 0.3)
    for a, t in zip(s.beam_angles_rad(), exit_m, strict=True):
        assert t == pytest.approx(min(0.4 / abs(math.cos(a)), 0.3 / max(abs(math.sin(a)), 1e-300)))
        assert t <= 0.5 + 1e-12  # never beyond the corner
    forward = chassis_exit_distances_m(dataclasses.replace(s, beam_count=1, mount_x_m=0.1), 0.4, 0.3)
    assert forward.tolist() == pytest.approx([0.3])  # straight ahead from 0.1 m forward of centre
    outside = chassis_exit_distances_m(dataclasses.replace(s, mount_x_m=0.5), 0.4, 0.3)
    assert outside.tolist() == [0.0] * s.beam_count  # a scanner on a bracket outside the box


@pytest.mark.parametrize(("x_m", "y_m", "yaw_rad"), [(5.0, 3.0, 0.0), (5.0, 3.0, 0.3), (12.0, 1.5, -2.0),
                                                     (3.0, 4.2, math.pi / 2)])
def test_noise_free_ranges_equal_the_analytic_wall_distance(plant: Plant, spec: VehicleSpec, x_m: float, y_m: float,
                                                            yaw_rad: float) -> None:
    body = plant.add_agv("agv1", spec, x_m, y_m, yaw_rad)
    scanner = ScannerNode(body, _quiet(spec), np.random.default_rng(1))
    measured = scanner.measure()
    expected = expected_ranges(body, spec.scanner)
    assert len(measured) == spec.scanner.beam_count == 24
    for got, want in zip(measured, expected, strict=True):
        if want is None:
            assert got is None  # nothing within 10 m: no return
        else:
            assert got is not None and abs(got - want) < 0.001  # perpendicular and oblique beams: d / cos
    assert any(r is None for r in measured) == any(r is None for r in expected)


def test_a_beam_perpendicular_to_a_wall_and_one_with_nothing_in_range(plant: Plant, spec: VehicleSpec) -> None:
    one_beam = _quiet(spec, beam_count=1)  # a single beam straight ahead
    body = plant.add_agv("agv1", spec, 2.5, 3.0, math.pi)  # facing the west wall 2.5 m away
    assert ScannerNode(body, one_beam, np.random.default_rng(1)).measure() == pytest.approx((2.5,), abs=0.001)
    far = plant.add_agv("agv2", spec, 8.0, 1.0, 0.0)  # facing east: the wall is 12 m away
    assert ScannerNode(far, one_beam, np.random.default_rng(1)).measure() == (None,)


def test_mount_offset_moves_the_origin(plant: Plant, spec: VehicleSpec) -> None:
    mounted = _quiet(spec, mount_x_m=0.3, mount_y_m=-0.1)
    body = plant.add_agv("agv1", spec, 6.0, 2.0, 0.7)
    measured = ScannerNode(body, mounted, np.random.default_rng(1)).measure()
    for got, want in zip(measured, expected_ranges(body, mounted), strict=True):
        assert (got is None and want is None) or (got is not None and want is not None and abs(got - want) < 0.001)


def test_the_scanner_sees_another_agv_but_not_its_own_chassis(plant: Plant, spec: VehicleSpec) -> None:
    one_beam = _quiet(spec, beam_count=1)
    body = plant.add_agv("agv1", spec, 4.0, 3.0, 0.0)
    plant.add_agv("agv2", spec, 6.0, 3.0, 0.0)  # its rear face at 5.6 m, 1.6 m from the scanner origin
    assert ScannerNode(body, one_beam, np.random.default_rng(1)).measure() == pytest.approx((1.6,), abs=0.001)
    cast: list[list[list[float]]] = []
    original = plant.cast_rays

    def spy(starts_m: list[list[float]], ends_m: list[list[float]]) -> list[tuple[int, float]]:
        cast.append(starts_m)
        return original(starts_m, ends_m)

    plant.cast_rays = spy  # type: ignore[method-assign]
    measured = ScannerNode(body, _quiet(spec), np.random.default_rng(1)).measure()
    c = spec.chassis
    for x, y, z in cast[0]:  # every ray starts just outside the own chassis, at the mount height
        outside_m = max(abs(x - 4.0) - c.length_m / 2, abs(y - 3.0) - c.width_m / 2)
        assert 0.0 < outside_m <= 0.001 + 1e-9  # 1 mm along the beam
        assert z == spec.scanner.mount_height_m
    assert all(r is None or r > 0.3 for r in measured)


def test_noise_is_gaussian_with_the_configured_sigma(plant: Plant, spec: VehicleSpec) -> None:
    sigma = 0.02
    body = plant.add_agv("agv1", spec, 5.0, 3.0, 0.3)
    scanner = ScannerNode(body, spec.scanner, np.random.default_rng(2026), range_noise_m=sigma)
    expected = expected_ranges(body, spec.scanner)
    hit = [i for i, e in enumerate(expected) if e is not None]
    scans = np.array([[scanner.measure()[i] for i in hit] for _ in range(400)], dtype=float)
    errors = scans - np.array([expected[i] for i in hit])
    assert np.all(np.abs(errors[0]) < 4 * sigma)  # one scan: every beam within 4 sigma
    assert np.all(np.abs(errors) < 5 * sigma)  # 400 x 22 draws
    assert np.abs(errors.mean(axis=0)).max() < 4 * sigma / math.sqrt(400)
    assert errors.std(ddof=1) == pytest.approx(sigma, rel=0.05)


def test_the_scenario_overrides_the_noise_and_a_seed_repeats_the_ranges(plant: Plant, spec: VehicleSpec) -> None:
    body = plant.add_agv("agv1", spec, 5.0, 3.0, 0.0)
    assert ScannerNode(body, spec.scanner, np.random.default_rng(1)).range_noise_m == spec.scanner.range_noise_m

    def scans(seed: int) -> list[tuple[float | None, ...]]:
        node = ScannerNode(body, spec.scanner, np.random.default_rng(seed), range_noise_m=0.05)
        return [node.measure() for _ in range(5)]

    assert scans(7) == scans(7)
    assert scans(7) != scans(8)


def test_configurations_the_frame_cannot_carry_are_refused(plant: Plant, spec: VehicleSpec) -> None:
    body = plant.add_agv("agv1", spec, 5.0, 3.0, 0.0)
    with pytest.raises(ValueError, match="at most 60 beams"):
        ScannerNode(body, dataclasses.replace(spec.scanner, beam_count=61), np.random.default_rng(1))
    with pytest.raises(ValueError, match=r"ranges up to 16\.382 m"):
        ScannerNode(body, dataclasses.replace(spec.scanner, range_max_m=20.0), np.random.default_rng(1))


# -- frames on a bus, decoded onboard ------------------------------------------------------------------
class Wire:
    """The scanner on a firmware bus, the onboard decoder on the other end of a python-can virtual bus."""

    def __init__(self, node: ScannerNode) -> None:
        channel = f"scanner-test-{next(_channels)}"
        self.onboard = can.Bus(interface="virtual", channel=channel)
        self.device = DeviceBus(can.Bus(interface="virtual", channel=channel))
        self.device.add(node)
        self.sensors = SensorFrames()
        self.now_us = 0
        self.frames: list[tuple[int, int, bytes]] = []  # (time, id, data)

    def run(self, ms: int, deliver: Callable[[int, bytes], bool] = lambda _i, _d: True) -> None:
        for _ in range(ms):
            self.now_us += 1000
            self.device.step(self.now_us)
            while (m := self.onboard.recv(0.0)) is not None:
                data = bytes(m.data)
                self.frames.append((self.now_us, m.arbitration_id, data))
                if deliver(len(self.frames) - 1, data):
                    assert self.sensors.handle(m.arbitration_id, data, self.now_us)

    def close(self) -> None:
        self.onboard.shutdown()
        self.device.close()


@pytest.fixture
def wire_for(plant: Plant, spec: VehicleSpec) -> Iterator[Callable[[ScannerNode], Wire]]:
    wires: list[Wire] = []

    def make(node: ScannerNode) -> Wire:
        wires.append(Wire(node))
        return wires[-1]

    yield make
    for w in wires:
        w.close()


def _scanner(plant: Plant, spec: VehicleSpec, noise_m: float = 0.02) -> ScannerNode:
    body = plant.add_agv("agv1", spec, 5.0, 3.0, 0.3)
    return ScannerNode(body, spec.scanner, np.random.default_rng(11), range_noise_m=noise_m)


def test_one_scan_is_a_header_and_six_range_frames_every_100_ms(plant: Plant, spec: VehicleSpec,
                                                               wire_for: Callable[[ScannerNode], Wire]) -> None:
    node = _scanner(plant, spec)
    wire = wire_for(node)
    wire.run(19)
    assert wire.frames == []  # boot delay 20 ms
    wire.run(1000 - 19)
    message = layout.sensor_database().get_message_by_name(layout.SCANNER_FRAME)
    assert {i for _, i, _ in wire.frames} == {0x0A0}
    assert len(wire.frames) == 10 * 7
    times = sorted({t for t, _, _ in wire.frames})
    assert times == list(range(20_000, 1_000_000, 100_000))
    decoded = [message.decode(d, scaling=False) for _, _, d in wire.frames]
    for n, scan in enumerate(decoded[i:i + 7] for i in range(0, len(decoded), 7)):
        assert [f["frame_index"] for f in scan] == list(range(7))
        assert {f["scan_tag"] for f in scan} == {n & 0x0F}
        assert (scan[0]["scan_number"], scan[0]["beam_count"], scan[0]["status"]) == (n, 24, 0)
    assert node.scans_sent == wire.sensors.scanner.received == 10


def test_the_onboard_scan_equals_the_firmware_ranges_to_the_dbc_resolution(
        plant: Plant, spec: VehicleSpec, wire_for: Callable[[ScannerNode], Wire]) -> None:
    node = _scanner(plant, spec)
    wire = wire_for(node)
    for _ in range(5):
        wire.run(100)
        scan = wire.sensors.scanner.latest_scan
        assert scan is not None and scan.usable and scan.status == 0
        assert scan.scan_number == node.scan_number - 1
        assert len(scan.ranges_m) == len(node.last_ranges_m) == 24
        for got, sent in zip(scan.ranges_m, node.last_ranges_m, strict=True):
            assert (got is None) == (sent is None)
            if got is not None and sent is not None:
                assert abs(got - sent) <= 0.0005 + 1e-9
        assert scan.ranges_m.count(None) == 2  # the two beams along the hall
    ch = wire.sensors.scanner
    assert (ch.received, ch.incomplete, ch.lost, ch.stale, ch.frozen, ch.malformed) == (5, 0, 0, 0, 0, 0)
    assert ch.fresh(wire.now_us) and ch.last_us == 420_000


def test_a_blinded_scanner_reports_contamination_and_a_fault(plant: Plant, spec: VehicleSpec,
                                                              wire_for: Callable[[ScannerNode], Wire]) -> None:
    node = _scanner(plant, spec)
    wire = wire_for(node)
    wire.run(100)
    assert wire.sensors.scanner.latest_scan is not None and wire.sensors.scanner.latest_scan.usable
    node.blind()
    wire.run(200)
    scan = wire.sensors.scanner.latest_scan
    assert scan is not None
    assert scan.contaminated and scan.fault and not scan.usable
    assert scan.ranges_m == (0.0,) * 24  # an echo at the window on every beam: fail-safe for a naive reader
    assert wire.sensors.scanner.frozen == 0  # a blinded scan is not taken for a frozen one
    node.restore()
    wire.run(100)
    scan = wire.sensors.scanner.latest_scan
    assert scan is not None and scan.usable and None in scan.ranges_m
    assert wire.sensors.scanner.lost == 0


def test_a_stuck_scanner_repeats_its_scan_and_goes_stale_onboard(plant: Plant, spec: VehicleSpec,
                                                                 wire_for: Callable[[ScannerNode], Wire]) -> None:
    node = _scanner(plant, spec)
    wire = wire_for(node)
    wire.run(100)
    before = wire.sensors.scanner.latest_scan
    assert before is not None
    node.stick()
    wire.run(500)
    ch = wire.sensors.scanner
    assert ch.latest_scan == before  # nothing new got through
    assert ch.stale == 5 and ch.received == 1 and ch.incomplete == 0
    assert len(wire.frames) == 6 * 7 and len({d for _, _, d in wire.frames}) == 7  # the same 7 frames again
    assert not ch.fresh(wire.now_us)
    node.restore()
    wire.run(100)
    assert ch.latest_scan is not None and ch.latest_scan.scan_number == before.scan_number + 1
    assert ch.fresh(wire.now_us) and ch.lost == 0


def test_a_stuck_pipeline_with_a_running_counter_is_counted_as_frozen(
        plant: Plant, spec: VehicleSpec, wire_for: Callable[[ScannerNode], Wire]) -> None:
    node = _scanner(plant, spec)
    wire = wire_for(node)
    wire.run(200)
    assert wire.sensors.scanner.frozen == 0  # two noisy scans differ
    node.stick(freeze_counter=False)
    wire.run(300)
    ch = wire.sensors.scanner
    assert (ch.received, ch.frozen, ch.stale, ch.lost) == (5, 3, 0, 0)
    assert ch.fresh(wire.now_us)  # the counter alone cannot tell: the data check does


def test_lost_frames_make_incomplete_scans_that_are_never_used(plant: Plant, spec: VehicleSpec,
                                                               wire_for: Callable[[ScannerNode], Wire]) -> None:
    node = _scanner(plant, spec)
    wire = wire_for(node)
    # scan 1 loses its range frame 3, scan 2 its header, scan 3 its last frame; scans 0 and 4 are whole
    dropped = {7 + 3, 14 + 0, 21 + 6}
    wire.run(500, deliver=lambda i, _d: i not in dropped)
    ch = wire.sensors.scanner
    assert ch.latest_scan is not None and ch.latest_scan.scan_number == 4
    assert (ch.received, ch.incomplete, ch.lost, ch.malformed) == (2, 3, 3, 0)


def test_a_silenced_scanner_sends_nothing_and_resumes_with_the_next_number(
        plant: Plant, spec: VehicleSpec, wire_for: Callable[[ScannerNode], Wire]) -> None:
    node = _scanner(plant, spec)
    wire = wire_for(node)
    wire.run(100)
    node.silenced = True
    wire.run(300)
    assert len(wire.frames) == 7 and node.scan_number == 1
    ch = wire.sensors.scanner
    assert not ch.fresh(wire.now_us)
    node.silenced = False
    wire.run(100)
    assert ch.latest_scan is not None and ch.latest_scan.scan_number == 1 and ch.lost == 0
