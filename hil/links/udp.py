"""MAVLink 2 over UDP on loopback: one endpoint, its socket, its parser and its counters.

Each UDP datagram holds whole MAVLink frames, so the parser is reset after every datagram: garbage in one
datagram is counted once and cannot swallow the frames of the next one.
"""

from __future__ import annotations

import contextlib
import select
import socket
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

LOOPBACK = "127.0.0.1"
_MAX_DATAGRAM = 8192


@dataclass
class LinkStats:
    """Counters of one endpoint. ``rx_bad`` counts frames that failed to parse (bad CRC, garbage)."""

    rx_datagrams: int = 0
    rx_bytes: int = 0
    rx_messages: int = 0
    rx_bad: int = 0
    tx_messages: int = 0
    tx_bytes: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Received:
    """One received frame: its bytes as they came, the decoded message (None when bad) and why not."""

    data: bytes
    msg: Any
    error: str = ""


class MavlinkEndpoint:
    """A MAVLink 2 endpoint on a UDP socket bound to loopback.

    ``remote`` is where frames go; when it is None, it is learned from the first datagram that parses
    (as PX4 SITL learns its peer), so the harness can bind port 0 and hand the port to the controller.
    """

    def __init__(
        self,
        system: int,
        component: int,
        bind: tuple[str, int] = (LOOPBACK, 0),
        remote: tuple[str, int] | None = None,
    ) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.remote = remote
        self.mav = mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
        self.mav.robust_parsing = True
        self.stats = LinkStats()
        self._out: list[bytes] = []
        self._out_len = 0

    @property
    def port(self) -> int:
        """The UDP port this endpoint is bound to."""
        return int(self.sock.getsockname()[1])

    def pack(self, msg: Any) -> bytes:
        """Serialise ``msg`` with this endpoint's system/component ids and sequence number."""
        buf: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def queue(self, msg: Any) -> bytes:
        """Pack ``msg`` and queue it for the next :meth:`flush`; returns the bytes."""
        buf = self.pack(msg)
        return buf if self.send_bytes(buf) else b""

    def send(self, msg: Any) -> bytes:
        """Pack and send ``msg`` now; returns the bytes (empty when no remote is known yet)."""
        buf = self.pack(msg)
        ok = self.send_bytes(buf)
        self.flush()
        return buf if ok else b""

    def send_bytes(self, buf: bytes) -> bool:
        """Queue raw bytes (possibly altered by a fault) for the remote; False when there is none.

        Frames are coalesced into one datagram until :meth:`flush` (MAVLink allows several frames per
        datagram); the harness flushes before it waits for an answer, so nothing waits in the queue
        while sim time stands still.
        """
        if self.remote is None:
            return False
        if self._out_len + len(buf) > _MAX_DATAGRAM:
            self.flush()
        self._out.append(buf)
        self._out_len += len(buf)
        self.stats.tx_messages += 1
        self.stats.tx_bytes += len(buf)
        return True

    def flush(self) -> None:
        """Send the queued frames as one datagram."""
        if not self._out or self.remote is None:
            return
        data = b"".join(self._out)
        self._out.clear()
        self._out_len = 0
        # A vanished peer is noticed through its process, not through the socket.
        with contextlib.suppress(OSError):
            self.sock.sendto(data, self.remote)

    def poll(self, timeout_s: float = 0.0) -> list[Received]:
        """Everything that has arrived, waiting up to ``timeout_s`` (wall clock) for the first datagram."""
        out: list[Received] = []
        if timeout_s > 0:
            ready, _, _ = select.select([self.sock], [], [], timeout_s)
            if not ready:
                return out
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            self.stats.rx_datagrams += 1
            self.stats.rx_bytes += len(data)
            frames = self._parse(data)
            if self.remote is None and any(f.msg is not None for f in frames):
                self.remote = (addr[0], addr[1])
            out.extend(frames)
        return out

    def _parse(self, data: bytes) -> list[Received]:
        out: list[Received] = []
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises on some malformed frames even when robust
            msgs = []
            out.append(Received(data, None, f"parse error: {exc}"))
        for m in msgs:
            if isinstance(m, mavlink2.MAVLink_bad_data):
                out.append(Received(bytes(m.data), None, str(getattr(m, "reason", "bad data"))))
            else:
                out.append(Received(bytes(m.get_msgbuf()), m))
        leftover = len(self.mav.buf) - self.mav.buf_index
        if leftover > 0:
            out.append(Received(bytes(self.mav.buf[self.mav.buf_index :]), None, "truncated frame"))
        self._reset_parser()
        for f in out:
            if f.msg is None:
                self.stats.rx_bad += 1
            else:
                self.stats.rx_messages += 1
        return out

    def _reset_parser(self) -> None:
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        self.mav.have_prefix_error = False

    def close(self) -> None:
        self.sock.close()
