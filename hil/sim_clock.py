"""The lockstep bench's simulated clock (integer microseconds)."""

from __future__ import annotations

import datetime as dt

from interfaces.transport import SIM_EPOCH_UTC


class SimClock:
    def __init__(self) -> None:
        self.now_us_value = 0

    def now_us(self) -> int:
        return self.now_us_value

    def now_s(self) -> float:
        return self.now_us_value / 1e6

    def utc(self) -> dt.datetime:
        return SIM_EPOCH_UTC + dt.timedelta(microseconds=self.now_us_value)

    def advance_to(self, t_us: int) -> None:
        if t_us < self.now_us_value:
            raise ValueError(f"simulated time cannot run backwards ({t_us} < {self.now_us_value})")
        self.now_us_value = t_us
