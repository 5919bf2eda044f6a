"""One HIL run: plant, sensors, link and controller process in a lockstep (or real-time) loop, recorded.

The runner owns sim time. Each physics step it applies the setpoint whose compute delay has elapsed,
publishes the sensor frames that are due, and at each control tick sends the reference and a tick
marker and waits for the controller's answer. Everything that crosses the wire is recorded with the sim
time at which it crossed.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import signal
import subprocess
import time
from base64 import b64encode
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp

from faults.engine import FaultEngine
from hil import controller_process
from hil.can_bridge import CanBridge
from hil.checks import CheckResult, Trace, Verdict, evaluate, verdict
from hil.clock import Clock
from hil.excitation import ExcitationHook
from hil.gcs import POLL_PERIOD_US as GCS_POLL_PERIOD_US
from hil.gcs import GroundStation
from hil.links import protocol
from hil.links.frames import world_to_ned
from hil.links.link import LinkUrl, load_key, parse_url, signing_timestamp
from hil.links.model import VehicleModel
from hil.links.peer import udp_drops, udp_port_owned_by
from hil.links.serial import SerialLink, budget_per_tick, open_pty, open_serial
from hil.links.udp import MavlinkEndpoint, Received, is_loopback
from hil.mission import Mission
from hil.plant import (
    CONTACT_OFFSET_M,
    WARNING_CHECK_US,
    AttitudeLoop,
    Obstacle,
    PipeWall,
    Plant,
    Truth,
    VehicleParams,
    Wall,
    World,
    model_xml,
)
from hil.px4 import PROFILE_NAME, Px4Autopilot, check_profile
from hil.record import topics
from hil.record.writer import Recorder
from hil.scenario import Scenario, ScenarioError
from hil.scene import record_scene
from hil.sensors import SensorFrame, SensorNoise, SensorRates, SensorSuite, period_us
from hil.startup import Interrupt, log_tail, process_age_s, sigint_seen

FLUSH_PERIOD_US = 10_000  # lockstep: send the queued sensor frames every 10 ms of sim time (and at ticks)
EXTERNAL = "external"  # --controller external: no process is started, the unit is on the link
#: datagrams the plant reads per control tick at most: genuine traffic is a handful, so a flood spends it
#: and the tick's answer deadline (wall time) then ends the run as "link flooded"
RX_BUDGET_PER_TICK = 4096
#: refused or unread datagrams within one tick's wait that make a missed answer "link flooded"
FLOOD_DATAGRAMS = 1000


class RunInterrupted(BaseException):
    """SIGINT/SIGTERM arrived during a run; the recording is finished before leaving. A BaseException, as
    KeyboardInterrupt is: the ``except Exception`` guards of the link's parser and the recorder's
    encoder must not swallow it."""


@dataclass
class RunResult:
    """What a run produced: the verdict, the recording, and how fast it went."""

    scenario: str
    seed: int
    verdict: Verdict
    recording: Path
    sim_time_s: float
    wall_time_s: float
    controller_pid: int
    link_stats: dict[str, int] = field(default_factory=dict)

    loop_wall_s: float = 0.0
    #: wall s from the controller's spawn to its first HEARTBEAT; from the harness process's start
    #: (imports included) to the first control tick. NaN when the run never got there.
    startup_heartbeat_s: float = math.nan
    startup_first_tick_s: float = math.nan

    @property
    def realtime_factor(self) -> float:
        """Sim time over the wall time of the simulated loop (start-up and shut-down excluded)."""
        return self.sim_time_s / self.loop_wall_s if self.loop_wall_s > 0 else 0.0  # 0: the loop never ran


@dataclass(frozen=True)
class StartInfo:
    """Handed to ``on_start`` once the controller is connected: ports and process ids."""

    plant_port: int
    controller_addr: tuple[str, int] | None
    controller_pid: int
    recording: Path
    gcs_port: int | None = None  # the ground-station endpoint (hil.gcs), None when off
    can: dict[str, Any] | None = None  # the CAN bus (interface, channel, port, route), None when unrouted


def _link_options(
    url: str, key_file: str | Path | None, peer: str | None, external: bool
) -> tuple[LinkUrl, bytes | None, tuple[str, int] | None]:
    """The plant's link URL, signing key and fixed peer; ScenarioError (one line) for what cannot be run.

    A link that leaves the host needs a key: without one, anyone on that network could send setpoints.
    An external unit on UDP needs a key or a fixed ``--peer``: otherwise the first stranger to send a
    HEARTBEAT would become the unit under test.
    """
    try:
        u = parse_url(url)
        key = None if key_file is None else load_key(key_file)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    if u.scheme == "udp" and not is_loopback(u.host) and key is None:
        raise ScenarioError(
            f"link {u}: {u.host} is not a loopback address; a link that leaves the host needs --signing-key"
        )
    fixed = None
    if peer is not None:
        host, _, port = peer.rpartition(":")
        if not host or not port.isdigit() or int(port) > 65535:
            raise ScenarioError(f"--peer {peer!r}: expected HOST:PORT")
        fixed = (host.strip("[]"), int(port))
    if external and u.scheme == "udp" and key is None and fixed is None:
        raise ScenarioError(
            f"--controller external on {u}: give --signing-key or --peer HOST:PORT "
            "(otherwise any process that sends a HEARTBEAT first becomes the unit under test)"
        )
    return u, key, fixed


def _vehicle(sc: Scenario) -> VehicleParams:
    v = sc.vehicle
    base = VehicleParams()
    kw: dict[str, Any] = {k: val for k, val in v.model_dump().items() if val is not None}
    if "drag_per_s" in kw:
        kw["drag_per_s"] = tuple(kw["drag_per_s"])
    return VehicleParams(**{**base.__dict__, **kw, "attitude": AttitudeLoop()})


def _world(sc: Scenario) -> World:
    w = sc.world
    return World(
        wall=None if w.wall is None else Wall(w.wall.x_m, w.wall.width_m, w.wall.height_m, w.wall.friction),
        pipe_wall=None if w.pipe_wall is None else PipeWall(**w.pipe_wall.model_dump()),
        obstacles=tuple(Obstacle(o.center, o.half_size) for o in w.obstacles),
    )


def _versions() -> str:
    out = {}
    for pkg in ("aerial-hil", "mujoco", "pymavlink", "mcap", "numpy"):
        try:
            out[pkg] = importlib_metadata.version(pkg)
        except importlib_metadata.PackageNotFoundError:
            out[pkg] = "?"
    return json.dumps(out)


class Runner:
    """Runs one scenario; use :func:`run` unless you need the pieces (tests, fault injection)."""

    def __init__(
        self,
        scenario: Scenario,
        out_dir: Path,
        *,
        seed: int | None = None,
        clock_mode: str | None = None,
        controller: str | list[str] | None = None,
        scenario_path: Path | None = None,
        on_progress: Callable[[float, float], None] | None = None,
        on_start: Callable[[StartInfo], None] | None = None,
        gcs_port: int | None = None,
        gcs_wait_s: float | None = None,
        link: str | None = None,
        signing_key: str | Path | None = None,
        peer: str | None = None,
        profile: str | None = None,
        spawn: Callable[..., Any] | None = None,
        prestart: controller_process.Prestart | None = None,
    ) -> None:
        self.sc = scenario
        # A controller already started for this run (hil run starts it before building the harness).
        self.prestart = prestart
        # Starts the controller: subprocess.Popen's signature and a Popen-like result (hil.workers hands
        # in its warm controller zygote here).
        self.spawn: Callable[..., Any] = spawn or subprocess.Popen
        self.seed = scenario.seed if seed is None else seed
        self.mode = clock_mode or scenario.clock.mode
        self.lockstep = self.mode == "lockstep"
        self.controller_spec = controller if controller is not None else scenario.controller
        self.external = self.controller_spec == EXTERNAL
        self.link_url, self.key, self.peer_addr = _link_options(
            link or scenario.links.mavlink, signing_key, peer, self.external
        )
        self.scenario_path = scenario_path
        self.out_dir = Path(out_dir)
        self.on_progress = on_progress
        self.on_start = on_start
        r = scenario.rates
        self.dt_us = period_us(r.physics_hz)
        self.ctrl_period_us = period_us(r.control_hz)
        self.truth_period_us = period_us(r.truth_hz)
        for name, hz in r.model_dump().items():
            if period_us(hz) % self.dt_us != 0:
                raise ScenarioError(f"rates.{name}: {hz} Hz is not a whole multiple of the physics step")
        self.world = _world(scenario)
        self.plant = Plant(self.world, _vehicle(scenario), self.dt_us)
        self.rng = np.random.default_rng(self.seed)
        n = scenario.noise
        self.sensors = SensorSuite(
            self.rng,
            SensorNoise(**n.model_dump()),
            SensorRates(r.attitude_hz, r.imu_hz, r.mocap_hz, r.tactile_hz),
        )
        self.mission = Mission(scenario)
        self.trace = Trace()
        self.trace.path = self.mission.path_world()
        self.trace.path_t0 = self.mission.path_t0 if self.trace.path is not None else None
        self.trace.obstacles = [(np.array(o.center), np.array(o.half_size)) for o in scenario.world.obstacles]
        self.log_lines: list[str] = []
        self._decoded: set[str] = set()
        self._raw_topics: dict[str, str] = {}  # MAVLink message name -> its decoded topic
        self._pending: list[tuple[int, protocol.AttitudeSetpoint]] = []
        self._answered_ms = -1
        self._wrong_stamp: tuple[int, str] | None = (
            None  # (tick, an answer stamped otherwise): named in the verdict
        )
        self._answer_wall = 0.0
        self.loop_wall_s = 0.0
        self.startup_heartbeat_s = math.nan
        self.startup_first_tick_s = math.nan
        self._spawned = 0.0  # monotonic time the harness spawned the controller (0: not by this run)
        self._last_contact: bool | None = None
        self.proc: subprocess.Popen[bytes] | None = None
        self._runtime = False  # the controller is the shipped runtime (its exit codes are the contract's)
        self.link: MavlinkEndpoint | SerialLink | None = None
        self.rec: Recorder | None = None
        self._signalled = ""  # the signal (SIGINT, SIGTERM) that interrupted the run, once one has
        # Hooks for the fault layer: each may return a changed frame or None (suppressed).
        self.frame_filters: list[Callable[[SensorFrame], SensorFrame | None]] = []
        self.byte_filters: list[Callable[[str, bytes], bytes | None]] = []
        self.step_hooks: list[Callable[[Runner], None]] = []
        if scenario.excitation is not None:
            self.step_hooks.append(ExcitationHook(scenario.excitation))
        self.controller_model = self._controller_model()
        self.key_file = None if signing_key is None else Path(signing_key)
        # More hooks for faults and the ground station: while lockstep waits for the controller, on each
        # frame received from it, and once the run is over (before the checks).
        self.wait_hooks: list[Callable[[Runner], None]] = []
        self.rx_hooks: list[Callable[[Runner, Received], None]] = []
        self.end_hooks: list[Callable[[Runner], None]] = []
        g = scenario.gcs
        port = g.port if gcs_port is None else gcs_port
        wait = g.wait_s if gcs_wait_s is None else gcs_wait_s
        self.gcs = None if port is None else GroundStation(self, port, wait, g.max_rtf, self.key)
        if self.gcs is not None:
            self.step_hooks.append(self.gcs.step)
            self.wait_hooks.append(self.gcs.serve)
            self.end_hooks.append(self.gcs.end)
        self.faults = FaultEngine(self, list(scenario.faults))
        self.frame_filters.append(self.faults.frame)
        self.byte_filters.append(self.faults.link_bytes)
        self.step_hooks.append(self.faults.step)
        self.wait_hooks.append(self.faults.wait)
        self.rx_hooks.append(self.faults.rx)
        self.end_hooks.append(self.faults.end)
        if self.gcs is not None:
            self.gcs.on_inject = self.faults.inject
        # routed channels over CAN, /bus/can/*, the CAN faults between the node and its bus (hil.can_bridge)
        self.can = CanBridge(self, scenario.links, self.faults.can)
        self.step_hooks.append(self.can.step)
        self.rx_hooks.append(self.can.rx)
        self.end_hooks.append(lambda _r: self.can.close())
        self.tick_budget: int | None = None
        if self.link_url.scheme in ("serial", "pty"):
            need = self.tick_bytes()
            self.tick_budget = budget_per_tick(self.link_url.baud, self.ctrl_period_us)
            if need > self.tick_budget:
                raise ScenarioError(
                    f"link {self.link_url}: one control tick ({self.ctrl_period_us / 1000:g} ms) needs up to "
                    f"{need} bytes, the baud rate carries {self.tick_budget} (8N1); raise the baud rate or "
                    "route channels over CAN (links.route)"
                )
        self._tick_sent_wall: dict[int, float] = {}
        self._latency_s: float | None = None
        self._unwanted_at_tick = 0
        self.px4 = self._px4_profile(profile or scenario.links.profile)

    def _px4_profile(self, profile: str) -> Px4Autopilot | None:
        """The emulated PX4 of the px4-offboard profile (hil.px4), None for native; ScenarioError if unusable."""
        why = check_profile(profile, self.mode)
        if why is not None:
            raise ScenarioError(why)
        if profile != PROFILE_NAME:
            return None
        spec = self.controller_spec
        if isinstance(spec, str) and (
            spec in controller_process.registered_names() or controller_process.is_law_spec(spec)
        ):
            raise ScenarioError(
                f"controller: {self.controller_spec} speaks the native protocol, not PX4's; links.profile "
                f"{PROFILE_NAME} needs an offboard application (a command line using {{mavlink_url}})"
            )
        start = world_to_ned(np.array(self.sc.start.pos))
        v = self.plant.vehicle
        return Px4Autopilot(
            start,
            -math.radians(self.sc.start.yaw_deg),
            1.0 / self.sc.rates.mocap_hz,
            self.sc.noise.mocap_pos_m,
            v.mass_kg * 9.81 / protocol.THRUST_FULL_SCALE_N,
        )

    def tick_bytes(self) -> int:
        """Bytes the plant may write in one control tick on its MAVLink link: each frame at its full length
        (no trailing zeros stripped), every MAVLink-routed channel at its rate, the reference, the tick
        marker and a HEARTBEAT."""
        sig = 13 if self.key is not None else 0
        r = self.sc.rates
        per = self.ctrl_period_us

        def size(cls: Any) -> int:
            return 12 + int(cls.unpacker.size) + sig

        def count(hz: float) -> int:
            return -(-per // period_us(hz))

        m = protocol.mavlink2
        on_can = set(self.sc.links.can_channels())
        n = size(m.MAVLink_set_position_target_local_ned_message) + size(m.MAVLink_system_time_message)
        n += size(m.MAVLink_heartbeat_message)
        for ch, hz, cls, k in (
            ("attitude", r.attitude_hz, m.MAVLink_attitude_quaternion_message, 1),
            ("imu", r.imu_hz, m.MAVLink_highres_imu_message, 1),
            ("mocap", r.mocap_hz, m.MAVLink_att_pos_mocap_message, 1),
            ("tactile", r.tactile_hz, m.MAVLink_named_value_float_message, 2),
        ):
            if ch not in on_can:
                n += count(hz) * k * size(cls)
        return n

    def _controller_model(self) -> Path | None:
        """The scenario's ``controller_model`` file, relative to the scenario file; ScenarioError if missing."""
        name = self.sc.controller_model
        if name is None:
            return None
        p = Path(name)
        if not p.is_absolute() and self.scenario_path is not None:
            p = Path(self.scenario_path).parent / p
        if not p.is_file():
            raise ScenarioError(f"controller_model: file {str(p)!r} not found (expected a VehicleModel YAML)")
        # Read here as well as in the controller: a bad file is the user's input (exit 2, one line naming
        # the key), not a controller that died at start-up (exit 1, with the reason only in its log).
        try:
            VehicleModel.from_yaml(p)
        except ValueError as exc:
            raise ScenarioError(f"controller_model: {exc}") from None
        return p.resolve()

    # -- recording helpers -------------------------------------------------------------------------
    def _register(self, rec: Recorder) -> None:
        for topic, (name, schema) in topics.JSON_TOPICS.items():
            rec.register_json(topic, name, schema)
        rec.register_proto(topics.TRUTH_POSE, PoseInFrame)
        rec.register_proto(topics.TF, FrameTransforms)
        rec.register_proto(topics.LOG, Log)

    def log(self, level: str, text: str) -> None:
        """A line on /log at the current sim time (foxglove.Log)."""
        assert self.rec is not None
        msg = Log()
        t = self.plant.t_us
        msg.timestamp.FromNanoseconds(t * 1000)
        msg.level = {"debug": Log.DEBUG, "info": Log.INFO, "warning": Log.WARNING, "error": Log.ERROR}[level]
        msg.message = text
        msg.name = "hil.runner"
        self.rec.write_proto(topics.LOG, t, msg)
        self.log_lines.append(f"[{t / 1e6:9.3f}] {level}: {text}")

    def record(
        self, topic: str, t_us: int, payload: dict[str, Any], schema: tuple[str, dict[str, Any]] | None = None
    ) -> None:
        """A JSON message on ``topic`` at sim ``t_us``; ``schema`` (name, JSON schema) registers the topic the
        first time (topics of the fixed set are registered at start). Before the run (no recording) a no-op."""
        if self.rec is None:
            return
        if schema is not None and topic not in self._decoded:
            self._decoded.add(topic)
            self.rec.register_json(topic, *schema)
        self.rec.write_json(topic, t_us, payload)

    def fault_state(self, t_us: int, payload: dict[str, Any]) -> None:
        """A fault's start, end or summary on /fault/state."""
        assert self.rec is not None
        self.rec.write_json(topics.FAULT_STATE, t_us, payload)

    def record_raw(self, direction: str, data: bytes, msg: Any, error: str = "") -> None:
        """A frame as it crossed a MAVLink link (``msg`` None: bad, ``error`` says why), and decoded."""
        rec = self.rec
        assert rec is not None
        t = self.plant.t_us
        name = msg.get_type() if msg is not None else ""
        rec.write_json(
            topics.MAVLINK_RAW,
            t,
            {
                "direction": direction,
                "ok": msg is not None,
                "msg": name,
                "error": error,
                "len": len(data),
                "data": b64encode(data).decode("ascii"),  # what the recorder's json_default writes for bytes
            },
        )
        if msg is not None:
            topic = self._raw_topics.get(name)
            if topic is None:
                topic = self._raw_topics[name] = topics.mavlink_topic(name)
                if name not in self._decoded:
                    self._decoded.add(name)
                    rec.register_json(topic, *topics.mavlink_schema(name))
            # msg.to_dict() without its per-field format_attr calls: same keys, order and values
            md = msg.__dict__
            d = {a: md[a] for a in msg._fieldnames}
            for k in _text_fields(type(msg), msg._fieldnames):
                v = d[k]
                if type(v) is bytes:
                    d[k] = v.decode(errors="backslashreplace").rstrip("\x00")
            d["direction"] = direction
            rec.write_json(topic, t, d)

    def send(self, msg: Any) -> None:
        """Send a MAVLink message to the controller (through the byte-level faults) and record it."""
        assert self.link is not None
        data = self.link.pack(msg)
        out: bytes | None = data
        for f in self.byte_filters:
            if out is None:
                break
            out = f("plant->ctrl", out)
        if out is None:
            return
        self.link.send_bytes(out)
        self.record_raw(
            "plant->ctrl", out, msg if out == data else None, "" if out == data else "altered by fault"
        )

    # -- the loop ----------------------------------------------------------------------------------
    def _publish(self, frame: SensorFrame) -> None:
        for f in self.frame_filters:
            got = f(frame)
            if got is None:
                return
            frame = got
        if self.can.publish(frame):
            return
        if self.px4 is not None:
            self.px4.sensor(frame.channel, frame.t_us, frame.data)
            return
        t = frame.t_us
        d = frame.data
        if frame.channel == "attitude":
            self.send(protocol.attitude(t, d["q"], d["rates"]))
        elif frame.channel == "imu":
            self.send(protocol.imu(t, d["acc"], d["gyro"]))
        elif frame.channel == "mocap":
            self.send(protocol.mocap(t, d["pos"], d["q"]))
        elif frame.channel == "tactile":
            self.send(protocol.tactile(t, "front", float(d["front"][0])))
            self.send(protocol.tactile(t, "back", float(d["back"][0])))

    def _handle(self, frames: list[Received], tick_ms: int) -> bool:
        """Record what arrived; queue the setpoint answering ``tick_ms``. True when it came."""
        answered = False
        if self.link is not None and self.link.refused_new:
            self._log_refused()
        for f in frames:
            self.record_raw("ctrl->plant", f.data, f.msg, f.error)
            for rx in self.rx_hooks:
                rx(self, f)
            if f.msg is None:
                self.log("warning", f"bad frame from controller ({f.error}, {len(f.data)} bytes)")
                continue
            if self.px4 is not None:
                for answer in self.px4.receive(f.msg):
                    self.send(answer)
                continue
            kind = f.msg.get_type()
            if kind == "SET_ATTITUDE_TARGET":
                sp = protocol.decode_attitude_target(f.msg)
                if sp is None:
                    self.log("warning", "setpoint with a non-finite field rejected")
                    continue
                if self.lockstep and sp.t_ms != tick_ms:
                    if sp.t_ms > self._answered_ms and (self._wrong_stamp or (-1,))[0] != tick_ms:
                        self._wrong_stamp = (tick_ms, f"answered tick {tick_ms} with time_boot_ms {sp.t_ms}")
                        self.log("warning", f"setpoint ignored: {self._wrong_stamp[1]}")
                    continue  # not this tick's answer (a duplicate of an answered one is not named)
                apply_us = self.plant.t_us + self.sc.clock.compute_delay_us
                self._pending.append((apply_us, sp))
                assert self.rec is not None
                self.rec.write_json(
                    topics.SETPOINT,
                    self.plant.t_us,
                    {
                        "tick_ms": sp.t_ms,
                        "apply_us": apply_us,
                        "roll": sp.roll,
                        "pitch": sp.pitch,
                        "yaw": sp.yaw,
                        "thrust_n": sp.thrust_n,
                    },
                )
                sent = self._tick_sent_wall.pop(sp.t_ms, None)
                if sent is not None:
                    self._latency_s = time.monotonic() - sent
                    self.trace.answer_latency_s.append(self._latency_s)
                answered = answered or sp.t_ms == tick_ms
                self._answered_ms = max(self._answered_ms, sp.t_ms)
                self._answer_wall = time.monotonic()
            elif kind == "DEBUG_FLOAT_ARRAY" and f.msg.name == "CTRL":
                assert self.rec is not None
                self.rec.write_json(topics.INTERNAL, self.plant.t_us, protocol.decode_internals(f.msg))
        return answered

    def _controller_alive(self) -> str | None:
        if self.proc is None:
            return None  # an external unit: nothing to watch but the link
        code = self.proc.poll()
        if code is None:
            return None
        return controller_process.describe_exit(code, self.plant.t_us / 1e6, self._runtime)

    def _record_truth(self, tr: Truth) -> None:
        assert self.rec is not None
        p = self.plant
        t = tr.t_us
        ref = self.mission.reference(t / 1e6)
        self.trace.t.append(t / 1e6)
        self.trace.pos.append(tr.pos)
        self.trace.vel.append(tr.vel)
        self.trace.rpy.append(tr.rpy_ned)
        self.trace.touch.append(tr.touch_n)
        self.trace.x_surface.append(math.nan if tr.x_surface is None else tr.x_surface)
        self.trace.ref_pos.append(ref.pos)
        self.trace.bounds.append(p.vehicle_points())
        if tr.touch_n[0] > 0.0:
            pen = p.pen_tip()
            self.trace.ink.append(pen)
            self.trace.ink_t.append(t / 1e6)
            self.rec.write_json(topics.INK, t, {"pos": pen, "force_n": tr.touch_n[0]})
        self.trace.ref_force.append(math.nan if ref.force_n is None else ref.force_n)
        # Built through constructor keywords (one call per message, same fields, same bytes).
        ns = t * 1000
        px, py, pz = tr.pos.tolist()
        qw, qx, qy, qz = tr.quat.tolist()
        stamp = Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)
        position = Vector3(x=px, y=py, z=pz)
        orientation = Quaternion(w=qw, x=qx, y=qy, z=qz)
        pose = PoseInFrame(
            timestamp=stamp, frame_id="world", pose=Pose(position=position, orientation=orientation)
        )
        self.rec.write_proto(topics.TRUTH_POSE, t, pose)
        tf = FrameTransforms(
            transforms=[
                FrameTransform(
                    timestamp=stamp,
                    parent_frame_id="world",
                    child_frame_id="base_link",
                    translation=position,
                    rotation=orientation,
                )
            ]
        )
        self.rec.write_proto(topics.TF, t, tf)
        self.rec.write_json(
            topics.TRUTH_STATE,
            t,
            {
                "pos": tr.pos,
                "vel": tr.vel,
                "quat_wxyz": tr.quat,
                "rpy_ned": tr.rpy_ned,
                "angvel_flu": tr.angvel_body,
                "touch_n": tr.touch_n,
                "x_surface": tr.x_surface,
                "contact": tr.contact,
            },
        )
        w = p.contact_wrench()
        self.rec.write_json(topics.CONTACT_WRENCH, t, {"force": w[:3], "torque": w[3:]})
        rr, pr, yr, th = p.command
        self.rec.write_json(
            topics.ACTUATOR,
            t,
            {
                "rotor_thrust_n": tr.rotor_thrust_n,
                "roll_ref": rr,
                "pitch_ref": pr,
                "yaw_ref": yr,
                "thrust_ref_n": th,
            },
        )
        if tr.contact != self._last_contact:
            self._last_contact = tr.contact
            self.rec.write_json(
                topics.MODE, t, {"mode": "PI" if tr.contact else "FF", "x_surface": tr.x_surface}
            )

    def _send_tick(self, t_us: int, t0_wall_us: int) -> None:
        ref = self.mission.reference(t_us / 1e6)
        assert self.rec is not None
        self.rec.write_json(
            topics.REFERENCE, t_us, {"pos": ref.pos, "vel": ref.vel, "yaw": ref.yaw, "force_n": ref.force_n}
        )
        self.send(
            protocol.position_target(
                t_us, world_to_ned(ref.pos), world_to_ned(ref.vel), -ref.yaw, ref.force_n
            )
        )
        self.send(protocol.tick(t_us, t0_wall_us))
        if len(self._tick_sent_wall) > 64:
            self._tick_sent_wall.clear()  # ticks never answered (real time)
        self._tick_sent_wall[t_us // 1000] = time.monotonic()

    def _connect(self, clock: Clock, log_path: Path) -> str | None:
        """Wait for the controller's first HEARTBEAT; an error string when it never comes (how long the
        controller had, and the last lines it printed)."""
        assert self.link is not None
        spawned = self.prestart.spawned if self.prestart is not None else self._spawned or time.monotonic()
        limit = spawned + self.sc.clock.startup_timeout_s
        while time.monotonic() < limit:
            if self._signalled:  # its exception swallowed by a library (the link's parser guards)
                raise RunInterrupted(self._signalled)
            err = self._controller_alive()
            if err:
                tail = log_tail(log_path)
                return f"{err}; its log: {tail}" if tail else err
            for hook in self.wait_hooks:  # the ground station answers from the moment it is bound
                hook(self)
            frames = self.link.poll(0.05)
            self._log_refused()
            for f in frames:
                if f.msg is not None and f.msg.get_type() == "HEARTBEAT":
                    self.record_raw("ctrl->plant", f.data, f.msg)
                    self.startup_heartbeat_s = time.monotonic() - spawned
                    if self.external:
                        self.log("info", f"unit under test: HEARTBEAT from {self.link.peer()}")
                    return None
        if self.external:
            return (
                f"unit unresponsive: no HEARTBEAT on {self.link.describe()} within "
                f"{self.sc.clock.startup_timeout_s:g} s of start"
            )
        tail = log_tail(log_path)
        return (
            f"controller unresponsive: no HEARTBEAT within {self.sc.clock.startup_timeout_s:g} s of start "
            f"(clock.startup_timeout_s; it had run {time.monotonic() - spawned:.1f} s); "
            + (f"its log: {tail}" if tail else "it printed nothing")
        )

    def run(self) -> RunResult:
        """Run the scenario to its end, a run error, or a signal; always finishes the recording."""
        pre = self.prestart
        self.out_dir.mkdir(parents=True, exist_ok=True)
        path = (
            pre.recording
            if pre is not None
            else controller_process.recording_path(self.out_dir, self.sc.name, self.seed)
        )
        t0_wall_ns = time.time_ns()
        cfg_path = path.with_suffix(".controller.json")
        old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

        def _interrupt(signum: int, _frame: Any) -> None:
            self._signalled = signal.Signals(signum).name  # kept: a library may swallow the exception
            raise RunInterrupted(self._signalled)

        try:  # the set-up: a Ctrl-C (or an error) here undoes it all, nothing of the run stays
            if sigint_seen(old[signal.SIGINT]):  # one a library swallowed (startup.SigintLatch)
                raise Interrupt
            can_bus = self.can.open()  # bus parameters when a channel is routed over CAN
            if pre is not None:  # its pid first: the link accepts only the controller's socket
                self.proc = pre.proc
            self.link, url = self._open_link()
            # resolved before the config is written: an unknown controller leaves no stray file (exit 2)
            if pre is not None:
                argv = pre.argv
            else:
                argv = (
                    []
                    if self.external
                    else controller_process.controller_command(
                        self.controller_spec, url, cfg_path, self.controller_model
                    )
                )
            self._runtime = controller_process.is_runtime(argv)
            if self.key_file is not None and self._runtime:
                argv += ["--signing-key", str(self.key_file)]
            if pre is None:
                cfg = controller_process.config_for(
                    self.sc,
                    control_period_s=self.ctrl_period_us / 1e6,
                    lockstep=self.mode == "lockstep",
                    can=can_bus,
                    contact_offset_m=CONTACT_OFFSET_M,
                )
                controller_process.write_config(cfg_path, cfg)
            log_path = path.with_suffix(".controller.log")
            env = {**os.environ, "HIL_MAVLINK_URL": url, "HIL_CONFIG": str(cfg_path)}
            if pre is None:
                # the controller first: its start-up overlaps the recorder's writer process's, which the
                # recorder waits for (a prestarted controller writes its log already: not truncated again)
                with open(log_path, "wb") as logf:
                    if not self.external:
                        self._spawned = time.monotonic()
                        self.proc = self.spawn(argv, stdout=logf, stderr=subprocess.STDOUT, env=env)
            self.rec = rec = Recorder(path, t0_wall_ns)
            self._register(rec)
            clock = Clock(self.mode, self.dt_us, self.sc.clock.deadline_s)  # type: ignore[arg-type]
            run_error: str | None = None
            wall0 = time.monotonic()
            if pre is not None:
                pre.adopt()  # from here on this run stops the controller and keeps its files
            for s in old:  # last: the run has begun
                signal.signal(s, _interrupt)
        except BaseException as exc:
            for s, h in old.items():
                signal.signal(s, h)
            self._abandon(cfg_path)
            if isinstance(exc, RunInterrupted) and self._signalled:  # between the handlers: set-up
                raise Interrupt from None
            raise
        try:
            if sigint_seen(old[signal.SIGINT]):  # swallowed since the check above: the run has begun
                raise RunInterrupted(signal.SIGINT.name)
            pid = self.proc.pid if self.proc is not None else -1
            rec.add_metadata(
                "run",
                {
                    "scenario": self.sc.name,
                    "scenario_file": str(self.scenario_path or ""),
                    "seed": str(self.seed),
                    "clock": self.mode,
                    "controller_command": shlex.join(argv) if argv else EXTERNAL,
                    "controller_pid": str(pid),
                    "harness_pid": str(os.getpid()),
                    "plant_port": str(getattr(self.link, "port", "")),
                    "link": self.link.describe(),
                    "signing": "on" if self.key is not None else "off",
                    "can": json.dumps(can_bus),  # null when no channel is routed over CAN
                    "t0_wall_ns": str(t0_wall_ns),
                    "versions": _versions(),
                    "frames": "world: z up, x towards the surface; wire: NED/FRD; sim time in us",
                    "profile": "native" if self.px4 is None else PROFILE_NAME,
                },
            )
            if self.scenario_path is not None:
                rec.add_attachment("scenario.yaml", "application/yaml", Path(self.scenario_path).read_bytes())
            rec.add_attachment("model.xml", "application/xml", model_xml(self.world).encode())
            record_scene(rec, self.sc, self.mission)  # /scene/*, Foxglove layout (hil.scene)
            self.plant.reset(np.array(self.sc.start.pos), math.radians(self.sc.start.yaw_deg))
            if self.external:
                self.log("info", f"external unit under test on {self.link.describe()}")
            else:
                self.log("info", f"controller: {shlex.join(argv)} (pid {pid}) on {self.link.describe()}")
            run_error = self._connect(clock, log_path)
            if run_error is None:
                if self.on_start is not None:
                    self.on_start(
                        StartInfo(
                            int(getattr(self.link, "port", 0)),
                            self.link.remote if isinstance(self.link, MavlinkEndpoint) else None,
                            pid,
                            path,
                            self.gcs.port if self.gcs else None,
                            can_bus,
                        )
                    )
                run_error = self._loop(clock, t0_wall_ns // 1000)
        except RunInterrupted as exc:
            run_error = self._interrupted(str(exc))
        except Exception:
            if not self._signalled:
                raise
            # the signal's exception turned into another by a library (pybind11: a TypeError)
            run_error = self._interrupted(self._signalled)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            self._count_drops()  # before the controller stops: its socket's counter goes with it
            self._stop_controller()
            for hook in self.end_hooks:
                hook(self)
            self._record_histograms()
        if self._signalled and not (run_error or "").startswith("interrupted"):
            # a library swallowed the exception and the run went on (its controller had the same Ctrl-C)
            run_error = self._interrupted(self._signalled)
        # px4-offboard: a miss is the app's setpoint stream falling below PX4's 2 Hz while in offboard.
        self.trace.deadline_misses = clock.stats.misses + (self.px4.stream_gaps if self.px4 else 0)
        st = self.link.stats
        self.trace.link_drops = st.rx_dropped + st.peer_rx_dropped
        results = evaluate(list(self.sc.checks), self.trace, self.mission.final_position())
        v = verdict(results, run_error)
        if self.external:
            v = Verdict(
                v.passed,
                f"{v.reason} (unit under test: {self.link.peer()} on {self.link.describe()})",
                v.checks,
            )
        final = self._finish(rec, v)
        self.link.close()
        return RunResult(
            self.sc.name,
            self.seed,
            v,
            final,
            self.plant.t_us / 1e6,
            time.monotonic() - wall0,
            self.proc.pid if self.proc else -1,
            self.link.stats.as_dict(),
            self.loop_wall_s,
            self.startup_heartbeat_s,
            self.startup_first_tick_s,
        )

    def _interrupted(self, signal_name: str) -> str:
        """The run error of a run a signal (SIGINT, SIGTERM, SIGXCPU) ended, at the sim time it came."""
        return f"interrupted by {signal_name} at t={self.plant.t_us / 1e6:.3f} s"

    def _abandon(self, cfg_path: Path) -> None:
        """Undo a set-up cut short (a Ctrl-C or an error before the run began): the controller stopped,
        no recording, no config or controller log, the link closed; a prestarted controller goes back to
        its :meth:`~Prestart.release`, which does the same for it."""
        self.can.close(log=self.rec is not None)
        if self.rec is not None:
            self.rec.discard()
            self.rec = None
        if self.link is not None:
            self.link.close()
        if self.prestart is not None:
            self.prestart.adopted = False
        else:
            self._stop_controller()
            for f in (cfg_path, cfg_path.with_suffix(".log")):  # NAME.controller.json, NAME.controller.log
                f.unlink(missing_ok=True)

    def _open_link(self) -> tuple[MavlinkEndpoint | SerialLink, str]:
        """The plant's end of the link, and the URL the controller gets for the other end."""
        u = self.link_url
        sysid, comp = protocol.PLANT_SYSTEM, protocol.PLANT_COMPONENT
        link: MavlinkEndpoint | SerialLink
        if u.scheme == "udp":
            try:
                link = MavlinkEndpoint(
                    sysid,
                    comp,
                    (u.host, u.port),
                    remote=self.peer_addr,
                    accept=self._accept,
                    pin=True,
                    sock=None if self.prestart is None else self.prestart.sock,
                )
            except OSError as exc:
                raise ScenarioError(f"link {u}: cannot bind ({exc.strerror or exc})") from None
            host, port = link.sock.getsockname()[:2]
            url = f"udp:{host}:{port}"
        elif u.scheme == "pty":
            link, device = open_pty(u.baud, sysid, comp)
            url = f"serial:{device}:{u.baud}"
        else:
            try:
                link = open_serial(u.device, u.baud, sysid, comp)
            except OSError as exc:
                raise ScenarioError(f"link {u}: cannot open ({exc})") from None
            url = str(u)
        if self.key is not None:
            link.set_key(self.key, signing_timestamp())
        if self.px4 is not None:
            url = self.px4.url(url)
        return link, url

    def _accept(self, addr: tuple[str, int]) -> bool:
        """Whether datagrams from ``addr`` count: only the unit under test drives the plant."""
        if self.peer_addr is not None:
            return addr == self.peer_addr
        if self.external:
            return (
                True  # with a key: the signature decides (an external unit on UDP always has one or a peer)
            )
        if self.proc is None or not is_loopback(addr[0]):
            return False
        owned = udp_port_owned_by(addr[1], self.proc.pid)
        return True if owned is None else owned  # no /proc (not Linux): the first peer, as before

    def _count_drops(self) -> None:
        """The kernel's drops of link datagrams on the plant's socket (the unit's datagrams) and on the
        unit's socket (ours), into link_stats, with a /log warning when there were any: a lockstep run
        that lost frames may have answered every tick and still not be the run its seed makes."""
        link = self.link
        if not isinstance(link, MavlinkEndpoint) or link.remote is None or not is_loopback(link.remote[0]):
            return
        st = link.stats
        link.count_kernel_drops()
        st.rx_dropped = udp_drops(link.port, link.remote[1]) or 0
        st.peer_rx_dropped = udp_drops(link.remote[1], link.port) or 0
        if st.rx_dropped or st.peer_rx_dropped:
            self.log(
                "warning",
                f"link: the kernel dropped {st.rx_dropped} of the unit's datagrams on the plant's socket and "
                f"{st.peer_rx_dropped} of the plant's on the unit's socket (full receive buffers)"
                + (": this lockstep run may not be the one its seed makes" if self.lockstep else "")
                + "; counted in link_stats rx_dropped / peer_rx_dropped",
            )

    def _log_refused(self) -> None:
        link = self.link
        assert link is not None
        while link.refused_new:
            src = link.refused_new.pop(0)
            why = "unsigned or wrongly signed" if self.key is not None else "not the unit under test's socket"
            self.log(
                "warning",
                f"link: refusing frames from {src} ({why}); counted in link_stats.refused_by_source",
            )

    def _loop(self, clock: Clock, t0_wall_us: int) -> str | None:
        assert self.link is not None
        end_us = int(round(self.sc.duration_s * 1e6))
        clock.start()
        self.startup_first_tick_s = process_age_s()
        self._answer_wall = time.monotonic()
        loop_start = time.monotonic()
        try:
            return self._steps(clock, t0_wall_us, end_us)
        finally:
            self.loop_wall_s = time.monotonic() - loop_start

    def _steps(self, clock: Clock, t0_wall_us: int, end_us: int) -> str | None:
        assert self.link is not None
        plant = self.plant
        next_progress = 0
        periods = self._event_periods()
        while plant.t_us < end_us:
            t = plant.t_us
            clock.t_us = t
            if t % self.ctrl_period_us == 0:
                if self._signalled:  # its exception swallowed by a library (the link's parser guards)
                    raise RunInterrupted(self._signalled)
                self._new_tick(t, clock)
            while self._pending and self._pending[0][0] <= t:
                _, sp = self._pending.pop(0)
                plant.set_command(sp.roll, sp.pitch, sp.yaw, sp.thrust_n)
            if self.px4 is not None:
                err_px4 = self._px4_step(t)
                if err_px4:
                    return err_px4
            for hook in self.step_hooks:
                hook(self)
            due = self.sensors.due(t)
            tick_flush = self.px4 is None and t % self.ctrl_period_us == 0  # the tick flushes below
            truth = plant.truth() if due or t % self.truth_period_us == 0 else None
            if t % self.truth_period_us == 0:
                assert truth is not None
                self._record_truth(truth)
            if due:
                assert truth is not None
                for ch in due:
                    self._publish(self.sensors.sample(ch, truth))
                # Out every FLUSH_PERIOD_US, so the controller digests frames while the plant computes
                # up to the tick (one datagram per sensor step cost more in sendto than it saved). At a
                # lockstep tick they go with the reference and the tick marker, in the tick's datagram:
                # same frames, same order, one wake-up of the controller instead of two.
                if not self.lockstep or (t % FLUSH_PERIOD_US == 0 and not tick_flush):
                    self.link.flush()
            # In the px4-offboard profile PX4's heartbeat, telemetry and answers come from _px4_step.
            if self.px4 is None and t % 1_000_000 == 0:
                self.send(protocol.heartbeat(protocol.PLANT_COMPONENT))
            if self.px4 is None and t % self.ctrl_period_us == 0:
                tick_ms = t // 1000
                if not clock.lockstep and t > 0:
                    # Real time: the previous tick's answer must have come before this tick.
                    if self._answered_ms < (t - self.ctrl_period_us) // 1000:
                        clock.miss()
                    if time.monotonic() - self._answer_wall > self.sc.clock.deadline_s:
                        flooded = self._flooded(t)
                        if flooded:
                            return flooded
                        return (
                            f"controller unresponsive: no setpoint for {self.sc.clock.deadline_s:g} s "
                            f"of wall time at t={t / 1e6:.3f} s"
                        )
                self._send_tick(t, t0_wall_us)
                err: list[str] = []

                def poll(timeout: float, tick_ms: int = tick_ms, err: list[str] = err) -> bool:
                    assert self.link is not None
                    dead = self._controller_alive()
                    if dead:
                        err.append(dead)
                        return True
                    for hook in self.wait_hooks:
                        hook(self)
                    return self._handle(self.link.poll(timeout), tick_ms)

                self.link.flush()
                answered = clock.wait_answer(poll)
                if err:
                    return err[0]
                if not answered:
                    flooded = self._flooded(t)
                    if flooded:
                        return flooded
                    return (
                        f"controller unresponsive: no answer to the tick at t={t / 1e6:.3f} s "
                        f"within {self.sc.clock.deadline_s:g} s"
                        + (
                            f": {self._wrong_stamp[1]}"
                            if self._wrong_stamp and self._wrong_stamp[0] == tick_ms
                            else ""
                        )
                    )
            elif self.px4 is None and not clock.lockstep:
                self.link.flush()
                self._handle(self.link.poll(0.0), -1)
                if self.link.refused_new:
                    self._log_refused()
            # Steps with nothing due run back to back (no tick, frame, truth, setpoint, hook or check falls
            # on them): the same steps, in the same order, without the per-step bookkeeping above.
            n = self._quiet_steps(t, end_us, next_progress, periods) if self._batchable() else 1
            if n == 1:
                plant.step()
            else:
                plant.advance(n)
            unstable = plant.new_warning()
            if unstable:  # MuJoCo reset or overflowed: the rest of the run would measure nothing real
                self.log("error", unstable)
                return unstable
            if n == 1:
                clock.advance()
            else:
                clock.t_us = plant.t_us  # lockstep only: advance() would add dt and never sleep
            if self.on_progress is not None and plant.t_us >= next_progress:
                next_progress += 250_000
                self.on_progress(plant.t_us / 1e6, self.sc.duration_s)
        return None

    def _batchable(self) -> bool:
        """Whether quiet physics steps may run back to back: lockstep on UDP, native profile, and every
        step hook one with nothing to do between events (no faults, no CAN route, no excitation; the
        ground station only at its polls). Asked at every event: a fault injected from the ground station
        makes the fault engine's hook busy from then on."""
        if not self.lockstep or self.px4 is not None or not isinstance(self.link, MavlinkEndpoint):
            return False
        for hook in self.step_hooks:
            if hook == self.faults.step and not self.faults.slots:
                continue
            if hook == self.can.step and self.can.link is None:
                continue
            if self.gcs is not None and hook == self.gcs.step and self.gcs.quiet_between_polls():
                continue  # its polls are events (_event_periods)
            return False
        return True

    def _quiet_steps(self, t: int, end_us: int, next_progress: int, periods: tuple[int, ...]) -> int:
        """Physics steps from ``t`` until the next step at which something is due (>= 1): a control tick,
        a sensor sample, a truth sample, a HEARTBEAT, a pending setpoint, a warning-counter check, a
        progress report or the end. Every event of the loop falls on a multiple of its period, so the
        next one is the next multiple of lcm(period, dt) (a period need not be a multiple of dt)."""
        dt = self.dt_us
        nxt = end_us
        for period in periods:
            e = (t // period + 1) * period
            if e < nxt:
                nxt = e
        if self._pending:
            e = self._pending[0][0]
            if e < nxt:
                nxt = e
        if self.on_progress is not None and next_progress < nxt:
            nxt = next_progress
        n = -(-(nxt - t) // dt)
        return n if n > 1 else 1

    def _event_periods(self) -> tuple[int, ...]:
        """The periods (us) of the loop's events, each as lcm(period, dt): the steps it falls on."""
        dt = self.dt_us
        base = {self.ctrl_period_us, self.truth_period_us, WARNING_CHECK_US, 1_000_000}
        if self.gcs is not None:
            base.add(GCS_POLL_PERIOD_US)
        base |= set(self.sensors.periods.values())
        return tuple(sorted({math.lcm(p, dt) for p in base}))

    def _new_tick(self, t: int, clock: Clock) -> None:
        """A control tick starts: write the last one's timing, renew the link's budgets."""
        link = self.link
        assert link is not None and self.rec is not None
        if (not self.lockstep or isinstance(link, SerialLink)) and t > 0:
            self._record_timing(t, clock)
        if isinstance(link, SerialLink):
            link.new_tick(byte_budget=self.tick_budget)
        else:
            link.new_tick(RX_BUDGET_PER_TICK)
        self._unwanted_at_tick = link.stats.rx_refused + link.stats.rx_over_budget

    def _record_timing(self, t: int, clock: Clock) -> None:
        link = self.link
        assert link is not None and self.rec is not None
        if topics.LINK_TIMING not in self._decoded:
            self._decoded.add(topics.LINK_TIMING)
            self.rec.register_json(topics.LINK_TIMING, *topics.LINK_TOPICS[topics.LINK_TIMING])
        late = None
        if not self.lockstep:
            late = clock.lateness_s()
            self.trace.step_lateness_s.append(late)
        used, budget = (link.tick_bytes, link.budget) if isinstance(link, SerialLink) else (0, None)
        util = used / budget if budget else None
        if util is not None:
            self.trace.link_utilisation.append(util)
        st = link.stats
        self.rec.write_json(
            topics.LINK_TIMING,
            t,
            {
                "tick_ms": (t - self.ctrl_period_us) // 1000,
                "step_lateness_us": None if late is None else late * 1e6,
                "answer_latency_us": None if self._latency_s is None else self._latency_s * 1e6,
                "tx_bytes": used,
                "budget_bytes": budget,
                "utilisation": util,
                "rx_bad": st.rx_bad,
                "rx_refused": st.rx_refused,
                "tx_over_budget": st.tx_over_budget,
            },
        )
        self._latency_s = None

    def _record_histograms(self) -> None:
        """One /link/histogram message: answer latency, step lateness (ms) and utilisation of the run."""
        assert self.rec is not None and self.link is not None
        tr = self.trace
        if not (tr.answer_latency_s or tr.step_lateness_s or tr.link_utilisation):
            return
        if (
            topics.LINK_TIMING not in self._decoded
            and self.lockstep
            and not isinstance(self.link, SerialLink)
        ):
            return  # a lockstep UDP run records no link timing (its recording stays as it always was)
        self.rec.register_json(topics.LINK_HISTOGRAM, *topics.LINK_TOPICS[topics.LINK_HISTOGRAM])
        ms_edges = [0.0, 0.25, 0.5, 1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024, 2048, math.inf]

        def hist(values: list[float], edges: list[float], scale: float, unit: str) -> dict[str, Any]:
            v = np.asarray(values, float) * scale
            lo = [-math.inf, *edges]
            counts, _ = np.histogram(np.clip(v, -1e12, 1e12), bins=np.clip(np.array(lo), -1e12, 1e12))
            return {
                "unit": unit,
                "edges": [e if math.isfinite(e) else None for e in lo],
                "counts": counts.tolist(),
            }

        self.rec.write_json(
            topics.LINK_HISTOGRAM,
            self.plant.t_us,
            {
                "answer_latency": hist(tr.answer_latency_s, ms_edges, 1e3, "ms"),
                "step_lateness": hist(tr.step_lateness_s, ms_edges, 1e3, "ms"),
                "utilisation": hist(
                    tr.link_utilisation, [0.1 * i for i in range(1, 11)] + [math.inf], 1.0, "1"
                ),
                "link": self.link.describe(),
            },
        )

    def _flooded(self, t: int) -> str | None:
        """The verdict when datagrams that are not the unit's drowned the tick's answer, else None."""
        link = self.link
        assert link is not None
        st = link.stats
        extra = st.rx_refused + st.rx_over_budget - self._unwanted_at_tick
        spent = isinstance(link, MavlinkEndpoint) and link.rx_budget is not None and link.rx_budget <= 0
        # a flood on the unit's own port drops the harness's tick there (its socket, not ours, is full)
        drops = None
        if isinstance(link, MavlinkEndpoint) and link.remote is not None and is_loopback(link.remote[0]):
            drops = udp_drops(link.remote[1], link.port)
        # A pinned link (hil.links.udp) queues only the unit's datagrams: strangers cannot drown its
        # answer there, so the datagrams they sent are no flood of ours (a silent unit is unresponsive).
        pinned = isinstance(link, MavlinkEndpoint) and link.strangers is not None
        if (pinned or extra < FLOOD_DATAGRAMS) and not spent and not drops:
            return None
        return (
            f"link flooded: {st.rx_refused} datagrams refused from {len(st.refused_by_source)} sources, "
            + (f"{drops} dropped by the unit's full socket, " if drops else "")
            + f"receive budget ({RX_BUDGET_PER_TICK} datagrams a tick) {'spent' if spent else 'not spent'}, "
            f"no answer to the tick at t={t / 1e6:.3f} s within {self.sc.clock.deadline_s:g} s "
            f"(link {link.describe()})"
        )

    def _px4_step(self, t: int) -> str | None:
        """One step of the px4-offboard profile: frames in, PX4's answers and telemetry out, its command."""
        assert self.px4 is not None and self.link is not None and self.rec is not None
        if t % self.ctrl_period_us == 0:
            dead = self._controller_alive()
            if dead:
                return dead
        self.px4.t_us = t  # what arrives now is stamped with this step's sim time
        self._handle(self.link.poll(0.0), -1)
        if self.link.refused_new:
            self._log_refused()
        for msg in self.px4.step(t):
            self.send(msg)
        self.link.flush()
        for kind, at, payload in self.px4.events:
            if kind == "mode":  # PX4 mode / arming changes, beside the true contact mode they leave as it was
                self.rec.write_json(
                    topics.MODE, at, {"mode": "PI" if self._last_contact else "FF", **payload}
                )
                self.log(
                    "info", f"px4: {payload['event']} (mode {payload['px4_mode']}, armed {payload['armed']})"
                )
            else:
                self.fault_state(at, _failsafe_event(at, payload))
                self.log("warning", f"px4 failsafe: offboard lost, {payload['action']}")
        self.px4.events.clear()
        cmd = self.px4.command()
        if cmd is not None:
            self.plant.set_command(*cmd)
        return None

    def _stop_controller(self) -> None:
        if self.proc is not None:
            controller_process.stop(self.proc)

    def _finish(self, rec: Recorder, v: Verdict) -> Path:
        t = self.plant.t_us
        for r in v.checks:
            rec.write_json(topics.ASSERTIONS, t, r.as_dict())
        out: dict[str, Any] = {"passed": v.passed, "reason": v.reason, "exit_code": v.exit_code}
        if self.trace.link_drops:  # the kernel lost link datagrams: said beside the verdict
            out["link_drops"] = self.trace.link_drops
        if self.gcs is not None and self.gcs.unrecorded:  # the ground station's recording bound
            out["gcs_unrecorded"] = sum(self.gcs.unrecorded.values())
        rec.write_json(topics.VERDICT, t, out)
        if self.link is not None:
            self.log("info", f"link counters: {self.link.stats.as_dict()}")
        rec.add_metadata(
            "verdict",
            {
                "passed": str(v.passed).lower(),
                "reason": v.reason,
                "checks": json.dumps([r.as_dict() for r in v.checks]),
                "link_stats": json.dumps(self.link.stats.as_dict() if self.link else {}),
                "sim_time_s": f"{t / 1e6:.6f}",
                "startup_heartbeat_s": f"{self.startup_heartbeat_s:.3f}",
                "startup_first_tick_s": f"{self.startup_first_tick_s:.3f}",
            },
        )
        log_path = rec.path.with_suffix(".controller.log")
        if log_path.exists():
            rec.add_attachment("controller.log", "text/plain", log_path.read_bytes()[-200_000:], t)
        return rec.close()


_TEXT_FIELDS: dict[type, tuple[str, ...]] = {}


def _text_fields(cls: type, fieldnames: list[str]) -> tuple[str, ...]:
    """The fields of a MAVLink message class that can hold bytes (char and uint8 arrays); every field
    when the class does not say its types."""
    got = _TEXT_FIELDS.get(cls)
    if got is None:
        types = getattr(cls, "fieldtypes", None)
        if types is None or len(types) != len(fieldnames):
            return tuple(fieldnames)
        got = _TEXT_FIELDS[cls] = tuple(
            n for n, ty in zip(fieldnames, types, strict=True) if ty in ("char", "uint8_t", "int8_t")
        )
    return got


def _failsafe_event(t_us: int, payload: dict[str, Any]) -> dict[str, Any]:
    """A PX4 failsafe as a /fault/state start event (it has no end: PX4 stays in the fallback mode)."""
    return {
        "event": "start",
        "t_s": t_us / 1e6,
        "fault": "px4_offboard_loss",
        "target": "offboard setpoints",
        "type": "failsafe",
        "trigger": f"no setpoint for COM_OF_LOSS_T = {payload['timeout_s']:g} s",
        "end": payload["action"],
        "started_s": t_us / 1e6,
        "ended_s": None,
        "end_reason": "",
        "counters": {"last_setpoint_s": payload["last_setpoint_s"]},
        "took_effect": True,
    }


def run(scenario: Scenario, out_dir: Path, **kw: Any) -> RunResult:
    """Run ``scenario`` once and return its result (see :class:`Runner` for the keywords)."""
    return Runner(scenario, out_dir, **kw).run()


def check_table(results: list[CheckResult]) -> list[tuple[str, str, str, str]]:
    """Rows (name, measured, bound, PASS/FAIL/not evaluated) for printing."""
    return [
        (
            r.name,
            f"{r.measured:.4g} {r.unit}".strip() if r.evaluated else "-",
            f"{r.bound:.4g} {r.unit}".strip(),
            "PASS" if r.passed else "FAIL" if r.evaluated else "not evaluated",
        )
        for r in results
    ]
