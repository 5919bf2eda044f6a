"""The fast MAVLink 2 paths of hil.links (decoder in udp, encoders in protocol) agree with pymavlink."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from hil.links import mavlink as udp  # the codec the UDP endpoint uses
from hil.links import protocol
from hil.links.udp import MavlinkEndpoint


def _sample_messages() -> list[Any]:
    rng = np.random.default_rng(3)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    v3 = rng.normal(size=3)
    return [
        protocol.heartbeat(protocol.PLANT_COMPONENT),
        protocol.heartbeat(protocol.CONTROLLER_COMPONENT),
        protocol.attitude(123_456, q, v3),
        protocol.attitude(0, np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3)),  # payload truncated to 1 byte
        protocol.imu(987_654_321, v3, -v3),
        protocol.imu(4, np.array([math.nan, math.inf, -0.0]), np.zeros(3)),
        protocol.mocap(2**40 + 5, v3, q),
        protocol.tactile(10_000, "front", 0.25),
        protocol.tactile(10_000, "back", 0.0),
        protocol.position_target(20_000, v3, -v3, 0.3, None),
        protocol.position_target(20_000, v3, -v3, 0.3, 1.5),
        protocol.tick(20_000, 1_700_000_000_000_000),
        protocol.attitude_target(20, 0.01, -0.02, 0.3, 9.8),
        protocol.internals(20_000, {"est_x": 1.0, "cost": math.nan, "feasible": 1.0}),
        protocol.internals(0, {}),
    ]


def _pymavlink_decode(data: bytes) -> list[Any]:
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    return mav.parse_buffer(data) or []


def _state(m: Any) -> dict[str, Any]:
    d = dict(m.__dict__)
    d["_header"] = dict(m._header.__dict__)
    return {k: (repr(v) if isinstance(v, float) and math.isnan(v) else v) for k, v in d.items()}


def _nan_safe(d: dict[str, Any]) -> dict[str, Any]:
    return {k: [repr(x) for x in v] if isinstance(v, list) else repr(v) for k, v in d.items()}


def test_fast_decoder_returns_what_pymavlink_returns() -> None:
    ep = MavlinkEndpoint(1, 1)
    try:
        frames = [ep.pack(m) for m in _sample_messages()]
        data = b"".join(frames)
        fast = udp._fast_decode(data)
        ref = _pymavlink_decode(data)
        assert fast is not None and len(fast) == len(ref) == len(frames)
        for f, r in zip(fast, ref, strict=True):
            assert type(f) is type(r)
            assert _nan_safe(_state(f)) == _nan_safe(_state(r))
            assert _nan_safe(f.to_dict()) == _nan_safe(r.to_dict())
            assert bytes(f.get_msgbuf()) == bytes(r.get_msgbuf())
        got = ep.parse(data)
        assert (
            [g.data for g in got] == frames and ep.stats.rx_messages == len(frames) and ep.stats.rx_bad == 0
        )
    finally:
        ep.close()


@pytest.mark.parametrize("where", ["crc", "payload", "truncate", "garbage", "unknown_id"])
def test_bad_datagrams_take_the_pymavlink_path(where: str) -> None:
    ep = MavlinkEndpoint(1, 1)
    ref_ep = MavlinkEndpoint(1, 1)
    try:
        frames = [ep.pack(m) for m in _sample_messages()[:4]]
        bad = bytearray(frames[1])
        if where == "crc":
            bad[-1] ^= 0x55
        elif where == "payload":
            bad[12] ^= 0x01
        elif where == "truncate":
            bad = bad[:-3]
        elif where == "garbage":
            bad = bytearray(b"\x01\x02\x03") + bad
        else:
            bad[7] = 0xFE  # an id outside the fast set (and of the dialect)
        data = frames[0] + bytes(bad) + frames[2] + frames[3]
        assert udp._fast_decode(data) is None
        got = ep.parse(data)
        # exactly what the pymavlink path alone reports
        saved = udp._FAST
        udp._FAST = {}
        try:
            want = ref_ep.parse(data)
        finally:
            udp._FAST = saved
        assert [(g.data, g.error, g.msg is None) for g in got] == [
            (w.data, w.error, w.msg is None) for w in want
        ]
        assert ep.stats.as_dict() == ref_ep.stats.as_dict()
        if where in ("crc", "payload", "garbage"):
            assert ep.stats.rx_bad >= 1
    finally:
        ep.close()
        ref_ep.close()


def test_fast_encoder_frames_are_pymavlinks() -> None:
    """Every fast-encoded frame has pymavlink's bytes, and pymavlink decodes it to the same fields."""
    fast_ep = MavlinkEndpoint(7, 191)
    mav = mavlink2.MAVLink(None, srcSystem=7, srcComponent=191)
    try:
        for k in range(300):  # wraps the sequence number
            for m in _sample_messages():
                got = fast_ep.pack(m)
                assert type(m) in udp._ENCODERS
                want = m.pack(mav)
                mav.seq = (mav.seq + 1) % 256
                assert got == want, (k, m.get_type())
                (dec,) = _pymavlink_decode(got)
                (ref,) = _pymavlink_decode(want)
                assert _nan_safe(_state(dec)) == _nan_safe(_state(ref))
                assert (dec.get_srcSystem(), dec.get_srcComponent()) == (7, 191)
    finally:
        fast_ep.close()
