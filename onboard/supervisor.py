"""The vehicle mode, the watchdogs' reactions and the reasons for them, as VDA 5050 errors.

BOOT until the drives are operational and the sensors speak (and again while the drives are being
enabled after a recovery); IDLE or AUTO (driving an order) while healthy; FAULT while a latched
watchdog is active (`onboard/watchdogs.py`: its reaction is FAULT or QUICK_STOP, or a STOP that lasted
too long); ESTOP while the e-stop is pressed and until it is released and a resume is asked for.
Only AUTO lets the motion layer move the vehicle; within AUTO the strongest active reaction (SLOW,
STOP) limits what it may do. A resume clears the latched watchdogs whose cause has gone, and the
e-stop once released.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

from interfaces.vda5050 import Error, ErrorLevel, ErrorReference, EStop
from onboard.watchdogs import ESCALATE_AFTER_S, WATCHDOGS, WHEEL_LOOP_PERIOD_US, Health, Observed, Reaction, Watchdog

__all__ = ["Health", "Mode", "Reaction", "Supervisor"]


class Mode(StrEnum):
    BOOT = "BOOT"
    IDLE = "IDLE"
    AUTO = "AUTO"
    FAULT = "FAULT"
    ESTOP = "ESTOP"


@dataclass
class _Active:
    """One tripped watchdog."""

    since_us: int
    references: list[ErrorReference]
    fixes_at_trip: int
    clear_since_us: int | None = None
    escalated: bool = False
    init_position: bool = False  # an initPosition came while it was active
    drive_errors: list[Error] = field(default_factory=list)


class Supervisor:
    def __init__(self, watchdogs: tuple[Watchdog, ...] = WATCHDOGS) -> None:
        self.watchdogs = watchdogs
        self.mode = Mode.BOOT
        self.reaction = Reaction.NONE
        self.transitions: list[tuple[int, Mode]] = []
        self.events: list[tuple[int, str, str]] = []  # (time, watchdog, "trip" | "escalate" | "clear" | "resume")
        self.drive_reset_requested = False  # a resume cleared the drive watchdog: the master enables them again
        self._active: dict[str, _Active] = {}
        self._resume_requested = False
        self._resume_for: set[str] = set()  # the latched watchdogs a resume was asked for
        self._booted = False  # the BOOT conditions were met once; an ESTOP during BOOT must not skip them
        self._estop_pressed = False  # the button as last reported, whatever the mode
        self._estop_latched = False  # pressed since the last accepted resume
        self._observed: Observed | None = None
        self._position_resets = 0
        # histories behind the ages and streaks of `Observed`
        self._navigation: tuple[int, int] | None = None  # (cycles, when they last changed, own clock)
        self._motion: tuple[int, int] | None = None
        self._own_clock_us = 0  # advances at most a wheel-loop period per update (Observed)
        self._last_update_us: int | None = None
        self._estimation = (0, 0)  # (cycles, rejected innovations) as last seen
        self._innovation_streak = 0
        self._awaiting: tuple[tuple[str, int], int] | None = None  # (order key, since)

    # -- requests --------------------------------------------------------------------------------
    def request_resume(self) -> str | None:
        """An explicit resume (VDA 5050 instant action): after an e-stop, once released; after a latched
        watchdog, once its cause has gone. Returns why it cannot be done, or None."""
        latched = self._latched()
        if not latched and not self._estop_latched:
            return f"the vehicle is in {self.mode}: nothing to resume"
        if self._estop_pressed:
            return "the e-stop is still pressed"
        observed = self._observed
        blocked = [w.description for w, a in latched if observed is None or not self._resumable(w, a, observed)]
        if blocked:
            return "the cause persists: " + "; ".join(blocked)
        self._resume_requested = True
        self._resume_for = {w.name for w, _ in latched}  # not for a watchdog that trips after the request
        return None

    def position_reset(self) -> None:
        """initPosition: the pose was set by someone who knows; it counts as a fix, and as the resume of
        a latched localization watchdog once its cause has gone."""
        self._position_resets += 1
        for w, a in self._entries():
            if w.position_lost:
                a.init_position = True

    def take_drive_reset(self) -> bool:
        """Whether a resume asked for the drives to be enabled again (once)."""
        asked, self.drive_reset_requested = self.drive_reset_requested, False
        return asked

    # -- the cycle -------------------------------------------------------------------------------
    def update(self, now_us: int, health: Health, has_work: bool) -> Mode:
        self._estop_pressed = health.estop_pressed
        if health.estop_pressed:
            self._estop_latched = True
            self._resume_requested = False
        observed = self._observe(now_us, health)
        self._observed = observed
        self._watch(now_us, observed)
        if self._resume_requested:
            self._resume(now_us, observed)
        self.reaction = max((self._reaction(w, a) for w, a in self._entries()),
                            default=Reaction.NONE) if self._active else Reaction.NONE
        mode = self._mode(health, has_work)
        if mode is not self.mode:
            self.mode = mode
            self.transitions.append((now_us, mode))
        return mode

    def _observe(self, now_us: int, h: Health) -> Observed:
        if self._last_update_us is not None:
            self._own_clock_us += min(now_us - self._last_update_us, WHEEL_LOOP_PERIOD_US)
        self._last_update_us = now_us
        own = self._own_clock_us
        if self._navigation is None or self._navigation[0] != h.navigation_cycles:
            self._navigation = (h.navigation_cycles, own)
        if self._motion is None or self._motion[0] != h.motion_cycles:
            self._motion = (h.motion_cycles, own)
        cycles, rejected = self._estimation
        if h.estimation_cycles != cycles:
            self._innovation_streak = self._innovation_streak + 1 if h.rejected_innovations > rejected else 0
            self._estimation = (h.estimation_cycles, h.rejected_innovations)
        key = h.awaiting_update
        if key is None:
            self._awaiting = None
        elif self._awaiting is None or self._awaiting[0] != key:
            self._awaiting = (key, now_us)
        return Observed(h, navigation_age_us=own - self._navigation[1], motion_age_us=own - self._motion[1],
                        innovation_streak=self._innovation_streak,
                        awaiting_update_us=0 if self._awaiting is None else now_us - self._awaiting[1])

    def _fixes(self, h: Health) -> int:
        return h.position_fixes + self._position_resets

    def _watch(self, now_us: int, o: Observed) -> None:
        active, booted = self._active, self._booted
        for w in self.watchdogs:
            if not (booted or w.armed_in_boot):
                continue
            a = active.get(w.name) if active else None
            if w.trips(o):
                if a is None:
                    a = self._active[w.name] = _Active(now_us, self._references(w, o.health), self._fixes(o.health))
                    self.events.append((now_us, w.name, "trip"))
                a.clear_since_us = None
                if w.per_drive:
                    self._add_drive_errors(a, o.health)
            elif a is not None:
                if not self._cleared(w, a, o):
                    a.clear_since_us = None
                elif a.clear_since_us is None:
                    a.clear_since_us = now_us
            if a is None:
                continue
            done = a.clear_since_us is not None
            if done and a.escalated and a.init_position:
                self._clear(now_us, w, "clear")  # initPosition was the operator's act for a latched one
            elif done and not self._is_latched(w, a) and now_us - (a.clear_since_us or now_us) >= w.hold_us:
                self._clear(now_us, w, "clear")
            elif (not done and not a.escalated and w.escalate_us is not None
                    and now_us - a.since_us >= w.escalate_us):
                a.escalated = True
                self.events.append((now_us, w.name, "escalate"))

    def _cleared(self, w: Watchdog, a: _Active, o: Observed) -> bool:
        return w.clears(o) and (not w.needs_fix or self._fixes(o.health) > a.fixes_at_trip)

    def _resumable(self, w: Watchdog, a: _Active, o: Observed) -> bool:
        check = w.resumable or w.clears
        return check(o) and (not w.needs_fix or self._fixes(o.health) > a.fixes_at_trip)

    def _resume(self, now_us: int, o: Observed) -> None:
        self._resume_requested = False
        if not self._estop_pressed:
            self._estop_latched = False
        for w, a in self._latched():
            if w.name in self._resume_for and self._resumable(w, a, o):
                self._clear(now_us, w, "resume")
                if w.per_drive:
                    self.drive_reset_requested = True

    def _clear(self, now_us: int, w: Watchdog, how: str) -> None:
        del self._active[w.name]
        self.events.append((now_us, w.name, how))

    def _mode(self, h: Health, has_work: bool) -> Mode:
        if self._latched():
            return Mode.FAULT
        if self._estop_latched:
            return Mode.ESTOP
        if not self._booted:
            if not (h.drives_operational and h.imu_fresh and h.estop_fresh and h.scanner_fresh and h.lift_fresh):
                return Mode.BOOT
            self._booted = True
        if not h.drives_operational:
            return Mode.BOOT  # the drives are being enabled again after a recovery
        return Mode.AUTO if has_work else Mode.IDLE

    # -- helpers ---------------------------------------------------------------------------------
    def _entries(self) -> list[tuple[Watchdog, _Active]]:
        """The active watchdogs, in table order."""
        active = self._active
        if not active:  # the usual case, asked several times per wheel-loop cycle
            return []
        return [(w, active[w.name]) for w in self.watchdogs if w.name in active]

    def _latched(self) -> list[tuple[Watchdog, _Active]]:
        return [(w, a) for w, a in self._entries() if self._is_latched(w, a)]

    @staticmethod
    def _is_latched(w: Watchdog, a: _Active) -> bool:
        return w.reaction.latched or a.escalated

    @staticmethod
    def _reaction(w: Watchdog, a: _Active) -> Reaction:
        return max(w.reaction, Reaction.FAULT) if a.escalated else w.reaction

    @staticmethod
    def _references(w: Watchdog, h: Health) -> list[ErrorReference]:
        if w.reference[0] == "orderId":
            order_id, update_id = h.awaiting_update or ("", 0)
            return [ErrorReference("orderId", order_id), ErrorReference("orderUpdateId", str(update_id))]
        return [ErrorReference(*w.reference)]

    @staticmethod
    def _add_drive_errors(a: _Active, h: Health) -> None:
        for kind, node_id, description in h.drive_faults:  # every cause is reported, once
            if not any(e.error_description == description for e in a.drive_errors):
                a.drive_errors.append(Error(kind, ErrorLevel.FATAL, description,
                                            error_references=[ErrorReference("nodeId", str(node_id))]))

    # -- outputs ---------------------------------------------------------------------------------
    @property
    def may_drive(self) -> bool:
        return self.mode is Mode.AUTO

    @property
    def speed_cap_m_s(self) -> float:
        """The SLOW watchdogs' speed cap (math.inf when none is active)."""
        caps = [w.speed_cap_m_s for w, _ in self._entries() if w.speed_cap_m_s is not None]
        return min(caps, default=math.inf)

    @property
    def field_blind(self) -> bool:
        """The scanner cannot vouch for its protective field now."""
        return any(w.blinds_field for w, _ in self._entries())

    @property
    def position_initialized(self) -> bool:
        """VDA 5050 positionInitialized: false while the estimate cannot be trusted to drive by."""
        return not any(w.position_lost for w, _ in self._entries())

    @property
    def estop_pressed(self) -> bool:
        return self._estop_pressed

    def is_active(self, name: str) -> bool:
        return name in self._active

    @property
    def faults(self) -> list[Error]:
        """The latched (FATAL) errors."""
        return [e for e in self.errors() if e.error_level == ErrorLevel.FATAL]

    def errors(self) -> list[Error]:
        out: list[Error] = []
        for w, a in self._entries():
            if w.per_drive:
                out.extend(a.drive_errors)
                continue
            if a.escalated:
                out.append(Error(w.error_type, ErrorLevel.FATAL,
                                 f"{w.description} for more than {ESCALATE_AFTER_S:g} s",
                                 error_hint="resume once the cause has gone", error_references=list(a.references)))
            else:
                level = ErrorLevel.FATAL if w.reaction.latched else ErrorLevel.WARNING
                out.append(Error(w.error_type, level, w.description, error_hint=w.recovery,
                                 error_references=list(a.references)))
        if self.mode is Mode.ESTOP or self._estop_pressed:
            # WARNING, not FATAL: the vehicle is sound and keeps its order; safetyState.eStop says the rest.
            out.append(Error("eStopPressed", ErrorLevel.WARNING, "emergency stop pressed; release it and resume",
                             error_references=[ErrorReference("sensor", "estop")]))
        return out

    def e_stop_field(self) -> str:
        return EStop.MANUAL if self.mode is Mode.ESTOP or self._estop_pressed else EStop.NONE
