"""MAVLink 2 framing shared by every MAVLink link (UDP, serial, pty): packing, parsing, signing, counters.

A link adapter (``hil.links.udp``, ``hil.links.serial``) moves bytes; this module turns a chunk that holds
whole frames into :class:`Received` frames and messages into bytes, with this end's system/component ids,
sequence number and, when a key is set, MAVLink 2 signing (pymavlink's ``MAVLink.signing``). The parser is
reset after every chunk: garbage in one chunk is counted once and cannot swallow the frames of the next.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["LinkStats", "MavlinkCodec", "Received", "SIGNED_FLAG"]

#: incompat_flags bit of a signed MAVLink 2 frame (13 bytes of signature follow the CRC)
SIGNED_FLAG = mavlink2.MAVLINK_IFLAG_SIGNED


# -- fast path of the receive side -------------------------------------------------------------------
# pymavlink parses byte by byte in Python (~25 us a frame). The messages of the link are decoded here
# instead, with the same CRC-extra check and into the same pymavlink message objects (same attributes,
# header, msgbuf, payload, crc). A datagram is taken on the fast path only when every frame in it is a
# well-formed, unsigned MAVLink 2 frame of one of these ids with a good CRC; anything else (garbage, a
# bad CRC, a truncated frame, another id, signing) goes through pymavlink exactly as before, so bad
# frames are reported and counted as they always were.
_FAST_TYPES = (
    mavlink2.MAVLink_heartbeat_message,
    mavlink2.MAVLink_attitude_quaternion_message,
    mavlink2.MAVLink_highres_imu_message,
    mavlink2.MAVLink_att_pos_mocap_message,
    mavlink2.MAVLink_named_value_float_message,
    mavlink2.MAVLink_set_position_target_local_ned_message,
    mavlink2.MAVLink_system_time_message,
    mavlink2.MAVLink_debug_float_array_message,
    mavlink2.MAVLink_set_attitude_target_message,
)
_crc16 = mavlink2.mcrf4xx  # fastcrc's CRC-16/MCRF4XX, or None (then pymavlink does everything)
_HEADER = struct.Struct("<BBBBBBBHB")


class _FastSpec:
    """How to turn the payload of one message id into the arguments of its pymavlink class."""

    __slots__ = ("cls", "crc_extra", "size", "unpack", "fields", "slices", "strings", "template", "build")

    def __init__(self, cls: Any) -> None:
        self.cls = cls
        self.crc_extra = bytes([cls.crc_extra])
        self.size = cls.unpacker.size
        self.unpack = cls.unpacker.unpack
        self.fields = tuple(cls.fieldnames)
        lengths = cls.lengths
        # as MAVLink.decode: field i is wire position orders[i]; arrays (not char arrays) become lists
        chars = {i for i, t in enumerate(cls.fieldtypes) if t == "char"}
        slices: list[tuple[int, int]] = []
        for i, order in enumerate(cls.orders):
            tip = sum(lengths[:order])
            n = lengths[order]
            slices.append((tip, 0 if n == 1 or i in chars else n))
        self.slices = tuple(slices)
        self.strings = tuple(i for i in range(len(slices)) if i in chars)
        probe = cls.__new__(cls)
        mavlink2.MAVLink_message.__init__(probe, cls.id, cls.msgname)
        probe._fieldnames = cls.fieldnames
        probe._instance_field = cls.instance_field
        probe._instance_offset = cls.instance_offset
        self.template = dict(probe.__dict__)
        self.build = None if self.strings else self._builder()

    def _builder(self) -> Any:
        """A function (unpacked payload tuple) -> the message's ``__dict__``: the template's keys, then each
        field in order (an array field as a list), as the generic loop in :func:`_fast_decode` makes it."""
        parts = []
        for name, (tip, k) in zip(self.fields, self.slices, strict=True):
            value = f"t[{tip}]" if k == 0 else "[" + ", ".join(f"t[{tip + j}]" for j in range(k)) + "]"
            parts.append(f"d[{name!r}] = {value}")
        body = "\n    ".join(["d = _tmpl.copy()", *parts, "return d"])
        scope: dict[str, Any] = {"_tmpl": self.template}
        exec(f"def build(t):\n    {body}\n", scope)  # noqa: S102 - generated from pymavlink's tables
        return scope["build"]


_FAST = {cls.id: _FastSpec(cls) for cls in _FAST_TYPES} if _crc16 is not None else {}


def _payload_encoder(cls: Any, sample: Any) -> Any:
    """A function msg -> payload bytes (full length, as the class's ``pack``) for ``cls``."""
    args = []
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    for name, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        if types[name] == "char":
            raw = f"_{name}_raw"
            args.append(f"m.{raw}" if hasattr(sample, raw) else f"m.{name}")
        elif n:
            args.extend(f"m.{name}[{k}]" for k in range(n))
        else:
            args.append(f"m.{name}")
    scope: dict[str, Any] = {"_p": cls.unpacker.pack}
    exec(f"def enc(m):\n    return _p({', '.join(args)})\n", scope)  # noqa: S102 - generated from pymavlink's tables
    return scope["enc"]


_ENCODERS: dict[type, tuple[Any, bytes, int, int]] = {}


def _fast_decode(data: bytes) -> list[Any] | None:
    """The messages of ``data`` when all of its frames qualify for the fast path, else None."""
    out: list[Any] = []
    n = len(data)
    i = 0
    header = _HEADER.unpack_from
    new_header = mavlink2.MAVLink_header
    crc16 = _crc16
    while i < n:
        if n - i < 12:
            return None
        magic, mlen, incompat, compat, seq, sysid, compid, idlow, idhigh = header(data, i)
        if magic != 0xFD or incompat != 0:
            return None
        end = i + 12 + mlen
        if end > n:
            return None
        msg_id = idlow | (idhigh << 16)
        spec = _FAST.get(msg_id)
        if spec is None or mlen > spec.size:
            return None
        crc = data[end - 2] | (data[end - 1] << 8)
        if crc16(spec.crc_extra, crc16(data[i + 1 : end - 2], 0xFFFF)) != crc:
            return None
        payload = data[i + 10 : end - 2]
        if mlen < spec.size:
            payload += bytes(spec.size - mlen)
        t = spec.unpack(payload)
        build = spec.build
        if build is None:
            # char fields: the class's own initialiser (it keeps the raw bytes and decodes the text)
            args: list[Any] = [t[tip] if k == 0 else list(t[tip : tip + k]) for tip, k in spec.slices]
            for j in spec.strings:
                args[j] = args[j].rstrip(b"\x00")
            m = spec.cls(*args)
            d = m.__dict__
        else:
            d = build(t)
            m = spec.cls.__new__(spec.cls)
            m.__dict__ = d
        msgbuf = bytearray(data[i:end])
        d["_msgbuf"] = msgbuf
        d["_payload"] = msgbuf[6:-2]
        d["_crc"] = crc
        d["_header"] = new_header(msg_id, incompat, compat, mlen, seq, sysid, compid)
        out.append(m)
        i = end
    return out


@dataclass
class LinkStats:
    """Counters of one link end.

    ``rx_bad``: frames that failed to parse (bad CRC, garbage); ``rx_unsigned``: with a signing key, frames
    refused for a missing or wrong signature; ``rx_refused``: datagrams from a source that is not the
    peer (see ``refused_by_source``); ``rx_over_budget``: datagrams left unread because the tick's receive
    budget was spent; ``tx_over_budget``: frames the link did not send because the tick's byte budget
    (serial) was spent; ``rx_refused_dropped``: strangers' datagrams the kernel dropped on a pinned
    endpoint's stranger socket (:mod:`hil.links.udp`); ``rx_dropped``: the peer's datagrams the kernel
    dropped on this end's socket, and ``peer_rx_dropped`` ours dropped on the peer's (loopback only),
    both read from /proc at the end of a run (lockstep determinism needs both 0).
    """

    rx_datagrams: int = 0
    rx_bytes: int = 0
    rx_messages: int = 0
    rx_bad: int = 0
    tx_messages: int = 0
    tx_bytes: int = 0
    rx_unsigned: int = 0
    rx_refused: int = 0
    rx_over_budget: int = 0
    tx_over_budget: int = 0
    rx_refused_dropped: int = 0
    rx_dropped: int = 0
    peer_rx_dropped: int = 0
    refused_by_source: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = dict(self.__dict__)
        d["refused_by_source"] = dict(self.refused_by_source)
        return d


@dataclass(frozen=True)
class Received:
    """One received frame: its bytes as they came, the decoded message (None when bad) and why not."""

    data: bytes
    msg: Any
    error: str = ""


class MavlinkCodec:
    """Packs and parses MAVLink 2 for one link end (system ``system``, component ``component``)."""

    def __init__(self, system: int, component: int) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
        self.mav.robust_parsing = True
        self.stats = LinkStats()

    @property
    def signing(self) -> bool:
        """True when a key is set: frames are signed, and unsigned or wrongly signed ones refused."""
        return self.mav.signing.secret_key is not None

    def set_key(self, key: bytes, timestamp: int, link_id: int = 0) -> None:
        """Sign every frame with the 32-byte ``key`` and refuse frames not signed with it.

        ``timestamp``: the signing clock's start (10 us units since 2015-01-01, as the MAVLink spec says).
        """
        s = self.mav.signing
        s.secret_key = key
        s.sign_outgoing = True
        s.link_id = link_id
        s.timestamp = timestamp
        s.allow_unsigned_callback = None

    def pack(self, msg: Any) -> bytes:
        """Serialise ``msg`` with this end's system/component ids and sequence number.

        The bytes are those of pymavlink's ``msg.pack`` (MAVLink 2, trailing zeros of the payload
        stripped, CRC with CRC-extra), built without its per-message header and CRC objects; unlike
        pymavlink, ``msg``'s own ``_header``/``_msgbuf`` are left as they were (nothing reads them).
        """
        mav = self.mav
        cls = type(msg)
        enc = _ENCODERS.get(cls)
        if enc is None and _crc16 is not None and cls.id in _FAST:
            enc = _ENCODERS[cls] = (
                _payload_encoder(cls, msg),
                bytes([cls.crc_extra]),
                cls.id & 0xFFFF,
                cls.id >> 16,
            )
        if enc is None or mav.signing.sign_outgoing:
            buf: bytes = msg.pack(mav)
        else:
            payload_of, extra, id_low, id_high = enc
            payload = payload_of(msg).rstrip(b"\x00") or b"\x00"
            head = _HEADER.pack(
                253, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, id_low, id_high
            )
            body = head + payload
            crc = _crc16(extra, _crc16(body[1:], 0xFFFF))
            buf = body + bytes((crc & 0xFF, crc >> 8))
        mav.seq = (mav.seq + 1) % 256
        return buf

    def send_bytes(self, buf: bytes) -> bool:
        """Queue raw bytes for the other end; False when they cannot go (the transport says why)."""
        raise NotImplementedError

    def flush(self) -> None:
        """Write what :meth:`send_bytes` queued."""
        raise NotImplementedError

    def queue(self, msg: Any) -> bytes:
        """Pack ``msg`` and queue it for the next :meth:`flush`; returns the bytes (empty when refused)."""
        buf = self.pack(msg)
        return buf if self.send_bytes(buf) else b""

    def send(self, msg: Any) -> bytes:
        """Pack and write ``msg`` now; returns the bytes (empty when refused)."""
        buf = self.pack(msg)
        ok = self.send_bytes(buf)
        self.flush()
        return buf if ok else b""

    def parse(self, data: bytes) -> list[Received]:
        """The frames of ``data`` (whole frames, e.g. one datagram), counted in :attr:`stats`."""
        if self.mav.signing.secret_key is None:
            fast = _fast_decode(data)
            if fast is not None:
                self.stats.rx_messages += len(fast)
                return [Received(bytes(m._msgbuf), m) for m in fast]
        out: list[Received] = []
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises on some malformed frames even when robust
            msgs = []
            out.append(Received(data, None, f"parse error: {exc}"))
        for m in msgs:
            if isinstance(m, mavlink2.MAVLink_bad_data):
                reason = str(getattr(m, "reason", "bad data"))
                if reason == "Invalid signature":
                    self.stats.rx_unsigned += 1
                out.append(Received(bytes(m.data), None, reason))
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


def frame_length(data: bytes | bytearray, i: int) -> int:
    """Length of the MAVLink frame starting at ``data[i]`` (its magic byte), or 0 when the header is not
    all there yet. MAVLink 1 and 2, signature included."""
    n = len(data) - i
    magic = data[i]
    if magic == 0xFD:
        if n < 3:
            return 0
        return 12 + data[i + 1] + (13 if data[i + 2] & SIGNED_FLAG else 0)
    if magic == 0xFE:
        if n < 2:
            return 0
        return 8 + data[i + 1]
    return 0
