"""FleetLink over real Zenoh: a vehicle session and a master-control session on loopback (peer mode,
multicast scouting off, tcp/127.0.0.1 endpoints), the link on the project's ZenohTransport."""

from __future__ import annotations

import datetime as dt
import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest
import zenoh

from interfaces.transport import SIM_EPOCH_UTC, LivelinessEvent, Received
from interfaces.vda5050 import (
    PROTOCOL_VERSION,
    Action,
    ActionParameter,
    AgvPosition,
    BatteryState,
    BlockingType,
    Connection,
    ConnectionState,
    Edge,
    EStop,
    Factsheet,
    InstantActions,
    Node,
    NodePosition,
    OperatingMode,
    Order,
    SafetyState,
    State,
    Topic,
    Velocity,
    Visualization,
    decode,
    encode,
    topic_key,
    validate,
)
from interfaces.vehicle import load_vehicle
from interfaces.zenoh_transport import ZenohTransport, free_loopback_endpoint, open_session
from onboard.factsheet import build_factsheet
from onboard.fleet_link import FleetLink

MANUFACTURER = "agv-stack"
SERIAL = "mx1-007"
WAIT_S = 5.0  # Zenoh declarations propagate asynchronously
VEHICLE_TOPICS = (Topic.STATE, Topic.CONNECTION, Topic.FACTSHEET, Topic.VISUALIZATION)


class StepClock:
    """A clock the test sets by hand."""

    def __init__(self) -> None:
        self.t_us = 0

    def now_us(self) -> int:
        return self.t_us

    def utc(self) -> dt.datetime:
        return SIM_EPOCH_UTC + dt.timedelta(microseconds=self.t_us)


def wait_for(condition: Callable[[], bool], what: str, timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.005)


def wait_for_subscriber(session: zenoh.Session, key: str) -> None:
    """Until a publisher on `session` for `key` sees a matching subscriber somewhere."""
    probe = session.declare_publisher(key)
    try:
        def matching() -> bool:
            status: object = probe.matching_status
            return bool(getattr(status, "matching", status))
        wait_for(matching, f"a subscriber of {key}")
    finally:
        probe.undeclare()  # type: ignore[no-untyped-call]


def key(topic: Topic, serial: str = SERIAL) -> str:
    return topic_key(MANUFACTURER, serial, topic)


@dataclass
class MasterControl:
    """The fleet side of the test: records what the vehicle publishes, publishes orders to it."""

    session: zenoh.Session
    transport: ZenohTransport
    inboxes: list[Any]
    liveliness: Any
    received: list[Received] = field(default_factory=list)
    tokens: list[LivelinessEvent] = field(default_factory=list)

    def collect(self) -> None:
        for inbox in self.inboxes:
            self.received += inbox.drain()
        self.tokens += self.liveliness.drain()

    def tokens_seen(self, n: int) -> bool:
        self.collect()
        return len(self.tokens) >= n

    def on(self, topic: Topic) -> list[dict[str, Any]]:
        return [json.loads(r.payload) for r in self.received if r.key == key(topic)]

    def wait_messages(self, topic: Topic, n: int) -> list[dict[str, Any]]:
        def enough() -> bool:
            self.collect()
            return len(self.on(topic)) >= n
        wait_for(enough, f"{n} message(s) on {topic}")
        return self.on(topic)


@dataclass
class Rig:
    link: FleetLink
    clock: StepClock
    fleet: MasterControl
    vehicle_session: zenoh.Session


@pytest.fixture
def rig() -> Iterator[Rig]:
    vehicle_endpoint = free_loopback_endpoint()
    vehicle_session = open_session(listen=[vehicle_endpoint])
    sessions = [vehicle_session]
    try:
        fleet_session = open_session(listen=[free_loopback_endpoint()], connect=[vehicle_endpoint])
        sessions.append(fleet_session)
        fleet_transport = ZenohTransport(fleet_session)
        # One subscription per vehicle topic: a wildcard would also match the order topics on this very
        # session and make the route probes below succeed before the vehicle's subscribers are known.
        fleet = MasterControl(fleet_session, fleet_transport,
                              [fleet_transport.subscribe(key(t)) for t in VEHICLE_TOPICS],
                              fleet_transport.watch_liveliness(key(Topic.CONNECTION)))
        clock = StepClock()
        link = FleetLink(ZenohTransport(vehicle_session), clock, MANUFACTURER, SERIAL)
        for topic in VEHICLE_TOPICS:
            wait_for_subscriber(vehicle_session, key(topic))
        for topic in (Topic.ORDER, Topic.INSTANT_ACTIONS):
            wait_for_subscriber(fleet_session, key(topic))
        yield Rig(link, clock, fleet, vehicle_session)
    finally:
        for session in reversed(sessions):
            session.close()  # type: ignore[no-untyped-call]


def factsheet(link: FleetLink) -> Factsheet:
    return build_factsheet(load_vehicle(), link.header(Topic.FACTSHEET))


def state(link: FleetLink) -> State:
    return State(*link.header(Topic.STATE), order_id="", order_update_id=0, last_node_id="A",
                 last_node_sequence_id=0, node_states=[], edge_states=[], driving=False, action_states=[],
                 battery_state=BatteryState(90.0, False, battery_voltage=52.1),
                 operating_mode=OperatingMode.AUTOMATIC, errors=[], safety_state=SafetyState(EStop.NONE, False),
                 agv_position=AgvPosition(1.0, 2.0, 0.5, "m", True), velocity=Velocity(0.0, 0.0, 0.0))


def an_order(serial: str = SERIAL) -> Order:
    nodes = [Node("A", 0, True, [], node_position=NodePosition(0.0, 0.0, "m")),
             Node("B", 2, True, [Action("pick", "pick-1", BlockingType.HARD)],
                  node_position=NodePosition(1.0, 0.0, "m"))]
    edges = [Edge("AB", 1, True, "A", "B", [], max_speed=0.5)]
    return Order(5, "2026-01-01T00:00:03.000Z", PROTOCOL_VERSION, MANUFACTURER, serial, order_id="o-1",
                 order_update_id=0, nodes=nodes, edges=edges)


def test_go_online_declares_the_token_and_publishes_connection_and_factsheet(rig: Rig) -> None:
    rig.clock.t_us = 1_250_000
    rig.link.go_online(factsheet(rig.link))
    connection = rig.fleet.wait_messages(Topic.CONNECTION, 1)
    facts = rig.fleet.wait_messages(Topic.FACTSHEET, 1)
    wait_for(lambda: rig.fleet.tokens_seen(1), "the liveliness token")
    assert rig.fleet.tokens == [LivelinessEvent(key(Topic.CONNECTION), True)]
    assert validate(Topic.CONNECTION, connection[0]) == []
    assert validate(Topic.FACTSHEET, facts[0]) == []
    assert (connection[0]["connectionState"], connection[0]["headerId"], facts[0]["headerId"]) == ("ONLINE", 0, 0)
    assert connection[0]["timestamp"] == "2026-01-01T00:00:01.250Z"
    for message in (connection[0], facts[0]):
        assert (message["version"], message["manufacturer"], message["serialNumber"]) == (
            PROTOCOL_VERSION, MANUFACTURER, SERIAL)
    assert isinstance(decode(Topic.FACTSHEET, json.dumps(facts[0]).encode()), Factsheet)
    assert rig.link.stats.sent == {Topic.CONNECTION: 1, Topic.FACTSHEET: 1}


def test_header_ids_count_per_topic_and_messages_validate(rig: Rig) -> None:
    rig.link.go_online(factsheet(rig.link))
    for i in range(3):
        rig.clock.t_us = 100_000 * (i + 1)
        rig.link.send(state(rig.link))
    rig.link.send(Visualization(*rig.link.header(Topic.VISUALIZATION),
                                agv_position=AgvPosition(1.0, 2.0, 0.5, "m", True), velocity=Velocity(0.1, 0.0, 0.0)))
    states = rig.fleet.wait_messages(Topic.STATE, 3)
    visualizations = rig.fleet.wait_messages(Topic.VISUALIZATION, 1)
    assert [s["headerId"] for s in states] == [0, 1, 2]
    assert [s["timestamp"] for s in states] == [f"2026-01-01T00:00:00.{ms}Z" for ms in ("100", "200", "300")]
    assert [v["headerId"] for v in visualizations] == [0]
    for message in states:
        assert validate(Topic.STATE, message) == []
    assert validate(Topic.VISUALIZATION, visualizations[0]) == []
    rig.link.go_offline()
    connections = rig.fleet.wait_messages(Topic.CONNECTION, 2)
    assert [(c["headerId"], c["connectionState"]) for c in connections] == [(0, "ONLINE"), (1, "OFFLINE")]
    assert all(validate(Topic.CONNECTION, c) == [] for c in connections)
    assert rig.link.stats.sent == {Topic.CONNECTION: 2, Topic.FACTSHEET: 1, Topic.STATE: 3, Topic.VISUALIZATION: 1}


def test_go_offline_publishes_offline_and_the_token_goes(rig: Rig) -> None:
    rig.link.go_online(factsheet(rig.link))
    wait_for(lambda: rig.fleet.tokens_seen(1), "the liveliness token")
    rig.link.go_offline()
    connections = rig.fleet.wait_messages(Topic.CONNECTION, 2)
    assert Connection.from_dict(connections[-1]).connection_state == ConnectionState.OFFLINE
    wait_for(lambda: rig.fleet.tokens_seen(2), "the token to go")
    assert rig.fleet.tokens == [LivelinessEvent(key(Topic.CONNECTION), True),
                                LivelinessEvent(key(Topic.CONNECTION), False)]
    rig.link.go_offline()  # twice: no token left to undeclare, still fine
    rig.fleet.wait_messages(Topic.CONNECTION, 3)


def _receive_until(link: FleetLink, done: Callable[[list[Order], list[InstantActions], list[Any]], bool]) -> tuple[
        list[Order], list[InstantActions], list[tuple[Topic, list[str]]]]:
    orders: list[Order] = []
    instant: list[InstantActions] = []
    rejected: list[tuple[Topic, list[str]]] = []

    def poll() -> bool:
        inbound = link.receive()
        orders.extend(inbound.orders)
        instant.extend(inbound.instant_actions)
        rejected.extend(inbound.rejected)
        return done(orders, instant, rejected)
    wait_for(poll, "inbound messages")
    return orders, instant, rejected


def test_receive_decodes_orders_and_instant_actions(rig: Rig) -> None:
    order_out = rig.fleet.session.declare_publisher(key(Topic.ORDER))
    actions_out = rig.fleet.session.declare_publisher(key(Topic.INSTANT_ACTIONS))
    sent_order = an_order()
    sent_actions = InstantActions(2, "2026-01-01T00:00:04.000Z", PROTOCOL_VERSION, MANUFACTURER, SERIAL, actions=[
        Action("cancelOrder", "cancel-1", BlockingType.HARD),
        Action("initPosition", "init-1", BlockingType.HARD,
               action_parameters=[ActionParameter("x", 1.0), ActionParameter("lastNodeId", "B")]),
    ])
    order_out.put(encode(sent_order))
    actions_out.put(encode(sent_actions))
    orders, instant, rejected = _receive_until(rig.link, lambda o, i, _r: bool(o) and bool(i))
    assert orders == [sent_order] and instant == [sent_actions] and rejected == []
    assert orders[0].edges[0].max_speed == 0.5
    assert rig.link.stats.received == {Topic.ORDER: 1, Topic.INSTANT_ACTIONS: 1}
    assert rig.link.stats.rejected == 0
    order_out.undeclare()  # type: ignore[no-untyped-call]
    actions_out.undeclare()  # type: ignore[no-untyped-call]


def test_malformed_and_misaddressed_messages_are_rejected_with_reasons(rig: Rig) -> None:
    order_out = rig.fleet.session.declare_publisher(key(Topic.ORDER))
    actions_out = rig.fleet.session.declare_publisher(key(Topic.INSTANT_ACTIONS))
    order_out.put(b"\xff\xfe garbage")
    order_out.put(b"{not json")
    order_out.put(json.dumps({"headerId": 1, "orderId": "x"}).encode())  # schema-invalid
    order_out.put(encode(an_order(serial="mx1-999")))  # on this vehicle's key, for another vehicle
    order_out.put(encode(an_order()))  # and a good one after all that
    actions_out.put(b"[]")
    orders, instant, rejected = _receive_until(rig.link, lambda o, _i, r: bool(o) and len(r) >= 5)
    assert [o.order_id for o in orders] == ["o-1"] and instant == []
    by_topic = [t for t, _ in rejected]
    assert by_topic.count(Topic.ORDER) == 4 and by_topic.count(Topic.INSTANT_ACTIONS) == 1
    order_reasons = [reasons for t, reasons in rejected if t is Topic.ORDER]
    assert "not UTF-8" in order_reasons[0][0]
    assert "not JSON" in order_reasons[1][0]
    assert any("is a required property" in r for r in order_reasons[2])
    assert order_reasons[3] == [f"addressed to {MANUFACTURER}/mx1-999"]
    (actions_reasons,) = [reasons for t, reasons in rejected if t is Topic.INSTANT_ACTIONS]
    assert "expected a JSON object" in actions_reasons[0]
    assert rig.link.stats.rejected == 5
    assert rig.link.stats.received == {Topic.ORDER: 5, Topic.INSTANT_ACTIONS: 1}
    order_out.undeclare()  # type: ignore[no-untyped-call]
    actions_out.undeclare()  # type: ignore[no-untyped-call]


def test_a_full_send_queue_drops_and_counts_instead_of_stopping_the_cycle(rig: Rig) -> None:
    transport = ZenohTransport(rig.vehicle_session, threaded_sends=True)
    link = FleetLink(transport, rig.clock, MANUFACTURER, "mx1-full")
    transport.sender.capacity = 2
    with transport.sender.paused():  # Zenoh takes nothing
        for _ in range(5):
            link.send(state(link))
    assert link.stats.sent == {Topic.STATE: 2}
    assert link.stats.not_sent == {Topic.STATE: 3}
    assert "2 messages already wait for Zenoh (capacity 2)" in link.stats.last_send_error
    assert transport.sender.stats.overflows == 3
    transport.sender.flush()
    assert transport.sender.stats.sent == 2
