"""NMT slave with heartbeat producer (CiA 301), stepped by the node's firmware tick."""

from __future__ import annotations

from collections.abc import Callable

from interfaces.can.canopen_protocol import NmtCommand, NmtState


class NmtSlave:
    def __init__(self, node_id: int, send_heartbeat: Callable[[bytes], None],
                 on_reset: Callable[[bool], None]) -> None:
        """`on_reset(application)` re-initialises the node: True for reset node (application and
        communication objects), False for reset communication."""
        self.node_id = node_id
        self.state: NmtState | None = None  # None: not yet initialised (powering up)
        self.heartbeat_period_ms = 0
        self._send_heartbeat = send_heartbeat
        self._on_reset = on_reset
        self._next_heartbeat_us = 0
        self._boot_at_us: int | None = None

    def power_on(self, boot_at_us: int) -> None:
        self.state = None
        self._boot_at_us = boot_at_us

    def on_command(self, data: bytes, now_us: int) -> None:
        if len(data) != 2 or data[1] not in (0, self.node_id) or self.state is None:
            return
        command = data[0]
        if command == NmtCommand.START:
            self.state = NmtState.OPERATIONAL
        elif command == NmtCommand.STOP:
            self.state = NmtState.STOPPED
        elif command == NmtCommand.ENTER_PRE_OPERATIONAL:
            self.state = NmtState.PRE_OPERATIONAL
        elif command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
            self._on_reset(command == NmtCommand.RESET_NODE)
            self._boot(now_us)

    def set_heartbeat_period(self, period_ms: int, now_us: int) -> None:
        self.heartbeat_period_ms = period_ms
        self._next_heartbeat_us = now_us + period_ms * 1000

    def _boot(self, now_us: int) -> None:
        self._boot_at_us = None
        self.state = NmtState.PRE_OPERATIONAL
        self._send_heartbeat(bytes([NmtState.BOOT_UP]))
        if self.heartbeat_period_ms:
            self._next_heartbeat_us = now_us + self.heartbeat_period_ms * 1000

    def tick(self, now_us: int) -> None:
        if self._boot_at_us is not None and now_us >= self._boot_at_us:
            self._boot(now_us)
        if self.state is None or not self.heartbeat_period_ms or now_us < self._next_heartbeat_us:
            return
        self._send_heartbeat(bytes([self.state]))
        self._next_heartbeat_us += self.heartbeat_period_ms * 1000
