"""A live hover under the seeded datagram fuzzer (hil.fuzz): a few thousand datagrams to each of the
plant's, the controller's and the ground station's ports, with pre-start HEARTBEATs. Real MuJoCo, real
controller process, real UDP sockets on loopback, the recording read back."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hil.fuzz import PORTS, bench_fuzz, datagrams
from hil.gcs import RECORD_FIRST
from tests.conftest import write_scenario

pytestmark = pytest.mark.timeout(600)

N = 3000  # datagrams to each port


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A 1 s hover unattacked, under the spoof mix and under the hostile mix (3 runs)."""
    tmp = tmp_path_factory.mktemp("fuzz")
    path = write_scenario(tmp / "hover.yaml", duration_s=1)
    return bench_fuzz([path], N, tmp / "runs", seed=7, target_sets=[PORTS])


def _run(bench: dict[str, Any], mix: str | None) -> dict[str, Any]:
    (run,) = [r for r in bench["runs"] if r["mix"] == mix]
    return run


def test_the_pools_are_seeded_and_hold_what_the_issue_lists() -> None:
    assert datagrams("hostile", 3, 2000, 200) == datagrams("hostile", 3, 2000, 200)
    assert datagrams("hostile", 3, 2000, 200) != datagrams("hostile", 4, 2000, 200)
    spoof = datagrams("spoof", 1, 2000, 200)
    assert all(d[0] == 0xFD for d in spoof)  # whole MAVLink 2 frames only
    with pytest.raises(ValueError, match="mix 'x'"):
        datagrams("x", 0, 1)


@pytest.mark.parametrize("mix", ["spoof", "hostile"])
def test_every_port_attacked_the_harness_and_controller_survive_and_the_run_passes(
    bench: dict[str, Any], mix: str
) -> None:
    run = _run(bench, mix)
    assert run["sent"] == {"plant": N, "controller": N, "gcs": N} and run["sent_during_run"]
    assert run["prestart_heartbeats"] > 0  # sent before the controller's first HEARTBEAT
    assert run["harness_survived"] and run["controller_survived"]
    assert run["passed"], run["verdict"]
    # every datagram the plant read from the attacker was refused, none applied
    assert run["plant_refused_from_attacker"] == run["plant_refused"] > 0
    assert run["controller_ticks"] == 50  # one answer per 50 Hz tick: none to a stranger's SYSTEM_TIME
    assert run["controller_rejected_frames"] > 0
    # issue 19: the GCS port (open to anyone) recorded every stranger's frame: 2 -> 22.5 MB. Now the
    # first RECORD_FIRST per source and kind (then 1 per sim s), the rest counted beside the verdict
    # per kind recorded: the message types the mix sends, "bad", and any other type that random bytes
    # happen to form (which datagrams the flood's kernel drops decides that)
    assert 0 < run["gcs_frames"] <= run["gcs_kinds"] * (RECORD_FIRST + 2) and run["gcs_unrecorded"] > 0
    assert run["recording_bytes"] < 3 * _run(bench, None)["recording_bytes"]
    assert run["link_drops"] == 0


def test_the_spoofing_mix_leaves_the_truth_topics_byte_identical(bench: dict[str, Any]) -> None:
    assert _run(bench, None)["passed"]
    spoof = _run(bench, "spoof")
    assert spoof["truth_identical"] is True and spoof["truth_prefix_identical"] is True
    assert bench["ok"]


def test_a_burst_of_strangers_datagrams_to_the_plants_and_the_controllers_ports_changes_nothing(
    bench: dict[str, Any], tmp_path: Path
) -> None:
    # issue 19: a flood of spoofed datagrams to the plant's or the controller's port filled the socket
    # there, the peer's frames were lost and the run ended "link flooded at t=0.02 s"
    import socket

    from hil.fuzz import truth_bytes
    from hil.runner import Runner, StartInfo
    from hil.scenario import load_scenario

    spoof = datagrams("spoof", 5, 1000, 64)
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    flood.bind(("127.0.0.1", 0))
    source = f"127.0.0.1:{flood.getsockname()[1]}"

    def on_start(info: StartInfo) -> None:
        assert info.controller_addr is not None
        for i in range(20_000):  # 20,000 each: several times either socket's receive buffer
            for port in (info.plant_port, info.controller_addr[1]):
                flood.sendto(spoof[i % 64], ("127.0.0.1", port))

    sc = load_scenario(write_scenario(tmp_path / "hover.yaml", duration_s=1))
    try:
        res = Runner(sc, tmp_path, seed=7, gcs_port=0, on_start=on_start).run()
    finally:
        flood.close()
    assert res.verdict.passed, res.verdict.reason
    st = res.link_stats
    assert st["refused_by_source"] == {source: st["rx_refused"]} and st["rx_refused_dropped"] > 0
    assert st["rx_dropped"] == st["peer_rx_dropped"] == 0
    clean = _run(bench, None)["recording"]
    assert truth_bytes(res.recording) == truth_bytes(Path(clean))


def test_non_finite_ground_station_commands_are_denied(bench: dict[str, Any]) -> None:
    run = _run(bench, "hostile")
    assert run["gcs_bad_frames"] > 0
    assert run["gcs_acks"].get("MAV_RESULT_DENIED", 0) > 0
    assert not run["gcs_acks"].get("MAV_RESULT_ACCEPTED")  # nothing the hostile mix sends is valid


def test_a_flood_on_the_controllers_own_port_is_link_flooded_not_an_unresponsive_controller(
    tmp_path: Path,
) -> None:
    # hil bench fuzz: the kernel dropped the harness's tick on the controller's full socket, and the
    # verdict blamed the controller ("controller unresponsive")
    import socket
    import sys

    from hil.runner import Runner, StartInfo
    from hil.scenario import load_scenario

    fake = tmp_path / "reads_nothing.py"
    fake.write_text(  # says hello from a socket like the runtime's, then is busy (reads nothing)
        "import os, time\n"
        "from hil.links import protocol\n"
        "from hil.links.udp import MavlinkEndpoint\n"
        "host, port = os.environ['HIL_MAVLINK_URL'].split(':')[1:]\n"
        "ep = MavlinkEndpoint(1, 191, remote=(host, int(port)))\n"
        "ep.send(protocol.heartbeat(191))\n"
        "time.sleep(60)\n"
    )
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def on_start(info: StartInfo) -> None:
        assert info.controller_addr is not None
        for _ in range(20_000):  # 20 MB: ten times the controller's receive buffer
            flood.sendto(bytes(1000), ("127.0.0.1", info.controller_addr[1]))

    sc = load_scenario(write_scenario(tmp_path / "h.yaml", duration_s=2, clock={"deadline_s": 0.5}))
    try:
        res = Runner(sc, tmp_path, controller=f"{sys.executable} {fake}", on_start=on_start).run()
    finally:
        flood.close()
    assert res.verdict.reason.startswith("link flooded: "), res.verdict.reason
    assert "dropped by the unit's full socket" in res.verdict.reason and "t=0.000 s" in res.verdict.reason


def _rx_queue(port: int) -> int:
    """Bytes waiting in the receive queues of the UDP sockets on local ``port`` (/proc/net/udp)."""
    total = 0
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        cols = line.split()
        if int(cols[1].rsplit(":", 1)[1], 16) == port:
            total += int(cols[4].split(":")[1], 16)
    return total


def test_a_lockstep_run_whose_unit_socket_dropped_datagrams_says_so_and_a_check_can_fail_it(
    tmp_path: Path,
) -> None:
    # issue 19: the kernel dropped datagrams on the unit's socket, every tick was still answered, and the
    # run passed silently, though a lockstep run that lost frames is not the run its seed makes
    import os
    import signal
    import time

    from hil.record import load, topics
    from hil.runner import Runner
    from hil.scenario import load_scenario

    checks = [{"type": "link_drops", "max": 0}]
    sc = load_scenario(write_scenario(tmp_path / "h.yaml", duration_s=0.3, checks=checks))
    runner = Runner(sc, tmp_path, gcs_port=None)

    def burst(r: Runner) -> None:
        # the unit stopped (SIGSTOP), then more empty datagrams (nothing to parse) from the plant's own
        # socket (so the pinned unit takes them) than its receive buffer holds; on again, and wait until it
        # has read what the kernel kept
        if r.plant.t_us != 100_000 or r.link is None or r.link.remote is None or r.proc is None:
            return
        remote = r.link.remote
        os.kill(r.proc.pid, signal.SIGSTOP)
        try:
            for _ in range(20_000):
                r.link.sock.sendto(b"", remote)
        finally:
            os.kill(r.proc.pid, signal.SIGCONT)
        limit = time.monotonic() + 30
        while _rx_queue(remote[1]) and time.monotonic() < limit:
            time.sleep(0.01)

    runner.step_hooks.append(burst)
    res = runner.run()
    assert res.link_stats["peer_rx_dropped"] > 0 and res.link_stats["rx_dropped"] == 0
    assert not res.verdict.passed
    assert res.verdict.reason.startswith("check link_drops failed: measured "), res.verdict.reason
    (v,) = load(res.recording, [topics.VERDICT]).topics[topics.VERDICT].json()
    assert v["link_drops"] == res.link_stats["peer_rx_dropped"]
    logs = runner.log_lines  # what /log holds
    assert any("dropped" in m and "may not be the one its seed makes" in m for m in logs), logs
    # every tick was answered: without the check the run would have passed
    assert [c.name for c in res.verdict.checks if not c.passed] == ["link_drops"]
