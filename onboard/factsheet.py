"""The vehicle's VDA 5050 factsheet, derived from its description (§6.15)."""

from __future__ import annotations

from interfaces import rates
from interfaces.vda5050 import (
    AgvAction,
    AgvActionParameter,
    AgvGeometry,
    Envelope2d,
    Factsheet,
    LoadSpecification,
    OptionalParameter,
    PhysicalParameters,
    ProtocolFeatures,
    ProtocolLimits,
    TypeSpecification,
    WheelDefinition,
    actions,
)
from interfaces.vehicle import WHEEL_NAMES, VehicleSpec
from onboard.order_executor import BATTERY_SWAP

MAX_LOAD_KG = 150.0


def _wheel_positions(spec: VehicleSpec) -> list[tuple[float, float]]:
    lx, ly = spec.wheels.half_wheelbase_m, spec.wheels.half_track_m
    return [(lx, ly), (lx, -ly), (-lx, ly), (-lx, -ly)]


def build_factsheet(spec: VehicleSpec, header: tuple[int, str, str, str, str]) -> Factsheet:
    c, w, lim = spec.chassis, spec.wheels, spec.limits
    duration = AgvActionParameter("duration", "FLOAT", "seconds the load handling takes", is_optional=True)
    return Factsheet(
        *header,
        type_specification=TypeSpecification(
            series_name=spec.series_name, agv_kinematic="OMNI", agv_class="CARRIER", max_load_mass=MAX_LOAD_KG,
            localization_types=["NATURAL", "GRID"], navigation_types=["AUTONOMOUS"],
            series_description="Mecanum carrier for totes and light racks",
        ),
        physical_parameters=PhysicalParameters(
            speed_min=0.01, speed_max=lim.max_speed_m_s, acceleration_max=lim.max_accel_m_s2,
            deceleration_max=lim.max_accel_m_s2, height_max=c.height_m, width=c.width_m, length=c.length_m,
            height_min=c.height_m,
        ),
        protocol_limits=ProtocolLimits(
            max_string_lens={"msgLen": 100_000, "topicSerialLen": 64, "topicElemLen": 64, "idLen": 64,
                             "idNumericalOnly": False, "enumLen": 32, "loadIdLen": 64},
            max_array_lens={"order.nodes": 500, "order.edges": 499, "node.actions": 4, "edge.actions": 4,
                            "actions.actionsParameters": 8, "instantActions": 8, "state.nodeStates": 500,
                            "state.edgeStates": 499, "state.actionStates": 1000, "state.errors": 32},
            timing={"minOrderInterval": 0.1, "minStateInterval": 0.1,
                    "defaultStateInterval": rates.STATE_MAX_INTERVAL_MS / 1000.0,
                    "visualizationInterval": rates.VISUALIZATION_PERIOD_MS / 1000.0},
        ),
        protocol_features=ProtocolFeatures(
            optional_parameters=[
                OptionalParameter("order.nodes.nodePosition", "REQUIRED",
                                  "the vehicle navigates freely and drives to node positions"),
                OptionalParameter("order.nodes.nodePosition.allowedDeviationXY", "SUPPORTED"),
                OptionalParameter("order.nodes.nodePosition.allowedDeviationTheta", "SUPPORTED"),
                OptionalParameter("order.edges.maxSpeed", "SUPPORTED"),
            ],
            agv_actions=[
                AgvAction(actions.PICK, ["NODE"], "pick up a load", [duration]),
                AgvAction(actions.DROP, ["NODE"], "put down the load", [duration]),
                # NODE only: a station exchanges the pack, so the vehicle must stand docked at its node, where an
                # order brings it; an instant action has no node and would leave the vehicle waiting anywhere.
                AgvAction(BATTERY_SWAP, ["NODE"], "stand docked while the station exchanges the battery pack; "
                          "FINISHED when the BMS reports the new pack", [
                              AgvActionParameter("duration", "FLOAT", "the station's swap time in seconds (the "
                                                 "vehicle gives up after it plus a grace)", is_optional=True)]),
                AgvAction(actions.CANCEL_ORDER, ["INSTANT"], "cancel the order and stop"),
                AgvAction(actions.START_PAUSE, ["INSTANT"], "stop driving and hold the order (actions go on)"),
                AgvAction(actions.STOP_PAUSE, ["INSTANT"], "drive on with the order after a pause"),
                AgvAction(actions.INIT_POSITION, ["INSTANT"], "set the pose and the last node", [
                    AgvActionParameter("x", "FLOAT"), AgvActionParameter("y", "FLOAT"),
                    AgvActionParameter("theta", "FLOAT"), AgvActionParameter("mapId", "STRING"),
                    AgvActionParameter("lastNodeId", "STRING"),
                ]),
                AgvAction(actions.STATE_REQUEST, ["INSTANT"], "send a state message now"),
                AgvAction(actions.RESUME, ["INSTANT"], "leave ESTOP after the e-stop button was released"),
                AgvAction(actions.FACTSHEET_REQUEST, ["INSTANT"], "send the factsheet now"),
            ],
        ),
        agv_geometry=AgvGeometry(
            wheel_definitions=[
                WheelDefinition("MECANUM", True, False, {"x": x, "y": y, "theta": 0.0}, 2 * w.radius_m, 0.05,
                                constraints=f"{name}: rollers at 45 degrees")
                for name, (x, y) in zip(WHEEL_NAMES, _wheel_positions(spec), strict=True)
            ],
            envelopes2d=[Envelope2d("chassis", [
                {"x": c.length_m / 2, "y": c.width_m / 2}, {"x": -c.length_m / 2, "y": c.width_m / 2},
                {"x": -c.length_m / 2, "y": -c.width_m / 2}, {"x": c.length_m / 2, "y": -c.width_m / 2},
            ], "chassis footprint")],
        ),
        load_specification=LoadSpecification(load_positions=["top"]),
    )
