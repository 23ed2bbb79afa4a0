"""Every loop rate in the system, in one table (as PX4's work queues and ros2_control's update rate).

The lockstep bench steps the groups from this table; onboard and the plant take their periods from
it. Periods are whole microseconds so that simulated time is exact integer arithmetic. Groups due at
the same instant run in table order, which is chosen for data flow within one instant:

    fleet manager -> onboard fleet link -> wheel loop (reads the drives' last TPDOs, sends torques and
    SYNC) -> estimation -> navigation -> motion -> device firmware (latches torques on SYNC, samples
    encoders) -> physics (integrates with the torques now latched)
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RateGroup:
    name: str
    rate_hz: int
    owner: str  # the package whose code the group runs
    deadline_fraction: float  # execution time above this share of the period counts as an overrun

    @property
    def period_us(self) -> int:
        return 1_000_000 // self.rate_hz


RATE_GROUPS: tuple[RateGroup, ...] = (
    RateGroup("fleet_manager", 10, "fleet_manager", 1.0),
    RateGroup("fleet_link", 10, "onboard", 1.0),
    RateGroup("wheel_loop", 200, "onboard", 0.5),  # SYNC producer; half the period leaves time for the bus
    RateGroup("estimation", 100, "onboard", 1.0),
    RateGroup("navigation", 20, "onboard", 1.0),
    RateGroup("motion", 100, "onboard", 1.0),
    RateGroup("device_firmware", 1000, "firmware_sim", 1.0),
    RateGroup("physics", 500, "firmware_sim", 1.0),
)

RATES: dict[str, RateGroup] = {g.name: g for g in RATE_GROUPS}

for _g in RATE_GROUPS:
    if 1_000_000 % _g.rate_hz:
        raise AssertionError(f"rate group {_g.name}: {_g.rate_hz} Hz has no whole-microsecond period")

# Periods of device firmware tasks (their own clocks inside the nodes), multiples of the firmware tick.
DRIVE_HEARTBEAT_PERIOD_MS = 100  # written by the master to 0x1017 at boot
HEARTBEAT_CONSUMER_TIMEOUT_MS = 250  # 2.5 producer periods: one lost frame is tolerated, two are not
IMU_PERIOD_MS = 10
BMS_PERIOD_MS = 100
ESTOP_PERIOD_MS = 20
SENSOR_STALE_TIMEOUT_MS = 100  # a plain-frame sensor silent this long is treated as lost
LIFT_STATUS_PERIOD_MS = 50
LIFT_STATUS_STALE_TIMEOUT_MS = 5 * LIFT_STATUS_PERIOD_MS  # onboard: a lift silent this long is lost
LIFT_COMMAND_TIMEOUT_MS = 500  # the lift stops when commands are older: ten onboard navigation cycles

# Fleet link (VDA 5050): state on every event and at least this often (the standard allows up to 30 s)
STATE_MAX_INTERVAL_MS = 1000
VISUALIZATION_PERIOD_MS = 1000
