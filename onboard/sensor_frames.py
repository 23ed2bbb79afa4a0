"""Decoding of the sensor frames (sensors.dbc) with freshness and loss accounting: the plain periodic
frames (IMU, BMS, e-stop, floor-marker reader) and the laser scanner's scans, each assembled from its
header and range frames."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from cantools.database.conversion import IdentityConversion, LinearConversion, LinearIntegerConversion

from interfaces import rates
from interfaces.can import layout

SCAN_STALE_PERIODS = 2.5  # one lost scan is tolerated, two are not (250 ms at 10 Hz)

# (name, shift, mask, sign bit or 0, scale, offset, None for a linear scaling or the conversion to call)
_Field = tuple[str, int, int, int, Any, Any, Callable[[Any, bool], Any] | None]


def _fields(signals: list[Any], scaling: bool) -> list[_Field] | None:
    out: list[_Field] = []
    for sig in signals:
        if sig.byte_order != "little_endian" or sig.conversion.is_float:
            return None
        conversion = sig.conversion
        inner = getattr(conversion, "_conversion", conversion)  # a NamedSignalConversion scales by its inner one
        sign = 1 << (sig.length - 1) if sig.is_signed else 0
        if not scaling or type(inner) is IdentityConversion:
            out.append((sig.name, sig.start, (1 << sig.length) - 1, sign, 1, 0, _identity))
        elif type(inner) in (LinearConversion, LinearIntegerConversion):
            out.append((sig.name, sig.start, (1 << sig.length) - 1, sign, inner.scale, inner.offset, None))
        else:
            out.append((sig.name, sig.start, (1 << sig.length) - 1, sign, 1, 0, conversion.raw_to_scaled))
    return out


def _identity(raw: Any, _decode_choices: bool) -> Any:
    return raw


class FrameDecoder:
    """`message.decode(data, decode_choices=False, scaling=...)` of cantools for the sensors' frames, the same
    values (each a raw value, or raw * scale + offset as cantools computes it) in the same key order, at a
    fraction of its cost: little-endian integer signals read from one int, one multiplexer level. A frame
    layout outside that (big-endian or float signals, nested multiplexers) is left to cantools. The caller
    checks the length (cantools' decode of a frame of its length cannot fail)."""

    def __init__(self, message: Any, scaling: bool = True) -> None:
        self._message = message
        self._scaling = scaling
        plain = [s for s in message.signals if s.multiplexer_ids is None]
        muxed = [s for s in message.signals if s.multiplexer_ids is not None]
        multiplexers = [s for s in plain if s.is_multiplexer]
        self._fields = _fields(plain, scaling)
        self._mux_name: str | None = None
        self._by_mux: dict[int, list[_Field]] = {}
        ok = self._fields is not None and len(multiplexers) <= 1
        if ok and multiplexers:
            mux = multiplexers[0]
            self._mux_name = mux.name
            ids = sorted({i for s in muxed for i in s.multiplexer_ids})
            for i in ids:
                fields = _fields([s for s in muxed if i in s.multiplexer_ids and s.multiplexer_signal == mux.name],
                                 scaling)
                if fields is None or any(s.is_multiplexer for s in muxed):
                    ok = False
                    break
                self._by_mux[i] = fields
        elif muxed:
            ok = False
        self.fast = ok

    def decode(self, data: bytes) -> dict[str, Any]:
        if not self.fast:
            decoded: dict[str, Any] = self._message.decode(data, decode_choices=False, scaling=self._scaling)
            return decoded
        bits = int.from_bytes(data, "little")
        out: dict[str, Any] = {}
        assert self._fields is not None
        _read(bits, self._fields, out)
        if self._mux_name is not None:
            fields = self._by_mux.get(out[self._mux_name])
            if fields is None:  # cantools' error for a multiplexer id the layout does not have
                decoded = self._message.decode(data, decode_choices=False, scaling=self._scaling)
                return decoded
            _read(bits, fields, out)
        return out


def _read(bits: int, fields: list[_Field], out: dict[str, Any]) -> None:
    for name, shift, mask, sign, scale, offset, convert in fields:
        raw = (bits >> shift) & mask
        if raw & sign:
            raw -= sign << 1
        out[name] = raw * scale + offset if convert is None else convert(raw, False)


@dataclass
class SensorChannel:
    name: str
    frame_id: int
    values: dict[str, float]
    last_us: int | None = None
    received: int = 0
    lost: int = 0  # gaps in the rolling counter
    malformed: int = 0
    stale: int = 0  # frames repeating the previous counter: a stuck sender, not a new sample
    _last_counter: int | None = None

    def fresh(self, now_us: int, timeout_ms: int = rates.SENSOR_STALE_TIMEOUT_MS) -> bool:
        return self.last_us is not None and now_us - self.last_us <= timeout_ms * 1000


@dataclass(frozen=True)
class MarkerReading:
    """A floor code decoded by the marker reader: where its centre lies from the camera, vehicle frame."""

    marker_id: int
    offset_x_m: float
    offset_y_m: float
    angle_rad: float  # the code's orientation relative to the vehicle heading
    time_us: int


@dataclass(frozen=True)
class Scan:
    """One complete scan: ranges from the scanner origin, first beam the most clockwise (None: no return)."""

    scan_number: int
    time_us: int  # when its header arrived
    status: int
    ranges_m: tuple[float | None, ...]

    @property
    def contaminated(self) -> bool:
        return bool(self.status & layout.SCAN_STATUS_CONTAMINATED)

    @property
    def fault(self) -> bool:
        return bool(self.status & layout.SCAN_STATUS_FAULT)

    @property
    def usable(self) -> bool:
        """Whether the scanner vouches for this scan (window clean, safety outputs on)."""
        return not self.status & (layout.SCAN_STATUS_CONTAMINATED | layout.SCAN_STATUS_FAULT)


@dataclass
class _ScanInProgress:
    scan_number: int
    time_us: int
    status: int
    beam_count: int
    raw: list[int]
    missing: set[int]  # frame indices not yet received
    repeat: bool  # the header repeats the last complete scan's number: its frames are ignored


class ScannerChannel:
    """The laser scanner's scans, assembled from SCANNER_SCAN frames. A scan counts once it is complete:
    a frame missing (or a header that never came) makes it `incomplete`, noticed when the next scan
    starts; `lost` counts scan numbers skipped between complete scans (for whatever reason); `stale`
    scans repeat the last number (a scanner stuck resending), `frozen` ones carry a new number over
    exactly the ranges of the one before (a pipeline stuck while the counter runs)."""

    def __init__(self, message: Any, scan_period_ms: int = 100) -> None:
        self._message = message
        self._decode = FrameDecoder(message, scaling=False).decode
        self.stale_after_us = round(SCAN_STALE_PERIODS * scan_period_ms * 1000)
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.range_step_m: float = message.get_signal_by_name("range_0").scale
        self.latest_scan: Scan | None = None
        self.received = 0
        self.incomplete = 0
        self.lost = 0
        self.stale = 0
        self.frozen = 0
        self.frozen_in_a_row = 0  # complete scans in a row that repeat the ranges before them
        self.malformed = 0
        self._pending: _ScanInProgress | None = None
        self._orphan_tag: int | None = None  # tag of range frames seen without their header (counted once)

    @property
    def last_us(self) -> int | None:
        return None if self.latest_scan is None else self.latest_scan.time_us

    def fresh(self, now_us: int) -> bool:
        return self.latest_scan is not None and now_us - self.latest_scan.time_us <= self.stale_after_us

    def handle(self, data: bytes, now_us: int) -> None:
        if len(data) != self._message.length:
            self.malformed += 1
            return
        try:
            values = self._decode(data)
        except Exception:  # cantools raises several types for undecodable payloads
            self.malformed += 1
            return
        if values["frame_index"] == 0:
            self._header(values, now_us)
        else:
            self._ranges(values)

    def _header(self, values: dict[str, int], now_us: int) -> None:
        pending = self._pending
        if pending is not None and pending.missing and not pending.repeat:
            self.incomplete += 1
        self._pending = None
        self._orphan_tag = None
        number, beams = values["scan_number"], values["beam_count"]
        if not 1 <= beams <= layout.SCAN_MAX_BEAMS or values["scan_tag"] != number & 0x0F:
            self.malformed += 1
            return
        frames = -(-beams // layout.SCAN_RANGES_PER_FRAME)
        last = self.latest_scan
        repeat = last is not None and number == last.scan_number
        if repeat:
            self.stale += 1
        self._pending = _ScanInProgress(number, now_us, values["status"], beams, [layout.SCAN_RAW_NO_RETURN] * beams,
                                        set(range(1, frames + 1)), repeat)

    def _ranges(self, values: dict[str, int]) -> None:
        pending, tag, index = self._pending, values["scan_tag"], values["frame_index"]
        last = self.latest_scan
        if pending is None and last is not None and tag == last.scan_number & 0x0F:
            return  # a late copy of a frame of the scan just completed
        if pending is None or tag != pending.scan_number & 0x0F:
            # A range frame without its header: the scan it belongs to is incomplete.
            if pending is not None and not pending.repeat:
                self.incomplete += 1
            self._pending = None
            if tag != self._orphan_tag:
                self.incomplete += 1
                self._orphan_tag = tag
            return
        if pending.repeat:
            return
        first = (index - 1) * layout.SCAN_RANGES_PER_FRAME
        if first >= pending.beam_count:
            self.malformed += 1
            return
        n = min(layout.SCAN_RANGES_PER_FRAME, pending.beam_count - first)
        pending.raw[first:first + n] = [values[f"range_{k}"] for k in range(n)]
        pending.missing.discard(index)
        if not pending.missing:
            self._complete(pending)

    def _complete(self, pending: _ScanInProgress) -> None:
        self._pending = None
        step, no_return = self.range_step_m, layout.SCAN_RAW_NO_RETURN
        scan = Scan(pending.scan_number, pending.time_us, pending.status,
                    tuple(None if raw == no_return else raw * step for raw in pending.raw))
        last = self.latest_scan
        if last is not None:
            self.lost += (scan.scan_number - last.scan_number - 1) & 0xFFFF
            if (scan.usable and scan.ranges_m == last.ranges_m and scan.status == last.status
                    and any(r is not None for r in scan.ranges_m)):
                self.frozen += 1
                self.frozen_in_a_row += 1
            else:
                self.frozen_in_a_row = 0
        self.latest_scan = scan
        self.received += 1


class SensorFrames:
    """The onboard view of the IMU, BMS, e-stop, marker-reader and laser-scanner frames."""

    def __init__(self, scan_period_ms: int = 100) -> None:
        db = layout.sensor_database()
        self._messages: dict[int, Any] = {}
        self._decoders: dict[int, Callable[[bytes], dict[str, Any]]] = {}  # cantools' decode, faster
        self.channels: dict[int, SensorChannel] = {}
        for name in (layout.IMU_FRAME, layout.BMS_FRAME, layout.ESTOP_FRAME, layout.MARKER_FRAME):
            message = db.get_message_by_name(name)
            self._messages[message.frame_id] = message
            self._decoders[message.frame_id] = FrameDecoder(message).decode
            self.channels[message.frame_id] = SensorChannel(name, message.frame_id, {})
        self.imu = self.channels[db.get_message_by_name(layout.IMU_FRAME).frame_id]
        self.bms = self.channels[db.get_message_by_name(layout.BMS_FRAME).frame_id]
        self.estop = self.channels[db.get_message_by_name(layout.ESTOP_FRAME).frame_id]
        self.marker = self.channels[db.get_message_by_name(layout.MARKER_FRAME).frame_id]
        # The last decoded code; a frame without one (no code in view) only keeps the marker channel fresh.
        self.latest_marker: MarkerReading | None = None
        self.scanner = ScannerChannel(db.get_message_by_name(layout.SCANNER_FRAME), scan_period_ms)

    def handle(self, cob_id: int, data: bytes, now_us: int) -> bool:
        if cob_id == self.scanner.frame_id:
            self.scanner.handle(data, now_us)
            return True
        message = self._messages.get(cob_id)
        if message is None:
            return False
        channel = self.channels[cob_id]
        if len(data) != message.length:
            channel.malformed += 1
            return True
        try:
            values = self._decoders[cob_id](data)
        except Exception:  # cantools raises several types for undecodable payloads
            channel.malformed += 1
            return True
        counter = int(values.get("counter", 0))
        if channel._last_counter is not None:
            if counter == channel._last_counter:
                # The same sample again (not 255 lost ones): it must not count as fresh data either.
                channel.stale += 1
                return True
            channel.lost += (counter - channel._last_counter - 1) & 0xFF
        channel._last_counter = counter
        channel.values = values
        channel.last_us = now_us
        channel.received += 1
        if channel is self.marker and values["code_valid"]:
            self.latest_marker = MarkerReading(int(values["marker_id"]), values["offset_x"], values["offset_y"],
                                               values["angle"], now_us)
        return True
