"""The error-recovery policy on its own: which FATAL errors it resumes, when, how often, and when it gives up."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleet_manager.auto_resume import COMMUNICATION_FAULT_RULES, AutoResume, AutoResumeConfig, ResumeRule, Verdict
from fleet_manager.config import load_fleet_config
from interfaces.config_loading import ConfigError
from interfaces.vda5050 import Error, ErrorLevel, State

S = 1_000_000
RULES = (ResumeRule("pdoTimeout"), ResumeRule("driveFault", "EMCY 0x8A00"))


def _state(*errors: tuple[str, str, str]) -> State:
    """A minimal state: only `errors` matters to the policy."""
    state = State.__new__(State)
    object.__setattr__(state, "errors", [Error(t, level, description, None, []) for t, level, description in errors])
    return state


PDO = ("pdoTimeout", ErrorLevel.FATAL, "drive 1 (front_left): no TPDO1 for 4 SYNCs")
SYNC_WATCHDOG = ("driveFault", ErrorLevel.FATAL, "drive 2 (front_right) EMCY 0x8A00")
OVERCURRENT = ("driveFault", ErrorLevel.FATAL, "drive 2 (front_right) EMCY 0x2310")
SLOW = ("localizationDegraded", ErrorLevel.WARNING, "position uncertain")


def _policy(**kw: float) -> AutoResume:
    return AutoResume(AutoResumeConfig(RULES, **kw))  # type: ignore[arg-type]


def test_a_listed_fault_is_resumed_after_after_s_and_counted_recovered_when_the_errors_go() -> None:
    p = _policy(after_s=1.0, retry_s=2.0)
    assert p.update("agv1", _state(SLOW), 0) == (Verdict.HEALTHY, False)
    assert p.update("agv1", _state(PDO, SYNC_WATCHDOG, SLOW), 10 * S) == (Verdict.RESUMING, False)
    assert p.update("agv1", _state(PDO, SYNC_WATCHDOG), 10 * S + 900_000) == (Verdict.RESUMING, False)
    assert p.update("agv1", _state(PDO, SYNC_WATCHDOG), 11 * S) == (Verdict.RESUMING, True)
    assert p.update("agv1", _state(PDO), 12 * S) == (Verdict.RESUMING, False)  # no retry before retry_s
    assert p.update("agv1", _state(PDO), 13 * S) == (Verdict.RESUMING, True)  # refused once: asked again
    assert p.update("agv1", _state(SLOW), 13 * S + 500_000) == (Verdict.HEALTHY, False)
    assert (p.stats.sent, p.stats.recovered, p.stats.given_up) == (2, 1, 0)
    assert p.stats.recovery_s == [3.5]


def test_a_fatal_error_no_rule_lists_is_never_resumed() -> None:
    p = _policy()
    assert p.update("agv1", _state(PDO, OVERCURRENT), 0) == (Verdict.GIVE_UP, False)
    assert "driveFault" in p.why_given_up("agv1")
    assert p.update("agv1", _state(PDO, OVERCURRENT), 5 * S) == (Verdict.GIVE_UP, False)
    assert p.stats.sent == 0


def test_a_fault_that_stays_is_given_up_after_give_up_after_s() -> None:
    p = _policy(after_s=1.0, retry_s=2.0, give_up_after_s=6.0)
    sent = [p.update("agv1", _state(PDO), t * S)[1] for t in range(7)]
    assert sent == [False, True, False, True, False, True, False]
    assert p.update("agv1", _state(PDO), 7 * S) == (Verdict.GIVE_UP, False)
    assert "3 resume(s) sent" in p.why_given_up("agv1")
    assert p.update("agv1", _state(PDO), 30 * S) == (Verdict.GIVE_UP, False)  # the episode stays given up
    assert (p.stats.sent, p.stats.recovered, p.stats.given_up) == (3, 0, 1)
    assert p.update("agv1", _state(), 31 * S) == (Verdict.HEALTHY, False)  # a person resumed it
    assert p.update("agv1", _state(PDO), 40 * S)[0] is Verdict.RESUMING  # a new fault, a new episode


def test_at_most_max_per_hour_faults_of_one_vehicle_are_resumed_in_any_hour() -> None:
    p = _policy(after_s=0.0, max_per_hour=2)  # type: ignore[arg-type]
    for start_s in (0, 100):
        assert p.update("agv1", _state(PDO), start_s * S) == (Verdict.RESUMING, True)
        assert p.update("agv1", _state(), (start_s + 1) * S)[0] is Verdict.HEALTHY
    assert p.update("agv2", _state(PDO), 200 * S) == (Verdict.RESUMING, True)  # per vehicle
    assert p.update("agv1", _state(PDO), 200 * S) == (Verdict.GIVE_UP, False)
    assert "2 faults auto-resumed in the last hour" in p.why_given_up("agv1")
    p.update("agv1", _state(), 201 * S)
    assert p.update("agv1", _state(PDO), 3601 * S) == (Verdict.RESUMING, True)  # the first has aged out


def test_the_fleet_section_reads_auto_resume_and_names_a_bad_field(tmp_path: Path) -> None:
    good = tmp_path / "fleet.yaml"
    good.write_text("fleet:\n  auto_resume:\n    errors:\n      - {type: pdoTimeout}\n"
                    "      - {type: driveFault, description_contains: EMCY 0x8A00}\n    after_s: 0.5\n")
    config, _ = load_fleet_config(good)
    assert config.auto_resume == AutoResumeConfig(RULES, after_s=0.5)
    recommended = tmp_path / "recommended.yaml"
    recommended.write_text("fleet:\n  auto_resume: {}\n")
    assert load_fleet_config(recommended)[0].auto_resume == AutoResumeConfig(COMMUNICATION_FAULT_RULES)
    off = tmp_path / "off.yaml"
    off.write_text("fleet: {}\n")
    assert load_fleet_config(off)[0].auto_resume is None  # off unless configured
    for body, field in (("errors: []", "errors"), ("errors: [{type: pdoTimeout, level: FATAL}]", "level"),
                        ("errors: [{type: pdoTimeout}]\n    after_s: 5\n    give_up_after_s: 4", "give_up_after_s"),
                        ("errors: [{type: pdoTimeout}]\n    max_per_hour: 0", "max_per_hour")):
        bad = tmp_path / "bad.yaml"
        bad.write_text(f"fleet:\n  auto_resume:\n    {body}\n")
        with pytest.raises(ConfigError) as raised:
            load_fleet_config(bad)
        assert str(bad) in str(raised.value) and field in str(raised.value)
