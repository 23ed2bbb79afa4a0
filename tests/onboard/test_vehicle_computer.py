"""OnboardComputer: `accepted_routes` under incremental release (decision 53): an order's base, then updates
with the same orderId stitched on the decision point, make one route with every node once; a new orderId starts
a new route (the messages come over a real Zenoh session on loopback, in the fleet-link step). And the
estimation group's predict over the time since its last run (decision 58)."""

from __future__ import annotations

import datetime as dt
import itertools
import time
from collections.abc import Iterator

import can
import pytest

from interfaces.transport import SIM_EPOCH_UTC
from interfaces.vda5050 import (
    PROTOCOL_VERSION,
    Action,
    BlockingType,
    Edge,
    InstantActions,
    Node,
    NodePosition,
    Order,
    Topic,
    actions,
    check_order,
    encode,
    topic_key,
)
from interfaces.vehicle import load_vehicle
from interfaces.zenoh_transport import ZenohTransport, free_loopback_endpoint, open_session
from onboard.vehicle_computer import OnboardComputer, OnboardConfig

MANUFACTURER = "agv-stack"
SERIAL = "mx1-routes"
MAP = "m"
WAIT_S = 5.0
# Nodes 1 m apart along x, A at the vehicle's start.
XY = {name: (float(i), 0.0) for i, name in enumerate("ABCDEFG")}


class StepClock:
    def __init__(self) -> None:
        self.t_us = 0

    def now_us(self) -> int:
        return self.t_us

    def utc(self) -> dt.datetime:
        return SIM_EPOCH_UTC + dt.timedelta(microseconds=self.t_us)


def order(order_id: str, update_id: int, names: str, first_seq: int, released: int) -> Order:
    """Nodes `names` with sequenceIds first_seq, first_seq + 2, ...; the first `released` are the base."""
    nodes = [Node(n, first_seq + 2 * i, i < released, [], node_position=NodePosition(*XY[n], MAP))
             for i, n in enumerate(names)]
    edges = [Edge(f"{a}{b}", first_seq + 2 * i + 1, i + 1 < released, a, b, [])
             for i, (a, b) in enumerate(itertools.pairwise(names))]
    o = Order(1, "2026-01-01T00:00:00.000Z", PROTOCOL_VERSION, MANUFACTURER, SERIAL, order_id=order_id,
              order_update_id=update_id, nodes=nodes, edges=edges)
    assert check_order(o) == []
    return o


class Rig:
    def __init__(self) -> None:
        self.session = open_session(listen=[free_loopback_endpoint()])
        self.bus = can.Bus(interface="virtual", channel=f"routes-{time.monotonic_ns()}")
        self.clock = StepClock()
        config = OnboardConfig(MANUFACTURER, SERIAL, MAP, 0.0, 0.0, 0.0, "A", has_lift=False)
        self.computer = OnboardComputer(load_vehicle(), config, self.bus, ZenohTransport(self.session), self.clock)

    def deliver(self, message: Order | InstantActions) -> None:
        """Publish to the vehicle and run its fleet-link step until the computer has taken the message."""
        topic = Topic.ORDER if isinstance(message, Order) else Topic.INSTANT_ACTIONS
        stats = self.computer.nav
        before = (stats.orders_accepted, stats.orders_rejected, self.computer.executor.events)
        self.session.put(topic_key(MANUFACTURER, SERIAL, topic), encode(message))
        deadline = time.monotonic() + WAIT_S
        while (stats.orders_accepted, stats.orders_rejected, self.computer.executor.events) == before:
            assert time.monotonic() < deadline, f"the computer never took the {topic}"
            self.clock.t_us += 10_000
            self.computer.fleet_link(self.clock.t_us)
            time.sleep(0.002)
        assert stats.orders_rejected == 0, self.computer.executor.order_errors

    def close(self) -> None:
        self.computer.close()
        self.bus.shutdown()
        self.session.close()  # type: ignore[no-untyped-call]  # zenoh's stub leaves close() untyped


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    try:
        yield r
    finally:
        r.close()


def xy(names: str) -> list[tuple[float, float]]:
    return [XY[n] for n in names]


def test_an_order_and_its_updates_make_one_route_with_every_node_once(rig: Rig) -> None:
    rig.deliver(order("o-1", 0, "ABC", 0, released=2))  # base A B, horizon C
    assert rig.computer.accepted_routes == [xy("ABC")]
    rig.deliver(order("o-1", 1, "BCDE", 2, released=3))  # stitched on B: C D released, E horizon
    assert rig.computer.accepted_routes == [xy("ABCDE")]
    rig.deliver(order("o-1", 2, "DEFG", 6, released=4))  # stitched on D: the old horizon E is replaced
    assert rig.computer.accepted_routes == [xy("ABCDEFG")]
    rig.deliver(order("o-1", 2, "DEFG", 6, released=4))  # a resend (§6.6.4.3) changes nothing
    assert rig.computer.accepted_routes == [xy("ABCDEFG")]
    assert rig.computer.executor.updates_accepted == 2


def test_a_new_order_id_starts_a_new_route(rig: Rig) -> None:
    rig.deliver(order("o-1", 0, "ABC", 0, released=2))
    rig.deliver(order("o-1", 1, "BCD", 2, released=3))
    first = rig.computer.accepted_routes[0]
    rig.deliver(InstantActions(2, "2026-01-01T00:00:01.000Z", PROTOCOL_VERSION, MANUFACTURER, SERIAL,
                               actions=[Action(actions.CANCEL_ORDER, "cancel-1", BlockingType.HARD)]))
    assert not rig.computer.executor.active
    rig.deliver(order("o-2", 0, "AB", 0, released=2))  # the vehicle still stands at A
    assert rig.computer.accepted_routes == [xy("ABCD"), xy("AB")]
    assert rig.computer.accepted_routes[0] is first  # a finished route is not touched again


def test_estimation_predicts_over_the_time_since_its_last_run(rig: Rig) -> None:
    """A real-time release that was skipped (hil/realtime.py) still counts: predicting 0 -> 30 ms in one step
    gives the covariance of three 10 ms steps, not of one nominal period."""
    every = rig.computer
    skipped = OnboardComputer(load_vehicle(), every.config, rig.bus, ZenohTransport(rig.session), rig.clock)
    for t_us in (0, 10_000, 20_000, 30_000):
        every.estimation(t_us)
    for t_us in (0, 30_000):
        skipped.estimation(t_us)
    # Its first run has no earlier one and predicts over the nominal period: 40 ms in all for both. Two runs
    # are 20 ms, what the skipped one would have predicted on the nominal period.
    two_runs = OnboardComputer(load_vehicle(), every.config, rig.bus, ZenohTransport(rig.session), rig.clock)
    for t_us in (0, 10_000):
        two_runs.estimation(t_us)
    assert skipped.ekf.position_std_m == pytest.approx(every.ekf.position_std_m, rel=0.01)
    assert skipped.ekf.position_std_m > two_runs.ekf.position_std_m * 1.001
