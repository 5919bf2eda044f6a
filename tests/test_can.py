"""CAN wire protocol: DBC round trips, bad input counted, udp_multicast between processes, can.logger."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path
from typing import Any

import can
import cantools
import cantools.logreader
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.links.can import (
    DBC_PATH,
    DEFAULT_GROUP,
    CanLink,
    DecodedFrame,
    LocalUdpMulticastBus,
    check_group,
    encode,
    encode_accel,
    encode_angular_rate,
    encode_attitude,
    encode_hil_time,
    encode_mocap_position,
    encode_tactile,
    free_udp_port,
    load_database,
    multicast_interface,
    open_bus,
    unwrap_time_us,
)
from tests.conftest import sigint_default

pytestmark = pytest.mark.timeout(60)

REPO = Path(__file__).resolve().parents[1]
DB = load_database()
MCAST = multicast_interface()
needs_multicast = pytest.mark.skipif(
    MCAST is None,
    reason="no up, MULTICAST, non-loopback interface with an ff00::/8 route: interface-local IPv6 "
    "multicast has nowhere to loop back (Linux refuses routes via lo; e.g. `ip link add hil0 type ifb; "
    "ip link set hil0 up multicast on` provides one)",
)


def _virtual_pair() -> tuple[can.BusABC, can.BusABC]:
    channel = f"test-{uuid.uuid4().hex}"
    return open_bus("virtual", channel), open_bus("virtual", channel)


def _tol(msg_name: str, sig_name: str) -> float:
    return float(DB.get_message_by_name(msg_name).get_signal_by_name(sig_name).scale) / 2 + 1e-9


# ----------------------------------------------------------------------------------------------------
# DBC and encoders


def test_dbc_is_shipped_with_the_package_and_tactile_has_top_priority() -> None:
    assert DBC_PATH.name == "aerial_hil.dbc"
    assert DBC_PATH.parent == REPO / "hil" / "links"
    ids = {m.name: m.frame_id for m in DB.messages}
    assert set(ids) == {
        "TACTILE_FRONT",
        "TACTILE_BACK",
        "HIL_TIME",
        "ATTITUDE",
        "ANGULAR_RATE",
        "ACCEL",
        "MOCAP_POSITION",
        "MOCAP_POSITION_Z",
    }
    assert all(not m.is_extended_frame and m.frame_id < 0x800 and m.length == 8 for m in DB.messages)
    assert max(ids["TACTILE_FRONT"], ids["TACTILE_BACK"]) < min(
        v for k, v in ids.items() if not k.startswith("TACTILE")
    )
    for m in DB.messages:
        assert m.comment, m.name
        assert "time_us" in m.signal_tree, f"{m.name} carries no sim time"
        for s in m.signals:
            assert s.comment, f"{m.name}.{s.name} undocumented"


def _extreme_values(msg_name: str) -> list[dict[str, float]]:
    """Signal sets at min, max and zero/midpoint of every non-time signal."""
    msg = DB.get_message_by_name(msg_name)
    sigs = [s for s in msg.signals if s.name != "time_us"]
    sets: list[dict[str, float]] = []
    for pick in ("min", "max", "mid"):
        values: dict[str, float] = {}
        for s in sigs:
            assert s.minimum is not None and s.maximum is not None, f"{msg_name}.{s.name} has no range"
            lo, hi = float(s.minimum), float(s.maximum)
            values[s.name] = {"min": lo, "max": hi, "mid": 0.0 if lo < 0 < hi else round((lo + hi) / 2)}[pick]
        sets.append(values)
    return sets


@pytest.mark.parametrize("msg_name", [m.name for m in DB.messages])
@pytest.mark.parametrize("sim_time_us", [0, 4_000, 6_553_599, 1_234_567_891])
def test_round_trip_every_frame_at_range_limits(msg_name: str, sim_time_us: int) -> None:
    link = CanLink(bus=open_bus("virtual", f"rt-{uuid.uuid4().hex}"))
    link.time_reference_us = sim_time_us  # the receiver knows the time to within a step
    try:
        for values in _extreme_values(msg_name):
            msg = encode(msg_name, values, sim_time_us)
            assert msg.dlc == 8 and not msg.is_extended_id
            frame = link.decode(msg)
            assert frame is not None, link.stats()
            assert frame.name == msg_name
            for name, value in values.items():
                assert abs(frame.signals[name] - value) <= _tol(msg_name, name), (name, value, frame.signals)
            assert frame.sim_time_us == sim_time_us // 100 * 100 or (
                msg_name == "HIL_TIME" and frame.sim_time_us == sim_time_us
            )
    finally:
        link.close()


@settings(max_examples=200, deadline=None)
@given(
    roll=st.floats(-3.2768, 3.2767),
    pitch=st.floats(-3.2768, 3.2767),
    yaw=st.floats(-math.pi, math.pi - 1e-6),
    x=st.floats(-838.8608, 838.8607),
    y=st.floats(-838.8608, 838.8607),
    z=st.floats(-838.8608, 838.8607),
    force=st.floats(-327.68, 327.67),
    t=st.integers(0, 2**40),
)
def test_round_trip_within_scale_property(
    roll: float, pitch: float, yaw: float, x: float, y: float, z: float, force: float, t: int
) -> None:
    link = CanLink(bus=open_bus("virtual", "prop"))
    link.time_reference_us = t
    try:
        frames = [
            link.decode(m)
            for m in [
                encode_attitude(roll, pitch, yaw, t),
                *encode_mocap_position(x, y, z, t),
                encode_tactile("back", True, force, t),
            ]
        ]
        att, xy, zz, tac = frames
        assert att is not None and xy is not None and zz is not None and tac is not None
        assert abs(att.signals["roll_rad"] - roll) <= 5e-5 + 1e-9
        assert abs(att.signals["pitch_rad"] - pitch) <= 5e-5 + 1e-9
        assert abs(att.signals["yaw_rad"] - yaw) <= 5e-5 + 1e-9
        assert abs(xy.signals["x_m"] - x) <= 5e-5 + 1e-9
        assert abs(xy.signals["y_m"] - y) <= 5e-5 + 1e-9
        assert abs(zz.signals["z_m"] - z) <= 5e-5 + 1e-9
        assert abs(tac.signals["force_n"] - force) <= 5e-3 + 1e-9
        assert {f.sim_time_us for f in (att, xy, zz, tac)} == {t // 100 * 100}
    finally:
        link.close()


def test_helper_encoders_saturate_wrap_and_refuse_nan() -> None:
    link = CanLink(bus=open_bus("virtual", "helpers"))
    link.time_reference_us = 0
    try:
        tac = link.decode(encode_tactile("front", True, 1e6, 0, counter=17))
        assert tac is not None
        assert tac.name == "TACTILE_FRONT"
        assert tac.signals == {"contact": 1, "counter": 1, "force_n": 327.67, "time_us": 0}
        att = link.decode(encode_attitude(0.0, 0.0, 3 * math.pi / 2, 0))  # 270 deg -> -90 deg
        assert att is not None and abs(att.signals["yaw_rad"] + math.pi / 2) < 1e-4
        rate = link.decode(encode_angular_rate(100.0, -100.0, 0.5, 0))
        assert rate is not None and rate.signals["p_rad_s"] == 32.767 and rate.signals["q_rad_s"] == -32.768
        acc = link.decode(encode_accel(0.0, 0.0, -9.81, 0))
        assert acc is not None and abs(acc.signals["az_m_s2"] + 9.81) <= 0.0025
        hil = link.decode(encode_hil_time(123_456_789, counter=3))
        assert hil is not None and hil.sim_time_us == 123_456_789 and hil.signals["counter"] == 3
        z = link.decode(encode_mocap_position(0.0, 0.0, -1.5, 0, valid=False)[1])
        assert z is not None and z.signals["valid"] == 0 and z.signals["z_m"] == -1.5
    finally:
        link.close()
    with pytest.raises(ValueError, match="non-finite"):
        encode_attitude(float("nan"), 0.0, 0.0, 0)
    with pytest.raises(ValueError, match="pad"):
        encode_tactile("left", True, 1.0, 0)
    with pytest.raises(ValueError, match="sim_time_us"):
        encode_hil_time(-1)


def test_link_send_rolls_the_counter_and_stamps_time() -> None:
    a, b = _virtual_pair()
    tx_log: list[tuple[str, int]] = []
    tx = CanLink(bus=a, on_frame=lambda d, m: tx_log.append((d, m.arbitration_id)))
    rx = CanLink(bus=b)
    try:
        for i in range(18):
            tx.send_tactile("back", i % 2 == 0, float(i), 10_000 * i)
        tx.send("HIL_TIME", {}, 5)
        frames = rx.poll(1.0)
        tac = [f for f in frames if f.name == "TACTILE_BACK"]
        assert [f.signals["counter"] for f in tac] == [i % 16 for i in range(18)]
        assert [f.sim_time_us for f in tac] == [10_000 * i for i in range(18)]
        assert [f.signals["contact"] for f in tac] == [1 - i % 2 for i in range(18)]
        assert frames[-1].name == "HIL_TIME" and frames[-1].sim_time_us == 5
        assert tx.frames_tx == 19 and rx.frames_rx == 19
        assert tx_log == [("tx", 0x81)] * 18 + [("tx", 0xA0)]
    finally:
        tx.close()
        rx.close()


# ----------------------------------------------------------------------------------------------------
# sim time


def test_unwrap_time_us() -> None:
    period = 65_536 * 100
    assert unwrap_time_us(100, period, 0) == 100
    assert unwrap_time_us(6_553_500, period, 6_553_400) == 6_553_500
    assert unwrap_time_us(0, period, 6_553_500) == 6_553_600  # just past the wrap
    assert unwrap_time_us(6_553_500, period, 6_553_700) == 6_553_500  # a late frame from before it
    assert unwrap_time_us(6_553_500, period, 0) == 6_553_500  # would be -100 us: never negative
    t = 36_000_000_000 + 12_300  # 10 h
    assert unwrap_time_us(t % period, period, t - 3_000_000) == t


def test_sixteen_bit_stamps_unwrap_across_the_wrap_and_need_a_reference() -> None:
    link = CanLink(bus=open_bus("virtual", "unwrap"))
    try:
        assert link.decode(encode_attitude(0.0, 0.0, 0.0, 7_000_000)) is not None
        first = link.decode(encode_accel(0.0, 0.0, 0.0, 7_000_000))
        assert first is not None and first.sim_time_us is None  # no full time seen yet
        ref = link.decode(encode_hil_time(6_000_000))
        assert ref is not None and ref.sim_time_us == 6_000_000
        sent = list(range(6_000_000, 14_000_000, 4_000))  # crosses the 6.5536 s wrap twice
        got = []
        for t in sent:
            f = link.decode(encode_attitude(0.0, 0.0, 0.0, t))
            assert f is not None
            got.append(f.sim_time_us)
        assert got == sent
        assert link.decode_errors == 0
    finally:
        link.close()


# ----------------------------------------------------------------------------------------------------
# bad input


def test_unknown_id_wrong_dlc_and_odd_frames_are_counted_not_raised() -> None:
    a, b = _virtual_pair()
    raw: list[tuple[str, int, int]] = []
    tx = CanLink(bus=a)
    rx = CanLink(bus=b, on_frame=lambda d, m: raw.append((d, m.arbitration_id, m.dlc)))
    try:
        good = encode_tactile("front", True, 5.0, 1_000)
        bad = [
            can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False),  # unknown
            can.Message(arbitration_id=0x080, data=bytes(8), is_extended_id=True),  # extended: unknown
            can.Message(arbitration_id=0x080, data=bytes(4), is_extended_id=False),  # short
            can.Message(arbitration_id=0x100, data=b"", is_extended_id=False),  # empty
            can.Message(arbitration_id=0x110, data=bytes(6), is_extended_id=False),  # short
            can.Message(arbitration_id=0x080, is_error_frame=True, is_extended_id=False),
            can.Message(arbitration_id=0x081, is_remote_frame=True, dlc=8, is_extended_id=False),
        ]
        for m in [*bad, good]:
            tx.send_message(m)
        frames = rx.poll(1.0)
        assert [f.name for f in frames] == ["TACTILE_FRONT"]
        assert frames[0].signals["force_n"] == 5.0
        assert rx.stats() == {
            "frames_tx": 0,
            "frames_rx": 8,
            "unknown_id": 2,
            "bad_dlc": 3,
            "decode_errors": 0,
            "error_frames": 1,
            "remote_frames": 1,
            "rx_errors": 0,
        }
        assert len(raw) == 8 and all(d == "rx" for d, _, _ in raw)
        assert [(i, n) for _, i, n in raw][2] == (0x080, 4)
    finally:
        tx.close()
        rx.close()


def test_poll_returns_empty_after_timeout() -> None:
    link = CanLink(bus=open_bus("virtual", f"empty-{uuid.uuid4().hex}"))
    try:
        assert link.poll(0.2) == []  # returns (the test's timeout catches a hang), and with nothing
    finally:
        link.close()


# ----------------------------------------------------------------------------------------------------
# udp_multicast: group checks


@pytest.mark.parametrize(
    "group",
    [
        "239.74.163.2",  # python-can's IPv4 default
        "224.0.0.1",
        "ff02::1:aeb1",  # link-local: goes on the wire
        "ff05::1:aeb1",  # site-local
        "ff15:7079:7468:6f6e:6465:6d6f:6d63:6173",  # python-can's IPv6 default
        "ff11::1:aeb1",  # interface-local but transient-flag: not ff01
        "ff01::1",  # all-nodes, reserved
        "::1",
        "fe80::1",
        "localhost",
    ],
)
def test_udp_multicast_refuses_groups_that_are_not_ff01(group: str) -> None:
    with pytest.raises(ValueError, match=re.escape(repr(group))):
        check_group(group)
    with pytest.raises(ValueError, match=re.escape(repr(group))):
        open_bus("udp_multicast", group, port=free_udp_port())
    with pytest.raises(ValueError, match=re.escape(repr(group))):
        LocalUdpMulticastBus(channel=group, port=free_udp_port())


def test_check_group_accepts_ff01() -> None:
    assert check_group(DEFAULT_GROUP) == "ff01::1:aeb1"
    assert check_group("FF01:0:0:0:0:0:1:AEB2") == "ff01::1:aeb2"


@needs_multicast
def test_udp_multicast_default_group_binds_the_group_on_a_per_run_port() -> None:
    bus = open_bus("udp_multicast")
    try:
        assert isinstance(bus, LocalUdpMulticastBus)
        assert bus.group == DEFAULT_GROUP and 0 < bus.port < 65536
        with socket.socket(fileno=os.dup(bus.fileno())) as s:
            host, port, _, scope = s.getsockname()
        assert (host, port) == (DEFAULT_GROUP, bus.port)  # not [::]: unicast to the port is not ours
        assert MCAST is not None and scope == MCAST[1]
    finally:
        bus.shutdown()


@needs_multicast
def test_udp_garbage_is_counted_and_unicast_to_the_port_is_not_received() -> None:
    port = free_udp_port()
    link = CanLink(bus=open_bus("udp_multicast", DEFAULT_GROUP, port=port))
    assert MCAST is not None
    try:
        with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
            s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, MCAST[1])
            s.sendto(b"\xc1 not msgpack", (DEFAULT_GROUP, port, 0, MCAST[1]))
            s.sendto(b"\xc1 unicast", ("::1", port))
        assert link.poll(0.5) == []
        assert link.rx_errors == 1 and link.frames_rx == 0
    finally:
        link.close()


# ----------------------------------------------------------------------------------------------------
# udp_multicast between two OS processes

_CHILD = textwrap.dedent(
    """
    import json, sys, time
    from hil.links.can import CanLink, open_bus
    group, port, expected = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    link = CanLink(bus=open_bus("udp_multicast", group, port=port))
    print("READY", flush=True)
    got = []
    deadline = time.monotonic() + 20
    while len(got) < expected and time.monotonic() < deadline:
        got += link.poll(0.2)
    link.send_tactile("back", True, 42.0, got[-1].sim_time_us if got else 0)
    print(json.dumps({"frames": [[f.name, f.sim_time_us, f.signals] for f in got], "stats": link.stats()}))
    link.close()
    """
)


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


@needs_multicast
def test_two_processes_exchange_frames_over_udp_multicast() -> None:
    port = free_udp_port()
    link = CanLink(bus=open_bus("udp_multicast", DEFAULT_GROUP, port=port))
    sent = [
        encode_hil_time(1_000_000),
        encode_tactile("front", True, 12.5, 1_000_000, counter=7),
        encode_attitude(0.1, -0.2, 1.5, 1_004_000),
        encode_angular_rate(0.01, 0.02, -0.03, 1_004_000),
        encode_accel(0.1, 0.2, -9.81, 1_004_000),
        *encode_mocap_position(1.2345, -2.5, -0.75, 1_010_000),
    ]
    child = subprocess.Popen(
        [sys.executable, "-c", _CHILD, DEFAULT_GROUP, str(port), str(len(sent))],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_child_env(),
        cwd=REPO,
    )
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "READY", child.stderr.read() if child.stderr else ""
        for m in sent:
            link.send_message(m)
        echo: list[DecodedFrame] = []
        deadline = time.monotonic() + 20
        while not echo and time.monotonic() < deadline:
            echo = [f for f in link.poll(0.2) if f.name == "TACTILE_BACK"]
        out, err = child.communicate(timeout=20)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        link.close()
    assert child.returncode == 0, err
    result = json.loads(out)
    names = [f[0] for f in result["frames"]]
    assert names == [
        "HIL_TIME",
        "TACTILE_FRONT",
        "ATTITUDE",
        "ANGULAR_RATE",
        "ACCEL",
        "MOCAP_POSITION",
        "MOCAP_POSITION_Z",
    ]
    assert [f[1] for f in result["frames"]] == [1_000_000, 1_000_000] + [1_004_000] * 3 + [1_010_000] * 2
    by_name = {f[0]: f[2] for f in result["frames"]}
    assert by_name["TACTILE_FRONT"]["force_n"] == 12.5 and by_name["TACTILE_FRONT"]["counter"] == 7
    assert abs(by_name["MOCAP_POSITION"]["x_m"] - 1.2345) < 1e-4
    assert abs(by_name["ACCEL"]["az_m_s2"] + 9.81) <= 0.0025
    assert result["stats"]["unknown_id"] == result["stats"]["bad_dlc"] == result["stats"]["rx_errors"] == 0
    assert len(echo) == 1 and echo[0].signals["force_n"] == 42.0 and echo[0].sim_time_us == 1_010_000


# ----------------------------------------------------------------------------------------------------
# python -m can.logger on the same bus


def _read_log(path: Path) -> list[tuple[int, bytes]]:
    if path.suffix == ".log":  # candump -L format: cantools' own log reader
        with path.open() as fh:
            return [(f.frame_id, f.data) for f in cantools.logreader.Parser(fh)]
    with can.ASCReader(str(path)) as reader:
        return [(m.arbitration_id, bytes(m.data)) for m in reader]


@needs_multicast
@pytest.mark.parametrize("suffix", [".log", ".asc"])
def test_can_logger_process_records_our_frames_and_cantools_decodes_them(tmp_path: Path, suffix: str) -> None:
    port = free_udp_port()
    log_path = tmp_path / f"bus{suffix}"
    logger = subprocess.Popen(
        [
            sys.executable,
            "-u",
            "-m",
            "can.logger",
            "-i",
            "udp_multicast",
            "-c",
            DEFAULT_GROUP,
            "--bus-kwargs",
            f"port={port}",
            "-f",
            str(log_path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=tmp_path,
        preexec_fn=sigint_default,
    )
    link = CanLink(bus=open_bus("udp_multicast", DEFAULT_GROUP, port=port))
    try:
        assert logger.stdout is not None
        banner = logger.stdout.readline()
        assert banner.startswith("Connected to UdpMulticastBus"), banner + logger.stdout.read()
        for i in range(20):
            link.send_tactile("front", i >= 10, 0.5 * i, 10_000 * i)
        link.send("ATTITUDE", {"roll_rad": 0.25, "pitch_rad": -0.5, "yaw_rad": 3.0}, 200_000)
        time.sleep(1.0)
        logger.send_signal(signal.SIGINT)
        rest, _ = logger.communicate(timeout=20)
    finally:
        if logger.poll() is None:
            logger.kill()
            logger.wait()
        link.close()
    assert logger.returncode in (0, 130, -signal.SIGINT), rest
    db = cantools.database.load_file(str(DBC_PATH))
    assert isinstance(db, cantools.database.can.Database)
    records = _read_log(log_path)
    assert len(records) == 21, log_path.read_text()
    decoded: list[tuple[str, dict[str, Any]]] = []
    for fid, data in records:
        values = db.decode_message(fid, data)
        assert isinstance(values, dict)
        decoded.append((db.get_message_by_frame_id(fid).name, values))
    tactile = [s for n, s in decoded if n == "TACTILE_FRONT"]
    assert [s["force_n"] for s in tactile] == [0.5 * i for i in range(20)]
    assert [s["counter"] for s in tactile] == [i % 16 for i in range(20)]
    assert [str(s["contact"]) for s in tactile] == ["no_contact"] * 10 + ["contact"] * 10
    assert decoded[-1][0] == "ATTITUDE"
    assert abs(float(decoded[-1][1]["yaw_rad"]) - 3.0) < 1e-4
    assert decoded[-1][1]["time_us"] == 200_000


# ----------------------------------------------------------------------------------------------------
# socketcan


def _has_vcan0() -> bool:
    if not Path("/sys/class/net/vcan0").exists() or not hasattr(socket, "AF_CAN"):
        return False
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        return False
    return True


@pytest.mark.skipif(
    not _has_vcan0(), reason="no vcan0 (kernel without vcan/AF_CAN, or interface not created)"
)
def test_socketcan_vcan0_round_trip() -> None:
    tx = CanLink(bus=open_bus("socketcan", "vcan0"))
    rx = CanLink(bus=open_bus("socketcan", "vcan0"))
    try:
        tx.send_tactile("front", True, 3.25, 40_000)
        frames: list[DecodedFrame] = []
        deadline = time.monotonic() + 5
        while not frames and time.monotonic() < deadline:
            frames = [f for f in rx.poll(0.2) if f.name == "TACTILE_FRONT"]
        assert frames and frames[0].signals["force_n"] == 3.25 and frames[0].sim_time_us == 40_000
    finally:
        tx.close()
        rx.close()
