"""The vehicle mode and the reasons for it, as VDA 5050 errors.

BOOT until the drives are operational and the sensors speak; IDLE or AUTO (driving an order) while
healthy; FAULT, latched, on anything the vehicle cannot drive safely with (drive fault, lost
heartbeat, stale IMU, e-stop monitor or lift table, a laser scanner that is silent, covered, faulty
or stuck); ESTOP while the e-stop is pressed and until it is released and a resume is asked for.
Only AUTO lets the motion layer move the vehicle.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from interfaces.vda5050 import Error, ErrorLevel, ErrorReference, EStop


class Mode(StrEnum):
    BOOT = "BOOT"
    IDLE = "IDLE"
    AUTO = "AUTO"
    FAULT = "FAULT"
    ESTOP = "ESTOP"


@dataclass(frozen=True)
class Health:
    drives_operational: bool
    drive_faults: tuple[tuple[str, int, str], ...]  # (kind, node id, description)
    imu_fresh: bool
    estop_fresh: bool
    estop_pressed: bool
    scanner_fresh: bool = True
    scanner_usable: bool = True  # the last scan's status: window clean, safety outputs on
    scanner_frozen: bool = False  # scans keep repeating while the vehicle moves: the scanner is stuck
    lift_fresh: bool = True  # the lift table reports (a vehicle without one: always)


class Supervisor:
    def __init__(self) -> None:
        self.mode = Mode.BOOT
        self.faults: list[Error] = []
        self._resume_requested = False
        self._booted = False  # the BOOT conditions were met once; an ESTOP during BOOT must not skip them
        self._estop_pressed = False  # the button as last reported, whatever the mode
        self.transitions: list[tuple[int, Mode]] = []

    def request_resume(self) -> str | None:
        """An explicit resume after an e-stop; returns why it cannot be done, or None."""
        if self.mode is not Mode.ESTOP:
            return f"the vehicle is in {self.mode}, not ESTOP"
        if self._estop_pressed:
            return "the e-stop is still pressed"
        self._resume_requested = True
        return None

    def update(self, now_us: int, health: Health, has_work: bool) -> Mode:
        self._estop_pressed = health.estop_pressed
        mode = self._next(health, has_work)
        if mode is not self.mode:
            self.mode = mode
            self.transitions.append((now_us, mode))
        return mode

    def _next(self, h: Health, has_work: bool) -> Mode:
        for kind, node_id, description in h.drive_faults:
            self._latch(kind, description, ("nodeId", str(node_id)))  # in FAULT too: every cause is reported
        if self.mode is Mode.FAULT:
            return Mode.FAULT
        if self._booted:
            if not h.imu_fresh:
                self._latch("sensorStale", "IMU frames stopped arriving", ("sensor", "imu"))
            if not h.estop_fresh:
                self._latch("sensorStale", "e-stop monitor frames stopped arriving", ("sensor", "estop"))
            # Never drive blind: a scanner that cannot vouch for its field stops the vehicle.
            if not h.scanner_fresh:
                self._latch("sensorStale", "laser scanner scans stopped arriving", ("sensor", "scanner"))
            if not h.scanner_usable:
                self._latch("scannerFault", "laser scanner reports a covered window or a fault",
                            ("sensor", "scanner"))
            if not h.lift_fresh:
                # A table last heard of mid-travel may stand half raised: the vehicle must not move.
                self._latch("sensorStale", "lift table status stopped arriving", ("sensor", "lift"))
            if h.scanner_frozen:
                self._latch("sensorStale", "laser scanner repeats the same scan while the vehicle moves",
                            ("sensor", "scanner"))
        if self.faults:
            return Mode.FAULT
        if h.estop_pressed:
            self._resume_requested = False
            return Mode.ESTOP
        if self.mode is Mode.ESTOP and not self._resume_requested:
            return Mode.ESTOP
        self._resume_requested = False
        if not self._booted:
            if not (h.drives_operational and h.imu_fresh and h.estop_fresh and h.scanner_fresh and h.lift_fresh):
                return Mode.BOOT
            self._booted = True
        return Mode.AUTO if has_work else Mode.IDLE

    def _latch(self, error_type: str, description: str, reference: tuple[str, str]) -> None:
        if not any(e.error_description == description for e in self.faults):
            self.faults.append(Error(error_type, ErrorLevel.FATAL, description,
                                     error_references=[ErrorReference(*reference)]))

    @property
    def may_drive(self) -> bool:
        return self.mode is Mode.AUTO

    def errors(self) -> list[Error]:
        out = list(self.faults)
        if self.mode is Mode.ESTOP or self._estop_pressed:
            # WARNING, not FATAL: the vehicle is sound and keeps its order; safetyState.eStop says the rest.
            out.append(Error("eStopPressed", ErrorLevel.WARNING, "emergency stop pressed; release it and resume",
                             error_references=[ErrorReference("sensor", "estop")]))
        return out

    def e_stop_field(self) -> str:
        return EStop.MANUAL if self.mode is Mode.ESTOP or self._estop_pressed else EStop.NONE
