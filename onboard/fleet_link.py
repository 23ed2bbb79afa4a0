"""The vehicle's VDA 5050 link to master control over a `Transport` (Zenoh).

Subscribes to its `order` and `instantActions` topics, publishes `state`, `visualization`,
`connection` (backed by a liveliness token: if the vehicle dies, the token goes and the fleet sees
CONNECTIONBROKEN, as MQTT's last will does) and `factsheet`. Every message sent is built from the
typed messages and validates against the official schemas (the tests prove it, for every message type
fully populated and for what a SIL run sends; the send path does not validate: it runs in the onboard
cycle, decision 59); every message received is validated and a malformed one becomes a reason in
`rejected` instead of an exception.

Sending queues the payload for the transport's sender thread (interfaces/zenoh_transport.py): the Zenoh
put is off the onboard cycle. When that queue is full (Zenoh has taken nothing for many seconds) the
message is dropped and counted in `stats.not_sent`, with the transport's error kept in
`stats.last_send_error`: every message the link sends is superseded by the next of its topic, and the
fleet notices a silent vehicle by its own timeouts, while the onboard cycle goes on (decision 65).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from interfaces.transport import Clock, Token, Transport, iso_timestamp
from interfaces.vda5050 import (
    PROTOCOL_VERSION,
    Connection,
    ConnectionState,
    Factsheet,
    HeaderIds,
    InstantActions,
    Message,
    MessageRejected,
    Order,
    Topic,
    decode,
    encode,
    topic_key,
)
from interfaces.zenoh_transport import SendQueueFullError


@dataclass
class Inbound:
    orders: list[Order] = field(default_factory=list)
    instant_actions: list[InstantActions] = field(default_factory=list)
    rejected: list[tuple[Topic, list[str]]] = field(default_factory=list)


@dataclass
class LinkStats:
    sent: dict[str, int] = field(default_factory=dict)
    received: dict[str, int] = field(default_factory=dict)
    rejected: int = 0
    not_sent: dict[str, int] = field(default_factory=dict)  # refused by a full send queue, per topic
    last_send_error: str = ""


class FleetLink:
    def __init__(self, transport: Transport, clock: Clock, manufacturer: str, serial_number: str) -> None:
        self.manufacturer = manufacturer
        self.serial_number = serial_number
        self._transport = transport
        self._clock = clock
        self._headers = HeaderIds()
        self._outlets = {t: transport.publisher(topic_key(manufacturer, serial_number, t))
                         for t in (Topic.STATE, Topic.VISUALIZATION, Topic.CONNECTION, Topic.FACTSHEET)}
        self._order_inbox = transport.subscribe(topic_key(manufacturer, serial_number, Topic.ORDER))
        self._actions_inbox = transport.subscribe(topic_key(manufacturer, serial_number, Topic.INSTANT_ACTIONS))
        self._token: Token | None = None
        self.stats = LinkStats()

    def header(self, topic: Topic) -> tuple[int, str, str, str, str]:
        """The header fields of the next message on `topic`, in message order (headerId counts per
        topic)."""
        return (self._headers.next(topic), iso_timestamp(self._clock.utc()), PROTOCOL_VERSION,
                self.manufacturer, self.serial_number)

    def go_online(self, factsheet: Factsheet) -> None:
        if self._token is not None:
            return  # already online: one token per vehicle
        self._token = self._transport.declare_token(topic_key(self.manufacturer, self.serial_number, Topic.CONNECTION))
        self.send(Connection(*self.header(Topic.CONNECTION), connection_state=ConnectionState.ONLINE))
        self.send(factsheet)

    def go_offline(self) -> None:
        self.send(Connection(*self.header(Topic.CONNECTION), connection_state=ConnectionState.OFFLINE))
        if self._token is not None:
            self._token.undeclare()
            self._token = None

    def send(self, message: Message) -> None:
        topic = message.TOPIC
        try:
            self._outlets[topic].put(encode(message))
        except SendQueueFullError as error:
            self.stats.not_sent[topic] = self.stats.not_sent.get(topic, 0) + 1
            self.stats.last_send_error = str(error)
            return
        self.stats.sent[topic] = self.stats.sent.get(topic, 0) + 1

    def receive(self) -> Inbound:
        inbound = Inbound()
        for topic, inbox in ((Topic.ORDER, self._order_inbox), (Topic.INSTANT_ACTIONS, self._actions_inbox)):
            for received in inbox.drain():
                self.stats.received[topic] = self.stats.received.get(topic, 0) + 1
                try:
                    message = decode(topic, received.payload)
                except MessageRejected as rejected:
                    self.stats.rejected += 1
                    inbound.rejected.append((topic, rejected.reasons))
                    continue
                if (message.manufacturer, message.serial_number) != (self.manufacturer, self.serial_number):
                    self.stats.rejected += 1
                    inbound.rejected.append((topic, [f"addressed to {message.manufacturer}/{message.serial_number}"]))
                elif isinstance(message, Order):
                    inbound.orders.append(message)
                elif isinstance(message, InstantActions):
                    inbound.instant_actions.append(message)
        return inbound
