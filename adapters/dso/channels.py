"""Several FlexChannels as one (the folder and the HTTP API at once): envelopes and lifecycle
messages go to every channel, an answer to the channel its message came from. Touches nothing
itself."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from prosumer_daemon.ports import FlexChannel, Incoming


class Channels:
    """``receive`` from each channel in turn (their order kept), route ``reply``/``reject``."""

    def __init__(self, channels: Sequence[FlexChannel]):
        self.channels = list(channels)

    def receive(self) -> list[Incoming]:
        out = []
        for k, ch in enumerate(self.channels):
            out += [replace(inc, meta={**inc.meta, "channel": k}) for inc in ch.receive()]
        return out

    def publish(self, message: dict) -> None:
        for ch in self.channels:
            ch.publish(message)

    def _origin(self, incoming: Incoming) -> FlexChannel:
        return self.channels[int(incoming.meta.get("channel", 0))]

    def reply(self, incoming: Incoming, message: dict) -> None:
        self._origin(incoming).reply(incoming, message)

    def reject(self, incoming: Incoming, reason: str) -> None:
        origin = self._origin(incoming)
        reject = getattr(origin, "reject", None)
        if reject is not None:
            reject(incoming, reason)
        else:
            origin.reply(incoming, {"type": "Error", "reason_code": "MALFORMED",
                                    "reason": reason})
