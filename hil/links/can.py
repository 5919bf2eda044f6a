"""CAN wire protocol: the shipped DBC (``aerial_hil.dbc``), encoders, and a counting, never-crashing link.

Frames carry NED (world) and FRD (body) quantities in SI units; see the DBC comments for scales. Every
frame carries sim time in its ``time_us`` signal: 32/48-bit in tactile and HIL_TIME frames, the low
16 bits of the 100 us tick count in the IMU and mocap frames, which :class:`CanLink` unwraps against the
latest full time it saw (see :func:`unwrap_time_us`).

Buses (:func:`open_bus`): ``virtual`` (one process), ``udp_multicast`` on an interface-local IPv6 group
(``ff01::/16`` with flags 0: the kernel never puts these datagrams on a wire) and ``socketcan``.
"""

from __future__ import annotations

import functools
import ipaddress
import math
import socket
import struct
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import can
import cantools
from can.interfaces.udp_multicast.bus import (
    SO_TIMESTAMPNS,
    GeneralPurposeUdpMulticastBus,
    UdpMulticastBus,
)
from can.interfaces.udp_multicast.utils import is_msgpack_installed
from cantools.database.can import Database, Message

__all__ = [
    "DBC_PATH",
    "DEFAULT_GROUP",
    "CanLink",
    "DecodedFrame",
    "LocalUdpMulticastBus",
    "check_group",
    "encode",
    "encode_accel",
    "encode_angular_rate",
    "encode_attitude",
    "encode_hil_time",
    "encode_mocap_position",
    "encode_tactile",
    "free_udp_port",
    "load_database",
    "multicast_interface",
    "open_bus",
    "unwrap_time_us",
]

#: The DBC shipped in the package (``hil/links/aerial_hil.dbc``).
DBC_PATH: Path = Path(str(resources.files("hil.links").joinpath("aerial_hil.dbc")))

#: Default udp_multicast group: interface-local scope (ff01), so frames never leave the host.
DEFAULT_GROUP = "ff01::1:aeb1"

#: Tactile pad name -> DBC message.
TACTILE_MESSAGES: dict[str, str] = {"front": "TACTILE_FRONT", "back": "TACTILE_BACK"}

#: Receive buffer asked for on udp_multicast sockets (bytes; the kernel caps it at net.core.rmem_max).
#: The default (~208 KiB) holds only ~256 datagrams: a 250 Hz sender outruns a receiver stalled ~0.3 s.
UDP_RCVBUF_BYTES = 4 * 1024 * 1024

_TIME_SIGNAL = "time_us"
_COUNTER_SIGNAL = "counter"
#: A time_us field whose wrap period is at least this long is taken as absolute when no reference exists.
_SELF_SUFFICIENT_PERIOD_US = 3600 * 1_000_000


@functools.lru_cache(maxsize=4)
def load_database(path: str | None = None) -> Database:
    """Load (and cache) the CAN database; default: the shipped ``aerial_hil.dbc``."""
    db = cantools.database.load_file(path or str(DBC_PATH), strict=True)
    if not isinstance(db, Database):  # pragma: no cover - a .dbc always loads as a CAN database
        raise TypeError(f"{path or DBC_PATH} is not a CAN database")
    return db


# ----------------------------------------------------------------------------------------------------
# sim time on the wire


def _time_field(msg: Message) -> tuple[int, int] | None:
    """(scale in us per tick, wrap period in us) of a message's ``time_us`` signal, or None."""
    for sig in msg.signals:
        if sig.name == _TIME_SIGNAL:
            scale = int(sig.scale)
            return scale, (1 << sig.length) * scale
    return None


def unwrap_time_us(wrapped_us: int, period_us: int, reference_us: int) -> int:
    """Full sim time (us) for a wrapped stamp: the value ``wrapped_us + k * period_us`` nearest the reference.

    Unambiguous while the true time is within half a period (3.2768 s for the 16-bit frames) of
    ``reference_us``; never negative.
    """
    diff = (wrapped_us - reference_us) % period_us
    if diff >= period_us // 2:
        diff -= period_us
    full = reference_us + diff
    return full if full >= 0 else full + period_us


# ----------------------------------------------------------------------------------------------------
# encoders


def encode(
    name: str,
    signals: Mapping[str, float | int | bool],
    sim_time_us: int,
    db: Database | None = None,
) -> can.Message:
    """Encode one DBC message; ``time_us`` is filled from ``sim_time_us`` (floor to the field's tick).

    ``counter`` defaults to 0 when the message has one and ``signals`` does not. Raises
    ``cantools`` ``EncodeError`` for a missing or out-of-range signal (a bug in the sender).
    """
    if sim_time_us < 0:
        raise ValueError(f"sim_time_us must be >= 0, got {sim_time_us}")
    db = db or load_database()
    msg = db.get_message_by_name(name)
    values: dict[str, float | int] = {k: (int(v) if isinstance(v, bool) else v) for k, v in signals.items()}
    tf = _time_field(msg)
    if tf is not None:
        scale, period = tf
        values[_TIME_SIGNAL] = (sim_time_us % period) // scale * scale
    if _COUNTER_SIGNAL in msg.signal_tree and _COUNTER_SIGNAL not in values:
        values[_COUNTER_SIGNAL] = 0
    data = msg.encode(values, scaling=True, padding=True, strict=True)
    return can.Message(
        arbitration_id=msg.frame_id,
        is_extended_id=msg.is_extended_frame,
        data=data,
        dlc=len(data),
        is_fd=False,
    )


def _saturate(msg_name: str, signal: str, value: float, db: Database) -> float:
    """Clamp a physical value to the DBC range of ``signal`` (what a real sensor does); NaN/inf raise."""
    if not math.isfinite(value):
        raise ValueError(f"{msg_name}.{signal}: non-finite value {value!r}")
    sig = db.get_message_by_name(msg_name).get_signal_by_name(signal)
    lo = sig.minimum if sig.minimum is not None else -math.inf
    hi = sig.maximum if sig.maximum is not None else math.inf
    return min(max(float(value), lo), hi)


def _vector(
    msg_name: str, names: tuple[str, str, str], values: Iterable[float], sim_time_us: int
) -> can.Message:
    db = load_database()
    vals = tuple(values)
    sigs = {n: _saturate(msg_name, n, v, db) for n, v in zip(names, vals, strict=True)}
    return encode(msg_name, sigs, sim_time_us, db)


def encode_tactile(
    pad: str, contact: bool, force_n: float, sim_time_us: int, counter: int = 0
) -> can.Message:
    """TACTILE_FRONT / TACTILE_BACK (``pad`` = "front" / "back"): contact flag, normal force in N
    (positive = compressive, saturates at +-327.67 N), 4-bit rolling ``counter``, sim time in us."""
    try:
        name = TACTILE_MESSAGES[pad]
    except KeyError:
        raise ValueError(f"unknown tactile pad {pad!r}; expected one of {sorted(TACTILE_MESSAGES)}") from None
    db = load_database()
    return encode(
        name,
        {
            "contact": bool(contact),
            "force_n": _saturate(name, "force_n", force_n, db),
            "counter": counter % 16,
        },
        sim_time_us,
        db,
    )


def encode_attitude(roll_rad: float, pitch_rad: float, yaw_rad: float, sim_time_us: int) -> can.Message:
    """ATTITUDE: Euler ZYX of body FRD w.r.t. NED, rad; yaw wrapped to [-pi, pi)."""
    yaw = (yaw_rad + math.pi) % (2.0 * math.pi) - math.pi if math.isfinite(yaw_rad) else yaw_rad
    return _vector("ATTITUDE", ("roll_rad", "pitch_rad", "yaw_rad"), (roll_rad, pitch_rad, yaw), sim_time_us)


def encode_angular_rate(p_rad_s: float, q_rad_s: float, r_rad_s: float, sim_time_us: int) -> can.Message:
    """ANGULAR_RATE: body FRD rates p, q, r in rad/s (saturate at +-32.767 rad/s)."""
    return _vector(
        "ANGULAR_RATE", ("p_rad_s", "q_rad_s", "r_rad_s"), (p_rad_s, q_rad_s, r_rad_s), sim_time_us
    )


def encode_accel(ax_m_s2: float, ay_m_s2: float, az_m_s2: float, sim_time_us: int) -> can.Message:
    """ACCEL: body FRD specific force in m/s^2 (saturates at +-163.8 m/s^2; level at rest: az = -9.81)."""
    return _vector("ACCEL", ("ax_m_s2", "ay_m_s2", "az_m_s2"), (ax_m_s2, ay_m_s2, az_m_s2), sim_time_us)


def encode_mocap_position(
    x_m: float, y_m: float, z_m: float, sim_time_us: int, valid: bool = True
) -> list[can.Message]:
    """MOCAP_POSITION (north, east) + MOCAP_POSITION_Z (down, valid): NED position in m, 0.1 mm scale.

    Two frames with the same ``time_us``; the receiver pairs them on equal sim time.
    """
    db = load_database()
    xy = encode(
        "MOCAP_POSITION",
        {
            "x_m": _saturate("MOCAP_POSITION", "x_m", x_m, db),
            "y_m": _saturate("MOCAP_POSITION", "y_m", y_m, db),
        },
        sim_time_us,
        db,
    )
    z = encode(
        "MOCAP_POSITION_Z",
        {"z_m": _saturate("MOCAP_POSITION_Z", "z_m", z_m, db), "valid": bool(valid)},
        sim_time_us,
        db,
    )
    return [xy, z]


def encode_hil_time(sim_time_us: int, counter: int = 0) -> can.Message:
    """HIL_TIME: full sim time in us (48 bits, exact), the reference for unwrapping 16-bit stamps."""
    return encode("HIL_TIME", {"counter": counter % 16}, sim_time_us)


# ----------------------------------------------------------------------------------------------------
# buses


def check_group(channel: str) -> str:
    """Return the normalised group if ``channel`` is an interface-local IPv6 multicast group (ff01::/16).

    Raises ValueError naming the group for anything else (IPv4, link/site/global scope, unicast,
    the reserved all-nodes/all-routers groups ff01::1 and ff01::2): such traffic could leave the host.
    """
    try:
        addr = ipaddress.IPv6Address(channel)
    except ValueError:
        raise ValueError(
            f"udp_multicast group {channel!r} is not an IPv6 address; only interface-local ff01:: groups "
            f"are allowed (e.g. {DEFAULT_GROUP})"
        ) from None
    packed = addr.packed
    if packed[0] != 0xFF or packed[1] != 0x01:
        raise ValueError(
            f"udp_multicast group {channel!r} is not an interface-local ff01:: group; its traffic could "
            f"leave the host (use e.g. {DEFAULT_GROUP})"
        )
    if int(addr) & ((1 << 112) - 1) in (1, 2):
        raise ValueError(
            f"udp_multicast group {channel!r} is a reserved well-known group; pick another ff01::"
        )
    return str(addr)


def free_udp_port() -> int:
    """A UDP port that is free right now (the kernel's pick for ``[::1]:0``), for a per-run bus."""
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
        s.bind(("::1", 0))
        return int(s.getsockname()[1])


_IFF_UP = 0x1
_IFF_LOOPBACK = 0x8
_IFF_MULTICAST = 0x1000


def multicast_interface() -> tuple[str, int] | None:
    """(name, index) of the interface the kernel routes IPv6 multicast (ff00::/8) through, or None.

    Linux only (reads /proc/net/ipv6_route). Interface-local multicast needs a non-loopback,
    multicast-capable interface that is up: Linux turns any route via ``lo`` into a reject route,
    so ``lo`` cannot carry it even with ``ip link set lo multicast on``.
    """
    try:
        lines = Path("/proc/net/ipv6_route").read_text().splitlines()
    except OSError:
        return None
    best: tuple[int, str] | None = None
    for line in lines:
        cols = line.split()
        if len(cols) < 10 or cols[0] != "ff" + "0" * 30 or cols[1] != "08":
            continue
        dev = cols[9]
        try:
            flags = int(Path(f"/sys/class/net/{dev}/flags").read_text().strip(), 16)
        except (OSError, ValueError):
            continue
        if flags & _IFF_LOOPBACK or not flags & _IFF_UP or not flags & _IFF_MULTICAST:
            continue
        metric = int(cols[5], 16)
        if best is None or metric < best[0]:
            best = (metric, dev)
    if best is None:
        return None
    return best[1], socket.if_nametoindex(best[1])


class _GroupBoundMulticast(GeneralPurposeUdpMulticastBus):
    """python-can's multicast socket, but bound to ``[group%if]:port`` instead of ``[::]:port``.

    Only datagrams sent to the group are delivered, not unicast to the port from anywhere; the
    membership, the outgoing interface and the destination are pinned to one interface index.
    """

    def __init__(self, group: str, port: int, hop_limit: int, ifindex: int, rcvbuf: int) -> None:
        self.ifindex = ifindex
        self.rcvbuf = rcvbuf
        super().__init__(group, port, hop_limit)
        self._send_destination = (group, port, 0, ifindex)  # type: ignore[assignment]

    def _create_socket(self, address_family: socket.AddressFamily) -> socket.socket:
        if address_family != socket.AF_INET6:
            raise can.CanInitializationError(f"{self.group} is not an IPv6 group")
        sock = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, self.hop_limit)
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_LOOP, 1)
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, self.ifindex)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.rcvbuf)
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            self.timestamp_nanosecond = True
            sock.bind((self.group, self.port, 0, self.ifindex))
            mreq = socket.inet_pton(socket.AF_INET6, self.group) + struct.pack("@I", self.ifindex)
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_JOIN_GROUP, mreq)
        except OSError as error:
            sock.close()
            raise can.CanInitializationError(
                f"could not open udp_multicast socket on [{self.group}%{self.ifindex}]:{self.port}: {error}"
            ) from error
        return sock


class LocalUdpMulticastBus(UdpMulticastBus):
    """python-can's ``udp_multicast`` bus restricted to an interface-local ff01:: group (Linux).

    Same wire format (msgpack datagrams) as the stock bus, so ``python -m can.logger -i udp_multicast``
    on the same group and port sees its frames. Differences: the group is checked (:func:`check_group`),
    the socket binds the group (not ``[::]``), the receive buffer is enlarged, classic CAN by default.
    """

    def __init__(
        self,
        channel: str = DEFAULT_GROUP,
        port: int = 0,
        hop_limit: int = 1,
        fd: bool = False,
        mc_interface: str | None = None,
        rcvbuf: int = UDP_RCVBUF_BYTES,
        **kwargs: Any,
    ) -> None:
        group = check_group(channel)
        if not 0 < port < 65536:
            raise ValueError(f"udp_multicast needs an explicit port in 1..65535, got {port}")
        is_msgpack_installed()
        if mc_interface is not None:
            ifname, ifindex = mc_interface, socket.if_nametoindex(mc_interface)
        else:
            found = multicast_interface()
            if found is None:
                raise can.CanInitializationError(
                    f"no interface routes IPv6 multicast for {group}: need a non-loopback interface that is "
                    "up with MULTICAST and an ff00::/8 route (Linux cannot route it via lo)"
                )
            ifname, ifindex = found
        # Deliberately not UdpMulticastBus.__init__: it would bind [::]:port first.
        can.BusABC.__init__(self, group, **kwargs)
        self._multicast = _GroupBoundMulticast(group, port, hop_limit, ifindex, rcvbuf)
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
        self.group = group
        self.port = port
        self.interface_name = ifname
        self.channel_info = f"udp_multicast [{group}%{ifname}]:{port}"


def open_bus(interface: str, channel: str | None = None, **kw: Any) -> can.BusABC:
    """Open a python-can bus.

    - ``virtual``: in-process bus, channel default "aerial-hil".
    - ``udp_multicast``: :class:`LocalUdpMulticastBus`; channel = an ff01:: group (default
      :data:`DEFAULT_GROUP`), ``port=`` keyword (python-can takes the port as a keyword, not in the
      channel); without ``port`` a free one is picked and readable as ``bus.port``: every process on the
      bus must be given the same group and port. Other groups raise ValueError.
    - ``socketcan``: channel default "vcan0" (Linux, needs the kernel's CAN support).
    """
    if interface == "virtual":
        return can.Bus(interface="virtual", channel=channel or "aerial-hil", **kw)
    if interface == "udp_multicast":
        group = check_group(channel if channel is not None else DEFAULT_GROUP)
        port = int(kw.pop("port", 0)) or free_udp_port()
        if sys.platform != "linux":  # pragma: no cover - the project runs on Linux
            return can.Bus(interface="udp_multicast", channel=group, port=port, **kw)
        return LocalUdpMulticastBus(channel=group, port=port, **kw)
    if interface == "socketcan":
        return can.Bus(interface="socketcan", channel=channel or "vcan0", **kw)
    raise ValueError(f"unsupported CAN interface {interface!r}; use virtual, udp_multicast or socketcan")


# ----------------------------------------------------------------------------------------------------
# the link


@dataclass(frozen=True, slots=True)
class DecodedFrame:
    """One received frame, decoded with the DBC.

    ``signals`` are physical values (SI units, NED/FRD); ``timestamp`` is the bus's receive time in s
    (host clock); ``sim_time_us`` is the frame's sim time in us, unwrapped, or None when a 16-bit
    stamp arrived before any full time reference.
    """

    name: str
    signals: dict[str, float | int]
    arbitration_id: int
    dlc: int
    data: bytes
    timestamp: float
    sim_time_us: int | None = None


FrameHook = Callable[[str, can.Message], None]


@dataclass
class CanLink:
    """A bus plus the DBC: encode and send, receive and decode, count what is wrong, never raise on input.

    ``on_frame(direction, msg)`` is called for every raw frame, ``"tx"`` or ``"rx"``, bad ones included.
    Counters: ``frames_tx``, ``frames_rx`` (every frame read from the bus), ``unknown_id`` (not in the
    DBC, or extended ID), ``bad_dlc`` (DLC differs from the DBC length), ``decode_errors`` (cantools
    rejected the payload), ``error_frames``, ``remote_frames``, ``rx_errors`` (the bus raised on read,
    e.g. a datagram that is not a frame).
    """

    bus: can.BusABC
    db: Database = field(default_factory=load_database)
    on_frame: FrameHook | None = None
    max_batch: int = 1000
    frames_tx: int = 0
    frames_rx: int = 0
    unknown_id: int = 0
    bad_dlc: int = 0
    decode_errors: int = 0
    error_frames: int = 0
    remote_frames: int = 0
    rx_errors: int = 0
    time_reference_us: int | None = None
    _counters: dict[str, int] = field(default_factory=dict, repr=False)

    # -- tx --------------------------------------------------------------------------------------

    def send_message(self, msg: can.Message) -> None:
        """Send a raw frame (counted, passed to ``on_frame``)."""
        if msg.timestamp == 0.0:
            msg.timestamp = time.time()
        self.bus.send(msg)
        self.frames_tx += 1
        if self.on_frame is not None:
            self.on_frame("tx", msg)

    def send(self, name: str, signals: Mapping[str, float | int | bool], sim_time_us: int) -> can.Message:
        """Encode DBC message ``name`` stamped with ``sim_time_us`` and send it; returns the frame.

        A ``counter`` signal not given is this link's rolling counter for ``name`` (+1 mod 16).
        """
        values = dict(signals)
        msg_def = self.db.get_message_by_name(name)
        if _COUNTER_SIGNAL in msg_def.signal_tree and _COUNTER_SIGNAL not in values:
            values[_COUNTER_SIGNAL] = self._next_counter(name)
        msg = encode(name, values, sim_time_us, self.db)
        self.send_message(msg)
        return msg

    def send_tactile(self, pad: str, contact: bool, force_n: float, sim_time_us: int) -> can.Message:
        """:func:`encode_tactile` with this link's rolling counter, then send."""
        if pad not in TACTILE_MESSAGES:
            raise ValueError(f"unknown tactile pad {pad!r}; expected one of {sorted(TACTILE_MESSAGES)}")
        counter = self._next_counter(TACTILE_MESSAGES[pad])
        msg = encode_tactile(pad, contact, force_n, sim_time_us, counter=counter)
        self.send_message(msg)
        return msg

    def _next_counter(self, name: str) -> int:
        value = self._counters.get(name, -1) + 1
        self._counters[name] = value % 16
        return value % 16

    # -- rx --------------------------------------------------------------------------------------

    def poll(self, timeout_s: float) -> list[DecodedFrame]:
        """Wait up to ``timeout_s`` (s) for a frame, then drain what is already queued (at most
        ``max_batch`` reads). Returns the decodable frames in arrival order; bad ones are counted."""
        out: list[DecodedFrame] = []
        deadline = time.monotonic() + max(timeout_s, 0.0)
        first = True
        for _ in range(self.max_batch):
            wait = max(deadline - time.monotonic(), 0.0) if first else 0.0
            try:
                msg = self.bus.recv(timeout=wait)
            except can.CanError:
                self.rx_errors += 1
                first = False
                continue
            if msg is None:
                break
            first = False
            decoded = self.decode(msg)
            if decoded is not None:
                out.append(decoded)
        return out

    def decode(self, msg: can.Message) -> DecodedFrame | None:
        """Decode one received frame (counted as rx, passed to ``on_frame``); None if it is skipped."""
        self.frames_rx += 1
        if self.on_frame is not None:
            self.on_frame("rx", msg)
        if msg.is_error_frame:
            self.error_frames += 1
            return None
        if msg.is_remote_frame:
            self.remote_frames += 1
            return None
        if msg.is_extended_id:
            self.unknown_id += 1
            return None
        try:
            msg_def = self.db.get_message_by_frame_id(msg.arbitration_id)
        except KeyError:
            self.unknown_id += 1
            return None
        data = bytes(msg.data)
        if msg.dlc != msg_def.length or len(data) != msg_def.length:
            self.bad_dlc += 1
            return None
        try:
            raw = msg_def.decode(data, decode_choices=False, scaling=True, allow_truncated=False)
        except Exception:  # bad input from the bus must never crash the link
            self.decode_errors += 1
            return None
        if not isinstance(raw, dict):  # container messages are not used in this DBC
            self.decode_errors += 1
            return None
        signals: dict[str, float | int] = {k: v for k, v in raw.items() if isinstance(v, int | float)}
        return DecodedFrame(
            name=msg_def.name,
            signals=signals,
            arbitration_id=msg.arbitration_id,
            dlc=msg.dlc,
            data=data,
            timestamp=float(msg.timestamp),
            sim_time_us=self._sim_time(msg_def, signals),
        )

    def _sim_time(self, msg_def: Message, signals: Mapping[str, float | int]) -> int | None:
        tf = _time_field(msg_def)
        if tf is None or _TIME_SIGNAL not in signals:
            return None
        _, period = tf
        wrapped = int(signals[_TIME_SIGNAL])
        if self.time_reference_us is not None:
            full = unwrap_time_us(wrapped, period, self.time_reference_us)
        elif period >= _SELF_SUFFICIENT_PERIOD_US:
            full = wrapped
        else:
            return None
        self.time_reference_us = full
        return full

    # -- misc ------------------------------------------------------------------------------------

    def stats(self) -> dict[str, int]:
        """All counters by name."""
        return {
            "frames_tx": self.frames_tx,
            "frames_rx": self.frames_rx,
            "unknown_id": self.unknown_id,
            "bad_dlc": self.bad_dlc,
            "decode_errors": self.decode_errors,
            "error_frames": self.error_frames,
            "remote_frames": self.remote_frames,
            "rx_errors": self.rx_errors,
        }

    def close(self) -> None:
        """Shut the bus down."""
        self.bus.shutdown()

    def __enter__(self) -> CanLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
