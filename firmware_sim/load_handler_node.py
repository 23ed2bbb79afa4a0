"""Firmware of the lift table, the AGV's load-handling device: a DBC node (LIFT_COMMAND in,
LIFT_STATUS out; sensors.dbc, values in interfaces/can/lift.py).

States LOWERED -> RAISING -> RAISED -> LOWERING -> LOWERED, and FAULT. The table travels its stroke
in `travel_time_s`. On reaching the top it takes the load standing over the vehicle, if the plant has
one within `capture_radius_m` of the chassis centre: the chassis then carries its mass
(`AgvBody.set_payload_mass`). A load heavier than `capacity_kg` is left on the floor and the lift
faults (OVERLOAD). On reaching the bottom with a load, the load is set down where the vehicle stands
and the chassis is bare again. The load cell weighs what the table carries, with Gaussian noise and
the cell's resolution; `load_detected` is a reading of at least `detect_threshold_kg` (so a load
lighter than that reads as none, as on a real lift).

Safety: the table moves only while LIFT_COMMAND frames keep coming. A moving lift whose last new
command is older than `command_timeout_ms` stops where it is (FAULT, COMMAND_TIMEOUT); a frame that
repeats the previous rolling counter is a stuck sender and does not count. RESET clears a
command-timeout or overload fault: a table between its end positions then lowers (the one direction
known to be safe), one at an end reports that end. INTERNAL (`inject_fault`) needs service.
LIFT_STATUS goes out every `status_period_ms` in every state.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from firmware_sim.device_bus import DeviceBus
from firmware_sim.plant import AgvBody
from interfaces import rates
from interfaces.can import layout
from interfaces.can.lift import RESETTABLE_FAULTS, LiftCommand, LiftFault, LiftState

_MOVING = (LiftState.RAISING, LiftState.LOWERING)


@dataclass(frozen=True)
class LiftParams:
    travel_time_s: float = 1.5  # full stroke, either way
    stroke_m: float = 0.06
    status_period_ms: int = rates.LIFT_STATUS_PERIOD_MS
    command_timeout_ms: int = rates.LIFT_COMMAND_TIMEOUT_MS
    capture_radius_m: float = 0.15  # a load this near the chassis centre is over the table
    capacity_kg: float = 200.0
    load_cell_resolution_kg: float = 0.5
    load_cell_noise_kg: float = 0.2  # 1 sigma per reading
    detect_threshold_kg: float = 2.0
    boot_delay_us: int = 20_000


class LoadHandlerNode:
    def __init__(self, body: AgvBody, rng: np.random.Generator, params: LiftParams = LiftParams()) -> None:
        self.name = "lift"
        self.params = params
        self._body = body
        self._rng = rng
        self._command: Any = layout.sensor_database().get_message_by_name(layout.LIFT_COMMAND_FRAME)
        self._status: Any = layout.sensor_database().get_message_by_name(layout.LIFT_STATUS_FRAME)
        self._bus: DeviceBus | None = None
        self.state = LiftState.LOWERED
        self.fault = LiftFault.NONE
        self.height_m = 0.0
        self.carried: tuple[int, float] | None = None  # (load id, mass kg) on the table
        self.load_reading_kg = 0.0
        self.counter = 0
        self.commands_received = 0
        self.commands_repeated = 0
        self.commands_malformed = 0
        self._last_command_us: int | None = None
        self._last_command_counter: int | None = None
        self._last_tick_us: int | None = None
        self._next_status_us = params.boot_delay_us

    def attach(self, bus: DeviceBus) -> None:
        self._bus = bus
        bus.subscribe(self._command.frame_id, self._on_command)

    # -- commands ---------------------------------------------------------------------------------
    def _on_command(self, data: bytes, now_us: int) -> None:
        if len(data) != self._command.length:
            self.commands_malformed += 1
            return
        try:
            values = self._command.decode(data, decode_choices=False)
            command = LiftCommand(int(values["command"]))
        except Exception:  # cantools raises several types; an unknown command value is a ValueError
            self.commands_malformed += 1
            return
        counter = int(values["counter"])
        if counter == self._last_command_counter:
            self.commands_repeated += 1
            return
        self._last_command_counter = counter
        self._last_command_us = now_us
        self.commands_received += 1
        self._apply(command)

    def _apply(self, command: LiftCommand) -> None:
        if self.state is LiftState.FAULT:
            if command is LiftCommand.RESET and self.fault in RESETTABLE_FAULTS:
                self.fault = LiftFault.NONE
                top = self.params.stroke_m
                self.state = (LiftState.LOWERED if self.height_m <= 0.0 else
                              LiftState.RAISED if self.height_m >= top else LiftState.LOWERING)
            return
        if command is LiftCommand.RAISE and self.state in (LiftState.LOWERED, LiftState.LOWERING):
            self.state = LiftState.RAISING
        elif command is LiftCommand.LOWER and self.state in (LiftState.RAISED, LiftState.RAISING):
            self.state = LiftState.LOWERING

    def inject_fault(self) -> None:
        """A motor or sensor fault of the lift: it stops where it is, with what it carries."""
        self.state = LiftState.FAULT
        self.fault = LiftFault.INTERNAL

    # -- firmware loop ----------------------------------------------------------------------------
    def tick(self, now_us: int) -> None:
        dt_s = 0.0 if self._last_tick_us is None else (now_us - self._last_tick_us) / 1e6
        self._last_tick_us = now_us
        if self.state in _MOVING:
            timeout_us = self.params.command_timeout_ms * 1000
            if self._last_command_us is None or now_us - self._last_command_us > timeout_us:
                self.state = LiftState.FAULT
                self.fault = LiftFault.COMMAND_TIMEOUT
            else:
                self._move(dt_s)
        if now_us >= self._next_status_us:
            self._next_status_us += self.params.status_period_ms * 1000
            self._send_status()

    def _move(self, dt_s: float) -> None:
        p = self.params
        step_m = p.stroke_m / p.travel_time_s * dt_s
        if self.state is LiftState.RAISING:
            self.height_m = min(p.stroke_m, self.height_m + step_m)
            if self.height_m >= p.stroke_m:
                self._reach_top()
        else:
            self.height_m = max(0.0, self.height_m - step_m)
            if self.height_m <= 0.0:
                self._reach_bottom()

    def _reach_top(self) -> None:
        self.state = LiftState.RAISED
        if self.carried is not None:
            return
        body = self._body
        taken = body.plant.take_load_at(body.x_m, body.y_m, self.params.capture_radius_m)
        if taken is None:
            return
        load_id, mass_kg = taken
        if mass_kg > self.params.capacity_kg:
            body.plant.put_load(load_id, mass_kg, body.x_m, body.y_m)
            self.state = LiftState.FAULT
            self.fault = LiftFault.OVERLOAD
            return
        self.carried = taken
        body.set_payload_mass(mass_kg)

    def _reach_bottom(self) -> None:
        self.state = LiftState.LOWERED
        if self.carried is None:
            return
        body = self._body
        load_id, mass_kg = self.carried
        body.plant.put_load(load_id, mass_kg, body.x_m, body.y_m)
        body.set_payload_mass(0.0)
        self.carried = None

    def _weigh(self) -> float:
        p = self.params
        true_kg = self.carried[1] if self.carried is not None else 0.0
        reading = true_kg + p.load_cell_noise_kg * float(self._rng.standard_normal())
        return max(0.0, round(reading / p.load_cell_resolution_kg) * p.load_cell_resolution_kg)

    def _send_status(self) -> None:
        self.load_reading_kg = self._weigh()  # every period, so the noise stream does not depend on the bus
        if self._bus is None:
            return
        mass_max = self._status.get_signal_by_name("load_mass").maximum
        height_max = self._status.get_signal_by_name("height").maximum
        signals = {
            "state": int(self.state),
            "load_detected": int(self.load_reading_kg >= self.params.detect_threshold_kg),
            "fault_code": int(self.fault),
            "height": min(max(self.height_m, 0.0), height_max),
            "load_mass": min(self.load_reading_kg, mass_max),
            "counter": self.counter,
        }
        self.counter = (self.counter + 1) & 0xFF
        self._bus.send(self._status.frame_id, self._status.encode(signals, scaling=True, strict=False))
