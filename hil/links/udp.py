"""MAVLink 2 over UDP: one endpoint, its socket, who may talk to it, and its receive budget.

Each UDP datagram holds whole MAVLink frames (parsed by :class:`hil.links.mavlink.MavlinkCodec`). Which
sources count is the endpoint's ``accept`` policy, asked once per new source address: the harness's
plant link accepts only sockets of the controller process it started (``hil.links.peer``), or a peer fixed
by ``--peer``, or (with a signing key) anyone whose frames carry a good signature. A datagram from any
other source is refused before it is parsed: counted per source, never decoded, never recorded.

A receive call reads a bounded number of datagrams, so a flood can never keep the caller from looking at
its wall-clock deadline; per tick the caller may also cap the total (:meth:`MavlinkEndpoint.new_tick`).
"""

from __future__ import annotations

import contextlib
import select
import socket
from collections.abc import Callable

from hil.links.mavlink import LinkStats, MavlinkCodec, Received

__all__ = ["LOOPBACK", "LinkStats", "MavlinkEndpoint", "Received", "is_loopback"]

LOOPBACK = "127.0.0.1"
_MAX_DATAGRAM = 8192
#: datagrams one :meth:`MavlinkEndpoint.poll` call reads at most (then the caller checks its deadline)
READ_PER_POLL = 512
#: new source addresses checked against the accept policy per tick at most (a /proc scan each)
CHECKS_PER_TICK = 16


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class MavlinkEndpoint(MavlinkCodec):
    """A MAVLink 2 endpoint on a UDP socket (bound to loopback unless told otherwise).

    ``remote`` is where frames go; when it is None, it is learned from the first accepted datagram that
    parses (as PX4 SITL learns its peer), so the harness can bind port 0 and hand the port to the
    controller. ``accept(addr) -> bool`` decides whether a new source counts (default: every source).
    """

    def __init__(
        self,
        system: int,
        component: int,
        bind: tuple[str, int] = (LOOPBACK, 0),
        remote: tuple[str, int] | None = None,
        accept: Callable[[tuple[str, int]], bool] | None = None,
        sock: socket.socket | None = None,
    ) -> None:
        super().__init__(system, component)
        if (
            sock is None
        ):  # else: a socket bound already (a controller was pointed at it before the link existed)
            family = socket.AF_INET6 if ":" in bind[0] else socket.AF_INET
            sock = socket.socket(family, socket.SOCK_DGRAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            sock.bind(bind)
        self.sock = sock
        self.sock.setblocking(False)
        self.remote = remote
        # True: answer whoever sent the last valid datagram (a ground station that reconnects); False: the
        # first peer stays the peer (the controller link).
        self.follow_peer = False
        self.accept = accept
        self._sources: dict[tuple[str, int], bool] = {}
        self.refused_new: list[str] = []  # sources refused for the first time, for the caller to log
        self.rx_budget: int | None = None  # datagrams still to read this tick (None: no cap)
        self._checks_left = CHECKS_PER_TICK
        self._out: list[bytes] = []
        self._out_len = 0

    @property
    def port(self) -> int:
        """The UDP port this endpoint is bound to."""
        return int(self.sock.getsockname()[1])

    def describe(self) -> str:
        """The link as a URL, for verdicts and logs."""
        host, port = self.sock.getsockname()[:2]
        return f"udp:{host}:{port}"

    def peer(self) -> str:
        """Who is on the other end, for verdicts and logs."""
        return "none yet" if self.remote is None else f"udp:{self.remote[0]}:{self.remote[1]}"

    def new_tick(self, rx_budget: int | None) -> None:
        """Start a tick: at most ``rx_budget`` datagrams are read until the next call (None: no cap)."""
        self.rx_budget = rx_budget
        self._checks_left = CHECKS_PER_TICK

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

    def _accepted(self, addr: tuple[str, int]) -> bool:
        known = self._sources.get(addr)
        if known is not None:
            return known
        if self.accept is None:
            self._sources[addr] = True
            return True
        if self._checks_left <= 0:
            return False  # not decided this tick; looked at again on a later one
        self._checks_left -= 1
        ok = bool(self.accept(addr))
        if len(self._sources) < 65536:
            self._sources[addr] = ok
        return ok

    def _refuse(self, addr: tuple[str, int]) -> None:
        key = f"{addr[0]}:{addr[1]}"
        s = self.stats
        s.rx_refused += 1
        n = s.refused_by_source.get(key)
        if n is None:
            if len(s.refused_by_source) >= 1000:
                key = "others"
                n = s.refused_by_source.get(key, 0)
            else:
                self.refused_new.append(key)
                n = 0
        s.refused_by_source[key] = n + 1

    def poll(self, timeout_s: float = 0.0) -> list[Received]:
        """What has arrived from accepted sources, waiting up to ``timeout_s`` (wall clock) for the first
        datagram; reads at most :data:`READ_PER_POLL` datagrams (and what is left of the tick's budget)."""
        out: list[Received] = []
        if self.rx_budget is not None and self.rx_budget <= 0:
            if timeout_s > 0:
                select.select([], [], [], timeout_s)  # the caller's deadline still passes
            return out
        if timeout_s > 0:
            ready, _, _ = select.select([self.sock], [], [], timeout_s)
            if not ready:
                return out
        n = READ_PER_POLL if self.rx_budget is None else min(READ_PER_POLL, self.rx_budget)
        read = 0
        while read < n:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            read += 1
            src = (addr[0], addr[1])
            self.stats.rx_datagrams += 1
            self.stats.rx_bytes += len(data)
            if not self._accepted(src):
                self._refuse(src)
                continue
            unsigned = self.stats.rx_unsigned
            frames = self.parse(data)
            if self.stats.rx_unsigned > unsigned:
                # unsigned or wrongly signed: refused like a stranger (counted, never recorded)
                self._refuse(src)
                frames = [f for f in frames if f.error != "Invalid signature"]
            if (self.remote is None or self.follow_peer) and any(f.msg is not None for f in frames):
                self.remote = src
            out.extend(frames)
        if self.rx_budget is not None:
            self.rx_budget -= read
            if self.rx_budget <= 0:
                self.stats.rx_over_budget += 1
        return out

    def close(self) -> None:
        self.sock.close()
