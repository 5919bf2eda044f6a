"""A live hover under the seeded datagram fuzzer (hil.fuzz): a few thousand datagrams to each of the
plant's, the controller's and the ground station's ports, with pre-start HEARTBEATs. Real MuJoCo, real
controller process, real UDP sockets on loopback, the recording read back."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hil.fuzz import PORTS, bench_fuzz, datagrams
from tests.conftest import write_scenario

pytestmark = pytest.mark.timeout(600)

N = 3000  # datagrams to each port


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A 2 s hover unattacked, under the spoof mix and under the hostile mix (3 runs)."""
    tmp = tmp_path_factory.mktemp("fuzz")
    path = write_scenario(tmp / "hover.yaml", duration_s=2)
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
    assert run["sent"] == {"plant": N, "controller": N, "gcs": N}
    assert run["prestart_heartbeats"] > 0  # sent before the controller's first HEARTBEAT
    assert run["harness_survived"] and run["controller_survived"]
    assert run["passed"], run["verdict"]
    # every datagram the plant read from the attacker was refused, none applied
    assert run["plant_refused_from_attacker"] == run["plant_refused"] > 0
    assert run["controller_ticks"] == 100  # one answer per 50 Hz tick: none to a stranger's SYSTEM_TIME
    assert run["controller_rejected_frames"] > 0
    assert run["gcs_frames"] > 0
    assert run["recording_bytes"] < 50_000_000


def test_the_spoofing_mix_leaves_the_truth_topics_byte_identical(bench: dict[str, Any]) -> None:
    assert _run(bench, None)["passed"]
    spoof = _run(bench, "spoof")
    assert spoof["truth_identical"] is True and spoof["truth_prefix_identical"] is True
    assert bench["ok"]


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
