"""`agv profile`: where the time goes in a run, and `agv profile compare` for CI.

RUN is one of:

- an MCAP log (`agv sil run --mcap FILE`, hil/mcap_log.py): every rate-group run, CAN frame and VDA 5050
  delivery is in it, so the figures are exact (nearest-rank percentiles over the samples), and its
  attached `summary.json` supplies the CAN bus model's per-identifier latencies;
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
from interfaces.can.layout import COB_RPDO1_BASE
from interfaces.rates import RATES

PROFILE_VERSION = 1
LOAD_WINDOW_US = 100_000  # CAN load over time: the bus model's window
NOT_RECORDED = "not recorded"
POLICY_NOTE = "not recorded (no policy in the stack yet: issue 5)"
QUANTILES = (50.0, 99.0, 99.9)
TABLE_CAN_IDS = 5  # the table lists the identifiers with the highest latency p99 (the JSON has all)
# A wheel torque that moves the vehicle: standing, the drives' PIDs hold a few per mille of rated torque.
START_TORQUE_PER_MILLE = 20
RPDO1_IDS = {COB_RPDO1_BASE + node for node in range(1, 5)}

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
    from_us = round(from_s * 1e6)
    for topic, _log_ns, _pub_ns, msg in _iter_json(path):
        parts = topic.strip("/").split("/")
        if len(parts) == 2 and parts[1] == "rate_groups":
            if msg["t_us"] >= from_us:
                runs[parts[0]][msg["group"]].append((msg["t_us"], msg["execution_ns"], msg["wall_start_ns"],
                                                     msg.get("execution_cpu_ns", -1)))
        elif len(parts) == 2 and parts[1] == "can":
            frames[parts[0]].append((msg["t_us"], msg["id"], bytes(msg["data"]), msg["dir"]))
        elif topic == "/zenoh/received":
            deliveries.append(msg)
    agvs = [a for a in meta.get("agvs", "").split(",") if a] or sorted(set(runs) | set(frames))
    bitrate = int(meta.get("can_bitrate_bit_s", "1000000"))
    profile: Profile = {"profile_version": PROFILE_VERSION, "source": str(path), "kind": "mcap",
                        "clock": meta.get("clock", "unknown"), "from_s": from_s, "agvs": {}}
    series: dict[str, Any] = {"execution_us": {}, "execution_cpu_us": {}, "period_error_wall_us": {}, "can_load": {}}
    for serial in agvs:
        groups: dict[str, Any] = {}
        for group, samples in sorted(runs.get(serial, {}).items()):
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
            series["execution_us"].setdefault(group, {})[serial] = exec_us
            if (arr[:, 3] >= 0).all():
                series["execution_cpu_us"].setdefault(group, {})[serial] = arr[:, 3] / 1000.0
            series["period_error_wall_us"].setdefault(group, {})[serial] = wall_err
        agv_frames = sorted(frames.get(serial, []))
        series["can_load"][serial] = _load_series(agv_frames, bitrate)
        profile["agvs"][serial] = {
            "rate_groups": groups,
            "can_bus": _can_from_summary(_agv_summary(summary, serial)),
            "zenoh": _zenoh(deliveries, serial),
            "policy_inference": POLICY_NOTE,
            "end_to_end": _end_to_end(agv_frames, [d for d in deliveries
                                                   if d["topic"] == "order" and d["receiver"] == serial]),
        }
        if not groups and summary is not None:  # recorded without the rate-group channel: the histograms'
            profile["agvs"][serial]["rate_groups"] = _groups_from_summary(_timing_of(summary, serial))
    return profile, series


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
        out[topic] = _stats(np.array(lat)) if lat else NOT_RECORDED
    return out


def _end_to_end(frames: list[tuple[int, int, bytes, str]], orders: list[dict[str, Any]]) -> dict[str, Any] | str:
    """From an order's delivery onboard to the first RPDO1 whose target torque reaches
    START_TORQUE_PER_MILLE after it, for orders that find every drive below it (standing: an order
    update while driving has nothing to start)."""
    rpdo = [(t, i, int.from_bytes(d[2:4], "little", signed=True)) for t, i, d, direction in frames
            if direction == "tx" and i in RPDO1_IDS and len(d) >= 4]
    if not orders or not rpdo:
        return NOT_RECORDED
    times = np.array([r[0] for r in rpdo])
    latencies_ms: list[float] = []
    while_driving = 0
    for order in sorted(orders, key=lambda d: d["received_us"]):
        arrival = order["received_us"]
        k = int(np.searchsorted(times, arrival, side="left"))
        last_torque = {i: tq for _, i, tq in rpdo[max(0, k - 8):k]}  # each drive's last command before it
        if any(abs(tq) >= START_TORQUE_PER_MILLE for tq in last_torque.values()):
            while_driving += 1
            continue
        first = next((t for t, _, tq in rpdo[k:] if abs(tq) >= START_TORQUE_PER_MILLE), None)
        if first is not None:
            latencies_ms.append((first - arrival) / 1000.0)
    stats: dict[str, Any] = _stats(np.array(latencies_ms)) if latencies_ms else {"count": 0}
    return {**stats, "orders": len(orders), "arrived_while_driving": while_driving, "unit": "ms"}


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


def _summary_clock(summary: dict[str, Any]) -> str:
    if summary.get("mode") == "realtime":  # `agv onboard run` (hil/realtime_onboard.py)
        return "wall"
    return "simulated" if "lockstep_steps" in summary.get("timing", {}) else "unknown"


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
            "zenoh": NOT_RECORDED, "policy_inference": POLICY_NOTE, "end_to_end": NOT_RECORDED,
        }
    return profile


def load_profile(path: Path, from_s: float = 0.0) -> tuple[Profile, dict[str, Any] | None]:
    """The profile of RUN (see the module doc) and, from an MCAP log, the series for the plots.
    `from_s` applies to MCAP logs only: a summary's histograms cover the whole run."""
    if path.suffix == ".mcap":
        return profile_mcap(path, from_s)
    if path.is_dir():
        logs = sorted(path.glob("*.mcap"))
        if len(logs) == 1:
            return profile_mcap(logs[0], from_s)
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
            lines.append(f"  CAN bus: load {can['load_percent']} % (peak {can['peak_load_percent']} % over 100 ms) at "
                         f"{can['bitrate_bit_s'] // 1000} kbit/s; latency p99 worst {can['latency_p99_us_worst']} us "
                         f"({can['worst_id']}); lost {can['lost']}, error frames {can['error_frames']}")
            worst = sorted(can["per_id"].items(), key=lambda kv: -kv[1]["p99_us"])[:TABLE_CAN_IDS]
            for name, s in worst:
                lines.append(f"    {name}: {s['count']} frames, latency p50 {s['p50_us']} / p99 {s['p99_us']} / "
                             f"max {s['max_us']} us")
        else:
            lines.append(f"  CAN bus: {can}")
        zenoh = agv["zenoh"]
        if isinstance(zenoh, dict):
            for topic, s in zenoh.items():
                text = s if isinstance(s, str) else (f"{s['count']} msgs, p50 {s['p50']:.2f} / p99 {s['p99']:.2f} / "
                                                     f"max {s['max']:.2f} ms")
                lines.append(f"  Zenoh {topic} latency (publish to delivery): {text}")
        else:
            lines.append(f"  Zenoh latency: {zenoh}")
        lines.append(f"  policy inference latency: {agv['policy_inference']}")
        e2e = agv["end_to_end"]
        if isinstance(e2e, dict) and e2e.get("count"):
            lines.append(f"  end-to-end (order delivered -> first RPDO1 torque >= {START_TORQUE_PER_MILLE} per mille): "
                         f"{e2e['count']} orders, "
                         f"p50 {e2e['p50']:.2f} / max {e2e['max']:.2f} ms "
                         f"({e2e['arrived_while_driving']} of {e2e['orders']} arrived while driving)")
        else:
            lines.append(f"  end-to-end latency: {e2e if isinstance(e2e, str) else 'no order found the wheels idle'}")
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
    period error (the group's own clock); per AGV the worst identifier's CAN latency p99 and the
    end-to-end latency p99. The execution time of a simulated-clock run recorded in MCAP is its CPU
    time (`execution_cpu_p99_us`): on the wall clock it also holds the time the bench's process
    waited for a CPU, which on a shared machine is larger than the code's own cost (decision in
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


def main_profile(run: Path, json_out: Path | None, plots: Path | None, from_s: float = 0.0) -> int:
    profile, series = load_profile(run, from_s)
    print(format_table(profile))
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(profile, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {json_out}")
    if plots is not None:
        for path in write_plots(profile, series, plots):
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
