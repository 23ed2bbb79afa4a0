"""MCAP recording of a bench run, with schemas Foxglove opens.

What a run records (`agv sil run --mcap FILE`; JSON message encoding, `jsonschema` schemas):

- `/<agv>/can` (`agv.CanFrame`): every frame delivered on the AGV's channel: id, dlc, data, arrival
  time, direction (`tx`: sent by the onboard computer, `rx`: sent by a device, received onboard);
- `/<agv>/ground_truth`, `/<agv>/ekf/pose` (`foxglove.PoseInFrame`): the chassis pose in the plant and
  the onboard EKF's estimate, 50 Hz; `/<agv>/ekf/covariance` (`agv.EkfCovarianceDiagonal`): the
  diagonal of the EKF's covariance; `/tf` (`foxglove.FrameTransform`): world -> `<agv>` for the 3D panel;
- `/<agv>/rate_groups` (`agv.RateGroupRun`): one message per onboard rate-group run, its execution time
  (the onboard timer's, wall clock), its CPU time and its wall-clock start;
- `/vda5050/<agv>/<topic>` (`vda5050.<topic>`, the official schema): every VDA 5050 message published;
- `/zenoh/received` (`agv.ZenohDelivery`): each delivery of one to a subscriber, publish and receive time;
- `/<agv>/nav_inference` (`agv.PolicyInference`): each inference of the learned navigation policy
  (onboard/nav_node.py), its wall-clock time (observation and actor together) and whether it met the budget.

Times: log time is nanoseconds since the Unix epoch of the run's own clock. A lockstep run's clock is
simulated: its time 0 is `SIM_EPOCH_UTC` (2026-01-01T00:00:00Z), as in its VDA 5050 timestamps, so
Foxglove shows the same instants as the messages. Metadata `agv.run` names the clock and the origin;
attachment `summary.json` holds the run's summary when the recorder is closed with one.

Real time (`McapRecorder.realtime`: `agv plant serve --mcap`, `agv onboard run --mcap`, the bench's Zenoh
observer): one file per process, the same channels and schemas, clock "wall". CAN frames and VDA 5050
messages are stamped with the host's CLOCK_REALTIME (time.time_ns) where the process sends or receives
them, so that files of one host's processes line up: `agv profile` merges them and takes a frame's
latency as receive time in one file minus send time in the other. `/<agv>/can` in the plant's file holds
what the plant saw: `rx` frames (sent by a device) at their send time, `tx` frames (the onboard
computer's) at their arrival; in the onboard file the reverse. Rate groups are on the onboard process's
real-time clock (`hil.realtime.RealtimeClock`), mapped to the Unix epoch once when recording begins.

The recorder only observes: it reads the components and wraps the queues and inboxes it taps
without changing what passes through them, so a recorded run is the same run (a test checks the
summary with and without recording).
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import math
import multiprocessing
import os
import socket
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable
from importlib import resources
from multiprocessing.connection import Connection
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import can
from mcap.writer import CompressionType, Writer

from interfaces.transport import SIM_EPOCH_UTC, Inbox, LivelinessWatch, Outlet, Received, Token, Transport
from interfaces.vda5050 import Topic

if TYPE_CHECKING:  # types only: the writer process imports this module and needs none of them
    from hil.lockstep_transport import LockstepLedger
    from hil.scenario import Scenario
    from onboard.vehicle_computer import OnboardComputer

log = logging.getLogger(__name__)

SIM_EPOCH_NS = int(SIM_EPOCH_UTC.timestamp()) * 1_000_000_000
POSE_PERIOD_US = 20_000  # ground truth and estimate at 50 Hz: enough to plot, a tenth of the CAN traffic
EKF_STATE_NAMES = ("x_m", "y_m", "yaw_rad", "vx_m_s", "vy_m_s", "yaw_rate_rad_s", "gyro_bias_rad_s",
                   "accel_bias_x_m_s2", "accel_bias_y_m_s2")
RUN_METADATA = "agv.run"
SUMMARY_ATTACHMENT = "summary.json"
CAN_SCHEMA = "agv.CanFrame"
RATE_GROUP_SCHEMA = "agv.RateGroupRun"
DELIVERY_SCHEMA = "agv.ZenohDelivery"
COVARIANCE_SCHEMA = "agv.EkfCovarianceDiagonal"
INFERENCE_SCHEMA = "agv.PolicyInference"
PROCESSES = ("lockstep", "plant", "onboard", "observer")  # metadata `process`: who wrote the file

_TIME = {"type": "object", "title": "time", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                          "nsec": {"type": "integer", "minimum": 0}}}
_VECTOR3 = {"type": "object", "title": "foxglove.Vector3",
            "properties": {k: {"type": "number"} for k in ("x", "y", "z")}}
_QUATERNION = {"type": "object", "title": "foxglove.Quaternion",
               "properties": {k: {"type": "number"} for k in ("x", "y", "z", "w")}}
# Foxglove's well-known schemas (foxglove/schemas, jsonschema flavour), the fields this recorder writes.
FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame",
        "description": "A timestamped pose for an object or reference frame in 3D space",
        "type": "object",
        "properties": {
            "timestamp": _TIME, "frame_id": {"type": "string"},
            "pose": {"type": "object", "title": "foxglove.Pose",
                     "properties": {"position": _VECTOR3, "orientation": _QUATERNION}},
        },
    },
    "foxglove.FrameTransform": {
        "title": "foxglove.FrameTransform", "description": "A transform between two reference frames in 3D space",
        "type": "object",
        "properties": {
            "timestamp": _TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
            "translation": _VECTOR3, "rotation": _QUATERNION,
        },
    },
}
OWN_SCHEMAS: dict[str, dict[str, Any]] = {
    CAN_SCHEMA: {
        "title": CAN_SCHEMA, "description": "One CAN frame as delivered on the AGV's bus", "type": "object",
        "properties": {
            "t_us": {"type": "integer", "description": "arrival time (real time: send or receive time, see dir) "
                     "on the run's clock, us since its origin (metadata time_origin_ns)"},
            "id": {"type": "integer", "description": "arbitration id"},
            "extended": {"type": "boolean"},
            "dlc": {"type": "integer", "minimum": 0, "maximum": 8},
            "data": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255}},
            "dir": {"type": "string", "enum": ["tx", "rx"],
                    "description": "tx: sent by the onboard computer; rx: sent by a device, received onboard"},
        },
        "required": ["t_us", "id", "dlc", "data", "dir"],
    },
    RATE_GROUP_SCHEMA: {
        "title": RATE_GROUP_SCHEMA, "description": "One run of an onboard rate group", "type": "object",
        "properties": {
            "group": {"type": "string"},
            "t_us": {"type": "integer", "description": "scheduled start on the group's own clock"},
            "execution_ns": {"type": "integer", "description": "wall-clock execution time (onboard/timing.py)"},
            "execution_cpu_ns": {"type": "integer", "description": "CPU time of the bench's thread in the run: "
                                 "without the time the process waited for a CPU"},
            "wall_start_ns": {"type": "integer", "description": "wall-clock start, ns since the recording began"},
        },
        "required": ["group", "t_us", "execution_ns", "execution_cpu_ns", "wall_start_ns"],
    },
    DELIVERY_SCHEMA: {
        "title": DELIVERY_SCHEMA, "description": "A VDA 5050 message handed to a subscriber", "type": "object",
        "properties": {
            "key": {"type": "string"}, "topic": {"type": "string"}, "receiver": {"type": "string"},
            "sent_us": {"type": "integer"}, "received_us": {"type": "integer"}, "latency_us": {"type": "integer"},
            "sent_from": {"type": "string", "enum": ["ledger", "zenoh_timestamp", "header"],
                          "description": "where the send time comes from: the lockstep ledger, the sample's Zenoh "
                          "(HLC) timestamp, or the VDA 5050 header's timestamp (ms resolution)"},
        },
        "required": ["key", "topic", "receiver", "sent_us", "received_us", "latency_us"],
    },
    INFERENCE_SCHEMA: {
        "title": INFERENCE_SCHEMA, "description": "One inference of the learned navigation policy", "type": "object",
        "properties": {
            "t_us": {"type": "integer", "description": "the navigation run's time on the group's own clock"},
            "latency_ns": {"type": "integer", "description": "observation and actor, wall clock (perf_counter_ns)"},
            "budget_ns": {"type": "integer"},
            "in_budget": {"type": "boolean", "description": "false: the follower drove this decision instead"},
        },
        "required": ["t_us", "latency_ns", "budget_ns", "in_budget"],
    },
    COVARIANCE_SCHEMA: {
        "title": COVARIANCE_SCHEMA, "description": "Diagonal of the onboard EKF's covariance (variances, SI units)",
        "type": "object",
        "properties": {"t_us": {"type": "integer"}, **{name: {"type": "number"} for name in EKF_STATE_NAMES}},
    },
}


def vda_schema_text(topic: Topic) -> str:
    return resources.files("interfaces.vda5050").joinpath("schemas", f"{topic.value}.schema").read_text("utf-8")


class _Rig(Protocol):
    serial: str

    @property
    def computer(self) -> OnboardComputer: ...

    @property
    def firmware(self) -> Any: ...


class _TapQueue(deque[can.Message]):
    """A lockstep endpoint's receive queue that also keeps each frame for the recorder (the frames
    appended to the onboard endpoint come from the devices, those appended to the firmware endpoint
    from the onboard computer). Two C-level appends: the frame is turned into a record at the poll."""

    def __init__(self, items: Iterable[can.Message], kept: list[can.Message]) -> None:
        super().__init__(items)
        self._keep = kept.append

    def append(self, frame: can.Message) -> None:
        super().append(frame)
        self._keep(frame)


class _RecordingInbox:
    def __init__(self, inner: Inbox, recorder: McapRecorder, receiver: str) -> None:
        self._inner = inner
        self._recorder = recorder
        self._receiver = receiver

    def drain(self) -> list[Received]:
        received = self._inner.drain()
        for message in received:
            self._recorder.delivered(message, self._receiver)
        return received


class RecordingTransport:
    """A `Transport` that passes everything through and reports each delivered message."""

    def __init__(self, inner: Transport, recorder: McapRecorder, receiver: str) -> None:
        self._inner = inner
        self._recorder = recorder
        self._receiver = receiver

    def publisher(self, key: str) -> Outlet:
        return self._inner.publisher(key)  # publications are read from the ledger (LockstepLedger.captured)

    def subscribe(self, key_expr: str) -> Inbox:
        return _RecordingInbox(self._inner.subscribe(key_expr), self._recorder, self._receiver)

    def declare_token(self, key: str) -> Token:
        return self._inner.declare_token(key)

    def watch_liveliness(self, key_expr: str) -> LivelinessWatch:
        return self._inner.watch_liveliness(key_expr)

    def close(self) -> None:
        self._inner.close()


class RecordingBus(can.BusABC):
    """A python-can bus in front of another that records every frame passing through it (real time).
    Everything else (`bus_report`, `clear_latency`, `fileno`, ...) is the inner bus's."""

    def __init__(self, inner: can.BusABC, recorder: McapRecorder, serial: str, side: str) -> None:
        # Not BusABC.__init__: it would configure filters and a protocol of its own; the inner bus has them.
        self._inner = inner
        self._recorder = recorder
        self._serial = serial
        self._sent, self._received = ("tx", "rx") if side == "onboard" else ("rx", "tx")
        self._is_shutdown = False
        self.channel_info = f"recording {getattr(inner, 'channel_info', '')}"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._recorder.recording:
            self._recorder.wall_frame(self._serial, msg, self._sent)  # before: the send time, as a hub stamps it
        self._inner.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self._inner.recv(timeout)
        if msg is not None and self._recorder.recording and not msg.is_error_frame:
            self._recorder.wall_frame(self._serial, msg, self._received)
        return msg

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self._inner.recv(timeout), True

    def fileno(self) -> int:
        fileno: int = self._inner.fileno()
        return fileno

    def shutdown(self) -> None:
        if not self._is_shutdown:
            self._is_shutdown = True
            self._inner.shutdown()

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._inner, name)


class _RecordingOutlet:
    def __init__(self, inner: Outlet, recorder: McapRecorder, key: str) -> None:
        self._inner = inner
        self._recorder = recorder
        self._key = key

    def put(self, payload: bytes) -> None:
        self._recorder.published(self._key, payload)
        self._inner.put(payload)


class _RealtimePublishing:
    """A real-time `Transport` that records every publication; the rest passes through."""

    def __init__(self, inner: Transport, recorder: McapRecorder, serial: str) -> None:
        self._inner = inner
        self._recorder = recorder
        self._serial = serial

    def publisher(self, key: str) -> Outlet:
        return _RecordingOutlet(self._inner.publisher(key), self._recorder, key)

    def subscribe(self, key_expr: str) -> Inbox:
        return self._inner.subscribe(key_expr)

    def declare_token(self, key: str) -> Token:
        return self._inner.declare_token(key)

    def watch_liveliness(self, key_expr: str) -> LivelinessWatch:
        return self._inner.watch_liveliness(key_expr)

    def close(self) -> None:
        self._inner.close()


# Records handed to the writer process, in batches: raw values for the two frequent kinds (formatted
# there), encoded JSON for the rest.
_CAN, _GROUP, _JSON, _ATTACH = range(4)


class _McapSink:
    """Owns the MCAP writer: registers schemas and channels, formats and writes records. It runs in
    the writer process, so that the bench's thread only collects (the writer costs ~10 us a message)."""

    def __init__(self, path: str, origin_ns: int, metadata: dict[str, str]) -> None:
        self._file = Path(path).open("wb")  # noqa: SIM115  # open for the sink's life, closed by finish()
        self._writer = Writer(self._file, chunk_size=4 * 1024 * 1024, compression=CompressionType.LZ4)
        self._writer.start(profile="", library="agv-stack hil.mcap_log")
        self._origin_ns = origin_ns
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        for name, schema in {**FOXGLOVE_SCHEMAS, **OWN_SCHEMAS}.items():
            self._schemas[name] = self._writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
        for topic in Topic:
            self._schemas[f"vda5050.{topic.value}"] = self._writer.register_schema(
                f"vda5050.{topic.value}", "jsonschema", vda_schema_text(topic).encode())
        self._writer.add_metadata(RUN_METADATA, metadata)

    def _channel(self, topic: str, schema: str) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = self._writer.register_channel(topic, "json", self._schemas[schema])
        return channel

    def write(self, batch: list[tuple[Any, ...]]) -> None:
        add, origin = self._writer.add_message, self._origin_ns
        for record in batch:
            kind = record[0]
            if kind == _CAN:
                _, serial, t_ns, arbitration_id, extended, dlc, data, direction = record
                text = (f'{{"t_us":{t_ns // 1000},"id":{arbitration_id},"extended":{extended},"dlc":{dlc},'
                        f'"data":[{",".join(map(str, data))}],"dir":"{direction}"}}')
                add(self._channel(f"/{serial}/can", CAN_SCHEMA), origin + t_ns, text.encode(), origin + t_ns)
            elif kind == _GROUP:
                _, serial, group, t_us, execution_ns, cpu_ns, wall_ns = record
                text = (f'{{"group":"{group}","t_us":{t_us},"execution_ns":{execution_ns},'
                        f'"execution_cpu_ns":{cpu_ns},"wall_start_ns":{wall_ns}}}')
                add(self._channel(f"/{serial}/rate_groups", RATE_GROUP_SCHEMA), origin + t_us * 1000, text.encode(),
                    origin + t_us * 1000)
            elif kind == _JSON:
                _, topic, schema, log_ns, publish_ns, payload, seq = record
                add(self._channel(topic, schema), log_ns, payload, publish_ns, seq)
            else:
                _, name, media_type, t_ns, data = record
                self._writer.add_attachment(t_ns, t_ns, name, media_type, data)

    def finish(self) -> None:
        self._writer.finish()  # type: ignore[no-untyped-call]  # untyped in mcap 1.6
        self._file.close()


def _sink_process(conn: Connection, path: str, origin_ns: int, metadata: dict[str, str]) -> None:
    # A real-time process under SCHED_FIFO passes it on to this child: the writer must not hold up the
    # rate groups (it compresses 4 MB chunks), so it goes back to normal scheduling, niced.
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.nice(5)
    except (AttributeError, OSError) as exc:
        log.debug("MCAP writer: scheduling unchanged: %s", exc)
    sink = _McapSink(path, origin_ns, metadata)
    conn.send("ready")
    while True:
        batch = conn.recv()
        if batch is None:
            sink.finish()
            conn.send("done")
            return
        sink.write(batch)


class McapRecorder:
    """Records one run into an MCAP file, written by a process of its own. The run's clock (simulated
    in lockstep) comes with the ledger (`watch_ledger`), or as `now_us`."""

    def __init__(self, path: Path, now_us: Callable[[], int] = lambda: 0, *, clock: str = "simulated",
                 time_origin_ns: int = SIM_EPOCH_NS, metadata: dict[str, str] | None = None) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._now_us = now_us
        self._origin_ns = time_origin_ns
        self._wall0_ns = time.perf_counter_ns()
        self._ledger: LockstepLedger | None = None
        self._ledger_offset = 0
        self._vda_cursor = 0
        self._sent_us: dict[tuple[str, bytes], int] = {}
        self._batch: list[tuple[Any, ...]] = []  # sent to the writer at each poll, as one pickle
        self._taps: list[tuple[str, str, list[can.Message]]] = []  # serial, direction, frames since the poll
        self._threaded: deque[tuple[Any, ...]] = deque()  # records from other threads (Zenoh callbacks)
        self._subscribers: list[Any] = []  # Zenoh subscribers of `watch_zenoh`, undeclared at close
        self.recording = True  # real time: what the wrapped buses see is recorded only while set
        self.messages = 0
        self.closed = False
        meta = {"clock": clock, "time_origin_ns": str(time_origin_ns), "pose_period_us": str(POSE_PERIOD_US),
                **(metadata or {})}
        # spawn, not fork: the bench's process holds Zenoh's and PyBullet's threads.
        context = multiprocessing.get_context("spawn")
        self._conn, child = context.Pipe()
        self._process = context.Process(target=_sink_process, args=(child, str(path), time_origin_ns, meta),
                                        name="agv-mcap-writer", daemon=True)
        # The child imports this module afresh from the parent's sys.path. Put this checkout's root on
        # it: under pytest, tests/ (whose interfaces/ and hil/ folders hold no __init__.py) may come first,
        # and a namespace package found there would hide the real one when none is on the path.
        saved_path = sys.path[:]
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        try:
            self._process.start()
        finally:
            sys.path[:] = saved_path
        child.close()

    @classmethod
    def for_scenario(cls, path: Path, scenario: Scenario, seed: int | None = None) -> McapRecorder:
        """A recorder for a lockstep run of `scenario`, its facts in the `agv.run` metadata."""
        return cls(path, metadata={
            "scenario": scenario.name, "seed": str(scenario.seed if seed is None else seed),
            "agvs": ",".join(a.serial_number for a in scenario.agvs),
            "can_bitrate_bit_s": str(scenario.can_bitrate_bit_s), "zenoh_latency_us": str(scenario.zenoh_latency_us)})

    @classmethod
    def realtime(cls, path: Path, process: str, scenario: Scenario | None = None, agvs: Iterable[str] = (),
                 clock_start_monotonic_ns: int | None = None) -> McapRecorder:
        """A recorder for one process of a real-time run. Its origin is the Unix time of the process's
        real-time clock's zero (`RealtimeClock.start_ns`, CLOCK_MONOTONIC), or of now; CAN frames and VDA
        5050 messages are stamped with time.time_ns() (one clock for every process of the host)."""
        if process not in PROCESSES:
            raise ValueError(f"MCAP process {process!r}: expected one of {PROCESSES}")
        wall_ns, mono_ns = time.time_ns(), time.monotonic_ns()
        origin_ns = wall_ns if clock_start_monotonic_ns is None else wall_ns - (mono_ns - clock_start_monotonic_ns)
        serials = list(agvs) or ([a.serial_number for a in scenario.agvs] if scenario is not None else [])
        meta = {"process": process, "host": socket.gethostname(), "agvs": ",".join(serials),
                "time_source": "CLOCK_REALTIME (time.time_ns) for CAN and VDA 5050; rate groups on CLOCK_MONOTONIC"}
        if scenario is not None:
            meta |= {"scenario": scenario.name, "can_bitrate_bit_s": str(scenario.can_bitrate_bit_s)}
        recorder = cls(path, lambda: (time.time_ns() - origin_ns) // 1000, clock="wall", time_origin_ns=origin_ns,
                       metadata=meta)
        return recorder

    def wrap_bus(self, serial: str, bus: can.BusABC, side: str) -> can.BusABC:
        """A bus that records each frame sent and received through it (real time), stamped with the host's
        wall clock; `side` is "onboard" (sent: `tx`) or "plant" (sent: `rx`, a device's)."""
        if side not in ("onboard", "plant"):
            raise ValueError(f"bus side {side!r}: expected 'onboard' or 'plant'")
        return RecordingBus(bus, self, serial, side)

    def wrap_realtime_transport(self, transport: Transport, serial: str) -> Transport:
        """A real-time transport that records each VDA 5050 message published (`/vda5050/<agv>/<topic>`, at
        its send time); received messages are recorded by `watch_zenoh`."""
        return _RealtimePublishing(transport, self, serial)

    def watch_zenoh(self, session: Any, key_exprs: Iterable[str], receiver: str) -> None:
        """Subscribe beside the component to `key_exprs` on its Zenoh session and record each sample as it
        reaches the session: the message (`/vda5050/<agv>/<topic>`) and its delivery (`/zenoh/received`),
        sent at the sample's Zenoh timestamp where the publisher stamps one, else at its header's (a session
        with timestamping on stamps an unstamped sample itself as it arrives: that stamp is not a send time)."""
        own_id = str(session.info.zid())
        for key in key_exprs:
            self._subscribers.append(session.declare_subscriber(
                key, lambda sample: self.zenoh_sample(str(sample.key_expr), sample.payload.to_bytes(),
                                                      sample.timestamp, receiver, own_id)))

    def zenoh_sample(self, key: str, payload: bytes, timestamp: Any, receiver: str, own_id: str | None = None) -> None:
        """One received sample (any thread): `timestamp` is the sample's zenoh.Timestamp or None; one made
        by the receiving session (`own_id`, its zid) is ignored."""
        received_ns = time.time_ns()
        if timestamp is not None and own_id is not None and str(timestamp.get_id()) == own_id:
            timestamp = None
        if timestamp is not None:
            sent_ns, sent_from = round(timestamp.get_time().timestamp() * 1e9), "zenoh_timestamp"
        else:
            sent_ns, sent_from = _header_ns(payload), "header"
        serial, topic = _serial_topic(key)
        add = self._threaded.append
        add((_JSON, f"/vda5050/{serial}/{topic}", f"vda5050.{topic}", received_ns,
             sent_ns if sent_ns is not None else received_ns, payload, 0))
        if sent_ns is None:
            return  # no send time: the message is kept, its latency is unknown
        origin = self._origin_ns
        sent_us, received_us = (sent_ns - origin) // 1000, (received_ns - origin) // 1000
        add((_JSON, "/zenoh/received", DELIVERY_SCHEMA, received_ns, sent_ns, json.dumps({
            "key": key, "topic": topic, "receiver": receiver, "sent_us": sent_us, "received_us": received_us,
            "latency_us": received_us - sent_us, "sent_from": sent_from}).encode(), 0))

    def published(self, key: str, payload: bytes) -> None:
        """A VDA 5050 message this process published (real time), at its send time."""
        serial, topic = _serial_topic(key)
        t_ns = time.time_ns()
        self._emit((_JSON, f"/vda5050/{serial}/{topic}", f"vda5050.{topic}", t_ns, t_ns, payload, 0))

    def wall_frame(self, serial: str, frame: can.Message, direction: str) -> None:
        """A frame sent or received now (real time), on the host's wall clock."""
        self._emit((_CAN, serial, time.time_ns() - self._origin_ns, frame.arbitration_id,
                    "true" if frame.is_extended_id else "false", frame.dlc, bytes(frame.data), direction))

    def truth_sampler(self, vehicles: Iterable[tuple[str, Any]]) -> Callable[[int], None]:
        """A task (real-time plant) recording each body's pose every POSE_PERIOD_US of its time."""
        bodies = list(vehicles)
        last = [-1]

        def sample(now_us: int) -> None:
            slot = now_us // POSE_PERIOD_US
            if slot != last[0]:
                last[0] = slot
                t_ns = time.time_ns()
                for serial, body in bodies:
                    self._truth(serial, body, t_ns)
        return sample

    def estimate_sampler(self, serial: str, computer: OnboardComputer) -> Callable[[int], None]:
        """A task (real-time onboard) recording the EKF's estimate every POSE_PERIOD_US of its clock."""
        last = [-1]

        def sample(now_us: int) -> None:
            slot = now_us // POSE_PERIOD_US
            if slot != last[0]:
                last[0] = slot
                self._estimate(serial, computer, time.time_ns(), now_us)
        return sample

    def _emit(self, record: tuple[Any, ...]) -> None:
        self._batch.append(record)

    def _flush(self) -> None:
        batch = self._batch
        threaded = self._threaded
        while threaded:  # deque.popleft is atomic: a callback appending meanwhile is taken at the next flush
            batch.append(threaded.popleft())
        for serial, direction, frames in self._taps:
            batch.extend([(_CAN, serial, round(f.timestamp * 1e9), f.arbitration_id,
                           "true" if f.is_extended_id else "false", f.dlc, bytes(f.data), direction) for f in frames])
            frames.clear()
        if batch:
            self.messages += len(batch)
            self._conn.send(batch)  # pickled here: the list can be reused at once
            batch.clear()

    def poll(self, _now_us: int = 0) -> None:
        """Hand what was collected since the last poll to the writer (the bench calls it at 10 Hz)."""
        self.poll_vda()
        self._flush()

    # -- set-up hooks (the bench calls these while it builds the run) ----------------------------------
    def watch_ledger(self, ledger: LockstepLedger) -> None:
        """Read every publication from the ledger: each `captured` payload pairs with its `entries` entry."""
        if ledger.captured is None:
            ledger.captured = []
        self._ledger = ledger
        self._now_us = ledger.clock.now_us
        self._ledger_offset = len(ledger.entries) - len(ledger.captured)
        self._vda_cursor = len(ledger.captured)

    def tap_can(self, serial: str, onboard_bus: Any, firmware_bus: Any) -> None:
        """Record every frame delivered to either end of the AGV's lockstep channel (its two endpoints:
        `hil.lockstep_can.LockstepCanBus`, whose public `queue` is wrapped)."""
        for bus, direction in ((onboard_bus, "rx"), (firmware_bus, "tx")):
            kept: list[can.Message] = []
            self._taps.append((serial, direction, kept))
            bus.queue = _TapQueue(bus.queue, kept)

    def can_frame(self, serial: str, frame: can.Message, direction: str) -> None:
        """One frame of `serial`'s bus, stamped (`frame.timestamp`, seconds) on the run's clock; for a
        bench that sees its frames another way (a real-time bench's bus reader)."""
        self._emit((_CAN, serial, round(frame.timestamp * 1e9), frame.arbitration_id,
                    "true" if frame.is_extended_id else "false", frame.dlc, bytes(frame.data), direction))

    def wrap_transport(self, transport: Transport, receiver: str) -> Transport:
        return RecordingTransport(transport, self, receiver)

    def group_runner(self, serial: str, computer: OnboardComputer, group: str) -> Callable[[int], None]:
        """Run one onboard rate group and record its execution time (the onboard timer's own figure)."""
        timer = computer.timers[group]
        emit = self._batch.append
        perf, cpu = time.perf_counter_ns, time.thread_time_ns
        wall0 = self._wall0_ns
        nav_node = getattr(computer, "nav_node", None)
        now = [0]  # the running navigation cycle's time, for the inference hook
        if group == "navigation" and nav_node is not None:
            topic, origin = f"/{serial}/nav_inference", self._origin_ns
            budget_ns = round(nav_node.config.budget_ms * 1e6)

            def inference(latency_ns: int, in_budget: bool) -> None:
                t_ns = origin + now[0] * 1000
                emit((_JSON, topic, INFERENCE_SCHEMA, t_ns, t_ns,
                      (f'{{"t_us":{now[0]},"latency_ns":{latency_ns},"budget_ns":{budget_ns},'
                       f'"in_budget":{"true" if in_budget else "false"}}}').encode(), 0))
            nav_node.inference_hook = inference

        def run(now_us: int) -> None:
            now[0] = now_us
            start, cpu0 = perf(), cpu()
            computer.run(group, now_us)
            emit((_GROUP, serial, group, now_us, timer.last_elapsed_ns, cpu() - cpu0, start - wall0))
        return run

    # -- during the run ---------------------------------------------------------------------------------
    def sample_poses(self, rigs: Iterable[_Rig], now_us: int) -> None:
        """Ground truth and the EKF's estimate of each AGV, every POSE_PERIOD_US."""
        if now_us % POSE_PERIOD_US:
            return
        t_ns = self._origin_ns + now_us * 1000
        for rig in rigs:
            self._truth(rig.serial, rig.firmware.body, t_ns)
            self._estimate(rig.serial, rig.computer, t_ns, now_us)

    def _truth(self, serial: str, body: Any, t_ns: int) -> None:
        stamp = {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}
        x, y, yaw = float(body.x_m), float(body.y_m), float(body.yaw_rad)
        self._json(f"/{serial}/ground_truth", "foxglove.PoseInFrame", t_ns, _pose(stamp, "world", x, y, yaw))
        self._json("/tf", "foxglove.FrameTransform", t_ns, {
            "timestamp": stamp, "parent_frame_id": "world", "child_frame_id": serial,
            "translation": {"x": x, "y": y, "z": 0.0}, "rotation": _quaternion(yaw)})

    def _estimate(self, serial: str, computer: OnboardComputer, t_ns: int, now_us: int) -> None:
        stamp = {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}
        ekf = computer.ekf
        self._json(f"/{serial}/ekf/pose", "foxglove.PoseInFrame", t_ns,
                   _pose(stamp, "world", ekf.x_m, ekf.y_m, ekf.yaw_rad))
        variances = ekf.covariance.diagonal()
        self._json(f"/{serial}/ekf/covariance", COVARIANCE_SCHEMA, t_ns,
                   {"t_us": now_us, **{n: float(v) for n, v in zip(EKF_STATE_NAMES, variances, strict=True)}})

    def poll_vda(self, _now_us: int = 0) -> None:
        """Record the VDA 5050 messages published since the last poll, at their send times."""
        ledger = self._ledger
        if ledger is None or ledger.captured is None:
            return
        captured, entries = ledger.captured, ledger.entries
        for i in range(self._vda_cursor, len(captured)):
            key, payload = captured[i]
            entry = entries[i + self._ledger_offset]
            if entry.key != key:
                raise RuntimeError(f"ledger and capture out of step at {i}: {entry.key} != {key}")
            serial, topic = _serial_topic(key)
            t_ns = self._origin_ns + entry.sent_us * 1000
            self._emit((_JSON, f"/vda5050/{serial}/{topic}", f"vda5050.{topic}", t_ns, t_ns, payload, entry.seq))
            self._sent_us[(key, payload)] = entry.sent_us
        self._vda_cursor = len(captured)

    def delivered(self, message: Received, receiver: str) -> None:
        sent_us = self._sent_us.get((message.key, message.payload))
        if sent_us is None:
            self.poll_vda()
            sent_us = self._sent_us.get((message.key, message.payload))
        if sent_us is None:
            return  # not published by this run (the bench drops foreign messages before they get here)
        now_us = self._now_us()
        _, topic = _serial_topic(message.key)
        payload = json.dumps({"key": message.key, "topic": topic, "receiver": receiver, "sent_us": sent_us,
                              "received_us": now_us, "latency_us": now_us - sent_us}).encode()
        self._emit((_JSON, "/zenoh/received", DELIVERY_SCHEMA, self._origin_ns + now_us * 1000,
                    self._origin_ns + sent_us * 1000, payload, 0))

    def _json(self, topic: str, schema: str, t_ns: int, message: dict[str, Any]) -> None:
        self._emit((_JSON, topic, schema, t_ns, t_ns, json.dumps(message, separators=(",", ":")).encode(), 0))

    def close(self, summary: dict[str, Any] | None = None, timeout_s: float = 120.0) -> Path:
        """Flush what is pending, attach the summary, let the writer finish the file and wait for it."""
        if self.closed:
            return self.path
        self.closed = True
        for subscriber in self._subscribers:
            try:
                subscriber.undeclare()
            except Exception as exc:  # a session already closed: nothing left to undeclare
                log.debug("MCAP recorder: undeclaring a subscriber failed: %s", exc)
        self._subscribers.clear()
        self.poll_vda()
        if summary is not None:
            t_ns = self._origin_ns + self._now_us() * 1000
            self._batch.append((_ATTACH, SUMMARY_ATTACHMENT, "application/json", t_ns,
                                json.dumps(summary, indent=1, sort_keys=True).encode()))
        finished = False
        try:
            self._flush()
            self._conn.send(None)
            ready = self._conn.poll(timeout_s) and self._conn.recv() == "ready"
            finished = ready and self._conn.poll(timeout_s) and self._conn.recv() == "done"
        except (EOFError, OSError):
            pass  # the writer is gone: said below
        self._process.join(timeout_s)
        self._conn.close()
        if not finished:
            raise RuntimeError(f"the MCAP writer did not finish {self.path} (exit code {self._process.exitcode})")
        return self.path


def _serial_topic(key: str) -> tuple[str, str]:
    parts = key.split("/")  # uagv/v2/<manufacturer>/<serial>/<topic>
    return parts[-2], parts[-1]


def _header_ns(payload: bytes) -> int | None:
    """The VDA 5050 header's timestamp (ms resolution) as Unix ns, None where there is none."""
    try:
        stamp = json.loads(payload)["timestamp"]
        return round(dt.datetime.fromisoformat(stamp).timestamp() * 1e3) * 1_000_000
    except (ValueError, KeyError, TypeError):
        return None


def _quaternion(yaw_rad: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw_rad / 2.0), "w": math.cos(yaw_rad / 2.0)}


def _pose(stamp: dict[str, int], frame_id: str, x_m: float, y_m: float, yaw_rad: float) -> dict[str, Any]:
    return {"timestamp": stamp, "frame_id": frame_id,
            "pose": {"position": {"x": x_m, "y": y_m, "z": 0.0}, "orientation": _quaternion(yaw_rad)}}
