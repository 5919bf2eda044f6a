"""The MAVLink decoders of the harness and the controller under hypothesis (#19): arbitrary bytes never
raise out of the link codec (fast path and pymavlink), frames with a good CRC and arbitrary payloads never
raise out of protocol's decoders or the runtime's validation, and valid frames round-trip.

Seeded (``derandomize``) and bounded, so CI time is fixed. Coverage-guided fuzzing (atheris) is not used:
the decoders are table-driven struct unpacking behind a CRC check, and a frame with a good CRC and an
arbitrary payload (built below) already reaches every branch that bytes on the wire can reach."""

from __future__ import annotations

import math
import socket
import struct
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from controllers.baseline import Baseline
from controllers.estimator import Estimator
from controllers.model import VehicleModel
from controllers.runtime import Runtime, open_link
from hil.links import contract, mavlink, protocol
from hil.links.mavlink import MavlinkCodec, _fast_decode
from hil.links.udp import LOOPBACK, MavlinkEndpoint

pytestmark = pytest.mark.timeout(300)

FUZZ = settings(
    max_examples=250,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

#: the messages the harness and the controller decode (the fast path's ids) and the ground station's
MSG_TYPES = (
    *mavlink._FAST_TYPES,
    mavlink2.MAVLink_command_long_message,
    mavlink2.MAVLink_param_set_message,
)
_CRC = mavlink2.x25crc


def _frame(cls: Any, payload: bytes, seq: int = 0) -> bytes:
    """A MAVLink 2 frame of ``cls``'s id with ``payload`` (any bytes, any length up to 255) and a good CRC."""
    payload = payload[:255]
    head = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, 1, 191, cls.id & 0xFFFF, cls.id >> 16)
    crc = _CRC(head[1:] + payload)
    crc.accumulate(bytes([cls.crc_extra]))
    return head + payload + struct.pack("<H", crc.crc)


good_crc_frames = st.builds(
    _frame, st.sampled_from(MSG_TYPES), st.binary(min_size=0, max_size=80), st.integers(0, 255)
)
chunks = st.one_of(
    st.binary(max_size=600),
    st.lists(good_crc_frames, min_size=1, max_size=4).map(b"".join),
    # a good frame with a cut, a flipped bit, or garbage after it
    st.tuples(good_crc_frames, st.integers(0, 300), st.binary(max_size=40)).map(
        lambda t: t[0][: t[1]] + t[2]
    ),
)


@FUZZ
@given(chunks)
def test_arbitrary_bytes_never_raise_out_of_the_codec_and_every_frame_is_accounted(data: bytes) -> None:
    codec = MavlinkCodec(protocol.PLANT_SYSTEM, protocol.PLANT_COMPONENT)
    frames = codec.parse(data)
    assert codec.stats.rx_messages + codec.stats.rx_bad == len(frames)
    assert all((f.msg is None) == bool(f.error) for f in frames)
    fast = _fast_decode(data)
    if fast is not None:  # the fast path agrees with pymavlink on what it takes
        slow = MavlinkCodec(1, 1)
        slow._reset_parser()
        msgs = [
            m for m in (slow.mav.parse_buffer(data) or []) if not isinstance(m, mavlink2.MAVLink_bad_data)
        ]
        assert [m.to_dict() for m in fast] == [m.to_dict() for m in msgs]


@FUZZ
@given(good_crc_frames)
def test_decoded_messages_never_raise_out_of_protocol_decoders_or_the_runtime(data: bytes) -> None:
    codec = MavlinkCodec(protocol.PLANT_SYSTEM, protocol.PLANT_COMPONENT)
    rt = _runtime()
    for f in codec.parse(data):
        if f.msg is None:
            continue
        kind = f.msg.get_type()
        if kind == "SET_ATTITUDE_TARGET":
            sp = protocol.decode_attitude_target(f.msg)
            if sp is not None:
                assert all(math.isfinite(v) for v in (sp.roll, sp.pitch, sp.yaw, sp.thrust_n))
        elif kind == "DEBUG_FLOAT_ARRAY":
            assert set(protocol.decode_internals(f.msg)) <= set(contract.INTERNAL_FIELDS)
        rt.handle(f.msg)  # counted when bad, never raised
        assert rt.rejected >= 0


finite = st.floats(-1e3, 1e3, allow_nan=False, width=32)
stamps = st.integers(0, 2**32 - 1)


@FUZZ
@given(stamps, finite, finite, finite, st.floats(0, protocol.THRUST_FULL_SCALE_N))
def test_setpoints_round_trip_through_the_codec(
    t_ms: int, roll: float, pitch: float, yaw: float, thrust: float
) -> None:
    roll, pitch, yaw = (math.remainder(a, 2 * math.pi) * 0.45 for a in (roll, pitch, yaw))  # |.| < 1.42
    a, b = MavlinkCodec(1, 191), MavlinkCodec(1, 1)
    (f,) = b.parse(a.pack(protocol.attitude_target(t_ms, roll, pitch, yaw, thrust)))
    sp = protocol.decode_attitude_target(f.msg)
    assert sp is not None and sp.t_ms == t_ms
    assert sp.roll == pytest.approx(roll, abs=1e-5) and sp.pitch == pytest.approx(pitch, abs=1e-5)
    assert abs(math.remainder(sp.yaw - yaw, 2 * math.pi)) < 1e-5
    assert sp.thrust_n == pytest.approx(thrust, abs=1e-4)


@FUZZ
@given(st.integers(0, 2**63 - 1), st.lists(finite, min_size=len(contract.INTERNAL_FIELDS)))
def test_internals_and_sensor_frames_round_trip(t_us: int, vals: list[float]) -> None:
    a, b = MavlinkCodec(1, 191), MavlinkCodec(1, 1)
    values = dict(zip(contract.INTERNAL_FIELDS, vals, strict=False))
    (f,) = b.parse(a.pack(protocol.internals(t_us, values)))
    assert f.msg.time_usec == t_us
    assert protocol.decode_internals(f.msg) == {k: float(np.float32(v)) for k, v in values.items()}
    pos, q = np.array(vals[:3]), np.array([1.0, 0.0, 0.0, 0.0])
    (m,) = b.parse(a.pack(protocol.mocap(t_us, pos, q)))
    assert (m.msg.time_usec, [m.msg.x, m.msg.y, m.msg.z]) == (t_us, [float(np.float32(v)) for v in pos])


def _runtime() -> Runtime:
    link = MavlinkEndpoint(protocol.PLANT_SYSTEM, protocol.CONTROLLER_COMPONENT, (LOOPBACK, 0))
    link.close()  # handle() never sends: only tick() does, and no SYSTEM_TIME reaches it below
    cfg = contract.ControllerConfig(surface=contract.Surface(x_ned=2.0))
    model = VehicleModel()
    return Runtime(Baseline(model), Estimator(model, 2.0, cfg.contact_offset_m), link, cfg)


def test_the_controller_takes_frames_only_from_the_harness_address() -> None:
    # the stranger's SYSTEM_TIME made the shipped runtime answer ticks the harness never sent (hil.fuzz)
    plant = MavlinkEndpoint(protocol.PLANT_SYSTEM, protocol.PLANT_COMPONENT, (LOOPBACK, 0))
    link = open_link(f"udp:localhost:{plant.port}")
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        port = link.port  # type: ignore[attr-defined]
        tick = MavlinkCodec(1, 1).pack(protocol.tick(20_000, 0))
        stranger.sendto(tick, (LOOPBACK, port))
        plant.sock.sendto(tick, (LOOPBACK, port))
        got: list[Any] = []
        for _ in range(50):
            got += [f.msg for f in link.poll(0.05) if f.msg is not None]
            if got and link.stats.rx_refused:
                break
        assert [m.get_type() for m in got] == ["SYSTEM_TIME"]  # the harness's, once
        assert link.stats.rx_refused == 1
        assert list(link.stats.refused_by_source) == [f"{LOOPBACK}:{stranger.getsockname()[1]}"]
    finally:
        stranger.close()
        link.close()
        plant.close()


def test_udp_drops_counts_what_a_flood_drops_on_a_full_socket() -> None:
    # how the runner tells a flood on the controller's own port from a controller that hangs
    from hil.links.peer import udp_drops

    victim = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    victim.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    victim.bind((LOOPBACK, 0))
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        port = victim.getsockname()[1]
        assert udp_drops(port) == 0
        for _ in range(2000):
            sender.sendto(b"x" * 512, (LOOPBACK, port))
        assert (udp_drops(port) or 0) > 1000
    finally:
        sender.close()
        victim.close()


def test_a_pinned_endpoint_gets_every_peer_datagram_through_a_strangers_flood() -> None:
    # issue 19: a flood of strangers' datagrams to the plant's or the controller's port filled the one
    # socket there, the peer's frames were dropped and the run ended "link flooded"
    from hil.links.peer import udp_drops

    peer = MavlinkEndpoint(protocol.PLANT_SYSTEM, protocol.PLANT_COMPONENT, (LOOPBACK, 0))
    ep = MavlinkEndpoint(1, 191, (LOOPBACK, 0), remote=(LOOPBACK, peer.port), pin=True)
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert ep.strangers is not None  # connected to the peer, strangers on a socket of their own
        tick = MavlinkCodec(1, 1).pack(protocol.tick(20_000, 0))
        for i in range(20_000):  # 20 MB: several times any receive buffer here
            flood.sendto(bytes(1000), (LOOPBACK, ep.port))
            if i % 1000 == 0:
                peer.sock.sendto(tick, (LOOPBACK, ep.port))
        got: list[Any] = []
        for _ in range(200):
            got += [f.msg for f in ep.poll(0.01) if f.msg is not None]
            if len(got) == 20:
                break
        assert [m.get_type() for m in got] == ["SYSTEM_TIME"] * 20  # every one of the peer's
        assert ep.stats.rx_bad == 0  # no stranger's datagram was parsed
        source = f"{LOOPBACK}:{flood.getsockname()[1]}"
        assert list(ep.stats.refused_by_source) == [source] and ep.refused_new == [source]
        ep.count_kernel_drops()
        assert ep.stats.rx_refused_dropped > 10_000  # the kernel's drops on the stranger socket, counted
        assert udp_drops(ep.port, peer.port) == 0  # none on the peer's socket
        assert (udp_drops(ep.port) or 0) >= ep.stats.rx_refused_dropped
    finally:
        flood.close()
        ep.close()
        peer.close()
