"""CANopen master of the wheel drives: boot, configuration, CiA 402 enabling, SYNC, heartbeat watch.

Non-blocking throughout (it advances one step per wheel-loop cycle), so the same code runs in the
lockstep bench and against a real bus. Sequence (docs/architecture.md, 'CAN side'):
reset communication -> every boot-up seen -> SDO configuration and reads -> NMT start -> 402 enable
-> OPERATIONAL. A missing heartbeat, an EMCY, a drive dropping out of 'operation enabled', or a step
that times out latches FAULT: every drive gets quick stop and zero torque. `recover` leaves FAULT once
every drive is heard again (fault reset, then the enable sequence). The vehicle may also ask for a
quick stop of every drive while the master stays operational (`request_quick_stop`); released, the
drives are enabled again.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from functools import partial

import numpy as np

from interfaces import rates
from interfaces.can import layout
from interfaces.can.canopen_protocol import NmtCommand, NmtState
from interfaces.can.cia402 import MODE_CYCLIC_SYNC_TORQUE, Controlword, DriveState, decode_statusword
from onboard.sdo_client import SdoClient

_EMCY = struct.Struct("<HB5s")
PDO_TIMEOUT_CYCLES = 4  # SYNCs sent without a drive's TPDO1 answer before its wheel speed counts as lost
# What a drive may show while a quick stop is asked for: not yet latched, ramping, or stopped (option code 2).
_QUICK_STOP_STATES = (DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE, DriveState.SWITCH_ON_DISABLED)
# The controlwords as plain ints, converted once (int() of an IntEnum member on every drive and cycle added up).
_CW_QUICK_STOP = int(Controlword.QUICK_STOP)
_CW_FAULT_RESET = int(Controlword.FAULT_RESET)
_CW_SHUTDOWN = int(Controlword.SHUTDOWN)
_CW_SWITCH_ON = int(Controlword.SWITCH_ON)
_CW_ENABLE_OPERATION = int(Controlword.ENABLE_OPERATION)
_COB_TPDO1_BASE = layout.COB_TPDO1_BASE


class MasterPhase(Enum):
    RESETTING = "resetting"
    WAITING_BOOT = "waiting for boot-up"
    CONFIGURING = "configuring"
    ENABLING = "enabling"
    OPERATIONAL = "operational"
    FAULT = "fault"


@dataclass(frozen=True)
class MasterConfig:
    heartbeat_period_ms: int = rates.DRIVE_HEARTBEAT_PERIOD_MS
    consumer_timeout_ms: int = rates.HEARTBEAT_CONSUMER_TIMEOUT_MS
    max_torque_permille: int = 2000
    boot_timeout_ms: int = 2000
    enable_timeout_ms: int = 1000


@dataclass(frozen=True)
class MasterFault:
    kind: str  # "heartbeatLost", "driveFault", "bootTimeout", "sdoFailed", "enableTimeout"
    node_id: int
    description: str


@dataclass
class DriveStatus:
    node_id: int
    wheel: str
    booted: bool = False
    nmt_state: NmtState | None = None
    last_heartbeat_us: int | None = None
    drive_state: DriveState | None = None
    mode_display: int = 0
    position_counts: int = 0
    velocity_counts_s: int = 0
    tpdo1_us: int | None = None
    tpdo1_count: int = 0
    tpdo1_after_syncs: int = 0  # SYNCs the master had sent when this TPDO1 arrived (the PDO timeout counts from it)
    rated_torque_nm: float | None = None
    counts_per_rev: int | None = None
    emcy_code: int = 0
    configured: bool = False
    fault_reset_toggle: bool = False


@dataclass
class MasterStats:
    syncs_sent: int = 0
    rpdos_sent: int = 0
    tpdos_received: int = 0
    heartbeats_received: int = 0
    emcy_received: int = 0
    malformed_frames: int = 0
    faults: list[MasterFault] = field(default_factory=list)  # the causes of the present FAULT
    cleared_faults: list[MasterFault] = field(default_factory=list)  # causes of FAULTs recovered from
    recoveries: int = 0
    quick_stops: int = 0  # quick stops asked for by the vehicle (not counting FAULT)


class CanopenMaster:
    def __init__(self, send: Callable[[int, bytes], None], node_ids: Sequence[int] = layout.DRIVE_NODE_IDS,
                 config: MasterConfig = MasterConfig()) -> None:
        self._send = send
        self.config = config
        self.drives = {nid: DriveStatus(nid, layout.WHEEL_OF_NODE.get(nid, f"node{nid}")) for nid in node_ids}
        self._order = list(node_ids)
        self.sdo = SdoClient(send)
        self.phase = MasterPhase.RESETTING
        self._phase_since_us = 0
        self.stats = MasterStats()
        self._rpdo = layout.rpdo1()
        self._tpdo1 = layout.tpdo1()
        self._tpdo2 = layout.tpdo2()
        # Bound once: the wheel loop packs four RPDOs and unpacks four TPDO1s per cycle.
        self._rpdo_pack = self._rpdo.packer.pack
        self._tpdo1_unpack = self._tpdo1.packer.unpack_from
        self._tpdo1_size = self._tpdo1.packer.size
        self._configured_at_us: int | None = None
        self._resets = 0
        self.quick_stop_requested = False

    # -- receive -----------------------------------------------------------------------------------
    def handle(self, cob_id: int, data: bytes, now_us: int) -> bool:
        """Consume a frame addressed to the master; False if it is not one of the drives' frames."""
        function, node_id = cob_id & 0x780, cob_id & 0x07F  # layout.node_of, inlined: four TPDO1s per cycle
        drive = self.drives.get(node_id)
        if drive is None:
            return False
        if function == _COB_TPDO1_BASE:
            stats = self.stats
            if len(data) != self._tpdo1_size:
                stats.malformed_frames += 1
                return True
            drive.position_counts, drive.velocity_counts_s = self._tpdo1_unpack(data)
            drive.tpdo1_us = now_us
            drive.tpdo1_after_syncs = stats.syncs_sent
            drive.tpdo1_count += 1
            stats.tpdos_received += 1
        elif function == layout.COB_TPDO2_BASE:
            if len(data) != self._tpdo2.packer.size:
                self.stats.malformed_frames += 1
                return True
            statusword, drive.mode_display = self._tpdo2.unpack(data)
            try:
                drive.drive_state = decode_statusword(statusword)
            except ValueError:
                self.stats.malformed_frames += 1
            self.stats.tpdos_received += 1
        elif function == layout.COB_HEARTBEAT_BASE:
            if len(data) != 1:
                self.stats.malformed_frames += 1
                return True
            self.stats.heartbeats_received += 1
            try:
                state = NmtState(data[0])
            except ValueError:
                self.stats.malformed_frames += 1
                return True
            drive.nmt_state = state
            drive.last_heartbeat_us = now_us
            if state is NmtState.BOOT_UP:
                drive.booted = True
                if self.phase in (MasterPhase.CONFIGURING, MasterPhase.ENABLING, MasterPhase.OPERATIONAL):
                    self._fault("driveFault", node_id, f"drive {node_id} ({drive.wheel}) rebooted unexpectedly", now_us)
        elif function == layout.COB_SDO_TX_BASE:
            if not self.sdo.on_response(node_id, data):
                self.stats.malformed_frames += 1
        elif function == layout.COB_EMCY_BASE and cob_id != layout.COB_SYNC:
            if len(data) != 8:
                self.stats.malformed_frames += 1
                return True
            code, _register, _ = _EMCY.unpack(data)
            drive.emcy_code = code
            self.stats.emcy_received += 1
            if code != 0:
                self._fault("driveFault", node_id, f"drive {node_id} ({drive.wheel}) EMCY 0x{code:04X}", now_us)
        else:
            return False
        return True

    # -- the state machine -------------------------------------------------------------------------
    def step(self, now_us: int) -> None:
        phase = self.phase
        if phase is MasterPhase.RESETTING:
            for d in self.drives.values():
                d.booted = False
            self._nmt(NmtCommand.RESET_COMMUNICATION, 0)
            self._enter(MasterPhase.WAITING_BOOT, now_us)
        elif phase is MasterPhase.WAITING_BOOT:
            if all(d.booted for d in self.drives.values()):
                self._configure_all()
                self._enter(MasterPhase.CONFIGURING, now_us)
            elif now_us - self._phase_since_us > self.config.boot_timeout_ms * 1000:
                missing = [d.node_id for d in self.drives.values() if not d.booted]
                if self._resets < 1:
                    self._resets += 1
                    self._enter(MasterPhase.RESETTING, now_us)
                else:
                    self._fault("bootTimeout", missing[0], f"no boot-up from drive(s) {missing}", now_us)
        elif phase is MasterPhase.CONFIGURING:
            self.sdo.step(now_us)
            if self.sdo.idle and all(d.configured for d in self.drives.values()):
                self._nmt(NmtCommand.START, 0)
                for d in self.drives.values():
                    d.nmt_state = None  # unknown until a heartbeat sent after the start command
                self._configured_at_us = now_us
                self._enter(MasterPhase.ENABLING, now_us)
        elif phase is MasterPhase.ENABLING:
            if self.quick_stop_requested:
                self._phase_since_us = now_us  # held by the vehicle: the enable timeout counts from the release
            elif all(d.drive_state is DriveState.OPERATION_ENABLED for d in self.drives.values()):
                self._enter(MasterPhase.OPERATIONAL, now_us)
            elif now_us - self._phase_since_us > self.config.enable_timeout_ms * 1000:
                laggard = next(d for d in self.drives.values() if d.drive_state is not DriveState.OPERATION_ENABLED)
                stuck = laggard.drive_state.value if laggard.drive_state else "unknown"
                self._fault("enableTimeout", laggard.node_id, f"drive {laggard.node_id} stuck in '{stuck}'", now_us)
        elif phase is MasterPhase.OPERATIONAL:
            self._watch_operation(now_us)
        if self._configured_at_us is not None:
            self._watch_heartbeats(now_us)  # also in FAULT: which nodes are gone is worth reporting

    def _watch_operation(self, now_us: int) -> None:
        """In operation every drive must stay enabled, NMT operational, and answer each SYNC.

        The PDO timeout counts the SYNCs sent since a drive's last TPDO1, not the time: a drive answers a
        SYNC, so a master that was itself held up (a late wheel loop on the wall clock) sent none to answer,
        and the drive's own SYNC watchdog covers that case. At one SYNC per period (lockstep) the two are
        the same test."""
        syncs_sent = self.stats.syncs_sent
        allowed = _QUICK_STOP_STATES if self.quick_stop_requested else (DriveState.OPERATION_ENABLED,)
        for d in self.drives.values():
            if d.drive_state not in allowed:
                state = d.drive_state.value if d.drive_state else "unknown"
                self._fault("driveFault", d.node_id, f"drive {d.node_id} ({d.wheel}) left operation: {state}", now_us)
                return
            if d.nmt_state is not None and d.nmt_state is not NmtState.OPERATIONAL:
                self._fault("driveFault", d.node_id,
                            f"drive {d.node_id} ({d.wheel}) reports NMT {d.nmt_state.name} in operation", now_us)
                return
            if d.tpdo1_us is not None and syncs_sent - d.tpdo1_after_syncs > PDO_TIMEOUT_CYCLES:
                self._fault("pdoTimeout", d.node_id,
                            f"no TPDO1 from drive {d.node_id} ({d.wheel}) for {(now_us - d.tpdo1_us) // 1000} ms",
                            now_us)
                return

    def _watch_heartbeats(self, now_us: int) -> None:
        timeout_us = self.config.consumer_timeout_ms * 1000
        configured_at = self._configured_at_us
        assert configured_at is not None
        for d in self.drives.values():
            # The producers run from their 0x1017 write on: a boot-up seen long before (a drive that
            # booted early while another was still missing) does not start the consumer's clock.
            last = configured_at if d.last_heartbeat_us is None else max(d.last_heartbeat_us, configured_at)
            if now_us - last > timeout_us:
                self._fault("heartbeatLost", d.node_id,
                            f"no heartbeat from drive {d.node_id} ({d.wheel}) for {(now_us - last) // 1000} ms", now_us)

    def _configure_all(self) -> None:
        cfg = self.config
        for d in self.drives.values():
            nid = d.node_id
            fail = self._sdo_failure(nid)
            self.sdo.write(nid, 0x1017, 0, cfg.heartbeat_period_ms, 2, fail)
            self.sdo.write(nid, 0x6060, 0, MODE_CYCLIC_SYNC_TORQUE, 1, fail, signed=True)
            self.sdo.write(nid, 0x6072, 0, cfg.max_torque_permille, 2, fail)
            self.sdo.read(nid, 0x6076, 0, self._read_positive(d, 0x6076, 0, "rated torque",
                                                               partial(self._set_rated_torque, d)))
            self.sdo.read(nid, 0x608F, 1, self._read_positive(d, 0x608F, 1, "encoder resolution",
                                                               partial(self._set_resolution, d)))

    def _sdo_failure(self, node_id: int) -> Callable[[bytes | None, str | None], None]:
        def done(_data: bytes | None, error: str | None) -> None:
            if error is not None:
                self._fault("sdoFailed", node_id, error, self._phase_since_us)
        return done

    def _read_positive(self, d: DriveStatus, index: int, subindex: int, name: str,
                       apply: Callable[[int], None]) -> Callable[[bytes | None, str | None], None]:
        """An SDO read whose value the master scales with: zero would stall or break it, so it faults."""
        label = f"0x{index:04X}" + (f":{subindex}" if subindex else "")

        def done(data: bytes | None, error: str | None) -> None:
            if error is not None or data is None:
                self._fault("sdoFailed", d.node_id, error or "empty answer", self._phase_since_us)
                return
            value = int.from_bytes(data, "little")
            if value <= 0:
                self._fault("sdoFailed", d.node_id, f"drive {d.node_id} reports {name} {label} = {value}",
                            self._phase_since_us)
                return
            apply(value)
        return done

    def _set_rated_torque(self, d: DriveStatus, rated_mnm: int) -> None:
        d.rated_torque_nm = rated_mnm / 1000.0

    def _set_resolution(self, d: DriveStatus, counts: int) -> None:
        d.counts_per_rev = counts
        d.configured = d.rated_torque_nm is not None  # read in this order from the same node's queue

    # -- cyclic output -----------------------------------------------------------------------------
    def send_cycle(self, torques_nm: np.ndarray | Sequence[float]) -> None:
        """One wheel-loop cycle's output: RPDO1 to every drive, then SYNC (so the drives latch this
        cycle's data on it). Before OPERATIONAL only the enable sequence's controlwords go out."""
        phase = self.phase
        if phase in (MasterPhase.ENABLING, MasterPhase.OPERATIONAL, MasterPhase.FAULT):
            # Looked up once per cycle, not per drive: nothing below changes them (200 Hz, issue 4's cost).
            torque_on = phase is MasterPhase.OPERATIONAL and not self.quick_stop_requested
            # Every drive gets the quick stop in FAULT or while asked for (`_controlword_for`, hoisted).
            stopping = phase is MasterPhase.FAULT or self.quick_stop_requested
            limit = self.config.max_torque_permille
            drives, send, pack, stats = self.drives, self._send, self._rpdo_pack, self.stats
            rpdo_base, isfinite = layout.COB_RPDO1_BASE, math.isfinite
            for i, nid in enumerate(self._order):
                d = drives[nid]
                if stopping:
                    controlword = _CW_QUICK_STOP
                elif d.drive_state is DriveState.OPERATION_ENABLED:
                    controlword = _CW_ENABLE_OPERATION  # `_controlword_for`'s last case, the usual one
                else:
                    controlword = self._controlword_for(d)
                torque = 0
                demand_nm = float(torques_nm[i])
                if torque_on and d.rated_torque_nm and isfinite(demand_nm):
                    torque = max(-limit, min(limit, round(demand_nm * 1000.0 / d.rated_torque_nm)))
                send(rpdo_base + nid, pack(controlword, torque))
            stats.rpdos_sent += len(self._order)
        if self.phase is not MasterPhase.WAITING_BOOT and self.phase is not MasterPhase.RESETTING:
            self._send(layout.COB_SYNC, b"")
            self.stats.syncs_sent += 1

    def _controlword_for(self, d: DriveStatus) -> int:
        if self.phase is MasterPhase.FAULT or self.quick_stop_requested:
            return _CW_QUICK_STOP
        state = d.drive_state
        if state is DriveState.FAULT:
            # fault reset acts on a rising edge of bit 7: alternate 0 and 0x80
            d.fault_reset_toggle = not d.fault_reset_toggle
            return _CW_FAULT_RESET if d.fault_reset_toggle else 0
        if state is DriveState.SWITCH_ON_DISABLED:
            return _CW_SHUTDOWN
        if state is DriveState.READY_TO_SWITCH_ON:
            return _CW_SWITCH_ON
        return _CW_ENABLE_OPERATION

    # -- the vehicle's requests -----------------------------------------------------------------------
    def request_quick_stop(self, active: bool, now_us: int) -> None:
        """Quick stop every drive (CiA 402 transition 11: each drive's own ramp, then its brake) while
        `active`, for a reason of the vehicle's: the master stays OPERATIONAL and keeps watching the
        drives. Released, the drives are enabled again (ENABLING, then OPERATIONAL)."""
        if active == self.quick_stop_requested:
            return
        self.quick_stop_requested = active
        if active:
            self.stats.quick_stops += 1
        elif self.phase is MasterPhase.OPERATIONAL:
            self._enter(MasterPhase.ENABLING, now_us)

    def recovery_refusal(self, now_us: int) -> str | None:
        """Why `recover` would refuse now (None: it would not, or there is no FAULT to recover from)."""
        if self.phase is not MasterPhase.FAULT:
            return None
        if self._configured_at_us is None:
            return "the drives were never configured: restart the vehicle"
        heartbeat_us = self.config.consumer_timeout_ms * 1000
        pdo_us = PDO_TIMEOUT_CYCLES * rates.RATES["wheel_loop"].period_us
        for d in self.drives.values():
            name = f"drive {d.node_id} ({d.wheel})"
            if d.last_heartbeat_us is None or now_us - d.last_heartbeat_us > heartbeat_us:
                return f"no heartbeat from {name}"
            if d.nmt_state is not NmtState.OPERATIONAL:
                state = d.nmt_state.name if d.nmt_state is not None else "unknown"
                return f"{name} reports NMT {state}: restart the vehicle"
            if d.tpdo1_us is None or now_us - d.tpdo1_us > pdo_us:
                return f"no TPDO1 from {name}"
        return None

    def recover(self, now_us: int) -> str | None:
        """Leave FAULT once every drive is heard again: the faults move to `stats.cleared_faults` and the
        drives are enabled again, with a fault reset for a drive in FAULT (a drive whose cause persists
        refuses it, and the enable timeout then reports that). Returns why not, or None."""
        if self.phase is not MasterPhase.FAULT:
            return f"the master is {self.phase.value}, not in fault"
        refusal = self.recovery_refusal(now_us)
        if refusal is not None:
            return refusal
        self.stats.cleared_faults.extend(self.stats.faults)
        self.stats.faults.clear()
        self.stats.recoveries += 1
        for d in self.drives.values():
            d.fault_reset_toggle = False
        self._enter(MasterPhase.ENABLING, now_us)
        return None

    # -- measurements ------------------------------------------------------------------------------
    def wheel_speeds_rad_s(self) -> np.ndarray:
        return np.array(self.wheel_speed_list_rad_s(), dtype=np.float64)

    def wheel_speed_list_rad_s(self) -> list[float]:
        """`wheel_speeds_rad_s` as plain floats (the wheel loop's, without an array)."""
        drives = self.drives
        out = []
        for nid in self._order:
            d = drives[nid]
            out.append(d.velocity_counts_s * 2.0 * math.pi / d.counts_per_rev if d.counts_per_rev else 0.0)
        return out

    @property
    def operational(self) -> bool:
        return self.phase is MasterPhase.OPERATIONAL

    @property
    def faulted(self) -> bool:
        return self.phase is MasterPhase.FAULT

    # -- helpers -----------------------------------------------------------------------------------
    def _nmt(self, command: NmtCommand, node_id: int) -> None:
        self._send(layout.COB_NMT, bytes([command, node_id]))

    def _enter(self, phase: MasterPhase, now_us: int) -> None:
        self.phase = phase
        self._phase_since_us = now_us

    def _fault(self, kind: str, node_id: int, description: str, now_us: int) -> None:
        # Each cause is reported once; later causes still add to the list (a crash shows as a PDO
        # timeout first, then as a lost heartbeat), while the FAULT phase stays latched.
        if any((f.kind, f.node_id) == (kind, node_id) for f in self.stats.faults):
            return
        self.stats.faults.append(MasterFault(kind, node_id, description))
        if self.phase is not MasterPhase.FAULT:
            self._enter(MasterPhase.FAULT, now_us)
