"""The wire side of the harness, the only part of ``hil`` a controller imports: frames, messages, links."""

__all__ = [
    "can",
    "can_route",
    "cbuild",
    "channels",
    "contract",
    "frames",
    "link",
    "mavlink",
    "model",
    "peer",
    "protocol",
    "serial",
    "udp",
]
