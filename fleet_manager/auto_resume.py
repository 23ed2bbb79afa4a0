"""Automatic resume of a vehicle latched by a transient fault (the fleet's error-recovery policy).

A vehicle latches FAULT, FATAL in VDA 5050, for causes that leave the control chain in doubt: a drive
that missed its SYNCs, a master that missed its drives' PDOs, a safety input that fell silent. Many of
them are transient (a connector bumped, a computer held up for 100 ms) and gone a moment later; the
vehicle keeps its order through FAULT and drives on after a `resume` instant action, which it refuses
while the cause persists (`onboard/supervisor.py`). Without this policy the fleet gives the order up at
the first FATAL state and a person must resume the vehicle. With it, for the error types (and
descriptions) the site lists, the fleet sends `resume` itself: after `after_s`, again every `retry_s`
while the vehicle refuses, for at most `give_up_after_s`, and for at most `max_per_hour` faults per
vehicle in any hour, so a vehicle that keeps faulting is taken out of service as before. A FATAL error the
rules do not list (an over-current, a protective-field or localization escalation) is never resumed.
Off unless the fleet config has an `auto_resume:` section (decision 77).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from enum import Enum

from interfaces.config_loading import Fields
from interfaces.vda5050 import Error, ErrorLevel, State

AUTO_RESUME_FIELDS = {"errors", "after_s", "retry_s", "give_up_after_s", "max_per_hour"}
RULE_FIELDS = {"type", "description_contains"}
_US_PER_S = 1_000_000
_HOUR_US = 3600 * _US_PER_S


@dataclass(frozen=True)
class ResumeRule:
    """A FATAL error the fleet may resume: its errorType, and text its errorDescription must contain."""

    error_type: str
    description_contains: str = ""

    def matches(self, error: Error) -> bool:
        return error.error_type == self.error_type and self.description_contains in (error.error_description or "")


@dataclass(frozen=True)
class AutoResumeConfig:
    rules: tuple[ResumeRule, ...]
    after_s: float = 1.0  # the vehicle's FATAL state this old before the first resume (it stops first)
    retry_s: float = 2.0  # a refused resume (the cause persists) is asked again after this
    give_up_after_s: float = 20.0  # still FATAL this long after the fault began: the order is given up
    max_per_hour: int = 10  # faults of one vehicle resumed in any hour; past it the fault stays a person's


# What `auto_resume: {}` resumes: the faults of a link that went quiet and came back. The master's missed
# TPDOs and heartbeats, a drive's own SYNC watchdog (CiA 402 EMCY 0x8A00, control), a sensor's or the
# e-stop monitor's frames, the motion layer's setpoints. Not a drive's over-current, temperature or encoder
# fault, nor the escalated protective-field and localization stops: those are a person's to look at.
COMMUNICATION_FAULT_RULES = (
    ResumeRule("pdoTimeout"),
    ResumeRule("heartbeatLost"),
    ResumeRule("driveFault", "EMCY 0x8A00"),
    ResumeRule("sensorStale"),
    ResumeRule("commandTimeout"),
)


def auto_resume_config_from_fields(f: Fields) -> AutoResumeConfig:
    f.reject_unknown(AUTO_RESUME_FIELDS)
    rules: list[ResumeRule] = []
    for r in f.mappings("errors", min_items=1) if f.has("errors") else ():
        r.reject_unknown(RULE_FIELDS)
        contains = r.string("description_contains") if r.has("description_contains") else ""
        rules.append(ResumeRule(r.string("type"), contains))
    defaults = AutoResumeConfig(COMMUNICATION_FAULT_RULES)
    after_s = f.number("after_s", defaults.after_s, min_value=0.0)
    give_up_after_s = f.positive("give_up_after_s", defaults.give_up_after_s)
    if give_up_after_s <= after_s:
        raise f.error("give_up_after_s", f"more than after_s ({after_s:g} s)", give_up_after_s)
    return AutoResumeConfig(tuple(rules) or defaults.rules, after_s, f.positive("retry_s", defaults.retry_s),
                            give_up_after_s, f.integer("max_per_hour", defaults.max_per_hour, min_value=1))


class Verdict(Enum):
    HEALTHY = "healthy"  # no FATAL error: nothing to do
    RESUMING = "resuming"  # every FATAL error is listed, within the limits: the fleet holds the order
    GIVE_UP = "give up"  # a FATAL error the policy does not cover, or its limits are spent


@dataclass
class _Episode:
    since_us: int  # the first state with the FATAL errors
    last_sent_us: int | None = None
    sent: int = 0


@dataclass
class AutoResumeStats:
    sent: int = 0  # resume actions sent
    recovered: int = 0  # episodes that ended with the vehicle healthy again
    given_up: int = 0  # episodes the policy gave up (limits spent)
    recovery_s: list[float] = field(default_factory=list)  # each recovered episode, first FATAL to healthy


class AutoResume:
    """The policy's state per vehicle. `update` is called with each vehicle's last state once per fleet
    step; it says whether the fleet holds the vehicle's order, and whether to send a resume now."""

    def __init__(self, config: AutoResumeConfig) -> None:
        self.config = config
        self.stats = AutoResumeStats()
        self._episodes: dict[str, _Episode] = {}
        self._sent_us: dict[str, deque[int]] = {}  # vehicle -> the first resumes of its last hour's faults
        self._why: dict[str, str] = {}  # vehicle -> why the policy gave up its current episode

    def uncovered(self, state: State) -> list[Error]:
        """The state's FATAL errors that no rule lists."""
        return [e for e in state.errors if e.error_level == ErrorLevel.FATAL
                and not any(rule.matches(e) for rule in self.config.rules)]

    def update(self, vehicle: str, state: State | None, now_us: int) -> tuple[Verdict, bool]:
        """(verdict, send a resume now) for `vehicle` as its last `state` shows it."""
        fatal = state is not None and any(e.error_level == ErrorLevel.FATAL for e in state.errors)
        episode = self._episodes.get(vehicle)
        if not fatal:
            if episode is not None:
                del self._episodes[vehicle]
                if vehicle not in self._why and episode.sent:
                    self.stats.recovered += 1
                    self.stats.recovery_s.append((now_us - episode.since_us) / _US_PER_S)
            self._why.pop(vehicle, None)
            return Verdict.HEALTHY, False
        if episode is None:
            episode = self._episodes[vehicle] = _Episode(now_us)
        if vehicle in self._why:
            return Verdict.GIVE_UP, False
        assert state is not None
        reason = self._reason_to_give_up(vehicle, state, episode, now_us)
        if reason is not None:
            self._why[vehicle] = reason
            if episode.sent:
                self.stats.given_up += 1
            return Verdict.GIVE_UP, False
        c = self.config
        due = now_us - episode.since_us >= c.after_s * _US_PER_S and (
            episode.last_sent_us is None or now_us - episode.last_sent_us >= c.retry_s * _US_PER_S)
        if due:
            episode.last_sent_us = now_us
            episode.sent += 1
            if episode.sent == 1:
                self._sent_us.setdefault(vehicle, deque()).append(now_us)
            self.stats.sent += 1
        return Verdict.RESUMING, due

    def why_given_up(self, vehicle: str) -> str:
        return self._why.get(vehicle, "")

    def _reason_to_give_up(self, vehicle: str, state: State, episode: _Episode, now_us: int) -> str | None:
        uncovered = self.uncovered(state)
        if uncovered:
            return "not auto-resumable: " + ", ".join(sorted({e.error_type for e in uncovered}))
        if now_us - episode.since_us > self.config.give_up_after_s * _US_PER_S:
            return f"still FATAL {self.config.give_up_after_s:g} s after the fault, {episode.sent} resume(s) sent"
        recent = self._sent_us.get(vehicle)
        while recent and now_us - recent[0] >= _HOUR_US:
            recent.popleft()
        if episode.sent == 0 and recent is not None and len(recent) >= self.config.max_per_hour:
            return f"{len(recent)} faults auto-resumed in the last hour (max_per_hour {self.config.max_per_hour})"
        return None
