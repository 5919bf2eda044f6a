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
import shutil
import signal
import subprocess
import sys
import time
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

from controllers.model import VehicleModel
from faults.engine import FaultEngine
from hil.can_bridge import CanBridge
from hil.checks import CheckResult, Trace, Verdict, evaluate, verdict
from hil.clock import Clock
from hil.excitation import ExcitationHook
from hil.gcs import GroundStation
from hil.links import protocol
from hil.links.frames import world_to_ned
from hil.links.udp import LOOPBACK, MavlinkEndpoint, Received
from hil.mission import Mission
from hil.plant import (
    CONTACT_OFFSET_M,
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
from hil.record import topics
from hil.record.writer import Recorder
from hil.scenario import Scenario, ScenarioError
from hil.scene import record_scene
from hil.sensors import SensorFrame, SensorNoise, SensorRates, SensorSuite, period_us

FLUSH_PERIOD_US = 10_000  # lockstep: send the queued sensor frames every 10 ms of sim time (and at ticks)
BUILTIN_CONTROLLERS = ("baseline", "hybrid-online", "hybrid-explicit")


class RunInterrupted(Exception):
    """SIGINT/SIGTERM arrived during a run; the recording is finished before leaving."""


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

    @property
    def realtime_factor(self) -> float:
        """Sim time over the wall time of the simulated loop (start-up and shut-down excluded)."""
        return self.sim_time_s / self.loop_wall_s if self.loop_wall_s > 0 else math.inf


@dataclass(frozen=True)
class StartInfo:
    """Handed to ``on_start`` once the controller is connected: ports and process ids."""

    plant_port: int
    controller_addr: tuple[str, int] | None
    controller_pid: int
    recording: Path
    gcs_port: int | None = None  # the ground-station endpoint (hil.gcs), None when off


def controller_command(
    spec: str | list[str], mavlink_url: str, config: Path, model: Path | None = None
) -> list[str]:
    """The argv of the controller: a built-in name, or any command line.

    ``model``: a VehicleModel YAML (e.g. identified attitude parameters) handed to a built-in as ``--model``.

    A command line may use ``{mavlink_url}`` and ``{config}``; both are also in the environment as
    HIL_MAVLINK_URL and HIL_CONFIG. Raises ScenarioError when the program does not exist.
    """
    if isinstance(spec, str) and spec in BUILTIN_CONTROLLERS:
        return [
            sys.executable,
            "-m",
            "controllers.node",
            "--controller",
            spec,
            "--mavlink",
            mavlink_url,
            "--config",
            str(config),
        ] + ([] if model is None else ["--model", str(model)])
    argv = shlex.split(spec) if isinstance(spec, str) else list(spec)
    if not argv:
        raise ScenarioError(
            f"controller: empty command (expected one of {', '.join(BUILTIN_CONTROLLERS)} or a command line)"
        )
    argv = [a.replace("{mavlink_url}", mavlink_url).replace("{config}", str(config)) for a in argv]
    exe = argv[0]
    found = shutil.which(exe) if os.sep not in exe else (exe if os.access(exe, os.X_OK) else None)
    if found is None:
        raise ScenarioError(
            f"controller: command {exe!r} not found (expected one of {', '.join(BUILTIN_CONTROLLERS)} or an executable)"
        )
    return argv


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
        spawn: Callable[..., Any] | None = None,
    ) -> None:
        self.sc = scenario
        # Starts the controller: subprocess.Popen's signature and a Popen-like result (hil.workers hands
        # in its warm controller zygote here).
        self.spawn: Callable[..., Any] = spawn or subprocess.Popen
        self.seed = scenario.seed if seed is None else seed
        self.mode = clock_mode or scenario.clock.mode
        self.lockstep = self.mode == "lockstep"
        self.controller_spec = controller if controller is not None else scenario.controller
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
        self._pending: list[tuple[int, protocol.AttitudeSetpoint]] = []
        self._answered_ms = -1
        self._answer_wall = 0.0
        self.loop_wall_s = 0.0
        self._last_contact: bool | None = None
        self.proc: subprocess.Popen[bytes] | None = None
        self.link: MavlinkEndpoint | None = None
        self.rec: Recorder | None = None
        # Hooks for the fault layer: each may return a changed frame or None (suppressed).
        self.frame_filters: list[Callable[[SensorFrame], SensorFrame | None]] = []
        self.byte_filters: list[Callable[[str, bytes], bytes | None]] = []
        self.step_hooks: list[Callable[[Runner], None]] = []
        if scenario.excitation is not None:
            self.step_hooks.append(ExcitationHook(scenario.excitation))
        self.controller_model = self._controller_model()
        # More hooks for faults and the ground station: while lockstep waits for the controller, on each
        # frame received from it, and once the run is over (before the checks).
        self.wait_hooks: list[Callable[[Runner], None]] = []
        self.rx_hooks: list[Callable[[Runner, Received], None]] = []
        self.end_hooks: list[Callable[[Runner], None]] = []
        g = scenario.gcs
        port = g.port if gcs_port is None else gcs_port
        wait = g.wait_s if gcs_wait_s is None else gcs_wait_s
        self.gcs = None if port is None else GroundStation(self, port, wait, g.max_rtf)
        self.faults = FaultEngine(self)
        self.can = CanBridge(self)  # routed channels over CAN, /bus/can/*, CAN faults (hil.can_bridge)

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

    def _record_raw(self, direction: str, data: bytes, msg: Any, error: str = "") -> None:
        assert self.rec is not None
        t = self.plant.t_us
        name = msg.get_type() if msg is not None else ""
        self.rec.write_json(
            topics.MAVLINK_RAW,
            t,
            {
                "direction": direction,
                "ok": msg is not None,
                "msg": name,
                "error": error,
                "len": len(data),
                "data": data,
            },
        )
        if msg is not None:
            topic = topics.mavlink_topic(name)
            if name not in self._decoded:
                self._decoded.add(name)
                self.rec.register_json(topic, *topics.mavlink_schema(name))
            # msg.to_dict() without its per-field format_attr calls: same keys, order and values
            md = msg.__dict__
            d = {a: md[a] for a in msg._fieldnames}
            for k, v in d.items():
                if type(v) is bytes:
                    d[k] = v.decode(errors="backslashreplace").rstrip("\x00")
            d["direction"] = direction
            self.rec.write_json(topic, t, d)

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
        self._record_raw(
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
        for f in frames:
            self._record_raw("ctrl->plant", f.data, f.msg, f.error)
            for rx in self.rx_hooks:
                rx(self, f)
            if f.msg is None:
                self.log("warning", f"bad frame from controller ({f.error}, {len(f.data)} bytes)")
                continue
            kind = f.msg.get_type()
            if kind == "SET_ATTITUDE_TARGET":
                sp = protocol.decode_attitude_target(f.msg)
                if sp is None:
                    self.log("warning", "setpoint with a non-finite field rejected")
                    continue
                if self.lockstep and sp.t_ms != tick_ms:
                    continue  # an answer to an older tick, after its deadline passed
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
                answered = answered or sp.t_ms == tick_ms
                self._answered_ms = max(self._answered_ms, sp.t_ms)
                self._answer_wall = time.monotonic()
            elif kind == "DEBUG_FLOAT_ARRAY" and f.msg.name == "CTRL":
                assert self.rec is not None
                self.rec.write_json(topics.INTERNAL, self.plant.t_us, protocol.decode_internals(f.msg))
        return answered

    def _controller_alive(self) -> str | None:
        assert self.proc is not None
        code = self.proc.poll()
        if code is None:
            return None
        how = f"signal {-code}" if code < 0 else f"code {code}"
        return f"controller exited ({how}) at t={self.plant.t_us / 1e6:.3f} s"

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
        px, py, pz = (float(v) for v in tr.pos)
        qw, qx, qy, qz = (float(v) for v in tr.quat)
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

    def _connect(self, clock: Clock) -> str | None:
        """Wait for the controller's first HEARTBEAT; an error string when it never comes."""
        assert self.link is not None
        limit = time.monotonic() + self.sc.clock.startup_timeout_s
        while time.monotonic() < limit:
            err = self._controller_alive()
            if err:
                return err
            for f in self.link.poll(0.05):
                if f.msg is not None and f.msg.get_type() == "HEARTBEAT":
                    self._record_raw("ctrl->plant", f.data, f.msg)
                    return None
        return f"controller unresponsive: no HEARTBEAT within {self.sc.clock.startup_timeout_s:g} s of start"

    def run(self) -> RunResult:
        """Run the scenario to its end, a run error, or a signal; always finishes the recording."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        path = self.out_dir / f"{self.sc.name}-s{self.seed}-{stamp}-{os.getpid()}.mcap"
        t0_wall_ns = time.time_ns()
        cfg_path = path.with_suffix(".controller.json")
        surface = self.world.surface_x()
        cfg_path.write_text(
            json.dumps(
                {
                    "surface": None
                    if surface is None
                    else {"type": "plane", "x_ned": surface, "normal_ned": [-1, 0, 0]},
                    "contact_offset_m": CONTACT_OFFSET_M,
                    # Guard polyhedra (the paper's P_o: each obstacle grown by its margin), NED boxes.
                    "guards_ned": [
                        {
                            "center": list(world_to_ned(np.array(o.center))),
                            "half_size": [h + o.guard_margin_m for h in o.half_size],
                        }
                        for o in self.sc.world.obstacles
                    ],
                    "control_period_s": self.ctrl_period_us / 1e6,
                    "lockstep": self.mode == "lockstep",
                    "can": self.can.open(),  # bus parameters when a channel is routed over CAN
                }
            )
        )
        self.link = MavlinkEndpoint(protocol.PLANT_SYSTEM, protocol.PLANT_COMPONENT, (LOOPBACK, 0))
        url = f"udp:{LOOPBACK}:{self.link.port}"
        argv = controller_command(self.controller_spec, url, cfg_path, self.controller_model)
        self.rec = rec = Recorder(path, t0_wall_ns)
        self._register(rec)
        clock = Clock(self.mode, self.dt_us, self.sc.clock.deadline_s)  # type: ignore[arg-type]
        log_path = path.with_suffix(".controller.log")
        run_error: str | None = None
        wall0 = time.monotonic()
        old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

        def _interrupt(signum: int, _frame: Any) -> None:
            raise RunInterrupted(signal.Signals(signum).name)

        for s in old:
            signal.signal(s, _interrupt)
        try:
            with open(log_path, "wb") as logf:
                env = {**os.environ, "HIL_MAVLINK_URL": url, "HIL_CONFIG": str(cfg_path)}
                self.proc = self.spawn(argv, stdout=logf, stderr=subprocess.STDOUT, env=env)
                rec.add_metadata(
                    "run",
                    {
                        "scenario": self.sc.name,
                        "scenario_file": str(self.scenario_path or ""),
                        "seed": str(self.seed),
                        "clock": self.mode,
                        "controller_command": shlex.join(argv),
                        "controller_pid": str(self.proc.pid),
                        "harness_pid": str(os.getpid()),
                        "plant_port": str(self.link.port),
                        "t0_wall_ns": str(t0_wall_ns),
                        "versions": _versions(),
                        "frames": "world: z up, x towards the surface; wire: NED/FRD; sim time in us",
                    },
                )
                if self.scenario_path is not None:
                    rec.add_attachment(
                        "scenario.yaml", "application/yaml", Path(self.scenario_path).read_bytes()
                    )
                rec.add_attachment("model.xml", "application/xml", model_xml(self.world).encode())
                record_scene(rec, self.sc, self.mission)  # /scene/*, Foxglove layout (hil.scene)
                self.plant.reset(np.array(self.sc.start.pos), math.radians(self.sc.start.yaw_deg))
                self.log("info", f"controller: {shlex.join(argv)} (pid {self.proc.pid})")
                run_error = self._connect(clock)
                if run_error is None:
                    if self.on_start is not None:
                        self.on_start(
                            StartInfo(
                                self.link.port,
                                self.link.remote,
                                self.proc.pid,
                                path,
                                self.gcs.port if self.gcs else None,
                            )
                        )
                    run_error = self._loop(clock, t0_wall_ns // 1000)
        except RunInterrupted as exc:
            run_error = f"interrupted by {exc} at t={self.plant.t_us / 1e6:.3f} s"
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            self._stop_controller()
            for hook in self.end_hooks:
                hook(self)
        self.trace.deadline_misses = clock.stats.misses
        results = evaluate(list(self.sc.checks), self.trace, self.mission.final_position())
        v = verdict(results, run_error)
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
        )

    def _loop(self, clock: Clock, t0_wall_us: int) -> str | None:
        assert self.link is not None
        end_us = int(round(self.sc.duration_s * 1e6))
        clock.start()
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
        while plant.t_us < end_us:
            t = plant.t_us
            clock.t_us = t
            while self._pending and self._pending[0][0] <= t:
                _, sp = self._pending.pop(0)
                plant.set_command(sp.roll, sp.pitch, sp.yaw, sp.thrust_n)
            for hook in self.step_hooks:
                hook(self)
            due = self.sensors.due(t)
            truth = plant.truth() if due or t % self.truth_period_us == 0 else None
            if t % self.truth_period_us == 0:
                assert truth is not None
                self._record_truth(truth)
            if due:
                assert truth is not None
                for ch in due:
                    self._publish(self.sensors.sample(ch, truth))
                # Out every FLUSH_PERIOD_US, so the controller digests frames while the plant computes
                # up to the tick (one datagram per sensor step cost more in sendto than it saved).
                if t % FLUSH_PERIOD_US == 0 or not self.lockstep:
                    self.link.flush()
            if t % 1_000_000 == 0:
                self.send(protocol.heartbeat(protocol.PLANT_COMPONENT))
            if t % self.ctrl_period_us == 0:
                tick_ms = t // 1000
                if not clock.lockstep and t > 0:
                    # Real time: the previous tick's answer must have come before this tick.
                    if self._answered_ms < (t - self.ctrl_period_us) // 1000:
                        clock.miss()
                    if time.monotonic() - self._answer_wall > self.sc.clock.deadline_s:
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
                    return (
                        f"controller unresponsive: no answer to the tick at t={t / 1e6:.3f} s "
                        f"within {self.sc.clock.deadline_s:g} s"
                    )
            elif not clock.lockstep:
                self.link.flush()
                self._handle(self.link.poll(0.0), -1)
            plant.step()
            clock.advance()
            if self.on_progress is not None and plant.t_us >= next_progress:
                next_progress += 250_000
                self.on_progress(plant.t_us / 1e6, self.sc.duration_s)
        return None

    def _stop_controller(self) -> None:
        p = self.proc
        if p is None or p.poll() is not None:
            return
        try:
            p.send_signal(signal.SIGCONT)  # a hung (SIGSTOPped) controller must be able to see SIGTERM
            p.terminate()
            p.wait(timeout=3)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=3)
        except ProcessLookupError:
            pass

    def _finish(self, rec: Recorder, v: Verdict) -> Path:
        t = self.plant.t_us
        for r in v.checks:
            rec.write_json(topics.ASSERTIONS, t, r.as_dict())
        rec.write_json(topics.VERDICT, t, {"passed": v.passed, "reason": v.reason, "exit_code": v.exit_code})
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
            },
        )
        log_path = rec.path.with_suffix(".controller.log")
        if log_path.exists():
            rec.add_attachment("controller.log", "text/plain", log_path.read_bytes()[-200_000:], t)
        return rec.close()


def run(scenario: Scenario, out_dir: Path, **kw: Any) -> RunResult:
    """Run ``scenario`` once and return its result (see :class:`Runner` for the keywords)."""
    return Runner(scenario, out_dir, **kw).run()


def check_table(results: list[CheckResult]) -> list[tuple[str, str, str, str]]:
    """Rows (name, measured, bound, PASS/FAIL) for printing."""
    return [
        (
            r.name,
            f"{r.measured:.4g} {r.unit}".strip(),
            f"{r.bound:.4g} {r.unit}".strip(),
            "PASS" if r.passed else "FAIL",
        )
        for r in results
    ]
