"""The watchdog table (onboard/watchdogs.py) and the reactions that cross the bus: the CiA 402 quick
stop of the drives, their re-enabling, and the master's recovery from a drive fault, first against
four real wheel-drive firmwares on a lockstep channel, then through the whole stack in the SIL bench
(onboard computer, vehicle firmware, plant, fleet manager), with the faults made where they happen
(a muted transceiver, a drive's own fault)."""

from __future__ import annotations

import itertools
import math
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from firmware_sim.device_bus import DeviceBus
from firmware_sim.wheel_drive_node import WheelDriveNode
from firmware_sim.wheel_port import WheelPort
from hil.lockstep_can import LockstepCanChannel
from hil.scenario import load_scenario
from hil.sil_bench import SilBench
from interfaces.can import layout
from interfaces.can.canopen_protocol import EmcyCode
from interfaces.can.cia402 import Controlword, DriveState
from interfaces.vda5050 import (
    PROTOCOL_VERSION,
    Action,
    ActionParameter,
    ActionStatus,
    ErrorLevel,
    InstantActions,
    State,
)
from interfaces.vehicle import load_vehicle
from onboard import watchdogs as wd
from onboard.can_interface import CanInterface
from onboard.canopen_master import CanopenMaster, MasterPhase
from onboard.sensor_frames import SensorFrames
from onboard.supervisor import Mode, Reaction

DOCS = Path(__file__).resolve().parents[2] / "docs" / "faults.md"
TICK_US = 1_000
CYCLE_US = 5_000


# -- the table ------------------------------------------------------------------------------------------
def test_names_are_unique_and_each_reaction_has_its_recovery() -> None:
    assert len(wd.WATCHDOG_BY_NAME) == len(wd.WATCHDOGS)
    for w in wd.WATCHDOGS:
        if w.reaction.latched:  # a resume clears it: no automatic hold, nothing to escalate to
            assert w.hold_us == 0 and w.escalate_us is None, w.name
        if w.reaction is Reaction.SLOW:
            assert w.speed_cap_m_s is not None and w.escalate_us is None, w.name
        else:
            assert w.speed_cap_m_s is None, w.name
        assert w.error_type and w.description and w.recovery and w.reference[0], w.name
    # A STOP never lasts for ever: it escalates, except the wait for the fleet (the fleet must act).
    stops = {w.name for w in wd.WATCHDOGS if w.reaction is Reaction.STOP and w.escalate_us is None}
    assert stops == {"order_update"}
    # Never drive blind: every scanner watchdog holds the protective field's stop.
    assert {w.name for w in wd.WATCHDOGS if w.blinds_field} == {"scanner_stale", "scanner_covered", "scanner_frozen"}


def test_thresholds_are_ordered_with_hysteresis() -> None:
    assert wd.POSITION_STD_SLOW_CLEAR_M < wd.POSITION_STD_SLOW_M < wd.POSITION_STD_LOST_M
    assert wd.POSITION_STD_SLOW_M <= wd.POSITION_STD_LOST_CLEAR_M < wd.POSITION_STD_LOST_M
    assert load_vehicle().limits.max_speed_m_s > wd.DEGRADED_SPEED_M_S


def test_localization_score_falls_from_one_to_zero_where_the_vehicle_stops() -> None:
    stds = np.linspace(0.0, 0.4, 81)
    scores = [wd.localization_score(float(s)) for s in stds]
    assert scores[0] == 1.0 and all(a >= b for a, b in itertools.pairwise(scores))
    assert wd.localization_score(wd.POSITION_STD_SLOW_M) == pytest.approx(0.6)
    assert wd.localization_score(wd.POSITION_STD_LOST_M) == 0.0 and wd.localization_score(1.0) == 0.0


def test_the_reaction_table_in_the_docs_is_the_table() -> None:
    assert wd.reaction_table_markdown() in DOCS.read_text(encoding="utf-8")


# -- the master against real drive firmware --------------------------------------------------------------
class DriveRig:
    """CanopenMaster and four WheelDriveNode firmwares on one lockstep channel; each wheel an inertia
    with viscous friction, so that a quick stop has something to brake."""

    def __init__(self) -> None:
        self.name = f"test-watchdogs-{uuid.uuid4().hex[:8]}"
        self.now_us = 0
        self.channel = LockstepCanChannel.get(self.name, lambda: self.now_us / 1e6)
        self._buses = [can.Bus(interface="agv_lockstep", channel=self.name) for _ in range(2)]
        firmware_bus, master_bus = self._buses
        self.device_bus = DeviceBus(firmware_bus)
        self.ports = [WheelPort() for _ in layout.DRIVE_NODE_IDS]
        spec = load_vehicle().drive
        self.drives = [WheelDriveNode(nid, spec, port) for nid, port in zip(layout.DRIVE_NODE_IDS, self.ports,
                                                                            strict=True)]
        for drive in self.drives:
            self.device_bus.add(drive)
        self.can = CanInterface(master_bus)
        self.master = CanopenMaster(self.can.send)
        self.can.route_to(self.master, SensorFrames())
        self.torques_nm = np.zeros(4)

    def tick(self) -> None:
        now = self.now_us
        if now % CYCLE_US == 0:
            self.can.poll(now)
            self.master.step(now)
            self.master.send_cycle(self.torques_nm)
        self.device_bus.step(now)
        for port in self.ports:
            port.speed_rad_s = 0.0 if port.brake_engaged else \
                port.speed_rad_s + (port.motor_torque_nm - 0.05 * port.speed_rad_s) / 0.22 * TICK_US / 1e6
            port.angle_rad += port.speed_rad_s * TICK_US / 1e6
            port.state_time_us = now + TICK_US
        self.now_us += TICK_US

    def run_until(self, condition: Callable[[], bool], within_us: int) -> int:
        start = self.now_us
        while not condition():
            assert self.now_us - start <= within_us, f"not within {within_us} us (phase {self.master.phase})"
            self.tick()
        return self.now_us - start

    def run_for(self, us: int) -> None:
        end = self.now_us + us
        while self.now_us < end:
            self.tick()

    def states(self) -> set[DriveState]:
        return {d.sm.state for d in self.drives}

    def close(self) -> None:
        for bus in self._buses:
            bus.shutdown()
        LockstepCanChannel.remove(self.name)


@pytest.fixture
def drives() -> Iterator[DriveRig]:
    rig = DriveRig()
    rig.run_until(lambda: rig.master.operational, 400_000)
    rig.torques_nm = np.full(4, 3.0)
    rig.run_for(200_000)
    assert all(p.speed_rad_s > 1.0 for p in rig.ports)
    yield rig
    rig.close()


def test_a_quick_stop_request_stops_every_drive_on_its_ramp_and_the_release_enables_them_again(
        drives: DriveRig) -> None:
    drives.master.request_quick_stop(True, drives.now_us)
    drives.run_until(lambda: drives.states() == {DriveState.SWITCH_ON_DISABLED}, 200_000)
    assert all(p.speed_rad_s == 0.0 and p.brake_engaged and p.motor_torque_nm == 0.0 for p in drives.ports)
    drives.run_for(100_000)
    # the vehicle's quick stop is no master fault: it keeps watching the drives, operational
    assert drives.master.phase is MasterPhase.OPERATIONAL and drives.master.stats.faults == []
    # what each drive latched from its last RPDO1: quick stop, and no torque demand
    assert all(d.store[(0x6040, 0)] == Controlword.QUICK_STOP and d.store[(0x6071, 0)] == 0 for d in drives.drives)
    drives.master.request_quick_stop(False, drives.now_us)
    took_us = drives.run_until(lambda: drives.master.operational, 100_000)
    assert took_us <= 6 * CYCLE_US  # shutdown, switch on, enable operation: one status round trip each
    assert drives.states() == {DriveState.OPERATION_ENABLED} and drives.master.stats.quick_stops == 1
    drives.run_for(50_000)
    assert all(p.speed_rad_s > 0.1 and not p.brake_engaged for p in drives.ports)  # the torque acts again


def test_a_drive_fault_recovers_by_a_fault_reset_once_every_drive_is_heard(drives: DriveRig) -> None:
    drives.drives[2].inject_fault(EmcyCode.CONTROL)
    drives.run_until(lambda: drives.master.faulted, 3 * CYCLE_US)
    drives.run_for(200_000)
    assert drives.master.recovery_refusal(drives.now_us) is None
    assert drives.master.recover(drives.now_us) is None
    drives.run_until(lambda: drives.master.operational, 100_000)
    assert drives.states() == {DriveState.OPERATION_ENABLED}
    assert drives.master.stats.faults == [] and drives.master.stats.recoveries == 1
    assert [(f.kind, f.node_id) for f in drives.master.stats.cleared_faults] == [("driveFault", 3)]
    drives.run_for(50_000)
    assert not drives.master.faulted  # the reset cleared it in the drive: no new EMCY


def test_a_silent_drive_refuses_the_recovery(drives: DriveRig) -> None:
    drives.drives[1].crash()
    drives.run_until(lambda: len(drives.master.stats.faults) == 2, 400_000)  # PDO timeout, then heartbeat
    assert drives.master.recover(drives.now_us) == "no heartbeat from drive 2 (front_right)"
    assert drives.master.faulted and len(drives.master.stats.faults) == 2


def test_a_drive_whose_cause_persists_refuses_the_reset_and_faults_again(drives: DriveRig) -> None:
    drives.drives[0].inject_overtemperature()  # 5 K over the trip: minutes before it may be reset
    drives.run_until(lambda: drives.master.faulted, 20 * CYCLE_US)
    drives.run_for(100_000)
    assert drives.master.recover(drives.now_us) is None
    drives.run_until(lambda: drives.master.faulted, 1_200_000)  # the enable timeout: the drive stays in FAULT
    assert [f.kind for f in drives.master.stats.faults] == ["enableTimeout"]
    assert drives.drives[0].sm.state is DriveState.FAULT


# -- the whole stack -----------------------------------------------------------------------------------
SCENARIO = """\
scenario:
  name: watchdog_test
  layout: small_warehouse
  vehicle: mx1
  seed: 11
  time_limit_s: 60
  agvs:
    - {serial: agv1, start_node: P1}
  tasks:
    - {from: A2, to: C4, release_s: 0}
"""


@pytest.fixture
def bench(tmp_path: Path) -> Iterator[SilBench]:
    path = tmp_path / "watchdog_test.yaml"
    path.write_text(SCENARIO, encoding="utf-8")
    bench = SilBench(load_scenario(path), db_path=tmp_path / "fleet.sqlite")
    yield bench
    bench.close()


def _frame_id(name: str) -> int:
    return int(layout.sensor_database().get_message_by_name(name).frame_id)


def _speed_m_s(bench: SilBench) -> float:
    return math.hypot(*bench.rig("agv1").firmware.body.velocity_world)


def _drive_on(bench: SilBench) -> None:
    """Run until the vehicle cruises (it is on its way to the pick)."""
    t = 3.0
    while _speed_m_s(bench) < 0.7:
        t += 0.1
        assert t < 20.0, "the vehicle never got up to speed"
        bench.run(until_s=t)


def _run_until(bench: SilBench, condition: Callable[[], bool], within_s: float, step_s: float = 0.01) -> float:
    start = t = bench.clock.now_s()
    while not condition():
        assert t - start <= within_s, f"not within {within_s} s"
        t += step_s
        bench.run(until_s=t)
    return t - start


def _resume(bench: SilBench) -> tuple[str, str | None]:
    """An operator's resume through the fleet manager, and how the vehicle answered it (its state)."""
    action_id = bench.fleet.send_instant_action("agv1", "resume")
    computer = bench.rig("agv1").computer

    def answer() -> list[tuple[str, str | None]]:
        return [(a.action_status, a.result_description) for a in computer.build_state().action_states
                if a.action_id == action_id]

    _run_until(bench, lambda: bool(answer()), 1.0)
    return answer()[0]


def test_a_silent_estop_monitor_quick_stops_every_drive_through_cia402_until_resumed(bench: SilBench) -> None:
    rig = bench.rig("agv1")
    computer, firmware = rig.computer, rig.firmware
    _drive_on(bench)
    estop_id = frozenset({_frame_id(layout.ESTOP_FRAME)})
    firmware.bus.mute(estop_id)
    _run_until(bench, lambda: computer.supervisor.mode is Mode.FAULT, 0.2)
    assert computer.supervisor.reaction is Reaction.QUICK_STOP and computer.master.quick_stop_requested
    _run_until(bench, lambda: {d.sm.state for d in firmware.drives} == {DriveState.SWITCH_ON_DISABLED}, 1.0)
    # every drive went through its quick-stop ramp, commanded over RPDO1; the master did not fault
    assert all(d.store[(0x6040, 0)] == Controlword.QUICK_STOP for d in firmware.drives)
    assert computer.master.phase is MasterPhase.OPERATIONAL
    # the ramp stops the wheels faster than the floor's grip stops the chassis: it slides on to a stop
    _run_until(bench, lambda: _speed_m_s(bench) < 0.01, 0.5)
    assert all(p.brake_engaged for p in firmware.body.wheels)
    (error,) = [e for e in computer.errors() if e.error_type == "sensorStale"]
    assert error.error_level == ErrorLevel.FATAL
    status, why = _resume(bench)
    assert status is ActionStatus.FAILED and "e-stop monitor frames stopped arriving" in (why or "")
    firmware.bus.unmute(estop_id)
    bench.run(until_s=bench.clock.now_s() + 0.5)
    assert computer.supervisor.mode is Mode.FAULT  # heard again, still latched
    assert _resume(bench) == (ActionStatus.FINISHED, None)
    took_s = _run_until(bench, lambda: computer.supervisor.mode in (Mode.IDLE, Mode.AUTO), 0.2)
    assert took_s < 0.1 and {d.sm.state for d in firmware.drives} == {DriveState.OPERATION_ENABLED}
    assert not any(p.brake_engaged for p in firmware.body.wheels)


def test_a_silent_lift_brakes_at_the_stop_deceleration_then_the_drives_hold_the_vehicle(bench: SilBench) -> None:
    rig = bench.rig("agv1")
    computer, firmware = rig.computer, rig.firmware
    _drive_on(bench)
    firmware.bus.mute(frozenset({_frame_id(layout.LIFT_STATUS_FRAME)}))
    _run_until(bench, lambda: computer.supervisor.mode is Mode.FAULT, 0.4)
    assert computer.supervisor.reaction is Reaction.FAULT
    v0, t0 = _speed_m_s(bench), bench.clock.now_s()
    assert v0 > 0.7
    # a controlled stop: the drives stay enabled and follow the motion layer's braking
    _run_until(bench, lambda: _speed_m_s(bench) < 0.02, 2.0)
    decel_m_s2 = v0 / (bench.clock.now_s() - t0)
    stop_decel = load_vehicle().safety.stop_decel_m_s2
    assert 0.8 * stop_decel < decel_m_s2 < 1.2 * stop_decel
    # at standstill the drives are quick-stopped: their brakes hold it
    _run_until(bench, lambda: {d.sm.state for d in firmware.drives} == {DriveState.SWITCH_ON_DISABLED}, 0.2)
    assert all(p.brake_engaged for p in firmware.body.wheels)


def test_a_drive_fault_is_resumed_once_the_drive_is_heard(bench: SilBench) -> None:
    rig = bench.rig("agv1")
    computer, firmware = rig.computer, rig.firmware
    _drive_on(bench)
    firmware.drives[0].inject_fault(EmcyCode.CONTROL)
    drive_ids = frozenset(base + 1 for base in (layout.COB_EMCY_BASE, layout.COB_TPDO1_BASE, layout.COB_TPDO2_BASE,
                                                layout.COB_SDO_TX_BASE, layout.COB_HEARTBEAT_BASE))
    firmware.bus.mute(drive_ids)  # and its transceiver dies too
    _run_until(bench, lambda: len(computer.master.stats.faults) >= 2, 1.0)
    assert computer.supervisor.mode is Mode.FAULT and computer.supervisor.reaction is Reaction.QUICK_STOP
    assert [e.error_type for e in computer.errors()] == ["driveFault", "heartbeatLost"]
    status, why = _resume(bench)
    assert status is ActionStatus.FAILED and "the cause persists" in (why or "")
    firmware.bus.unmute(drive_ids)
    bench.run(until_s=bench.clock.now_s() + 0.5)
    assert _resume(bench) == (ActionStatus.FINISHED, None)
    _run_until(bench, lambda: computer.supervisor.mode in (Mode.IDLE, Mode.AUTO), 0.3)
    assert computer.master.operational and computer.master.stats.recoveries == 1
    assert {d.sm.state for d in firmware.drives} == {DriveState.OPERATION_ENABLED}
    assert [e for e in computer.errors() if e.error_level == ErrorLevel.FATAL] == []
    assert (Mode.BOOT in [m for _, m in computer.supervisor.transitions[-3:]])  # the drives were enabled again


def _score(state: State) -> float:
    assert state.agv_position is not None and state.agv_position.localization_score is not None
    return state.agv_position.localization_score


def test_without_floor_codes_the_growing_uncertainty_slows_the_vehicle_until_an_init_position(
        bench: SilBench) -> None:
    rig = bench.rig("agv1")
    computer, firmware = rig.computer, rig.firmware
    firmware.bus.mute(frozenset({_frame_id(layout.MARKER_FRAME)}))  # the floor-code reader's camera fails
    bench.run(until_s=1.0)
    assert _score(computer.build_state()) > 0.9
    _run_until(bench, lambda: computer.supervisor.reaction is Reaction.SLOW, 40.0, step_s=0.1)
    assert computer.ekf.position_std_m > wd.POSITION_STD_SLOW_M
    position = computer.build_state().agv_position
    assert position is not None and position.position_initialized  # still good enough to drive slowly
    assert _score(computer.build_state()) <= 0.6
    assert [e.error_type for e in computer.errors()] == ["localizationDegraded"]
    bench.run(until_s=bench.clock.now_s() + 1.0)  # braked down to the cap
    speeds = []
    for _ in range(60):
        bench.run(until_s=bench.clock.now_s() + 0.05)
        speeds.append(_speed_m_s(bench))
    assert computer.supervisor.may_drive  # still on its way, at the capped speed
    assert 0.2 < max(speeds) <= wd.DEGRADED_SPEED_M_S + 0.02
    body = firmware.body
    computer._instant_actions(InstantActions(
        0, "2026-01-01T00:00:00Z", PROTOCOL_VERSION, computer.link.manufacturer, "agv1",
        [Action("initPosition", "init-1", "NONE", action_parameters=[
            ActionParameter("x", body.x_m), ActionParameter("y", body.y_m), ActionParameter("theta", body.yaw_rad),
            ActionParameter("lastNodeId", computer.executor.last_node_id)])]), bench.clock.now_us())
    bench.run(until_s=bench.clock.now_s() + 0.05)
    assert computer.supervisor.reaction is Reaction.NONE and computer.errors() == []
    state = computer.build_state()
    assert state.agv_position is not None and state.agv_position.position_initialized and _score(state) > 0.9
