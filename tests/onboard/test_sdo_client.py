"""The non-blocking expedited SDO client: framing (CiA 301 §7.2.4.3), one request in flight per node,
timeouts with retries, abort decoding, and round trips against the drive firmware's SDO server."""

from __future__ import annotations

import struct

import pytest

from firmware_sim.object_store import ObjectStore
from firmware_sim.sdo_server import SdoServer
from interfaces.can import layout
from interfaces.can.canopen_protocol import SdoAbortCode
from onboard.sdo_client import SdoClient

Result = tuple[bytes | None, str | None]


class Wire:
    """Captures what the client sends; `results` collects what each callback got."""

    def __init__(self) -> None:
        self.sent: list[tuple[int, bytes]] = []
        self.results: list[Result] = []

    def send(self, cob_id: int, data: bytes) -> None:
        self.sent.append((cob_id, data))

    def done(self, data: bytes | None, error: str | None) -> None:
        self.results.append((data, error))


@pytest.fixture
def wire() -> Wire:
    return Wire()


def _frame(command: int, index: int, subindex: int, data: bytes = bytes(4)) -> bytes:
    return struct.pack("<BHB", command, index, subindex) + data


# -- framing ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("size", "value", "signed", "command", "data"),
    [
        (1, 10, True, 0x2F, b"\x0a\x00\x00\x00"),  # n = 3 bytes without data
        (1, -2, True, 0x2F, b"\xfe\x00\x00\x00"),
        (2, 100, False, 0x2B, b"\x64\x00\x00\x00"),  # n = 2
        (3, 0x123456, False, 0x27, b"\x56\x34\x12\x00"),  # n = 1
        (4, 0x12345678, False, 0x23, b"\x78\x56\x34\x12"),  # n = 0
        (4, -1, True, 0x23, b"\xff\xff\xff\xff"),
    ],
)
def test_expedited_download_framing(wire: Wire, size: int, value: int, signed: bool, command: int,
                                    data: bytes) -> None:
    client = SdoClient(wire.send)
    client.write(3, 0x6072, 0, value, size, wire.done, signed=signed)
    assert wire.sent == []  # queued; nothing goes out before step
    client.step(0)
    assert wire.sent == [(layout.COB_SDO_RX_BASE + 3, bytes([command, 0x72, 0x60, 0x00]) + data)]
    # ccs = 1, e = 1, s = 1, n in bits 2-3
    assert command >> 5 == 1 and command & 0x03 == 0x03 and (command >> 2) & 0x03 == 4 - size
    assert client.on_response(3, _frame(0x60, 0x6072, 0)) is True
    assert wire.results == [(b"", None)]
    assert client.idle and client.transfers_done == 1


def test_upload_request_and_expedited_responses(wire: Wire) -> None:
    client = SdoClient(wire.send)
    for _ in range(4):
        client.read(2, 0x608F, 1, wire.done)
    client.step(0)
    assert wire.sent == [(0x602, bytes([0x40, 0x8F, 0x60, 0x01, 0, 0, 0, 0]))]
    responses = [
        (0x43, b"\x00\x40\x00\x00", b"\x00\x40\x00\x00"),  # 4 bytes, size indicated
        (0x4B, b"\x34\x12\xaa\xaa", b"\x34\x12"),  # 2 bytes: padding is not data
        (0x4F, b"\x07\xaa\xaa\xaa", b"\x07"),  # 1 byte
        (0x42, b"\x01\x02\x03\x04", b"\x01\x02\x03\x04"),  # size not indicated: all four
    ]
    for t, (command, payload, _) in enumerate(responses, start=1):
        assert client.on_response(2, _frame(command, 0x608F, 1, payload))
        client.step(t)
    assert wire.results == [(expected, None) for _, _, expected in responses]
    assert len(wire.sent) == 4 and client.idle and client.transfers_done == 4


def test_write_of_more_than_four_bytes_is_refused_at_once(wire: Wire) -> None:
    client = SdoClient(wire.send)
    with pytest.raises(ValueError, match="size 8"):
        client.write(1, 0x6072, 0, 1, 8, wire.done)
    with pytest.raises(ValueError, match="size 0"):
        client.write(1, 0x6072, 0, 0, 0, wire.done)
    assert client.idle


# -- flow -------------------------------------------------------------------------------------------
def test_one_request_in_flight_per_node(wire: Wire) -> None:
    client = SdoClient(wire.send)
    client.write(1, 0x1017, 0, 100, 2, wire.done)
    client.write(1, 0x6060, 0, 10, 1, wire.done, signed=True)
    client.read(1, 0x6076, 0, wire.done)
    client.read(2, 0x6076, 0, wire.done)
    client.step(0)
    assert [cob for cob, _ in wire.sent] == [0x601, 0x602]  # the first of each node, nodes in parallel
    client.step(5_000)
    assert len(wire.sent) == 2 and not client.idle  # no answer yet: nothing more
    assert client.on_response(1, _frame(0x60, 0x1017, 0))
    client.step(10_000)
    assert wire.sent[2] == (0x601, _frame(0x2F, 0x6060, 0, b"\x0a\x00\x00\x00"))
    assert len(wire.sent) == 3
    assert client.on_response(1, _frame(0x60, 0x6060, 0))
    assert client.on_response(2, _frame(0x43, 0x6076, 0, (10_000).to_bytes(4, "little")))
    client.step(15_000)
    assert wire.sent[3] == (0x601, _frame(0x40, 0x6076, 0))
    assert client.on_response(1, _frame(0x43, 0x6076, 0, (12_500).to_bytes(4, "little")))
    client.step(20_000)
    assert client.idle and len(wire.sent) == 4
    assert [r[0] for r in wire.results] == [b"", b"", (10_000).to_bytes(4, "little"), (12_500).to_bytes(4, "little")]


def test_timeout_with_retries_then_error(wire: Wire) -> None:
    client = SdoClient(wire.send, timeout_us=100_000, retries=2)
    client.read(4, 0x6076, 0, wire.done)
    client.write(4, 0x6072, 0, 1500, 2, wire.done)
    client.step(0)
    request = wire.sent[0]
    client.step(100_000)  # not yet: the timeout is "longer than"
    assert len(wire.sent) == 1
    client.step(100_001)
    client.step(150_000)
    client.step(200_002)
    assert wire.sent == [request] * 3 and wire.results == []
    client.step(300_003)
    assert wire.results == [(None, "node 4: SDO timeout after 3 attempts")]
    assert client.transfers_failed == 1 and client.transfers_done == 0
    # the queue goes on at once with the next request
    assert wire.sent[3] == (0x604, _frame(0x2B, 0x6072, 0, b"\xdc\x05\x00\x00"))
    # a late answer to the abandoned request answers nothing
    assert client.on_response(4, _frame(0x43, 0x6076, 0, bytes(4))) is False


def test_no_retries_fails_after_the_first_timeout(wire: Wire) -> None:
    client = SdoClient(wire.send, timeout_us=10, retries=0)
    client.read(1, 0x6076, 0, wire.done)
    client.step(0)
    client.step(11)
    assert len(wire.sent) == 1
    assert wire.results == [(None, "node 1: SDO timeout after 1 attempts")]


@pytest.mark.parametrize(
    ("code", "name"),
    [
        (SdoAbortCode.VALUE_RANGE_EXCEEDED, "VALUE_RANGE_EXCEEDED"),
        (SdoAbortCode.OBJECT_DOES_NOT_EXIST, "OBJECT_DOES_NOT_EXIST"),
        (SdoAbortCode.READ_ONLY, "READ_ONLY"),
        (0x12345678, "unknown"),
    ],
)
def test_abort_code_is_decoded(wire: Wire, code: int, name: str) -> None:
    client = SdoClient(wire.send)
    client.write(3, 0x6072, 0, 2500, 2, wire.done)
    client.step(0)
    assert client.on_response(3, _frame(0x80, 0x6072, 0, struct.pack("<I", code)))
    assert wire.results == [(None, f"node 3: SDO abort 0x{code:08X} ({name}) on 0x6072:0")]
    assert client.transfers_failed == 1 and client.idle


def test_responses_that_answer_nothing_in_flight_are_ignored(wire: Wire) -> None:
    client = SdoClient(wire.send)
    assert client.on_response(1, _frame(0x60, 0x6060, 0)) is False  # nothing in flight
    client.write(1, 0x6060, 0, 10, 1, wire.done, signed=True)
    client.step(0)
    assert client.on_response(1, _frame(0x60, 0x6061, 0)) is False  # another index
    assert client.on_response(1, _frame(0x60, 0x6060, 1)) is False  # another subindex
    assert client.on_response(1, _frame(0x80, 0x1017, 0, struct.pack("<I", SdoAbortCode.GENERAL_ERROR))) is False
    assert client.on_response(1, _frame(0x60, 0x6060, 0)[:7]) is False  # DLC 7
    assert client.on_response(2, _frame(0x60, 0x6060, 0)) is False  # another node
    assert wire.results == [] and not client.idle
    assert client.on_response(1, _frame(0x60, 0x6060, 0)) is True
    assert wire.results == [(b"", None)]


def test_unexpected_response_type_fails_the_transfer(wire: Wire) -> None:
    client = SdoClient(wire.send)
    client.write(1, 0x6060, 0, 10, 1, wire.done, signed=True)
    client.read(1, 0x6076, 0, wire.done)
    client.read(1, 0x6077, 0, wire.done)
    client.step(0)
    assert client.on_response(1, _frame(0x43, 0x6060, 0))  # an upload answer to a download
    client.step(1)
    assert client.on_response(1, _frame(0x60, 0x6076, 0))  # a download answer to an upload
    client.step(2)
    assert client.on_response(1, _frame(0x41, 0x6077, 0, (4).to_bytes(4, "little")))  # segmented upload
    assert wire.results == [
        (None, "node 1: unexpected SDO response 0x43 on 0x6060:0"),
        (None, "node 1: unexpected SDO response 0x60 on 0x6076:0"),
        (None, "node 1: unexpected SDO response 0x41 on 0x6077:0"),
    ]
    assert client.transfers_failed == 3 and client.idle


# -- against the firmware's server ------------------------------------------------------------------
class ServerLoop:
    """Client and one drive's SdoServer over a perfect wire: a request is answered before the next step."""

    def __init__(self) -> None:
        self.store = ObjectStore(layout.drive_object_dictionary(1))
        self._answers: list[bytes] = []
        self.server = SdoServer(self.store, self._answers.append)
        self.client = SdoClient(self._send)
        self.results: list[Result] = []

    def _send(self, cob_id: int, data: bytes) -> None:
        assert cob_id == layout.COB_SDO_RX_BASE + 1
        self.server.on_request(data)

    def done(self, data: bytes | None, error: str | None) -> None:
        self.results.append((data, error))

    def run(self) -> None:
        t = 0
        while not self.client.idle:
            self.client.step(t)
            for answer in self._answers:
                assert self.client.on_response(1, answer)
            self._answers.clear()
            t += 5_000


def test_round_trips_with_the_drive_sdo_server() -> None:
    loop = ServerLoop()
    c = loop.client
    c.write(1, 0x1017, 0, 100, 2, loop.done)  # UNSIGNED16
    c.write(1, 0x6060, 0, -3, 1, loop.done, signed=True)  # INTEGER8
    c.write(1, 0x6072, 0, 1500, 2, loop.done)
    c.write(1, 0x608F, 1, 4096, 4, loop.done)  # UNSIGNED32
    c.read(1, 0x6060, 0, loop.done)
    c.read(1, 0x608F, 1, loop.done)
    c.read(1, 0x6076, 0, loop.done)
    loop.run()
    assert loop.results == [
        (b"", None), (b"", None), (b"", None), (b"", None),
        (b"\xfd", None), ((4096).to_bytes(4, "little"), None), ((10_000).to_bytes(4, "little"), None),
    ]
    assert (loop.store[(0x1017, 0)], loop.store[(0x6060, 0)], loop.store[(0x6072, 0)]) == (100, -3, 1500)


def test_server_aborts_reach_the_callback() -> None:
    loop = ServerLoop()
    c = loop.client
    c.write(1, 0x6041, 0, 0, 2, loop.done)  # statusword: read only
    c.write(1, 0x6072, 0, 1000, 4, loop.done)  # UNSIGNED16 written with four bytes
    c.read(1, 0x2000, 0, loop.done)  # no such object
    c.read(1, 0x608F, 7, loop.done)  # no such subindex
    loop.run()
    assert [e for _, e in loop.results] == [
        "node 1: SDO abort 0x06010002 (READ_ONLY) on 0x6041:0",
        "node 1: SDO abort 0x06070010 (LENGTH_MISMATCH) on 0x6072:0",
        "node 1: SDO abort 0x06020000 (OBJECT_DOES_NOT_EXIST) on 0x2000:0",
        "node 1: SDO abort 0x06090011 (SUBINDEX_DOES_NOT_EXIST) on 0x608F:7",
    ]
    assert loop.client.transfers_failed == 4 and loop.server.aborts == 4
