"""MAVLink 2 over a serial line (pyserial), or over a pseudo-terminal pair for tests and demos.

A serial line is a byte stream: frames are cut out of it by their length header
(:func:`hil.links.mavlink.frame_length`); bytes that do not start a frame, or a frame whose CRC fails, are
skipped one byte at a time until the next good frame (as pymavlink's robust parser does) and reported
once per run of garbage. The line is point to point, so there is no source to authenticate: the peer is
whatever is on the other end (with a signing key, only frames signed with it count).

The baud rate is a byte budget: 8N1 framing carries ``baud / 10`` bytes per second, so one control tick
of ``period_us`` carries :func:`budget_per_tick` bytes. The harness checks before the run that the frames
of one tick fit (a run that would not fit is refused at start, never thinned silently), and at run time
never writes more than the budget in one tick: a frame over it is not sent and counted
(``tx_over_budget``). :attr:`SerialLink.tick_bytes` against :attr:`SerialLink.budget` is the utilisation.
"""

from __future__ import annotations

import contextlib
import os
import pty
import select
import tty
from typing import Any, Protocol

from hil.links.mavlink import MavlinkCodec, Received, frame_length

__all__ = ["SerialLink", "budget_per_tick", "open_pty", "open_serial"]

_READ_CHUNK = 65536
_READS_PER_POLL = 8
_MAX_PENDING = 1 << 20  # bytes waiting for a slow reader before they are dropped


def budget_per_tick(baud: int, period_us: int) -> int:
    """Bytes one tick of ``period_us`` carries at ``baud`` (8N1: 10 bits a byte)."""
    return baud * period_us // 10_000_000


class _Port(Protocol):
    def fileno(self) -> int: ...
    def read(self, n: int) -> bytes: ...
    def write(self, data: bytes) -> int | None: ...
    def close(self) -> None: ...


class _FdPort:
    """The master end of a pty as a non-blocking port."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        os.set_blocking(fd, False)

    def fileno(self) -> int:
        return self.fd

    def read(self, n: int) -> bytes:
        try:
            return os.read(self.fd, n)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:  # EIO: no process has the other end open
            return b""

    def write(self, data: bytes) -> int:
        try:
            return os.write(self.fd, data)
        except (BlockingIOError, InterruptedError):
            return 0
        except OSError:
            return 0

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.fd)


class _PySerialPort:
    """A pyserial port (any ``serial_for_url`` URL) in non-blocking mode."""

    def __init__(self, ser: Any) -> None:
        self.ser = ser

    def fileno(self) -> int:
        return int(self.ser.fileno())

    def read(self, n: int) -> bytes:
        try:
            waiting = self.ser.in_waiting
            return bytes(self.ser.read(min(n, waiting))) if waiting else b""
        except (OSError, ValueError):
            return b""

    def write(self, data: bytes) -> int:
        try:
            return int(self.ser.write(data) or 0)
        except (OSError, ValueError):
            return 0
        except Exception:  # pyserial's SerialTimeoutException when nothing could be written
            return 0

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.ser.close()


class SerialLink(MavlinkCodec):
    """A MAVLink 2 link on a byte stream at ``baud``; ``budget`` bytes per tick once :meth:`new_tick` set it."""

    def __init__(self, system: int, component: int, port: _Port, baud: int, name: str) -> None:
        super().__init__(system, component)
        self._port = port
        self.baud = baud
        self.name = name
        self.remote: str | None = None  # set once a frame came: the line's other end
        self.refused_new: list[str] = []
        self.budget: int | None = None
        self.tick_bytes = 0
        self._rx = bytearray()
        self._garbage = bytearray()
        self._out: list[bytes] = []
        self._pending = b""
        self._extra: list[Any] = []  # the pty's other end, kept open for the run

    def describe(self) -> str:
        """The link as a URL."""
        return f"serial:{self.name}:{self.baud}"

    def peer(self) -> str:
        return "the other end of the line" if self.remote is None else self.remote

    def new_tick(self, rx_budget: int | None = None, byte_budget: int | None = None) -> None:
        """Start a tick: ``byte_budget`` bytes may be written until the next call (None: no cap)."""
        self.budget = byte_budget
        self.tick_bytes = 0

    def send_bytes(self, buf: bytes) -> bool:
        """Queue a frame; False (and counted) when it would exceed this tick's byte budget."""
        if self.budget is not None and self.tick_bytes + len(buf) > self.budget:
            self.stats.tx_over_budget += 1
            return False
        self.tick_bytes += len(buf)
        self._out.append(buf)
        self.stats.tx_messages += 1
        self.stats.tx_bytes += len(buf)
        return True

    def flush(self) -> None:
        """Write what is queued (what the line does not take now is written at the next flush)."""
        if not self._out and not self._pending:
            return
        data = self._pending + b"".join(self._out)
        self._out.clear()
        n = self._port.write(data) or 0
        rest = data[n:]
        self._pending = rest if len(rest) <= _MAX_PENDING else b""

    def poll(self, timeout_s: float = 0.0) -> list[Received]:
        """Frames that arrived, waiting up to ``timeout_s`` (wall clock) for the first bytes."""
        self.flush()
        if timeout_s > 0:
            ready, _, _ = select.select([self._port.fileno()], [], [], timeout_s)
            if not ready:
                return []
        for _ in range(_READS_PER_POLL):
            chunk = self._port.read(_READ_CHUNK)
            if not chunk:
                break
            self.stats.rx_datagrams += 1
            self.stats.rx_bytes += len(chunk)
            self._rx += chunk
        return self._frames()

    def _frames(self) -> list[Received]:
        out: list[Received] = []
        buf = self._rx
        i = 0
        while i < len(buf):
            if buf[i] not in (0xFD, 0xFE):
                self._garbage.append(buf[i])
                i += 1
                continue
            n = frame_length(buf, i)
            if n == 0 or i + n > len(buf):
                break  # the rest of the frame is still on the line
            unsigned = self.stats.rx_unsigned
            bad = self.stats.rx_bad
            got = self.parse(bytes(buf[i : i + n]))
            if any(f.msg is not None for f in got):
                self._emit_garbage(out)
                out.extend(got)
                if self.remote is None:
                    self.remote = f"the other end of {self.name}"
                i += n
            elif self.stats.rx_unsigned > unsigned:
                self.stats.rx_bad = bad  # counted as refused, not as line noise
                key = f"{self.name} (unsigned)"
                if key not in self.stats.refused_by_source:
                    self.refused_new.append(key)
                self.stats.refused_by_source[key] = self.stats.refused_by_source.get(key, 0) + 1
                self.stats.rx_refused += 1
                i += n
            else:
                self.stats.rx_bad = bad  # resync byte by byte; counted once per run of garbage
                self._garbage.append(buf[i])
                i += 1
        del buf[:i]
        if len(buf) > _READ_CHUNK:  # a "frame" that never completes: garbage
            self._garbage += buf
            buf.clear()
        if self._garbage and (not buf or len(self._garbage) > 4096):
            self._emit_garbage(out)
        return out

    def _emit_garbage(self, out: list[Received]) -> None:
        if self._garbage:
            self.stats.rx_bad += 1
            out.append(Received(bytes(self._garbage), None, "bytes that are no MAVLink frame"))
            self._garbage.clear()

    def close(self) -> None:
        self._port.close()
        for e in self._extra:
            e.close()


def open_serial(device: str, baud: int, system: int, component: int) -> SerialLink:
    """A link on ``device`` (any pyserial ``serial_for_url`` name) at ``baud``; OSError when it cannot open."""
    import serial

    try:
        ser = serial.serial_for_url(device, baudrate=baud, timeout=0, write_timeout=0)
    except (serial.SerialException, ValueError) as exc:
        raise OSError(str(exc)) from None
    return SerialLink(system, component, _PySerialPort(ser), baud, device)


def open_pty(baud: int, system: int, component: int) -> tuple[SerialLink, str]:
    """A pseudo-terminal pair: the link on the master end, and the device path of the other end."""
    master, slave = pty.openpty()
    tty.setraw(slave)  # no echo, no line editing: the other end sees the bytes as written
    path = os.ttyname(slave)
    link = SerialLink(system, component, _FdPort(master), baud, path)
    link._extra.append(_FdPort(slave))  # held open so the master never reads EIO before the peer opens
    return link, path
