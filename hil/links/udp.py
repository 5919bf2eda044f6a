"""MAVLink 2 over UDP: one endpoint, its socket, who may talk to it, and its receive budget.

Each UDP datagram holds whole MAVLink frames (parsed by :class:`hil.links.mavlink.MavlinkCodec`). Which
sources count is the endpoint's ``accept`` policy, asked once per new source address: the harness's
plant link accepts only sockets of the controller process it started (``hil.links.peer``), or a peer fixed
by ``--peer``, or (with a signing key) anyone whose frames carry a good signature. A datagram from any
other source is refused before it is parsed: counted per source, never decoded, never recorded.

A receive call reads a bounded number of datagrams, so a flood can never keep the caller from looking at
its wall-clock deadline; per tick the caller may also cap the total (:meth:`MavlinkEndpoint.new_tick`).

A *pinned* endpoint (``pin=True``: the plant's link and the controller's) ``connect()``s its socket to the
peer once the peer is known, so the kernel queues only the peer's datagrams on it and a stranger's flood
never competes for its queue. A second socket on the same port (``SO_REUSEPORT`` on both; Linux prefers
the connected socket for the peer's 4-tuple) takes everyone else's datagrams; a few are read per poll
(:data:`STRANGERS_PER_POLL`) and counted per source, and what the kernel dropped of the rest is read from
that socket's drop counter in /proc (:meth:`MavlinkEndpoint.count_kernel_drops`: ``rx_refused_dropped``).
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
from collections.abc import Callable

from hil.links.mavlink import LinkStats, MavlinkCodec, Received

__all__ = ["LOOPBACK", "LinkStats", "MavlinkEndpoint", "Received", "bound_socket", "is_loopback"]

LOOPBACK = "127.0.0.1"
_MAX_DATAGRAM = 8192
#: datagrams one :meth:`MavlinkEndpoint.poll` call reads at most (then the caller checks its deadline)
READ_PER_POLL = 512
#: new source addresses checked against the accept policy per tick at most (a /proc scan each)
CHECKS_PER_TICK = 16
#: stranger datagrams a pinned endpoint reads per poll at most (counted per source, never parsed)
STRANGERS_PER_POLL = 64


def bound_socket(bind: tuple[str, int], pin: bool = False) -> socket.socket:
    """A UDP socket bound to ``bind`` with a 2 MB receive buffer; ``pin``: with ``SO_REUSEPORT`` (set
    before the bind), so that a :class:`MavlinkEndpoint` on it can be pinned to its peer later."""
    family = socket.AF_INET6 if ":" in bind[0] else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        if pin and hasattr(socket, "SO_REUSEPORT"):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        sock.bind(bind)
    except BaseException:
        sock.close()
        raise
    return sock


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
        pin: bool = False,
        sock: socket.socket | None = None,
    ) -> None:
        super().__init__(system, component)
        # pinned: connect() to the peer once known (see the module docstring); strangers on a second socket
        self.pin = pin and hasattr(socket, "SO_REUSEPORT")
        if sock is None:
            sock = bound_socket(bind, self.pin)
        elif self.pin:  # a socket bound already (a controller was pointed at it before the link existed)
            self.pin = bool(sock.getsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT))
        self.sock = sock
        self.strangers: socket.socket | None = None
        self.sock.setblocking(False)
        self.remote = remote
        # True: answer whoever sent the last valid datagram (a ground station that reconnects); False: the
        # first peer stays the peer (the controller link).
        self.follow_peer = False
        self.accept = accept
        self._sources: dict[tuple[str, int], bool] = {}
        self.refused_new: list[str] = []  # sources refused for the first time, for the caller to log
        self.rx_budget: int | None = None  # datagrams still to read this tick (None: no cap)
        # when a list: each poll fills it with the source of each frame it returns (same order)
        self.frame_sources: list[tuple[str, int]] | None = None
        self._checks_left = CHECKS_PER_TICK
        self._out: list[bytes] = []
        self._out_len = 0
        if self.pin and remote is not None:
            self._pin(remote)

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

    def _pin(self, addr: tuple[str, int]) -> None:
        """Connect the socket to ``addr`` (the kernel then queues only its datagrams there) and open the
        stranger socket beside it on the same port. Any failure leaves the endpoint as it was (unpinned):
        the accept check still refuses strangers, only without the kernel's help."""
        if self.strangers is not None:
            return
        try:
            self.sock.connect(addr)
        except OSError:
            return
        s = socket.socket(self.sock.family, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            s.bind(self.sock.getsockname()[:2])
        except OSError:
            s.close()
            return
        s.setblocking(False)
        self.strangers = s

    def _read_strangers(self) -> None:
        """Count up to :data:`STRANGERS_PER_POLL` stranger datagrams per source (never parsed) and the
        kernel's drops of the rest."""
        s = self.strangers
        if s is None:
            return
        for _ in range(STRANGERS_PER_POLL):
            try:
                _data, addr = s.recvfrom(1)  # the source is all that counts: never parsed
            except OSError:  # empty (BlockingIOError), or an ICMP error of an earlier send
                break
            self.stats.rx_datagrams += 1
            self._refuse((addr[0], addr[1]))

    def count_kernel_drops(self) -> None:
        """``rx_refused_dropped``: the strangers' datagrams the kernel dropped on the stranger socket
        (its full receive buffer), from /proc (Linux; left as it was elsewhere)."""
        from hil.links.peer import socket_drops

        if self.strangers is not None:
            n = socket_drops(os.fstat(self.strangers.fileno()).st_ino)
            if n is not None:
                self.stats.rx_refused_dropped = n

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
        sources = self.frame_sources
        if sources is not None:
            sources.clear()
        self._read_strangers()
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
                if self.pin:
                    self._pin(src)
            out.extend(frames)
            if sources is not None:
                sources.extend([src] * len(frames))
        if self.rx_budget is not None:
            self.rx_budget -= read
            if self.rx_budget <= 0:
                self.stats.rx_over_budget += 1
        return out

    def close(self) -> None:
        self.sock.close()
        if self.strangers is not None:
            self.strangers.close()
