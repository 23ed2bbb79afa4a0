"""The batterySwap node action: the order executor hands it to the BatterySwapMonitor, which ends it from
the BMS_STATUS frames of the real BMS firmware (BmsNode, DBC-encoded, decoded by SensorFrames)."""

from __future__ import annotations

import json

import pytest

from firmware_sim.sensor_nodes import BmsNode
from firmware_sim.wheel_port import WheelPort
from interfaces import rates
from interfaces.vda5050 import (
    PROTOCOL_VERSION,
    Action,
    ActionParameter,
    ActionStatus,
    BlockingType,
    Edge,
    Node,
    NodePosition,
    Order,
    Topic,
    encode,
    validate,
)
from interfaces.vehicle import load_vehicle
from onboard.battery_swap import BatterySwapMonitor
from onboard.factsheet import build_factsheet
from onboard.order_executor import BATTERY_SWAP, OrderExecutor
from onboard.sensor_frames import SensorFrames

MAP = "m"
NAV_PERIOD_US = rates.RATES["navigation"].period_us
HEADER = (1, "2026-01-01T00:00:00.000Z", PROTOCOL_VERSION, "agv-stack", "mx1-001")


class _Wire:
    """The vehicle bus between the BMS firmware and the onboard frame decoder."""

    def __init__(self, frames: SensorFrames) -> None:
        self.frames = frames
        self.now_us = 0

    def send(self, frame_id: int, data: bytes) -> None:
        self.frames.handle(frame_id, data, self.now_us)


def _swap_order(swap_time_s: float | None) -> Order:
    params = [] if swap_time_s is None else [ActionParameter("duration", swap_time_s)]
    swap = Action(BATTERY_SWAP, "o1-batterySwap", BlockingType.HARD.value, action_parameters=params)
    nodes = [Node("A", 0, True, [], node_position=NodePosition(0.0, 0.0, MAP)),
             Node("S", 2, True, [swap], node_position=NodePosition(1.0, 0.0, MAP, theta=0.0))]
    return Order(*HEADER, order_id="o1", order_update_id=0, nodes=nodes,
                 edges=[Edge("AS", 1, True, "A", "S", [])])


class _Rig:
    def __init__(self, soc: float = 0.21) -> None:
        spec = load_vehicle()
        self.frames = SensorFrames()
        self.wire = _Wire(self.frames)
        self.bms = BmsNode(spec.battery, [WheelPort() for _ in range(4)], initial_soc=soc, boot_delay_us=0)
        self.bms.attach(self.wire)  # type: ignore[arg-type]  # a DeviceBus is anything with send()
        self.monitor = BatterySwapMonitor(self.frames.bms)
        self.executor = OrderExecutor(MAP, "A", swap_device=self.monitor)
        self.now_us = 0

    def run(self, until_us: int, swap_at_us: int | None = None, new_soc: float = 1.0) -> None:
        while self.now_us < until_us:
            self.now_us += NAV_PERIOD_US
            self.wire.now_us = self.now_us
            if swap_at_us is not None and self.now_us >= swap_at_us and self.bms.swaps == 0:
                self.bms.swap_battery("pack-2", new_soc)
            for t in range(self.now_us - NAV_PERIOD_US + 1000, self.now_us + 1, 1000):  # firmware at 1 kHz
                self.bms.tick(t)
            self.executor.step(self.now_us)

    def dock(self, swap_time_s: float | None = 120.0) -> str:
        order = _swap_order(swap_time_s)
        assert self.executor.receive_order(order, 0.0, 0.0, 0.0, self.now_us)
        self.executor.traverse(self.executor.nodes[0], self.now_us)
        return "o1-batterySwap"

    def status(self, action_id: str) -> tuple[str, str | None]:
        s = self.executor.action_states[action_id]
        return s.action_status, s.result_description


def test_swap_runs_for_the_station_time_and_finishes_on_the_new_packs_bms_report() -> None:
    rig = _Rig(soc=0.21)
    rig.run(1_000_000)
    action = rig.dock(120.0)
    assert rig.executor.blocking  # HARD: the vehicle stands docked
    rig.run(rig.now_us + 119_000_000, swap_at_us=rig.now_us + 120_000_000)
    assert rig.status(action)[0] == ActionStatus.RUNNING
    rig.run(rig.now_us + 2_000_000, swap_at_us=rig.now_us)  # the station's controller exchanges the pack
    status, description = rig.status(action)
    assert status == ActionStatus.FINISHED
    assert description is not None and "new pack at 100.0 %" in description and "was 21.0 %" in description
    assert rig.bms.pack_serial == "pack-2" and rig.monitor.swaps_finished == 1
    assert not rig.executor.active


def test_no_new_pack_within_the_swap_time_and_grace_fails_with_the_reason() -> None:
    rig = _Rig(soc=0.3)
    rig.run(1_000_000)
    action = rig.dock(40.0)  # grace: max(30 s, 20 s)
    rig.run(rig.now_us + 69_000_000)
    assert rig.status(action)[0] == ActionStatus.RUNNING
    rig.run(rig.now_us + 2_000_000)
    status, description = rig.status(action)
    assert status == ActionStatus.FAILED
    assert description is not None and "no new pack reported within 70 s" in description


def test_a_pack_no_fuller_than_the_old_one_is_not_taken_for_a_swap() -> None:
    rig = _Rig(soc=0.5)
    rig.run(1_000_000)
    action = rig.dock(10.0)
    rig.run(rig.now_us + 50_000_000, swap_at_us=rig.now_us + 5_000_000, new_soc=0.52)  # < 5 points higher
    assert rig.bms.swaps == 1
    assert rig.status(action)[0] == ActionStatus.FAILED


def test_a_silent_bms_fails_the_swap_at_once() -> None:
    rig = _Rig()
    rig.bms.silenced = True
    rig.run(1_000_000)
    action = rig.dock()
    rig.run(rig.now_us + NAV_PERIOD_US)
    status, description = rig.status(action)
    assert status == ActionStatus.FAILED and description is not None and "BMS is silent" in description


def test_without_a_battery_monitor_the_swap_fails_instead_of_timing_out_as_done() -> None:
    executor = OrderExecutor(MAP, "A")
    assert executor.receive_order(_swap_order(120.0), 0.0, 0.0, 0.0, 0)
    executor.traverse(executor.nodes[0], 0)
    executor.step(200_000_000)
    state = executor.action_states["o1-batterySwap"]
    assert state.action_status == ActionStatus.FAILED and "no battery monitor" in (state.result_description or "")


def test_bms_swap_battery_reports_the_new_pack_rested_and_refuses_a_bad_soc() -> None:
    rig = _Rig(soc=0.25)
    rig.bms.inject_sag(voltage_drop_v=3.0)
    rig.run(1_000_000)
    sagged_v = rig.frames.bms.values["voltage"]
    rig.bms.swap_battery("pack-9", 0.95)
    rig.run(rig.now_us + 200_000)
    assert abs(rig.frames.bms.values["state_of_charge"] - 95.0) < 0.05
    assert rig.frames.bms.values["voltage"] > sagged_v + 3.0  # the old pack's sag left with it
    with pytest.raises(ValueError, match=r"not within 0\.\.1"):
        rig.bms.swap_battery("pack-x", 1.2)


def test_factsheet_declares_battery_swap_as_a_node_action_and_validates() -> None:
    factsheet = build_factsheet(load_vehicle(), (1, "2026-01-01T00:00:00.000Z", PROTOCOL_VERSION, "agv-stack",
                                                 "mx1-001"))
    declared = {a.action_type: a for a in factsheet.protocol_features.agv_actions}
    assert declared[BATTERY_SWAP].action_scopes == ["NODE"]
    assert validate(Topic.FACTSHEET, json.loads(encode(factsheet))) == []
