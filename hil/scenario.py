"""Scenario files: which layout, which vehicles where, which tasks when, the seed and the limits.

    scenario:
      name: default
      layout: small_warehouse        # a file in hil/layouts/ by name, or a path relative to this file
      vehicle: mx1                   # a file in hil/vehicles/ (or interfaces' default), or a path
      seed: 7
      time_limit_s: 400
      agvs:
        - {serial: agv1, start_node: P1, initial_soc: 0.9}   # initial_soc optional: the pack's charge, 0-1
      tasks:
        - {from: A2, to: C4, release_s: 0, payload_kg: 40}
        - {from: A4, to: C2, release_s: 5, hazardous: true}   # optional: a hazardous load (its separation)
      pedestrians: {count: 5}          # optional: walkers under the social force model
      can: {bitrate_kbit_s: 1000}      # optional: each AGV's bus, 500 or 1000 kbit/s
      sensors: {scanner_range_noise_m: 0.02}   # optional: overrides of the vehicle file's sensor noise
      faults:                          # optional: see hil/faults.py for the catalogue
        - {at_s: 30, agv: agv1, fault: estop, duration_s: 5}
      navigation: {mode: policy, weights: nav_sac_holonomic, budget_ms: 100}   # optional: the learned
                                     # planner (onboard/nav_node.py); weights a name in models/ or a path
    fleet:                             # optional, beside `scenario:`: the fleet manager's settings, read by
      swap_stations:                   # fleet_manager/config.py as in a daemon's file
        - {node: P2, capacity: 1, swap_time_s: 120}
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from firmware_sim.swap_station import StationVehicle, SwapStation
from fleet_manager.config import FleetConfig, fleet_config_from_fields
from hil.faults import FaultSpec, parse_faults
from interfaces.config_loading import ConfigError, Fields, load_yaml_file
from interfaces.layout import Layout, load_layout
from interfaces.vehicle import DEFAULT_VEHICLE_FILE, VehicleSpec, load_vehicle
from onboard.nav_node import DEFAULT_BUDGET_MS, DEFAULT_HANDOVER_M, NAV_MODES, NavigationConfig

PACKAGE_DIR = Path(__file__).resolve().parent
LAYOUTS_DIR = PACKAGE_DIR / "layouts"
SCENARIOS_DIR = PACKAGE_DIR / "scenarios"
MODELS_DIR = PACKAGE_DIR.parent / "models"  # shipped navigation weights (`agv train nav`)
DEFAULT_SCENARIO = SCENARIOS_DIR / "default.yaml"
CAN_BITRATES_KBIT_S = (500, 1000)
DEFAULT_CAN_BITRATE_BIT_S = 1_000_000  # each AGV's bus is timed (hil/can_bus_model.py) at this bitrate
DEFAULT_PAYLOAD_KG = 40.0  # a full tote rack
MAX_PEDESTRIANS = 50
DEFAULT_INITIAL_SOC = 0.9  # the firmware BMS's default pack
DEFAULT_FLEET = FleetConfig()
DEFAULT_NAVIGATION = NavigationConfig()  # the route follower


@dataclass(frozen=True)
class AgvPlacement:
    serial_number: str
    start_node: str
    initial_soc: float = DEFAULT_INITIAL_SOC  # the pack's state of charge at the start, 0..1
    # x m, y m, yaw rad where the vehicle stands, near start_node (a navigation episode's drawn start,
    # hil/nav_episode.py); None: on the node, at its heading. Not read from scenario files.
    start_pose: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class TaskSpec:
    from_node: str
    to_node: str
    release_s: float
    payload_kg: float = DEFAULT_PAYLOAD_KG
    hazardous: bool = False  # its vehicle keeps the fleet's hazard separation while it carries the load


@dataclass(frozen=True)
class Scenario:
    name: str
    source: Path
    layout: Layout
    vehicle: VehicleSpec
    seed: int
    time_limit_s: float
    zenoh_latency_us: int
    agvs: tuple[AgvPlacement, ...]
    tasks: tuple[TaskSpec, ...]
    text: str  # the file as read, written into the run folder
    pedestrians: int = 0
    can_bitrate_bit_s: int = DEFAULT_CAN_BITRATE_BIT_S
    scanner_range_noise_m: float | None = None  # None: the vehicle file's
    faults: tuple[FaultSpec, ...] = ()
    fleet: FleetConfig = DEFAULT_FLEET  # the file's `fleet:` section (defaults when absent)
    navigation: NavigationConfig = DEFAULT_NAVIGATION  # every AGV's; the route follower when absent


def build_swap_stations(scenario: Scenario, vehicles: Sequence[StationVehicle]) -> list[SwapStation]:
    """The plant-side controller of each swap station the scenario's fleet lists, watching `vehicles`
    (the lockstep bench and the real-time plant build the same ones)."""
    return [SwapStation(st.node_id, scenario.layout.nodes[st.node_id].x_m, scenario.layout.nodes[st.node_id].y_m,
                        st.swap_time_s, list(vehicles))
            for st in scenario.fleet.swap_stations]


def _resolve(value: str, base: Path, library: Path) -> Path:
    candidate = Path(value)
    if candidate.suffix:
        return candidate if candidate.is_absolute() else (base / candidate).resolve()
    return library / f"{value}.yaml"


def resolve_layout(value: str) -> Path:
    """A layout given as a person types it: a name in hil/layouts/ (`warehouse_a`) or a file path
    (relative to the working directory)."""
    path = _resolve(value, Path.cwd(), LAYOUTS_DIR)
    if not path.is_file():
        raise ConfigError(value, "", f"is not a layout name in {LAYOUTS_DIR} nor a layout file ({path} is missing)")
    return path


def load_scenario(path: Path = DEFAULT_SCENARIO) -> Scenario:
    root = load_yaml_file(path)
    root.reject_unknown({"scenario", "fleet"})
    return scenario_from_fields(root.mapping("scenario"), path, root.mapping("fleet", {}))


def scenario_from_fields(f: Fields, path: Path, fleet_fields: Fields | None = None) -> Scenario:
    """The `scenario:` section and the file's `fleet:` section (`fleet_fields`; absent: the defaults)."""
    f.reject_unknown({"name", "layout", "vehicle", "seed", "time_limit_s", "zenoh_latency_ms", "agvs", "tasks",
                      "pedestrians", "can", "sensors", "faults", "navigation"})
    layout_path = _resolve(f.string("layout"), path.parent, LAYOUTS_DIR)
    if not layout_path.is_file():
        raise f.error("layout", "a layout name in hil/layouts/ or a path to a layout file", str(layout_path))
    layout = load_layout(layout_path)
    vehicle_value = f.string("vehicle", "mx1")
    vehicle_path = DEFAULT_VEHICLE_FILE if vehicle_value == "mx1" else _resolve(vehicle_value, path.parent, LAYOUTS_DIR)
    if not vehicle_path.is_file():
        raise f.error("vehicle", "'mx1' or a path to a vehicle file", str(vehicle_path))
    vehicle = load_vehicle(vehicle_path)

    agvs: list[AgvPlacement] = []
    starts: set[str] = set()
    for a in f.mappings("agvs", min_items=1):
        a.reject_unknown({"serial", "start_node", "initial_soc"})
        serial = a.string("serial")
        if not all(ch.isalnum() or ch in "_-." for ch in serial):
            raise a.error("serial", "letters, digits, '_', '-' or '.' (it is part of Zenoh keys)", serial)
        if any(p.serial_number == serial for p in agvs):
            raise a.error("serial", "a serial number not used by another AGV", serial)
        start = a.string("start_node")
        if start not in layout.nodes:
            raise a.error("start_node", f"a node of layout {layout.name}", start)
        if start in starts:
            raise a.error("start_node", "a node where no other AGV starts", start)
        starts.add(start)
        agvs.append(AgvPlacement(serial, start,
                                 a.number("initial_soc", DEFAULT_INITIAL_SOC, min_value=0.0, max_value=1.0)))

    tasks: list[TaskSpec] = []
    for t in f.mappings("tasks", default=[]):
        t.reject_unknown({"from", "to", "release_s", "payload_kg", "hazardous"})
        src, dst = t.string("from"), t.string("to")
        for key, node in (("from", src), ("to", dst)):
            if node not in layout.nodes:
                raise t.error(key, f"a node of layout {layout.name}", node)
        if src == dst:
            raise t.error("to", "a node other than 'from'", dst)
        tasks.append(TaskSpec(src, dst, t.number("release_s", 0.0, min_value=0.0),
                              t.number("payload_kg", DEFAULT_PAYLOAD_KG, min_value=0.0, max_value=2000.0),
                              t.boolean("hazardous", False)))

    time_limit = f.positive("time_limit_s")
    latency_ms = f.number("zenoh_latency_ms", 5.0, min_value=0.001, max_value=1000.0)
    if abs(latency_ms * 1000 - round(latency_ms * 1000)) > 1e-6:
        raise f.error("zenoh_latency_ms", "a whole number of microseconds", latency_ms)
    crowd = f.mapping("pedestrians", {})
    crowd.reject_unknown({"count"})
    can_bus = f.mapping("can", {})
    can_bus.reject_unknown({"bitrate_kbit_s"})
    bitrate_kbit_s = can_bus.integer("bitrate_kbit_s", DEFAULT_CAN_BITRATE_BIT_S // 1000)
    if bitrate_kbit_s not in CAN_BITRATES_KBIT_S:
        raise can_bus.error("bitrate_kbit_s", f"one of {list(CAN_BITRATES_KBIT_S)}", bitrate_kbit_s)
    sensors = f.mapping("sensors", {})
    sensors.reject_unknown({"scanner_range_noise_m"})
    scanner_noise = (sensors.number("scanner_range_noise_m", min_value=0.0, max_value=1.0)
                     if sensors.has("scanner_range_noise_m") else None)
    faults = parse_faults(f, tuple(a.serial_number for a in agvs), time_limit, layout.floor_size_m)
    fleet = DEFAULT_FLEET
    if fleet_fields is not None:
        # The fleet manager's own loader: a scenario's section means what it means in a daemon's file.
        fleet = fleet_config_from_fields(fleet_fields)
        _check_swap_stations(fleet, fleet_fields, layout, starts)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:  # already read once by load_yaml_file; this only guards a race
        raise ConfigError(str(path), "", f"cannot be read ({exc.strerror})") from exc
    return Scenario(
        name=f.string("name"), source=path, layout=layout, vehicle=vehicle,
        seed=f.integer("seed", 0, min_value=0, max_value=2**32 - 1), time_limit_s=time_limit,
        zenoh_latency_us=round(latency_ms * 1000), agvs=tuple(agvs), tasks=tuple(tasks), text=text,
        pedestrians=crowd.integer("count", 0, min_value=0, max_value=MAX_PEDESTRIANS),
        can_bitrate_bit_s=bitrate_kbit_s * 1000, scanner_range_noise_m=scanner_noise, faults=faults,
        fleet=fleet, navigation=_navigation(f, path),
    )


def _navigation(f: Fields, path: Path) -> NavigationConfig:
    """The optional `navigation:` section. The weights file must exist here; its content (corrupt, wrong shape
    or variant) is checked where the onboard loads it, at the bench's construction (onboard/nav_node.py)."""
    if not f.has("navigation"):
        return DEFAULT_NAVIGATION
    nav = f.mapping("navigation")
    nav.reject_unknown({"mode", "weights", "budget_ms", "variant", "handover_m"})
    mode = nav.string("mode", "follower", choices=NAV_MODES)
    weights: Path | None = None
    if nav.has("weights"):
        value = nav.string("weights")
        candidate = Path(value)
        if candidate.suffix:
            weights = candidate if candidate.is_absolute() else (path.parent / candidate).resolve()
        else:
            weights = MODELS_DIR / f"{value}.pt"
        if not weights.is_file():
            raise nav.error("weights", f"a weights file name in {MODELS_DIR} or a path to one", str(weights))
    elif mode == "policy":
        raise nav.error("weights", "a weights file (a name in models/ or a path) for mode 'policy'")
    variant = nav.string("variant", choices=("holonomic", "differential")) if nav.has("variant") else None
    return NavigationConfig(mode=mode, weights=weights, budget_ms=nav.positive("budget_ms", DEFAULT_BUDGET_MS),
                            variant=variant,
                            handover_m=nav.number("handover_m", DEFAULT_HANDOVER_M, min_value=0.0, max_value=10.0))


def _check_swap_stations(fleet: FleetConfig, f: Fields, layout: Layout, starts: set[str]) -> None:
    """Station nodes must be in the layout, and no AGV may start on one (a vehicle parked on the dock keeps
    every swap order out)."""
    stations = list(f.mappings("swap_stations", default=[]))  # parsed fine already: only for the field names
    for station, fields in zip(fleet.swap_stations, stations, strict=True):
        if station.node_id not in layout.nodes:
            raise fields.error("node", f"a node of layout {layout.name}", station.node_id)
        if station.node_id in starts:
            raise fields.error("node", "a node where no AGV starts (a parked vehicle would block the dock)",
                               station.node_id)
