"""The lift table's firmware on a lockstep bus over a real plant: travel, taking and setting down loads
(and the chassis mass with them), the load cell, the command watchdog, faults and reset."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from typing import Any

import can
import numpy as np
import pybullet as pb
import pytest

from firmware_sim.device_bus import DeviceBus
from firmware_sim.load_handler_node import LiftParams, LoadHandlerNode
from firmware_sim.plant import Plant
from hil.lockstep_can import LockstepCanChannel
from interfaces.can import layout
from interfaces.can.lift import LiftCommand, LiftFault, LiftState
from interfaces.layout import GraphEdge, GraphNode, Layout
from interfaces.vehicle import load_vehicle

_names = itertools.count()
X_M, Y_M = 3.0, 3.0  # where the vehicle stands
P = LiftParams()


def _layout() -> Layout:
    nodes = {"a": GraphNode("a", 1.0, 1.0, 0.0, "a"), "b": GraphNode("b", 2.0, 1.0, 0.0, "b")}
    return Layout(name="lift floor", map_id="test", floor_size_m=(8.0, 6.0), wall_thickness_m=0.2,
                  wall_height_m=1.0, shelves=(), nodes=nodes, edges=(GraphEdge("a-b", "a", "b", 1.0),),
                  source="test_load_handler_node.py")


class Rig:
    """The lift on its bus, the vehicle at rest in a plant, and an onboard end that sends commands."""

    def __init__(self, seed: int = 1) -> None:
        self.now_us = 0
        self.spec = load_vehicle()
        self.plant = Plant(_layout(), 0.002)
        self.body = self.plant.add_agv("agv1", self.spec, X_M, Y_M, 0.0)
        self.channel = f"test-lift-{next(_names)}"
        LockstepCanChannel.get(self.channel, lambda: self.now_us / 1e6)
        self.onboard = can.Bus(interface="agv_lockstep", channel=self.channel)
        self.device = DeviceBus(can.Bus(interface="agv_lockstep", channel=self.channel))
        self.lift = LoadHandlerNode(self.body, np.random.default_rng(seed))
        self.device.add(self.lift)
        db = layout.sensor_database()
        self.command_message: Any = db.get_message_by_name(layout.LIFT_COMMAND_FRAME)
        self.status_message: Any = db.get_message_by_name(layout.LIFT_STATUS_FRAME)
        self._counter = 0
        self.statuses: list[dict[str, Any]] = []

    def send(self, command: LiftCommand, counter: int | None = None) -> None:
        c = self._counter if counter is None else counter
        self._counter = (c + 1) & 0xFF
        data = self.command_message.encode({"command": int(command), "counter": c})
        self.onboard.send(can.Message(arbitration_id=self.command_message.frame_id, data=data, is_extended_id=False))

    def run(self, ms: int, command: LiftCommand | None = None) -> None:
        """`ms` of firmware ticks; with `command`, one frame every 50 ms (the onboard navigation rate)."""
        for _ in range(ms):
            if command is not None and self.now_us % 50_000 == 0:
                self.send(command)
            self.now_us += 1000
            self.device.step(self.now_us)
            if self.now_us % 2000 == 0:
                self.plant.step()
            while (m := self.onboard.recv(0)) is not None:
                assert m.arbitration_id == self.status_message.frame_id
                values = self.status_message.decode(bytes(m.data), decode_choices=False)
                self.statuses.append({"t_us": round(m.timestamp * 1e6), **values})

    def run_until(self, state: LiftState, limit_ms: int, command: LiftCommand | None = None) -> int:
        start = self.now_us
        while self.lift.state is not state:
            assert self.now_us - start < limit_ms * 1000, f"lift still {self.lift.state.name}"
            self.run(1, command)
        return (self.now_us - start) // 1000

    def move_vehicle_to(self, x_m: float, y_m: float) -> None:
        pb.resetBasePositionAndOrientation(self.body.body_id, [x_m, y_m, self.spec.chassis.height_m / 2],
                                           [0.0, 0.0, 0.0, 1.0], physicsClientId=self.plant.client)
        self.plant.step()

    def close(self) -> None:
        self.onboard.shutdown()
        self.device.close()
        LockstepCanChannel.remove(self.channel)
        self.plant.close()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    yield r
    r.close()


def test_the_enums_are_the_dbc_value_tables() -> None:
    db = layout.sensor_database()
    command = db.get_message_by_name(layout.LIFT_COMMAND_FRAME).get_signal_by_name("command")
    status = db.get_message_by_name(layout.LIFT_STATUS_FRAME)
    for enum, signal in ((LiftCommand, command), (LiftState, status.get_signal_by_name("state")),
                         (LiftFault, status.get_signal_by_name("fault_code"))):
        assert {int(k): str(v).upper() for k, v in signal.choices.items()} == {int(e): e.name for e in enum}


def test_status_every_50_ms_after_boot_with_a_rolling_counter(rig: Rig) -> None:
    rig.run(1000)
    times = [s["t_us"] for s in rig.statuses]
    assert times[0] == P.boot_delay_us
    assert all(b - a == 50_000 for a, b in itertools.pairwise(times))
    assert [s["counter"] for s in rig.statuses] == list(range(len(times)))
    assert all(s["state"] == LiftState.LOWERED and s["load_detected"] == 0 and s["fault_code"] == 0
               for s in rig.statuses)


def test_raising_under_a_load_takes_it_and_the_chassis_carries_its_mass(rig: Rig) -> None:
    load_id = rig.plant.place_load(X_M + 0.08, Y_M - 0.05, 40.0)  # within 0.15 m of the chassis centre
    rig.run(100)
    took_ms = rig.run_until(LiftState.RAISED, 3000, LiftCommand.RAISE)
    assert took_ms == pytest.approx(P.travel_time_s * 1000, abs=60)
    assert rig.lift.carried == (load_id, 40.0)
    assert rig.body.mass_kg == pytest.approx(rig.spec.chassis.mass_kg + 40.0)
    assert not rig.plant.floor_loads.on_floor
    rig.statuses.clear()
    rig.run(500)
    for s in rig.statuses:
        assert s["state"] == LiftState.RAISED and s["load_detected"] == 1
        assert s["height"] == pytest.approx(P.stroke_m)
        assert abs(s["load_mass"] - 40.0) <= 1.0  # 0.2 kg noise, 0.5 kg resolution
        assert (s["load_mass"] / P.load_cell_resolution_kg) == pytest.approx(round(s["load_mass"] / 0.5))
    # set down where the vehicle now stands, and the chassis is bare again
    rig.move_vehicle_to(5.0, 2.0)
    rig.run_until(LiftState.LOWERED, 3000, LiftCommand.LOWER)
    assert rig.body.mass_kg == rig.spec.chassis.mass_kg and rig.lift.carried is None
    placed = rig.plant.floor_loads.on_floor[load_id]
    assert (placed.x_m, placed.y_m, placed.mass_kg) == (pytest.approx(5.0), pytest.approx(2.0), 40.0)
    rig.statuses.clear()
    rig.run(200)
    assert all(s["load_detected"] == 0 for s in rig.statuses)


def test_raising_without_a_load_under_it_reports_raised_and_no_load(rig: Rig) -> None:
    far = rig.plant.place_load(X_M + 0.2, Y_M, 40.0)  # beside the vehicle, not under the table
    rig.run_until(LiftState.RAISED, 3000, LiftCommand.RAISE)
    rig.run(200)
    assert rig.statuses[-1]["state"] == LiftState.RAISED and rig.statuses[-1]["load_detected"] == 0
    assert rig.statuses[-1]["load_mass"] < P.detect_threshold_kg
    assert rig.body.mass_kg == rig.spec.chassis.mass_kg
    assert set(rig.plant.floor_loads.on_floor) == {far}


def test_a_moving_lift_without_fresh_commands_stops_in_fault(rig: Rig) -> None:
    rig.run(100)
    rig.send(LiftCommand.RAISE, counter=7)
    rig.run(100)
    assert rig.lift.state is LiftState.RAISING
    for _ in range(10):  # a stuck sender: the same counter again and again does not feed the watchdog
        rig.send(LiftCommand.RAISE, counter=7)
        rig.run(50)
    assert rig.lift.state is LiftState.FAULT and rig.lift.fault is LiftFault.COMMAND_TIMEOUT
    assert rig.lift.commands_repeated == 10
    stopped_m = rig.lift.height_m
    assert stopped_m == pytest.approx(P.stroke_m * 0.5 / P.travel_time_s, rel=0.02)  # 500 ms of travel
    rig.run(500)
    assert rig.lift.height_m == stopped_m
    assert rig.statuses[-1]["state"] == LiftState.FAULT and rig.statuses[-1]["fault_code"] == 1
    # reset: between its ends the table lowers, as long as commands keep coming
    rig.send(LiftCommand.RESET)
    rig.run(1)
    assert rig.lift.state is LiftState.LOWERING
    rig.run_until(LiftState.LOWERED, 2000, LiftCommand.KEEP_ALIVE)


def test_a_load_over_capacity_stays_on_the_floor_and_the_lift_faults(rig: Rig) -> None:
    load_id = rig.plant.place_load(X_M, Y_M, P.capacity_kg + 50.0)
    rig.run_until(LiftState.FAULT, 3000, LiftCommand.RAISE)
    assert rig.lift.fault is LiftFault.OVERLOAD
    assert rig.body.mass_kg == rig.spec.chassis.mass_kg and load_id in rig.plant.floor_loads.on_floor
    rig.run(100, LiftCommand.RAISE)
    assert rig.lift.state is LiftState.FAULT  # commands other than RESET do nothing in FAULT
    rig.send(LiftCommand.RESET)
    rig.run(1)
    assert rig.lift.state is LiftState.RAISED  # at its top end
    rig.run_until(LiftState.LOWERED, 3000, LiftCommand.LOWER)


def test_an_internal_fault_stops_the_lift_and_reset_does_not_clear_it(rig: Rig) -> None:
    rig.run(300, LiftCommand.RAISE)
    rig.lift.inject_fault()
    height = rig.lift.height_m
    rig.run(300, LiftCommand.RESET)
    assert rig.lift.state is LiftState.FAULT and rig.lift.fault is LiftFault.INTERNAL
    assert rig.lift.height_m == height
    assert rig.statuses[-1]["fault_code"] == 3


def test_malformed_and_unknown_commands_are_counted_and_ignored(rig: Rig) -> None:
    rig.onboard.send(can.Message(arbitration_id=rig.command_message.frame_id, data=b"\x01", is_extended_id=False))
    rig.onboard.send(can.Message(arbitration_id=rig.command_message.frame_id, data=b"\x09\x00",
                                 is_extended_id=False))
    rig.run(100)
    assert rig.lift.commands_malformed == 2 and rig.lift.state is LiftState.LOWERED


def test_the_load_cell_noise_repeats_for_a_seed() -> None:
    readings = []
    for _ in range(2):
        r = Rig(seed=5)
        try:
            r.plant.place_load(X_M, Y_M, 33.3)
            r.run_until(LiftState.RAISED, 3000, LiftCommand.RAISE)
            r.run(1000)
            readings.append([s["load_mass"] for s in r.statuses])
        finally:
            r.close()
    assert readings[0] == readings[1]
    assert len(set(readings[0][-20:])) > 1  # noisy, not a constant
