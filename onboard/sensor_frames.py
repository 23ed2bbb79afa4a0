"""Decoding of the plain sensor frames (sensors.dbc) with freshness and loss accounting."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from interfaces import rates
from interfaces.can import layout


@dataclass
class SensorChannel:
    name: str
    frame_id: int
    values: dict[str, float]
    last_us: int | None = None
    received: int = 0
    lost: int = 0  # gaps in the rolling counter
    malformed: int = 0
    stale: int = 0  # frames repeating the previous counter: a stuck sender, not a new sample
    _last_counter: int | None = None

    def fresh(self, now_us: int, timeout_ms: int = rates.SENSOR_STALE_TIMEOUT_MS) -> bool:
        return self.last_us is not None and now_us - self.last_us <= timeout_ms * 1000


class SensorFrames:
    """The onboard view of the IMU, BMS and e-stop frames."""

    def __init__(self) -> None:
        db = layout.sensor_database()
        self._messages: dict[int, Any] = {}
        self.channels: dict[int, SensorChannel] = {}
        for name in (layout.IMU_FRAME, layout.BMS_FRAME, layout.ESTOP_FRAME):
            message = db.get_message_by_name(name)
            self._messages[message.frame_id] = message
            self.channels[message.frame_id] = SensorChannel(name, message.frame_id, {})
        self.imu = self.channels[db.get_message_by_name(layout.IMU_FRAME).frame_id]
        self.bms = self.channels[db.get_message_by_name(layout.BMS_FRAME).frame_id]
        self.estop = self.channels[db.get_message_by_name(layout.ESTOP_FRAME).frame_id]

    def handle(self, cob_id: int, data: bytes, now_us: int) -> bool:
        message = self._messages.get(cob_id)
        if message is None:
            return False
        channel = self.channels[cob_id]
        if len(data) != message.length:
            channel.malformed += 1
            return True
        try:
            values = message.decode(data, decode_choices=False)
        except Exception:  # cantools raises several types for undecodable payloads
            channel.malformed += 1
            return True
        counter = int(values.get("counter", 0))
        if channel._last_counter is not None:
            if counter == channel._last_counter:
                # The same sample again (not 255 lost ones): it must not count as fresh data either.
                channel.stale += 1
                return True
            channel.lost += (counter - channel._last_counter - 1) & 0xFF
        channel._last_counter = counter
        channel.values = values
        channel.last_us = now_us
        channel.received += 1
        return True
