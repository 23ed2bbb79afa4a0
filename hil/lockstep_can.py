"""A deterministic in-process CAN bus for lockstep benches, as a python-can interface.

python-can's `virtual` interface delivers through thread-safe queues and costs ~23 us a frame; a
lockstep bench needs neither threads nor locks: every node runs in the bench's one thread and
polls its endpoint when the bench steps it. Frames are stamped with the bench's simulated time.

    channel = LockstepCanChannel.get("agv1", time_source=lambda: sim_time_s)
    bus = can.Bus(interface="agv_lockstep", channel="agv1")

Without a bitrate a frame reaches the other endpoints at once. With one (`bitrate_bit_s=1_000_000`)
the channel runs `hil.can_bus_model.CanBusTiming`: `send` queues the frame at the current simulated
microsecond, and it reaches the receivers, stamped with its arrival time, once arbitration, queueing
and its bits on the wire have passed; `recv` first brings the bus up to now.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Callable
from typing import Any, ClassVar

import can
import numpy as np

from hil.can_bus_model import CanBusTiming, TxOrder


class LockstepCanChannel:
    """The wire: every endpoint opened on the same channel name sees every other endpoint's frames,
    at once or, with a bitrate, when the timing model (`timing`) has them arrive."""

    _registry: ClassVar[dict[str, LockstepCanChannel]] = {}

    def __init__(self, name: str, time_source: Callable[[], float], *, bitrate_bit_s: int | None = None,
                 time_us_source: Callable[[], int] | None = None, tx_order: TxOrder = "priority") -> None:
        self.name = name
        self.time_source = time_source
        self.time_us_source = time_us_source
        self.endpoints: list[LockstepCanBus] = []
        self.frames_sent = 0
        self.frames_by_id: Counter[int] = Counter()
        self.payload_bytes = 0
        self.timing: CanBusTiming[tuple[can.Message, LockstepCanBus]] | None = None
        self._fault_rng: np.random.Generator | None = None
        if bitrate_bit_s is not None:
            self.set_timing(bitrate_bit_s, tx_order)

    @classmethod
    def get(cls, name: str, time_source: Callable[[], float] | None = None, *, bitrate_bit_s: int | None = None,
            time_us_source: Callable[[], int] | None = None, tx_order: TxOrder = "priority") -> LockstepCanChannel:
        """The channel of that name, created on first use. Benches pass their clock here (seconds, and
        integer microseconds where they have them), and a bitrate for a timed bus."""
        channel = cls._registry.get(name)
        if channel is None:
            channel = cls(name, time_source or (lambda: 0.0), bitrate_bit_s=bitrate_bit_s,
                          time_us_source=time_us_source, tx_order=tx_order)
            cls._registry[name] = channel
            return channel
        if time_source is not None:  # a new clock: its microseconds come with it, or from its seconds
            channel.time_source = time_source
            channel.time_us_source = time_us_source
        elif time_us_source is not None:
            channel.time_us_source = time_us_source
        timing = channel.timing
        if bitrate_bit_s is not None and (timing is None or (timing.bitrate_bit_s, timing.tx_order)
                                          != (bitrate_bit_s, tx_order)):
            channel.set_timing(bitrate_bit_s, tx_order)
        return channel

    @classmethod
    def remove(cls, name: str) -> None:
        cls._registry.pop(name, None)

    def set_timing(self, bitrate_bit_s: int, tx_order: TxOrder = "priority") -> None:
        """Put a timed bus model on this channel (the counters of a previous one are dropped)."""
        if self.timing is not None and self.timing.frames_pending:
            raise RuntimeError(f"channel {self.name}: frames still on the bus, cannot change its timing")
        self.timing = CanBusTiming(bitrate_bit_s, self._deliver, tx_order=tx_order)
        for endpoint in self.endpoints:
            if endpoint.tx_order is not None:
                self.timing.set_tx_order(endpoint, endpoint.tx_order)

    def now_us(self) -> int:
        source = self.time_us_source
        return source() if source is not None else round(self.time_source() * 1e6)

    def transmit(self, sender: LockstepCanBus, msg: can.Message) -> None:
        data = bytes(msg.data)  # a copy: a sender may reuse and change its message after send()
        timing = self.timing
        # One stamped copy, shared by all receivers: python-can receivers treat messages as read-only.
        frame = can.Message(
            timestamp=self.time_source() if timing is None else 0.0,  # a timed frame is stamped on arrival
            arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame,
            dlc=msg.dlc,
            data=data,
            channel=self.name,
            check=False,
        )
        self.frames_sent += 1
        self.frames_by_id[msg.arbitration_id] += 1
        self.payload_bytes += msg.dlc
        if timing is None:
            self._to_receivers(frame, sender)
            return
        source = self.time_us_source  # now_us(), inlined: this runs for every frame
        now_us = source() if source is not None else round(self.time_source() * 1e6)
        # An error-frame message is timed as the data frame it is built as: only the onboard tests send one.
        if msg.is_extended_id or msg.is_remote_frame:
            timing.enqueue(now_us, msg.arbitration_id, data, (frame, sender), sender=sender,
                           is_extended_id=msg.is_extended_id, is_remote=msg.is_remote_frame,
                           dlc=msg.dlc if msg.is_remote_frame else None)
        else:  # the usual frame, with the keyword defaults
            timing.enqueue(now_us, msg.arbitration_id, data, (frame, sender), sender=sender)

    def poll(self) -> None:
        """Deliver what has arrived by now on a timed bus (cheap when nothing is due)."""
        timing = self.timing
        if timing is not None:
            source = self.time_us_source  # now_us(), inlined: this runs on every recv
            now_us = source() if source is not None else round(self.time_source() * 1e6)
            if now_us * 1000 >= timing.next_due_ns:
                timing.advance(now_us)

    def _deliver(self, payload: tuple[can.Message, LockstepCanBus], arrival_ns: int) -> None:
        frame, sender = payload
        frame.timestamp = arrival_ns / 1e9
        self._to_receivers(frame, sender)

    def _to_receivers(self, frame: can.Message, sender: LockstepCanBus) -> None:
        for endpoint in self.endpoints:
            if endpoint is not sender or endpoint.receive_own_messages:
                endpoint.queue.append(frame)

    def bus_report(self) -> dict[str, Any]:
        """Load, latency per identifier and fault counts of a timed bus, settled up to now (JSON-friendly,
        repeatable for a repeatable run); on an instant bus just the frame count."""
        if self.timing is None:
            return {"bitrate_bit_s": None, "frames": self.frames_sent}
        return self.timing.report(self.now_us())

    # Fault injection on a timed bus: see CanBusTiming for what a lost frame and an error frame are.
    def lose_next(self, count: int = 1, *, arbitration_id: int | None = None) -> None:
        self._timed().lose_next(count, arbitration_id=arbitration_id)

    def lose_between(self, start_us: int, end_us: int) -> None:
        self._timed().lose_between(start_us, end_us)

    def set_loss_rate(self, probability: float, rng: np.random.Generator | None = None) -> None:
        """Random loss; without `rng` from the channel's own generator (seeded 0: a run repeats)."""
        self._timed().set_loss_rate(probability, rng or self._rng())

    def inject_error_frames(self, count: int = 1, *, arbitration_id: int | None = None) -> None:
        self._timed().inject_error_frames(count, arbitration_id=arbitration_id)

    def error_frames_between(self, start_us: int, end_us: int) -> None:
        self._timed().error_frames_between(start_us, end_us)

    def set_error_rate(self, probability: float, rng: np.random.Generator | None = None) -> None:
        """Random error frames; without `rng` from the channel's own generator (as `set_loss_rate`)."""
        self._timed().set_error_rate(probability, rng or self._rng())

    def _rng(self) -> np.random.Generator:
        if self._fault_rng is None:
            self._fault_rng = np.random.default_rng(0)
        return self._fault_rng

    def _timed(self) -> CanBusTiming[tuple[can.Message, LockstepCanBus]]:
        if self.timing is None:
            raise RuntimeError(f"channel {self.name} delivers instantly: give it a bitrate to inject bus faults")
        return self.timing


class LockstepCanBus(can.BusABC):
    """One node's connection to a `LockstepCanChannel`. `recv` never blocks: with nothing queued it
    returns None at once, whatever the timeout, because nothing can arrive until the bench steps.
    On a timed channel, `tx_order` ("priority" or "fifo") sets this controller's transmit order
    (default: the channel's)."""

    def __init__(self, channel: Any = "lockstep", receive_own_messages: bool = False,
                 tx_order: TxOrder | None = None, **kwargs: Any) -> None:
        self.channel_info = f"agv_lockstep channel '{channel}'"
        self._channel = LockstepCanChannel.get(str(channel))
        self.receive_own_messages = receive_own_messages
        self.tx_order = tx_order
        self.queue: deque[can.Message] = deque()
        self._channel.endpoints.append(self)
        if tx_order is not None and self._channel.timing is not None:
            self._channel.timing.set_tx_order(self, tx_order)
        super().__init__(channel=channel, **kwargs)

    @property
    def wire(self) -> LockstepCanChannel:
        return self._channel

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._channel.transmit(self, msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        # BusABC.recv loops until its timeout runs out (forever for None): here nothing can arrive while
        # we wait, so take the first queued frame that passes the filters, or None at once.
        channel = self._channel
        if channel.timing is not None:
            channel.poll()
        while self.queue:
            msg = self.queue.popleft()
            if self._matches_filters(msg):
                return msg
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._channel.poll()
        if self.queue:
            return self.queue.popleft(), False
        return None, False

    def shutdown(self) -> None:
        if self in self._channel.endpoints:
            self._channel.endpoints.remove(self)
        super().shutdown()
