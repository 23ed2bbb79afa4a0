"""Fleet manager settings and their YAML form (the `fleet:` section of a daemon or scenario file)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from fleet_manager.dispatcher import DISPATCHERS
from interfaces.config_loading import Fields, load_yaml_file

FLEET_FIELDS = {
    "manufacturer_filter",
    "dispatcher",
    "max_speed_m_s",
    "order_timeout_s",
    "state_timeout_s",
    "order_ack_timeout_s",
    "max_attempts",
}


@dataclass(frozen=True)
class FleetConfig:
    manufacturer_filter: str | None = None  # only vehicles of this manufacturer; None: every vehicle
    dispatcher: str = "nearest_idle"  # a key of dispatcher.DISPATCHERS
    max_speed_m_s: float = 1.0  # maxSpeed of every order edge
    order_timeout_s: float = 600.0  # an order not finished by then is given up
    state_timeout_s: float = 5.0  # a vehicle whose last state is older gets no new order
    order_ack_timeout_s: float = 5.0  # an order the vehicle's states do not show by then was lost
    max_attempts: int = 3  # orders per task before it is marked FAILED


def fleet_config_from_fields(f: Fields) -> FleetConfig:
    f.reject_unknown(FLEET_FIELDS)
    defaults = FleetConfig()
    manufacturer = f.string("manufacturer_filter") if f.has("manufacturer_filter") else None
    return FleetConfig(
        manufacturer_filter=manufacturer,
        dispatcher=f.string("dispatcher", defaults.dispatcher, choices=tuple(sorted(DISPATCHERS))),
        max_speed_m_s=f.positive("max_speed_m_s", defaults.max_speed_m_s),
        order_timeout_s=f.positive("order_timeout_s", defaults.order_timeout_s),
        state_timeout_s=f.positive("state_timeout_s", defaults.state_timeout_s),
        order_ack_timeout_s=f.positive("order_ack_timeout_s", defaults.order_ack_timeout_s),
        max_attempts=f.integer("max_attempts", defaults.max_attempts, min_value=1),
    )


def load_fleet_config(path: Path) -> tuple[FleetConfig, dict[str, Any]]:
    """The `fleet:` section of a YAML file (defaults when absent) and the file's other sections, raw."""
    root = load_yaml_file(path)
    fleet = fleet_config_from_fields(root.mapping("fleet", {}))
    raw: dict[str, Any] = yaml.safe_load(path.read_text(encoding="utf-8"))  # parsed fine just above
    return fleet, {str(k): v for k, v in raw.items() if k != "fleet"}
