"""The onboard computer's one connection to the vehicle bus: polls frames and routes them to the
CANopen master and the sensor decoders; counts what nobody understands."""

from __future__ import annotations

from collections.abc import Callable

import can

from onboard.canopen_master import CanopenMaster
from onboard.sensor_frames import SensorFrames


class CanInterface:
    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.frames_received = 0
        self.frames_unknown = 0
        self.frames_invalid = 0  # error, remote or extended-id frames: not part of this bus' protocol
        self.frames_sent = 0
        self.send_errors = 0
        self.receive_errors = 0
        self._handlers: list[Callable[[int, bytes, int], bool]] = []
        # One message object per identifier, refilled for each send: building a can.Message was a fifth of
        # the wheel loop's send cost (issue 4). python-can's buses take the frame's contents at send() (the
        # lockstep channel, the virtual bus and the recorder copy them; SocketCAN packs a frame), so none
        # sees a later refill.
        self._tx_messages: dict[int, can.Message] = {}

    def route_to(self, master: CanopenMaster, sensors: SensorFrames) -> None:
        self._handlers = [master.handle, sensors.handle]

    def add_route(self, handler: Callable[[int, bytes, int], bool]) -> None:
        """A further decoder (e.g. the lift's), asked after those of `route_to`; call it after `route_to`."""
        self._handlers.append(handler)

    def send(self, cob_id: int, data: bytes) -> None:
        msg = self._tx_messages.get(cob_id)
        if msg is None:
            msg = self._tx_messages[cob_id] = can.Message(arbitration_id=cob_id, data=data, is_extended_id=False,
                                                          check=False)
        else:
            msg.data = bytearray(data)  # as can.Message keeps it
            msg.dlc = len(data)
        try:
            self.bus.send(msg)
            self.frames_sent += 1
        except can.CanError:
            # A full transmit queue or a bus-off controller: the frame is lost; the watchdogs see it.
            self.send_errors += 1

    def _recv(self) -> can.Message | None:
        try:
            return self.bus.recv(0.0)
        except can.CanError:
            # A controller in bus-off or a vanished adapter: counted; the heartbeat watch reacts.
            self.receive_errors += 1
            return None

    def poll(self, now_us: int) -> int:
        """Deliver every frame that has arrived; returns how many."""
        n = 0
        recv, handlers = self._recv, self._handlers
        while (msg := recv()) is not None:
            n += 1
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                self.frames_invalid += 1
                continue
            data = bytes(msg.data)
            cob_id = msg.arbitration_id
            for handler in handlers:
                if handler(cob_id, data, now_us):
                    break
            else:
                self.frames_unknown += 1
        self.frames_received += n
        return n
