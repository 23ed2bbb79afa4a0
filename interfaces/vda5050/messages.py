"""VDA 5050 2.1 messages as dataclasses.

Attributes are the JSON fields in snake_case (`serialNumber` <-> `serial_number`, `allowedDeviationXY`
<-> `allowed_deviation_xy`, `eStop` <-> `e_stop`), in the order of the spec's tables. Optional fields
default to None and are left out of `to_dict()`; optional arrays default to an empty list and are
always written. Sub-objects this project only passes along (NURBS trajectories, corridors, load
bounding boxes, maps, ...) stay plain dicts in their JSON spelling.

`from_dict` trusts its input to be valid for the schema (`codec.decode` validates first): it raises
KeyError for a missing required field and TypeError for a wrong shape, and checks no more. Containers
are copied one level deep; raw JSON values below that are shared between the dict and the message.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, ClassVar, Self, TypeVar

from interfaces.vda5050.topics import Topic


class BlockingType(StrEnum):
    NONE = "NONE"  # runs alongside driving and other actions
    SOFT = "SOFT"  # runs alongside other actions, not while driving
    HARD = "HARD"  # the only thing happening while it runs


class ErrorLevel(StrEnum):
    WARNING = "WARNING"
    FATAL = "FATAL"


class InfoLevel(StrEnum):
    INFO = "INFO"
    DEBUG = "DEBUG"


class ActionStatus(StrEnum):
    WAITING = "WAITING"
    INITIALIZING = "INITIALIZING"
    RUNNING = "RUNNING"
    FINISHED = "FINISHED"
    FAILED = "FAILED"


class EStop(StrEnum):
    AUTOACK = "AUTOACK"
    MANUAL = "MANUAL"
    REMOTE = "REMOTE"
    NONE = "NONE"


class OperatingMode(StrEnum):
    AUTOMATIC = "AUTOMATIC"
    SEMIAUTOMATIC = "SEMIAUTOMATIC"
    MANUAL = "MANUAL"
    SERVICE = "SERVICE"
    TEACHIN = "TEACHIN"


class ConnectionState(StrEnum):
    ONLINE = "ONLINE"
    OFFLINE = "OFFLINE"
    CONNECTIONBROKEN = "CONNECTIONBROKEN"


# ---------------------------------------------------------------------------------------------------
# Field <-> JSON mapping, derived once per class from its dataclass fields and type hints, so that no
# JSON key is spelled by hand twice.

# Where camelCase of the attribute is not the JSON key: VDA 5050 capitalises both letters of "XY".
_JSON_KEY_EXCEPTIONS = {"allowed_deviation_xy": "allowedDeviationXY"}


def json_key(attribute: str) -> str:
    """The JSON key of a message attribute: `allowed_deviation_theta` -> `allowedDeviationTheta`."""
    if attribute in _JSON_KEY_EXCEPTIONS:
        return _JSON_KEY_EXCEPTIONS[attribute]
    first, *rest = attribute.split("_")
    return first + "".join(word[:1].upper() + word[1:] for word in rest)


@dataclass(frozen=True, slots=True)
class _FieldCodec:
    attribute: str
    key: str
    required: bool
    nested: type[_Json] | None  # the message class of the value, or of each list item
    is_list: bool
    is_int: bool


_CODECS: dict[type[Any], tuple[_FieldCodec, ...]] = {}


def _field_codecs(cls: type[Any]) -> tuple[_FieldCodec, ...]:
    codecs = _CODECS.get(cls)
    if codecs is None:
        codecs = _CODECS[cls] = _derive_field_codecs(cls)
    return codecs


def _derive_field_codecs(cls: type[Any]) -> tuple[_FieldCodec, ...]:
    hints = typing.get_type_hints(cls)
    codecs = []
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        options = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
        base = next(option for option in options if option is not type(None))
        is_list = typing.get_origin(base) is list
        item = typing.get_args(base)[0] if is_list else base
        nested = (
            item
            if typing.get_origin(item) is None and isinstance(item, type) and issubclass(item, _Json)
            else None
        )
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        codecs.append(_FieldCodec(f.name, json_key(f.name), required, nested, is_list, base is int))
    return tuple(codecs)


def _plain(value: Any) -> Any:
    # StrEnum members become plain strings so that dicts compare and print as JSON would.
    if isinstance(value, str):
        return str(value)
    if isinstance(value, list):
        return [str(v) if isinstance(v, str) else v for v in value]
    if isinstance(value, dict):
        return dict(value)
    return value


def _to_json(obj: _Json) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for codec in _field_codecs(type(obj)):
        value = getattr(obj, codec.attribute)
        if value is None:
            continue
        if codec.nested is None:
            out[codec.key] = _plain(value)
        elif codec.is_list:
            out[codec.key] = [item.to_dict() for item in value]
        else:
            out[codec.key] = value.to_dict()
    return out


_J = TypeVar("_J", bound="_Json")


def _from_json(cls: type[_J], d: Mapping[str, Any]) -> _J:
    if not isinstance(d, Mapping):
        raise TypeError(f"{cls.__name__} is built from a JSON object, got {type(d).__name__}")
    kwargs: dict[str, Any] = {}
    for codec in _field_codecs(cls):
        value = d.get(codec.key)
        if value is None:
            if codec.required:
                raise KeyError(codec.key)
            continue
        if codec.is_list and not isinstance(value, list):
            raise TypeError(f"{cls.__name__}.{codec.key} must be an array, got {type(value).__name__}")
        if codec.nested is not None:
            nested = codec.nested
            value = [nested.from_dict(v) for v in value] if codec.is_list else nested.from_dict(value)
        elif codec.is_int and isinstance(value, float) and value.is_integer():
            value = int(value)  # JSON Schema counts 3.0 as an integer; Python code expects 3
        elif isinstance(value, list | dict):
            value = type(value)(value)
        kwargs[codec.attribute] = value
    return cls(**kwargs)


class _Json:
    """to_dict / from_dict for every message class and sub-object."""

    __slots__ = ()

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of this message, keys in camelCase, optional fields left out when None."""
        return _to_json(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        """Build from a JSON object that is valid for the schema (see the module docstring)."""
        return _from_json(cls, d)


# ---------------------------------------------------------------------------------------------------
# Shared objects


@dataclass(slots=True)
class ActionParameter(_Json):
    key: str
    value: Any  # array, boolean, number, string or object


@dataclass(slots=True)
class Action(_Json):
    action_type: str
    action_id: str
    blocking_type: str  # a BlockingType
    action_description: str | None = None
    action_parameters: list[ActionParameter] = field(default_factory=list)


@dataclass(slots=True)
class NodePosition(_Json):
    x: float
    y: float
    map_id: str
    theta: float | None = None
    allowed_deviation_xy: float | None = None
    allowed_deviation_theta: float | None = None
    map_description: str | None = None


@dataclass(slots=True)
class AgvPosition(_Json):
    x: float
    y: float
    theta: float
    map_id: str
    position_initialized: bool
    localization_score: float | None = None
    deviation_range: float | None = None
    map_description: str | None = None


@dataclass(slots=True)
class Velocity(_Json):
    vx: float | None = None
    vy: float | None = None
    omega: float | None = None


@dataclass(slots=True)
class Message(_Json):
    """The header (VDA 5050 §6.4) that opens every top-level message; `TOPIC` is where it is sent."""

    TOPIC: ClassVar[Topic]

    header_id: int
    timestamp: str
    version: str
    manufacturer: str
    serial_number: str


# ---------------------------------------------------------------------------------------------------
# order, instantActions


@dataclass(slots=True)
class Node(_Json):
    node_id: str
    sequence_id: int
    released: bool
    actions: list[Action]
    node_position: NodePosition | None = None
    node_description: str | None = None


@dataclass(slots=True)
class Edge(_Json):
    edge_id: str
    sequence_id: int
    released: bool
    start_node_id: str
    end_node_id: str
    actions: list[Action]
    edge_description: str | None = None
    max_speed: float | None = None
    max_height: float | None = None
    min_height: float | None = None
    orientation: float | None = None
    orientation_type: str | None = None  # GLOBAL or TANGENTIAL (the default when absent)
    direction: str | None = None
    rotation_allowed: bool | None = None
    max_rotation_speed: float | None = None
    length: float | None = None
    trajectory: dict[str, Any] | None = None  # NURBS: degree, knotVector, controlPoints
    corridor: dict[str, Any] | None = None  # leftWidth, rightWidth, corridorRefPoint


@dataclass(slots=True)
class Order(Message):
    TOPIC: ClassVar[Topic] = Topic.ORDER

    order_id: str
    order_update_id: int
    nodes: list[Node]
    edges: list[Edge]
    zone_set_id: str | None = None


@dataclass(slots=True)
class InstantActions(Message):
    TOPIC: ClassVar[Topic] = Topic.INSTANT_ACTIONS

    actions: list[Action]


# ---------------------------------------------------------------------------------------------------
# state


# The state schema's nodePosition has only these fields; the order-only ones are not sent back.
_STATE_NODE_POSITION_KEYS = frozenset({"x", "y", "theta", "mapId"})


@dataclass(slots=True)
class NodeState(_Json):
    node_id: str
    sequence_id: int
    released: bool
    node_description: str | None = None
    node_position: NodePosition | None = None  # only x, y, theta and map_id are written

    @classmethod
    def from_node(cls, node: Node) -> Self:
        """The state entry of an order node still to be traversed; its position keeps only the fields
        the state schema has."""
        p = node.node_position
        position = NodePosition(p.x, p.y, p.map_id, theta=p.theta) if p is not None else None
        return cls(node.node_id, node.sequence_id, node.released, node.node_description, position)

    def to_dict(self) -> dict[str, Any]:
        out = _to_json(self)
        if "nodePosition" in out:
            position = out["nodePosition"]
            out["nodePosition"] = {k: v for k, v in position.items() if k in _STATE_NODE_POSITION_KEYS}
        return out


@dataclass(slots=True)
class EdgeState(_Json):
    edge_id: str
    sequence_id: int
    released: bool
    edge_description: str | None = None
    trajectory: dict[str, Any] | None = None

    @classmethod
    def from_edge(cls, edge: Edge) -> Self:
        """The state entry of an order edge that is still to be traversed."""
        trajectory = dict(edge.trajectory) if edge.trajectory is not None else None
        return cls(edge.edge_id, edge.sequence_id, edge.released, edge.edge_description, trajectory)


@dataclass(slots=True)
class BatteryState(_Json):
    battery_charge: float  # percent
    charging: bool
    battery_voltage: float | None = None
    battery_health: float | None = None  # percent
    reach: float | None = None  # m


@dataclass(slots=True)
class ErrorReference(_Json):
    reference_key: str
    reference_value: str


@dataclass(slots=True)
class Error(_Json):
    error_type: str
    error_level: str  # an ErrorLevel
    error_description: str | None = None
    error_hint: str | None = None
    error_references: list[ErrorReference] = field(default_factory=list)


@dataclass(slots=True)
class Information(_Json):
    info_type: str
    info_level: str  # an InfoLevel
    info_description: str | None = None
    info_references: list[ErrorReference] = field(default_factory=list)


@dataclass(slots=True)
class ActionState(_Json):
    action_id: str
    action_status: str  # an ActionStatus
    action_type: str | None = None
    action_description: str | None = None
    result_description: str | None = None


@dataclass(slots=True)
class SafetyState(_Json):
    e_stop: str  # an EStop; JSON key "eStop"
    field_violation: bool


@dataclass(slots=True)
class Load(_Json):
    load_id: str | None = None
    load_type: str | None = None
    load_position: str | None = None
    weight: float | None = None  # kg
    bounding_box_reference: dict[str, Any] | None = None  # x, y, z, theta
    load_dimensions: dict[str, Any] | None = None  # length, width, height


@dataclass(slots=True)
class State(Message):
    TOPIC: ClassVar[Topic] = Topic.STATE

    order_id: str
    order_update_id: int
    last_node_id: str
    last_node_sequence_id: int
    node_states: list[NodeState]
    edge_states: list[EdgeState]
    driving: bool
    action_states: list[ActionState]
    battery_state: BatteryState
    operating_mode: str  # an OperatingMode
    errors: list[Error]
    safety_state: SafetyState
    agv_position: AgvPosition | None = None
    velocity: Velocity | None = None
    loads: list[Load] | None = None  # None: the vehicle cannot tell; []: it carries nothing
    paused: bool | None = None
    new_base_request: bool | None = None
    distance_since_last_node: float | None = None
    information: list[Information] | None = None
    zone_set_id: str | None = None
    maps: list[dict[str, Any]] | None = None  # mapId, mapVersion, mapStatus, mapDescription


# ---------------------------------------------------------------------------------------------------
# connection, visualization


@dataclass(slots=True)
class Connection(Message):
    TOPIC: ClassVar[Topic] = Topic.CONNECTION

    connection_state: str  # a ConnectionState


@dataclass(slots=True)
class Visualization(Message):
    TOPIC: ClassVar[Topic] = Topic.VISUALIZATION

    agv_position: AgvPosition | None = None  # map_description is not written: not in this schema
    velocity: Velocity | None = None

    def to_dict(self) -> dict[str, Any]:
        out = _to_json(self)
        if "agvPosition" in out:
            out["agvPosition"].pop("mapDescription", None)
        return out


# ---------------------------------------------------------------------------------------------------
# factsheet


@dataclass(slots=True)
class TypeSpecification(_Json):
    series_name: str
    agv_kinematic: str  # DIFF, OMNI, THREEWHEEL
    agv_class: str  # FORKLIFT, CONVEYOR, TUGGER, CARRIER
    max_load_mass: float  # kg
    localization_types: list[str]
    navigation_types: list[str]
    series_description: str | None = None


@dataclass(slots=True)
class PhysicalParameters(_Json):
    speed_min: float  # m/s
    speed_max: float  # m/s
    acceleration_max: float  # m/s²
    deceleration_max: float  # m/s²
    height_max: float  # m
    width: float  # m
    length: float  # m
    height_min: float | None = None  # m


@dataclass(slots=True)
class ProtocolLimits(_Json):
    # Kept in their JSON spelling, e.g. {"msgLen": ...}, {"order.nodes": ...}, {"minOrderInterval": ...}:
    # the keys of maxArrayLens contain dots and have no attribute spelling.
    max_string_lens: dict[str, Any]
    max_array_lens: dict[str, Any]
    timing: dict[str, Any]


@dataclass(slots=True)
class AgvActionParameter(_Json):
    key: str
    value_data_type: str  # BOOL, NUMBER, INTEGER, FLOAT, STRING, OBJECT, ARRAY
    description: str | None = None
    is_optional: bool | None = None


@dataclass(slots=True)
class AgvAction(_Json):
    action_type: str
    action_scopes: list[str]  # INSTANT, NODE, EDGE
    action_description: str | None = None
    action_parameters: list[AgvActionParameter] = field(default_factory=list)
    result_description: str | None = None
    # The official 2.1 factsheet.schema puts its enum on this array itself instead of on its items, so
    # a factsheet that lists blockingTypes never validates against it; leave None to stay valid.
    blocking_types: list[str] | None = None


@dataclass(slots=True)
class OptionalParameter(_Json):
    parameter: str  # e.g. "order.nodes.nodePosition.allowedDeviationTheta"
    support: str  # SUPPORTED or REQUIRED
    description: str | None = None


@dataclass(slots=True)
class ProtocolFeatures(_Json):
    optional_parameters: list[OptionalParameter]
    agv_actions: list[AgvAction]


@dataclass(slots=True)
class WheelDefinition(_Json):
    type: str  # DRIVE, CASTER, FIXED, MECANUM
    is_active_driven: bool
    is_active_steered: bool
    position: dict[str, Any]  # x, y (m), theta (rad) in the vehicle frame
    diameter: float  # m
    width: float  # m
    center_displacement: float | None = None  # m
    constraints: str | None = None


@dataclass(slots=True)
class Envelope2d(_Json):
    set: str  # JSON "set": the name of the envelope curve set
    polygon_points: list[dict[str, Any]]  # {"x": m, "y": m}, closed, not self-intersecting
    description: str | None = None

    @property
    def set_name(self) -> str:
        """The envelope set's name (`set`, spelled so as not to read like the builtin)."""
        return self.set


@dataclass(slots=True)
class AgvGeometry(_Json):
    wheel_definitions: list[WheelDefinition] = field(default_factory=list)
    envelopes2d: list[Envelope2d] = field(default_factory=list)
    envelopes3d: list[dict[str, Any]] | None = None


@dataclass(slots=True)
class LoadSpecification(_Json):
    load_positions: list[str] | None = None
    load_sets: list[dict[str, Any]] | None = None


@dataclass(slots=True)
class Factsheet(Message):
    TOPIC: ClassVar[Topic] = Topic.FACTSHEET

    type_specification: TypeSpecification
    physical_parameters: PhysicalParameters
    protocol_limits: ProtocolLimits
    protocol_features: ProtocolFeatures
    agv_geometry: AgvGeometry
    load_specification: LoadSpecification
    vehicle_config: dict[str, Any] | None = None  # versions, network


MESSAGE_TYPES: dict[Topic, type[Message]] = {
    Topic.ORDER: Order,
    Topic.INSTANT_ACTIONS: InstantActions,
    Topic.STATE: State,
    Topic.VISUALIZATION: Visualization,
    Topic.CONNECTION: Connection,
    Topic.FACTSHEET: Factsheet,
}


def warm_up_codecs() -> int:
    """Derive the field codecs of every message class now rather than on first use (~35 ms in all on a
    loaded machine: a real-time task pays it before its deadlines start). Returns the classes prepared."""
    classes = [value for value in globals().values()
               if isinstance(value, type) and issubclass(value, _Json) and dataclasses.is_dataclass(value)]
    for cls in classes:
        _field_codecs(cls)
    return len(classes)
