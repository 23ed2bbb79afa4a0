"""`agv profile`: where the time goes in a run, and `agv profile compare` for CI.

RUN is one of:

- an MCAP log (`agv sil run --mcap FILE`, hil/mcap_log.py): every rate-group run, CAN frame and VDA 5050
  delivery is in it, so the figures are exact (nearest-rank percentiles over the samples), and its
  attached `summary.json` supplies the CAN bus model's per-identifier latencies;
- the MCAP logs of one real-time run (`agv plant serve --mcap`, `agv onboard run --mcap`, the bench's
  observer; given together, or a folder holding them), merged: CAN latency per identifier is the receive
  time in one process's file minus the send time in the other's, both on the host's wall clock
  (CLOCK_REALTIME: the processes must share one host);
- a run folder (its `summary.json`) or a summary JSON: the SIL bench's summary (`agvs`, `timing`), or one
  vehicle's summary in the same schema as the bench's per-AGV entry (the real-time onboard process's),
  with its rate-group timing under `timing` (`{group: ...}` or `{"onboard_rate_groups": ...}`). The
  figures are the onboard histograms' (onboard/timing.py); what only an MCAP log holds (Zenoh
  latency, end-to-end latency, CAN load over time) is "not recorded";
- for `compare`, also a profile JSON written by `agv profile RUN --json FILE`.

The period error is on the group's own clock (simulated in lockstep, where it is 0 by construction;
the real clock in real time) and, separately, on the wall clock.
"""

from __future__ import annotations

import bisect
import json
import math
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only
import matplotlib.pyplot as plt
import numpy as np
from mcap.reader import make_reader

from hil.can_bus_model import frame_bits
from hil.mcap_log import RUN_METADATA, SUMMARY_ATTACHMENT
from interfaces.can.layout import COB_RPDO1_BASE, COB_TPDO1_BASE
from interfaces.rates import RATES

PROFILE_VERSION = 1
LOAD_WINDOW_US = 100_000  # CAN load over time: the bus model's window
NOT_RECORDED = "not recorded"
POLICY_NOTE = "not recorded (no policy inference in the run: navigation mode follower)"
CAN_MATCH_WINDOW_NS = 1_000_000_000  # a receipt is matched to a send at most this much older
ALIGN_FRAMES = 50  # frames of one identifier that must agree for the sends and receipts to be aligned
QUANTILES = (50.0, 99.0, 99.9)
TABLE_CAN_IDS = 5  # the table lists the identifiers with the highest latency p99 (the JSON has all)
TABLE_STALLS = 5  # ... and each process's largest stalls
# A wheel torque that moves the vehicle: standing, the drives' PIDs hold a few per mille of rated torque.
START_TORQUE_PER_MILLE = 20
RPDO1_IDS = {COB_RPDO1_BASE + node for node in range(1, 5)}
TPDO1_IDS = {COB_TPDO1_BASE + node for node in range(1, 5)}
# Wheels at rest: below ~0.1 rad/s at the wheel (300 counts/s at the MX-1's 16384 counts per revolution).
AT_REST_COUNTS_S = 300
MOVING_COUNTS_S = 1000  # a wheel turning: ~0.4 rad/s
RESPONSE_WINDOW_US = 250_000  # a starting torque turns its wheel that fast within this long
STANDING_WINDOW_US = 100_000  # the rest test looks this far back from an order

Profile = dict[str, Any]


# -- statistics ----------------------------------------------------------------------------------------

def _stats(values_us: np.ndarray[Any, Any]) -> dict[str, float]:
    """count, mean, p50, p99, p99.9 (nearest rank, as onboard/timing.py), min and max."""
    if values_us.size == 0:
        return {"count": 0}
    p50, p99, p999 = (float(np.percentile(values_us, q, method="inverted_cdf")) for q in QUANTILES)
    return {"count": int(values_us.size), "mean": round(float(values_us.mean()), 2), "p50": round(p50, 2),
            "p99": round(p99, 2), "p99_9": round(p999, 2), "min": round(float(values_us.min()), 2),
            "max": round(float(values_us.max()), 2)}


def _deadline_us(group: str) -> float:
    g = RATES[group]
    return g.period_us * g.deadline_fraction


# -- from an MCAP log ---------------------------------------------------------------------------------

def _iter_json(path: Path, topics: list[str] | None = None) -> Iterator[tuple[str, int, int, Any]]:
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=topics, log_time_order=False):
            yield channel.topic, message.log_time, message.publish_time, json.loads(message.data)


def _read_mcap_extras(path: Path) -> tuple[dict[str, str], dict[str, Any] | None]:
    with path.open("rb") as f:
        reader = make_reader(f)
        meta = next((dict(m.metadata) for m in reader.iter_metadata() if m.name == RUN_METADATA), {})
        summary = next((json.loads(a.data) for a in reader.iter_attachments() if a.name == SUMMARY_ATTACHMENT), None)
    return meta, summary


def profile_mcap(path: Path, from_s: float = 0.0) -> tuple[Profile, dict[str, Any]]:
    """The profile of a recorded run, and the series its plots draw; rate-group runs before `from_s`
    (start-up: the first state, imports warming up) are left out."""
    meta, summary = _read_mcap_extras(path)
    runs: dict[str, dict[str, list[tuple[int, int, int, int]]]] = defaultdict(lambda: defaultdict(list))
    frames: dict[str, list[tuple[int, int, bytes, str]]] = defaultdict(list)
    deliveries: list[dict[str, Any]] = []
    inferences: dict[str, list[tuple[int, int, int, bool]]] = defaultdict(list)
    states: dict[str, list[tuple[int, bool]]] = defaultdict(list)  # log ns, an action running
    from_us = round(from_s * 1e6)
    log_offset_ns = 0
    for topic, log_ns, _pub_ns, msg in _iter_json(path):
        parts = topic.strip("/").split("/")
        if len(parts) == 3 and parts[0] == "vda5050" and parts[2] == "state":
            states[parts[1]].append((log_ns, _action_running(msg)))
        elif len(parts) == 2 and parts[1] == "nav_inference":
            if msg["t_us"] >= from_us:
                inferences[parts[0]].append((msg["t_us"], msg["latency_ns"], msg["budget_ns"], msg["in_budget"]))
        elif len(parts) == 2 and parts[1] == "rate_groups":
            if msg["t_us"] >= from_us:
                runs[parts[0]][msg["group"]].append((msg["t_us"], msg["execution_ns"], msg["wall_start_ns"],
                                                     msg.get("execution_cpu_ns", -1)))
        elif len(parts) == 2 and parts[1] == "can":
            frames[parts[0]].append((msg["t_us"], msg["id"], bytes(msg["data"]), msg["dir"]))
        elif topic == "/zenoh/received":
            deliveries.append(msg)
            log_offset_ns = log_ns - msg["received_us"] * 1000  # the log's epoch under the lockstep clock
    agvs = [a for a in meta.get("agvs", "").split(",") if a] or sorted(set(runs) | set(frames))
    bitrate = int(meta.get("can_bitrate_bit_s", "1000000"))
    profile: Profile = {"profile_version": PROFILE_VERSION, "source": str(path), "kind": "mcap",
                        "clock": meta.get("clock", "unknown"), "from_s": from_s, "agvs": {}}
    series = _new_series()
    for serial in agvs:
        groups = _rate_groups(runs.get(serial, {}), serial, series)
        agv_frames = sorted(frames.get(serial, []))
        series["can_load"][serial] = _load_series(agv_frames, bitrate)
        profile["agvs"][serial] = {
            "rate_groups": groups,
            "can_bus": _can_from_summary(_agv_summary(summary, serial)),
            "zenoh": _zenoh(deliveries, serial),
            "policy_inference": _inference(inferences.get(serial, []), serial, series),
            "end_to_end": _end_to_end(agv_frames, [d for d in deliveries
                                                   if d["topic"] == "order" and d["receiver"] == serial],
                                      [((t - log_offset_ns) // 1000, b) for t, b in states.get(serial, [])]),
        }
        if not groups and summary is not None:  # recorded without the rate-group channel: the histograms'
            profile["agvs"][serial]["rate_groups"] = _groups_from_summary(_timing_of(summary, serial))
    return profile, series


def _new_series() -> dict[str, Any]:
    return {"execution_us": {}, "execution_cpu_us": {}, "period_error_wall_us": {}, "can_load": {},
            "inference_us": {}}


def _rate_groups(runs: dict[str, list[tuple[int, int, int, int]]], serial: str,
                 series: dict[str, Any]) -> dict[str, Any]:
    """Per group from its runs (own-clock start us, execution ns, wall-clock start ns, CPU ns or -1)."""
    groups: dict[str, Any] = {}
    for group, samples in sorted(runs.items()):
        arr = np.array(sorted(samples), dtype=np.int64)
        period_us = RATES[group].period_us
        exec_us = arr[:, 1] / 1000.0
        own_err = np.diff(arr[:, 0]).astype(np.float64) - period_us
        wall_err = np.diff(arr[:, 2]) / 1000.0 - period_us
        deadline = _deadline_us(group)
        groups[group] = {
            "rate_hz": RATES[group].rate_hz, "deadline_us": deadline,
            "execution_us": _stats(exec_us), "overruns": int((exec_us > deadline).sum()),
            "period_error_us": _stats(own_err), "late_periods": int((own_err > deadline).sum()),
            "wall_period_error_us": _stats(wall_err), "wall_late_periods": int((wall_err > deadline).sum()),
        }
        if (arr[:, 3] >= 0).all():
            groups[group]["execution_cpu_us"] = _stats(arr[:, 3] / 1000.0)
            series["execution_cpu_us"].setdefault(group, {})[serial] = arr[:, 3] / 1000.0
        series["execution_us"].setdefault(group, {})[serial] = exec_us
        series["period_error_wall_us"].setdefault(group, {})[serial] = wall_err
    return groups


def _inference(samples: list[tuple[int, int, int, bool]], serial: str, series: dict[str, Any]) -> dict[str, Any] | str:
    """The policy's inference latency (us: p50 / p99 / p99.9 / max) and its budget misses."""
    if not samples:
        return POLICY_NOTE
    latency_us = np.array([s[1] for s in samples], dtype=np.float64) / 1000.0
    series["inference_us"][serial] = latency_us
    return {**_stats(latency_us), "unit": "us", "budget_ms": samples[0][2] / 1e6,
            "budget_misses": sum(1 for s in samples if not s[3])}


def _load_series(frames: list[tuple[int, int, bytes, str]], bitrate_bit_s: int) -> tuple[list[float], list[float]]:
    """Bus load per LOAD_WINDOW_US window from the delivered frames (each frame's bits counted in the
    window it arrived in; lost frames and error frames are not in the log)."""
    if not frames:
        return [], []
    busy_ns: dict[int, float] = defaultdict(float)
    for t_us, arbitration_id, data, _ in frames:
        busy_ns[t_us // LOAD_WINDOW_US] += frame_bits(arbitration_id, data) * 1e9 / bitrate_bit_s
    last = max(busy_ns)
    t_s = [(i + 0.5) * LOAD_WINDOW_US / 1e6 for i in range(last + 1)]
    return t_s, [100.0 * busy_ns.get(i, 0.0) / (LOAD_WINDOW_US * 1000) for i in range(last + 1)]


def _zenoh(deliveries: list[dict[str, Any]], serial: str) -> dict[str, Any]:
    """Publish to delivery, per topic, in ms: orders and instant actions to this AGV, its state and
    connection to the fleet manager."""
    out: dict[str, Any] = {}
    for topic, to_agv in (("order", True), ("instantActions", True), ("state", False), ("connection", False)):
        lat = [d["latency_us"] / 1000.0 for d in deliveries if d["topic"] == topic
               and (d["receiver"] == serial if to_agv else d["key"].split("/")[-2] == serial)]
        sources = {d.get("sent_from", "ledger") for d in deliveries if d["topic"] == topic
                   and (d["receiver"] == serial if to_agv else d["key"].split("/")[-2] == serial)}
        out[topic] = {**_stats(np.array(lat)), "sent_from": "header" if "header" in sources else
                      ",".join(sorted(sources))} if lat else NOT_RECORDED
    return out


def _end_to_end(frames: list[tuple[int, int, bytes, str]], orders: list[dict[str, Any]],
                busy: list[tuple[int, bool]] | None = None) -> dict[str, Any] | str:
    """From an order's arrival at the vehicle to the RPDO1 that starts executing it: the first RPDO1
    after the arrival whose target torque is at least START_TORQUE_PER_MILLE and begins a push (that
    drive's torques keep its sign and size) that turns the wheel in its direction (TPDO1 velocity of
    MOVING_COUNTS_S or more) within RESPONSE_WINDOW_US: a holding drive's dither or the tail of a stop
    does not. Only orders that find the
    wheels at rest count (each drive's mean TPDO1 velocity over the STANDING_WINDOW_US before the
    arrival below AT_REST_COUNTS_S): otherwise the order is an update while driving. Without
    TPDO1 frames: the first RPDO1 torque of START_TORQUE_PER_MILLE after an order that finds every
    drive's last torque below it. Arrival: lockstep, the delivery into the onboard fleet link; real
    time, the sample reaching the vehicle's Zenoh session (docs/profiling.md). An order that finds the
    wheels at rest while the vehicle's last state before it shows an action running (`busy`: state time,
    an action RUNNING or INITIALIZING; a pick the update waits for) is counted as `waited_on_action`,
    not as a latency. Times in us on one base (`frames`, `received_us` and `busy`)."""
    rpdo = [(t, i - COB_RPDO1_BASE, int.from_bytes(d[2:4], "little", signed=True)) for t, i, d, direction in frames
            if direction == "tx" and i in RPDO1_IDS and len(d) >= 4]
    tpdo = [(t, i - COB_TPDO1_BASE, int.from_bytes(d[4:8], "little", signed=True)) for t, i, d, direction in frames
            if direction == "rx" and i in TPDO1_IDS and len(d) >= 8]
    if not orders or not rpdo:
        return NOT_RECORDED
    latencies_ms: list[float] = []
    while_driving = never = on_action = 0
    busy = sorted(busy or [])
    busy_times = [t for t, _ in busy]
    for order in sorted(orders, key=lambda d: d["received_us"]):
        arrival = order["received_us"]
        start = _torque_start(rpdo, tpdo, arrival) if tpdo else _first_torque(rpdo, arrival)
        last_state = bisect.bisect_right(busy_times, arrival) - 1
        if start is None:
            while_driving += 1
        elif last_state >= 0 and busy[last_state][1]:
            on_action += 1
        elif start >= 0:
            latencies_ms.append((start - arrival) / 1000.0)
        else:
            never += 1
    stats: dict[str, Any] = _stats(np.array(latencies_ms)) if latencies_ms else {"count": 0}
    return {**stats, "orders": len(orders), "arrived_while_driving": while_driving, "waited_on_action": on_action,
            "never_moved": never, "unit": "ms"}


def _action_running(state: dict[str, Any]) -> bool:
    """Whether a VDA 5050 state shows an action under way (an order update then waits for it)."""
    return any(a.get("actionStatus") in ("RUNNING", "INITIALIZING") for a in state.get("actionStates", []))


def _torque_start(rpdo: list[tuple[int, int, int]], tpdo: list[tuple[int, int, int]], arrival_us: int) -> int | None:
    """`_end_to_end`'s RPDO1 for one order (its send time); None if the wheels were not at rest, -1 if
    no torque after it turned a wheel."""
    window: dict[int, list[int]] = defaultdict(list)
    for t, node, v in tpdo:
        if arrival_us - STANDING_WINDOW_US <= t < arrival_us:
            window[node].append(v)
    if any(abs(float(np.mean(v))) >= AT_REST_COUNTS_S for v in window.values()):
        return None
    tpdo_times = [r[0] for r in tpdo]
    k = bisect.bisect_left([r[0] for r in rpdo], arrival_us)
    for index, (t, node, torque) in enumerate(rpdo[k:], start=k):
        if abs(torque) < START_TORQUE_PER_MILLE:
            continue
        sign = 1 if torque > 0 else -1
        j, end = bisect.bisect_right(tpdo_times, t), bisect.bisect_right(tpdo_times, t + RESPONSE_WINDOW_US)
        t_move = next((tm for tm, n, v in tpdo[j:end] if n == node and sign * v >= MOVING_COUNTS_S), None)
        if t_move is not None and _one_push(rpdo, index, node, sign, t_move):
            return t
    return -1


def _one_push(rpdo: list[tuple[int, int, int]], index: int, node: int, sign: int, until_us: int) -> bool:
    """Every torque `node` is sent from rpdo[index] until `until_us` is of `sign` and at least
    START_TORQUE_PER_MILLE: the wheel turned under this push, not after a dither or a stop's tail."""
    for t, n, torque in rpdo[index:]:
        if t >= until_us:
            return True
        if n == node and sign * torque < START_TORQUE_PER_MILLE:
            return False
    return True


def _first_torque(rpdo: list[tuple[int, int, int]], arrival_us: int) -> int | None:
    times = [r[0] for r in rpdo]
    k = bisect.bisect_left(times, arrival_us)
    if any(abs(tq) >= START_TORQUE_PER_MILLE for _, _, tq in rpdo[max(0, k - 8):k]):
        return None
    return next((t for t, _, tq in rpdo[k:] if abs(tq) >= START_TORQUE_PER_MILLE), -1)


# -- from the MCAP logs of a real-time run -----------------------------------------------------------

def profile_realtime(paths: list[Path], from_s: float = 0.0) -> tuple[Profile, dict[str, Any]]:
    """The profile of one real-time run from its processes' MCAP logs (hil/mcap_log.py, `realtime`):
    rate groups and policy inference from the onboard file, CAN latency per identifier and direction
    from the plant's and the onboard file together, Zenoh latency from every file's deliveries, the
    end-to-end latency from the onboard file. Times are Unix ns (log time); `from_s` counts from the
    onboard clock's zero (its first release) and drops everything before."""
    metas = {path: _read_mcap_extras(path) for path in paths}
    onboard_origins = [int(m["time_origin_ns"]) for m, _ in metas.values() if m.get("process") == "onboard"]
    origin_ns = min(onboard_origins or [int(m.get("time_origin_ns", "0")) for m, _ in metas.values()])
    from_ns, from_us = origin_ns + round(from_s * 1e9), round(from_s * 1e6)
    runs: dict[str, dict[str, list[tuple[int, int, int, int]]]] = defaultdict(lambda: defaultdict(list))
    inferences: dict[str, list[tuple[int, int, int, bool]]] = defaultdict(list)
    # (process, serial) -> frames (log ns, id, data, dir)
    frames: dict[tuple[str, str], list[tuple[int, int, bytes, str]]] = defaultdict(list)
    deliveries: list[dict[str, Any]] = []
    states: dict[str, list[tuple[int, bool]]] = defaultdict(list)  # us (Unix), an action running
    serials: list[str] = []
    bitrate = 1_000_000
    for path, (meta, _summary) in metas.items():
        process = meta.get("process", "unknown")
        serials += [a for a in meta.get("agvs", "").split(",") if a and a not in serials]
        bitrate = int(meta.get("can_bitrate_bit_s", bitrate))
        for topic, log_ns, _pub_ns, msg in _iter_json(path):
            parts = topic.strip("/").split("/")
            if len(parts) == 2 and parts[1] == "rate_groups" and msg["t_us"] >= from_us:
                runs[parts[0]][msg["group"]].append((msg["t_us"], msg["execution_ns"], msg["wall_start_ns"],
                                                     msg.get("execution_cpu_ns", -1)))
            elif len(parts) == 2 and parts[1] == "nav_inference" and msg["t_us"] >= from_us:
                inferences[parts[0]].append((msg["t_us"], msg["latency_ns"], msg["budget_ns"], msg["in_budget"]))
            elif len(parts) == 2 and parts[1] == "can" and log_ns >= from_ns:
                frames[(process, parts[0])].append((log_ns, msg["id"], bytes(msg["data"]), msg["dir"]))
            elif len(parts) == 3 and parts[0] == "vda5050" and parts[2] == "state" and process == "onboard":
                states[parts[1]].append((log_ns // 1000, _action_running(msg)))
            elif topic == "/zenoh/received" and log_ns >= from_ns:
                # On one time base for all files: received at the log time (Unix us), sent latency_us earlier.
                deliveries.append({**msg, "received_us": log_ns // 1000})
    profile: Profile = {"profile_version": PROFILE_VERSION, "source": " ".join(str(p) for p in paths),
                        "kind": "mcap", "clock": "wall", "from_s": from_s,
                        "processes": sorted({m.get("process", "unknown") for m, _ in metas.values()}), "agvs": {},
                        "stalls": {m.get("process", "unknown"): st for m, summ in metas.values()
                                   if (st := _stalls_of(summ)) is not None}}
    series = _new_series()
    for serial in serials or sorted({s for _, s in frames} | set(runs)):
        onboard = sorted(frames.get(("onboard", serial), []), key=_time)
        plant = sorted(frames.get(("plant", serial), []), key=_time)
        wire = [f for f in onboard if f[3] == "tx"] + [f for f in plant if f[3] == "rx"]  # each frame once
        if not plant:
            wire = onboard
        elif not onboard:
            wire = plant
        wire.sort(key=_time)
        load = _load_series([((t - origin_ns) // 1000, i, d, k) for t, i, d, k in wire], bitrate)
        series["can_load"][serial] = load
        rx_frames = [(t // 1000, i, d, k) for t, i, d, k in onboard]
        profile["agvs"][serial] = {
            "rate_groups": _rate_groups(runs.get(serial, {}), serial, series),
            "can_bus": _can_realtime(onboard, plant, wire, load, bitrate),
            "zenoh": _zenoh(deliveries, serial),
            "policy_inference": _inference(inferences.get(serial, []), serial, series),
            "end_to_end": _end_to_end(rx_frames, [d for d in deliveries
                                                  if d["topic"] == "order" and d["receiver"] == serial],
                                      states.get(serial, []))
            if onboard else NOT_RECORDED,
        }
    return profile, series


def _time(frame: tuple[int, int, bytes, str]) -> int:
    return frame[0]


def _match(sends: list[tuple[int, int, bytes, str]], receipts: list[tuple[int, int, bytes, str]]
           ) -> tuple[dict[int, list[float]], int, int]:
    """Per identifier the latencies (us) of the receipts matched to their sends, the receipts left
    unmatched and the sends skipped (lost between the two). A bus delivers one identifier's frames in
    order, so the receipts are the sends in sequence: the two are aligned where the sequence starts (the
    receiver joined later) and again after a frame goes missing, on the offset whose next
    ALIGN_FRAMES frames agree in data and come before their receipts."""
    sent: dict[int, tuple[list[int], list[bytes]]] = defaultdict(lambda: ([], []))
    for t, i, d, _ in sorted(sends, key=_time):  # stable: frames of one instant stay in recorded order
        sent[i][0].append(t)
        sent[i][1].append(d)
    got: dict[int, list[tuple[int, bytes]]] = defaultdict(list)
    for t, i, d, _ in sorted(receipts, key=_time):
        got[i].append((t, d))
    latencies: dict[int, list[float]] = {}
    unmatched = lost = 0
    for i, rec in got.items():
        latencies[i], u, lo = _match_one(*sent[i], rec)
        unmatched += u
        lost += lo
    return latencies, unmatched, lost


def _match_one(s_t: list[int], s_d: list[bytes], rec: list[tuple[int, bytes]]) -> tuple[list[float], int, int]:
    """`_match` for one identifier: send times and data, receipts (time, data), all in time order."""

    def fits(a: int, j: int) -> bool:
        return a < len(s_t) and s_d[a] == rec[j][1] and s_t[a] <= rec[j][0]

    def align(j: int, low: int) -> int | None:
        t = rec[j][0]
        first = max(low, bisect.bisect_left(s_t, t - CAN_MATCH_WINDOW_NS))
        candidates = [a for a in range(first, bisect.bisect_right(s_t, t)) if s_d[a] == rec[j][1]]
        if not candidates:
            return None
        span = range(min(ALIGN_FRAMES, len(rec) - j))
        return max(candidates, key=lambda a: (sum(fits(a + k, j + k) for k in span), a))  # ties: the latest

    latencies: list[float] = []
    unmatched = lost = 0
    a: int | None = None
    low = 0
    for j, (t, _d) in enumerate(rec):
        if a is None or not fits(a, j):
            aligned = align(j, low)
            if aligned is None:
                unmatched += 1
                continue
            if a is not None:
                lost += aligned - a
            a = aligned
        latencies.append((t - s_t[a]) / 1000.0)
        a += 1
        low = a
    return latencies, unmatched, lost


def _can_realtime(onboard: list[tuple[int, int, bytes, str]], plant: list[tuple[int, int, bytes, str]],
                  wire: list[tuple[int, int, bytes, str]], load: tuple[list[float], list[float]],
                  bitrate: int) -> dict[str, Any] | str:
    """CAN load (the frames' bits at the scenario's bitrate, per 100 ms window) and per-identifier latency
    in both directions: device -> onboard (onboard receive minus plant send) and onboard -> device."""
    if not wire:
        return NOT_RECORDED
    per_id: dict[str, Any] = {}
    unmatched = lost = 0
    if onboard and plant:
        for sends, receipts, direction in (([f for f in plant if f[3] == "rx"], [f for f in onboard if f[3] == "rx"],
                                            "device->onboard"),
                                           ([f for f in onboard if f[3] == "tx"], [f for f in plant if f[3] == "tx"],
                                            "onboard->device")):
            latencies, u, lo = _match(sends, receipts)
            unmatched += u
            lost += lo
            for i, values in sorted(latencies.items()):
                st = _stats(np.array(values))
                per_id[f"0x{i:03X}"] = {"count": st["count"], "p50_us": st["p50"], "p99_us": st["p99"],
                                        "p99_9_us": st["p99_9"], "max_us": st["max"], "direction": direction}
    span_s = (wire[-1][0] - wire[0][0]) / 1e9
    bits = sum(frame_bits(i, d) for _, i, d, _ in wire)
    worst = max(per_id.items(), key=lambda kv: kv[1]["p99_us"], default=None)
    return {"bitrate_bit_s": bitrate,
            "load_percent": round(100.0 * bits / bitrate / span_s, 2) if span_s > 0 else None,
            "peak_load_percent": round(max(load[1]), 2) if load[1] else None,
            "frames": len(wire), "lost": lost if per_id else None, "unmatched_receipts": unmatched,
            "error_frames": None, "max_queue_depth": None,
            "latency_p99_us_worst": worst[1]["p99_us"] if worst else None, "worst_id": worst[0] if worst else None,
            "latency": "receive time in one process minus send time in the other, wall clock of one host"
            if per_id else "needs the plant's and the onboard file", "per_id": per_id}


def _is_realtime(path: Path) -> bool:
    return _read_mcap_extras(path)[0].get("clock") == "wall"


# -- from a summary -----------------------------------------------------------------------------------

def _agv_summary(summary: dict[str, Any] | None, serial: str) -> dict[str, Any] | None:
    if summary is None:
        return None
    if "agvs" in summary:
        entry: dict[str, Any] | None = summary["agvs"].get(serial)
        return entry
    return summary


def _timing_of(summary: dict[str, Any], serial: str) -> dict[str, Any]:
    if "agvs" in summary:
        groups: dict[str, Any] = summary.get("timing", {}).get("onboard_rate_groups", {}).get(serial, {})
        return groups
    timing: dict[str, Any] = summary.get("timing", {})
    groups_only: dict[str, Any] = timing.get("onboard_rate_groups", timing)
    return groups_only


def _groups_from_summary(timing: dict[str, Any]) -> dict[str, Any]:
    groups: dict[str, Any] = {}
    for group, t in sorted(timing.items()):
        if not isinstance(t, dict) or not t.get("count"):
            continue
        own, wall = t.get("period_scheduled_clock", {}), t.get("period_wall_clock", {})

        def period(p: dict[str, Any]) -> dict[str, Any]:
            return {"count": p.get("count", 0), "p50": p.get("error_p50_us"), "p99": p.get("error_p99_us"),
                    "p99_9": p.get("error_p99_9_us", NOT_RECORDED), "min": p.get("error_min_us"),
                    "max": p.get("error_max_us")}
        groups[group] = {
            "rate_hz": t.get("rate_hz"), "deadline_us": t.get("deadline_us"),
            "execution_us": {"count": t["count"], "mean": t.get("mean_us"), "p50": t.get("p50_us"),
                             "p99": t.get("p99_us"), "p99_9": t.get("p99_9_us", NOT_RECORDED), "max": t.get("max_us")},
            "overruns": t.get("overruns", 0),
            "period_error_us": period(own), "late_periods": own.get("late", 0),
            "wall_period_error_us": period(wall), "wall_late_periods": wall.get("late", 0),
            "quantiles_us": t.get("quantiles_us"), "wall_period_error_quantiles_us": wall.get("error_quantiles_us"),
        }
    return groups


def _can_from_summary(agv: dict[str, Any] | None) -> dict[str, Any] | str:
    bus = None if agv is None else agv.get("can_bus")
    if not bus or bus.get("bitrate_bit_s") is None:
        return NOT_RECORDED
    per_id = bus.get("per_id", {})
    worst = max(per_id.items(), key=lambda kv: kv[1]["p99_us"], default=None)
    return {"bitrate_bit_s": bus["bitrate_bit_s"], "load_percent": bus.get("load_percent"),
            "peak_load_percent": bus.get("peak_load_percent"), "frames": bus.get("frames"), "lost": bus.get("lost"),
            "error_frames": bus.get("error_frames"), "max_queue_depth": bus.get("max_queue_depth"),
            "latency_p99_us_worst": worst[1]["p99_us"] if worst else None, "worst_id": worst[0] if worst else None,
            "per_id": per_id}


def _inference_from_summary(agv: dict[str, Any] | None) -> dict[str, Any] | str:
    """nav_node's summary (`navigation_policy`): its histogram's p50 / p99 / max, the misses."""
    nav = None if agv is None else agv.get("navigation_policy")
    if not isinstance(nav, dict) or not nav.get("inferences"):
        return POLICY_NOTE
    lat = nav.get("latency_us", {})
    return {"count": nav["inferences"], "p50": lat.get("p50"), "p99": lat.get("p99"), "p99_9": NOT_RECORDED,
            "max": lat.get("max"), "unit": "us", "budget_ms": nav.get("budget_ms"),
            "budget_misses": nav.get("budget_misses", 0)}


def _summary_clock(summary: dict[str, Any]) -> str:
    if summary.get("mode") == "realtime":  # `agv onboard run` (hil/realtime_onboard.py)
        return "wall"
    return "simulated" if "lockstep_steps" in summary.get("timing", {}) else "unknown"


def _stalls_of(summary: dict[str, Any] | None) -> dict[str, Any] | None:
    """A real-time process's stalls and their causes (hil.realtime.Stall), from its summary."""
    if not summary:
        return None
    stalls = summary.get("timing", {}).get("realtime_scheduler", {}).get("stalls")
    return stalls if isinstance(stalls, dict) else None


def profile_summary(summary: dict[str, Any], source: str) -> Profile:
    if "agvs" in summary:
        serials = list(summary["agvs"])
    else:
        serials = [str(summary.get("serial_number", summary.get("agv", "agv")))]
    profile: Profile = {"profile_version": PROFILE_VERSION, "source": source, "kind": "summary",
                        "clock": _summary_clock(summary),
                        "agvs": {}}
    for serial in serials:
        profile["agvs"][serial] = {
            "rate_groups": _groups_from_summary(_timing_of(summary, serial)),
            "can_bus": _can_from_summary(_agv_summary(summary, serial)),
            "zenoh": NOT_RECORDED, "policy_inference": _inference_from_summary(_agv_summary(summary, serial)),
            "end_to_end": NOT_RECORDED,
        }
    stalls = _stalls_of(summary)
    if stalls is not None:
        profile["stalls"] = {str(summary.get("process", "process")): stalls}
    return profile


def load_profile(run: Path | list[Path], from_s: float = 0.0) -> tuple[Profile, dict[str, Any] | None]:
    """The profile of RUN (see the module doc; several MCAP logs: one real-time run's) and, from MCAP
    logs, the series for the plots. `from_s` applies to MCAP logs only: a summary's histograms cover the
    whole run."""
    paths = run if isinstance(run, list) else [run]
    if len(paths) == 1 and paths[0].is_dir() and sorted(paths[0].glob("*.mcap")):
        paths = sorted(paths[0].glob("*.mcap"))
    if len(paths) > 1 or (paths[0].suffix == ".mcap" and _is_realtime(paths[0])):
        if not all(p.suffix == ".mcap" for p in paths):
            raise ValueError(f"several runs given ({', '.join(map(str, paths))}): only MCAP logs of one run merge")
        if not all(_is_realtime(p) for p in paths):
            raise ValueError("only a real-time run's MCAP logs merge; a lockstep run has one")
        return profile_realtime(paths, from_s)
    path = paths[0]
    if path.suffix == ".mcap":
        return profile_mcap(path, from_s)
    if path.is_dir():
        path = path / "summary.json"
    data = json.loads(path.read_text(encoding="utf-8"))
    if "profile_version" in data:
        return data, None
    return profile_summary(data, str(path)), None


# -- output -------------------------------------------------------------------------------------------

def _fmt(value: Any) -> str:
    if isinstance(value, float | int) and not isinstance(value, bool):
        return f"{value:.1f}" if isinstance(value, float) else str(value)
    return "-" if value is None or value == NOT_RECORDED else str(value)


def _sent_from_note(stats: dict[str, Any]) -> str:
    return " (send time from the VDA 5050 header: ms resolution)" if stats.get("sent_from") == "header" else ""


def format_table(profile: Profile) -> str:
    lines = [f"profile of {profile['source']} ({profile['kind']}, {profile['clock']} clock)"]
    for serial, agv in profile["agvs"].items():
        lines += ["", f"{serial}: rate groups (us; period error on the group's own clock, then on the wall clock)",
                  f"  {'group':<11} {'runs':>6} {'exec p50':>9} {'p99':>8} {'p99.9':>8} {'max':>8} {'overrun':>7}"
                  f" {'period p99':>10} {'max':>7} {'late':>5} {'wall p99':>9} {'wall max':>9}"]
        for group, g in agv["rate_groups"].items():
            e, p, w = g["execution_us"], g["period_error_us"], g["wall_period_error_us"]
            lines.append(f"  {group:<11} {e['count']:>6} {_fmt(e.get('p50')):>9} {_fmt(e.get('p99')):>8} "
                         f"{_fmt(e.get('p99_9')):>8} {_fmt(e.get('max')):>8} {g['overruns']:>7} "
                         f"{_fmt(p.get('p99')):>10} {_fmt(p.get('max')):>7} {g['late_periods']:>5} "
                         f"{_fmt(w.get('p99')):>9} {_fmt(w.get('max')):>9}")
        cpu_rows = [(group, g["execution_cpu_us"]) for group, g in agv["rate_groups"].items()
                    if "execution_cpu_us" in g]
        if cpu_rows:
            lines.append("  CPU time per run (us; the wall-clock figures above include waiting for a CPU):")
            lines += [f"  {group:<11} {c['count']:>6} {_fmt(c.get('p50')):>9} {_fmt(c.get('p99')):>8} "
                      f"{_fmt(c.get('p99_9')):>8} {_fmt(c.get('max')):>8}" for group, c in cpu_rows]
        can = agv["can_bus"]
        if isinstance(can, dict):
            if "latency" in can:
                lines.append(f"  CAN latency: {can['latency']}")
            lines.append(f"  CAN bus: load {can['load_percent']} % (peak {can['peak_load_percent']} % over 100 ms) at "
                         f"{can['bitrate_bit_s'] // 1000} kbit/s; latency p99 worst {can['latency_p99_us_worst']} us "
                         f"({can['worst_id']}); lost {can['lost']}, error frames {can['error_frames']}")
            worst = sorted(can["per_id"].items(), key=lambda kv: -kv[1]["p99_us"])[:TABLE_CAN_IDS]
            for name, s in worst:
                lines.append(f"    {name}: {s['count']} frames, latency p50 {s['p50_us']} / p99 {s['p99_us']} / "
                             f"max {s['max_us']} us" + (f" ({s['direction']})" if "direction" in s else ""))
        else:
            lines.append(f"  CAN bus: {can}")
        zenoh = agv["zenoh"]
        if isinstance(zenoh, dict):
            for topic, s in zenoh.items():
                text = s if isinstance(s, str) else (f"{s['count']} msgs, p50 {s['p50']:.2f} / p99 {s['p99']:.2f} / "
                                                     f"max {s['max']:.2f} ms" + _sent_from_note(s))
                lines.append(f"  Zenoh {topic} latency (publish to delivery): {text}")
        else:
            lines.append(f"  Zenoh latency: {zenoh}")
        inf = agv["policy_inference"]
        if isinstance(inf, dict):
            lines.append(f"  policy inference latency: {inf['count']} inferences, p50 {_fmt(inf.get('p50'))} / p99 "
                         f"{_fmt(inf.get('p99'))} / p99.9 {_fmt(inf.get('p99_9'))} / max {_fmt(inf.get('max'))} us; "
                         f"{inf['budget_misses']} past the {inf['budget_ms']:g} ms budget")
        else:
            lines.append(f"  policy inference latency: {inf}")
        e2e = agv["end_to_end"]
        if isinstance(e2e, dict) and e2e.get("count"):
            lines.append("  end-to-end (order arrived -> first RPDO1 torque that turns its wheel): "
                         f"{e2e['count']} orders, "
                         f"p50 {e2e['p50']:.2f} / max {e2e['max']:.2f} ms "
                         f"({e2e['arrived_while_driving']} of {e2e['orders']} arrived while driving, "
                         f"{e2e.get('waited_on_action', 0)} waited for a running action)")
        else:
            lines.append(f"  end-to-end latency: {e2e if isinstance(e2e, str) else 'no order found the wheels idle'}")
    for process, st in profile.get("stalls", {}).items():
        causes = ", ".join(f"{n} {cause}" for cause, n in st["by_cause"].items())
        lines += ["", f"{process} process: stalls (a start {st['late_start_ms']:g} ms late or a run over its "
                  f"deadline): {causes}; host steal {st['host_steal_s']:.2f} s"]
        for x in st["largest"][:TABLE_STALLS]:
            lines.append(f"  {x['t_s']:>9.3f} s {x['group']:<15} {x['kind']:<10} {x['excess_ms']:>7.2f} ms: "
                         f"{x['cause']} (running {x['running_ms']:.2f}, runqueue {x['runqueue_wait_ms']:.2f}, "
                         f"gc {x['gc_ms']:.2f}, backlog {x.get('backlog_ms', 0.0):.2f} ms; "
                         f"{x.get('page_faults', 0)} page faults)")
    return "\n".join(lines)


def write_plots(profile: Profile, series: dict[str, Any] | None, out_dir: Path, prefix: str = "profile_") -> list[Path]:
    """Histograms of execution time and wall-clock period error per group, CAN load over time (from an
    MCAP log); from a summary, the quantile curves of its histograms instead."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    groups = sorted({g for agv in profile["agvs"].values() for g in agv["rate_groups"]})
    if not groups:
        return written
    for key, title, fname in (("execution_us", "execution time", "execution_time"),
                              ("period_error_wall_us", "period error (wall clock)", "period_error")):
        fig, axes = plt.subplots(len(groups), 1, figsize=(8, 1.9 * len(groups)), dpi=100, squeeze=False)
        for ax, group in zip(axes[:, 0], groups, strict=True):
            for serial, agv in profile["agvs"].items():
                if series is not None:
                    values = series[key].get(group, {}).get(serial)
                    if values is not None and len(values):
                        line = ax.hist(values, bins=_bins(values, key), histtype="step", log=True, label=serial)[2]
                        cpu = series["execution_cpu_us"].get(group, {}).get(serial) if key == "execution_us" else None
                        if cpu is not None and len(cpu):
                            color = line[0].get_edgecolor() if line else None
                            ax.hist(cpu, bins=_bins(cpu, key), histtype="step", log=True, ls="--", color=color,
                                    label=f"{serial} CPU time")
                        if key == "execution_us":
                            ax.set_xscale("log")
                else:
                    g = agv["rate_groups"].get(group, {})
                    q = g.get("quantiles_us" if key == "execution_us" else "wall_period_error_quantiles_us")
                    if q:
                        ax.plot(list(q.values()), [float(k) for k in q], marker=".", label=serial)
                        ax.set_ylabel("percentile")
            ax.set_title(f"{group}: {title}", fontsize=9)
            ax.set_xlabel("us", fontsize=8)
            ax.legend(fontsize=7)
        fig.tight_layout()
        path = out_dir / f"{prefix}{fname}.png"
        fig.savefig(path)
        plt.close(fig)
        written.append(path)
    if series is not None and any(t for t, _ in series["can_load"].values()):
        fig, ax = plt.subplots(figsize=(8, 3), dpi=100)
        for serial, (t_s, load) in series["can_load"].items():
            ax.plot(t_s, load, lw=0.8, label=serial)
        ax.set_xlabel("run time (s)")
        ax.set_ylabel("CAN load per 100 ms (%)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = out_dir / f"{prefix}can_load.png"
        fig.savefig(path)
        plt.close(fig)
        written.append(path)
    if series is not None and any(len(v) for v in series["inference_us"].values()):
        fig, ax = plt.subplots(figsize=(8, 3), dpi=100)
        for serial, values in series["inference_us"].items():
            bins: Any = _bins(values, "execution_us")
            ax.hist(values, bins=bins, histtype="step", log=True, label=serial)
        ax.set_xscale("log")
        ax.set_xlabel("policy inference, observation and actor (us, wall clock)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = out_dir / f"{prefix}policy_inference.png"
        fig.savefig(path)
        plt.close(fig)
        written.append(path)
    return written


def _bins(values: np.ndarray[Any, Any], key: str) -> np.ndarray[Any, Any] | int:
    """Geometric bins for execution times (tens of us to tens of ms), linear ones for period errors."""
    if key != "execution_us":
        return 120
    low, high = max(float(np.min(values)), 1.0), max(float(np.max(values)), 2.0)
    return np.geomspace(low, high * 1.001, 80)


# -- compare ------------------------------------------------------------------------------------------

def tracked_metrics(profile: Profile) -> dict[str, float]:
    """What `compare` watches, all in microseconds: per AGV and group the p99 execution time and p99
    period error (the group's own clock); per AGV the worst identifier's CAN latency p99, the
    end-to-end latency p99 and the policy inference p99. The execution time of a simulated-clock run
    recorded in MCAP is its CPU time (`execution_cpu_p99_us`): on the wall clock it also holds the time
    the bench's process waited for a CPU, which on a shared machine is larger than the code's own cost (decision in
    docs/decisions.md); a summary, and a real-time run, give the wall clock's."""
    out: dict[str, float] = {}
    for serial, agv in profile["agvs"].items():
        for group, g in agv["rate_groups"].items():
            cpu = g.get("execution_cpu_us") if profile.get("clock") == "simulated" else None
            execution = ("execution_cpu_p99_us", cpu.get("p99")) if cpu else ("execution_p99_us",
                                                                              g["execution_us"].get("p99"))
            for name, value in (execution, ("period_error_p99_us", g["period_error_us"].get("p99"))):
                if isinstance(value, int | float):
                    out[f"{serial}.{group}.{name}"] = float(value)
        can = agv["can_bus"]
        if isinstance(can, dict) and isinstance(can.get("latency_p99_us_worst"), int | float):
            out[f"{serial}.can.latency_p99_us"] = float(can["latency_p99_us_worst"])
        e2e = agv["end_to_end"]
        if isinstance(e2e, dict) and e2e.get("count"):
            out[f"{serial}.end_to_end_p99_us"] = float(e2e["p99"]) * 1000.0
        inf = agv.get("policy_inference")
        if isinstance(inf, dict) and isinstance(inf.get("p99"), int | float):
            out[f"{serial}.policy_inference_p99_us"] = float(inf["p99"])
    return out


def parse_threshold(text: str) -> float:
    """'10%' or '10' -> 0.10."""
    value = float(text.strip().removesuffix("%"))
    if value < 0 or not math.isfinite(value):
        raise ValueError(f"a regression threshold must be a non-negative percentage, got {text!r}")
    return value / 100.0


def compare(a: Profile, b: Profile, max_regression: float, min_delta_us: float = 0.0) -> tuple[list[str], list[str]]:
    """(regressions, notes): a tracked metric of B regresses when it exceeds A's by more than
    `max_regression` (relative) and by more than `min_delta_us`."""
    ma, mb = tracked_metrics(a), tracked_metrics(b)
    regressions: list[str] = []
    notes = [f"{k}: only in A" for k in sorted(ma.keys() - mb.keys())]
    notes += [f"{k}: only in B" for k in sorted(mb.keys() - ma.keys())]
    for key in sorted(ma.keys() & mb.keys()):
        va, vb = ma[key], mb[key]
        grew = vb - va
        if grew > min_delta_us and vb > va * (1.0 + max_regression):
            rel = f"+{100.0 * grew / va:.0f} %" if va > 0 else "from 0"
            regressions.append(f"{key}: {va:.1f} -> {vb:.1f} ({rel})")
    return regressions, notes


def main_profile(run: Path | list[Path], json_out: Path | None, plots: Path | None, from_s: float = 0.0,
                 plot_prefix: str = "profile_") -> int:
    profile, series = load_profile(run, from_s)
    print(format_table(profile))
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(profile, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {json_out}")
    if plots is not None:
        for path in write_plots(profile, series, plots, plot_prefix):
            print(f"wrote {path}")
    return 0


def main_compare(a: Path, b: Path, threshold: str, min_delta_us: float, from_s: float = 0.0) -> int:
    max_regression = parse_threshold(threshold)
    profile_b = load_profile(b, from_s)[0]
    regressions, notes = compare(load_profile(a, from_s)[0], profile_b, max_regression, min_delta_us)
    for note in notes:
        print(f"note: {note}")
    for line in regressions:
        print(f"REGRESSION {line}")
    checked = len(tracked_metrics(profile_b))
    print(f"agv profile compare: {len(regressions)} regression(s) over {checked} tracked metrics "
          f"(max {100 * max_regression:g} %, noise floor {min_delta_us:g} us)")
    return 1 if regressions else 0
