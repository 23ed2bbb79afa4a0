"""Non-blocking expedited SDO client (CiA 301).

The canopen library's client blocks on a queue until the answer arrives; in a lockstep bench the
answer only arrives once the bench steps the drive, so the master keeps one request in flight per
node and hears the answer through `on_response` on a later step.
"""

from __future__ import annotations

import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from interfaces.can.canopen_protocol import (
    SDO_CCS_DOWNLOAD_INITIATE,
    SDO_CCS_UPLOAD_INITIATE,
    SDO_CS_ABORT,
    SDO_EXPEDITED,
    SDO_SCS_DOWNLOAD_RESPONSE,
    SDO_SCS_UPLOAD_RESPONSE,
    SDO_SIZE_INDICATED,
    SdoAbortCode,
)
from interfaces.can.layout import COB_SDO_RX_BASE

_HEADER = struct.Struct("<BHB")

SdoCallback = Callable[[bytes | None, str | None], None]  # (data of an upload, error)


@dataclass
class _Request:
    node_id: int
    index: int
    subindex: int
    payload: bytes | None  # None: upload (read)
    on_done: SdoCallback
    attempts: int = 0
    sent_us: int = 0


class SdoClient:
    def __init__(self, send: Callable[[int, bytes], None], timeout_us: int = 100_000, retries: int = 2) -> None:
        self._send = send
        self.timeout_us = timeout_us
        self.retries = retries
        self._queues: dict[int, deque[_Request]] = {}
        self._in_flight: dict[int, _Request] = {}
        self.transfers_done = 0
        self.transfers_failed = 0

    def write(self, node_id: int, index: int, subindex: int, value: int, size: int, on_done: SdoCallback,
              signed: bool = False) -> None:
        if not 1 <= size <= 4:
            # An expedited download carries 1 to 4 bytes; more would build a corrupt command byte later.
            raise ValueError(f"expedited SDO download of 0x{index:04X}:{subindex}: size {size}, expected 1 to 4")
        payload = value.to_bytes(size, "little", signed=signed)
        self._queues.setdefault(node_id, deque()).append(_Request(node_id, index, subindex, payload, on_done))

    def read(self, node_id: int, index: int, subindex: int, on_done: SdoCallback) -> None:
        self._queues.setdefault(node_id, deque()).append(_Request(node_id, index, subindex, None, on_done))

    @property
    def idle(self) -> bool:
        return not self._in_flight and not any(self._queues.values())

    def step(self, now_us: int) -> None:
        for node_id in sorted(self._queues):
            request = self._in_flight.get(node_id)
            if request is not None and now_us - request.sent_us > self.timeout_us:
                if request.attempts > self.retries:
                    del self._in_flight[node_id]
                    self._finish(request, None, f"SDO timeout after {request.attempts} attempts")
                else:
                    self._transmit(request, now_us)
            if node_id not in self._in_flight and self._queues[node_id]:
                self._transmit(self._queues[node_id].popleft(), now_us)

    def _transmit(self, request: _Request, now_us: int) -> None:
        request.attempts += 1
        request.sent_us = now_us
        self._in_flight[request.node_id] = request
        if request.payload is None:
            command = SDO_CCS_UPLOAD_INITIATE << 5
            data = b"\x00\x00\x00\x00"
        else:
            n = 4 - len(request.payload)
            command = (SDO_CCS_DOWNLOAD_INITIATE << 5) | (n << 2) | SDO_EXPEDITED | SDO_SIZE_INDICATED
            data = request.payload + bytes(n)
        self._send(COB_SDO_RX_BASE + request.node_id, _HEADER.pack(command, request.index, request.subindex) + data)

    def on_response(self, node_id: int, data: bytes) -> bool:
        """A frame from 0x580 + node_id. Returns False for a frame that answers nothing in flight."""
        request = self._in_flight.get(node_id)
        if request is None or len(data) != 8:
            return False
        command, index, subindex = _HEADER.unpack_from(data)
        if (index, subindex) != (request.index, request.subindex):
            return False
        del self._in_flight[node_id]
        scs = command >> 5
        if scs == SDO_CS_ABORT:
            code = struct.unpack_from("<I", data, 4)[0]
            try:
                name = SdoAbortCode(code).name
            except ValueError:
                name = "unknown"
            self._finish(request, None, f"SDO abort 0x{code:08X} ({name}) on 0x{index:04X}:{subindex}")
        elif request.payload is None and scs == SDO_SCS_UPLOAD_RESPONSE and command & SDO_EXPEDITED:
            size = 4 - ((command >> 2) & 0x3) if command & SDO_SIZE_INDICATED else 4
            self._finish(request, data[4 : 4 + size], None)
        elif request.payload is not None and scs == SDO_SCS_DOWNLOAD_RESPONSE:
            self._finish(request, b"", None)
        else:
            self._finish(request, None, f"unexpected SDO response 0x{command:02X} on 0x{index:04X}:{subindex}")
        return True

    def _finish(self, request: _Request, data: bytes | None, error: str | None) -> None:
        if error is None:
            self.transfers_done += 1
        else:
            self.transfers_failed += 1
        request.on_done(data, f"node {request.node_id}: {error}" if error else None)
