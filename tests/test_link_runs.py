"""Runs over the link layer: pty in lockstep and real time, the byte budget at start, MAVLink 2 signing,
an external unit, and a hostile local process (pre-start HEARTBEAT, spoofed setpoints and internals, a
flood). Real MuJoCo, real controller processes, real pseudo-terminals and UDP sockets, real MCAP."""

from __future__ import annotations

import base64
import contextlib
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import yaml
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

from hil.links import protocol
from hil.links.udp import MavlinkEndpoint
from hil.record import read_json, read_proto, summary
from hil.runner import Runner, RunResult, StartInfo
from hil.scenario import load_scenario
from tests.conftest import REPO, SCENARIOS, hil, write_scenario

pytestmark = pytest.mark.timeout(300)


def _truth(path: Path) -> tuple[list[bytes], list[tuple[int, dict]]]:  # type: ignore[type-arg]
    poses = [m.SerializeToString() for _, m in read_proto(path, "/sim/truth/pose", PoseInFrame)]
    return poses, read_json(path, "/sim/truth/state")


def _logs(path: Path) -> list[str]:
    return [m.message for _, m in read_proto(path, "/log", Log)]


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = int(s.getsockname()[1])
    s.close()
    return port


def test_hover_over_a_pty_in_lockstep_flies_exactly_as_over_udp(tmp_path: Path) -> None:
    sc = load_scenario(write_scenario(tmp_path / "h.yaml", duration_s=3))
    udp = Runner(sc, tmp_path / "udp").run()
    pty = Runner(sc, tmp_path / "pty", link="pty:921600").run()
    assert udp.verdict.passed, udp.verdict.reason
    assert (pty.verdict.passed, pty.verdict.reason) == (udp.verdict.passed, udp.verdict.reason)
    assert [c.measured for c in pty.verdict.checks] == [c.measured for c in udp.verdict.checks]
    assert _truth(pty.recording) == _truth(udp.recording)  # lockstep: the link does not change the flight
    run = summary(pty.recording).metadata["run"]
    assert run["link"].startswith("serial:/dev/pts/") and run["link"].endswith(":921600")
    assert "--mavlink serial:/dev/pts/" in run["controller_command"]
    timing = read_json(pty.recording, "/link/timing")
    assert len(timing) == 3 * 50 - 1  # one per tick, written at the next
    assert all(d["budget_bytes"] == 1843 and 0 < d["tx_bytes"] <= 1843 for _, d in timing)
    assert all(0 < d["utilisation"] <= 1 for _, d in timing)
    assert pty.link_stats["tx_over_budget"] == 0 and pty.link_stats["rx_bad"] == 0
    (hist,) = [d for _, d in read_json(pty.recording, "/link/histogram")]
    assert sum(hist["answer_latency"]["counts"]) == 150
    assert sum(hist["utilisation"]["counts"]) == 149
    assert not summary(udp.recording).channels.get("/link/timing")  # lockstep UDP records no timing


def test_hover_over_a_pty_in_real_time_records_lateness_and_latency(tmp_path: Path) -> None:
    # bounds a loaded machine meets: this is about what is recorded and checked, not about the machine
    checks = [
        {"type": "final_position", "tol_m": 0.05},
        {"type": "latency_p99", "max_ms": 60_000},
        {"type": "max_step_lateness", "max_ms": 60_000},
    ]
    sc = load_scenario(write_scenario(tmp_path / "h.yaml", duration_s=2, checks=checks))
    res = Runner(sc, tmp_path, link="pty:921600", clock_mode="realtime").run()
    assert res.verdict.passed, res.verdict.reason
    by = {c.name: c for c in res.verdict.checks}
    assert 0 < by["latency_p99"].measured < 60_000 and by["latency_p99"].unit == "ms"
    assert by["max_step_lateness"].measured > -100  # ms; negative: a step that started early
    timing = read_json(res.recording, "/link/timing")
    assert len(timing) == 2 * 50 - 1
    assert all(d["step_lateness_us"] is not None and d["budget_bytes"] == 1843 for _, d in timing)
    # a tick answered after the next one began (a loaded machine) has its latency in the histogram only
    with_latency = sum(d["answer_latency_us"] is not None for _, d in timing)
    assert with_latency >= len(timing) // 2
    (hist,) = [d for _, d in read_json(res.recording, "/link/histogram")]
    assert sum(hist["step_lateness"]["counts"]) == 99
    assert with_latency <= sum(hist["answer_latency"]["counts"]) <= 100


def test_timing_checks_without_samples_fail_instead_of_passing(tmp_path: Path) -> None:
    checks = [{"type": "max_step_lateness", "max_ms": 1000}]
    sc = load_scenario(write_scenario(tmp_path / "h.yaml", duration_s=1, checks=checks))
    res = Runner(sc, tmp_path).run()  # lockstep: no wall-clock slots, so no lateness samples
    assert not res.verdict.passed and "no samples" in res.verdict.checks[0].detail


def test_a_baud_rate_too_low_for_one_tick_is_refused_at_start_with_one_line(tmp_path: Path) -> None:
    r = hil("run", str(SCENARIOS / "dock_wall.yaml"), "--link", "pty:57600", "--out", str(tmp_path), "-q")
    assert r.returncode == 2, r.stdout + r.stderr
    lines = [line for line in (r.stdout + r.stderr).splitlines() if line.strip()]
    assert len(lines) == 1, lines
    assert "pty:57600" in lines[0] and "bytes" in lines[0] and "carries 115" in lines[0]
    assert "Traceback" not in r.stderr and not list(tmp_path.glob("*.mcap"))


@pytest.mark.parametrize(
    ("args", "why"),
    [
        (["--link", "udp:10.1.2.3:14560"], "needs --signing-key"),
        (["--controller", "external"], "--signing-key or --peer"),
        (["--link", "tcp:1.2.3.4:5"], "expected udp:HOST:PORT"),
        (["--signing-key", "/no/such/key"], "--signing-key /no/such/key"),
    ],
)
def test_link_options_that_cannot_run_are_exit_2_with_one_line(
    tmp_path: Path, args: list[str], why: str
) -> None:
    r = hil("run", str(SCENARIOS / "hover.yaml"), *args, "--out", str(tmp_path), "-q")
    assert r.returncode == 2, r.stdout + r.stderr
    out = [line for line in (r.stdout + r.stderr).splitlines() if line.strip()]
    assert len(out) == 1 and why in out[0], out


class _Spoofer:
    """A hostile local process's socket: unsigned setpoints (full thrust, 0.5 rad roll) for every tick
    stamp, forged controller internals, and HEARTBEATs, sent to the plant's port in a loop."""

    def __init__(self, port: int, until_ms: int) -> None:
        self.port = port
        self.until_ms = until_ms
        self.sent = 0
        self.stop = threading.Event()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.source = f"127.0.0.1:{self.sock.getsockname()[1]}"
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        ep = MavlinkEndpoint(1, 191)
        while not self.stop.is_set():
            for ms in range(0, self.until_ms, 20):
                if self.stop.is_set():
                    break
                data = (
                    ep.pack(protocol.heartbeat(protocol.CONTROLLER_COMPONENT))
                    + ep.pack(protocol.internals(ms * 1000, {"est_x": 99.0, "mode_lon": 1.0}))
                    + ep.pack(protocol.attitude_target(ms, 0.5, 0.0, 0.0, 1.0))
                )
                with contextlib.suppress(OSError):
                    self.sock.sendto(data, ("127.0.0.1", self.port))
                self.sent += 1
                self.stop.wait(0.0005)

    def __enter__(self) -> _Spoofer:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(5)
        self.sock.close()


def _attacked(sc_path: Path, out: Path, **kw: object) -> tuple[RunResult, _Spoofer]:
    sc = load_scenario(sc_path)
    port = _free_port()
    spoofer = _Spoofer(port, int(sc.duration_s * 1000))
    with spoofer:  # sending before the controller has started: its HEARTBEATs come first
        res = Runner(sc, out, link=f"udp:127.0.0.1:{port}", **kw).run()  # type: ignore[arg-type]
    return res, spoofer


@pytest.fixture(scope="module")
def takeover(tmp_path_factory: pytest.TempPathFactory) -> tuple[RunResult, RunResult, _Spoofer, StartInfo]:
    """A clean hover, and the same hover with a hostile local socket spoofing from before the start."""
    tmp = tmp_path_factory.mktemp("takeover")
    path = write_scenario(tmp / "h.yaml", duration_s=3)
    clean = Runner(load_scenario(path), tmp / "clean").run()
    seen: list[StartInfo] = []
    res, spoofer = _attacked(path, tmp / "attacked", on_start=seen.append)
    assert spoofer.sent > 100 and seen
    assert res.verdict.passed, res.verdict.reason
    return clean, res, spoofer, seen[0]


def test_a_heartbeat_before_the_controller_does_not_make_a_stranger_the_peer(
    takeover: tuple[RunResult, RunResult, _Spoofer, StartInfo],
) -> None:
    _, res, spoofer, info = takeover
    assert info.controller_addr is not None
    assert f"{info.controller_addr[0]}:{info.controller_addr[1]}" != spoofer.source
    # refused, counted per source, logged once
    assert res.link_stats["refused_by_source"][spoofer.source] == res.link_stats["rx_refused"] > 100
    assert sum(f"refusing frames from {spoofer.source}" in m for m in _logs(res.recording)) == 1


def test_setpoints_from_a_foreign_socket_are_not_applied(
    takeover: tuple[RunResult, RunResult, _Spoofer, StartInfo],
) -> None:
    clean, res, _, _ = takeover
    assert len(read_json(res.recording, "/ctrl/setpoint")) == 150  # one per tick: the controller's
    assert _truth(res.recording) == _truth(clean.recording)  # the vehicle flew exactly as without them


def test_internals_from_a_foreign_socket_are_not_recorded_as_the_controllers(
    takeover: tuple[RunResult, RunResult, _Spoofer, StartInfo],
) -> None:
    _, res, _, _ = takeover
    internals = read_json(res.recording, "/ctrl/internal")
    assert len(internals) == 150 and all(d["est_x"] != 99.0 for _, d in internals)


def test_dock_wall_signed_passes_and_a_spoofer_changes_nothing(tmp_path: Path) -> None:
    key = tmp_path / "key"
    key.write_text("a run's shared secret\n")
    # dock_wall as shipped, with more wall time for the controller's start on a loaded machine
    clock = {
        **yaml.safe_load((SCENARIOS / "dock_wall.yaml").read_text()).get("clock", {}),
        "startup_timeout_s": 180,
    }
    path = write_scenario(tmp_path / "dock_wall.yaml", "dock_wall.yaml", clock=clock)
    clean = Runner(load_scenario(path), tmp_path / "clean", signing_key=key, scenario_path=path).run()
    assert clean.verdict.passed, clean.verdict.reason
    res, spoofer = _attacked(path, tmp_path / "attacked", signing_key=key, scenario_path=path)
    assert res.verdict.passed, res.verdict.reason
    assert spoofer.sent > 1000
    assert res.link_stats["refused_by_source"][spoofer.source] == res.link_stats["rx_refused"] > 1000
    assert _truth(res.recording) == _truth(clean.recording)  # truth topics byte-identical
    assert summary(res.recording).metadata["run"]["signing"] == "on"
    assert "--signing-key" in summary(res.recording).metadata["run"]["controller_command"]
    raw = read_json(res.recording, "/bus/mavlink/raw")
    signed = [base64.b64decode(m["data"])[2] & 0x01 for _, m in raw[:50]]
    assert all(signed)  # frames on the wire are signed (the incompat flag)


def test_an_external_unit_signed_with_the_key_is_the_peer_and_unsigned_frames_are_refused(
    tmp_path: Path,
) -> None:
    key = tmp_path / "key"
    key.write_text("ab" * 32)
    port = _free_port()
    sc = load_scenario(write_scenario(tmp_path / "h.yaml", duration_s=2))
    unit = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "controllers.node",
            "--mavlink",
            f"udp:127.0.0.1:{port}",
            "--signing-key",
            str(key),
        ],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        with _Spoofer(port, 2000) as spoofer:
            res = Runner(
                sc, tmp_path, controller="external", link=f"udp:127.0.0.1:{port}", signing_key=key
            ).run()
    finally:
        unit.terminate()
        unit.wait(10)
    assert res.verdict.passed, res.verdict.reason
    assert (
        "unit under test: udp:127.0.0.1:" in res.verdict.reason
        and f"udp:127.0.0.1:{port}" in res.verdict.reason
    )
    assert spoofer.source not in res.verdict.reason
    assert res.link_stats["rx_unsigned"] > 100
    assert res.link_stats["refused_by_source"][spoofer.source] > 100
    assert summary(res.recording).metadata["run"]["controller_command"] == "external"


def test_a_flood_never_holds_the_run_past_the_deadline_and_the_recording_stays_bounded(
    tmp_path: Path,
) -> None:
    fake = tmp_path / "silent.py"
    fake.write_text(  # a controller that says hello and then never answers a tick
        "import os, time\n"
        "from hil.links import protocol\n"
        "from hil.links.udp import MavlinkEndpoint\n"
        "host, port = os.environ['HIL_MAVLINK_URL'].split(':')[1:]\n"
        "ep = MavlinkEndpoint(1, 191, remote=(host, int(port)))\n"
        "ep.send(protocol.heartbeat(191))\n"
        "time.sleep(60)\n"
    )
    sc = load_scenario(write_scenario(tmp_path / "h.yaml", duration_s=3, clock={"deadline_s": 0.5}))
    port = _free_port()
    stop = threading.Event()

    def flood() -> None:
        socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(4)]
        junk = bytes(range(256)) * 4
        while not stop.is_set():
            for s in socks:
                for _ in range(50):
                    with contextlib.suppress(OSError):
                        s.sendto(junk, ("127.0.0.1", port))
        for s in socks:
            s.close()

    t = threading.Thread(target=flood, daemon=True)
    t.start()
    try:
        res = Runner(sc, tmp_path, controller=f"{sys.executable} {fake}", link=f"udp:127.0.0.1:{port}").run()
    finally:
        stop.set()
        t.join(5)
    # the plant's socket is pinned to the unit's (hil.links.udp): the flood cannot drown its answer, so
    # a unit that never answers is what the verdict names, at the deadline, flood or not
    assert res.verdict.reason.startswith("controller unresponsive: no answer to the tick at t=0.000 s")
    assert res.link_stats["rx_refused"] + res.link_stats["rx_refused_dropped"] >= 1000
    assert len(res.link_stats["refused_by_source"]) == 4
    assert res.recording.stat().st_size < 1_000_000
    assert not [
        m
        for _, m in read_json(res.recording, "/bus/mavlink/raw")
        if m["direction"] == "ctrl->plant" and not m["ok"]
    ]
