"""CanopenMaster in lockstep against four real WheelDriveNode firmwares on a LockstepCanChannel.

The bench of these tests is the CAN half of the SIL bench: one simulated 1 ms clock, the firmware
stepped every 1 ms, the master (poll, step, send_cycle) every 5 ms before the firmware of the same
instant, as `RATE_GROUPS` orders them. A third endpoint on the channel records every frame on the
wire and injects frames of its own.
"""

from __future__ import annotations

import dataclasses
import math
import struct
import uuid
from collections.abc import Callable, Iterator

import can
import numpy as np
import pytest

from firmware_sim.device_bus import DeviceBus
from firmware_sim.wheel_drive_node import WheelDriveNode
from firmware_sim.wheel_port import WheelPort
from hil.lockstep_can import LockstepCanChannel
from interfaces.can import layout
from interfaces.can.canopen_protocol import EmcyCode, NmtCommand, NmtState
from interfaces.can.cia402 import Controlword, DriveState, decode_statusword
from interfaces.vehicle import DriveSpec, load_vehicle
from onboard.can_interface import CanInterface
from onboard.canopen_master import CanopenMaster, MasterConfig, MasterPhase
from onboard.sensor_frames import SensorFrames

TICK_US = 1_000  # device firmware period
CYCLE_US = 5_000  # wheel loop period (master.step + send_cycle)
NODE_IDS = layout.DRIVE_NODE_IDS
# Drive ratings that differ from the EDS defaults (10000 mNm, 16384 counts): the master can only know
# them by reading 0x6076 and 0x608F over SDO.
RATED_TORQUE_NM = 12.5
COUNTS_PER_REV = 8192
WHEEL_INERTIA_KG_M2 = 0.22
WHEEL_FRICTION_NM_S = 0.05

Frame = tuple[int, int, bytes]  # (instant in us, COB-ID, data)


def drive_spec() -> DriveSpec:
    # An ideal current loop (no torque lag): these tests check what the master commands, not how fast
    # the drives' motors follow it (tests/firmware_sim/test_wheel_drive_node.py does).
    return dataclasses.replace(load_vehicle().drive, rated_torque_nm=RATED_TORQUE_NM,
                               encoder_counts_per_rev=COUNTS_PER_REV, torque_time_constant_s=1e-9)


class MasterRig:
    """Master and drives on one lockstep channel, plus a monitor endpoint that logs the wire."""

    def __init__(self, config: MasterConfig | None = None, boot_delays_us: tuple[int, ...] = (50_000,) * 4,
                 plant: bool = False) -> None:
        self.name = f"test-master-{uuid.uuid4().hex[:8]}"
        self.now_us = 0  # the next instant to run
        self.last_us = -TICK_US  # the last instant run
        self.channel = LockstepCanChannel.get(self.name, lambda: self.now_us / 1e6)
        self._buses = [can.Bus(interface="agv_lockstep", channel=self.name) for _ in range(3)]
        firmware_bus, master_bus, self.monitor = self._buses
        self.device_bus = DeviceBus(firmware_bus)
        self.ports = [WheelPort() for _ in NODE_IDS]
        self.drives = [WheelDriveNode(nid, drive_spec(), port, boot_delay_us=delay)
                       for nid, port, delay in zip(NODE_IDS, self.ports, boot_delays_us, strict=True)]
        for drive in self.drives:
            self.device_bus.add(drive)
        self.can = CanInterface(master_bus)
        self.master = CanopenMaster(self._master_send, config=config or MasterConfig())
        self.can.route_to(self.master, SensorFrames())
        self.torques_nm = np.zeros(4)
        self.plant = plant
        self.hold_sync = False
        self._held: list[tuple[int, bytes]] = []
        self.frames: list[Frame] = []
        self.phases: list[tuple[int, MasterPhase]] = [(0, self.master.phase)]

    def _master_send(self, cob_id: int, data: bytes) -> None:
        if self.hold_sync and cob_id == layout.COB_SYNC:
            self._held.append((cob_id, data))
            return
        self.can.send(cob_id, data)

    # -- stepping -----------------------------------------------------------------------------------
    def tick(self) -> None:
        now = self.now_us
        if now % CYCLE_US == 0:
            self.can.poll(now)
            self.master.step(now)
            self.master.send_cycle(self.torques_nm)
            if self.master.phase is not self.phases[-1][1]:
                self.phases.append((now, self.master.phase))
        self.device_bus.step(now)
        if self.plant:
            self._integrate_wheels(now)
        self._record(now)
        self.last_us = now
        self.now_us += TICK_US

    def release_sync(self) -> None:
        """Send the SYNC held back in the last cycle and let the firmware see it at the same instant."""
        self.hold_sync = False
        for cob_id, data in self._held:
            self.can.send(cob_id, data)
        self._held.clear()
        self.device_bus.step(self.last_us)
        self._record(self.last_us)

    def run_until(self, condition: Callable[[], bool], within_us: int) -> int:
        """Tick until `condition` holds; returns the instant it first held after."""
        deadline = self.now_us + within_us
        while not condition():
            assert self.now_us <= deadline, f"condition not met within {within_us} us (phase {self.master.phase})"
            self.tick()
        return self.last_us

    def run_for(self, duration_us: int) -> None:
        end = self.now_us + duration_us
        while self.now_us < end:
            self.tick()

    def next_cycle(self) -> None:
        """Tick through the next wheel-loop instant."""
        self.tick()
        while self.last_us % CYCLE_US:
            self.tick()

    def boot(self) -> int:
        return self.run_until(lambda: self.master.operational, 300_000)

    def inject(self, cob_id: int, data: bytes, **flags: bool) -> None:
        self.monitor.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False, check=False, **flags))

    def _integrate_wheels(self, now: int) -> None:
        dt_s = TICK_US / 1e6
        for port in self.ports:
            if port.brake_engaged:
                port.speed_rad_s = 0.0
            else:
                net = port.motor_torque_nm - WHEEL_FRICTION_NM_S * port.speed_rad_s
                port.speed_rad_s += net / WHEEL_INERTIA_KG_M2 * dt_s
            port.angle_rad += port.speed_rad_s * dt_s
            port.state_time_us = now + TICK_US

    def _record(self, now: int) -> None:
        while (msg := self.monitor.recv(0.0)) is not None:
            self.frames.append((now, msg.arbitration_id, bytes(msg.data)))

    # -- reading the log ----------------------------------------------------------------------------
    def frames_of(self, cob_id: int, since_us: int = 0) -> list[Frame]:
        return [f for f in self.frames if f[1] == cob_id and f[0] >= since_us]

    def rpdos(self, node_id: int, since_us: int = 0) -> list[tuple[int, int, int]]:
        """(instant, controlword, torque per mille) of each RPDO1 the master sent to `node_id`."""
        rpdo = layout.rpdo1()
        out = []
        for t, _, data in self.frames_of(layout.COB_RPDO1_BASE + node_id, since_us):
            controlword, torque = rpdo.unpack(data)
            out.append((t, controlword, torque))
        return out

    def drive_states(self, node_id: int) -> list[DriveState]:
        tpdo2 = layout.tpdo2()
        return [decode_statusword(tpdo2.unpack(d)[0]) for _, _, d in self.frames_of(layout.COB_TPDO2_BASE + node_id)]

    def close(self) -> None:
        for bus in self._buses:
            bus.shutdown()
        LockstepCanChannel.remove(self.name)


@pytest.fixture
def make_rig() -> Iterator[Callable[..., MasterRig]]:
    rigs: list[MasterRig] = []

    def make(**kwargs: object) -> MasterRig:
        rig = MasterRig(**kwargs)  # type: ignore[arg-type]
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        rig.close()


@pytest.fixture
def rig(make_rig: Callable[..., MasterRig]) -> MasterRig:
    return make_rig()


def _entered(rig: MasterRig, phase: MasterPhase) -> int:
    return next(t for t, p in rig.phases if p is phase)


# -- boot -------------------------------------------------------------------------------------------
def test_boot_phases_in_order_within_200_ms(rig: MasterRig) -> None:
    rig.torques_nm = np.full(4, 5.0)  # asked for from the start; nothing may reach a drive before operational
    t_operational = rig.boot()
    assert [p for _, p in rig.phases] == [MasterPhase.RESETTING, MasterPhase.WAITING_BOOT, MasterPhase.CONFIGURING,
                                          MasterPhase.ENABLING, MasterPhase.OPERATIONAL]
    times = [t for t, _ in rig.phases]
    assert times == sorted(times)
    assert t_operational <= 200_000
    assert rig.master.stats.faults == []
    assert all(d.sm.state is DriveState.OPERATION_ENABLED for d in rig.drives)

    nmt = rig.frames_of(layout.COB_NMT)
    assert [(t, d) for t, _, d in nmt] == [
        (0, bytes([NmtCommand.RESET_COMMUNICATION, 0])),
        (_entered(rig, MasterPhase.ENABLING), bytes([NmtCommand.START, 0])),
    ]
    # NMT start only once every SDO transfer is answered
    sdo_times = [t for t, cob, _ in rig.frames if layout.node_of(cob)[0] == layout.COB_SDO_TX_BASE]
    assert len(sdo_times) == 5 * len(NODE_IDS) and max(sdo_times) < nmt[1][0]
    assert rig.master.sdo.transfers_done == 5 * len(NODE_IDS) and rig.master.sdo.transfers_failed == 0
    # the enable sequence: shutdown, switch on, enable operation, all with zero torque
    for nid in NODE_IDS:
        enabling = [(cw, tq) for t, cw, tq in rig.rpdos(nid) if t < t_operational]
        assert {tq for _, tq in enabling} == {0}
        words = [cw for cw, _ in enabling]
        assert Controlword.SHUTDOWN in words and Controlword.SWITCH_ON in words
        assert words.index(Controlword.SHUTDOWN) < words.index(Controlword.SWITCH_ON)
        assert words[-1] == Controlword.ENABLE_OPERATION
    rig.next_cycle()
    assert [rig.rpdos(nid, rig.last_us)[0][1:] for nid in NODE_IDS] == [(Controlword.ENABLE_OPERATION, 400)] * 4


def test_sync_not_sent_before_every_drive_booted(rig: MasterRig) -> None:
    rig.boot()
    last_boot_up = max(t for nid in NODE_IDS for t, _, d in rig.frames_of(layout.COB_HEARTBEAT_BASE + nid)
                       if d == bytes([NmtState.BOOT_UP]))
    syncs = rig.frames_of(layout.COB_SYNC)
    assert syncs and syncs[0][0] > last_boot_up
    waiting, configuring = _entered(rig, MasterPhase.WAITING_BOOT), _entered(rig, MasterPhase.CONFIGURING)
    assert not [s for s in syncs if waiting <= s[0] < configuring]
    assert all(s[2] == b"" for s in syncs)
    # from then on one SYNC every wheel-loop cycle
    start = rig.now_us
    rig.run_for(100_000)
    assert len(rig.frames_of(layout.COB_SYNC, start)) == 100_000 // CYCLE_US
    assert rig.master.stats.syncs_sent == len(rig.frames_of(layout.COB_SYNC))


def test_configuration_written_and_drive_ratings_learned(make_rig: Callable[..., MasterRig]) -> None:
    rig = make_rig(config=MasterConfig(max_torque_permille=1500))
    rig.boot()
    for drive in rig.drives:
        assert drive.nmt.heartbeat_period_ms == 100
        assert drive.store[(0x1017, 0)] == 100
        assert drive.store[(0x6060, 0)] == 10  # cyclic synchronous torque
        assert drive.store[(0x6072, 0)] == 1500
    for status in rig.master.drives.values():
        assert status.rated_torque_nm == RATED_TORQUE_NM
        assert status.counts_per_rev == COUNTS_PER_REV
        assert status.configured and status.mode_display == 10
        assert status.drive_state is DriveState.OPERATION_ENABLED
    # heartbeats every 100 ms, reporting OPERATIONAL
    start = rig.now_us
    rig.run_for(400_000)
    for nid in NODE_IDS:
        beats = rig.frames_of(layout.COB_HEARTBEAT_BASE + nid, start)
        assert len(beats) == 4 and {d for _, _, d in beats} == {bytes([NmtState.OPERATIONAL])}
        assert np.diff([t for t, _, _ in beats]).tolist() == [100_000] * 3
        assert rig.master.drives[nid].nmt_state is NmtState.OPERATIONAL
    assert rig.master.operational


# -- cyclic torque and speed ------------------------------------------------------------------------
def test_torques_reach_the_ports_on_the_next_sync_scaled_and_clamped(make_rig: Callable[..., MasterRig]) -> None:
    rig = make_rig(config=MasterConfig(max_torque_permille=1500))
    rig.boot()
    rig.next_cycle()
    rig.torques_nm = np.array([1.25, -2.5, 30.0, -40.0])
    rig.hold_sync = True
    rig.next_cycle()
    t = rig.last_us
    # the RPDOs are on the wire but not latched yet: a synchronous RPDO acts on SYNC
    assert [rpdo[1:] for nid in NODE_IDS for rpdo in rig.rpdos(nid, t)] == [
        (Controlword.ENABLE_OPERATION, 100), (Controlword.ENABLE_OPERATION, -200),
        (Controlword.ENABLE_OPERATION, 1500), (Controlword.ENABLE_OPERATION, -1500),
    ]
    assert [p.motor_torque_nm for p in rig.ports] == [0.0] * 4
    assert not rig.frames_of(layout.COB_SYNC, t)
    rig.release_sync()
    assert [p.motor_torque_nm for p in rig.ports] == pytest.approx([1.25, -2.5, 18.75, -18.75])
    assert [d.store[(0x6071, 0)] for d in rig.drives] == [100, -200, 1500, -1500]
    assert not any(p.brake_engaged for p in rig.ports)
    # rounding to the nearest per mille
    rig.torques_nm = np.array([0.0, 0.0126, -0.0124, 0.01874])
    rig.next_cycle()
    assert [d.store[(0x6071, 0)] for d in rig.drives] == [0, 1, -1, 1]
    assert rig.ports[1].motor_torque_nm == pytest.approx(0.0125)


def test_wheel_speeds_convert_counts_per_second(rig: MasterRig) -> None:
    rig.boot()
    true_speeds = [2.0 * math.pi, -math.pi, 10.0, 0.0]
    for port, speed in zip(rig.ports, true_speeds, strict=True):
        port.speed_rad_s = speed
        port.state_time_us = rig.now_us
    rig.run_for(50_000)
    measured = rig.master.wheel_speeds_rad_s()
    counts = [rig.master.drives[nid].velocity_counts_s for nid in NODE_IDS]
    assert measured.tolist() == pytest.approx([c * 2.0 * math.pi / COUNTS_PER_REV for c in counts], rel=1e-12)
    one_count_per_cycle = 2.0 * math.pi / COUNTS_PER_REV / (CYCLE_US / 1e6)
    assert measured.tolist() == pytest.approx(true_speeds, abs=one_count_per_cycle)
    assert counts[0] == pytest.approx(COUNTS_PER_REV, abs=200) and counts[1] < 0 and counts[3] == 0
    assert all(d.tpdo1_count > 0 for d in rig.master.drives.values())


def test_wheel_speeds_are_zero_before_the_resolution_is_known() -> None:
    master = CanopenMaster(lambda _cob, _data: None)
    master.handle(layout.COB_TPDO1_BASE + 1, layout.tpdo1().pack(100, 4096), 0)
    assert master.drives[1].velocity_counts_s == 4096
    assert master.wheel_speeds_rad_s().tolist() == [0.0] * 4


# -- faults -----------------------------------------------------------------------------------------
def _assert_quick_stopped(rig: MasterRig, node_ids: list[int], since_us: int) -> None:
    for nid in node_ids:
        drive = rig.drives[nid - 1]
        assert drive.sm.state is DriveState.SWITCH_ON_DISABLED, nid
        assert rig.ports[nid - 1].brake_engaged and rig.ports[nid - 1].motor_torque_nm == 0.0
        assert DriveState.QUICK_STOP_ACTIVE in rig.drive_states(nid)
        after = rig.rpdos(nid, since_us)
        assert after and {(cw, tq) for _, cw, tq in after} == {(Controlword.QUICK_STOP, 0)}


def test_crashed_drive_is_heartbeat_lost_and_the_others_quick_stop(make_rig: Callable[..., MasterRig]) -> None:
    rig = make_rig(plant=True)
    rig.boot()
    rig.torques_nm = np.full(4, 3.0)
    rig.run_for(150_000)
    assert all(p.speed_rad_s > 1.0 for p in rig.ports)
    t_crash = rig.now_us
    rig.drives[1].crash()
    # The silent drive's TPDO1 is missed first (4 SYNC periods): the vehicle stops at once ...
    t_fault = rig.run_until(lambda: rig.master.faulted, 400_000)
    fault = rig.master.stats.faults[0]
    assert (fault.kind, fault.node_id) == ("pdoTimeout", 2)
    assert t_fault - t_crash <= 5 * CYCLE_US + CYCLE_US
    # ... and the lost heartbeat is reported once the consumer time has run out.
    t_lost = rig.run_until(lambda: len(rig.master.stats.faults) == 2, 400_000)
    assert [(f.kind, f.node_id) for f in rig.master.stats.faults] == [("pdoTimeout", 2), ("heartbeatLost", 2)]
    last_beat = rig.master.drives[2].last_heartbeat_us
    assert last_beat is not None and last_beat < t_crash + CYCLE_US
    assert 250_000 < t_lost - last_beat <= 250_000 + CYCLE_US
    rig.run_for(200_000)
    _assert_quick_stopped(rig, [1, 3, 4], t_fault)
    assert all(p.speed_rad_s == 0.0 for p in rig.ports)
    assert rig.master.faulted and len(rig.master.stats.faults) == 2  # latched, each cause reported once


def test_emcy_from_a_drive_is_drive_fault(make_rig: Callable[..., MasterRig]) -> None:
    rig = make_rig(plant=True)
    rig.boot()
    rig.torques_nm = np.full(4, -3.0)
    rig.run_for(100_000)
    rig.drives[2].inject_fault(EmcyCode.OVER_CURRENT)
    t_fault = rig.run_until(lambda: rig.master.faulted, 2 * CYCLE_US)
    fault = rig.master.stats.faults[0]
    assert (fault.kind, fault.node_id) == ("driveFault", 3)
    assert "0x2310" in fault.description
    assert rig.master.drives[3].emcy_code == EmcyCode.OVER_CURRENT
    assert rig.master.stats.emcy_received == 1
    rig.run_for(50_000)
    assert rig.drives[2].sm.state is DriveState.FAULT
    _assert_quick_stopped(rig, [1, 2, 4], t_fault)


def test_drive_leaving_operation_enabled_is_drive_fault(rig: MasterRig) -> None:
    rig.boot()
    rig.drives[0].sm.on_controlword(Controlword.SWITCH_ON)  # the drive disables operation by itself
    rig.run_until(lambda: rig.master.faulted, 3 * CYCLE_US)
    fault = rig.master.stats.faults[0]
    assert (fault.kind, fault.node_id) == ("driveFault", 1)
    assert "switched on" in fault.description


def test_unexpected_reboot_is_drive_fault(rig: MasterRig) -> None:
    rig.boot()
    rig.inject(layout.COB_NMT, bytes([NmtCommand.RESET_COMMUNICATION, 4]))  # someone else resets drive 4
    rig.run_until(lambda: rig.master.faulted, 3 * CYCLE_US)
    fault = rig.master.stats.faults[0]
    assert (fault.kind, fault.node_id) == ("driveFault", 4)
    assert "rebooted" in fault.description


def test_drive_that_never_boots_gets_one_reset_retry_then_boot_timeout(make_rig: Callable[..., MasterRig]) -> None:
    rig = make_rig(boot_delays_us=(50_000, 51_000, 52_000, 10**12))
    t_fault = rig.run_until(lambda: rig.master.faulted, 4_200_000)
    resets = [t for t, _, d in rig.frames_of(layout.COB_NMT) if d == bytes([NmtCommand.RESET_COMMUNICATION, 0])]
    assert len(resets) == 2
    assert resets[0] == 0 and 2_000_000 < resets[1] <= 2_000_000 + 2 * CYCLE_US
    assert 2_000_000 < t_fault - resets[1] <= 2_000_000 + CYCLE_US
    assert [p for _, p in rig.phases] == [MasterPhase.RESETTING, MasterPhase.WAITING_BOOT, MasterPhase.RESETTING,
                                          MasterPhase.WAITING_BOOT, MasterPhase.FAULT]
    fault = rig.master.stats.faults[0]
    assert (fault.kind, fault.node_id) == ("bootTimeout", 4)
    assert "[4]" in fault.description
    # the three drives answered both resets, no SDO, NMT start or SYNC went out while waiting
    for nid in (1, 2, 3):
        boot_ups = [t for t, _, d in rig.frames_of(layout.COB_HEARTBEAT_BASE + nid) if d == b"\x00"]
        assert len(boot_ups) == 2 and boot_ups[1] == resets[1]
    assert not [f for f in rig.frames if layout.node_of(f[1])[0] == layout.COB_SDO_RX_BASE]
    assert not [f for f in rig.frames_of(layout.COB_SYNC) if f[0] < t_fault]
    assert len(rig.frames_of(layout.COB_NMT)) == 2


def test_drive_booting_late_is_caught_by_the_reset_retry(make_rig: Callable[..., MasterRig]) -> None:
    rig = make_rig(boot_delays_us=(50_000, 50_000, 50_000, 2_500_000))
    rig.run_until(lambda: rig.master.operational, 2_800_000)
    assert rig.master.stats.faults == []
    assert [p for _, p in rig.phases][:4] == [MasterPhase.RESETTING, MasterPhase.WAITING_BOOT,
                                              MasterPhase.RESETTING, MasterPhase.WAITING_BOOT]


def test_sdo_abort_during_configuration_is_sdo_failed(make_rig: Callable[..., MasterRig]) -> None:
    rig = make_rig(config=MasterConfig(max_torque_permille=2500))  # above the drives' 2000 rating
    rig.run_until(lambda: rig.master.faulted, 200_000)
    fault = rig.master.stats.faults[0]
    assert fault.kind == "sdoFailed"
    assert "0x06090030" in fault.description and "VALUE_RANGE_EXCEEDED" in fault.description
    assert "0x6072" in fault.description
    assert MasterPhase.ENABLING not in [p for _, p in rig.phases]
    assert bytes([NmtCommand.START, 0]) not in [d for _, _, d in rig.frames_of(layout.COB_NMT)]
    assert all(d.store[(0x6072, 0)] == 1000 for d in rig.drives)  # EDS default kept
    assert rig.master.sdo.transfers_failed >= 1


@pytest.mark.parametrize(("index", "subindex"), [(0x608F, 1), (0x6076, 0)])
def test_zero_rating_fails_configuration_instead_of_hanging(rig: MasterRig, index: int, subindex: int) -> None:
    rig.drives[1].store.set_local(index, subindex, 0)  # a drive reporting 0 counts/rev or 0 mNm rated torque
    rig.run_until(lambda: rig.master.faulted, 300_000)
    fault = rig.master.stats.faults[0]
    assert (fault.kind, fault.node_id) == ("sdoFailed", 2)
    assert f"0x{index:04X}" in fault.description
    assert MasterPhase.ENABLING not in [p for _, p in rig.phases]


def test_silent_drive_during_configuration_times_out_the_sdo(rig: MasterRig) -> None:
    rig.run_until(lambda: rig.master.phase is MasterPhase.CONFIGURING, 100_000)
    rig.drives[3].crash()
    rig.run_until(lambda: rig.master.faulted, 500_000)
    fault = rig.master.stats.faults[0]
    assert (fault.kind, fault.node_id) == ("sdoFailed", 4)
    assert "timeout after 3 attempts" in fault.description


# -- malformed frames -------------------------------------------------------------------------------
def test_malformed_frames_are_counted_and_ignored_on_the_bus(rig: MasterRig) -> None:
    rig.boot()
    rig.next_cycle()
    before = dataclasses.replace(rig.master.stats, faults=list(rig.master.stats.faults))
    rig.inject(layout.COB_TPDO1_BASE + 1, bytes(7))
    rig.inject(layout.COB_TPDO2_BASE + 2, bytes(2))
    rig.inject(layout.COB_HEARTBEAT_BASE + 3, bytes(2))
    rig.inject(layout.COB_EMCY_BASE + 4, struct.pack("<HB", EmcyCode.OVER_CURRENT, 1))  # 3 bytes
    rig.next_cycle()
    stats = rig.master.stats
    assert stats.malformed_frames == before.malformed_frames + 4
    assert stats.emcy_received == before.emcy_received
    assert stats.faults == [] and rig.master.operational
    rig.run_for(100_000)
    assert rig.master.operational


def test_malformed_frames_leave_the_drive_status_alone() -> None:
    master = CanopenMaster(lambda _cob, _data: None)
    drive = master.drives[1]
    assert master.handle(layout.COB_TPDO1_BASE + 1, bytes(7), 10) is True
    assert master.handle(layout.COB_TPDO2_BASE + 1, bytes(4), 10) is True
    assert master.handle(layout.COB_HEARTBEAT_BASE + 1, b"", 10) is True
    assert master.handle(layout.COB_HEARTBEAT_BASE + 1, b"\x42", 10) is True  # no NMT state
    assert master.handle(layout.COB_EMCY_BASE + 1, bytes(7), 10) is True
    assert master.handle(layout.COB_SDO_TX_BASE + 1, bytes(8), 10) is True  # answers nothing in flight
    assert master.stats.malformed_frames == 6
    assert (drive.tpdo1_count, drive.drive_state, drive.nmt_state, drive.last_heartbeat_us, drive.emcy_code) == (
        0, None, None, None, 0)
    assert master.stats.faults == [] and master.stats.emcy_received == 0
    # a well-formed TPDO2 with a statusword that is no CiA 402 state
    assert master.handle(layout.COB_TPDO2_BASE + 1, layout.tpdo2().pack(0x0001, 10), 10) is True
    assert master.stats.malformed_frames == 7 and drive.drive_state is None


def test_frames_of_others_are_not_consumed() -> None:
    master = CanopenMaster(lambda _cob, _data: None)
    assert master.handle(0x100, bytes(8), 0) is False  # IMU_DATA
    assert master.handle(0x090, bytes(2), 0) is False  # ESTOP_STATUS
    assert master.handle(layout.COB_TPDO1_BASE + 5, bytes(8), 0) is False  # no such drive
    assert master.handle(layout.COB_SYNC, b"", 0) is False
    assert master.handle(layout.COB_RPDO1_BASE + 1, bytes(4), 0) is False
    assert master.stats.malformed_frames == 0


def test_emcy_error_reset_is_not_a_fault() -> None:
    master = CanopenMaster(lambda _cob, _data: None)
    assert master.handle(layout.COB_EMCY_BASE + 2, struct.pack("<HB5s", 0, 0, bytes(5)), 0)
    assert master.stats.emcy_received == 1 and master.stats.faults == []
    assert master.phase is MasterPhase.RESETTING


def test_staggered_boot_does_not_trip_the_heartbeat_watch(make_rig: Callable[..., MasterRig]) -> None:
    # drive 4 boots 350 ms after the others: their boot-ups are older than the consumer timeout by the
    # time configuration ends, but their heartbeat producers only started with the 0x1017 write
    rig = make_rig(boot_delays_us=(50_000, 50_000, 50_000, 400_000))
    rig.run_until(lambda: rig.master.operational, 600_000)
    rig.run_for(500_000)
    assert rig.master.operational and rig.master.stats.faults == []
