"""CAN between processes over TCP on loopback, as a python-can interface (`interface="agv_tcp"`).

A `TcpCanHub` is the wire: every client connected to the same hub and bus name receives every other
client's frames (not its own), in the order the hub read them. `agv plant serve` hosts one; any process
joins with

    bus = can.Bus(interface="agv_tcp", channel="127.0.0.1:29536/agv1")   # host:port[/bus name]

Only loopback addresses are accepted unless the caller passes `allow_remote=True`: the hub has no
authentication, so it must not be reachable from the network by accident.

Wire format (little endian). A connection opens with a hello, `b"AGVT"`, version (u8), name length
(u8), the bus name (UTF-8). Then frames: magic 0xA5 (u8), flags (u8: 1 extended id, 2 remote, 4 error
frame), dlc (u8, 0..8), identifier (u32), the sender's timestamp (f64, time.time() seconds), then
dlc data bytes (none for a remote frame): 15 to 23 bytes a frame. A byte stream that breaks this
(wrong magic, unknown flags, dlc above 8, an identifier too wide) is garbage: its bytes are counted and
the connection is closed, on either side. Receivers stamp each frame with their own time.time() on
arrival (or, with `timestamps="sender"`, with the sender's: a simulated plant that runs behind the wall
clock hands each frame to its firmware at the simulated instant it was sent, `hil.realtime.SendTimeGate`);
the sender's timestamp gives the per-identifier latency (`bus_report`), meaningful where the two
processes share a clock (one host).
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import json
import logging
import os
import selectors
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

log = logging.getLogger(__name__)

HELLO_MAGIC = b"AGVT"
PROTOCOL_VERSION = 1
FRAME_MAGIC = 0xA5
FLAG_EXTENDED, FLAG_REMOTE, FLAG_ERROR = 0x01, 0x02, 0x04
_KNOWN_FLAGS = FLAG_EXTENDED | FLAG_REMOTE | FLAG_ERROR
_HEADER = struct.Struct("<BBBId")  # magic, flags, dlc, identifier, sender timestamp
HEADER_BYTES = _HEADER.size  # 15
MAX_FRAME_BYTES = HEADER_BYTES + 8
_STANDARD_ID_MAX, _EXTENDED_ID_MAX = 0x7FF, 0x1FFF_FFFF
MAX_NAME_BYTES = 64
HUB_CLIENT_BUFFER_BYTES = 1 << 20  # a client this far behind (not reading) is dropped, not waited for
LATENCY_SAMPLES_PER_ID = 20_000  # the most recent frames per identifier kept for the latency report
DEFAULT_SEND_TIMEOUT_S = 0.1


class FrameError(ValueError):
    """Bytes on the socket that are not a frame of this protocol."""


def encode_frame(msg: can.Message, timestamp_s: float | None = None) -> bytes:
    flags = ((FLAG_EXTENDED if msg.is_extended_id else 0) | (FLAG_REMOTE if msg.is_remote_frame else 0)
             | (FLAG_ERROR if msg.is_error_frame else 0))
    dlc = msg.dlc
    data = b"" if msg.is_remote_frame else bytes(msg.data[:dlc])
    if not 0 <= dlc <= 8 or len(data) != (0 if msg.is_remote_frame else dlc):
        raise ValueError(f"agv_tcp carries classic CAN frames of 0..8 bytes, got dlc {dlc} with {len(msg.data)} bytes")
    ts = time.time() if timestamp_s is None else timestamp_s
    return _HEADER.pack(FRAME_MAGIC, flags, dlc, msg.arbitration_id, ts) + data


def frame_length(buf: bytes | bytearray | memoryview, offset: int = 0) -> int | None:
    """The length of the frame starting at `offset`, None if its header is not all there yet; raises
    FrameError for bytes that cannot start a frame."""
    if len(buf) - offset < HEADER_BYTES:
        if len(buf) > offset and buf[offset] != FRAME_MAGIC:
            raise FrameError(f"byte 0x{buf[offset]:02x} where a frame must start (0x{FRAME_MAGIC:02x})")
        return None
    magic, flags, dlc, arbitration_id, _ts = _HEADER.unpack_from(buf, offset)
    if magic != FRAME_MAGIC:
        raise FrameError(f"byte 0x{magic:02x} where a frame must start (0x{FRAME_MAGIC:02x})")
    if flags & ~_KNOWN_FLAGS or dlc > 8:
        raise FrameError(f"flags 0x{flags:02x}, dlc {dlc}: not a classic CAN frame")
    if arbitration_id > (_EXTENDED_ID_MAX if flags & FLAG_EXTENDED else _STANDARD_ID_MAX):
        raise FrameError(f"identifier 0x{arbitration_id:x} too wide for its format")
    return HEADER_BYTES + (0 if flags & FLAG_REMOTE else dlc)


def decode_frame(buf: bytes | bytearray | memoryview, offset: int, receive_time_s: float,
                 channel: str) -> tuple[can.Message, float]:
    """The message (stamped with `receive_time_s`) and the sender's timestamp; the frame must be whole."""
    _magic, flags, dlc, arbitration_id, sent_s = _HEADER.unpack_from(buf, offset)
    remote = bool(flags & FLAG_REMOTE)
    start = offset + HEADER_BYTES
    data = b"" if remote else bytes(buf[start:start + dlc])
    msg = can.Message(timestamp=receive_time_s, arbitration_id=arbitration_id,
                      is_extended_id=bool(flags & FLAG_EXTENDED), is_remote_frame=remote,
                      is_error_frame=bool(flags & FLAG_ERROR), dlc=dlc, data=data, channel=channel, check=False)
    return msg, sent_s


def hello(name: str) -> bytes:
    raw = name.encode("utf-8")
    if len(raw) > MAX_NAME_BYTES:
        raise ValueError(f"bus name {name!r} longer than {MAX_NAME_BYTES} bytes")
    return HELLO_MAGIC + bytes((PROTOCOL_VERSION, len(raw))) + raw


def parse_channel(channel: str) -> tuple[str, int, str]:
    """'host:port[/name]' -> (host, port, name)."""
    address, _, name = str(channel).partition("/")
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"agv_tcp channel {channel!r}: expected host:port[/bus name], e.g. 127.0.0.1:29536/agv1")
    return host, int(port), name


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


# -------------------------------------------------------------------------------------------------
# the hub


@dataclass
class _Peer:
    sock: socket.socket
    address: str
    name: str | None = None  # None until its hello has arrived
    inbuf: bytearray = field(default_factory=bytearray)
    outbuf: bytearray = field(default_factory=bytearray)
    frames_in: int = 0


@dataclass
class HubStats:
    clients_accepted: int = 0
    clients_dropped: int = 0  # closed for garbage, a slow reader or a socket error (not a clean goodbye)
    clients_disconnected: int = 0  # the peer closed its end
    frames_forwarded: int = 0  # frames read (each goes to every other client of its bus)
    garbage_bytes: int = 0
    garbage_connections: int = 0


class TcpCanHub:
    """The wire between the clients of each bus name: one thread, one selector, non-blocking sockets.
    A client that disconnects is dropped at once; one that sends garbage, or falls more than
    HUB_CLIENT_BUFFER_BYTES behind in reading, is closed."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, allow_remote: bool = False) -> None:
        if not allow_remote and not is_loopback(host):
            raise ValueError(f"agv_tcp hub on {host!r}: only loopback addresses unless allow_remote=True")
        self._listener = socket.create_server((host, port))
        self._listener.setblocking(False)
        self.host = host
        self.port: int = self._listener.getsockname()[1]
        self.stats = HubStats()
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listener, selectors.EVENT_READ, None)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._selector.register(self._wake_r, selectors.EVENT_READ, None)
        self._peers: dict[int, _Peer] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=f"agv-tcp-hub:{self.port}", daemon=True)

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    def channel(self, name: str = "") -> str:
        return f"{self.address}/{name}" if name else self.address

    def start(self) -> TcpCanHub:
        self._thread.start()
        return self

    def clients(self) -> dict[str, int]:
        """Bus name -> clients connected now (a snapshot; the hub thread owns the table)."""
        out: dict[str, int] = {}
        for peer in list(self._peers.values()):
            if peer.name is not None:
                out[peer.name] = out.get(peer.name, 0) + 1
        return out

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for peer in list(self._peers.values()):
            peer.sock.close()
        self._peers.clear()
        self._selector.close()
        for s in (self._listener, self._wake_r, self._wake_w):
            s.close()

    def __enter__(self) -> TcpCanHub:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- the hub thread --------------------------------------------------------------------------------
    def _serve(self) -> None:
        while not self._stop.is_set():
            for key, events in self._selector.select(timeout=0.5):
                sock = key.fileobj
                if sock is self._listener:
                    self._accept()
                elif sock is self._wake_r:
                    continue
                else:
                    peer = self._peers.get(key.fd)
                    if peer is None:
                        continue
                    if events & selectors.EVENT_READ:
                        self._read(peer)
                    if events & selectors.EVENT_WRITE and key.fd in self._peers:
                        self._flush(peer)

    def _accept(self) -> None:
        try:
            sock, address = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        peer = _Peer(sock, f"{address[0]}:{address[1]}")
        self._peers[sock.fileno()] = peer
        self._selector.register(sock, selectors.EVENT_READ, None)
        self.stats.clients_accepted += 1

    def _drop(self, peer: _Peer, why: str, clean: bool = False) -> None:
        fd = peer.sock.fileno()
        if fd in self._peers:
            del self._peers[fd]
            self._selector.unregister(peer.sock)
        peer.sock.close()
        if clean:
            self.stats.clients_disconnected += 1
        else:
            self.stats.clients_dropped += 1
        log.info("agv_tcp hub %s: client %s (bus %r) %s", self.address, peer.address, peer.name, why)

    def _read(self, peer: _Peer) -> None:
        try:
            chunk = peer.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(peer, f"socket error: {exc}")
            return
        if not chunk:
            self._drop(peer, "disconnected", clean=True)
            return
        peer.inbuf += chunk
        try:
            if peer.name is None and not self._read_hello(peer):
                return
            self._forward_frames(peer)
        except FrameError as exc:
            self.stats.garbage_bytes += len(peer.inbuf)
            self.stats.garbage_connections += 1
            self._drop(peer, f"sent garbage ({exc}); {len(peer.inbuf)} bytes discarded")

    def _read_hello(self, peer: _Peer) -> bool:
        buf = peer.inbuf
        head = len(HELLO_MAGIC) + 2
        if bytes(buf[:len(HELLO_MAGIC)]) != HELLO_MAGIC[:len(buf)]:
            raise FrameError("connection does not open with the agv_tcp hello")
        if len(buf) < head:
            return False
        if buf[len(HELLO_MAGIC)] != PROTOCOL_VERSION:
            raise FrameError(f"protocol version {buf[len(HELLO_MAGIC)]}, this hub speaks {PROTOCOL_VERSION}")
        size = buf[len(HELLO_MAGIC) + 1]
        if size > MAX_NAME_BYTES:
            raise FrameError(f"bus name of {size} bytes")
        if len(buf) < head + size:
            return False
        try:
            peer.name = bytes(buf[head:head + size]).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise FrameError(f"bus name is not UTF-8: {exc}") from None
        del buf[:head + size]
        return True

    def _forward_frames(self, peer: _Peer) -> None:
        buf = peer.inbuf
        offset = 0
        error: FrameError | None = None
        try:
            while (n := frame_length(buf, offset)) is not None and len(buf) - offset >= n:
                offset += n
                peer.frames_in += 1
                self.stats.frames_forwarded += 1
        except FrameError as exc:
            error = exc  # the whole frames before the garbage still go out
        frames = bytes(buf[:offset])
        del buf[:offset]
        if frames:
            self._broadcast(peer, frames)
        if error is not None:
            raise error

    def _broadcast(self, peer: _Peer, frames: bytes) -> None:
        for other in list(self._peers.values()):
            if other is peer or other.name != peer.name:
                continue
            had_pending = bool(other.outbuf)
            other.outbuf += frames
            if len(other.outbuf) > HUB_CLIENT_BUFFER_BYTES:
                self._drop(other, f"fell {len(other.outbuf)} bytes behind")
            elif not had_pending:
                self._flush(other)

    def _flush(self, peer: _Peer) -> None:
        try:
            sent = peer.sock.send(peer.outbuf)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            self._drop(peer, f"socket error: {exc}")
            return
        del peer.outbuf[:sent]
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if peer.outbuf else 0)
        self._selector.modify(peer.sock, events, None)


# -------------------------------------------------------------------------------------------------
# the client bus


class TcpCanBus(can.BusABC):
    """One node's connection to a `TcpCanHub`. `recv(timeout)` waits on the socket up to the timeout
    (0: only what has arrived; None: for ever). After the hub is gone, `send` and `recv` raise
    can.CanOperationError (once every frame that arrived before has been read)."""

    def __init__(self, channel: Any, can_filters: Any = None, *, allow_remote: bool = False,
                 connect_timeout_s: float = 2.0, send_timeout_s: float = DEFAULT_SEND_TIMEOUT_S,
                 timestamps: str = "arrival", **kwargs: Any) -> None:
        host, port, name = parse_channel(str(channel))
        if timestamps not in ("arrival", "sender"):
            raise can.CanInitializationError(f"agv_tcp timestamps={timestamps!r}: 'arrival' or 'sender'")
        self._sender_timestamps = timestamps == "sender"
        if not allow_remote and not is_loopback(host):
            raise can.CanInitializationError(
                f"agv_tcp channel {channel!r}: only loopback hosts unless allow_remote=True (the hub has no "
                "authentication)")
        self.channel_info = f"agv_tcp {host}:{port} bus '{name}'"
        self._channel_name = str(channel)
        self.send_timeout_s = send_timeout_s
        try:
            sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        except OSError as exc:
            raise can.CanInitializationError(f"agv_tcp: no hub at {host}:{port} ({exc})") from exc
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(connect_timeout_s)
        sock.sendall(hello(name))
        sock.setblocking(False)
        self._sock = sock
        self._buf = bytearray()
        self._closed_reason: str | None = None
        self.frames_sent = 0
        self.frames_received = 0
        self.garbage_bytes = 0
        self._latency_us: dict[tuple[int, bool], deque[float]] = {}
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    def fileno(self) -> int:
        return self._sock.fileno()

    @property
    def connected(self) -> bool:
        return self._closed_reason is None

    def _lost(self, reason: str) -> None:
        if self._closed_reason is None:
            self._closed_reason = reason
            self._sock.close()

    def _pump(self) -> None:
        """Read what the socket holds now, without waiting; notes the hub's end."""
        if self._closed_reason is not None:
            return
        while True:
            try:
                chunk = self._sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self._lost(f"socket error: {exc}")
                return
            if not chunk:
                self._lost("the hub closed the connection")
                return
            self._buf += chunk

    def _next_frame(self) -> can.Message | None:
        buf = self._buf
        try:
            n = frame_length(buf)
        except FrameError as exc:
            self.garbage_bytes += len(buf)
            buf.clear()
            self._lost(f"garbage from the hub ({exc})")
            raise can.CanOperationError(f"{self.channel_info}: {self._closed_reason}") from exc
        if n is None or len(buf) < n:
            return None
        now_s = time.time()
        msg, sent_s = decode_frame(buf, 0, now_s, self._channel_name)
        del buf[:n]
        self.frames_received += 1
        key = (msg.arbitration_id, msg.is_extended_id)
        samples = self._latency_us.get(key)
        if samples is None:
            samples = self._latency_us[key] = deque(maxlen=LATENCY_SAMPLES_PER_ID)
        samples.append((now_s - sent_s) * 1e6)
        if self._sender_timestamps:
            msg.timestamp = sent_s
        return msg

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            msg = self._next_frame()
            if msg is not None:
                return msg, False
            if self._closed_reason is not None:
                raise can.CanOperationError(f"{self.channel_info}: {self._closed_reason}")
            wait_s = None if deadline is None else deadline - time.monotonic()
            if wait_s is not None and wait_s <= 0:
                self._pump()
                msg = self._next_frame()
                return msg, False
            selectors_ready = _wait_readable(self._sock, wait_s)
            if not selectors_ready:
                return None, False
            self._pump()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._pump()  # a hub that has gone shows as the end of its stream
        if self._closed_reason is not None:
            raise can.CanOperationError(f"{self.channel_info}: cannot send, {self._closed_reason}")
        data = memoryview(encode_frame(msg))
        limit_s = self.send_timeout_s if timeout is None else timeout
        deadline = time.monotonic() + limit_s
        started = False
        while data:
            try:
                sent = self._sock.send(data)
            except (BlockingIOError, InterruptedError):
                sent = 0
            except OSError as exc:
                self._lost(f"socket error: {exc}")
                raise can.CanOperationError(f"{self.channel_info}: cannot send, {self._closed_reason}") from exc
            started = started or sent > 0
            data = data[sent:]
            if data:
                remaining = deadline - time.monotonic()
                if remaining <= 0 and not started:  # nothing of it went out: the stream is still whole
                    raise can.CanOperationError(f"{self.channel_info}: transmit buffer full for {limit_s} s")
                # Part of the frame is out: finish it (a few bytes), or the stream would be garbage.
                _wait_writable(self._sock, max(remaining, 0.01))
        self.frames_sent += 1

    def clear_latency(self) -> None:
        """Forget the latency samples so far (e.g. of frames that queued while the receiver was starting)."""
        self._latency_us.clear()

    def bus_report(self) -> dict[str, Any]:
        """Frames both ways, garbage, and per identifier the latency from the sender's send() to this
        end's read (the last LATENCY_SAMPLES_PER_ID frames), in the keys of the SIL bench's can_bus."""
        per_id: dict[str, dict[str, Any]] = {}
        for (arbitration_id, extended), samples in sorted(self._latency_us.items()):
            name = f"0x{arbitration_id:08x}" if extended else f"0x{arbitration_id:03x}"
            s = np.fromiter(samples, dtype=float, count=len(samples))
            per_id[name] = {"count": int(s.size), "p50_us": round(float(np.percentile(s, 50)), 1),
                            "p99_us": round(float(np.percentile(s, 99)), 1), "max_us": round(float(s.max()), 1)}
        return {"interface": "agv_tcp", "channel": self._channel_name, "bitrate_bit_s": None,
                "frames": self.frames_sent, "frames_received": self.frames_received,
                "garbage_bytes": self.garbage_bytes, "connected": self.connected,
                "latency": "sender send() to receiver read, wall clock", "per_id": per_id}

    def shutdown(self) -> None:
        if self._closed_reason is None:
            self._closed_reason = "shut down"
            self._sock.close()
        super().shutdown()

    @staticmethod
    def _detect_available_configs() -> list[Any]:
        return []  # a hub's address is not discoverable


def _wait_readable(sock: socket.socket, timeout_s: float | None) -> bool:
    with selectors.DefaultSelector() as sel:
        sel.register(sock, selectors.EVENT_READ)
        return bool(sel.select(timeout_s))


def _wait_writable(sock: socket.socket, timeout_s: float) -> None:
    with selectors.DefaultSelector() as sel:
        sel.register(sock, selectors.EVENT_WRITE)
        sel.select(timeout_s)


# -------------------------------------------------------------------------------------------------
# the hub as a process of its own


class HubProcess:
    """A `TcpCanHub` in a child process (`python -m interfaces.can.tcp_bus`): the hub then never waits for
    the GIL of a process that steps a plant (a thread waiting for the GIL waits up to the switch interval,
    5 ms by default, while the frames it should forward age). `stats()` after `close()` holds the hub's
    counters, which the child prints as JSON on SIGTERM."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, allow_remote: bool = False,
                 rt_priority: int = 0, start_timeout_s: float = 10.0) -> None:
        if not allow_remote and not is_loopback(host):
            raise ValueError(f"agv_tcp hub on {host!r}: only loopback addresses unless allow_remote=True")
        args = [sys.executable, "-m", "interfaces.can.tcp_bus", "--listen", f"{host}:{port}",
                "--rt-priority", str(rt_priority)]
        if allow_remote:
            args.append("--allow-remote")
        self._proc = subprocess.Popen(args, stdout=subprocess.PIPE, text=True)
        assert self._proc.stdout is not None
        ready = _read_line(self._proc.stdout, start_timeout_s)
        if not ready.startswith("agv_tcp hub "):
            self._proc.kill()
            raise can.CanInitializationError(f"agv_tcp hub process did not start: {ready!r}")
        self.address = ready.split()[2]
        self.host, _, port_text = self.address.rpartition(":")
        self.port = int(port_text)
        self._stats: dict[str, Any] = {}

    def channel(self, name: str = "") -> str:
        return f"{self.address}/{name}" if name else self.address

    def stats(self) -> dict[str, Any]:
        return dict(self._stats)

    def close(self) -> None:
        if self._proc.poll() is None:
            self._proc.send_signal(signal.SIGTERM)
            try:
                out, _ = self._proc.communicate(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                out, _ = self._proc.communicate()
            for line in out.splitlines():
                if line.startswith("{"):
                    self._stats = json.loads(line)


def _read_line(stream: Any, timeout_s: float) -> str:
    with selectors.DefaultSelector() as sel:
        sel.register(stream, selectors.EVENT_READ)
        if not sel.select(timeout_s):
            return ""
    return str(stream.readline()).strip()


def main(argv: list[str] | None = None) -> int:
    """`python -m interfaces.can.tcp_bus --listen 127.0.0.1:29536`: a hub until SIGINT/SIGTERM; prints
    `agv_tcp hub HOST:PORT` when it listens and its counters as JSON when it stops."""
    parser = argparse.ArgumentParser(description="agv_tcp CAN hub")
    parser.add_argument("--listen", default="127.0.0.1:0", help="host:port (port 0: any free one)")
    parser.add_argument("--allow-remote", action="store_true", help="listen on a non-loopback address")
    parser.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority (0: normal)")
    args = parser.parse_args(argv)
    host, _, port = args.listen.rpartition(":")
    if args.rt_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
        except (PermissionError, OSError) as exc:
            log.warning("agv_tcp hub: SCHED_FIFO refused (%s)", exc)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda _s, _f: stop.set())
    hub = TcpCanHub(host, int(port), allow_remote=args.allow_remote).start()
    print(f"agv_tcp hub {hub.address}", flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        hub.close()
        print(json.dumps({"address": hub.address, **vars(hub.stats)}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
