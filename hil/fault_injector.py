"""Applies a scenario's faults to a running bench at their simulated times, and ends them.

Each fault acts where the real failure would: on a node's firmware (a drive trips, the IMU's bias
jumps), on the wire (frames lost, error frames), on the world (a wet floor patch, a pedestrian). The
onboard computer and the fleet manager are never touched (the one exception is the operator of the
e-stop fault, who sends `resume` through the fleet manager, as a person would): how they react is
what the run shows.
Every start and end is written to the run log with what was done.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from firmware_sim.device_bus import DeviceBus
from hil.faults import DRIVES, FaultSpec
from hil.run_log import RunLog
from interfaces.can import layout
from interfaces.can.canopen_protocol import EmcyCode
from interfaces.layout import FrictionZone

if TYPE_CHECKING:
    from hil.sil_bench import AgvRig, SilBench

LOSS_SEED_TAG = 0xCA7
OPERATOR_RESUME_DELAY_US = 1_000_000  # an operator presses "resume" a second after releasing the e-stop

StartFn = Callable[["SilBench", FaultSpec, int], str]
EndFn = Callable[["SilBench", FaultSpec, int], str]


@dataclass
class InjectedFault:
    spec: FaultSpec
    started_us: int
    ends_us: int | None
    detail: str
    ended_us: int | None = None


class FaultInjector:
    def __init__(self, bench: SilBench, faults: tuple[FaultSpec, ...], log: RunLog) -> None:
        self._bench = bench
        self._pending = list(faults)  # sorted by time
        self._log = log
        self.injected: list[InjectedFault] = []
        self._active: list[InjectedFault] = []
        self._deferred: list[tuple[int, str, Callable[[], str]]] = []  # (due, agv, action) e.g. operator resume

    def step(self, now_us: int) -> None:
        while self._pending and round(self._pending[0].at_s * 1e6) <= now_us:
            spec = self._pending.pop(0)
            detail = _STARTS[spec.fault](self._bench, spec, now_us)
            ends = None if spec.duration_s is None else now_us + round(spec.duration_s * 1e6)
            fault = InjectedFault(spec, now_us, ends, detail)
            self.injected.append(fault)
            self._log.add(now_us, "fault", spec.agv, "inject", f"{spec.label}: {detail}")
            if ends is not None:
                self._active.append(fault)
        for fault in [f for f in self._active if f.ends_us is not None and f.ends_us <= now_us]:
            self._active.remove(fault)
            fault.ended_us = now_us
            detail = _ENDS[fault.spec.fault](self._bench, fault.spec, now_us)
            self._log.add(now_us, "fault", fault.spec.agv, "end", f"{fault.spec.label}: {detail}")
        for item in [d for d in self._deferred if d[0] <= now_us]:
            self._deferred.remove(item)
            self._log.add(now_us, "bench", item[1], "operator", item[2]())

    def defer(self, due_us: int, agv: str, action: Callable[[], str]) -> None:
        self._deferred.append((due_us, agv, action))

    def report(self, log: RunLog, window_s: float = 30.0) -> list[dict[str, object]]:
        """Each injected fault with the reactions logged after it (same AGV or fleet-wide)."""
        out: list[dict[str, object]] = []
        for fault in self.injected:
            t0 = fault.started_us / 1e6
            reactions = log.after(t0, t0 + window_s, fault.spec.agv, sources=("onboard", "fleet", "plant", "bench"))
            onboard = [e for e in reactions if e.source == "onboard"]  # time-ordered by RunLog.after
            fleet = [e for e in reactions if e.source == "fleet"]
            out.append({
                "fault": fault.spec.fault,
                "label": fault.spec.label,
                "agv": fault.spec.agv,
                "injected_s": t0,
                "ended_s": None if fault.ended_us is None else fault.ended_us / 1e6,
                "detail": fault.detail,
                "first_onboard_reaction_s": round(onboard[0].t_s - t0, 6) if onboard else None,
                "first_fleet_reaction_s": round(fleet[0].t_s - t0, 6) if fleet else None,
                "reactions": [f"{e.t_s:.3f} s {e.source} {e.event}: {e.detail}" for e in reactions[:12]],
            })
        return out


# -- what each fault does --------------------------------------------------------------------------

def _rig(bench: SilBench, spec: FaultSpec) -> AgvRig:
    return bench.rig(str(spec.agv))


def _num(spec: FaultSpec, key: str) -> float:
    value = spec.params[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"{spec.label}: parameter {key} is {value!r}, not a number")  # the parser prevents it
    return float(value)


def _int(spec: FaultSpec, key: str) -> int:
    return round(_num(spec, key))


def _point(spec: FaultSpec, key: str) -> tuple[float, float]:
    value = spec.params[key]
    if not isinstance(value, tuple):
        raise TypeError(f"{spec.label}: parameter {key} is {value!r}, not a point")
    return (float(value[0]), float(value[1]))


def _drive_index(spec: FaultSpec) -> int:
    return DRIVES.index(str(spec.params["drive"]))


def _drive_fault(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    drive = _rig(bench, spec).firmware.drives[_drive_index(spec)]
    kind = spec.params["kind"]
    if kind == "overcurrent":
        drive.inject_overcurrent()
    elif kind == "overtemperature":
        drive.inject_overtemperature()
    else:
        drive.inject_fault(EmcyCode.GENERIC)
    return f"drive node {drive.node_id} ({spec.params['drive']}) {kind}"


def _transmit_ids(spec: FaultSpec) -> frozenset[int]:
    node = str(spec.params["node"])
    if node in DRIVES:
        nid = layout.DRIVE_NODE_IDS[DRIVES.index(node)]
        bases = (layout.COB_EMCY_BASE, layout.COB_TPDO1_BASE, layout.COB_TPDO2_BASE, layout.COB_SDO_TX_BASE,
                 layout.COB_HEARTBEAT_BASE)
        return frozenset(base + nid for base in bases)
    frames = {"imu": layout.IMU_FRAME, "bms": layout.BMS_FRAME, "estop": layout.ESTOP_FRAME,
              "scanner": layout.SCANNER_FRAME, "marker_reader": layout.MARKER_FRAME}
    return frozenset({layout.sensor_database().get_message_by_name(frames[node]).frame_id})


def _bus(bench: SilBench, spec: FaultSpec) -> DeviceBus:
    return _rig(bench, spec).firmware.bus


def _node_silence(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    ids = _transmit_ids(spec)
    _bus(bench, spec).mute(ids)
    return f"{spec.params['node']} transmits nothing (ids {', '.join(f'0x{i:03X}' for i in sorted(ids))})"


def _node_silence_end(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    _bus(bench, spec).unmute(_transmit_ids(spec))
    return f"{spec.params['node']} transmits again"


def _can_loss(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    rate = _num(spec, "rate")
    # Each fault entry draws its own stream from the run's seed: two AGVs never lose the same frames.
    rng = np.random.default_rng(np.random.SeedSequence([bench.seed, LOSS_SEED_TAG, spec.index]))
    _rig(bench, spec).channel.set_loss_rate(rate, rng)
    return f"each frame lost with probability {rate:g}"


def _can_loss_end(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    _rig(bench, spec).channel.set_loss_rate(0.0)
    return "frame loss ended"


def _can_burst(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    end_us = now_us + round((spec.duration_s or 0.0) * 1e6)
    _rig(bench, spec).channel.lose_between(now_us, end_us)
    return f"every frame lost until {end_us / 1e6:g} s"


def _can_burst_end(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    return f"burst over: {_rig(bench, spec).channel.bus_report()['lost']} frames lost so far"


def _can_error_frames(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    count = _int(spec, "count")
    _rig(bench, spec).channel.inject_error_frames(count)
    return f"the next {count} frames destroyed by error frames"


def _imu_bias(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    gyro, ax, ay = _num(spec, "gyro_rad_s"), _num(spec, "accel_x_m_s2"), _num(spec, "accel_y_m_s2")
    _rig(bench, spec).firmware.imu.inject_bias_step(gyro, (ax, ay))
    return f"bias step gyro {gyro:+g} rad/s, accel ({ax:+g}, {ay:+g}) m/s^2"


def _imu_bias_end(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    gyro, ax, ay = _num(spec, "gyro_rad_s"), _num(spec, "accel_x_m_s2"), _num(spec, "accel_y_m_s2")
    _rig(bench, spec).firmware.imu.inject_bias_step(-gyro, (-ax, -ay))
    return "bias back to its value before the step"


def _encoder_dropout(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    drive = _rig(bench, spec).firmware.drives[_drive_index(spec)]
    drive.inject_encoder_dropout(round((spec.duration_s or 0.0) * 1e6))
    return f"encoder of drive node {drive.node_id} ({spec.params['drive']}) frozen"


def _encoder_dropout_end(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    return "encoder signal back"


def _zone_id(spec: FaultSpec) -> str:
    return f"fault-{spec.index}"


def _slippery(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    (x0, y0), (x1, y1) = _point(spec, "min"), _point(spec, "max")
    mu = _num(spec, "friction_coefficient")
    bench.plant.add_friction_zone(FrictionZone(_zone_id(spec), x0, y0, x1, y1, mu))
    return f"floor ({x0:g}, {y0:g})-({x1:g}, {y1:g}) m now has friction coefficient {mu:g}"


def _slippery_end(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    bench.plant.remove_friction_zone(_zone_id(spec))
    return "patch dried"


def _scanner_blind(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    _rig(bench, spec).firmware.scanner.blind()
    return "scanner window covered"


def _scanner_stuck(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    _rig(bench, spec).firmware.scanner.stick()
    return "scanner repeats its last scan"


def _scanner_end(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    _rig(bench, spec).firmware.scanner.restore()
    return "scanner healthy again"


def _marker_misread(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    count, wrong = _int(spec, "count"), _int(spec, "wrong_id")
    _rig(bench, spec).firmware.marker_reader.misread(wrong_id=wrong, count=count)
    return f"the next {count} reads report marker {wrong}"


def _battery_sag(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    drop = _num(spec, "voltage_drop_v")
    _rig(bench, spec).firmware.bms.inject_sag(drop)
    return f"pack voltage {drop:g} V lower"


def _battery_sag_end(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    _rig(bench, spec).firmware.bms.inject_sag()
    return "pack voltage back"


def _estop(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    _rig(bench, spec).firmware.estop.pressed = True
    return "e-stop pressed"


def _estop_end(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    rig = _rig(bench, spec)
    rig.firmware.estop.pressed = False
    if spec.params["resume"]:
        serial = rig.serial

        def resume() -> str:
            action_id = bench.fleet.send_instant_action(serial, "resume")
            return f"operator sends instant action resume ({action_id}) to {serial}"

        bench.injector.defer(now_us + OPERATOR_RESUME_DELAY_US, serial, resume)
    return "e-stop released"


def _pedestrian(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    rig = _rig(bench, spec)
    distance = _num(spec, "distance_ahead_m")
    walker = bench.crowd_for_faults().step_into_path(rig.firmware.body, distance)
    return f"{walker.name} steps into the path {distance:g} m ahead"


class _DelayedGroup:
    """An onboard rate group's task followed by `delay_s` of busy work: a slow node. The work is
    counted in the thread's CPU time, so each run takes at least `delay_s` longer on the wall clock
    (more on a loaded machine, where the process waits for a CPU too). The onboard code is not changed;
    its own timer measures the longer execution."""

    def __init__(self, inner: Callable[[int], None], delay_s: float) -> None:
        self.inner = inner
        self.delay_s = delay_s

    def __call__(self, now_us: int) -> None:
        self.inner(now_us)
        end_ns = time.thread_time_ns() + round(self.delay_s * 1e9)
        while time.thread_time_ns() < end_ns:  # spins: a sleep would give the CPU away, not use it
            pass


def _group_delay(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    group = str(spec.params["group"])
    # The one fault inside the onboard computer's process: its task table, wrapped (decision in docs/decisions.md).
    tasks = _rig(bench, spec).computer._tasks
    tasks[group] = _DelayedGroup(tasks[group], _num(spec, "delay_ms") / 1000.0)
    return f"{group} does {_num(spec, 'delay_ms'):g} ms more work per run"


def _group_delay_end(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    group = str(spec.params["group"])
    tasks = _rig(bench, spec).computer._tasks
    task = tasks[group]
    if isinstance(task, _DelayedGroup):
        tasks[group] = task.inner
    return f"{group} back to its own execution time"


def _nothing_to_end(bench: SilBench, spec: FaultSpec, now_us: int) -> str:
    return "ended"


_STARTS: dict[str, StartFn] = {
    "drive_fault": _drive_fault, "node_silence": _node_silence, "can_frame_loss": _can_loss,
    "can_loss_burst": _can_burst, "can_error_frames": _can_error_frames, "imu_bias_step": _imu_bias,
    "encoder_dropout": _encoder_dropout, "slippery_patch": _slippery, "scanner_blinded": _scanner_blind,
    "scanner_stuck": _scanner_stuck, "marker_misread": _marker_misread, "battery_sag": _battery_sag,
    "estop": _estop, "pedestrian_step_in": _pedestrian, "onboard_group_delay": _group_delay,
}
_ENDS: dict[str, EndFn] = {
    "drive_fault": _nothing_to_end, "node_silence": _node_silence_end, "can_frame_loss": _can_loss_end,
    "can_loss_burst": _can_burst_end, "can_error_frames": _nothing_to_end, "imu_bias_step": _imu_bias_end,
    "encoder_dropout": _encoder_dropout_end, "slippery_patch": _slippery_end, "scanner_blinded": _scanner_end,
    "scanner_stuck": _scanner_end, "marker_misread": _nothing_to_end, "battery_sag": _battery_sag_end,
    "estop": _estop_end, "pedestrian_step_in": _nothing_to_end, "onboard_group_delay": _group_delay_end,
}
