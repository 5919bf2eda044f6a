"""A bounded, seeded datagram fuzzer against a live run: what a hostile local process can send.

Two mixes of UDP datagrams, each built from a seed:

- ``spoof``: well-formed, unsigned frames a stranger sends pretending to be the controller: setpoints
  (SET_ATTITUDE_TARGET) for every tick stamp, forged internals (DEBUG_FLOAT_ARRAY "CTRL") and HEARTBEATs.
  None of it may change the flight: the truth topics stay byte-identical to an unattacked run.
- ``hostile``: everything else the issue lists (#19): random bytes, truncated and bad-CRC frames, valid
  frames with NaN, inf and huge fields, wrong stamps (sensor frames and SYSTEM_TIME ticks far from sim
  time), ground-station commands with non-finite or out-of-range params, and the spoofs above.

The attacker is its own process (a real hostile local process, and no GIL shared with the plant): it
sends HEARTBEATs to the plant's port from before the controller starts, and once the run has started
(``on_start``: the controller's and the ground station's ports) it sends N datagrams to each port,
round robin, from one socket, until done or told to stop. Loopback only. A lockstep run under attack
is held in wall time (never in sim time: the flight is the same) until the attacker has sent its share,
so all N datagrams arrive while the run runs, whatever the machine's load (:meth:`Attack.pace`).
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import socket
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pymavlink.dialects.v20 import common as mavlink2

from hil.links import contract, protocol
from hil.links.mavlink import MavlinkCodec

__all__ = [
    "MIXES",
    "PORTS",
    "Attack",
    "AttackReport",
    "bench_fuzz",
    "datagrams",
    "fuzz_run",
    "truth_bytes",
]

MIXES = ("spoof", "hostile")
PORTS = ("plant", "controller", "gcs")
LOOPBACK = "127.0.0.1"
POOL = 4096  # distinct datagrams per mix and seed; the attack cycles through them
_HEARTBEAT_PERIOD_S = 0.001  # pre-start HEARTBEATs to the plant's port, until the run has started
PACE_PERIOD_US = 10_000  # a lockstep run under attack waits for the attacker's share every 10 ms sim


def _codec() -> MavlinkCodec:
    # the controller's own ids: a stranger pretending to be the unit under test
    return MavlinkCodec(protocol.PLANT_SYSTEM, protocol.CONTROLLER_COMPONENT)


def _spoof(rng: np.random.Generator, codec: MavlinkCodec, until_ms: int) -> bytes:
    """One datagram of plausible frames from a stranger: a setpoint, internals, sometimes a HEARTBEAT."""
    t_ms = int(rng.integers(0, until_ms // 20 + 1)) * 20  # on the tick grid of a 50 Hz controller
    kind = int(rng.integers(0, 4))
    out = b""
    if kind in (0, 3):
        out += codec.pack(protocol.heartbeat(protocol.CONTROLLER_COMPONENT))
    if kind in (1, 3):
        vals = {k: float(rng.normal(0.0, 10.0)) for k in contract.INTERNAL_FIELDS}
        out += codec.pack(protocol.internals(t_ms * 1000, vals))
    roll, pitch = (float(v) for v in rng.uniform(-0.5, 0.5, 2))
    out += codec.pack(protocol.attitude_target(t_ms, roll, pitch, 0.0, float(rng.uniform(0.0, 60.0))))
    return out


_BAD_FLOATS = (math.nan, math.inf, -math.inf, 1e30, -1e30, 3.4e38)


def _bad(rng: np.random.Generator) -> float:
    return float(_BAD_FLOATS[int(rng.integers(0, len(_BAD_FLOATS)))])


def _bad_field_frame(rng: np.random.Generator, until_ms: int) -> Any:
    """A well-formed message with a NaN, inf or huge field, or a stamp far from sim time."""
    t_ms = int(rng.integers(0, until_ms + 1))
    wrong_ms = int(rng.choice([until_ms * 10 + 12345, 4_000_000_000, 2**32 - 1]))
    k = int(rng.integers(0, 9))
    q = [1.0, 0.0, 0.0, 0.0]
    if k == 0:  # ATT_POS_MOCAP x = 1e30 (the 46.6 m flight)
        return mavlink2.MAVLink_att_pos_mocap_message(t_ms * 1000, q, _bad(rng), 0.0, -1.0, [0.0] * 21)
    if k == 1:  # ATTITUDE_QUATERNION time_boot_ms = 4e9 (the 0.2 m)
        return mavlink2.MAVLink_attitude_quaternion_message(wrong_ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if k == 2:
        return mavlink2.MAVLink_attitude_quaternion_message(t_ms, _bad(rng), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if k == 3:
        v = [0.0] * 13
        v[int(rng.integers(0, 6))] = _bad(rng)
        return mavlink2.MAVLink_highres_imu_message(t_ms * 1000, *v, 0b111111, 0)
    if k == 4:
        name = protocol.TACTILE_NAMES[str(rng.choice(["front", "back"]))].encode()
        return mavlink2.MAVLink_named_value_float_message(t_ms, name, _bad(rng))
    if k == 5:
        return protocol.position_target(
            t_ms * 1000, np.array([_bad(rng), 0.0, -1.0]), np.zeros(3), 0.0, _bad(rng)
        )
    if k == 6:  # a tick stamp the harness never sent
        return mavlink2.MAVLink_system_time_message(0, int(rng.choice([wrong_ms, t_ms + 7])))
    if k == 7:  # a setpoint with NaN thrust / quaternion
        return mavlink2.MAVLink_set_attitude_target_message(
            t_ms, 1, 1, 0, [_bad(rng), 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, _bad(rng)
        )
    # MAV_CMD_INJECT_FAILURE with a non-finite or out-of-range param (the GCS traceback)
    params = [float(rng.integers(0, 3)), float(rng.integers(0, 3)), 0.0, 0.0, 0.0, 0.0, 0.0]
    params[int(rng.integers(0, 2))] = _bad(rng)
    return mavlink2.MAVLink_command_long_message(1, 1, 420, 0, *params)


def _hostile(rng: np.random.Generator, codec: MavlinkCodec, until_ms: int) -> bytes:
    """One datagram of the hostile mix (see the module docstring)."""
    k = int(rng.integers(0, 6))
    if k == 0:  # random bytes, sometimes starting with a MAVLink 2 magic
        raw = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
        return (b"\xfd" + raw) if rng.random() < 0.5 else raw
    frame = codec.pack(_bad_field_frame(rng, until_ms))
    if k == 1:  # truncated
        return frame[: int(rng.integers(1, len(frame)))]
    if k == 2:  # bad CRC (or a flipped payload byte)
        b = bytearray(frame)
        b[int(rng.integers(10, len(b)))] ^= 1 << int(rng.integers(0, 8))
        return bytes(b)
    if k == 3:  # a valid frame with bad fields, then a spoof in the same datagram
        return frame + _spoof(rng, codec, until_ms)
    if k == 4:
        return frame
    return _spoof(rng, codec, until_ms)


def datagrams(mix: str, seed: int, until_ms: int, n: int = POOL) -> list[bytes]:
    """``n`` datagrams of ``mix`` ("spoof" or "hostile") for a run of ``until_ms`` ms of sim time."""
    if mix not in MIXES:
        raise ValueError(f"mix {mix!r}: expected one of {', '.join(MIXES)}")
    rng = np.random.default_rng(seed)
    codec = _codec()
    make = _spoof if mix == "spoof" else _hostile
    return [make(rng, codec, until_ms) for _ in range(n)]


def _attacker(
    conn: Connection, plant_port: int, mix: str, seed: int, until_ms: int, n: int, progress: Any
) -> None:
    """The attacker process: pre-start HEARTBEATs to the plant, then ``n`` datagrams to each port
    (``progress.value``: how many so far, per port)."""
    pool = datagrams(mix, seed, until_ms)
    hb = _codec().pack(protocol.heartbeat(protocol.CONTROLLER_COMPONENT))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((LOOPBACK, 0))
    conn.send(sock.getsockname()[1])
    sent = {"prestart_heartbeats": 0}
    ports: list[int] = []
    while not conn.poll(_HEARTBEAT_PERIOD_S):
        with contextlib.suppress(OSError):
            sock.sendto(hb, (LOOPBACK, plant_port))
            sent["prestart_heartbeats"] += 1
    msg = conn.recv()
    if msg != "stop":
        ports = list(msg)
    counts = dict.fromkeys(ports, 0)
    i = 0
    stop = False
    while ports and not stop:
        for _ in range(256):
            data = pool[i % len(pool)]
            i += 1
            for p in ports:
                with contextlib.suppress(OSError):  # ECONNREFUSED from an earlier datagram's ICMP
                    sock.sendto(data, (LOOPBACK, p))
                counts[p] += 1
            if i >= n:
                stop = True
                break
        progress.value = i
        if conn.poll(0):
            stop = conn.recv() == "stop" or stop
    sock.close()
    conn.send({"sent": {str(p): c for p, c in counts.items()}, **sent})
    if msg != "stop":
        conn.recv()  # the parent's "stop" (or end of the pipe)


class Attack:
    """The attacker process around one run: start it before the run, :meth:`go` from ``on_start``,
    :meth:`stop` after the run (returns what it sent)."""

    def __init__(self, plant_port: int, mix: str, seed: int, until_ms: int, n: int) -> None:
        ctx = mp.get_context("spawn")  # no fork of a process that may hold threads and sockets
        self._conn, child = ctx.Pipe()
        self._progress = ctx.Value("q", 0, lock=False)
        self.n = n
        self.proc = ctx.Process(
            target=_attacker,
            args=(child, plant_port, mix, seed, until_ms, n, self._progress),
            daemon=True,
        )
        self.proc.start()
        child.close()
        self.source = f"{LOOPBACK}:{self._conn.recv()}"
        self.ports: list[int] = []

    def go(self, ports: list[int]) -> None:
        """Send the N datagrams to each of ``ports`` (the plant's, the controller's, the GCS's)."""
        self.ports = list(ports)
        self._conn.send(self.ports)

    def sent(self) -> int:
        """Datagrams sent so far to each port."""
        return int(self._progress.value)

    def pace(self, t_us: int, end_us: int) -> None:
        """Hold the run (wall time; a lockstep run's flight does not change) until the attacker has sent
        its share for sim time ``t_us``: all N by 90 % of the run, so they are all sent while it runs,
        whatever the load. At most 60 s of waiting per call."""
        if not self.ports:
            return
        want = min(self.n, self.n * t_us / (0.9 * end_us))
        limit = time.monotonic() + 60
        while self.sent() < want and self.proc.is_alive() and time.monotonic() < limit:
            time.sleep(0.002)

    def stop(self) -> dict[str, Any]:
        """Stop sending; what was sent: datagrams per port and pre-start HEARTBEATs."""
        try:
            self._conn.send("stop")
            out: dict[str, Any] = self._conn.recv() if self._conn.poll(30) else {}
            with contextlib.suppress(OSError):
                self._conn.send("stop")
        except (OSError, EOFError):
            out = {}
        self.proc.join(10)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()
        self._conn.close()
        return out


@dataclass
class AttackReport:
    """One run under attack (or unattacked, ``mix`` None): what was sent and what the run made of it."""

    scenario: str
    mix: str | None
    targets: list[str]
    datagrams_per_port: int
    passed: bool
    verdict: str
    exit_code: int
    sent: dict[str, int] = field(default_factory=dict)  # per port role: plant, controller, gcs
    prestart_heartbeats: int = 0
    plant_refused: int = 0  # link_stats rx_refused of the plant link
    plant_refused_from_attacker: int = 0
    plant_refused_dropped: int = 0  # strangers' datagrams the kernel dropped on the plant's stranger socket
    plant_over_budget: int = 0
    controller_rejected_frames: int = 0  # the last /ctrl/internal rejected_frames
    controller_ticks: int = 0  # /ctrl/internal frames recorded (one per answered tick)
    gcs_frames: int = 0  # gcs->plant frames recorded on /bus/mavlink/raw
    gcs_kinds: int = 0  # distinct kinds among them (message types, and bad frames as one)
    gcs_bad_frames: int = 0
    gcs_acks: dict[str, int] = field(default_factory=dict)  # COMMAND_ACK results recorded
    gcs_unrecorded: int = 0  # GCS frames (and answers) past the recording bound (hil.gcs), counted only
    link_drops: int = 0  # link datagrams the kernel dropped on the plant's or the unit's socket
    sent_during_run: bool | None = None  # every target port got all N datagrams before the run ended
    harness_survived: bool = True  # the run returned a verdict and the recording has it
    controller_survived: bool = True  # no controller exit/error verdict, no traceback in its log
    truth_identical: bool | None = None  # /sim/truth/* byte-identical to the unattacked run
    truth_prefix_identical: bool | None = None  # ... up to where this run ended ("link flooded")
    recording_bytes: int = 0
    recording: str = ""

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def truth_bytes(path: Path) -> dict[str, list[bytes]]:
    """The message data of every /sim/truth/* topic of a recording, read back with hil.record."""
    from hil.record import load, summary

    names = [t for t in summary(path).channels if t.startswith("/sim/truth/")]
    run = load(path, names)
    return {name: list(t.data) for name, t in sorted(run.topics.items()) if name.startswith("/sim/truth/")}


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LOOPBACK, 0))
    port = int(s.getsockname()[1])
    s.close()
    return port


def fuzz_run(
    scenario_path: Path,
    out: Path,
    mix: str | None,
    n: int,
    seed: int = 0,
    controller: str | None = None,
    targets: tuple[str, ...] = PORTS,
) -> AttackReport:
    """Run ``scenario_path`` once, under ``n`` datagrams of ``mix`` to each of its three ports (None: no
        attack, with the same ground-station endpoint so that only the attack differs). ``targets``: which of
    the ports ("plant", "controller", "gcs") get the N datagrams (the plant always gets the pre-start
    HEARTBEATs)."""
    from hil.record import load, topics
    from hil.runner import Runner, StartInfo
    from hil.scenario import load_scenario

    sc = load_scenario(scenario_path)
    port = _free_port()
    attack = None if mix is None else Attack(port, mix, seed, int(sc.duration_s * 1000), n)
    roles: dict[str, str] = {}

    def on_start(info: StartInfo) -> None:
        roles[str(info.plant_port)] = "plant"
        if info.controller_addr is not None:
            roles[str(info.controller_addr[1])] = "controller"
        if info.gcs_port is not None:
            roles[str(info.gcs_port)] = "gcs"
        if attack is not None:
            attack.go([int(p) for p, role in roles.items() if role in targets])

    runner = Runner(
        sc,
        out,
        seed=seed,
        controller=controller,
        scenario_path=scenario_path,
        on_start=on_start,
        gcs_port=0,
        link=f"udp:{LOOPBACK}:{port}",
    )
    if attack is not None and sc.clock.mode == "lockstep":  # a real-time run is not held
        end_us = int(sc.duration_s * 1e6)

        def pace(r: Runner) -> None:
            t = r.plant.t_us
            if t % PACE_PERIOD_US == 0:
                attack.pace(t, end_us)

        runner.step_hooks.append(pace)
    harness_ok = True
    res = None
    try:
        res = runner.run()
    except Exception as exc:  # the harness must not raise: a report, not a traceback
        harness_ok = False
        verdict = f"harness raised {type(exc).__name__}: {exc}"
    finally:
        got = attack.stop() if attack is not None else {}
    rep = AttackReport(sc.name, mix, list(targets) if mix else [], n if mix else 0, False, "", 1)
    if res is None:
        rep.verdict, rep.harness_survived = verdict, harness_ok
        return rep
    v = res.verdict
    rep.passed, rep.verdict, rep.exit_code = v.passed, v.reason, v.exit_code
    rep.sent = {roles.get(p, p): c for p, c in got.get("sent", {}).items()}
    rep.prestart_heartbeats = int(got.get("prestart_heartbeats", 0))
    st: dict[str, Any] = dict(res.link_stats)
    rep.plant_refused = int(st.get("rx_refused", 0))
    rep.plant_over_budget = int(st.get("rx_over_budget", 0))
    rep.plant_refused_dropped = int(st.get("rx_refused_dropped", 0))
    if attack is not None:
        rep.plant_refused_from_attacker = int(st.get("refused_by_source", {}).get(attack.source, 0))
    run = load(
        res.recording, ["/ctrl/internal", "/bus/mavlink/raw", "/bus/mavlink/COMMAND_ACK", topics.VERDICT]
    )
    topic = run.topics.get
    internals = topic("/ctrl/internal")
    rows = internals.json() if internals is not None else []
    rep.controller_ticks = len(rows)
    if rows:
        rep.controller_rejected_frames = int(rows[-1].get("rejected_frames", 0))
    raw = topic("/bus/mavlink/raw")
    kinds: set[str] = set()
    for m in raw.json() if raw is not None else []:
        if m["direction"] == "gcs->plant":
            rep.gcs_frames += 1
            rep.gcs_bad_frames += not m["ok"]
            kinds.add(m["msg"] if m["ok"] else "bad")
    rep.gcs_kinds = len(kinds)
    acks = topic("/bus/mavlink/COMMAND_ACK")
    for m in acks.json() if acks is not None else []:
        name = mavlink2.enums["MAV_RESULT"][int(m["result"])].name
        rep.gcs_acks[name] = rep.gcs_acks.get(name, 0) + 1
    verdicts = topic(topics.VERDICT)
    rep.harness_survived = harness_ok and verdicts is not None and verdicts.count == 1
    if verdicts is not None and verdicts.count:
        last = verdicts.json()[-1]
        rep.gcs_unrecorded = int(last.get("gcs_unrecorded", 0))
        rep.link_drops = int(last.get("link_drops", 0))
    log = res.recording.with_suffix(".controller.log")
    tb = log.exists() and "Traceback" in log.read_text(errors="replace")
    rep.controller_survived = not tb and not v.reason.startswith(("controller error", "controller exited"))
    rep.recording_bytes = res.recording.stat().st_size
    rep.recording = str(res.recording)
    return rep


def _short(path: Path, duration_s: float | None, tmp: Path, max_rtf: float | None = None) -> Path:
    """``path`` as it is, or a copy with ``duration_s`` (a shorter run for tests) and ``gcs.max_rtf``
    (a lockstep run paced to that real-time factor, so that N datagrams fit in its wall time; the flight,
    and so the truth topics, are the same at any pace)."""
    if duration_s is None and max_rtf is None:
        return path
    data = yaml.safe_load(path.read_text())
    if duration_s is not None:
        data["duration_s"] = duration_s
    if max_rtf is not None:
        data.setdefault("gcs", {})["max_rtf"] = max_rtf
    copy = tmp / path.name
    copy.write_text(yaml.safe_dump(data))
    return copy


def bench_fuzz(
    scenarios: list[Path],
    n: int,
    out: Path,
    seed: int = 0,
    mixes: tuple[str, ...] = MIXES,
    duration_s: float | None = None,
    on_report: Callable[[AttackReport], None] | None = None,
    target_sets: list[tuple[str, ...]] | None = None,
    max_rtf: float | None = None,
) -> dict[str, Any]:
    """Each scenario unattacked, then under each mix with ``n`` datagrams to each port alone and to all
    three at once (or ``target_sets``); the figures. ``max_rtf`` paces every run (see :func:`_short`).

    ``ok``: every attacked run survived (harness and controller), got all ``n`` datagrams per target
    port while it ran (``sent_during_run``), and ended PASS, or for the hostile mix "link flooded"; a
    spoof run passed with truth topics byte-identical to the unattacked run's.
    """
    runs: list[dict[str, Any]] = []
    ok = True
    if target_sets is None:
        target_sets = [(p,) for p in PORTS] + [PORTS]
    with tempfile.TemporaryDirectory() as tmp:
        for path in scenarios:
            sc_path = _short(path, duration_s, Path(tmp), max_rtf)
            clean = fuzz_run(sc_path, out / "clean", None, 0, seed)
            reference = truth_bytes(Path(clean.recording)) if clean.recording else {}
            if on_report is not None:
                on_report(clean)
            runs.append(clean.as_dict())
            for mix in mixes:
                for targets in target_sets:
                    rep = fuzz_run(sc_path, out / mix / "+".join(targets), mix, n, seed, targets=targets)
                    if rep.recording:
                        got = truth_bytes(Path(rep.recording))
                        rep.truth_identical = got == reference
                        rep.truth_prefix_identical = set(got) == set(reference) and all(
                            v == reference[k][: len(v)] for k, v in got.items()
                        )
                    flooded = rep.verdict.startswith("link flooded")
                    rep.sent_during_run = all(rep.sent.get(t, 0) >= n for t in targets)
                    good = (
                        rep.harness_survived
                        and rep.controller_survived
                        and rep.sent_during_run
                        and (rep.passed if mix == "spoof" else rep.passed or flooded)
                        and (mix != "spoof" or bool(rep.truth_identical))
                    )
                    ok = ok and good
                    if on_report is not None:
                        on_report(rep)
                    runs.append(rep.as_dict())
    return {"datagrams_per_port": n, "seed": seed, "ok": ok, "runs": runs}
