"""What the fleet manager knows of each vehicle, built from its VDA 5050 state, connection and liveliness.

A vehicle is identified by its serial number across the fleet manager (tasks, reservations, logs); a
message from a second manufacturer using a serial number already seen is refused.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from interfaces.vda5050 import (
    ActionStatus,
    Connection,
    ConnectionState,
    ErrorLevel,
    OperatingMode,
    State,
    Topic,
    parse_topic_key,
)

log = logging.getLogger(__name__)

UNKNOWN = "UNKNOWN"  # connection state before any connection message or liveliness event

_SETTLED_ACTIONS = frozenset({ActionStatus.FINISHED.value, ActionStatus.FAILED.value})


@dataclass
class VehicleView:
    manufacturer: str
    serial_number: str
    connection_state: str  # ONLINE, OFFLINE, CONNECTIONBROKEN or UNKNOWN
    last_state: State | None
    last_state_us: int | None
    alive: bool  # the vehicle's liveliness token is present

    @property
    def last_node_id(self) -> str | None:
        if self.last_state is None or not self.last_state.last_node_id:
            return None
        return self.last_state.last_node_id

    @property
    def order_id(self) -> str | None:
        if self.last_state is None or not self.last_state.order_id:
            return None
        return self.last_state.order_id

    @property
    def has_fatal_error(self) -> bool:
        return self.last_state is not None and any(
            e.error_level == ErrorLevel.FATAL for e in self.last_state.errors
        )

    @property
    def is_connected(self) -> bool:
        return self.alive and self.connection_state == ConnectionState.ONLINE

    @property
    def is_idle(self) -> bool:
        """Ready for a new order: connected, automatic, healthy, standing still, its last order settled."""
        s = self.last_state
        return (
            self.is_connected
            and s is not None
            and s.operating_mode == OperatingMode.AUTOMATIC
            and not self.has_fatal_error
            and not s.driving
            and not s.node_states
            and all(a.action_status in _SETTLED_ACTIONS for a in s.action_states)
        )

    def to_dict(self) -> dict[str, object]:
        s = self.last_state
        position = None
        if s is not None and s.agv_position is not None:
            position = {"x": s.agv_position.x, "y": s.agv_position.y, "theta": s.agv_position.theta}
        return {
            "manufacturer": self.manufacturer,
            "serial_number": self.serial_number,
            "connection_state": self.connection_state,
            "alive": self.alive,
            "last_node_id": self.last_node_id,
            "order_id": self.order_id,
            "idle": self.is_idle,
            "fatal_error": self.has_fatal_error,
            "driving": None if s is None else s.driving,
            "operating_mode": None if s is None else s.operating_mode,
            "battery_charge": None if s is None else s.battery_state.battery_charge,
            "position": position,
            "last_state_us": self.last_state_us,
        }


class VehicleTracker:
    def __init__(self, manufacturer_filter: str | None = None) -> None:
        self.manufacturer_filter = manufacturer_filter
        self._views: dict[str, VehicleView] = {}

    def _view(self, manufacturer: str, serial_number: str) -> VehicleView | None:
        """The view to update, created on first sight; None for a message this tracker refuses."""
        if self.manufacturer_filter is not None and manufacturer != self.manufacturer_filter:
            return None
        view = self._views.get(serial_number)
        if view is None:
            view = VehicleView(manufacturer, serial_number, UNKNOWN, None, None, alive=False)
            self._views[serial_number] = view
            log.info("vehicle %s/%s seen", manufacturer, serial_number)
        elif view.manufacturer != manufacturer:
            log.warning(
                "vehicle %s/%s refused: serial number already used by manufacturer %s",
                manufacturer,
                serial_number,
                view.manufacturer,
            )
            return None
        return view

    def on_state(self, state: State, now_us: int) -> bool:
        """Record a state; False when the tracker refuses the vehicle."""
        view = self._view(state.manufacturer, state.serial_number)
        if view is None:
            return False
        view.last_state = state
        view.last_state_us = now_us
        return True

    def on_connection(self, connection: Connection, now_us: int) -> bool:
        view = self._view(connection.manufacturer, connection.serial_number)
        if view is None:
            return False
        if view.connection_state != connection.connection_state:
            log.info(
                "vehicle %s connection %s -> %s at %d us",
                view.serial_number,
                view.connection_state,
                connection.connection_state,
                now_us,
            )
        view.connection_state = connection.connection_state
        return True

    def on_liveliness(self, key: str, alive: bool, now_us: int) -> bool:
        """A liveliness token `uagv/v2/<manufacturer>/<serial>/connection` appeared or vanished.

        The token plays MQTT's last will: present means connected (ONLINE), gone without a prior
        OFFLINE means the link broke (CONNECTIONBROKEN). A graceful OFFLINE stays OFFLINE.
        """
        try:
            manufacturer, serial_number, topic = parse_topic_key(key)
        except ValueError:
            log.warning("liveliness token on unexpected key %r ignored", key)
            return False
        if topic != Topic.CONNECTION:
            return False
        view = self._view(manufacturer, serial_number)
        if view is None:
            return False
        view.alive = alive
        if alive:
            new_state = ConnectionState.ONLINE.value
        elif view.connection_state == ConnectionState.OFFLINE:
            new_state = ConnectionState.OFFLINE.value
        else:
            new_state = ConnectionState.CONNECTIONBROKEN.value
        if new_state != view.connection_state:
            log.info(
                "vehicle %s liveliness %s: connection %s -> %s at %d us",
                serial_number,
                "up" if alive else "lost",
                view.connection_state,
                new_state,
                now_us,
            )
        view.connection_state = new_state
        return True

    def vehicles(self) -> list[VehicleView]:
        return [self._views[s] for s in sorted(self._views)]

    def get(self, serial: str) -> VehicleView | None:
        return self._views.get(serial)
