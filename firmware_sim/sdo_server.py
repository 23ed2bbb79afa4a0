"""Expedited SDO server (CiA 301): reads and writes of objects up to four bytes.

Segmented and block transfers are answered with an abort: every object of these nodes fits in an
expedited transfer, and a client that tries otherwise gets a clear code instead of silence.
"""

from __future__ import annotations

import struct
from collections.abc import Callable

from firmware_sim.object_store import ObjectStore, SdoAbortError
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

_HEADER = struct.Struct("<BHB")


class SdoServer:
    def __init__(self, store: ObjectStore, send_response: Callable[[bytes], None]) -> None:
        self._store = store
        self._send = send_response
        self.requests = 0
        self.aborts = 0

    def on_request(self, data: bytes) -> None:
        self.requests += 1
        if len(data) != 8:
            return  # not an SDO frame: CiA 301 requires DLC 8; a real server ignores it
        command, index, subindex = _HEADER.unpack_from(data)
        ccs = command >> 5
        try:
            if ccs == SDO_CCS_UPLOAD_INITIATE:
                value, size = self._store.read_for_sdo(index, subindex)
                n = 4 - size
                reply = (SDO_SCS_UPLOAD_RESPONSE << 5) | (n << 2) | SDO_EXPEDITED | SDO_SIZE_INDICATED
                self._send(_HEADER.pack(reply, index, subindex) + value + bytes(n))
            elif ccs == SDO_CCS_DOWNLOAD_INITIATE:
                if not command & SDO_EXPEDITED:
                    raise SdoAbortError(SdoAbortCode.COMMAND_SPECIFIER_INVALID)
                if command & SDO_SIZE_INDICATED:
                    size = 4 - ((command >> 2) & 0x3)
                else:  # e = 1, s = 0: the data set size is not indicated, the object's own size applies
                    size = self._store.entry(index, subindex).size
                self._store.write_from_sdo(index, subindex, data[4 : 4 + size])
                self._send(_HEADER.pack(SDO_SCS_DOWNLOAD_RESPONSE << 5, index, subindex) + bytes(4))
            elif ccs == SDO_CS_ABORT:
                return  # the client gave up; nothing to answer
            else:
                raise SdoAbortError(SdoAbortCode.COMMAND_SPECIFIER_INVALID)
        except SdoAbortError as abort:
            self.aborts += 1
            self._send(_HEADER.pack(SDO_CS_ABORT << 5, index, subindex) + struct.pack("<I", abort.code))
