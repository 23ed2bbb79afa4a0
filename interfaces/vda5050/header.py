"""Header ids: VDA 5050 §6.4 defines headerId per topic, incremented by 1 with each message sent."""

from __future__ import annotations

from interfaces.vda5050.topics import Topic

# headerId is a uint32 (§6.4): after 2**32 - 1 messages on one topic the count starts again at 0.
_HEADER_ID_MODULUS = 2**32


class HeaderIds:
    """The next headerId of each topic one sender publishes; every topic counts from 0 on its own."""

    def __init__(self) -> None:
        self._next: dict[Topic, int] = {}

    def next(self, topic: Topic) -> int:
        """The headerId for the message about to be sent on `topic`."""
        topic = Topic(topic)
        header_id = self._next.get(topic, 0)
        self._next[topic] = (header_id + 1) % _HEADER_ID_MODULUS
        return header_id
