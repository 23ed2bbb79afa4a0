"""All CAN nodes of one AGV on its bus, wired to that AGV's chassis in the plant."""

from __future__ import annotations

import can
import numpy as np

from firmware_sim.device_bus import DeviceBus, FirmwareNode
from firmware_sim.load_handler_node import LoadHandlerNode
from firmware_sim.marker_reader_node import MarkerReaderNode
from firmware_sim.plant import AgvBody
from firmware_sim.scanner_node import ScannerNode
from firmware_sim.sensor_nodes import BmsNode, EstopNode, ImuErrors, ImuNode
from firmware_sim.wheel_drive_node import WheelDriveNode
from interfaces.can.layout import DRIVE_NODE_IDS
from interfaces.vehicle import VehicleSpec


class VehicleFirmware:
    def __init__(self, bus: can.BusABC, body: AgvBody, spec: VehicleSpec, seed: np.random.SeedSequence,
                 imu_errors: ImuErrors | None = None, initial_soc: float = 0.9,
                 scanner_range_noise_m: float | None = None) -> None:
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
        # Spawned after the IMU's: the IMU's noise stream is the one it had before these nodes came.
        scanner_seed, marker_seed = seed.spawn(2)
        self.scanner = ScannerNode(body, spec.scanner, np.random.default_rng(scanner_seed), scanner_range_noise_m)
        self.marker_reader = MarkerReaderNode(body, spec.marker_reader, body.plant.layout.markers,
                                              np.random.default_rng(marker_seed))
        nodes: list[FirmwareNode] = [*self.drives, self.imu, self.bms, self.estop, self.scanner, self.marker_reader]
        for node in nodes:
            self.bus.add(node)
        # The lift table (load-handling device); its seed is spawned last, so no other node's noise changes.
        self.lift = LoadHandlerNode(body, np.random.default_rng(seed.spawn(1)[0]))
        self.bus.add(self.lift)

    def step(self, now_us: int) -> None:
        self.bus.step(now_us)

    def close(self) -> None:
        self.bus.close()
