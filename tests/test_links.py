"""The link layer on its own: URLs, the pty/serial adapter, signing, who may talk to the plant, receive
budget. Real pseudo-terminals (pyserial on the other end), real UDP sockets on loopback, real processes."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.links import protocol
from hil.links.link import load_key, parse_url, signing_timestamp
from hil.links.peer import udp_port_owned_by
from hil.links.serial import budget_per_tick, open_pty, open_serial
from hil.links.udp import READ_PER_POLL, MavlinkEndpoint

pytestmark = pytest.mark.timeout(60)


def _poll_until(link: object, n: int, timeout_s: float = 5.0) -> list:  # type: ignore[type-arg]
    out: list = []  # type: ignore[type-arg]
    limit = time.monotonic() + timeout_s
    while len([f for f in out if f.msg is not None]) < n and time.monotonic() < limit:
        out.extend(link.poll(0.05))  # type: ignore[attr-defined]
    return out


@pytest.mark.parametrize(
    ("url", "text"),
    [
        ("udp:127.0.0.1:0", "udp:127.0.0.1:0"),
        ("udpout:127.0.0.1:14550", "udp:127.0.0.1:14550"),
        ("serial:/dev/ttyUSB0:57600", "serial:/dev/ttyUSB0:57600"),
        ("pty:921600", "pty:921600"),
    ],
)
def test_link_urls_read_back(url: str, text: str) -> None:
    assert str(parse_url(url)) == text


@pytest.mark.parametrize("url", ["tcp:1.2.3.4:5", "udp:127.0.0.1", "pty:fast", "serial::9600", "pty:0"])
def test_bad_link_urls_are_one_line_errors(url: str) -> None:
    with pytest.raises(ValueError, match="link") as exc:
        parse_url(url)
    assert "\n" not in str(exc.value)


def test_pty_carries_frames_both_ways_and_resyncs_after_garbage() -> None:
    plant, device = open_pty(921600, 1, 1)
    ctrl = open_serial(device, 921600, 1, 191)
    try:
        plant.send(protocol.heartbeat(1))
        plant.flush()
        plant._port.write(b"\x00noise\xfd\x05")  # noqa: SLF001 - bytes that are no frame, a lone magic byte
        plant.send(protocol.attitude(20_000, [1.0, 0.0, 0.0, 0.0], [0.1, 0.2, 0.3]))
        got = _poll_until(ctrl, 2)
        kinds = [f.msg.get_type() for f in got if f.msg is not None]
        assert kinds == ["HEARTBEAT", "ATTITUDE_QUATERNION"]
        assert ctrl.stats.rx_bad >= 1
        ctrl.send(protocol.attitude_target(20, 0.0, 0.1, 0.0, 0.5))
        back = _poll_until(plant, 1)
        assert [f.msg.get_type() for f in back if f.msg is not None] == ["SET_ATTITUDE_TARGET"]
    finally:
        ctrl.close()
        plant.close()


def test_serial_byte_budget_refuses_and_counts_what_does_not_fit() -> None:
    assert budget_per_tick(57600, 20_000) == 115
    assert budget_per_tick(921600, 20_000) == 1843
    plant, _ = open_pty(57600, 1, 1)
    try:
        plant.new_tick(byte_budget=budget_per_tick(57600, 20_000))
        sent = sum(bool(plant.queue(protocol.heartbeat(1))) for _ in range(10))
        assert sent == 115 // 21  # a HEARTBEAT is 21 bytes
        assert plant.stats.tx_over_budget == 10 - sent
        assert plant.tick_bytes <= plant.budget  # type: ignore[operator]
        plant.new_tick(byte_budget=115)
        assert plant.queue(protocol.heartbeat(1))
    finally:
        plant.close()


def test_signed_link_refuses_unsigned_and_wrongly_signed_frames(tmp_path: Path) -> None:
    (tmp_path / "k").write_text("correct horse battery staple\n")
    (tmp_path / "other").write_text("ab" * 32)
    key, other = load_key(tmp_path / "k"), load_key(tmp_path / "other")
    assert len(key) == 32 and other == bytes([0xAB]) * 32
    plant = MavlinkEndpoint(1, 1)
    plant.set_key(key, signing_timestamp())
    good = MavlinkEndpoint(1, 191, remote=("127.0.0.1", plant.port))
    good.set_key(key, signing_timestamp(), link_id=1)
    wrong = MavlinkEndpoint(1, 191, remote=("127.0.0.1", plant.port))
    wrong.set_key(other, signing_timestamp(), link_id=2)
    plain = MavlinkEndpoint(1, 191, remote=("127.0.0.1", plant.port))
    try:
        for ep in (plain, wrong, good):
            ep.send(protocol.attitude_target(20, 0.0, 0.1, 0.0, 0.5))
        got = _poll_until(plant, 1)
        time.sleep(0.1)
        got += plant.poll(0.0)
        assert [f.msg.get_type() for f in got if f.msg is not None] == ["SET_ATTITUDE_TARGET"]
        assert all(f.msg is not None for f in got)  # refused frames never reach the caller
        assert plant.stats.rx_unsigned == 2
        assert sorted(plant.stats.refused_by_source.values()) == [1, 1]
    finally:
        for ep in (plant, good, wrong, plain):
            ep.close()


def test_key_file_errors_are_one_line(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no-such"):
        load_key(tmp_path / "no-such")
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(ValueError, match="empty"):
        load_key(tmp_path / "empty")


def test_source_port_ownership_is_read_from_proc() -> None:
    child = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import socket, sys, time\n"
            "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(('127.0.0.1', 0))\n"
            "print(s.getsockname()[1], flush=True); time.sleep(30)\n",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    mine = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mine.bind(("127.0.0.1", 0))
    try:
        assert child.stdout is not None
        port = int(child.stdout.readline())
        assert udp_port_owned_by(port, child.pid) is True
        assert udp_port_owned_by(mine.getsockname()[1], child.pid) is False
    finally:
        child.kill()
        child.wait()
        mine.close()


def test_a_refused_source_is_counted_per_source_and_never_parsed() -> None:
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof.bind(("127.0.0.1", 0))
    plant = MavlinkEndpoint(1, 1, accept=lambda addr: addr[1] != spoof.getsockname()[1])
    friend = MavlinkEndpoint(1, 191, remote=("127.0.0.1", plant.port))
    try:
        frame = MavlinkEndpoint(1, 191).pack(protocol.heartbeat(191))
        for _ in range(5):
            spoof.sendto(frame, ("127.0.0.1", plant.port))
        friend.send(protocol.heartbeat(191))
        got = _poll_until(plant, 1)
        assert len([f for f in got if f.msg is not None]) == 1
        assert plant.remote == ("127.0.0.1", friend.port)  # the stranger did not become the peer
        assert plant.stats.refused_by_source == {f"127.0.0.1:{spoof.getsockname()[1]}": 5}
        assert plant.refused_new == [f"127.0.0.1:{spoof.getsockname()[1]}"]  # logged once
    finally:
        spoof.close()
        plant.close()
        friend.close()


def test_poll_reads_a_bounded_number_of_datagrams_and_honours_the_tick_budget() -> None:
    plant = MavlinkEndpoint(1, 1, accept=lambda addr: False)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for _ in range(READ_PER_POLL + 200):
            s.sendto(b"x", ("127.0.0.1", plant.port))
        time.sleep(0.05)
        plant.poll(0.0)
        assert plant.stats.rx_datagrams == READ_PER_POLL
        plant.new_tick(100)
        plant.poll(0.0)
        plant.poll(0.0)
        assert plant.stats.rx_datagrams == READ_PER_POLL + 100
        assert plant.stats.rx_over_budget >= 1
    finally:
        s.close()
        plant.close()
