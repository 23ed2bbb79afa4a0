"""All CAN nodes of one AGV on its bus, wired to that AGV's chassis in the plant."""

from __future__ import annotations

import can
import numpy as np

from firmware_sim.device_bus import DeviceBus, FirmwareNode
from firmware_sim.plant import AgvBody
from firmware_sim.sensor_nodes import BmsNode, EstopNode, ImuErrors, ImuNode
from firmware_sim.wheel_drive_node import WheelDriveNode
from interfaces.can.layout import DRIVE_NODE_IDS
from interfaces.vehicle import VehicleSpec


class VehicleFirmware:
    def __init__(self, bus: can.BusABC, body: AgvBody, spec: VehicleSpec, seed: np.random.SeedSequence,
                 imu_errors: ImuErrors | None = None, initial_soc: float = 0.9) -> None:
        self.body = body
        self.bus = DeviceBus(bus)
        # Drives power up a few ms apart, as real nodes on one supply do.
        self.drives = [
            WheelDriveNode(node_id, spec.drive, port, boot_delay_us=50_000 + 1_000 * i)
            for i, (node_id, port) in enumerate(zip(DRIVE_NODE_IDS, body.wheels, strict=True))
        ]
        imu_seed = seed.spawn(1)[0]
        self.imu = ImuNode(body, np.random.default_rng(imu_seed), imu_errors or ImuErrors())
        self.bms = BmsNode(spec.battery, body.wheels, initial_soc=initial_soc)
        self.estop = EstopNode()
        nodes: list[FirmwareNode] = [*self.drives, self.imu, self.bms, self.estop]
        for node in nodes:
            self.bus.add(node)

    def step(self, now_us: int) -> None:
        self.bus.step(now_us)

    def close(self) -> None:
        self.bus.close()
