"""Firmware of one CiA 402 wheel drive in cyclic synchronous torque mode.

What a servo drive on an AGV does, at the level the master can observe: NMT with boot-up and
heartbeat, an expedited SDO server over its object dictionary (wheel_drive.eds), the 402 state
machine, RPDO1 latched on SYNC, TPDO1 on every SYNC, TPDO2 on statusword change and event timer,
torque and speed limits, encoder quantisation, a quick-stop ramp and a spring-applied brake, EMCY on
faults, and a SYNC watchdog (a drive whose master falls silent stops by itself). The motor behind
the power stage (drive_motor) lags its torque demand, heats, and trips on over-current and
over-temperature; a frozen encoder on a turning motor trips the feedback monitor.
"""

from __future__ import annotations

import math
import struct

from firmware_sim.cia402_state_machine import Cia402StateMachine
from firmware_sim.device_bus import DeviceBus
from firmware_sim.drive_motor import AMBIENT_TEMPERATURE_C, DEFAULT_SHORT_DURATION_US, DriveMotor
from firmware_sim.nmt_slave import NmtSlave
from firmware_sim.object_store import ObjectStore, SdoAbortError
from firmware_sim.sdo_server import SdoServer
from firmware_sim.wheel_port import WheelPort
from interfaces import rates
from interfaces.can import layout
from interfaces.can.canopen_protocol import EmcyCode, NmtState, SdoAbortCode
from interfaces.can.cia402 import MODE_CYCLIC_SYNC_TORQUE, DriveState, encode_statusword
from interfaces.vehicle import DriveSpec

_EMCY = struct.Struct("<HB5s")
SYNC_TIMEOUT_US = 50_000  # ten missed SYNCs at 200 Hz
QUICK_STOP_DONE_RAD_S = 0.1  # below this the ramp hands over to the holding brake
_COMMUNICATION_INDICES = range(0x1000, 0x2000)
_MOVING = (DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE)
_APPLICATION_INDICES = range(0x2000, 0x10000)
_TICK_US = rates.RATES["device_firmware"].period_us  # each tick models the motor over one period
# Feedback monitor: the back-EMF observer sees the motor turn faster than this while the encoder
# count has not moved for FEEDBACK_LOSS_US: the encoder signal is lost (a stalled wheel shows no EMF).
FEEDBACK_LOSS_SPEED_RAD_S = 1.0  # at the wheel: 20 rad/s at the motor, well above the observer's noise
FEEDBACK_LOSS_US = 20_000
# Error register 0x1001: bit 0 (generic) with every error, plus the class bit of the code's group.
_ERROR_CLASS_BITS = {0x2: 0x02, 0x3: 0x04, 0x4: 0x08, 0x8: 0x10}  # current, voltage, temperature, communication
# Faults after which the bridge switches off at once (no braking ramp): a hardware current trip, and
# lost feedback (the ramp needs the encoder).
_HARD_TRIPS = (EmcyCode.OVER_CURRENT, EmcyCode.INCREMENTAL_SENSOR_1)


class WheelDriveNode:
    def __init__(self, node_id: int, spec: DriveSpec, port: WheelPort, boot_delay_us: int = 50_000,
                 ambient_c: float = AMBIENT_TEMPERATURE_C) -> None:
        self.node_id = node_id
        self.name = f"drive{node_id}"
        self.spec = spec
        self.port = port
        self.motor = DriveMotor(spec, _TICK_US, ambient_c)
        self.store = ObjectStore(layout.drive_object_dictionary(node_id))
        self.store.set_local(0x6076, 0, round(spec.rated_torque_nm * 1000))
        self.store.set_local(0x608F, 1, spec.encoder_counts_per_rev)
        self.store.on_write(self._check_write)
        self._defaults_hw = (round(spec.rated_torque_nm * 1000), spec.encoder_counts_per_rev)
        self.sm = Cia402StateMachine()
        self.nmt = NmtSlave(node_id, self._send_heartbeat, self._reset)
        self.nmt.power_on(boot_delay_us)
        self._bus: DeviceBus | None = None
        self._sdo = SdoServer(self.store, lambda d: self._send(layout.COB_SDO_TX_BASE + node_id, d))
        self._rpdo = layout.rpdo1()
        self._tpdo1 = layout.tpdo1()
        self._tpdo2 = layout.tpdo2()
        self._pending_rpdo: tuple[int, int] | None = None
        self._last_sync_us: int | None = None
        self._last_sample: tuple[int, int] | None = None  # (time_us, position counts)
        self._last_tpdo2: bytes | None = None
        self._status_key: tuple[DriveState, bool, int] | None = None
        self._status_frame = b""
        self._next_tpdo2_us = 0
        self.crashed = False
        self.fault_code = EmcyCode.NO_ERROR
        self.syncs_seen = 0
        self._now_us = 0
        # encoder: counts missed during a dropout are lost for good (an incremental encoder)
        self._lost_counts = 0
        self._frozen_counts: int | None = None
        self._dropout_request_us: int | None = None
        self._dropout_until_us = 0
        self._feedback_silent_us = 0

    # -- wiring ---------------------------------------------------------------------------------
    def attach(self, bus: DeviceBus) -> None:
        self._bus = bus
        nid = self.node_id
        bus.subscribe(layout.COB_NMT, self._on_nmt)
        bus.subscribe(layout.COB_SYNC, self._on_sync)
        bus.subscribe(layout.COB_RPDO1_BASE + nid, self._on_rpdo)
        bus.subscribe(layout.COB_SDO_RX_BASE + nid, self._on_sdo)

    def _send(self, cob_id: int, data: bytes) -> None:
        if self._bus is not None and not self.crashed:
            self._bus.send(cob_id, data)

    def _send_heartbeat(self, data: bytes) -> None:
        self._send(layout.COB_HEARTBEAT_BASE + self.node_id, data)

    # -- faults a bench can inject --------------------------------------------------------------
    def crash(self) -> None:
        """The drive's MCU stops: no frames, no answers, power stage off, brake engaged."""
        self.crashed = True
        self.port.motor_torque_nm = 0.0
        self.port.brake_engaged = True

    def inject_fault(self, code: EmcyCode) -> None:
        """An internal fault with this EMCY code; a fault reset clears it."""
        self._enter_fault(code)

    def inject_overcurrent(self, extra_current_a: float | None = None,
                           duration_us: int = DEFAULT_SHORT_DURATION_US) -> None:
        """A phase short: the measured current rises by `extra_current_a` (default: twice the peak
        limit) for `duration_us`; the over-current protection trips after its trip time."""
        extra = 2.0 * self.spec.peak_current_a if extra_current_a is None else extra_current_a
        self.motor.inject_short(extra, duration_us)

    def inject_overtemperature(self, winding_c: float | None = None) -> None:
        """The winding is overheated (default: 5 K above the trip temperature) and cools from there;
        the fault can be reset once it is 10 K below the trip temperature."""
        self.motor.inject_overheat(self.spec.max_winding_temperature_c + 5.0 if winding_c is None else winding_c)

    def inject_encoder_dropout(self, duration_us: int) -> None:
        """The encoder signal is lost for `duration_us` from the next tick: the count freezes, and the
        pulses missed are lost for good. Turning under power, the drive detects it (EMCY 0x7305)."""
        self._dropout_request_us = duration_us

    @property
    def winding_temperature_c(self) -> float:
        return self.motor.winding_c

    @property
    def current_a(self) -> float:
        return self.motor.current_a

    @property
    def encoder_dropout_active(self) -> bool:
        return self._frozen_counts is not None

    # -- frame handlers -------------------------------------------------------------------------
    def _on_nmt(self, data: bytes, now_us: int) -> None:
        if not self.crashed:
            self.nmt.on_command(data, now_us)

    def _on_sdo(self, data: bytes, now_us: int) -> None:
        self._now_us = now_us
        if not self.crashed and self.nmt.state in (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL):
            self._sdo.on_request(data)

    def _on_rpdo(self, data: bytes, now_us: int) -> None:
        if self.crashed or self.nmt.state is not NmtState.OPERATIONAL or len(data) != self._rpdo.packer.size:
            return
        controlword, torque_permille = self._rpdo.unpack(data)
        self._pending_rpdo = (controlword, torque_permille)  # synchronous RPDO: takes effect on SYNC

    def _on_sync(self, data: bytes, now_us: int) -> None:
        if self.crashed or self.nmt.state is not NmtState.OPERATIONAL:
            return
        self.syncs_seen += 1
        self._last_sync_us = now_us
        if self._pending_rpdo is not None:
            controlword, torque_permille = self._pending_rpdo
            self._pending_rpdo = None
            self.store.set_local(0x6040, 0, controlword)
            self.store.set_local(0x6071, 0, torque_permille)
            was_fault = self.sm.state is DriveState.FAULT
            self.sm.on_controlword(controlword)
            if was_fault and self.sm.state is not DriveState.FAULT:
                if self._fault_cause_present():
                    self.sm.state = DriveState.FAULT  # the reset is refused while the cause persists
                else:
                    self._clear_fault()
        position = self._position_counts(now_us)
        velocity = 0
        if self._last_sample is not None:
            dt_us = now_us - self._last_sample[0]
            # A second SYNC within one tick (a master catching up on the wall clock) has no time to measure
            # over: the last measurement stands (0 would tell the master that a turning wheel stands).
            velocity = (round((position - self._last_sample[1]) * 1_000_000 / dt_us) if dt_us > 0
                        else self.store[(0x606C, 0)])
        self._last_sample = (now_us, position)
        self.store.set_local(0x6064, 0, position)
        self.store.set_local(0x606C, 0, velocity)
        self._send(layout.COB_TPDO1_BASE + self.node_id, self._tpdo1.pack(_wrap_i32(position), _wrap_i32(velocity)))

    # -- firmware tick --------------------------------------------------------------------------
    def tick(self, now_us: int) -> None:
        if self.crashed:
            return
        nmt = self.nmt
        nmt.tick(now_us)
        if nmt.state is None:
            return
        sm = self.sm
        if sm.state is DriveState.NOT_READY_TO_SWITCH_ON:
            sm.initialised()
        if sm.state in _MOVING:
            if self._last_sync_us is not None and now_us - self._last_sync_us > SYNC_TIMEOUT_US:
                self._enter_fault(EmcyCode.CONTROL)  # the master went silent
            elif sm.state is DriveState.OPERATION_ENABLED and nmt.state is not NmtState.OPERATIONAL:
                self._enter_fault(EmcyCode.CONTROL)  # NMT left operational under load
        if self._dropout_request_us is not None or self._frozen_counts is not None:
            self._watch_encoder(now_us)
        self._drive_power_stage()
        self._publish_status(now_us)

    def _drive_power_stage(self) -> None:
        port = self.port
        state = self.sm.state
        rated = self.spec.rated_torque_nm
        max_nm = rated * self.store[(0x6072, 0)] / 1000.0
        demand = 0.0
        energised = True
        if state is DriveState.OPERATION_ENABLED and self.store[(0x6060, 0)] == MODE_CYCLIC_SYNC_TORQUE:
            demand = max(-max_nm, min(max_nm, rated * self.store[(0x6071, 0)] / 1000.0))
            if abs(port.speed_rad_s) > self.spec.max_speed_rad_s and demand * port.speed_rad_s > 0:
                demand = 0.0  # over-speed: the drive refuses to accelerate further
        elif state in (DriveState.QUICK_STOP_ACTIVE, DriveState.FAULT_REACTION_ACTIVE):
            if abs(port.speed_rad_s) < QUICK_STOP_DONE_RAD_S:
                # the ramp is over: power stage off and brake on now, as the statusword says from this tick
                self.sm.reaction_done()
                energised = False
            else:
                # Quick-stop ramp (option code 2): brake with up to max torque, then hand over to the brake.
                demand = -max(-max_nm, min(max_nm, 4.0 * max_nm * port.speed_rad_s))
        else:
            energised = False
        tripped = self.motor.step(demand, energised)
        port.motor_torque_nm = self.motor.torque_nm
        port.brake_engaged = not energised
        if tripped is not EmcyCode.NO_ERROR:
            self._enter_fault(tripped)
        self.store.set_local(0x6077, 0, round(port.motor_torque_nm * 1000.0 / rated))

    def _watch_encoder(self, now_us: int) -> None:
        """Encoder dropout: freeze the count, and trip when the motor turns under power meanwhile."""
        if self._dropout_request_us is not None:
            if self._frozen_counts is None:
                self._frozen_counts = self._position_counts(now_us)
            self._dropout_until_us = now_us + self._dropout_request_us
            self._dropout_request_us = None
            self._feedback_silent_us = 0
            return  # frozen at this tick: the count has been silent for no time yet
        frozen = self._frozen_counts
        assert frozen is not None
        if now_us >= self._dropout_until_us:
            self._frozen_counts = None
            self._lost_counts += frozen - self._position_counts(now_us)  # the count resumes from where it froze
            return
        if self.sm.state is DriveState.OPERATION_ENABLED and abs(self.port.speed_rad_s) > FEEDBACK_LOSS_SPEED_RAD_S:
            self._feedback_silent_us += _TICK_US
            if self._feedback_silent_us >= FEEDBACK_LOSS_US:
                self._enter_fault(EmcyCode.INCREMENTAL_SENSOR_1)
        else:
            self._feedback_silent_us = 0

    def _publish_status(self, now_us: int) -> None:
        key = (self.sm.state, abs(self.port.speed_rad_s) > self.spec.max_speed_rad_s, self.store[(0x6060, 0)])
        if key != self._status_key:  # the statusword only changes with its inputs
            self._status_key = key
            statusword = encode_statusword(key[0], internal_limit=key[1])
            self.store.set_local(0x6041, 0, statusword)
            self.store.set_local(0x6061, 0, key[2])
            self._status_frame = self._tpdo2.pack(statusword, key[2])
        if self.nmt.state is not NmtState.OPERATIONAL:
            self._last_tpdo2 = None
            return
        data = self._status_frame
        if data != self._last_tpdo2 or now_us >= self._next_tpdo2_us:
            self._send(layout.COB_TPDO2_BASE + self.node_id, data)
            self._last_tpdo2 = data
            self._next_tpdo2_us = now_us + self._tpdo2.event_timer_ms * 1000

    # -- helpers --------------------------------------------------------------------------------
    def _position_counts(self, now_us: int) -> int:
        if self._frozen_counts is not None:
            return self._frozen_counts
        counts = math.floor(self.port.angle_at(now_us) * self.spec.encoder_counts_per_rev / (2.0 * math.pi))
        return counts + self._lost_counts

    def _enter_fault(self, code: EmcyCode) -> None:
        if self.sm.state in (DriveState.FAULT_REACTION_ACTIVE, DriveState.FAULT):
            return
        self.fault_code = code
        self.sm.fault()
        if code in _HARD_TRIPS:
            self.sm.reaction_done()  # no ramp: the bridge is off and the brake falls in now
            self.motor.cut()
            self.port.motor_torque_nm = 0.0
            self.port.brake_engaged = True
        register = 0x01 | _ERROR_CLASS_BITS.get(code >> 12, 0)
        self.store.set_local(0x603F, 0, code)
        self.store.set_local(0x1001, 0, register)
        self._send(layout.COB_EMCY_BASE + self.node_id, _EMCY.pack(code, register, bytes(5)))

    def _fault_cause_present(self) -> bool:
        code = self.fault_code
        if code == EmcyCode.INCREMENTAL_SENSOR_1:
            return self._frozen_counts is not None
        return self.motor.cause_present(code)

    def _clear_fault(self) -> None:
        """Fault reset (transition 15): the error register clears and the EMCY producer says so
        with error code 0x0000 (CiA 301 'error reset or no error'); 0x603F keeps the last error."""
        self.fault_code = EmcyCode.NO_ERROR
        self.store.set_local(0x1001, 0, 0x00)
        self._send(layout.COB_EMCY_BASE + self.node_id, _EMCY.pack(EmcyCode.NO_ERROR, 0x00, bytes(5)))

    def _check_write(self, index: int, subindex: int, value: int) -> None:
        if index == 0x1017:
            self.nmt.set_heartbeat_period(value, self._now_us)
        elif index == 0x6060 and value not in (0, MODE_CYCLIC_SYNC_TORQUE):
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE_EXCEEDED)  # this drive supports cst only
        elif index == 0x6072 and value > self.spec.max_torque_permille:
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE_EXCEEDED)  # above the power stage's rating

    def _reset(self, application: bool) -> None:
        self.store.restore_defaults(_COMMUNICATION_INDICES)
        if application:
            self.store.restore_defaults(_APPLICATION_INDICES)
            self.store.set_local(0x6076, 0, self._defaults_hw[0])
            self.store.set_local(0x608F, 1, self._defaults_hw[1])
            self.sm = Cia402StateMachine()
            self.fault_code = EmcyCode.NO_ERROR
        self.nmt.heartbeat_period_ms = 0
        self._pending_rpdo = None
        self._last_sync_us = None
        self._last_sample = None
        self._last_tpdo2 = None
        self._status_key = None


def _wrap_i32(value: int) -> int:
    """Encoder counters roll over at the INTEGER32 range, as on a real drive."""
    return (value + (1 << 31)) % (1 << 32) - (1 << 31)
