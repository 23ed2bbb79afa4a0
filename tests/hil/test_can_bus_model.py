"""The timed CAN bus model: bits of a frame on the wire (CRC-15, stuffing), arbitration, queueing,
bus load, latency, and injected loss and error frames. Pure: no python-can."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hil.can_bus_model import (
    ERROR_FRAME_BITS,
    CanBusTiming,
    arbitration_key,
    crc15,
    error_frame_bits,
    frame_bits,
    stuff_bit_count,
    worst_case_frame_bits,
)

MBIT = 1_000_000  # at 1 Mbit/s one bit is 1 us


# -- a reference straight from ISO 11898-1, one bit at a time ----------------------------------------

def _bits(value: int, width: int) -> list[int]:
    return [(value >> i) & 1 for i in range(width - 1, -1, -1)]


def _reference_crc(bits: list[int]) -> int:
    reg = 0
    for nxt in bits:
        crc_nxt = nxt ^ (reg >> 14)
        reg = (reg << 1) & 0x7FFF
        if crc_nxt:
            reg ^= 0x4599
    return reg


def _reference_frame_bits(arbitration_id: int, data: bytes, extended: bool, remote: bool, dlc: int) -> int:
    rtr = int(remote)
    if extended:
        head = [0, *_bits(arbitration_id >> 18, 11), 1, 1, *_bits(arbitration_id & 0x3FFFF, 18), rtr, 0, 0]
    else:
        head = [0, *_bits(arbitration_id, 11), rtr, 0, 0]
    head += _bits(dlc, 4)
    for byte in data:
        head += _bits(byte, 8)
    stream = head + _bits(_reference_crc(head), 15)
    stuffed: list[int] = []
    run_bit, run = -1, 0
    for bit in stream:
        stuffed.append(bit)
        run = run + 1 if bit == run_bit else 1
        run_bit = bit
        if run == 5:
            stuffed.append(1 - bit)  # the stuff bit starts the next run
            run_bit, run = 1 - bit, 1
    return len(stuffed) + 1 + 1 + 1 + 7 + 3  # CRC delimiter, ACK slot, ACK delimiter, EOF, intermission


def _random_frames(rng: np.random.Generator, n: int) -> list[tuple[int, bytes, bool, bool, int]]:
    frames = []
    for _ in range(n):
        extended = bool(rng.integers(2))
        remote = rng.random() < 0.1
        arbitration_id = int(rng.integers(0x2000_0000 if extended else 0x800))
        size = int(rng.integers(9))
        # Runs of equal bits are where stuffing happens: mix random bytes with 0x00/0xFF and 0x0F/0xF0.
        pool = rng.choice([0x00, 0xFF, 0x0F, 0xF0, 0x78, 0x83, *rng.integers(256, size=4)], size=size)
        data = b"" if remote else bytes(int(b) for b in pool)
        frames.append((arbitration_id, data, extended, remote, size if remote else len(data)))
    return frames


# -- bits of one frame ------------------------------------------------------------------------------------

def test_crc15_known_vectors() -> None:
    assert crc15(0, 34) == 0  # an all-zero sequence leaves the register at zero
    assert crc15(0b1, 1) == 0x4599  # one 1 bit: CRCNXT = 1, the zero register shifted, XOR the polynomial
    # then a 0 bit: CRCNXT = 0 XOR bit 14 of 0x4599 (set) = 1: (0x4599 << 1) & 0x7FFF = 0x0B32, XOR 0x4599
    assert crc15(0b10, 2) == 0x4EAB
    # The CRC catalogue's check value of CRC-15/CAN (poly 0x4599, init 0, no reflection): "123456789"
    assert crc15(int.from_bytes(b"123456789", "big"), 72) == 0x059E
    assert crc15(0x080 << 7, 19) == _reference_crc(_bits(0x080 << 7, 19))


def test_an_all_dominant_frame_has_53_bits() -> None:
    # id 0, DLC 0: SOF + 11 id + RTR + IDE + r0 + 4 DLC = 19 zeros, and their CRC is 0: 34 zeros.
    # A stuff bit after every 5 equal bits: 6 (34 // 5), each a 1 followed by zeros again -> 40 bits,
    # then CRC delimiter, ACK slot, ACK delimiter, 7 EOF, 3 intermission = 13 -> 53.
    assert stuff_bit_count(0, 34) == 6
    assert frame_bits(0x000, b"") == 53


def test_hand_counted_sync_and_heartbeat_frames() -> None:
    # SYNC 0x080, DLC 0: SOF..DLC = 0 00100000000 000 0000 -> "0001" + 15 zeros; CRC = 001110000000101
    # (0x1C05). The 34 bits: 000 1 | 17 zeros (15 + the CRC's leading 00) | 111 | 7 zeros | 1 0 1.
    # 17 zeros: a stuff bit after the 5th, 10th and 15th (each restarts the count); 7 zeros: one more.
    # 34 + 4 + 13 = 51.
    assert crc15(0x080 << 7, 19) == 0b001110000000101
    assert frame_bits(0x080, b"") == 51
    # Heartbeat 0x701 [0x05]: SOF..data = 0 11100000001 000 0001 00000101, CRC = 100110100001110.
    # Runs: 0 | 111 | 0x7 | 1 | 0x6 | 1 | 0x5 | 1 | 0 | 11 | 00 | 11 | 0 | 1 | 0000 | 111 | 0 (42 bits).
    # One stuff bit each in the runs of 7, 6 and 5 zeros; the last lands at its run's end and starts a
    # run of ones that the next single 1 only brings to 2. 42 + 3 + 13 = 58.
    assert crc15((0x701 << 7 | 1) << 8 | 0x05, 27) == 0b100110100001110
    assert frame_bits(0x701, b"\x05") == 58


def test_worst_case_bounds() -> None:
    assert worst_case_frame_bits(8) == 135  # 47 + 64 + 24
    assert worst_case_frame_bits(0) == 55  # 47 + 8
    assert worst_case_frame_bits(8, is_extended_id=True) == 160  # 67 + 64 + 29
    assert error_frame_bits() == ERROR_FRAME_BITS == 23  # 6 flag + 6 echo + 8 delimiter + 3 intermission


def test_frame_bits_match_the_bitwise_reference_and_stay_within_the_bounds() -> None:
    rng = np.random.default_rng(20260101)
    for arbitration_id, data, extended, remote, dlc in _random_frames(rng, 3000):
        bits = frame_bits(arbitration_id, data, extended, remote, dlc)
        assert bits == _reference_frame_bits(arbitration_id, data, extended, remote, dlc)
        n = 0 if remote else len(data)
        assert (67 if extended else 47) + 8 * n <= bits <= worst_case_frame_bits(n, extended)


def test_frame_bits_of_a_remote_frame_and_bad_frames() -> None:
    assert frame_bits(0x601, is_remote=True, dlc=8) == _reference_frame_bits(0x601, b"", False, True, 8)
    assert frame_bits(0x181, bytearray(b"\x01\x02")) == frame_bits(0x181, b"\x01\x02")
    with pytest.raises(ValueError, match="11 bits"):
        frame_bits(0x800)
    with pytest.raises(ValueError, match="29 bits"):
        frame_bits(0x2000_0000, is_extended_id=True)
    with pytest.raises(ValueError, match="8 data bytes"):
        frame_bits(0x100, bytes(9))
    with pytest.raises(ValueError, match="remote"):
        frame_bits(0x100, b"\x01", is_remote=True)
    with pytest.raises(ValueError, match="DLC"):
        frame_bits(0x100, is_remote=True, dlc=16)


def test_arbitration_key_orders_as_the_wire_does() -> None:
    assert arbitration_key(0x100) < arbitration_key(0x101)
    assert arbitration_key(0x100) < arbitration_key(0x100, is_remote=True)  # data beats remote
    base = 0x100 << 18  # an extended id with the same 11 base bits
    assert arbitration_key(0x100, is_remote=True) < arbitration_key(base, is_extended_id=True)  # IDE decides
    assert arbitration_key(base, is_extended_id=True) < arbitration_key(0x101)  # the base id comes first
    assert arbitration_key(base + 1, True) < arbitration_key(base + 2, True)
    assert arbitration_key(base, True) < arbitration_key(base, True, is_remote=True)


# -- the bus in time ----------------------------------------------------------------------------------

class Recorder:
    def __init__(self) -> None:
        self.got: list[tuple[str, int]] = []  # (payload, arrival ns)

    def __call__(self, payload: str, arrival_ns: int) -> None:
        self.got.append((payload, arrival_ns))

    @property
    def names(self) -> list[str]:
        return [p for p, _ in self.got]


def _bus(bitrate_bit_s: int = MBIT, **kwargs: object) -> tuple[CanBusTiming[str], Recorder]:
    rec = Recorder()
    return CanBusTiming(bitrate_bit_s, rec, **kwargs), rec  # type: ignore[arg-type]


def test_bitrate_is_checked() -> None:
    for bad in (0, -500_000, 2_000_000):
        with pytest.raises(ValueError, match="bit/s"):
            CanBusTiming(bad)
    with pytest.raises(TypeError):
        CanBusTiming(500_000.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="tx_order"):
        CanBusTiming(MBIT, tx_order="lifo")  # type: ignore[arg-type]
    assert CanBusTiming(500_000).duration_ns(10) == 20_000
    assert CanBusTiming(300_000).duration_ns(7) == 23_334  # 1e9 / 300k is no whole number: rounded up once


def test_a_lone_frame_arrives_after_its_bit_time_and_not_before() -> None:
    bus, rec = _bus()
    bits = frame_bits(0x181, bytes(8))
    bus.enqueue(100, 0x181, bytes(8), "tpdo")
    bus.advance(100 + bits - 1)
    assert rec.got == []
    assert bus.frames_pending == 1
    bus.advance(100 + bits)  # arrival <= now: delivered
    assert rec.got == [("tpdo", (100 + bits) * 1000)]
    assert list(bus.latencies_us(0x181)) == [bits]
    assert bus.frames_pending == 0


def test_the_lower_identifier_goes_first() -> None:
    bus, rec = _bus()
    high, low = frame_bits(0x700, b"\x05"), frame_bits(0x080)
    bus.enqueue(0, 0x700, b"\x05", "heartbeat", sender="drive")
    bus.enqueue(0, 0x080, b"", "sync", sender="master")  # later in the same microsecond: still competes
    bus.advance(1000)
    assert rec.got == [("sync", low * 1000), ("heartbeat", (low + high) * 1000)]


def test_one_senders_queue_is_ordered_by_id_or_fifo() -> None:
    frames = [(0x204, "rpdo4"), (0x201, "rpdo1"), (0x080, "sync")]
    bus, rec = _bus()
    for cob_id, name in frames:
        bus.enqueue(0, cob_id, b"\x00\x00\x00\x00" if cob_id != 0x080 else b"", name, sender="master")
    bus.advance(1000)
    assert rec.names == ["sync", "rpdo1", "rpdo4"]

    bus, rec = _bus(tx_order="fifo")
    for cob_id, name in frames:
        bus.enqueue(0, cob_id, b"\x00\x00\x00\x00" if cob_id != 0x080 else b"", name, sender="master")
    bus.enqueue(0, 0x100, b"", "imu", sender="imu")  # another controller's head competes with the FIFO's head
    bus.advance(1000)
    assert rec.names == ["imu", "rpdo4", "rpdo1", "sync"]

    bus, rec = _bus()
    bus.set_tx_order("master", "fifo")
    for cob_id, name in frames:
        bus.enqueue(0, cob_id, b"", name, sender="master")
    bus.enqueue(0, 0x202, b"", "other", sender="drive")  # priority order for everyone else
    bus.advance(1000)
    assert rec.names == ["other", "rpdo4", "rpdo1", "sync"]
    bus.enqueue(2000, 0x300, b"", "x", sender="master")
    with pytest.raises(RuntimeError):
        bus.set_tx_order("master", "priority")


def test_transmission_is_not_preempted_but_the_waiting_frames_arbitrate() -> None:
    bus, rec = _bus()
    long_bits = frame_bits(0x700, bytes(8))
    bus.enqueue(0, 0x700, bytes(8), "low", sender="a")
    bus.advance(5)  # 0x700 started at 0
    bus.enqueue(5, 0x600, b"", "middle", sender="b")
    bus.enqueue(10, 0x100, b"", "high", sender="c")  # queued after "middle", but wins the next arbitration
    bus.advance(10_000)
    assert rec.names == ["low", "high", "middle"]
    high_arrival = (long_bits + frame_bits(0x100)) * 1000
    assert rec.got[1][1] == high_arrival
    assert rec.got[2][1] == high_arrival + frame_bits(0x600) * 1000
    assert bus.max_queue_depth == 2  # "middle" and "high" waited; the frame on the wire does not count
    assert list(bus.latencies_us(0x100)) == [long_bits + frame_bits(0x100) - 10]


def test_an_idle_bus_starts_at_the_enqueue_time_and_advance_is_lazy() -> None:
    bus, rec = _bus(500_000)
    bits = frame_bits(0x181, b"\x01")
    bus.enqueue(1_000, 0x181, b"\x01", "a")
    assert bus.next_due_ns == 1_000 * 1000 + 1  # only a later instant can settle the start at 1000 us
    bus.advance(1_000)
    bus.enqueue(1_000, 0x080, b"", "sync")  # still at 1000 us: it wins
    bus.advance(1_000_000)
    assert rec.names == ["sync", "a"]
    assert rec.got[1][1] == 1_000_000 + (frame_bits(0x080) + bits) * 2_000
    with pytest.raises(ValueError, match="backwards"):
        bus.advance(999_999)


def test_load_of_a_known_schedule_equals_the_analytic_bit_count() -> None:
    # 100 Hz 8-byte frame + 1 kHz 2-byte frame for 1 s at 500 kbit/s, the payloads changing.
    bus, rec = _bus(500_000)
    expected_bits = 0
    for t_us in range(0, 1_000_000, 1_000):
        if t_us % 10_000 == 0:
            data8 = (t_us // 10_000).to_bytes(8, "little")
            bus.enqueue(t_us, 0x181, data8, "pdo", sender="drive")
            expected_bits += frame_bits(0x181, data8)
        data2 = (t_us // 1000 % 65536).to_bytes(2, "big")
        bus.enqueue(t_us, 0x100, data2, "imu", sender="imu")
        expected_bits += frame_bits(0x100, data2)
    analytic_percent = 100.0 * expected_bits / 500_000
    assert bus.load_percent(1_000_000) == pytest.approx(analytic_percent, rel=0.01)
    # between the unstuffed frames (47 + 8 n bits) and the worst case of stuffing
    unstuffed = 100 * (47 + 64) + 1000 * (47 + 16)
    worst = 100 * worst_case_frame_bits(8) + 1000 * worst_case_frame_bits(2)
    assert 100.0 * unstuffed / 500_000 < analytic_percent < 100.0 * worst / 500_000
    windows = bus.window_loads_percent(1_000_000)
    assert len(windows) == 10
    assert sum(windows) / 10 == pytest.approx(analytic_percent, rel=0.01)
    bus.advance(2_000_000)  # everything has ended: the busy time is exactly the bits
    assert bus.busy_ns == expected_bits * 2_000
    assert len(rec.got) == 1100 and bus.frames_transmitted == 1100
    report = bus.report(2_000_000)
    assert report["peak_load_percent"] == pytest.approx(max(windows), abs=1e-3)
    assert report["per_id"]["0x100"]["count"] == 1000


def test_window_loads_split_a_frame_across_the_boundary() -> None:
    bus, _ = _bus(load_window_us=100)
    bus.enqueue(90, 0x181, bytes(8), "a")  # 126 bits at 1 Mbit/s: 10 us in window 0, 100 in 1, 16 in 2
    assert frame_bits(0x181, bytes(8)) == 126
    assert bus.load_percent(200) == pytest.approx(100.0 * 110 / 200)  # only what lies before now
    assert bus.window_loads_percent(300) == [10.0, 100.0, 16.0]


def test_loss_is_deterministic_with_a_seed_and_the_lost_frame_still_holds_the_bus() -> None:
    def run(seed: int) -> tuple[list[str], int, int]:
        bus, rec = _bus()
        bus.set_loss_rate(0.2, np.random.default_rng(seed))
        for i in range(500):
            bus.enqueue(i * 200, 0x181, i.to_bytes(2, "big"), f"f{i}")
        bus.advance(200_000)
        return rec.names, bus.frames_lost, bus.busy_ns

    names, lost, busy = run(7)
    assert run(7) == (names, lost, busy)
    assert run(8)[0] != names
    assert 60 < lost < 140 and len(names) == 500 - lost
    clean, _ = _bus()
    for i in range(500):
        clean.enqueue(i * 200, 0x181, i.to_bytes(2, "big"), f"f{i}")
    clean.advance(200_000)
    assert clean.busy_ns == busy  # a lost frame occupies the bus all the same


def test_loss_bursts_by_count_id_and_window() -> None:
    bus, rec = _bus()
    bus.lose_next(2, arbitration_id=0x181)
    bus.lose_between(1_000, 2_000)
    for i in range(6):
        bus.enqueue(i * 500, 0x181 if i % 2 == 0 else 0x182, b"", f"f{i}")
    bus.advance(10_000)
    # f0 (0x181) and f2 (0x181) by count; f3 at 1500 us in the window; f4 (0x181) no more counts left
    assert rec.names == ["f1", "f4", "f5"]
    assert bus.frames_lost == 3
    with pytest.raises(ValueError):
        bus.lose_next(0)
    with pytest.raises(ValueError):
        bus.lose_between(5, 5)
    with pytest.raises(ValueError):
        bus.set_error_rate(1.5, np.random.default_rng(0))


def test_an_error_frame_destroys_the_attempt_and_the_frame_is_retransmitted() -> None:
    bus, rec = _bus()
    bits = frame_bits(0x201, b"\x0f\x00\x10\x00")
    bus.inject_error_frames(1)
    bus.enqueue(0, 0x201, b"\x0f\x00\x10\x00", "rpdo")
    bus.advance(10_000)
    # the attempt holds the bus up to its ACK delimiter (bits - 7 EOF - 3 intermission), the error
    # frame follows (23 bits), then the whole frame again
    failed = bits - 10 + ERROR_FRAME_BITS
    assert rec.got == [("rpdo", (failed + bits) * 1000)]
    assert (bus.error_frames, bus.retransmissions, bus.frames_transmitted) == (1, 1, 1)
    assert bus.busy_ns == (failed + bits) * 1000
    assert list(bus.latencies_us(0x201)) == [failed + bits]


def test_a_higher_priority_frame_queued_during_the_failed_attempt_goes_before_the_retry() -> None:
    bus, rec = _bus()
    bus.error_frames_between(0, 1)
    bus.enqueue(0, 0x300, bytes(8), "retry", sender="a")
    bus.advance(20)
    bus.enqueue(20, 0x100, b"", "urgent", sender="b")
    bus.inject_error_frames(1, arbitration_id=0x300)  # spent on first attempts only: the retry is not hit
    bus.advance(10_000)
    assert rec.names == ["urgent", "retry"]
    assert bus.error_frames == 1 and bus.retransmissions == 1
    report = bus.report(10_000)
    assert report["error_frames"] == 1 and report["retransmissions"] == 1


def test_the_next_n_frames_are_n_different_frames_each_destroyed_once() -> None:
    bus, rec = _bus()
    bus.inject_error_frames(2)
    for i in range(3):
        bus.enqueue(0, 0x181 + i, bytes(8), f"f{i}", sender=f"s{i}")
    bus.advance(10_000)
    assert rec.names == ["f0", "f1", "f2"]
    assert (bus.error_frames, bus.retransmissions, bus.frames_transmitted) == (2, 2, 3)


def test_random_errors_repeat_with_the_seed() -> None:
    def run() -> tuple[int, list[tuple[str, int]]]:
        bus, rec = _bus()
        bus.set_error_rate(0.1, np.random.default_rng(3))
        for i in range(200):
            bus.enqueue(i * 300, 0x181, bytes(4), f"f{i}")
        bus.advance(100_000)
        return bus.error_frames, rec.got

    errors, got = run()
    assert 5 < errors < 40 and len(got) == 200
    assert run() == (errors, got)


def test_report_is_json_friendly_and_counts_per_identifier() -> None:
    bus, _ = _bus()
    for t in range(0, 50_000, 5_000):
        bus.enqueue(t, 0x201, bytes(4), "rpdo", sender="master")
        bus.enqueue(t, 0x080, b"", "sync", sender="master")
        bus.enqueue(t, 0x1ABCDEF0, bytes(8), "ext", sender="gateway", is_extended_id=True)
    report = bus.report(60_000)
    json.dumps(report)
    assert report["bitrate_bit_s"] == MBIT
    assert report["frames"] == report["frames_delivered"] == 30
    assert report["frames_pending"] == 0
    assert report["lost"] == report["error_frames"] == report["retransmissions"] == 0
    assert report["max_queue_depth"] == 3
    assert list(report["per_id"]) == ["0x080", "0x201", "0x1abcdef0"]
    sync = report["per_id"]["0x080"]
    assert sync == {"count": 10, "p50_us": 51.0, "p99_us": 51.0, "max_us": 51.0}
    rpdo = report["per_id"]["0x201"]
    assert rpdo["max_us"] == 51 + frame_bits(0x201, bytes(4))
    assert report["load_percent"] == pytest.approx(
        100 * 10 * (51 + frame_bits(0x201, bytes(4)) + frame_bits(0x1ABCDEF0, bytes(8), True)) / 60_000, abs=1e-3)
    assert 0 < report["peak_load_percent"] <= 100


def test_a_loss_rate_can_be_ended_without_touching_the_error_rate() -> None:
    bus, rec = _bus()
    rng = np.random.default_rng(5)
    bus.set_loss_rate(1.0, rng)
    bus.set_error_rate(0.5, rng)
    for i in range(10):
        bus.enqueue(i * 1_000, 0x181, b"", f"lost{i}")
    bus.advance(10_000)
    bus.set_loss_rate(0.0, rng)
    for i in range(10, 20):
        bus.enqueue(i * 1_000, 0x181, b"", f"kept{i}")
    bus.advance(30_000)
    assert bus.frames_lost == 10 and rec.names == [f"kept{i}" for i in range(10, 20)]
    assert bus.error_frames > 0 and bus.retransmissions == bus.error_frames
