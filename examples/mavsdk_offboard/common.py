"""What both offboard examples share: connect, wait for health, arm, start offboard the way PX4 wants.

Uses the real ``mavsdk`` package (v4, the native binding) only; nothing from aerial-hil is imported. The wall
comes from the harness's run config (a JSON file, ``--config``): its surface plane and the CoG-to-pad
offset, as a mission planner would give them.
"""

from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.mavlink_direct import MavlinkDirect
from mavsdk.plugins.offboard import Offboard, OffboardError, OffboardResult
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import Telemetry

G = 9.81


def log(text: str) -> None:
    sys.stdout.write(f"[{time.monotonic():.3f}] {text}\n")
    sys.stdout.flush()


@dataclass
class State:
    """The newest telemetry the app has (NED, SI), written by MAVSDK's callback threads."""

    pos: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    tac_front: float = 0.0
    local_ok: bool = False
    counts: dict[str, int] = field(default_factory=dict)
    imu_first_us: int | None = None
    imu_last_us: int | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)

    def count(self, name: str) -> None:
        with self.lock:
            self.counts[name] = self.counts.get(name, 0) + 1


class Vehicle:
    """The connected PX4 and the plugins the examples use."""

    def __init__(self, url: str, timeout_s: float = 30.0) -> None:
        self.cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self.mavsdk = Mavsdk(self.cfg)
        self.mavsdk.add_any_connection(url)
        system = self.mavsdk.first_autopilot(timeout_s)
        if system is None:
            raise SystemExit(f"no autopilot on {url} within {timeout_s:g} s")
        self.system = system
        self.telemetry = Telemetry(system)
        self.action = Action(system)
        self.offboard = Offboard(system)
        self.param = Param(system)
        self.direct = MavlinkDirect(system)
        self.state = State()
        s = self.state

        def pv(d, _ud):
            with s.lock:
                s.pos = (d.position.north_m, d.position.east_m, d.position.down_m)
                s.vel = (d.velocity.north_m_s, d.velocity.east_m_s, d.velocity.down_m_s)
            s.count("position_velocity_ned")

        def att(d, _ud):
            s.yaw_deg = d.yaw_deg
            s.count("attitude_euler")

        def health(d, _ud):
            s.local_ok = bool(d.is_local_position_ok)
            s.count("health")

        def tactile(m, _ud):
            f = json.loads(m.fields_json)
            if str(f.get("name", "")).startswith("TAC_FRONT"):
                s.tac_front = float(f["value"])
            s.count("named_value_float")

        self.telemetry.subscribe_position_velocity_ned(pv)
        self.telemetry.subscribe_attitude_euler(att)
        self.telemetry.subscribe_health(health)
        self.telemetry.subscribe_odometry(lambda _d, _u: s.count("odometry"))

        def imu(d, _ud):
            # The IMU's timestamp is the vehicle's clock: rates per second of it, whatever the wall clock did.
            with s.lock:
                s.imu_first_us = d.timestamp_us if s.imu_first_us is None else s.imu_first_us
                s.imu_last_us = d.timestamp_us
            s.count("imu")

        self.telemetry.subscribe_imu(imu)
        self.telemetry.subscribe_attitude_quaternion(lambda _d, _u: s.count("attitude_quaternion"))
        self.telemetry.subscribe_armed(lambda _d, _u: s.count("armed"))
        self.telemetry.subscribe_flight_mode(lambda _d, _u: s.count("flight_mode"))
        self.telemetry.subscribe_landed_state(lambda _d, _u: s.count("landed_state"))
        self.direct.subscribe_message("NAMED_VALUE_FLOAT", tactile)

    def vehicle_time(self) -> float:
        """The vehicle's clock (s): the newest HIGHRES_IMU timestamp. Trajectories run on it, so a vehicle
        (or simulator) slower than the wall clock still sees the approach speed asked for."""
        with self.state.lock:
            return 0.0 if self.state.imu_last_us is None else self.state.imu_last_us / 1e6

    def wait_health(self, timeout_s: float = 30.0) -> None:
        """Until PX4 reports local position OK (the position estimate offboard needs)."""
        limit = time.monotonic() + timeout_s
        while not (self.state.local_ok and math.isfinite(self.state.pos[0])):
            if time.monotonic() > limit:
                raise SystemExit("health: local position not OK in time")
            time.sleep(0.05)
        log(f"health: local position OK at {self.state.pos}")

    def start_offboard(self, send_setpoint, period_s: float = 0.02) -> None:
        """Start offboard as PX4 requires: a setpoint stream first. A refusal (PX4's TEMPORARILY_REJECTED,
        MAVSDK's COMMAND_DENIED) is handled by streaming on and asking again."""
        send_setpoint()
        for attempt in range(1, 20):
            try:
                self.offboard.start()
                log(f"offboard: started (attempt {attempt})")
                return
            except OffboardError as exc:
                if exc.result not in (OffboardResult.COMMAND_DENIED, OffboardResult.NO_SETPOINT_SET):
                    raise
                log(f"offboard: refused by PX4 ({exc.result.name}); streaming setpoints, asking again")
            t_end = time.monotonic() + 0.5
            while time.monotonic() < t_end:
                send_setpoint()
                time.sleep(period_s)
        raise SystemExit("offboard: never accepted")


def wall_from_config(path: str | None) -> tuple[float, float]:
    """(surface north in NED m, CoG-to-front-pad offset m) from the harness's run config."""
    p = path or os.environ.get("HIL_CONFIG")
    if not p:
        raise SystemExit("--config FILE (or $HIL_CONFIG) with the surface plane is required")
    cfg = json.loads(Path(p).read_text())
    if cfg.get("surface") is None:
        raise SystemExit(f"{p}: no surface to dock on")
    return float(cfg["surface"]["x_ned"]), float(cfg["contact_offset_m"])


def report_counts(v: Vehicle) -> None:
    """One JSON line: callbacks per Telemetry stream since connecting, over the vehicle time they span (s)."""
    s = v.state
    with s.lock:
        span = 0.0 if s.imu_first_us is None else (s.imu_last_us - s.imu_first_us) / 1e6
        log("telemetry " + json.dumps({"span_s": span, "counts": dict(sorted(s.counts.items()))}))
