"""The link interface and link URLs: one spelling on both sides of the wire.

    udp:HOST:PORT        MAVLink 2 over UDP (the harness binds HOST:PORT, 0 = a free port;
                         the controller sends to it)
    serial:DEVICE:BAUD   MAVLink 2 over a serial line (pyserial; DEVICE may be any serial_for_url name)
    pty:BAUD             harness only: a pseudo-terminal pair; the harness keeps one end and hands the
                         controller the other as serial:/dev/pts/N:BAUD

A :class:`Link` sends frames, polls received frames and keeps its statistics; the adapters are
:class:`hil.links.udp.MavlinkEndpoint` and :class:`hil.links.serial.SerialLink` (CAN:
:class:`hil.links.can.CanLink` over any python-can interface). Models: pymavlink's
``mavlink_connection`` URLs and pyserial's ``serial_for_url``.

A signing key file (``--signing-key FILE``) holds the 32-byte MAVLink 2 secret key as 64 hex digits, or
any passphrase, whose SHA-256 is the key (as MAVProxy's ``signing setup``).
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

from hil.links.mavlink import LinkStats, Received

__all__ = ["Link", "LinkUrl", "load_key", "parse_url", "signing_timestamp"]

#: 2015-01-01T00:00:00Z, the epoch of MAVLink 2 signing timestamps
_SIGNING_EPOCH_S = 1420070400


class Link(Protocol):
    """A MAVLink transport: frames out, frames in, counters."""

    stats: LinkStats
    remote: Any

    def pack(self, msg: Any) -> bytes: ...
    def send_bytes(self, buf: bytes) -> bool: ...
    def queue(self, msg: Any) -> bytes: ...
    def send(self, msg: Any) -> bytes: ...
    def flush(self) -> None: ...
    def poll(self, timeout_s: float = 0.0) -> list[Received]: ...
    def describe(self) -> str: ...
    def peer(self) -> str: ...
    def close(self) -> None: ...


@dataclass(frozen=True)
class LinkUrl:
    """A parsed link URL (see the module docstring)."""

    scheme: Literal["udp", "serial", "pty"]
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.scheme == "udp":
            return f"udp:{self.host}:{self.port}"
        if self.scheme == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"pty:{self.baud}"


def _baud(text: str, url: str) -> int:
    if not text.isdigit() or not 50 <= int(text) <= 20_000_000:
        raise ValueError(f"link {url!r}: baud {text!r} is not a rate in 50..20000000")
    return int(text)


def parse_url(url: str) -> LinkUrl:
    """``udp:HOST:PORT``, ``serial:DEVICE:BAUD`` or ``pty:BAUD``; ValueError (one line) otherwise.

    ``udpout:`` and ``udpin:`` (pymavlink's spellings) are read as ``udp:``.
    """
    scheme, _, rest = url.partition(":")
    if scheme in ("udp", "udpout", "udpin"):
        host, _, port = rest.rpartition(":")
        host = host.strip("[]")
        if not host or not port.isdigit() or int(port) > 65535:
            raise ValueError(f"link {url!r}: expected udp:HOST:PORT")
        return LinkUrl("udp", host=host, port=int(port))
    if scheme == "serial":
        device, _, baud = rest.rpartition(":")
        if not device:
            raise ValueError(f"link {url!r}: expected serial:DEVICE:BAUD")
        return LinkUrl("serial", device=device, baud=_baud(baud, url))
    if scheme == "pty":
        return LinkUrl("pty", baud=_baud(rest, url))
    raise ValueError(f"link {url!r}: expected udp:HOST:PORT, serial:DEVICE:BAUD or pty:BAUD")


def load_key(path: str | Path) -> bytes:
    """The 32-byte signing key in ``path``; ValueError (one line) when the file cannot be read or is empty."""
    try:
        raw = Path(path).read_bytes().strip()
    except OSError as exc:
        raise ValueError(f"--signing-key {path}: {exc.strerror or exc}") from None
    if not raw:
        raise ValueError(f"--signing-key {path}: the file is empty (expected 64 hex digits or a passphrase)")
    text = raw.decode(errors="replace")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(raw).digest()


def signing_timestamp() -> int:
    """Now on the signing clock (10 us units since 2015-01-01): a fresh start for every run's streams."""
    return int((time.time() - _SIGNING_EPOCH_S) * 100_000)
