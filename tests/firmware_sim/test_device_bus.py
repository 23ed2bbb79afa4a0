"""The firmware side of one bus: delivery to subscribed nodes and muting a node's identifiers."""

from __future__ import annotations

import itertools

import can

from firmware_sim.device_bus import DeviceBus

_names = itertools.count()


def _pair() -> tuple[DeviceBus, can.BusABC]:
    channel = f"test-device-bus-{next(_names)}"
    return DeviceBus(can.Bus(interface="virtual", channel=channel)), can.Bus(interface="virtual", channel=channel)


def test_muted_identifiers_never_reach_the_wire_and_are_counted() -> None:
    firmware, master = _pair()
    try:
        firmware.mute(frozenset({0x181, 0x701}))
        for cob_id in (0x181, 0x281, 0x701):
            firmware.send(cob_id, b"\x01")
        received = [master.recv(0.5) for _ in range(1)]
        assert [m.arbitration_id for m in received if m is not None] == [0x281]
        assert master.recv(0.05) is None
        assert firmware.frames_muted == 2
        firmware.unmute(frozenset({0x701}))
        firmware.send(0x701, b"\x05")
        msg = master.recv(0.5)
        assert msg is not None and msg.arbitration_id == 0x701
    finally:
        firmware.close()
        master.shutdown()


def test_frames_nobody_subscribed_are_counted_as_unhandled() -> None:
    firmware, master = _pair()
    seen: list[tuple[bytes, int]] = []
    try:
        firmware.subscribe(0x080, lambda data, now_us: seen.append((data, now_us)))
        master.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
        master.send(can.Message(arbitration_id=0x123, data=b"\x00", is_extended_id=False))
        master.send(can.Message(arbitration_id=0x080, is_extended_id=False, is_error_frame=True))
        for _ in range(100):
            firmware.step(1_000)
            if firmware.frames_received == 3:
                break
        assert seen == [(b"", 1_000)]
        assert (firmware.frames_received, firmware.frames_unhandled) == (3, 2)
    finally:
        firmware.close()
        master.shutdown()
