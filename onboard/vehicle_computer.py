"""The AGV computer: every onboard rate group, wired to the vehicle bus and the fleet link.

Inputs: CAN frames on `bus` (drive PDOs, heartbeats, EMCY, SDO answers, IMU/BMS/e-stop frames,
LIFT_STATUS) and VDA 5050 `order` / `instantActions` on `transport`. Outputs: RPDOs, SYNC, NMT, SDO
requests and LIFT_COMMAND on the bus; VDA 5050 `state`, `visualization`, `connection` and
`factsheet` on the transport. Each rate group of `RATE_GROUPS` with owner "onboard" is one method
below; `run(group, now_us)` times it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from interfaces import rates
from interfaces.can import layout
from interfaces.layout import FloorMarker, Layout
from interfaces.transport import Clock, Transport
from interfaces.vda5050 import (
    ActionState,
    ActionStatus,
    AgvPosition,
    BatteryState,
    Error,
    ErrorLevel,
    ErrorReference,
    InfoLevel,
    Information,
    InstantActions,
    Load,
    Node,
    OperatingMode,
    Order,
    SafetyState,
    State,
    Topic,
    Velocity,
    Visualization,
    actions,
)
from interfaces.vehicle import VehicleSpec
from onboard.battery_swap import BatterySwapMonitor
from onboard.can_interface import CanInterface
from onboard.canopen_master import CanopenMaster, MasterConfig
from onboard.ekf import EkfParams, PlanarEkf
from onboard.estimator_comparison import EstimatorComparison
from onboard.factsheet import build_factsheet
from onboard.fleet_link import FleetLink
from onboard.kinematics import MecanumKinematics
from onboard.load_handler import LoadHandler
from onboard.marker_check import MarkerCheck
from onboard.motion import TwistProfile
from onboard.nav_node import NavigationConfig, NavNode
from onboard.order_executor import OrderExecutor, within_deviation
from onboard.pid import PidGains, WheelPidBank
from onboard.protective_field import FieldLatch, FieldState, FieldVerdict, ProtectiveField
from onboard.route_follower import FollowerParams, RouteFollower, Waypoint
from onboard.sensor_frames import SensorFrames
from onboard.static_map import StaticMap
from onboard.supervisor import Health, Mode, Reaction, Supervisor
from onboard.timing import GroupTimer, PhaseTimer, rate_group_information
from onboard.watchdogs import localization_score

ONBOARD_GROUPS = tuple(g for g in rates.RATE_GROUPS if g.owner == "onboard")
VISUALIZATION_PHASE_US = rates.VISUALIZATION_PERIOD_MS * 500  # visualization between two periodic states
ESTIMATOR_INFO_TYPE = "estimatorHealth"  # state.information: the EKF's gate and slip counters
DRIVING_SPEED_M_S = 0.02  # above this the state reports driving
WARNING_SPEED_TOLERANCE_M_S = 0.02
GRAVITY_M_S2 = 9.81
_WHEEL_LOOP_DT_S = rates.RATES["wheel_loop"].period_us / 1e6
ROLLING_FF_RAMP_RAD_S = 0.05  # the feed-forward of rolling resistance grows to full over this wheel speed
SCAN_CHANGES_ABOVE_M_S = 0.05  # a healthy scanner's scans change above this speed (watchdogs)
# Wheel velocity loop, torque in Nm per rad/s of error. The plant's wheel sees ~0.22 kg m^2 (its own
# inertia plus a quarter of the chassis through the rollers), so kp = 6 closes the loop near 27 rad/s,
# well inside the 200 Hz SYNC rate with its one cycle of delay; feed-forward covers viscous friction.
FLEET_LINK_PHASES = ("receive", "orders_and_actions", "state_due", "state_build", "state_send", "visualization")
WHEEL_PID_GAINS = PidGains(kp=6.0, ki=60.0, kd=0.0, feedforward_gain=0.05, output_limit=20.0)


@dataclass(frozen=True)
class OnboardConfig:
    manufacturer: str
    serial_number: str
    map_id: str
    start_x_m: float
    start_y_m: float
    start_yaw_rad: float
    start_node_id: str
    wheel_pid: PidGains = field(default_factory=lambda: WHEEL_PID_GAINS)
    wheel_inertia_ff_kg_m2: float = 0.22  # feed-forward of the planned wheel acceleration
    ekf: EkfParams = field(default_factory=EkfParams)
    follower: FollowerParams = field(default_factory=FollowerParams)
    master: MasterConfig = field(default_factory=MasterConfig)
    # A lift table on the bus: pick and drop finish from its LIFT_STATUS. Without one they finish
    # after their duration parameter (order_executor).
    has_lift: bool = True
    # The site's floor codes (from its layout file, as commissioned): reads are checked against them.
    floor_markers: tuple[FloorMarker, ...] = ()
    # Run shadow estimators (odometry only, EKF without floor codes) for a benchmark to compare.
    compare_estimators: bool = False
    # The site's fixed structure (commissioning data): lets the warning field tell a person from a shelf.
    layout: Layout | None = None
    # Between route nodes: the route follower (default) or the learned planner with its budget (nav_node.py).
    navigation: NavigationConfig = field(default_factory=NavigationConfig)


@dataclass
class NavigationStats:
    nodes_traversed: int = 0
    nodes_passed_outside_deviation: int = 0
    orders_accepted: int = 0
    orders_rejected: int = 0
    max_cross_track_m: float = 0.0


class OnboardComputer:
    def __init__(self, spec: VehicleSpec, config: OnboardConfig, bus: can.BusABC, transport: Transport,
                 clock: Clock) -> None:
        self.spec = spec
        self.config = config
        self.clock = clock
        self.can = CanInterface(bus)
        self.master = CanopenMaster(self.can.send, config=config.master)
        self.sensors = SensorFrames(scan_period_ms=spec.scanner.period_ms)
        self.can.route_to(self.master, self.sensors)
        self.lift = LoadHandler(self.can.send) if config.has_lift else None
        if self.lift is not None:
            self.can.add_route(self.lift.handle)
        self.kinematics = MecanumKinematics.from_spec(spec.wheels)
        self.wheel_pid = WheelPidBank(config.wheel_pid)
        self.ekf = PlanarEkf(config.ekf, config.start_x_m, config.start_y_m, config.start_yaw_rad)
        self.profile = TwistProfile(spec.limits, rates.RATES["motion"].period_us / 1e6)
        self.follower = RouteFollower(spec.limits, config.follower)
        # Loaded here so that a missing, corrupt or mis-shaped weights file stops the start, not a cycle.
        self.nav_node = NavNode(config.navigation, spec) if config.navigation.mode == "policy" else None
        self.battery_swap = BatterySwapMonitor(self.sensors.bms)
        self.executor = OrderExecutor(config.map_id, config.start_node_id, load_device=self.lift,
                                      swap_device=self.battery_swap)
        self.supervisor = Supervisor()
        camera = spec.marker_reader
        static_map = None if config.layout is None else StaticMap.from_layout(config.layout)
        self.field = ProtectiveField(spec.safety, spec.chassis, spec.scanner, spec.limits.max_speed_m_s, static_map)
        if self.nav_node is not None:
            self.nav_node.use_site_map(static_map)  # the hybrid's predictive guard tells shelves from movers by it
        self._braking_to_cap = False
        self.field_latch = FieldLatch(round(spec.safety.restart_delay_s * 1e6))
        # The yaw deceleration that loads the wheels as much as the translational stop does.
        self._stop_yaw_decel_rad_s2 = spec.safety.stop_decel_m_s2 / spec.wheels.k_m
        self.comparison = (EstimatorComparison(config.ekf, config.start_x_m, config.start_y_m, config.start_yaw_rad)
                           if config.compare_estimators else None)
        self.markers = MarkerCheck(config.floor_markers, (camera.mount_x_m, camera.mount_y_m))
        self._marker_errors: list[Error] = []
        self.link = FleetLink(transport, clock, config.manufacturer, config.serial_number)
        self.timers = {g.name: GroupTimer(g) for g in ONBOARD_GROUPS}
        # The fleet link's runs by phase: its real-time maxima (6-23 ms) were not explained by its total.
        self.fleet_link_phases = PhaseTimer(FLEET_LINK_PHASES)
        self._tasks: dict[str, Callable[[int], None]] = {
            "wheel_loop": self.wheel_loop, "estimation": self.estimation, "navigation": self.navigation,
            "motion": self.motion, "fleet_link": self.fleet_link,
        }
        self.nav = NavigationStats()
        self.accepted_routes: list[list[tuple[float, float]]] = []
        # The orderId and node sequenceIds of accepted_routes[-1]: an update is stitched onto it exactly.
        self._route_order_id: str | None = None
        self._route_sequence_ids: list[int] = []
        self._last_estimation_us: int | None = None  # when `estimation` last ran: its predict's dt
        self._wheel_setpoints = np.zeros(4)
        self._wheel_accel_setpoints = np.zeros(4)
        self._odometry: tuple[float, float, float] | None = None
        self._last_imu_count = 0
        self._accel: tuple[float, float] | None = None  # the newest accelerometer sample, body frame
        self._last_tpdo_counts: tuple[int, ...] = ()
        self._online = False
        self._last_state_us: int | None = None
        self._visualization_slot: int | None = None  # the visualization grid's slot last published
        self._published_events = -1
        self._published_mode: Mode | None = None
        self._published_errors = 0
        self._route_key: tuple[str, int] | tuple[()] = ()
        self._route_nodes: list[Node] = []
        self._instant_states: dict[str, ActionState] = {}
        self._link_errors: list[Error] = []
        self._state_requested = False
        self._distance_since_node_m = 0.0
        # VDA 5050 pause (§6.8.1 startPause / stopPause): no driving, actions go on, the order is kept.
        self._paused = False
        self._pause_action: ActionState | None = None  # RUNNING until the vehicle stands

    # -- rate groups -----------------------------------------------------------------------------------
    def run(self, group: str, now_us: int) -> None:
        self.timers[group].run(self._tasks[group], now_us)

    def wheel_loop(self, now_us: int) -> None:
        """On SYNC: PDOs in, supervisor, per-wheel PID, torques out, SYNC."""
        # Plain floats on this path, not 4-element arrays: numpy's per-call overhead was most of the
        # loop's arithmetic (onboard cost, issue 4). Each element is computed as the array code did.
        master = self.master
        self.can.poll(now_us)
        master.step(now_us)
        measured = master.wheel_speed_list_rad_s()
        counts = tuple([d.tpdo1_count for d in master.drives.values()])
        if counts != self._last_tpdo_counts and 0 not in counts:  # counts never go below 0: every drive heard
            self._odometry = self.kinematics.forward_speeds(*measured)
            self._last_tpdo_counts = counts
        self.supervisor.update(now_us, self._health(now_us), self.executor.active)
        self._apply_reaction(now_us)
        # In FAULT too: a controlled stop brakes the wheels along the motion layer's setpoints until the
        # quick stop takes over at standstill.
        if master.operational and not master.quick_stop_requested:
            setpoints = self._wheel_setpoints.tolist()
            inertia = self.config.wheel_inertia_ff_kg_m2
            rolling = self._rolling_feedforward_nm(now_us, setpoints)
            feedforward = [inertia * a + r for a, r in zip(self._wheel_accel_setpoints.tolist(), rolling, strict=True)]
            torques = self.wheel_pid.update_floats(setpoints, measured, _WHEEL_LOOP_DT_S, feedforward)
        else:
            self.wheel_pid.reset()
            torques = [0.0, 0.0, 0.0, 0.0]
        master.send_cycle(torques)

    def _apply_reaction(self, now_us: int) -> None:
        """The supervisor's reaction on the drives: a resume that cleared a drive fault enables them again;
        QUICK_STOP stops them at once through CiA 402, FAULT once the motion layer has brought the
        vehicle to a standstill (the brakes then hold it)."""
        if self.supervisor.take_drive_reset():
            self.master.recover(now_us)  # refused: the fault stays, and the supervisor latches it again
        reaction = self.supervisor.reaction
        standing = self.profile.current == (0.0, 0.0, 0.0)
        wanted = reaction is Reaction.QUICK_STOP or (reaction is Reaction.FAULT and standing)
        self.master.request_quick_stop(wanted, now_us)

    @property
    def wheel_setpoints_rad_s(self) -> tuple[float, float, float, float]:
        """The wheel speeds the motion layer asks for now (FL, FR, RL, RR), for observers."""
        w = self._wheel_setpoints
        return float(w[0]), float(w[1]), float(w[2]), float(w[3])

    def _rolling_feedforward_nm(self, now_us: int, setpoints_rad_s: list[float]) -> list[float]:
        """The rolling resistance each wheel must overcome, c_rr N r in the sense of its setpoint, for the
        nominal chassis plus what the lift's load cell weighs: the integrator need not build it at
        every start (it lagged by 0.2 rad/s at the 99th percentile without this)."""
        payload_kg = 0.0 if self.lift is None else (self.lift.load_kg(now_us) or 0.0)
        w = self.spec.wheels
        torque_nm = w.rolling_resistance_coefficient * (self.spec.chassis.mass_kg + payload_kg) * GRAVITY_M_S2 / 4.0 \
            * w.radius_m
        # A ramp through zero, as the resistance itself: a wheel held at rest is not pushed. (min/max as
        # np.clip: a NaN setpoint stays NaN.)
        return [torque_nm * min(max(sp / ROLLING_FF_RAMP_RAD_S, -1.0), 1.0) for sp in setpoints_rad_s]

    def estimation(self, now_us: int) -> None:
        """EKF: predict on the accelerometer, then fuse the newest wheel odometry (slip-checked), gyro
        sample and floor-code fix."""
        # Predict over the time since the last estimation, not the nominal period: in real time the
        # periods vary and a late release is skipped (hil/realtime.py), and the accelerometer integral
        # of the slip test must span the odometry's time. In lockstep it is the period (the same bits).
        last_us, self._last_estimation_us = self._last_estimation_us, now_us
        dt_s = (now_us - last_us) / 1e6 if last_us is not None and now_us > last_us \
            else rates.RATES["estimation"].period_us / 1e6
        imu = self.sensors.imu
        gyro: float | None = None
        if imu.received != self._last_imu_count:
            self._last_imu_count = imu.received
            gyro = float(imu.values["yaw_rate"])
            status = int(imu.values.get("status", 0))
            # A saturated axis reads the range, not the motion: predict without it rather than on it.
            self._accel = None if status & layout.IMU_STATUS_ACCEL_SATURATED else \
                (float(imu.values["accel_x"]), float(imu.values["accel_y"]))
            if status & layout.IMU_STATUS_GYRO_SATURATED:
                gyro = None
        if not imu.fresh(now_us):
            self._accel = None
        self.ekf.predict(dt_s, self._accel)
        odometry = self._odometry
        self._odometry = None
        self.ekf.update_odometry_and_gyro(odometry, gyro)
        if self.comparison is not None:
            self.comparison.step(dt_s, odometry, gyro, self._accel)
        reading = self.sensors.latest_marker
        if reading is not None and not self.markers.already_checked(reading):  # the pose only for a new read
            checked = self.markers.check(reading, self.ekf.x_m, self.ekf.y_m, self.ekf.yaw_rad)
            if checked is not None and checked.marker is not None and checked.implied_x_m is not None \
                    and checked.implied_y_m is not None:
                # The code's orientation on the floor minus its angle in the image is the heading.
                self.ekf.update_marker_fix(checked.implied_x_m, checked.implied_y_m,
                                           checked.marker.yaw_rad - reading.angle_rad)
        self._marker_errors = self.markers.errors(now_us)

    def navigation(self, now_us: int) -> None:
        """Order execution and the route follower: the twist the motion layer should reach."""
        ex = self.executor
        if self.supervisor.mode in (Mode.IDLE, Mode.AUTO):
            ex.step(now_us)  # load handling stops with the vehicle in ESTOP and FAULT
        x, y, yaw = self.ekf.x_m, self.ekf.y_m, self.ekf.yaw_rad
        vx, vy, _ = self.ekf.velocity_body
        speed = math.hypot(vx, vy)
        target = (0.0, 0.0, 0.0)
        policy_drove = False
        if self._pause_action is not None and speed < DRIVING_SPEED_M_S:
            self._pause_action.action_status = ActionStatus.FINISHED  # standing: the pause is in effect
            self._pause_action = None
            ex.events += 1
        if self.supervisor.may_drive and not self._paused:
            self._traverse_reached_nodes(x, y, yaw, speed, now_us)
            # A travelling lift keeps the vehicle standing even without a blocking action (a cancelled pick).
            if not ex.blocking and not (self.lift is not None and self.lift.moving()):
                route = ex.route_to_next_stop()
                # One path per leg: traversing the nodes of the leg shortens the route from the front
                # and must not re-plan it (that would cut every corner from where the node was seen).
                # A new stop (a new leg, or a base extended by an order update) plans anew from here.
                key = (route[-1].node_id, route[-1].sequence_id) if route else ()
                if key != self._route_key:
                    self._route_key = key
                    self._route_nodes = route
                    if route:
                        self.follower.set_path([Waypoint(x, y, None)] + [_waypoint(n) for n in route])
                    else:
                        self.follower.clear()
                if route:
                    edge = ex.edge_to(route[0])
                    limit = edge.max_speed if edge is not None else None
                    target = self.follower.command(x, y, yaw, limit)
                    self.nav.max_cross_track_m = max(self.nav.max_cross_track_m, abs(self.follower.cross_track_error_m))
                    if self.nav_node is not None:
                        # The learned planner's twist in place of the follower's; the follower runs on, as its
                        # fallback and to tell when a node is passed. Supervisor and fields act in motion().
                        scanner = self.sensors.scanner
                        scan = scanner.latest_scan if scanner.fresh(now_us) else None
                        goal, stop = _waypoint(route[0]), _waypoint(route[-1])
                        target = self.nav_node.command(now_us, None if scan is None else scan.ranges_m, (x, y, yaw),
                                                       self.ekf.velocity_body, (goal.x_m, goal.y_m),
                                                       (stop.x_m, stop.y_m), target, limit)
                        policy_drove = True
        else:
            self._route_key = ()
            self.follower.clear()
        if self.nav_node is not None and not policy_drove:
            self.nav_node.reset()
        self.profile.set_target(*target)

    def _traverse_reached_nodes(self, x: float, y: float, yaw: float, speed: float, now_us: int) -> None:
        """Nodes count as traversed within their deviation range (§6.10.2); the stop node also needs the
        vehicle at rest. A node driven through counts where the vehicle passes it, not where it enters the
        range: at the range's edge the estimate's error alone would put the true pose outside it about
        half the time. Passing is the closest approach: the follower's path turns onto the next lane (on
        the bisector of a rounded corner), or the vehicle no longer moves toward the node (it stands, or
        a path planned anew after a stop begins beyond it). A node the follower has left behind outside
        its range is traversed too, and counted, so a corner cut wider than the range cannot stall the
        order."""
        ex = self.executor
        vx, vy, _ = self.ekf.velocity_body
        c, s = math.cos(yaw), math.sin(yaw)
        vx_world, vy_world = c * vx - s * vy, s * vx + c * vy
        while (node := ex.next_node()) is not None:
            is_stop = bool(self._route_nodes) and node is self._route_nodes[-1]
            on_leg = not is_stop and node in self._route_nodes
            # Waypoint 0 of the leg's path is where the vehicle stood when it was planned.
            passed = on_leg and self.follower.passed_waypoint(self._route_nodes.index(node) + 1)
            within = within_deviation(node, x, y, yaw)
            p = node.node_position
            approaching = p is not None and speed >= 0.05 and (p.x - x) * vx_world + (p.y - y) * vy_world > 0.0
            reached = within and (speed < 0.05 if is_stop else passed or not approaching)
            if passed and not within:
                self.nav.nodes_passed_outside_deviation += 1
            if not (reached or passed):
                return
            ex.traverse(node, now_us)
            self.nav.nodes_traversed += 1
            self._distance_since_node_m = 0.0

    def motion(self, now_us: int) -> None:
        """Safety fields and the supervisor's reaction -> ruckig jerk-limited twist (or a stop at the stop
        deceleration) -> saturated inverse kinematics -> wheel speed setpoints."""
        sup = self.supervisor
        if sup.may_drive:
            # The fields are watched during a STOP too, so that their restart delay runs while it waits.
            if self._protective_stop(now_us) or sup.reaction >= Reaction.STOP:
                twist = self.profile.brake(self.spec.safety.stop_decel_m_s2, self._stop_yaw_decel_rad_s2)
            else:
                twist = self.profile.step()
        elif sup.reaction is Reaction.FAULT and not sup.estop_pressed:
            # A controlled stop; at standstill the drives' quick stop holds the vehicle (_apply_reaction).
            twist = self.profile.brake(self.spec.safety.stop_decel_m_s2, self._stop_yaw_decel_rad_s2)
        else:
            self.profile.stop_immediately()
            twist = (0.0, 0.0, 0.0)
        vx, vy, wz = self.kinematics.saturate(*twist, self.spec.drive.max_speed_rad_s * 0.9)
        self._wheel_setpoints = self.kinematics.inverse(vx, vy, wz)
        self._wheel_accel_setpoints = self.kinematics.inverse(*self.profile.accel)
        dt_s = rates.RATES["motion"].period_us / 1e6
        self._distance_since_node_m += math.hypot(vx, vy) * dt_s

    def _protective_stop(self, now_us: int) -> bool:
        """Apply the scanner's fields to the motion below anything the navigation asks: the warning
        field (and a SLOW watchdog) caps the speed, the protective field stops the vehicle until it has
        stayed clear. A scanner that cannot vouch for its field (silent, covered, stuck) counts as a
        violated protective field, as a safety scanner switches its outputs off: the restart delay runs
        from when it vouches again."""
        scanner = self.sensors.scanner
        scan = scanner.latest_scan
        if scan is None or not scan.usable or not scanner.fresh(now_us) or self.supervisor.field_blind:
            self.field_latch.update(FieldVerdict(FieldState.PROTECTIVE, 0.0, None), now_us)
            return True
        pose = (self.ekf.x_m, self.ekf.y_m, self.ekf.yaw_rad)
        verdict = self.field.evaluate(scan.ranges_m, self.profile.current, self.profile.target, pose)
        self.field_latch.update(verdict, now_us)
        cap = verdict.speed_limit_m_s if verdict.state is FieldState.WARNING else math.inf
        cap = min(cap, self.supervisor.speed_cap_m_s)
        self.profile.set_speed_cap(cap)
        # Down to the warning speed at the stop deceleration: the comfort ramp would take a metre.
        vx, vy, _ = self.profile.current
        self._braking_to_cap = math.hypot(vx, vy) > cap + WARNING_SPEED_TOLERANCE_M_S
        return self.field_latch.stopping or self._braking_to_cap

    def fleet_link(self, now_us: int) -> None:
        """VDA 5050 in (orders, instant actions) and out (state on events and at least every second)."""
        phases = self.fleet_link_phases
        phases.begin()
        if not self._online:
            self.link.go_online(build_factsheet(self.spec, self.link.header(Topic.FACTSHEET)))
            self._online = True
        inbound = self.link.receive()
        phases.mark("receive")
        x, y, yaw = self.ekf.x_m, self.ekf.y_m, self.ekf.yaw_rad
        if inbound.orders or inbound.instant_actions:
            self._link_errors = []  # a one-off warning holds until the master control sends again
        for topic, reasons in inbound.rejected:
            if topic is Topic.ORDER:
                self.executor.reject_malformed(reasons)
                self.nav.orders_rejected += 1
            else:
                self._link_errors = [Error("validationError", ErrorLevel.WARNING, "; ".join(reasons)[:500],
                                           error_references=[ErrorReference("topic", str(topic))])]
        for order in inbound.orders:
            if self.executor.receive_order(order, x, y, yaw, now_us):
                self.nav.orders_accepted += 1
                self._record_route(order)
            else:
                self.nav.orders_rejected += 1
        for message in inbound.instant_actions:
            self._instant_actions(message, now_us)
        phases.mark("orders_and_actions")
        self._publish(now_us)
        phases.end(now_us)

    def _record_route(self, order: Order) -> None:
        """Keep `accepted_routes` as the routes driven: a new orderId starts a route; an update of the current
        order (same orderId, stitched on its first node, the decision point) replaces the last route from
        that node's sequenceId on, so every node of the order is in it once, in order. The route is a new
        list, so an observer holding the previous one keeps what it saw."""
        points = [(n.node_position.x, n.node_position.y) for n in order.nodes if n.node_position is not None]
        ids = [n.sequence_id for n in order.nodes if n.node_position is not None]
        if order.order_id != self._route_order_id or not self.accepted_routes:
            self.accepted_routes.append(points)
            self._route_order_id = order.order_id
            self._route_sequence_ids = ids
            return
        first = order.nodes[0].sequence_id
        keep = sum(1 for s in self._route_sequence_ids if s < first)  # sequenceIds rise along an order
        self.accepted_routes[-1] = self.accepted_routes[-1][:keep] + points
        self._route_sequence_ids = self._route_sequence_ids[:keep] + ids

    # -- instant actions ------------------------------------------------------------------------------
    def _instant_actions(self, message: InstantActions, now_us: int) -> None:
        for action in message.actions:
            state = ActionState(action.action_id, ActionStatus.FINISHED, action.action_type)
            params = {p.key: p.value for p in action.action_parameters}
            if action.action_type == actions.CANCEL_ORDER:
                warning = self.executor.cancel(action.action_id, now_us)
                self.follower.clear()
                self._route_key = ()
                if warning is not None:
                    state.action_status = ActionStatus.FAILED
                    self._link_errors = [warning]
            elif action.action_type == actions.INIT_POSITION:
                try:
                    px, py, ptheta = float(params["x"]), float(params["y"]), float(params["theta"])
                    self.ekf.reset(px, py, ptheta)
                    self.executor.reset_position(str(params.get("lastNodeId", "")))
                    self.supervisor.position_reset()
                except (KeyError, TypeError, ValueError):
                    state.action_status = ActionStatus.FAILED
                    state.result_description = "initPosition needs numeric x, y and theta"
            elif action.action_type == actions.START_PAUSE:
                # RUNNING until the vehicle stands (the motion layer brings it to rest at its own limits).
                self._paused = True
                state.action_status = ActionStatus.RUNNING
                self._pause_action = state
            elif action.action_type == actions.STOP_PAUSE:
                if self._pause_action is not None:  # the pause ends before it took effect
                    self._pause_action.action_status = ActionStatus.FINISHED
                    self._pause_action = None
                if not self._paused:
                    state.result_description = "the vehicle was not paused"
                self._paused = False
            elif action.action_type == actions.RESUME:
                refused = self.supervisor.request_resume()
                if refused is not None:
                    state.action_status = ActionStatus.FAILED
                    state.result_description = f"cannot resume: {refused}"
            elif action.action_type == actions.STATE_REQUEST:
                self._state_requested = True
            elif action.action_type == actions.FACTSHEET_REQUEST:
                self.link.send(build_factsheet(self.spec, self.link.header(Topic.FACTSHEET)))
            else:
                state.action_status = ActionStatus.FAILED
                state.result_description = f"instant action {action.action_type!r} is not supported"
            self._instant_states[action.action_id] = state
            self.executor.events += 1

    # -- state ------------------------------------------------------------------------------------
    def errors(self) -> list[Error]:
        return [*self.executor.order_errors, *self._link_errors, *self.supervisor.errors(),
                *self._marker_errors]

    def _publish(self, now_us: int) -> None:
        phases = self.fleet_link_phases  # its marks continue fleet_link's
        errors = self.errors()
        due = (
            self._last_state_us is None
            or now_us - self._last_state_us >= rates.STATE_MAX_INTERVAL_MS * 1000
            or self.executor.events != self._published_events
            or self.supervisor.mode is not self._published_mode
            or len(errors) != self._published_errors
            or self._state_requested
        )
        phases.mark("state_due")
        if due:
            state = self.build_state(errors)
            phases.mark("state_build")
            self.link.send(state)
            phases.mark("state_send")
            self._last_state_us = now_us
            self._published_events = self.executor.events
            self._published_mode = self.supervisor.mode
            self._published_errors = len(errors)
            self._state_requested = False
        # On its own grid, half a period after the state's: the two 1 Hz messages in one cycle made the
        # onboard's most expensive cycles (issue 4).
        slot = (now_us - VISUALIZATION_PHASE_US) // (rates.VISUALIZATION_PERIOD_MS * 1000)
        if slot >= 0 and slot != self._visualization_slot:
            self.link.send(Visualization(*self.link.header(Topic.VISUALIZATION), agv_position=self._position(),
                                         velocity=self._velocity()))
            self._visualization_slot = slot
            phases.mark("visualization")

    def _position(self) -> AgvPosition:
        std = self.ekf.position_std_m
        return AgvPosition(self.ekf.x_m, self.ekf.y_m, self.ekf.yaw_rad, self.config.map_id,
                           self.supervisor.position_initialized, localization_score=localization_score(std),
                           deviation_range=3.0 * std)

    def _velocity(self) -> Velocity:
        vx, vy, wz = self.ekf.velocity_body
        return Velocity(vx, vy, wz)

    def build_state(self, errors: list[Error] | None = None) -> State:
        ex = self.executor
        vx, vy, _ = self.ekf.velocity_body
        bms = self.sensors.bms.values
        battery = BatteryState(float(bms.get("state_of_charge", 0.0)), False,
                               battery_voltage=float(bms["voltage"]) if "voltage" in bms else None)
        mode = OperatingMode.SERVICE if self.supervisor.mode is Mode.BOOT else OperatingMode.AUTOMATIC
        return State(
            *self.link.header(Topic.STATE),
            order_id=ex.order_id, order_update_id=ex.order_update_id,
            last_node_id=ex.last_node_id, last_node_sequence_id=ex.last_node_sequence_id,
            node_states=ex.node_states(), edge_states=ex.edge_states(),
            driving=math.hypot(vx, vy) > DRIVING_SPEED_M_S,
            action_states=[*ex.action_states.values(), *self._instant_states.values()],
            battery_state=battery, operating_mode=mode,
            errors=self.errors() if errors is None else errors,
            safety_state=SafetyState(self.supervisor.e_stop_field(), self.field_latch.stopping),
            agv_position=self._position(), velocity=self._velocity(), loads=self._loads(), paused=self._paused,
            distance_since_last_node=round(self._distance_since_node_m, 3),
            # The rate groups' timing and the estimator's counters, in the first state of every 10 s
            # (decision 33).
            information=self._information(),
        )

    def _information(self) -> list[Information] | None:
        timing = rate_group_information(self.timers.values(), self.clock.now_us(), self._last_state_us)
        if timing is None:
            return None
        navigation = [] if self.nav_node is None else [self.nav_node.information()]
        return [*timing, self._estimator_information(), *navigation]

    def _estimator_information(self) -> Information:
        """The EKF's gate and slip counters (issue 4: rejected measurements in telemetry)."""
        e = self.ekf
        refs = {
            "positionStdM": round(e.position_std_m, 4), "rejectedOdometry": e.rejected_odometry,
            "rejectedGyro": e.rejected_gyro, "fusedMarkerFixes": e.fused_marker,
            "rejectedMarkerFixes": e.rejected_marker, "markerRecoveries": e.marker_recoveries,
            "slipping": e.slipping, "slipEvents": e.slip_events, "slipTimeS": round(e.slip_time_s, 2),
            "slipResets": e.slip_resets, "restResets": e.rest_resets,
        }
        description = (f"EKF: position std {refs['positionStdM']} m; gated out: odometry {e.rejected_odometry}, "
                       f"gyro {e.rejected_gyro}, floor codes {e.rejected_marker} ({e.fused_marker} fused); "
                       f"wheel slip {e.slip_events} times, {refs['slipTimeS']} s")
        return Information(ESTIMATOR_INFO_TYPE, InfoLevel.INFO, description,
                           [ErrorReference(key, str(value)) for key, value in refs.items()])

    def _loads(self) -> list[Load]:
        """What the lift's load cell says the vehicle carries (VDA 5050: an empty list is unloaded)."""
        load_kg = self.lift.load_kg(self.clock.now_us()) if self.lift is not None else None
        return [] if load_kg is None else [Load(weight=load_kg)]

    # -- health -----------------------------------------------------------------------------------
    def _health(self, now_us: int) -> Health:
        estop = self.sensors.estop
        scanner = self.sensors.scanner
        scan = scanner.latest_scan
        vx, vy, _ = self.ekf.velocity_body
        ekf, ex = self.ekf, self.executor
        # The base is done and the horizon waits for its release: the vehicle stands at the decision point.
        awaiting = (ex.order_id, ex.order_update_id) if ex.nodes and ex.next_node() is None else None
        faults = self.master.stats.faults
        return Health(
            drives_operational=self.master.operational,
            drive_faults=tuple([(f.kind, f.node_id, f.description) for f in faults]) if faults else (),
            imu_fresh=self.sensors.imu.fresh(now_us),
            estop_fresh=estop.fresh(now_us),
            estop_pressed=bool(estop.values.get("pressed", 0)),
            scanner_fresh=scanner.fresh(now_us),
            scanner_usable=scan is None or scan.usable,
            scanner_repeats=scanner.frozen_in_a_row,
            moving=math.hypot(vx, vy) > SCAN_CHANGES_ABOVE_M_S,
            lift_fresh=self.lift is None or self.lift.fresh(now_us),
            drives_recoverable=self.master.recovery_refusal(now_us) is None,
            navigation_cycles=self.timers["navigation"].count,
            motion_cycles=self.timers["motion"].count,
            estimation_cycles=self.timers["estimation"].count,
            rejected_innovations=ekf.rejected_odometry + ekf.rejected_gyro,
            position_std_m=ekf.position_std_m,
            position_fixes=ekf.fused_marker,
            awaiting_update=awaiting,
        )

    def timing_summary(self) -> dict[str, Any]:
        return {name: t.summary() for name, t in self.timers.items()}

    def close(self) -> None:
        if self._online:
            self.link.go_offline()
            self._online = False
        if self.nav_node is not None:
            self.nav_node.close()  # its decision process, if any


def _waypoint(node: Node) -> Waypoint:
    p = node.node_position
    assert p is not None  # the executor refuses orders whose nodes have no position
    return Waypoint(p.x, p.y, p.theta)
