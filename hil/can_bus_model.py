"""A timed classic CAN bus (ISO 11898-1, CAN 2.0A/B): the bits of each frame on the wire, and a
discrete-event model of arbitration, queueing and transmission on simulated time. Pure Python and
numpy: no python-can needed.

Bits of a frame (`frame_bits`): SOF, arbitration and control fields, data and the CRC-15 sequence,
bit-stuffed from SOF to the last CRC bit; then the fixed-form tail (CRC delimiter, ACK slot, ACK
delimiter, 7 EOF bits) and the 3-bit intermission. The intermission counts as the frame's bus
occupancy, as in CAN response-time analysis (Tindell and Burns; Davis et al. 2007), so a fully
stuffed 8-byte standard frame is 135 bits.

Timing (`CanBusTiming`): simulated time comes in integer microseconds; the bus keeps integer
nanoseconds, so a frame's duration (bits / bitrate) is exact at 125k/250k/500k/1M, is rounded up
once at other bitrates, and rounding never accumulates. A frame arrives at its receivers at the end
of its occupancy (intermission included, as in the analysis above; a real controller signals
reception about 3 bit times earlier). Transmission is not preemptive: a frame queued while another
is on the wire waits for it, then takes part in the next arbitration.
"""

from __future__ import annotations

import heapq
from array import array
from collections import deque
from collections.abc import Callable, Hashable
from typing import Any, Generic, Literal, TypeVar

import numpy as np

CRC15_POLY = 0x4599  # x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1
INTERMISSION_BITS = 3
TAIL_BITS = 1 + 1 + 1 + 7 + INTERMISSION_BITS  # CRC delimiter, ACK slot, ACK delimiter, EOF, intermission
# Active error frame: a 6-bit error flag, the other nodes' flags superposed on it (0 to 6 more bits),
# an 8-bit error delimiter and the intermission: 17 to 23 bits. The model takes 23, the case where
# every receiver only reacts to the first flag, so that injected errors never understate the bus load.
ERROR_FRAME_BITS = 6 + 6 + 8 + INTERMISSION_BITS
# A CRC error is flagged from the bit after the ACK delimiter: a destroyed frame holds the bus for
# everything but its EOF and intermission before the error frame starts.
_BITS_AFTER_ACK_DELIMITER = 7 + INTERMISSION_BITS
MAX_BITRATE_BIT_S = 1_000_000  # classic CAN
STANDARD_ID_MAX = 0x7FF
EXTENDED_ID_MAX = 0x1FFF_FFFF
_NS_PER_S = 1_000_000_000

T = TypeVar("T")
TxOrder = Literal["priority", "fifo"]


# -- bits of one frame ----------------------------------------------------------------------------------

def _crc15_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 7
        for _ in range(8):
            crc = ((crc << 1) ^ CRC15_POLY) if crc & 0x4000 else crc << 1
            crc &= 0x7FFF
        table.append(crc)
    return table


_CRC15 = _crc15_table()


def crc15(value: int, width: int) -> int:
    """CRC-15 of the `width`-bit sequence `value` (MSB first), as ISO 11898-1 defines it (register
    starts at 0, no final XOR). A zero register ignores leading zeros, so the sequence is padded on
    the left to whole bytes and run through the byte table."""
    crc = 0
    for byte in value.to_bytes((width + 7) // 8, "big"):
        crc = ((crc << 8) & 0x7FFF) ^ _CRC15[((crc >> 7) ^ byte) & 0xFF]
    return crc


# Stuffing as a state machine over (last bit, length of its run 1..4): state = last_bit * 4 + run - 1.
# A fifth equal bit inserts the complement, which starts the next run (stuff bits count toward runs).
_STUFF_START = 4  # "last bit 1, run 1": the recessive idle bus before SOF, which SOF always breaks


def _stuff_step(state: int, bit: int) -> tuple[int, int]:
    last, run = state >> 2, (state & 3) + 1
    if bit != last:
        return bit << 2, 0
    if run == 4:
        return (1 - bit) << 2, 1
    return state + 1, 0


def _stuff_tables() -> list[list[int]]:
    """tables[w][state << w | chunk] = next state | stuff bits << 3, for w-bit chunks (w = 1..8)."""
    tables: list[list[int]] = [[]]
    for width in range(1, 9):
        table = []
        for state in range(8):
            for chunk in range(1 << width):
                s, count = state, 0
                for i in range(width - 1, -1, -1):
                    s, stuffed = _stuff_step(s, (chunk >> i) & 1)
                    count += stuffed
                table.append(s | count << 3)
        tables.append(table)
    return tables


_STUFF = _stuff_tables()


def _stuff(state: int, value: int, width: int) -> tuple[int, int]:
    """Run `width` bits of `value` (MSB first) through the stuffing machine: (end state, stuff bits)."""
    head = width % 8
    count = 0
    if head:
        packed = _STUFF[head][state << head | value >> (width - head)]
        state, count = packed & 7, packed >> 3
    table = _STUFF[8]
    for byte in (value & ((1 << (width - head)) - 1)).to_bytes((width - head) // 8, "big"):
        packed = table[state << 8 | byte]
        state = packed & 7
        count += packed >> 3
    return state, count


def stuff_bit_count(value: int, width: int) -> int:
    """Stuff bits a transmitter inserts into the `width`-bit sequence `value` (MSB first)."""
    return _stuff(_STUFF_START, value, width)[1]


def _header(arbitration_id: int, is_extended_id: bool, is_remote: bool, dlc: int) -> tuple[int, int]:
    """SOF through DLC as (bits, width). Dominant is 0."""
    rtr = int(is_remote)
    if not is_extended_id:
        # SOF, ID10..0, RTR, IDE = 0, r0 = 0, DLC
        return arbitration_id << 7 | rtr << 6 | dlc, 19
    base, ext = arbitration_id >> 18, arbitration_id & 0x3FFFF
    # SOF, ID28..18, SRR = 1, IDE = 1, ID17..0, RTR, r1 = 0, r0 = 0, DLC
    return base << 27 | 0b11 << 25 | ext << 7 | rtr << 6 | dlc, 39


def _check_frame(arbitration_id: int, data: bytes, is_extended_id: bool, is_remote: bool, dlc: int) -> None:
    id_max = EXTENDED_ID_MAX if is_extended_id else STANDARD_ID_MAX
    if not 0 <= arbitration_id <= id_max:
        width = 29 if is_extended_id else 11
        raise ValueError(f"identifier 0x{arbitration_id:X} does not fit {width} bits")
    if len(data) > 8:
        raise ValueError(f"classic CAN carries at most 8 data bytes, got {len(data)}")
    if is_remote and data:
        raise ValueError("a remote frame has no data field")
    if not 0 <= dlc <= 15:
        raise ValueError(f"DLC {dlc} does not fit its 4 bits")


# Per (id, extended, remote, DLC): the CRC register, stuffing state and stuff count after the header,
# and the unstuffed bits of header + CRC + tail. The data bytes then continue both byte by byte.
_HEADERS: dict[tuple[int, bool, bool, int], tuple[int, int, int, int]] = {}
_HEADERS_MAX = 4096


def _header_state(arbitration_id: int, is_extended_id: bool, is_remote: bool, dlc: int) -> tuple[int, int, int, int]:
    key = (arbitration_id, is_extended_id, is_remote, dlc)
    cached = _HEADERS.get(key)
    if cached is None:
        _check_frame(arbitration_id, b"", is_extended_id, is_remote, dlc)
        header, width = _header(arbitration_id, is_extended_id, is_remote, dlc)
        state, count = _stuff(_STUFF_START, header, width)
        if len(_HEADERS) >= _HEADERS_MAX:
            _HEADERS.clear()
        cached = _HEADERS[key] = (crc15(header, width), state, count, width + 15 + TAIL_BITS)
    return cached


# Standard data frames by (id, data): about half the frames of a SIL run repeat one seen before (SYNC,
# heartbeats, steady RPDOs and sensor frames of a vehicle at rest).
_BITS: dict[tuple[int, bytes], int] = {}
_BITS_MAX = 16384


def _frame_bits(arbitration_id: int, data: bytes, is_extended_id: bool, is_remote: bool, dlc: int) -> int:
    if is_extended_id or is_remote or dlc != len(data):
        return _count_frame_bits(arbitration_id, data, is_extended_id, is_remote, dlc)
    key = (arbitration_id, data)
    bits = _BITS.get(key)
    if bits is None:
        bits = _count_frame_bits(arbitration_id, data, False, False, dlc)
        if len(_BITS) >= _BITS_MAX:
            _BITS.clear()
        _BITS[key] = bits
    return bits


def _count_frame_bits(arbitration_id: int, data: bytes, is_extended_id: bool, is_remote: bool, dlc: int) -> int:
    if len(data) > 8 or (is_remote and data):
        _check_frame(arbitration_id, data, is_extended_id, is_remote, dlc)
    crc, state, count, fixed = _header_state(arbitration_id, is_extended_id, is_remote, dlc)
    # A zero register ignores leading zeros: the header's CRC, taken over its bytes padded on the left,
    # goes on over the data bytes, which follow the header bit for bit.
    crc_table, stuff8 = _CRC15, _STUFF[8]
    for byte in data:
        crc = ((crc << 8) & 0x7FFF) ^ crc_table[((crc >> 7) ^ byte) & 0xFF]
        packed = stuff8[state << 8 | byte]
        state = packed & 7
        count += packed >> 3
    packed = _STUFF[7][state << 7 | crc >> 8]  # the 15 CRC bits, as 7 + 8
    count += packed >> 3
    packed = stuff8[(packed & 7) << 8 | (crc & 0xFF)]
    return fixed + 8 * len(data) + count + (packed >> 3)


def frame_bits(arbitration_id: int, data: bytes | bytearray = b"", is_extended_id: bool = False,
               is_remote: bool = False, dlc: int | None = None) -> int:
    """Bits a classic data or remote frame holds the bus for, stuff bits and intermission included.
    `dlc` defaults to len(data); a remote frame has no data but may carry any DLC."""
    data = bytes(data)
    return _frame_bits(arbitration_id, data, is_extended_id, is_remote, len(data) if dlc is None else dlc)


def worst_case_frame_bits(data_bytes: int, is_extended_id: bool = False) -> int:
    """Upper bound on `frame_bits` (Davis et al. 2007): of the g bits subject to stuffing, at most
    (g - 1) // 4 stuff bits. 135 for 8 bytes with an 11-bit id, 160 with a 29-bit id."""
    stuffed = (54 if is_extended_id else 34) + 8 * data_bytes
    return stuffed + (stuffed - 1) // 4 + TAIL_BITS


def error_frame_bits() -> int:
    """Bus occupancy of one active error frame, intermission included (see ERROR_FRAME_BITS)."""
    return ERROR_FRAME_BITS


def arbitration_key(arbitration_id: int, is_extended_id: bool = False, is_remote: bool = False) -> int:
    """An integer that orders frames as bitwise arbitration does (smaller wins): the 11 base-id bits,
    then RTR (standard) or SRR (extended, recessive), then IDE, then the 18 extension bits and RTR.
    So a standard data frame beats a standard remote frame and both beat an extended frame with the
    same base id."""
    if not is_extended_id:
        return arbitration_id << 21 | int(is_remote) << 20
    return (arbitration_id >> 18) << 21 | 0b11 << 19 | (arbitration_id & 0x3FFFF) << 1 | int(is_remote)


# -- the bus in time --------------------------------------------------------------------------------------

def _id_tag(arbitration_id: int, is_extended_id: bool) -> int:
    """Keeps standard and extended frames with equal id numbers apart in the per-id statistics."""
    return arbitration_id | 1 << 31 if is_extended_id else arbitration_id


# A queued frame: (arbitration key, enqueue sequence, id tag, id, bits, enqueue ns, payload). Tuples
# order by key then by the unique sequence: the smallest wins, and the rest is never compared.
_Entry = tuple[int, int, int, int, int, int, Any]


class _FaultRule:
    """One kind of injected fault (loss or error): the next N attempts (of an id), time windows of
    transmission start, and a seeded probability. `hit` is asked once per transmission attempt."""

    def __init__(self) -> None:
        self.counts: dict[int | None, int] = {}
        self.windows_ns: list[tuple[int, int]] = []
        self.probability = 0.0
        self.rng: np.random.Generator | None = None

    @property
    def armed(self) -> bool:
        return bool(self.counts or self.windows_ns or self.probability > 0.0)

    def hit(self, arbitration_id: int, start_ns: int, first_attempt: bool = True) -> bool:
        """Whether this attempt is hit. Counts are spent on first attempts only: "the next N frames"
        are N different frames, each destroyed once, not one frame destroyed N times."""
        hit = False
        for key in (arbitration_id, None) if first_attempt else ():
            left = self.counts.get(key)
            if left:
                self.counts[key] = left - 1
                if left == 1:
                    del self.counts[key]
                hit = True
                break
        if not hit:
            hit = any(a <= start_ns < b for a, b in self.windows_ns)
        if self.probability > 0.0 and self.rng is not None:
            # Drawn on every attempt, hit or not, so one fault source does not shift another's sequence.
            hit = (float(self.rng.random()) < self.probability) or hit
        return hit


class CanBusTiming(Generic[T]):
    """One CAN bus shared by several senders, evaluated lazily on simulated time.

    `enqueue` puts a frame into its sender's transmit queue at the current simulated time; `advance`
    settles every transmission that starts strictly before `now_us` (a frame queued later in the same
    microsecond may still take part in an arbitration at `now_us`) and hands each frame whose
    arrival is <= now to `deliver(payload, arrival_ns)`, in arrival order.

    Arbitration: when the bus is free, the next transmission starts at max(bus free, earliest queued
    frame); of the frames queued by then, the smallest `arbitration_key` wins. Each sender offers its
    own queue head: with tx_order="priority" (default) a sender's queue is ordered by identifier,
    FIFO among equal ids, as a controller with several transmit mailboxes sends its lowest id first;
    with "fifo" it is first-in first-out, as a Linux SocketCAN interface (one qdisc queue) sends.
    `set_tx_order` gives one sender its own order.

    Faults: a lost frame holds the bus as usual and is acknowledged (the sender does not repeat it) but
    is delivered to no receiver, as a frame that every receiver drops. An error destroys the attempt
    (a CRC error: the bus is held up to the ACK delimiter, then an error frame of ERROR_FRAME_BITS
    follows) and the sender retries it in the next arbitration, as CAN controllers do automatically.
    Error counters, error-passive and bus-off are not modelled: a frame is retried until it gets through.
    """

    def __init__(self, bitrate_bit_s: int, deliver: Callable[[T, int], None] | None = None, *,
                 tx_order: TxOrder = "priority", load_window_us: int = 100_000) -> None:
        if isinstance(bitrate_bit_s, bool) or not isinstance(bitrate_bit_s, int):
            raise TypeError(f"bitrate_bit_s must be an int, got {bitrate_bit_s!r}")
        if not 0 < bitrate_bit_s <= MAX_BITRATE_BIT_S:
            raise ValueError(f"bitrate {bitrate_bit_s} bit/s outside classic CAN's (0, 1 Mbit/s]")
        _check_order(tx_order)
        if load_window_us <= 0:
            raise ValueError("load_window_us must be positive")
        self.bitrate_bit_s = bitrate_bit_s
        self.tx_order = tx_order
        self.load_window_us = load_window_us
        self._window_ns = load_window_us * 1000
        # A whole number of ns per bit at the usual bitrates; otherwise each duration is rounded up once.
        self._bit_ns = _NS_PER_S // bitrate_bit_s if _NS_PER_S % bitrate_bit_s == 0 else 0
        self._deliver = deliver
        self._queues: dict[Hashable, list[_Entry] | deque[_Entry]] = {}  # per sender: heap or FIFO
        self._seq = 0
        self._pending = 0  # frames waiting for the bus (not the one on the wire; a destroyed one waits again)
        self._next_start_ns = 0  # valid while _pending: every waiting frame was queued by then
        self._free_ns = 0
        self._now_ns = 0
        self._deliveries: deque[tuple[int, _Entry]] = deque()  # (arrival ns, frame), in arrival order
        self.next_due_ns: int | float = float("inf")  # advance() has nothing to do before this
        self._loss = _FaultRule()
        self._error = _FaultRule()
        self._faults_armed = False
        self._retrying: set[int] = set()  # enqueue sequences of waiting frames that met an error
        # metrics
        self.frames_enqueued = 0
        self.frames_transmitted = 0  # transmissions that reached their end, lost frames included
        self.frames_delivered = 0
        self.frames_lost = 0
        self.error_frames = 0
        self.retransmissions = 0
        self.max_queue_depth = 0
        self.busy_ns = 0
        self._window_busy_ns: list[int] = []
        self._latency_ns: dict[int, array[int]] = {}  # by _id_tag

    # -- time ----------------------------------------------------------------------------------------
    def duration_ns(self, bits: int) -> int:
        if self._bit_ns:
            return bits * self._bit_ns
        return (bits * _NS_PER_S + self.bitrate_bit_s - 1) // self.bitrate_bit_s

    def enqueue(self, now_us: int, arbitration_id: int, data: bytes | bytearray, payload: T, *, sender: Hashable = None,
                is_extended_id: bool = False, is_remote: bool = False, dlc: int | None = None) -> None:
        """Queue a frame at simulated time `now_us`; `sender` names the controller whose queue it joins."""
        now_ns = now_us * 1000
        if now_ns >= self.next_due_ns:
            self.advance(now_us)
        elif now_ns < self._now_ns:
            raise ValueError(f"simulated time ran backwards ({now_us} us < {self._now_ns // 1000} us)")
        self._now_ns = now_ns
        if data.__class__ is not bytes:
            data = bytes(data)
        bits = _frame_bits(arbitration_id, data, is_extended_id, is_remote, len(data) if dlc is None else dlc)
        if is_extended_id:
            key, tag = arbitration_key(arbitration_id, True, is_remote), arbitration_id | 1 << 31
        else:
            key, tag = arbitration_id << 21 | is_remote << 20, arbitration_id  # = arbitration_key(...)
        entry = (key, self._seq, tag, arbitration_id, bits, now_ns, payload)
        self._seq += 1
        queue = self._queues.get(sender)
        if queue is None:
            queue = self._queues[sender] = self._new_queue(self.tx_order)
        if queue.__class__ is list:
            heapq.heappush(queue, entry)
        else:
            queue.append(entry)
        if self._pending:
            self._pending += 1
            self.max_queue_depth = max(self.max_queue_depth, self._pending)
        else:
            self._pending = 1
            self.max_queue_depth = max(self.max_queue_depth, 1)
            self._next_start_ns = start_ns = max(self._free_ns, now_ns)
            self.next_due_ns = min(self.next_due_ns, start_ns + 1)
        self.frames_enqueued += 1

    def set_tx_order(self, sender: Hashable, tx_order: TxOrder) -> None:
        """Give one sender's transmit queue its own order (see the class doc)."""
        _check_order(tx_order)
        if self._queues.get(sender):
            raise RuntimeError("cannot reorder a transmit queue that holds frames")
        self._queues[sender] = self._new_queue(tx_order)

    @staticmethod
    def _new_queue(tx_order: TxOrder) -> list[_Entry] | deque[_Entry]:
        return [] if tx_order == "priority" else deque()

    def advance(self, now_us: int) -> None:
        now_ns = now_us * 1000
        if now_ns < self._now_ns:
            raise ValueError(f"simulated time ran backwards ({now_us} us < {self._now_ns // 1000} us)")
        self._now_ns = now_ns
        while self._pending and self._next_start_ns < now_ns:
            self._transmit_next()
        deliveries = self._deliveries
        if deliveries and deliveries[0][0] <= now_ns:
            deliver = self._deliver
            latency = self._latency_ns
            delivered = 0
            while deliveries and deliveries[0][0] <= now_ns:
                arrival_ns, entry = deliveries.popleft()
                tag = entry[2]
                samples = latency.get(tag)
                if samples is None:
                    samples = latency[tag] = array("q")
                samples.append(arrival_ns - entry[5])
                delivered += 1
                if deliver is not None:
                    deliver(entry[6], arrival_ns)
            self.frames_delivered += delivered
        due: int | float = deliveries[0][0] if deliveries else float("inf")
        if self._pending and self._next_start_ns + 1 < due:
            due = self._next_start_ns + 1
        self.next_due_ns = due

    def _transmit_next(self) -> None:
        start_ns = self._next_start_ns
        best: Any = None
        best_queue: Any = None
        for queue in self._queues.values():
            if queue and (best is None or queue[0] < best):
                best, best_queue = queue[0], queue
        seq, arbitration_id, bits = best[1], best[3], best[4]
        retry = bool(self._retrying) and seq in self._retrying
        if retry:
            self.retransmissions += 1
        if self._faults_armed and self._error.hit(arbitration_id, start_ns, first_attempt=not retry):
            end_ns = start_ns + self.duration_ns(bits - _BITS_AFTER_ACK_DELIMITER + ERROR_FRAME_BITS)
            self.error_frames += 1
            self._retrying.add(seq)
            self._occupy(start_ns, end_ns)
            self._next_start_ns = end_ns  # the destroyed frame stays queued and arbitrates again
            return
        if best_queue.__class__ is list:
            heapq.heappop(best_queue)
        else:
            best_queue.popleft()
        self._pending -= 1
        if retry:
            self._retrying.discard(seq)
        end_ns = start_ns + (bits * self._bit_ns if self._bit_ns else self.duration_ns(bits))
        bins, window = self._window_busy_ns, start_ns // self._window_ns
        if window == (end_ns - 1) // self._window_ns and window < len(bins):  # _occupy's common case
            bins[window] += end_ns - start_ns
            self.busy_ns += end_ns - start_ns
            self._free_ns = end_ns
        else:
            self._occupy(start_ns, end_ns)
        self.frames_transmitted += 1
        if self._faults_armed and self._loss.hit(arbitration_id, start_ns):
            self.frames_lost += 1
        else:
            self._deliveries.append((end_ns, best))
        self._next_start_ns = end_ns  # the frames still waiting were all queued by start_ns

    def _occupy(self, start_ns: int, end_ns: int) -> None:
        self._free_ns = end_ns
        self.busy_ns += end_ns - start_ns
        window_ns = self._window_ns
        bins = self._window_busy_ns
        first, last = start_ns // window_ns, (end_ns - 1) // window_ns
        while len(bins) <= last:
            bins.append(0)
        if first == last:
            bins[first] += end_ns - start_ns
            return
        bins[first] += (first + 1) * window_ns - start_ns
        for i in range(first + 1, last):
            bins[i] += window_ns
        bins[last] += end_ns - last * window_ns

    # -- fault injection ----------------------------------------------------------------------------
    def lose_next(self, count: int = 1, *, arbitration_id: int | None = None) -> None:
        """The next `count` transmissions (of `arbitration_id`, or of any id) are lost."""
        _add_count(self._loss, count, arbitration_id)
        self._arm()

    def lose_between(self, start_us: int, end_us: int) -> None:
        """Every frame whose transmission starts in [start_us, end_us) is lost."""
        self._loss.windows_ns.append(_window_ns(start_us, end_us))
        self._arm()

    def set_loss_rate(self, probability: float, rng: np.random.Generator) -> None:
        """From now on each transmitted frame is lost with `probability` (0 ends it). Draws come from
        `rng` in transmission order, so a seeded run repeats."""
        _set_rate(self._loss, probability, rng)
        self._arm()

    def inject_error_frames(self, count: int = 1, *, arbitration_id: int | None = None) -> None:
        """The next `count` frames (of `arbitration_id`, or of any id) each end in an error frame on their
        first attempt and get through on the retry (unless a window or a rate hits that too)."""
        _add_count(self._error, count, arbitration_id)
        self._arm()

    def error_frames_between(self, start_us: int, end_us: int) -> None:
        """Every transmission attempt that starts in [start_us, end_us) ends in an error frame."""
        self._error.windows_ns.append(_window_ns(start_us, end_us))
        self._arm()

    def set_error_rate(self, probability: float, rng: np.random.Generator) -> None:
        """From now on each transmission attempt ends in an error frame with `probability` (0 ends it)."""
        _set_rate(self._error, probability, rng)
        self._arm()

    def _arm(self) -> None:
        self._faults_armed = self._loss.armed or self._error.armed

    # -- metrics ------------------------------------------------------------------------------------
    @property
    def frames_pending(self) -> int:
        """Frames waiting for the bus, on the wire, or transmitted but not yet arrived."""
        return self._pending + len(self._deliveries)

    def busy_until_ns(self, now_us: int) -> int:
        """Bus occupancy up to `now_us` of what `advance` has settled (only the last transmission can
        reach past now: every settled one started before it)."""
        return self.busy_ns - max(0, self._free_ns - now_us * 1000)

    def load_percent(self, now_us: int) -> float:
        """Share of [0, now_us) the bus was busy, in percent."""
        self.advance(now_us)
        return 100.0 * self.busy_until_ns(now_us) / (now_us * 1000) if now_us > 0 else 0.0

    def window_loads_percent(self, now_us: int) -> list[float]:
        """Load of every complete `load_window_us` window of [0, now_us), in percent."""
        self.advance(now_us)
        window_ns = self.load_window_us * 1000
        complete = now_us * 1000 // window_ns
        bins = self._window_busy_ns[:complete]
        bins += [0] * (complete - len(bins))
        return [100.0 * b / window_ns for b in bins]

    def latencies_us(self, arbitration_id: int, is_extended_id: bool = False) -> np.ndarray[Any, np.dtype[np.float64]]:
        """Queueing plus transmission delay of every delivered frame of that id, in microseconds."""
        samples = self._latency_ns.get(_id_tag(arbitration_id, is_extended_id), array("q"))
        return np.frombuffer(samples, dtype=np.int64) / 1000.0 if samples else np.zeros(0)

    def report(self, now_us: int) -> dict[str, Any]:
        """JSON-friendly summary: load over [0, now_us) and its busiest complete window; per identifier,
        the delivered frames and their latency (enqueue to arrival; lost frames have none)."""
        load = self.load_percent(now_us)
        windows = self.window_loads_percent(now_us)
        per_id: dict[str, dict[str, Any]] = {}
        for tagged_id in sorted(self._latency_ns):
            extended = bool(tagged_id >> 31)
            arbitration_id = tagged_id & EXTENDED_ID_MAX
            s = self.latencies_us(arbitration_id, extended)
            name = f"0x{arbitration_id:08x}" if extended else f"0x{arbitration_id:03x}"
            per_id[name] = {
                "count": int(s.size),
                "p50_us": round(float(np.percentile(s, 50)), 1),
                "p99_us": round(float(np.percentile(s, 99)), 1),
                "max_us": round(float(s.max()), 1),
            }
        return {
            "bitrate_bit_s": self.bitrate_bit_s,
            "tx_order": self.tx_order,
            "frames": self.frames_transmitted,
            "frames_delivered": self.frames_delivered,
            "frames_pending": self.frames_pending,
            "load_percent": round(load, 3),
            "load_window_ms": self.load_window_us / 1000,
            "peak_load_percent": round(max(windows), 3) if windows else round(load, 3),
            "lost": self.frames_lost,
            "error_frames": self.error_frames,
            "retransmissions": self.retransmissions,
            "max_queue_depth": self.max_queue_depth,
            "per_id": per_id,
        }


def _check_order(tx_order: str) -> None:
    if tx_order not in ("priority", "fifo"):
        raise ValueError(f"tx_order must be 'priority' or 'fifo', got {tx_order!r}")


def _set_rate(rule: _FaultRule, probability: float, rng: np.random.Generator) -> None:
    if not 0.0 <= probability <= 1.0:
        raise ValueError(f"probability {probability} outside [0, 1]")
    rule.probability, rule.rng = probability, rng


def _add_count(rule: _FaultRule, count: int, arbitration_id: int | None) -> None:
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    rule.counts[arbitration_id] = rule.counts.get(arbitration_id, 0) + count


def _window_ns(start_us: int, end_us: int) -> tuple[int, int]:
    if end_us <= start_us:
        raise ValueError(f"empty window [{start_us}, {end_us}) us")
    return start_us * 1000, end_us * 1000
