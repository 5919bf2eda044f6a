"""``hil check-controller``: a conformance run of any controller command against the contract.

In the spirit of Gymnasium's ``check_env``: no MuJoCo, no scenario. The harness side is scripted: the
vehicle holds a hover at a known NED position, every sensor channel at its default rate, the reference is
that position, and ticks are paced at real time. Halfway through, one sensor channel (mocap) goes silent
for a while, then garbage datagrams (random bytes, bad-CRC and truncated frames) arrive between the ticks.
At the end the controller gets SIGTERM. Each rule of the contract is reported pass/fail with its evidence.
"""

from __future__ import annotations

import math
import os
import random
import signal
import statistics
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil import controller_process
from hil.links import contract, protocol
from hil.links.contract import ControllerConfig, Surface
from hil.links.udp import LOOPBACK, MavlinkEndpoint

__all__ = ["RULES", "Report", "RuleResult", "Session", "check"]

#: (name, required, what it checks) — in the order they are reported
RULES: tuple[tuple[str, bool, str], ...] = (
    ("heartbeat", True, "a HEARTBEAT within the start-up time"),
    ("ticks_answered", True, "every tick answered before the deadline (and the process still running)"),
    ("stamps", True, "every SET_ATTITUDE_TARGET carries the time_boot_ms of the tick it answers"),
    ("setpoint_valid", True, "finite setpoint: |q| within 10 % of 1, thrust in [0, 1]"),
    ("dropped_channel", True, "keeps answering while one sensor channel (mocap) is silent"),
    ("garbage", True, "keeps answering while garbage datagrams arrive"),
    ("internals", True, "when sent: CTRL before the setpoint, time_usec = tick, est_x/y/z at the vehicle"),
    ("sigterm", True, f"exits within {contract.TIMING.shutdown_grace_s:g} s of SIGTERM"),
    ("realtime", False, "answers within one control period (needed for --clock realtime)"),
)

# the scripted hover: position (m, NED), at rest, level; default rates of the scenario model
_POS = np.array([0.5, 0.0, -1.0])
_Q = np.array([1.0, 0.0, 0.0, 0.0])
_ACC = np.array([0.0, 0.0, -contract.GRAVITY_M_S2])  # specific force at hover, FRD


@dataclass(frozen=True)
class Session:
    """The scripted session: durations in sim s (paced at real time), deadlines in wall s."""

    duration_s: float = 4.0
    control_hz: float = contract.TIMING.control_hz
    deadline_s: float = contract.TIMING.deadline_s
    startup_timeout_s: float = contract.TIMING.startup_timeout_s
    drop: tuple[float, float] = (1.5, 2.5)  #: mocap silent in this window
    garbage: tuple[float, float] = (2.5, 3.0)  #: garbage datagrams in this window
    seed: int = 0


@dataclass
class RuleResult:
    """One rule's outcome: ``passed`` None means not applicable (e.g. no internals sent)."""

    name: str
    required: bool
    passed: bool | None
    evidence: str

    @property
    def ok(self) -> bool:
        """Whether the rule does not fail the check (passed, skipped, or optional)."""
        return self.passed is not False or not self.required


@dataclass
class Report:
    """Every rule's result, and the controller's log tail for the reader of a failure."""

    command: list[str]
    rules: list[RuleResult] = field(default_factory=list)
    log_tail: str = ""

    @property
    def passed(self) -> bool:
        """Every required rule holds."""
        return all(r.ok for r in self.rules)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (``--json``)."""
        return {
            "command": self.command,
            "passed": self.passed,
            "rules": [r.__dict__ for r in self.rules],
        }


@dataclass
class _Evidence:
    answered: int = 0
    ticks: int = 0
    latencies: list[float] = field(default_factory=list)
    wrong_stamp: str = ""
    invalid: str = ""
    missed: str = ""
    exited: str = ""
    drop_ticks: int = 0
    drop_answered: int = 0
    garbage_ticks: int = 0
    garbage_answered: int = 0
    garbage_sent: int = 0
    internals: int = 0
    internals_bad: str = ""
    stopped_us: int | None = None  # the tick at which the session stopped early


def _garbage(rng: random.Random, good: bytes) -> list[bytes]:
    """Random bytes, the same frame with a bad CRC, and the frame truncated."""
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    return [
        bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 280))),
        bytes(bad_crc),
        good[: len(good) // 2],
    ]


def _setpoint_problem(msg: Any) -> str:
    q = [float(c) for c in msg.q]
    vals = [*q, float(msg.thrust)]
    if not all(math.isfinite(v) for v in vals):
        return f"non-finite setpoint q={q} thrust={msg.thrust}"
    n = math.sqrt(sum(c * c for c in q))
    if not 0.9 <= n <= 1.1:
        return f"|q| = {n:.3g} (expected 1)"
    if not 0.0 <= msg.thrust <= 1.0:
        return f"thrust {msg.thrust:.3g} outside [0, 1]"
    return ""


def _internals_problem(msg: Any, t_us: int, setpoint_seen: bool) -> str:
    if setpoint_seen:
        return f"CTRL of tick {t_us // 1000} ms came after its setpoint"
    if int(msg.time_usec) != t_us:
        return f"CTRL time_usec {msg.time_usec} at tick {t_us} us"
    d = protocol.decode_internals(msg)
    est = np.array([d["est_x"], d["est_y"], d["est_z"]])
    if np.all(np.isfinite(est)) and float(np.max(np.abs(est - _POS))) > 0.5:
        return f"est_x/y/z = {est.round(3).tolist()} at a vehicle held at {_POS.tolist()} (layout?)"
    return ""


class _Harness:
    def __init__(self, link: MavlinkEndpoint, proc: subprocess.Popen[bytes], s: Session) -> None:
        self.link, self.proc, self.s = link, proc, s
        self.ev = _Evidence()
        self.rng = random.Random(s.seed)
        self.t0_wall_us = time.time_ns() // 1000

    def exited(self, t_us: int) -> bool:
        code = self.proc.poll()
        if code is not None and not self.ev.exited:
            self.ev.exited = f"exited ({controller_process.describe_exit(code, t_us / 1e6)})"
        return code is not None

    def sensors(self, t_us: int, period_us: int) -> None:
        """The frames due in (t - period, t]: attitude/IMU 250 Hz, mocap/tactile 100 Hz."""
        s = self.s
        for k in range(t_us - period_us + 1, t_us + 1):
            if k < 0:
                continue
            if k % 4000 == 0:
                self.link.queue(protocol.attitude(k, _Q, np.zeros(3)))
                self.link.queue(protocol.imu(k, _ACC, np.zeros(3)))
            if k % 10_000 == 0:
                if not s.drop[0] * 1e6 <= k < s.drop[1] * 1e6:
                    self.link.queue(protocol.mocap(k, _POS, _Q))
                self.link.queue(protocol.tactile(k, "front", 0.0))
                self.link.queue(protocol.tactile(k, "back", 0.0))
            if k % 1_000_000 == 0:
                self.link.queue(protocol.heartbeat(protocol.PLANT_COMPONENT))

    def tick(self, t_us: int) -> bool:
        """One tick; False when the session must stop (no answer, or the process is gone)."""
        s, ev, link = self.s, self.ev, self.link
        period_us = int(round(1e6 / s.control_hz))
        self.sensors(t_us, period_us)
        link.queue(protocol.position_target(t_us, _POS, np.zeros(3), 0.0, None))
        in_garbage = s.garbage[0] * 1e6 <= t_us < s.garbage[1] * 1e6
        if in_garbage and link.remote is not None:
            link.flush()
            for junk in _garbage(self.rng, link.pack(protocol.attitude(t_us, _Q, np.zeros(3)))):
                link.sock.sendto(junk, link.remote)
                ev.garbage_sent += 1
        link.queue(protocol.tick(t_us, self.t0_wall_us))
        link.flush()
        sent = time.monotonic()
        ev.ticks += 1
        in_drop = s.drop[0] * 1e6 <= t_us < s.drop[1] * 1e6
        ev.drop_ticks += in_drop
        ev.garbage_ticks += in_garbage
        tick_ms = t_us // 1000
        setpoint_seen = False
        while time.monotonic() - sent < s.deadline_s:
            if self.exited(t_us):
                return False
            for f in link.poll(0.02):
                m = f.msg
                if m is None:
                    continue
                kind = m.get_type()
                if kind == "DEBUG_FLOAT_ARRAY" and m.name == contract.INTERNALS_NAME:
                    ev.internals += 1
                    why = _internals_problem(m, t_us, setpoint_seen)
                    ev.internals_bad = ev.internals_bad or why
                elif kind == "SET_ATTITUDE_TARGET":
                    if int(m.time_boot_ms) != tick_ms:
                        ev.wrong_stamp = (
                            ev.wrong_stamp or f"answered tick {tick_ms} with time_boot_ms {m.time_boot_ms}"
                        )
                        continue
                    setpoint_seen = True
                    ev.invalid = ev.invalid or (f"tick {tick_ms}: {p}" if (p := _setpoint_problem(m)) else "")
            if setpoint_seen:
                ev.answered += 1
                ev.latencies.append(time.monotonic() - sent)
                ev.drop_answered += in_drop
                ev.garbage_answered += in_garbage
                return True
        ev.missed = f"no answer to tick {tick_ms} ms within {s.deadline_s:g} s"
        return False


def _rules(ev: _Evidence, s: Session, hb: RuleResult, term: RuleResult) -> list[RuleResult]:
    req = {n: r for n, r, _ in RULES}
    out = [hb]
    n_total = int(round(s.duration_s * s.control_hz))
    lat = sorted(ev.latencies)
    lat_txt = (
        f"latency median {statistics.median(lat) * 1e3:.2f} ms, max {lat[-1] * 1e3:.2f} ms"
        if lat
        else "no answers"
    )
    stop = ev.exited or ev.missed
    ok = ev.answered == n_total and not stop
    out.append(
        RuleResult(
            "ticks_answered",
            True,
            ok,
            f"{ev.answered}/{n_total} ticks answered; {lat_txt}" + (f"; {stop}" if stop else ""),
        )
    )
    out.append(
        RuleResult(
            "stamps",
            True,
            not ev.wrong_stamp and ev.answered > 0,
            ev.wrong_stamp
            or (f"{ev.answered} answers, each with its tick's stamp" if ev.answered else "no answers"),
        )
    )
    out.append(
        RuleResult(
            "setpoint_valid",
            True,
            not ev.invalid and ev.answered > 0,
            ev.invalid or (f"{ev.answered} setpoints finite and in range" if ev.answered else "no setpoints"),
        )
    )

    def unreached(window: tuple[float, float]) -> str:
        if ev.stopped_us is not None and ev.stopped_us < window[1] * 1e6:
            return f"; session stopped at t={ev.stopped_us / 1e6:.2f} s ({stop or 'no heartbeat'})"
        return "" if hb.passed else "; not reached (no HEARTBEAT)"

    want_drop = int(round((s.drop[1] - s.drop[0]) * s.control_hz))
    out.append(
        RuleResult(
            "dropped_channel",
            True,
            ev.drop_answered == want_drop,
            f"{ev.drop_answered}/{want_drop} ticks answered with mocap silent for {s.drop[1] - s.drop[0]:g} s"
            + unreached(s.drop),
        )
    )
    want_g = int(round((s.garbage[1] - s.garbage[0]) * s.control_hz))
    out.append(
        RuleResult(
            "garbage",
            True,
            ev.garbage_answered == want_g,
            f"{ev.garbage_answered}/{want_g} ticks answered among {ev.garbage_sent} garbage datagrams"
            + unreached(s.garbage),
        )
    )
    if ev.internals == 0:
        out.append(
            RuleResult(
                "internals",
                req["internals"],
                None,
                "not sent: estimator_error, no_stale_contact_claim and the estimate plot read NaN",
            )
        )
    else:
        out.append(
            RuleResult(
                "internals",
                True,
                not ev.internals_bad,
                ev.internals_bad
                or f"{ev.internals} CTRL frames laid out as {len(contract.INTERNAL_FIELDS)} fields",
            )
        )
    out.append(term)
    period = 1.0 / s.control_hz
    out.append(
        RuleResult(
            "realtime",
            False,
            bool(lat) and lat[-1] <= period,
            f"max latency {lat[-1] * 1e3:.2f} ms vs period {period * 1e3:g} ms" if lat else "no answers",
        )
    )
    return out


def _sigterm(proc: subprocess.Popen[bytes]) -> RuleResult:
    grace = contract.TIMING.shutdown_grace_s
    code = proc.poll()
    if code is not None:
        return RuleResult("sigterm", True, False, f"already exited (code {code}) before SIGTERM")
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    try:
        code = proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=grace)
        return RuleResult("sigterm", True, False, f"still running {grace:g} s after SIGTERM (killed)")
    dt = time.monotonic() - t0
    if code == 0:
        return RuleResult("sigterm", True, True, f"exited with code 0 {dt:.2f} s after SIGTERM")
    if code == -signal.SIGTERM:
        return RuleResult("sigterm", True, True, f"terminated by SIGTERM's default action after {dt:.2f} s")
    return RuleResult("sigterm", True, False, f"exited with code {code} {dt:.2f} s after SIGTERM")


def check(spec: str | list[str], session: Session | None = None) -> Report:
    """Run the conformance session against the controller ``spec`` (name, module:Class or command line).

    Raises InputError (exit 2) when the command does not exist.
    """
    s = session or Session()
    with tempfile.TemporaryDirectory(prefix="hil-check-") as tmp:
        link = MavlinkEndpoint(protocol.PLANT_SYSTEM, protocol.PLANT_COMPONENT, (LOOPBACK, 0))
        url = f"udp:{LOOPBACK}:{link.port}"
        cfg_path = Path(tmp) / "controller.json"
        try:
            argv = controller_process.controller_command(spec, url, cfg_path)
        except BaseException:
            link.close()
            raise
        cfg = ControllerConfig(surface=Surface(x_ned=2.0), control_period_s=1.0 / s.control_hz)
        controller_process.write_config(cfg_path, cfg)
        log_path = Path(tmp) / "controller.log"
        report = Report(argv)
        env = {**os.environ, contract.URL_ENV: url, contract.CONFIG_ENV: str(cfg_path)}
        with open(log_path, "wb") as logf:
            proc = subprocess.Popen(argv, stdout=logf, stderr=subprocess.STDOUT, env=env)
        try:
            h = _Harness(link, proc, s)
            hb = _wait_heartbeat(h)
            if hb.passed:
                period_us = int(round(1e6 / s.control_hz))
                start = time.monotonic()
                for k in range(int(round(s.duration_s * s.control_hz))):
                    # real-time pacing: a controller that answers fast still sees wall time pass
                    delay = start + k * period_us / 1e6 - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    if not h.tick(k * period_us):
                        h.ev.stopped_us = k * period_us
                        break
            term = (
                _sigterm(proc)
                if hb.passed or proc.poll() is None
                else RuleResult("sigterm", True, False, "not reached (" + hb.evidence + ")")
            )
            report.rules = _rules(h.ev, s, hb, term)
        finally:
            controller_process.stop(proc)
            link.close()
            report.log_tail = "\n".join(log_path.read_text(errors="replace").splitlines()[-8:])
    return report


def _wait_heartbeat(h: _Harness) -> RuleResult:
    t0 = time.monotonic()
    limit = t0 + h.s.startup_timeout_s
    while time.monotonic() < limit:
        if h.exited(0):
            return RuleResult("heartbeat", True, False, f"{h.ev.exited} before its first HEARTBEAT")
        for f in h.link.poll(0.05):
            if f.msg is not None and f.msg.get_type() == "HEARTBEAT":
                return RuleResult(
                    "heartbeat", True, True, f"HEARTBEAT {time.monotonic() - t0:.2f} s after start"
                )
    bad = h.link.stats.rx_bad
    return RuleResult(
        "heartbeat",
        True,
        False,
        f"no HEARTBEAT within {h.s.startup_timeout_s:g} s" + (f" ({bad} bad frames received)" if bad else ""),
    )
