"""Example VDA 5050 messages for the tests: every optional field set, values valid for the schemas."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from interfaces.vda5050 import (
    PROTOCOL_VERSION,
    Action,
    ActionParameter,
    ActionState,
    ActionStatus,
    AgvAction,
    AgvActionParameter,
    AgvGeometry,
    AgvPosition,
    BatteryState,
    BlockingType,
    Connection,
    ConnectionState,
    Edge,
    EdgeState,
    Envelope2d,
    Error,
    ErrorLevel,
    ErrorReference,
    EStop,
    Factsheet,
    InfoLevel,
    Information,
    InstantActions,
    Load,
    LoadSpecification,
    Message,
    Node,
    NodePosition,
    NodeState,
    OperatingMode,
    OptionalParameter,
    Order,
    PhysicalParameters,
    ProtocolFeatures,
    ProtocolLimits,
    SafetyState,
    State,
    Topic,
    TypeSpecification,
    Velocity,
    Visualization,
    WheelDefinition,
)

MANUFACTURER = "agv-stack"
SERIAL = "mx1-007"
TIMESTAMP = "2026-01-01T00:00:01.250Z"


def header(header_id: int = 7) -> tuple[int, str, str, str, str]:
    return header_id, TIMESTAMP, PROTOCOL_VERSION, MANUFACTURER, SERIAL


def full_action(action_id: str, action_type: str = "pick") -> Action:
    return Action(
        action_type,
        action_id,
        BlockingType.HARD,
        action_description="pick the tote at the station",
        action_parameters=[
            ActionParameter("stationType", "floor"),
            ActionParameter("height", 0.25),
            ActionParameter("lhd", ["LHD1", "LHD2"]),
            ActionParameter("confirm", True),
            ActionParameter("extra", {"nested": {"deep": [1, 2, 3]}}),
        ],
    )


def full_node_position(x: float = 1.5) -> NodePosition:
    return NodePosition(
        x,
        2.5,
        "floor1",
        theta=1.5707963,
        allowed_deviation_xy=0.1,
        allowed_deviation_theta=0.2,
        map_description="ground floor",
    )


def full_node(node_id: str, sequence_id: int, released: bool, actions: list[Action]) -> Node:
    return Node(
        node_id,
        sequence_id,
        released,
        actions,
        node_position=full_node_position(float(sequence_id)),
        node_description=f"node {node_id}",
    )


def full_edge(start: str, end: str, sequence_id: int, released: bool, actions: list[Action]) -> Edge:
    return Edge(
        f"{start}-{end}",
        sequence_id,
        released,
        start,
        end,
        actions,
        edge_description=f"lane {start} to {end}",
        max_speed=0.5,
        max_height=2.0,
        min_height=0.1,
        orientation=0.0,
        orientation_type="TANGENTIAL",
        direction="straight",
        rotation_allowed=False,
        max_rotation_speed=1.0,
        length=2.0,
        trajectory={
            "degree": 1,
            "knotVector": [0.0, 0.0, 1.0, 1.0],
            "controlPoints": [{"x": 0.0, "y": 2.5, "weight": 1.0}, {"x": 2.0, "y": 2.5}],
        },
        corridor={"leftWidth": 0.3, "rightWidth": 0.3, "corridorRefPoint": "CONTOUR"},
    )


def make_full_order() -> Order:
    """Three nodes (A, B released; C horizon), every optional field of every object set."""
    return Order(
        *header(),
        order_id="order-1",
        order_update_id=3,
        nodes=[
            full_node("A", 0, True, [full_action("act-1")]),
            full_node("B", 2, True, [full_action("act-2", "drop")]),
            full_node("C", 4, False, []),
        ],
        edges=[
            full_edge("A", "B", 1, True, [full_action("act-3", "startPause")]),
            full_edge("B", "C", 3, False, []),
        ],
        zone_set_id="zones-1",
    )


def make_three_node_order() -> Order:
    """The smallest order with base and horizon: A -e1-> B released, B -e2-> C horizon."""
    return Order(
        *header(),
        order_id="order-2",
        order_update_id=0,
        nodes=[
            Node("A", 0, True, [Action("pick", "a1", BlockingType.HARD)]),
            Node("B", 2, True, [Action("drop", "a2", BlockingType.SOFT)]),
            Node("C", 4, False, []),
        ],
        edges=[
            Edge("e1", 1, True, "A", "B", [Action("beep", "a3", BlockingType.NONE)]),
            Edge("e2", 3, False, "B", "C", []),
        ],
    )


def make_instant_actions() -> InstantActions:
    return InstantActions(
        *header(),
        actions=[full_action("ia-1", "cancelOrder"), Action("stateRequest", "ia-2", BlockingType.NONE)],
    )


def full_agv_position() -> AgvPosition:
    return AgvPosition(
        3.0,
        4.0,
        -0.5,
        "floor1",
        True,
        localization_score=0.9,
        deviation_range=0.05,
        map_description="ground floor",
    )


def make_full_state() -> State:
    order = make_full_order()
    return State(
        *header(),
        order_id=order.order_id,
        order_update_id=order.order_update_id,
        last_node_id="A",
        last_node_sequence_id=0,
        node_states=[NodeState.from_node(n) for n in order.nodes[1:]],
        edge_states=[EdgeState.from_edge(e) for e in order.edges],
        driving=True,
        action_states=[
            ActionState(
                "act-1",
                ActionStatus.FINISHED,
                action_type="pick",
                action_description="pick the tote at the station",
                result_description="tote 42",
            ),
            ActionState("act-2", ActionStatus.WAITING),
        ],
        battery_state=BatteryState(81.5, False, battery_voltage=47.2, battery_health=97.0, reach=5400.0),
        operating_mode=OperatingMode.AUTOMATIC,
        errors=[
            Error(
                "driveFault",
                ErrorLevel.FATAL,
                error_description="drive 2 reports an over-current fault",
                error_hint="check the motor cable of the front-right wheel",
                error_references=[ErrorReference("nodeId", "A")],
            )
        ],
        safety_state=SafetyState(EStop.NONE, False),
        agv_position=full_agv_position(),
        velocity=Velocity(0.4, -0.1, 0.05),
        loads=[
            Load(
                load_id="tote-42",
                load_type="KLT",
                load_position="front",
                weight=12.5,
                bounding_box_reference={"x": 0.0, "y": 0.0, "z": 0.3, "theta": 0.0},
                load_dimensions={"length": 0.6, "width": 0.4, "height": 0.3},
            )
        ],
        paused=False,
        new_base_request=True,
        distance_since_last_node=0.7,
        information=[
            Information(
                "batteryLow",
                InfoLevel.INFO,
                info_description="battery below 85 %",
                info_references=[ErrorReference("batteryCharge", "81.5")],
            )
        ],
        zone_set_id="zones-1",
        maps=[{"mapId": "floor1", "mapVersion": "3", "mapStatus": "ENABLED", "mapDescription": "ground"}],
    )


def make_connection() -> Connection:
    return Connection(*header(), connection_state=ConnectionState.ONLINE)


def make_visualization() -> Visualization:
    position = full_agv_position()
    position.map_description = None  # not a property of the visualization schema
    return Visualization(*header(), agv_position=position, velocity=Velocity(0.4, -0.1, 0.05))


def make_full_factsheet() -> Factsheet:
    wheels = [
        WheelDefinition(
            "MECANUM",
            True,
            False,
            {"x": x, "y": y, "theta": 0.0},
            0.15,
            0.06,
            center_displacement=0.0,
            constraints="45 degree rollers",
        )
        for x, y in ((0.3, 0.25), (0.3, -0.25), (-0.3, 0.25), (-0.3, -0.25))
    ]
    return Factsheet(
        *header(),
        type_specification=TypeSpecification(
            "MX1",
            "OMNI",
            "CARRIER",
            150.0,
            ["NATURAL", "DMC"],
            ["AUTONOMOUS"],
            series_description="Mecanum tote carrier",
        ),
        physical_parameters=PhysicalParameters(0.01, 1.0, 0.5, 1.0, 0.4, 0.6, 0.9, height_min=0.3),
        protocol_limits=ProtocolLimits(
            {"msgLen": 65536, "idLen": 64, "idNumericalOnly": False},
            {"order.nodes": 100, "order.edges": 99, "instantActions": 10},
            {"minOrderInterval": 0.1, "minStateInterval": 0.1, "defaultStateInterval": 1.0},
        ),
        protocol_features=ProtocolFeatures(
            [OptionalParameter("order.edges.trajectory", "SUPPORTED", description="straight lines only")],
            [
                AgvAction(
                    "pick",
                    ["NODE"],
                    action_description="pick a tote",
                    action_parameters=[
                        AgvActionParameter("stationType", "STRING", description="station", is_optional=False)
                    ],
                    result_description="the tote's id",
                    # blocking_types left None: the official factsheet.schema cannot accept any value
                )
            ],
        ),
        agv_geometry=AgvGeometry(
            wheels,
            [
                Envelope2d(
                    "DEFAULT",
                    [{"x": 0.45, "y": 0.3}, {"x": -0.45, "y": 0.3}, {"x": -0.45, "y": -0.3}],
                    description="chassis outline",
                )
            ],
            envelopes3d=[{"set": "DEFAULT", "format": "DXF", "url": "ftp://example.invalid/mx1.dxf"}],
        ),
        load_specification=LoadSpecification(
            ["front"],
            [{"setName": "DEFAULT", "loadType": "KLT", "maxWeight": 150.0, "pickTime": 5.0}],
        ),
        vehicle_config={
            "versions": [{"key": "softwareVersion", "value": "0.1.0"}],
            "network": {"localIpAddress": "10.0.0.7", "netmask": "255.255.255.0"},
        },
    )


MAKERS = {
    Topic.ORDER: make_full_order,
    Topic.INSTANT_ACTIONS: make_instant_actions,
    Topic.STATE: make_full_state,
    Topic.VISUALIZATION: make_visualization,
    Topic.CONNECTION: make_connection,
    Topic.FACTSHEET: make_full_factsheet,
}


@pytest.fixture(params=list(MAKERS), ids=[t.value for t in MAKERS])
def message(request: pytest.FixtureRequest) -> Message:
    """One fully populated message of each topic, in turn."""
    return MAKERS[request.param]()


@pytest.fixture
def full_order() -> Order:
    return make_full_order()


@pytest.fixture
def three_node_order() -> Order:
    return make_three_node_order()


@pytest.fixture
def full_state() -> State:
    return make_full_state()


@pytest.fixture
def full_factsheet() -> Factsheet:
    return make_full_factsheet()


@pytest.fixture
def make_message() -> dict[Topic, Callable[[], Message]]:
    """A builder of a fresh fully populated example per topic."""
    return dict(MAKERS)
