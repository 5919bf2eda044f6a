"""hil.runner end to end: real MuJoCo, real UDP on loopback, a real controller process, real MCAP."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from foxglove_schemas_protobuf.Log_pb2 import Log

from hil.record import read_json, read_proto, recover, summary
from hil.runner import Runner, StartInfo
from hil.scenario import load_scenario
from tests.conftest import REPO, SCENARIOS, hil, write_scenario

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def hover_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess[str], Path]:
    out = tmp_path_factory.mktemp("hover")
    r = hil("run", str(SCENARIOS / "hover.yaml"), "--out", str(out))
    files = list(out.glob("*.mcap"))
    assert len(files) == 1, r.stdout + r.stderr
    return r, files[0]


def test_hover_passes_and_prints_the_realtime_factor(
    hover_run: tuple[subprocess.CompletedProcess[str], Path],
) -> None:
    r, _ = hover_run
    assert r.returncode == 0, r.stdout + r.stderr
    assert re.search(r"real-time factor \d+\.\d+x", r.stdout)
    for name in ("final_position", "position_rmse", "max_tilt", "deadline_misses"):
        assert name in r.stdout


def test_recording_has_the_contract_topics(hover_run: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    _, path = hover_run
    s = summary(path)
    assert s.finished
    topics = s.channels
    for t in ("/bus/mavlink/raw", "/sim/truth/pose", "/test/verdict", "/tf", "/ctrl/setpoint"):
        assert t in topics and topics[t].message_count > 0, t
    assert all(c.schema_name for c in topics.values())
    directions = {m["direction"] for _, m in read_json(path, "/bus/mavlink/raw")}
    assert directions == {"plant->ctrl", "ctrl->plant"}
    verdict = read_json(path, "/test/verdict")[-1][1]
    assert verdict["passed"] is True
    run = s.metadata["run"]
    assert "controllers.node" in run["controller_command"]
    assert int(run["controller_pid"]) != int(run["harness_pid"])
    assert s.metadata["verdict"]["passed"] == "true"
    assert {"model.xml", "scenario.yaml"} <= set(s.attachments)


def test_every_sensor_frame_carries_sim_time(
    hover_run: tuple[subprocess.CompletedProcess[str], Path],
) -> None:
    _, path = hover_run
    imu = read_json(path, "/bus/mavlink/HIGHRES_IMU")
    assert len(imu) == 2500  # 250 Hz for 10 s
    assert all(m["time_usec"] == t for t, m in imu)
    mocap = read_json(path, "/bus/mavlink/ATT_POS_MOCAP")
    assert len(mocap) == 1000
    sp = read_json(path, "/bus/mavlink/SET_ATTITUDE_TARGET")
    assert [m["time_boot_ms"] for _, m in sp] == [t // 1000 for t, _ in sp]


def _pose_payloads(path: Path) -> list[bytes]:
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

    return [m.SerializeToString() for _, m in read_proto(path, "/sim/truth/pose", PoseInFrame)]


def test_same_seed_same_truth_other_seed_differs(tmp_path: Path, short_hover: Path) -> None:
    outs = []
    for i, seed in enumerate((7, 7, 8)):
        r = hil("run", str(short_hover), "--out", str(tmp_path / f"r{i}"), "--seed", str(seed), "-q")
        assert r.returncode == 0, r.stdout + r.stderr
        outs.append(_pose_payloads(next((tmp_path / f"r{i}").glob("*.mcap"))))
    assert len(outs[0]) == 300
    assert outs[0] == outs[1]
    assert outs[0] != outs[2]


def test_quiet_steps_back_to_back_record_what_single_steps_record(tmp_path: Path) -> None:
    """The loop runs the physics steps between events back to back (Plant.advance); a step hook that
    does nothing forces one step at a time. Both record the same truth, frames and setpoints, byte for
    byte (wall-clock fields aside: the tick's wall stamp, the law's solve time, the log)."""
    from hil.record.reader import load
    from hil.scenario import parse_scenario

    sc = parse_scenario({"name": "hover1", "duration_s": 1, "mission": {"hover": {}}, "gcs": {"port": None}})
    runs = []
    for per_step in (False, True):
        runner = Runner(sc, tmp_path / f"r{int(per_step)}")
        if per_step:
            runner.step_hooks.append(lambda _r: None)
        grouped = []
        advance = runner.plant.advance
        runner.plant.advance = lambda n, advance=advance, grouped=grouped: (grouped.append(n), advance(n))[1]  # type: ignore[method-assign]
        res = runner.run()
        assert res.verdict.passed, res.verdict.reason
        assert (max(grouped) > 1) is not per_step and sum(grouped) == 1000
        runs.append(load(res.recording))
    a, b = runs
    assert set(a.topics) == set(b.topics)
    wall = {
        "/bus/mavlink/SYSTEM_TIME",
        "/bus/mavlink/DEBUG_FLOAT_ARRAY",
        "/bus/mavlink/raw",
        "/ctrl/internal",
        "/log",
    }
    for name in sorted(set(a.topics) - wall):
        assert a.topics[name].t_us == b.topics[name].t_us, name
        assert a.topics[name].data == b.topics[name].data, name
    assert len(a.topics["/sim/truth/state"].data) == 100


def test_sigkill_then_recover_loses_at_most_about_a_second(tmp_path: Path) -> None:
    sc = write_scenario(tmp_path / "long.yaml", base="dock_wall.yaml", duration_s=60)
    p = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "run", str(sc), "--out", str(tmp_path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
    )
    progress: list[tuple[float, float]] = []  # (wall time, sim time) as the harness reported it
    assert p.stderr is not None
    for line in p.stderr:
        m = re.search(r"t=(\d+\.\d+)/", line)
        if m:
            progress.append((time.monotonic(), float(m.group(1))))
        if progress and progress[-1][1] >= 20.0:
            break
    kill_wall = time.monotonic()
    p.send_signal(signal.SIGKILL)
    p.wait()
    # The recorder's writer process outlives the harness: it sees EOF and finishes the file (it
    # would leave a .partial only if it were killed too). Accept either; recover a .partial.
    deadline = time.monotonic() + 20
    while list(tmp_path.glob("*.mcap.partial")) and time.monotonic() < deadline:
        time.sleep(0.05)
    partials = list(tmp_path.glob("*.mcap.partial"))
    if partials:
        rep = recover(partials[0], tmp_path / "recovered.mcap")
        assert rep.truncated
        rec = tmp_path / "recovered.mcap"
    else:
        rec = next(f for f in tmp_path.glob("*.mcap") if f.name != "recovered.mcap")
    s = summary(rec)
    pid = int(s.metadata["run"]["controller_pid"])
    with __import__("contextlib").suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)
    last_sim = read_json(rec, "/sim/truth/state")[-1][0] / 1e6
    # Everything the harness had reached 1.2 s of wall time before the kill is in the file.
    reached = max((sim for wall, sim in progress if wall <= kill_wall - 1.2), default=0.0)
    assert last_sim >= reached - 0.02, (last_sim, reached, progress[-3:])
    assert s.finished


def _garbage_sender(info: StartInfo, done: threading.Event, sent: list[int]) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    targets = [("127.0.0.1", info.plant_port)]
    if info.controller_addr:
        targets.append(info.controller_addr)
    for i in range(20):
        for t in targets:
            s.sendto(b"\xfd\x09garbage" + bytes([i]) * 7, t)
            sent.append(1)
        time.sleep(0.01)
    s.close()
    done.set()


def test_garbage_on_both_ports_is_counted_logged_and_the_run_goes_on(tmp_path: Path) -> None:
    sc = load_scenario(write_scenario(tmp_path / "h.yaml", duration_s=4))
    done = threading.Event()
    sent: list[int] = []

    def on_start(info: StartInfo) -> None:
        threading.Thread(target=_garbage_sender, args=(info, done, sent), daemon=True).start()

    res = Runner(sc, tmp_path, on_start=on_start).run()
    assert done.wait(10)
    assert res.verdict.passed, res.verdict.reason
    # the sender is not the controller: the plant refuses its datagrams unparsed, counted per source
    assert res.link_stats["rx_refused"] >= 20
    assert sum(res.link_stats["refused_by_source"].values()) == res.link_stats["rx_refused"]
    raw = read_json(res.recording, "/bus/mavlink/raw")
    assert not [m for _, m in raw if not m["ok"] and m["direction"] == "ctrl->plant"]
    logs = summary(res.recording).metadata["verdict"]["link_stats"]
    assert json.loads(logs)["rx_refused"] >= 20
    assert (
        sum("link: refusing frames from" in m.message for _, m in read_proto(res.recording, "/log", Log)) == 1
    )
    internals = read_json(res.recording, "/ctrl/internal")
    assert internals[-1][1]["rejected_frames"] >= 20  # the controller counted its share


def _fake_controller(tmp_path: Path, body: str) -> str:
    f = tmp_path / "fake.py"
    f.write_text(
        "import os, socket, sys, time\n"
        "from hil.links import protocol\n"
        "from hil.links.udp import MavlinkEndpoint\n"
        "host, port = os.environ['HIL_MAVLINK_URL'].split(':')[1:]\n"
        "ep = MavlinkEndpoint(1, 191, remote=(host, int(port)))\n"
        "ep.send(protocol.heartbeat(191))\n" + body
    )
    return f"{sys.executable} {f}"


def test_silent_controller_is_an_unresponsive_verdict_not_a_hang(tmp_path: Path) -> None:
    sc = write_scenario(tmp_path / "h.yaml", duration_s=3, clock={"deadline_s": 0.5})
    cmd = _fake_controller(tmp_path, "time.sleep(30)\n")
    r = hil("run", str(sc), "--out", str(tmp_path), "--controller", cmd, "-q", timeout=60)
    assert r.returncode == 1
    assert "controller unresponsive" in r.stdout
    assert summary(next(tmp_path.glob("*.mcap"))).finished


def test_controller_that_exits_is_a_verdict(tmp_path: Path) -> None:
    sc = write_scenario(tmp_path / "h.yaml", duration_s=3)
    cmd = _fake_controller(tmp_path, "time.sleep(0.3)\nsys.exit(3)\n")
    r = hil("run", str(sc), "--out", str(tmp_path), "--controller", cmd, "-q")
    assert r.returncode == 1
    assert "controller exited (code 3)" in r.stdout
    v = read_json(next(tmp_path.glob("*.mcap")), "/test/verdict")[-1][1]
    assert v["passed"] is False and "exited" in v["reason"]


def test_dock_wall_passes_with_the_default_controller(tmp_path: Path) -> None:
    r = hil("run", str(SCENARIOS / "dock_wall.yaml"), "--out", str(tmp_path), "-q")
    assert r.returncode == 0, r.stdout + r.stderr
    mode = read_json(next(tmp_path.glob("*.mcap")), "/sim/mode")
    assert [m["mode"] for _, m in mode][:2] == ["FF", "PI"]


def test_realtime_clock_paces_to_the_wall(tmp_path: Path) -> None:
    # In real time a miss is the machine's scheduling (CI once measured 1 of 200 ticks on a loaded 2-core
    # runner), not the clock's pacing, which is what this test is about: allow 5 % of the ticks.
    checks = yaml.safe_load((SCENARIOS / "hover.yaml").read_text())["checks"]
    checks = [c if c["type"] != "deadline_misses" else {**c, "max": 10} for c in checks]
    sc = write_scenario(tmp_path / "h.yaml", duration_s=2, checks=checks)
    t0 = time.monotonic()
    r = hil("run", str(sc), "--out", str(tmp_path), "--clock", "realtime", "-q")
    wall = time.monotonic() - t0
    assert r.returncode == 0, r.stdout + r.stderr
    # Pacing never runs ahead of the wall clock; how far a loaded machine falls behind is not asserted.
    assert wall >= 2.0
    rtf = float(re.search(r"real-time factor ([0-9.]+)x", r.stdout).group(1))  # type: ignore[union-attr]
    assert rtf <= 1.05, r.stdout
