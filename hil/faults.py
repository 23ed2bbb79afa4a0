"""The fault catalogue of the benches: every way a scenario can make the vehicle's world fail.

A scenario's `faults:` list schedules entries of this catalogue, each at a simulated time, most on
one AGV; a few last for `duration_s` and then end by themselves. This module parses and checks them
(an unknown fault or a bad parameter is a load-time error naming the entry); `hil/fault_injector.py`
applies them to a running bench.

    faults:
      - {at_s: 12, agv: agv1, fault: drive_fault, drive: front_left, kind: overcurrent}
      - {at_s: 20, agv: agv1, fault: node_silence, node: imu, duration_s: 2}
      - {at_s: 5, fault: slippery_patch, min: [4, 1], max: [7, 3], friction_coefficient: 0.1}
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from interfaces.config_loading import Fields
from interfaces.layout import MAX_FRICTION_COEFFICIENT
from interfaces.rates import RATE_GROUPS
from interfaces.vehicle import WHEEL_NAMES

DRIVES = WHEEL_NAMES
SILENCEABLE_NODES = (*WHEEL_NAMES, "imu", "bms", "estop", "scanner", "marker_reader")
DRIVE_FAULT_KINDS = ("overcurrent", "overtemperature", "internal")
ONBOARD_GROUPS = tuple(g.name for g in RATE_GROUPS if g.owner == "onboard")

ParamValue = float | int | str | bool | tuple[float, float] | None
ParamParser = Callable[[Fields], dict[str, ParamValue]]


@dataclass(frozen=True)
class FaultType:
    name: str
    summary: str
    per_agv: bool  # False: a fault of the world (floor, crowd), not of one vehicle
    duration: str  # "none": instantaneous or latched; "optional": ends after duration_s if given; "required"
    parse: ParamParser


@dataclass(frozen=True)
class FaultSpec:
    """One scheduled fault, as read from the scenario."""

    index: int  # position in the scenario's list: names the fault in logs
    fault: str
    at_s: float
    agv: str | None
    duration_s: float | None
    params: Mapping[str, ParamValue]

    @property
    def label(self) -> str:
        where = f" on {self.agv}" if self.agv else ""
        return f"#{self.index} {self.fault}{where} at {self.at_s:g} s"


def _no_params(f: Fields) -> dict[str, ParamValue]:
    return {}


def _drive_fault(f: Fields) -> dict[str, ParamValue]:
    return {"drive": f.string("drive", choices=DRIVES),
            "kind": f.string("kind", "internal", choices=DRIVE_FAULT_KINDS)}


def _node_silence(f: Fields) -> dict[str, ParamValue]:
    return {"node": f.string("node", choices=SILENCEABLE_NODES)}


def _frame_loss(f: Fields) -> dict[str, ParamValue]:
    rate = f.number("rate")
    if not 0.0 < rate <= 1.0:
        raise f.error("rate", "a loss probability in (0, 1]", rate)
    return {"rate": rate}


def _error_frames(f: Fields) -> dict[str, ParamValue]:
    return {"count": f.integer("count", 1, min_value=1, max_value=10_000)}


def _imu_bias_step(f: Fields) -> dict[str, ParamValue]:
    params: dict[str, ParamValue] = {
        "gyro_rad_s": f.number("gyro_rad_s", 0.0, min_value=-10.0, max_value=10.0),
        "accel_x_m_s2": f.number("accel_x_m_s2", 0.0, min_value=-30.0, max_value=30.0),
        "accel_y_m_s2": f.number("accel_y_m_s2", 0.0, min_value=-30.0, max_value=30.0),
    }
    if not any(params.values()):
        raise f.error("gyro_rad_s", "a non-zero step in gyro_rad_s, accel_x_m_s2 or accel_y_m_s2", 0.0)
    return params


def _encoder_dropout(f: Fields) -> dict[str, ParamValue]:
    return {"drive": f.string("drive", choices=DRIVES)}


def _slippery_patch(f: Fields) -> dict[str, ParamValue]:
    low, high = f.point("min"), f.point("max")
    if not (low[0] < high[0] and low[1] < high[1]):
        raise f.error("max", f"a corner north-east of min {list(low)}", list(high))
    mu = f.number("friction_coefficient", min_value=0.0, exclusive_min=True, max_value=MAX_FRICTION_COEFFICIENT)
    return {"min": low, "max": high, "friction_coefficient": mu}


def _marker_misread(f: Fields) -> dict[str, ParamValue]:
    return {"count": f.integer("count", 1, min_value=1, max_value=1000),
            "wrong_id": f.integer("wrong_id", 0, min_value=0, max_value=65535)}


def _battery_sag(f: Fields) -> dict[str, ParamValue]:
    return {"voltage_drop_v": f.number("voltage_drop_v", min_value=0.1, max_value=100.0)}


def _estop(f: Fields) -> dict[str, ParamValue]:
    return {"resume": f.boolean("resume", True)}


def _pedestrian_step_in(f: Fields) -> dict[str, ParamValue]:
    return {"distance_ahead_m": f.number("distance_ahead_m", 1.5, min_value=0.3, max_value=10.0)}


def _onboard_group_delay(f: Fields) -> dict[str, ParamValue]:
    return {"group": f.string("group", "navigation", choices=ONBOARD_GROUPS),
            "delay_ms": f.number("delay_ms", 20.0, min_value=0.0, exclusive_min=True, max_value=1000.0)}


CATALOGUE: dict[str, FaultType] = {t.name: t for t in (
    FaultType("drive_fault", "a wheel drive trips (EMCY, CiA 402 FAULT)", True, "none", _drive_fault),
    FaultType("node_silence", "a node stops transmitting (heartbeat or frames lost)", True, "optional",
              _node_silence),
    FaultType("can_frame_loss", "each frame on the AGV's bus is lost with a probability", True, "optional",
              _frame_loss),
    FaultType("can_loss_burst", "every frame on the AGV's bus is lost for a while", True, "required", _no_params),
    FaultType("can_error_frames", "frames destroyed by error frames, retransmitted by the controllers", True,
              "none", _error_frames),
    FaultType("imu_bias_step", "the IMU's bias jumps", True, "optional", _imu_bias_step),
    FaultType("encoder_dropout", "a drive's encoder signal freezes", True, "required", _encoder_dropout),
    FaultType("slippery_patch", "a floor patch with low friction appears", False, "optional", _slippery_patch),
    FaultType("scanner_blinded", "the safety scanner's window is covered", True, "optional", _no_params),
    FaultType("scanner_stuck", "the safety scanner keeps sending the same scan", True, "optional", _no_params),
    FaultType("marker_misread", "the floor-marker reader reports a wrong code", True, "none", _marker_misread),
    FaultType("battery_sag", "the pack voltage drops (a weak cell)", True, "optional", _battery_sag),
    FaultType("estop", "the e-stop is pressed (and released after duration_s)", True, "optional", _estop),
    FaultType("pedestrian_step_in", "a pedestrian steps into the AGV's path", True, "none", _pedestrian_step_in),
    FaultType("onboard_group_delay", "an onboard rate group does delay_ms more CPU work per run (a slow node)", True,
              "optional", _onboard_group_delay),
)}

_COMMON_KEYS = {"at_s", "agv", "fault", "duration_s"}
# Faults that end by restoring one part: two of a group on one target may not overlap in time, or
# the first to end would end the other too.
_RESTORE_GROUP = {"scanner_blinded": "scanner", "scanner_stuck": "scanner"}
# Each of these undoes only itself: patches are zones of their own, bias steps add up and subtract.
_INDEPENDENT = frozenset({"slippery_patch", "imu_bias_step"})


def parse_faults(f: Fields, agv_serials: tuple[str, ...], time_limit_s: float,
                 floor_size_m: tuple[float, float]) -> tuple[FaultSpec, ...]:
    """The scenario's `faults:` list, checked entry by entry against the catalogue."""
    faults: list[FaultSpec] = []
    for index, entry in enumerate(f.mappings("faults", default=[])):
        name = entry.string("fault", choices=tuple(CATALOGUE))
        kind = CATALOGUE[name]
        at_s = entry.number("at_s", min_value=0.0)
        if at_s >= time_limit_s:
            raise entry.error("at_s", f"a time before the scenario's time_limit_s ({time_limit_s:g} s)", at_s)
        agv: str | None = None
        if kind.per_agv:
            agv = entry.string("agv", choices=agv_serials)
        elif entry.has("agv"):
            raise entry.error("agv", f"nothing: {name} is a fault of the world, not of one AGV", entry.string("agv"))
        duration_s: float | None = None
        if kind.duration == "required" or (kind.duration == "optional" and entry.has("duration_s")):
            duration_s = entry.positive("duration_s")
        elif entry.has("duration_s"):
            raise entry.error("duration_s", f"nothing: {name} does not end by itself", entry.number("duration_s"))
        params = kind.parse(entry)
        entry.reject_unknown(_COMMON_KEYS | set(params))
        if name == "slippery_patch":
            (x0, y0), (x1, y1), (w, h) = entry.point("min"), entry.point("max"), floor_size_m
            if min(x0, y0) < 0.0 or x1 > w or y1 > h:
                raise entry.error("max", f"a patch on the floor (0..{w:g}, 0..{h:g})", [[x0, y0], [x1, y1]])
        spec = FaultSpec(index, name, at_s, agv, duration_s, params)
        if kind.duration != "none":
            for other in faults:
                if _overlap(spec, other):
                    raise entry.error("at_s", f"a time outside fault {other.label} (same part, "
                                              f"{'open-ended' if other.duration_s is None else 'still active'})", at_s)
        faults.append(spec)
    return tuple(sorted(faults, key=lambda s: (s.at_s, s.index)))


def _overlap(a: FaultSpec, b: FaultSpec) -> bool:
    if CATALOGUE[b.fault].duration == "none" or a.agv != b.agv:
        return False
    if _RESTORE_GROUP.get(a.fault, a.fault) != _RESTORE_GROUP.get(b.fault, b.fault):
        return False
    if a.fault in ("node_silence", "encoder_dropout") and a.params != b.params:
        return False  # different nodes or drives
    if a.fault in _INDEPENDENT:
        return False
    a_end = math.inf if a.duration_s is None else a.at_s + a.duration_s
    b_end = math.inf if b.duration_s is None else b.at_s + b.duration_s
    return a.at_s < b_end and b.at_s < a_end


def describe_catalogue() -> list[dict[str, Any]]:
    """The catalogue for documentation and `--help` texts."""
    return [{"fault": t.name, "summary": t.summary, "per_agv": t.per_agv, "duration": t.duration}
            for t in CATALOGUE.values()]
