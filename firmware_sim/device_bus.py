"""The firmware side of one AGV's bus: the nodes share one python-can endpoint, as nodes on a wire.

Each node subscribes the COB-IDs it listens to; `step` delivers every queued frame in arrival order,
then lets each node run its timers. Frames nobody listens to are counted (a real node ignores them).
A bench can mute identifiers (`mute`): a node whose transceiver died keeps running but nothing it
sends reaches the wire.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import can

FrameHandler = Callable[[bytes, int], None]  # (data, now_us)


class FirmwareNode(Protocol):
    name: str

    def attach(self, bus: DeviceBus) -> None:
        """Subscribe to COB-IDs and keep the bus to send on."""
        ...

    def tick(self, now_us: int) -> None:
        """Periodic work of the node's own firmware (heartbeats, sampling)."""
        ...


class DeviceBus:
    def __init__(self, bus: can.BusABC) -> None:
        self._bus = bus
        self._handlers: dict[int, list[FrameHandler]] = {}
        self.nodes: list[FirmwareNode] = []
        self.frames_received = 0
        self.frames_unhandled = 0
        self.muted_ids: frozenset[int] = frozenset()
        self.frames_muted = 0

    def add(self, node: FirmwareNode) -> None:
        self.nodes.append(node)
        node.attach(self)

    def subscribe(self, cob_id: int, handler: FrameHandler) -> None:
        self._handlers.setdefault(cob_id, []).append(handler)

    def mute(self, cob_ids: frozenset[int]) -> None:
        self.muted_ids = self.muted_ids | cob_ids

    def unmute(self, cob_ids: frozenset[int]) -> None:
        self.muted_ids = self.muted_ids - cob_ids

    def send(self, cob_id: int, data: bytes) -> None:
        if cob_id in self.muted_ids:
            self.frames_muted += 1
            return
        self._bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False, check=False))

    def close(self) -> None:
        self._bus.shutdown()

    def step(self, now_us: int) -> None:
        recv = self._bus.recv
        while (msg := recv(0.0)) is not None:
            self.frames_received += 1
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                self.frames_unhandled += 1
                continue
            handlers = self._handlers.get(msg.arbitration_id)
            if not handlers:
                self.frames_unhandled += 1
                continue
            data = bytes(msg.data)
            for handler in handlers:
                handler(data, now_us)
        for node in self.nodes:
            node.tick(now_us)
