"""The vehicle's side of a battery swap (the `batterySwap` node action).

The vehicle stands docked at the station; the station's own controller exchanges the pack (its swap
time is the order's `duration` parameter). The vehicle cannot see the exchange itself, only its BMS:
the new pack's BMS reports its own state of charge in BMS_STATUS. Coulomb counting never raises the
SoC on this vehicle (no charging contacts, no regeneration), so a rise of `NEW_PACK_RISE_PERCENT` over
the SoC at the start of the action is the new pack: FINISHED. No new pack within the expected time plus
a grace, or a silent BMS: FAILED with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass

from onboard.order_executor import ActionOutcome
from onboard.sensor_frames import SensorChannel

NEW_PACK_RISE_PERCENT = 5.0  # well above the BMS frame's 0.01 % quantisation and any drift in a swap time
GRACE_MIN_S = 30.0  # a swap may take this much (or half its expected time) longer before it is given up


@dataclass
class _Swap:
    action_id: str
    node_id: str
    start_soc_percent: float
    started_us: int
    deadline_us: int
    frames_at_start: int


class BatterySwapMonitor:
    """Ends a running batterySwap from the BMS frames (one swap at a time: one pack per vehicle)."""

    def __init__(self, bms: SensorChannel) -> None:
        self.bms = bms
        self._swap: _Swap | None = None
        self._pending: list[ActionOutcome] = []
        self.swaps_finished = 0

    @property
    def running(self) -> bool:
        return self._swap is not None

    def begin(self, action_id: str, node_id: str, now_us: int, expected_s: float) -> None:
        if self._swap is not None:
            self._pending.append(ActionOutcome(action_id, False, f"batterySwap: swap {self._swap.action_id} "
                                               "is still running"))
            return
        if not self.bms.fresh(now_us) or "state_of_charge" not in self.bms.values:
            self._pending.append(ActionOutcome(action_id, False, "batterySwap: the BMS is silent; the pack "
                                               "cannot be checked"))
            return
        grace_s = max(GRACE_MIN_S, 0.5 * expected_s)
        self._swap = _Swap(action_id, node_id, float(self.bms.values["state_of_charge"]), now_us,
                           now_us + round((expected_s + grace_s) * 1e6), self.bms.received)

    def step(self, now_us: int) -> list[ActionOutcome]:
        out, self._pending = self._pending, []
        swap = self._swap
        if swap is None:
            return out
        soc = float(self.bms.values.get("state_of_charge", 0.0))
        if self.bms.received > swap.frames_at_start and soc >= swap.start_soc_percent + NEW_PACK_RISE_PERCENT:
            took_s = (now_us - swap.started_us) / 1e6
            out.append(ActionOutcome(swap.action_id, True, f"batterySwap at {swap.node_id}: new pack at "
                                     f"{soc:.1f} % (was {swap.start_soc_percent:.1f} %) after {took_s:.1f} s"))
            self.swaps_finished += 1
            self._swap = None
        elif now_us >= swap.deadline_us:
            out.append(ActionOutcome(swap.action_id, False, f"batterySwap at {swap.node_id}: no new pack "
                                     f"reported within {(swap.deadline_us - swap.started_us) / 1e6:.0f} s "
                                     f"(SoC {soc:.1f} %)"))
            self._swap = None
        return out

    def cancel(self) -> None:
        self._swap = None
        self._pending = []
