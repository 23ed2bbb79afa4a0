"""A deterministic in-process CAN bus for lockstep benches, as a python-can interface.

python-can's `virtual` interface delivers through thread-safe queues and costs ~23 us a frame; a
lockstep bench needs neither threads nor locks: every node runs in the bench's one thread and
polls its endpoint when the bench steps it. Frames are stamped with the bench's simulated time.

    channel = LockstepCanChannel.get("agv1", time_source=lambda: sim_time_s)
    bus = can.Bus(interface="agv_lockstep", channel="agv1")
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Callable
from typing import Any, ClassVar

import can


class LockstepCanChannel:
    """The wire: every endpoint opened on the same channel name sees every other endpoint's frames."""

    _registry: ClassVar[dict[str, LockstepCanChannel]] = {}

    def __init__(self, name: str, time_source: Callable[[], float]) -> None:
        self.name = name
        self.time_source = time_source
        self.endpoints: list[LockstepCanBus] = []
        self.frames_sent = 0
        self.frames_by_id: Counter[int] = Counter()
        self.payload_bytes = 0

    @classmethod
    def get(cls, name: str, time_source: Callable[[], float] | None = None) -> LockstepCanChannel:
        """The channel of that name, created on first use. Benches pass their clock here."""
        channel = cls._registry.get(name)
        if channel is None:
            channel = cls(name, time_source or (lambda: 0.0))
            cls._registry[name] = channel
        elif time_source is not None:
            channel.time_source = time_source
        return channel

    @classmethod
    def remove(cls, name: str) -> None:
        cls._registry.pop(name, None)

    def transmit(self, sender: LockstepCanBus, msg: can.Message) -> None:
        # One stamped copy, shared by all receivers: python-can receivers treat messages as read-only.
        frame = can.Message(
            timestamp=self.time_source(),
            arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame,
            dlc=msg.dlc,
            data=bytes(msg.data),  # a copy: a sender may reuse and change its message after send()
            channel=self.name,
            check=False,
        )
        self.frames_sent += 1
        self.frames_by_id[msg.arbitration_id] += 1
        self.payload_bytes += msg.dlc
        for endpoint in self.endpoints:
            if endpoint is not sender or endpoint.receive_own_messages:
                endpoint.queue.append(frame)


class LockstepCanBus(can.BusABC):
    """One node's connection to a `LockstepCanChannel`. `recv` never blocks: with nothing queued it
    returns None at once, whatever the timeout, because nothing can arrive until the bench steps."""

    def __init__(self, channel: Any = "lockstep", receive_own_messages: bool = False, **kwargs: Any) -> None:
        self.channel_info = f"agv_lockstep channel '{channel}'"
        self._channel = LockstepCanChannel.get(str(channel))
        self.receive_own_messages = receive_own_messages
        self.queue: deque[can.Message] = deque()
        self._channel.endpoints.append(self)
        super().__init__(channel=channel, **kwargs)

    @property
    def wire(self) -> LockstepCanChannel:
        return self._channel

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._channel.transmit(self, msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        # BusABC.recv loops until its timeout runs out (forever for None): here nothing can arrive while
        # we wait, so take the first queued frame that passes the filters, or None at once.
        while self.queue:
            msg = self.queue.popleft()
            if self._matches_filters(msg):
                return msg
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.queue:
            return self.queue.popleft(), False
        return None, False

    def shutdown(self) -> None:
        if self in self._channel.endpoints:
            self._channel.endpoints.remove(self)
        super().shutdown()
