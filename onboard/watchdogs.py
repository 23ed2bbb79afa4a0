"""The vehicle's watchdogs, in one table: what each watches, its limit, its reaction, the VDA 5050
error it reports and how the vehicle recovers from it. `onboard/supervisor.py` runs the table.

Reactions, weakest first (a stronger one wins while several are active):

- SLOW: the motion layer caps the translational speed (braking down to it at the stop deceleration).
- STOP: a controlled stop on the motion layer (the protective stop's deceleration), held at standstill;
  the order is kept. Automatic recovery once the cause has been clear for the entry's hold time. A
  STOP whose cause stays longer than `ESCALATE_AFTER_S` escalates to FAULT: the fleet must re-plan.
- FAULT: the same controlled stop, then the drives are quick-stopped at standstill (their brakes
  hold the vehicle); latched: mode FAULT, FATAL, until an explicit resume once the cause has cleared.
- QUICK_STOP: CiA 402 quick stop of every drive at once, through the master (each drive's own ramp,
  then its brake), for causes that leave the control chain itself in doubt; latched as FAULT.

WARNING errors are the reactions the vehicle recovers from by itself (the fleet keeps its order);
FATAL ones are latched (VDA 5050 has only these two levels: the fleet requeues the task on FATAL).
Every timeout comes from `interfaces/rates.py` or from the rate of the group it watches.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

from interfaces import rates
from onboard.canopen_master import PDO_TIMEOUT_CYCLES
from onboard.sensor_frames import SCAN_STALE_PERIODS

_US_PER_S = 1_000_000
NAVIGATION_PERIOD_US = rates.RATES["navigation"].period_us
MOTION_PERIOD_US = rates.RATES["motion"].period_us
WHEEL_LOOP_PERIOD_US = rates.RATES["wheel_loop"].period_us  # the supervisor's cycle
ESTIMATION_PERIOD_US = rates.RATES["estimation"].period_us

# Command watchdogs: the layer below stops when the one above has not run for this many of its periods
# (one late cycle is tolerated, three are not).
NAVIGATION_STALE_PERIODS = 3  # the motion layer's target from navigation: 150 ms
MOTION_STALE_PERIODS = 3  # the wheel loop's setpoints from the motion layer: 30 ms
# EKF divergence. Position standard deviation along the worst direction (normal runs with floor codes:
# p99 0.04 m, max 0.05 m; dead reckoning at 1 m/s passes 0.10 m after about 8 m and 0.25 m after 18 m).
POSITION_STD_SLOW_M = 0.10  # the node deviation range (0.1 m) is no longer kept with 1 sigma: slow down
POSITION_STD_SLOW_CLEAR_M = 0.08
POSITION_STD_LOST_M = 0.25  # 2 sigma reaches the floor-code check's 0.5 m: codes could be refused
POSITION_STD_LOST_CLEAR_M = POSITION_STD_SLOW_M
DEGRADED_SPEED_M_S = 0.3  # the speed cap while the position is uncertain (the warning field's)
# Estimation cycles in a row with an odometry or gyro innovation gated out (none in the normal runs):
# the wheels and the gyro disagree with the estimate (slip, a blocked wheel, a gyro fault).
INNOVATION_REJECTIONS_IN_A_ROW = 10  # 100 ms at 100 Hz
# The vehicle waits at the end of its base (the horizon not released) without an order update.
ORDER_UPDATE_TIMEOUT_S = 30.0
# A moving vehicle's scans change; identical scans this many times in a row mean a stuck scanner. (At
# standstill the range noise changes them too, but a noise-free simulated scanner would not.)
FROZEN_SCANS_LIMIT = 5
ESCALATE_AFTER_S = 10.0  # a STOP lasting longer becomes a latched FAULT (FATAL: the fleet re-plans)
SENSOR_RECOVERY_HOLD_S = 1.0  # a sensor fresh again this long before the vehicle moves on
NAVIGATION_RECOVERY_HOLD_S = 0.5


class Reaction(IntEnum):
    NONE = 0
    SLOW = 1
    STOP = 2
    FAULT = 3
    QUICK_STOP = 4

    @property
    def latched(self) -> bool:
        return self >= Reaction.FAULT


@dataclass(frozen=True)
class Health:
    """What the supervisor sees of the vehicle at one wheel-loop instant (the computer's `_health`).
    Counters are cumulative; the supervisor turns them into ages and streaks."""

    drives_operational: bool
    drive_faults: tuple[tuple[str, int, str], ...]  # (kind, node id, description), from the master
    imu_fresh: bool
    estop_fresh: bool
    estop_pressed: bool
    scanner_fresh: bool = True
    scanner_usable: bool = True  # the last scan's status: window clean, safety outputs on
    scanner_repeats: int = 0  # complete scans in a row that repeat the ranges before them
    moving: bool = False  # fast enough that a healthy scanner's scans change
    lift_fresh: bool = True  # the lift table reports (a vehicle without one: always)
    drives_recoverable: bool = True  # every drive is heard again: the master could enable them again
    navigation_cycles: int = 0  # navigation cycles completed
    motion_cycles: int = 0  # motion cycles completed
    estimation_cycles: int = 0
    rejected_innovations: int = 0  # odometry and gyro updates the EKF gated out
    position_std_m: float = 0.0  # the EKF's, along the worst horizontal direction
    position_fixes: int = 0  # floor-code fixes fused, plus initPositions
    awaiting_update: tuple[str, int] | None = None  # (orderId, orderUpdateId) while at the end of the base


@dataclass(frozen=True)
class Observed:
    """Health plus what only a history shows: how long since a layer last ran, rejection streaks."""

    health: Health
    # Since navigation / motion last completed a cycle, on the supervisor's own clock: each of its updates
    # advances it by the time since the last one, but by one wheel-loop period at most. A stall of the
    # thread that runs them all (the VM's, a long fleet-link run) then ages neither: the wheel loop stalled
    # too, and the drives' SYNC watchdog covers that. A motion layer that stops while the wheel loop runs
    # ages as before (the lesson of the PDO timeout, which counts SYNCs for the same reason).
    navigation_age_us: int = 0
    motion_age_us: int = 0
    innovation_streak: int = 0
    awaiting_update_us: int = 0


# A check reads `o.health.x` itself rather than through a wrapper: the supervisor asks every check on
# every wheel-loop cycle, and a second call per check cost a sixth of its time (onboard cost, issue 4).
Check = Callable[[Observed], bool]


@dataclass(frozen=True)
class Watchdog:
    name: str
    watches: str
    limit: str  # the threshold, in words (from the constants it is built from)
    reaction: Reaction
    error_type: str
    description: str
    reference: tuple[str, str]  # errorReferences (key, value); orderId ones are added from the health
    recovery: str  # the rule, in words; also the error's errorHint
    trips: Check
    clears: Check  # the cause is gone (with hysteresis where the trip is a threshold)
    resumable: Check | None = None  # latched: a resume may clear it (default: `clears`)
    hold_us: int = 0  # an automatic recovery waits until the cause has been clear this long
    escalate_us: int | None = None  # a STOP active this long escalates to a latched FAULT
    armed_in_boot: bool = False  # watched from power-on; the others once the vehicle has booted
    position_lost: bool = False  # positionInitialized false while active; initPosition also clears it
    needs_fix: bool = False  # also needs a floor-code fix or an initPosition after the trip
    blinds_field: bool = False  # the scanner cannot vouch for its field: the protective stop holds
    speed_cap_m_s: float | None = None  # SLOW's cap
    per_drive: bool = False  # one error per fault the master reports (errorType = its kind)


def _us(seconds: float) -> int:
    return round(seconds * _US_PER_S)


def _ms(us: int) -> str:
    return f"{us / 1000:g} ms"


_ESCALATE = f"; escalates to FAULT after {ESCALATE_AFTER_S:g} s"

WATCHDOGS: tuple[Watchdog, ...] = (
    Watchdog(
        "drive", "wheel drives: heartbeat (0x1017 producer), EMCY, CiA 402 state, TPDO1 on every SYNC, boot",
        f"heartbeat {rates.HEARTBEAT_CONSUMER_TIMEOUT_MS} ms, TPDO1 {PDO_TIMEOUT_CYCLES} SYNC periods",
        Reaction.QUICK_STOP, "driveFault / heartbeatLost / pdoTimeout / bootTimeout / sdoFailed / enableTimeout",
        "as the master reports it",
        ("nodeId", "<drive>"),
        "resume once every drive is heard again; the master resets the drive's fault and enables all four",
        trips=lambda o: bool(o.health.drive_faults), clears=lambda o: not o.health.drive_faults,
        resumable=lambda o: o.health.drives_recoverable, armed_in_boot=True, per_drive=True),
    Watchdog(
        "estop_monitor", "e-stop chain monitor frames (ESTOP_STATUS)", f"{rates.SENSOR_STALE_TIMEOUT_MS} ms",
        Reaction.QUICK_STOP, "sensorStale", "e-stop monitor frames stopped arriving", ("sensor", "estop"),
        "resume once its frames arrive again (an unknown e-stop counts as pressed)",
        trips=lambda o: not o.health.estop_fresh, clears=lambda o: o.health.estop_fresh),
    Watchdog(
        "motion_command", "the wheel setpoints from the motion layer (its cycles completed)",
        f"{MOTION_STALE_PERIODS} motion periods ({_ms(MOTION_STALE_PERIODS * MOTION_PERIOD_US)})",
        Reaction.QUICK_STOP, "commandTimeout", "the motion layer stopped updating the wheel setpoints",
        ("component", "motion"), "resume once the motion layer runs again (it cannot stop the vehicle itself)",
        trips=lambda o: o.motion_age_us > MOTION_STALE_PERIODS * MOTION_PERIOD_US,
        clears=lambda o: o.motion_age_us <= MOTION_PERIOD_US),
    Watchdog(
        "lift", "lift table status (LIFT_STATUS)", f"{rates.LIFT_STATUS_STALE_TIMEOUT_MS} ms",
        Reaction.FAULT, "sensorStale", "lift table status stopped arriving", ("sensor", "lift"),
        "resume once LIFT_STATUS arrives again (a table last heard of mid-travel may stand half raised)",
        trips=lambda o: not o.health.lift_fresh, clears=lambda o: o.health.lift_fresh),
    Watchdog(
        "imu", "IMU frames (IMU_DATA)", f"{rates.SENSOR_STALE_TIMEOUT_MS} ms",
        Reaction.STOP, "sensorStale", "IMU frames stopped arriving", ("sensor", "imu"),
        f"automatic once fresh for {SENSOR_RECOVERY_HOLD_S:g} s" + _ESCALATE,
        trips=lambda o: not o.health.imu_fresh, clears=lambda o: o.health.imu_fresh,
        hold_us=_us(SENSOR_RECOVERY_HOLD_S), escalate_us=_us(ESCALATE_AFTER_S)),
    Watchdog(
        "scanner_stale", "complete laser scans (SCANNER_SCAN)", f"{SCAN_STALE_PERIODS:g} scan periods",
        Reaction.STOP, "sensorStale", "laser scanner scans stopped arriving", ("sensor", "scanner"),
        "automatic once scans arrive, then the protective field's restart delay" + _ESCALATE,
        trips=lambda o: not o.health.scanner_fresh, clears=lambda o: o.health.scanner_fresh,
        escalate_us=_us(ESCALATE_AFTER_S), blinds_field=True),
    Watchdog(
        "scanner_covered", "the scan's status bits (window contaminated, safety outputs off)", "one scan",
        Reaction.STOP, "scannerFault", "laser scanner reports a covered window or a fault", ("sensor", "scanner"),
        "automatic once a scan is usable, then the protective field's restart delay" + _ESCALATE,
        trips=lambda o: not o.health.scanner_usable, clears=lambda o: o.health.scanner_usable,
        escalate_us=_us(ESCALATE_AFTER_S), blinds_field=True),
    Watchdog(
        "scanner_frozen", "identical complete scans while the vehicle moves", f"{FROZEN_SCANS_LIMIT} scans in a row",
        Reaction.STOP, "sensorStale", "laser scanner repeats the same scan while the vehicle moves",
        ("sensor", "scanner"),
        "automatic once a scan differs from the one before, then the protective field's restart delay" + _ESCALATE,
        trips=lambda o: o.health.moving and o.health.scanner_repeats >= FROZEN_SCANS_LIMIT,
        clears=lambda o: o.health.scanner_repeats == 0,
        escalate_us=_us(ESCALATE_AFTER_S), blinds_field=True),
    Watchdog(
        "navigation_command", "the motion layer's target from navigation (its cycles completed)",
        f"{NAVIGATION_STALE_PERIODS} navigation periods ({_ms(NAVIGATION_STALE_PERIODS * NAVIGATION_PERIOD_US)})",
        Reaction.STOP, "commandTimeout", "navigation stopped updating the motion target",
        ("component", "navigation"), f"automatic once navigation runs for {NAVIGATION_RECOVERY_HOLD_S:g} s" + _ESCALATE,
        trips=lambda o: o.navigation_age_us > NAVIGATION_STALE_PERIODS * NAVIGATION_PERIOD_US,
        clears=lambda o: o.navigation_age_us <= NAVIGATION_PERIOD_US,
        hold_us=_us(NAVIGATION_RECOVERY_HOLD_S), escalate_us=_us(ESCALATE_AFTER_S)),
    Watchdog(
        "ekf_innovation", "odometry and gyro innovations gated out by the EKF",
        f"{INNOVATION_REJECTIONS_IN_A_ROW} estimation cycles in a row "
        f"({_ms(INNOVATION_REJECTIONS_IN_A_ROW * ESTIMATION_PERIOD_US)})",
        Reaction.STOP, "localizationDiverged", "wheel odometry and gyro keep disagreeing with the pose estimate",
        ("component", "localization"),
        "automatic once the innovations pass again and a floor-code fix is fused, or by initPosition" + _ESCALATE,
        trips=lambda o: o.innovation_streak >= INNOVATION_REJECTIONS_IN_A_ROW,
        clears=lambda o: o.innovation_streak == 0, escalate_us=_us(ESCALATE_AFTER_S),
        position_lost=True, needs_fix=True),
    Watchdog(
        "localization_lost", "EKF position standard deviation (worst direction)",
        f"above {POSITION_STD_LOST_M:g} m (clear below {POSITION_STD_LOST_CLEAR_M:g} m)",
        Reaction.STOP, "localizationLost", "position uncertainty too large to drive", ("component", "localization"),
        "automatic once a floor-code fix brings it back, or by initPosition" + _ESCALATE,
        trips=lambda o: o.health.position_std_m > POSITION_STD_LOST_M,
        clears=lambda o: o.health.position_std_m < POSITION_STD_LOST_CLEAR_M,
        escalate_us=_us(ESCALATE_AFTER_S), position_lost=True),
    Watchdog(
        "localization_degraded", "EKF position standard deviation (worst direction)",
        f"above {POSITION_STD_SLOW_M:g} m (clear below {POSITION_STD_SLOW_CLEAR_M:g} m)",
        Reaction.SLOW, "localizationDegraded", f"position uncertain: speed limited to {DEGRADED_SPEED_M_S:g} m/s",
        ("component", "localization"), "automatic once a floor-code fix brings it back, or by initPosition",
        trips=lambda o: o.health.position_std_m > POSITION_STD_SLOW_M,
        clears=lambda o: o.health.position_std_m < POSITION_STD_SLOW_CLEAR_M, speed_cap_m_s=DEGRADED_SPEED_M_S),
    Watchdog(
        "order_update", "an order update while the vehicle stands at the end of its base (horizon not released)",
        f"{ORDER_UPDATE_TIMEOUT_S:g} s",
        Reaction.STOP, "orderUpdateTimeout", "waiting at the end of the base for an order update",
        ("orderId", "<order>"), "automatic once an update releases more nodes, or the order is cancelled",
        trips=lambda o: o.awaiting_update_us > _us(ORDER_UPDATE_TIMEOUT_S),
        clears=lambda o: o.health.awaiting_update is None),
)

WATCHDOG_BY_NAME: dict[str, Watchdog] = {w.name: w for w in WATCHDOGS}


def localization_score(position_std_m: float) -> float:
    """VDA 5050 localizationScore from the EKF covariance: 1 when certain, falling linearly to 0 where the
    vehicle stops for a lost position (0.6 at the SLOW threshold)."""
    return max(0.0, min(1.0, 1.0 - position_std_m / POSITION_STD_LOST_M))


def reaction_table_markdown() -> str:
    """The table as docs/faults.md shows it (a test keeps the two equal)."""
    rows = ["| watchdog | watches | limit | reaction | VDA 5050 error (level) | reference | recovery |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    for w in WATCHDOGS:
        level = "FATAL" if w.reaction.latched else "WARNING"
        rows.append(f"| `{w.name}` | {w.watches} | {w.limit} | {w.reaction.name} | `{w.error_type}` ({level}): "
                    f"{w.description} | {w.reference[0]}: {w.reference[1]} | {w.recovery} |")
    return "\n".join(rows)
