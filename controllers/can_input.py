"""The controller's CAN input: opens the run's bus (from the config JSON), feeds the estimator from it.

The harness puts a step's CAN frames on the bus before it sends that step's tick over MAVLink, so the
node drains CAN on every tick before it computes (:meth:`CanInput.before_tick`); if the step's HIL_TIME
has not arrived yet it waits for it at most ``settle_s`` (wall s) - only while CAN is silent (a bus-off)
does that wait expire. Bad frames (unknown id, wrong DLC, undecodable) are counted by
:class:`hil.links.can.CanLink` and skipped, never raised.

Tactile guard (applied per tick, to the pad frames received since the last one): a pad frame whose sim
time does not advance past the pad's previous one (a stuck sender, a
second node babbling on the ID) is a conflict: the pad's reading is forgotten (contact unknown = no
contact) and frames for it are ignored for ``TACTILE_TIMEOUT_S`` of sim time after the conflict.
Frames: ATTITUDE (Euler ZYX of FRD in NED, rad) + ANGULAR_RATE (FRD, rad/s) -> ``on_attitude``;
ACCEL (FRD, m/s^2) -> ``on_imu``;
MOCAP_POSITION + MOCAP_POSITION_Z (NED, m) paired on equal time -> ``on_mocap``; TACTILE_* -> ``on_tactile``.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from controllers.estimator import TACTILE_TIMEOUT_S, Estimator
from hil.links.can import CanLink, DecodedFrame, load_database, open_bus
from hil.links.frames import euler_to_quat

log = logging.getLogger("hil-controller.can")
PADS = {"TACTILE_FRONT": "front", "TACTILE_BACK": "back"}


class CanInput:
    """CAN frames -> estimator, for the node (see the module docstring)."""

    def __init__(self, link: CanLink, est: Estimator, settle_s: float = 0.005) -> None:
        self.link = link
        self.est = est
        self.settle_s = settle_s
        self.hil_time_us: int | None = None
        self.rates = np.zeros(3)
        self.mocap_xy: tuple[int, float, float] | None = None
        self.last_pad_t: dict[str, int] = {}
        self.suspect_until: dict[str, int] = {}
        self.conflicts = 0
        self.unreferenced = 0  # 16-bit stamped frames before any time reference
        self.settle_timeouts = 0
        self._pending: dict[str, list[tuple[int, float]]] = {
            "front": [],
            "back": [],
        }  # (sim us, N) since the last tick

    @classmethod
    def from_config(cls, cfg: dict[str, Any], est: Estimator) -> CanInput:
        """Open the bus the harness describes in the config's ``can`` entry (interface, channel, port)."""
        interface = str(cfg["interface"])
        kw: dict[str, Any] = {"port": int(cfg["port"])} if interface == "udp_multicast" else {}
        bus = open_bus(interface, cfg.get("channel"), **kw)
        return cls(CanLink(bus, load_database()), est)

    @property
    def rejected(self) -> int:
        """Frames skipped as bad input (unknown id, wrong DLC, undecodable, remote, unreadable)."""
        s = self.link
        return s.unknown_id + s.bad_dlc + s.decode_errors + s.remote_frames + s.rx_errors

    def stats(self) -> dict[str, int]:
        """Link counters plus the node's own."""
        return {
            **self.link.stats(),
            "conflicts": self.conflicts,
            "unreferenced": self.unreferenced,
            "settle_timeouts": self.settle_timeouts,
        }

    def drain(self, timeout_s: float = 0.0) -> int:
        """Feed every queued frame to the estimator (wait up to ``timeout_s`` for the first); frames fed."""
        frames = self.link.poll(timeout_s)
        for f in frames:
            self._feed(f)
        return len(frames)

    def before_tick(self, t_us: int) -> None:
        """Drain CAN before answering the tick at sim ``t_us``; wait briefly for that step's HIL_TIME."""
        self.drain(0.0)
        if self.hil_time_us is not None and self.hil_time_us < t_us:
            deadline = time.monotonic() + self.settle_s
            while self.hil_time_us < t_us:
                left = deadline - time.monotonic()
                if left <= 0:
                    self.settle_timeouts += 1
                    break
                self.drain(left)
        for pad in ("front", "back"):
            self._resolve_tactile(pad)

    def _feed(self, f: DecodedFrame) -> None:
        t = f.sim_time_us
        s = f.signals
        if f.name == "HIL_TIME":
            self.hil_time_us = t
            return
        if t is None:
            self.unreferenced += 1
            return
        if f.name in PADS:
            self._pending[PADS[f.name]].append((t, float(s["force_n"]) if int(s["contact"]) else 0.0))
        elif f.name == "ANGULAR_RATE":
            self.rates = np.array([s["p_rad_s"], s["q_rad_s"], s["r_rad_s"]], dtype=float)
        elif f.name == "ATTITUDE":
            q = euler_to_quat(float(s["roll_rad"]), float(s["pitch_rad"]), float(s["yaw_rad"]))
            self.est.on_attitude(t, q, self.rates)
        elif f.name == "ACCEL":
            self.est.on_imu(t, np.array([s["ax_m_s2"], s["ay_m_s2"], s["az_m_s2"]], dtype=float))
        elif f.name == "MOCAP_POSITION":
            self.mocap_xy = (t, float(s["x_m"]), float(s["y_m"]))
        elif f.name == "MOCAP_POSITION_Z":
            if self.mocap_xy is not None and self.mocap_xy[0] == t and int(s["valid"]):
                self.est.on_mocap(t, np.array([self.mocap_xy[1], self.mocap_xy[2], float(s["z_m"])]))
            self.mocap_xy = None

    def _resolve_tactile(self, pad: str) -> None:
        """Apply the pad frames received since the last tick: the newest, unless the sequence conflicts."""
        frames, self._pending[pad] = self._pending[pad], []
        if not frames:
            return
        prev = self.last_pad_t.get(pad)
        conflict = False
        last = frames[0][0]
        for t, _ in frames:
            if prev is not None and t <= prev:
                conflict = True
            prev = t if prev is None else max(prev, t)
            last = prev
        self.last_pad_t[pad] = last
        if conflict:
            self.conflicts += 1
            if self.conflicts == 1 or self.conflicts % 100 == 0:
                log.warning(
                    "tactile %s: frame at %d us does not follow the previous one (%d conflicts)",
                    pad,
                    frames[-1][0],
                    self.conflicts,
                )
            self.suspect_until[pad] = last + int(TACTILE_TIMEOUT_S * 1e6)
            self.est.invalidate_tactile(pad)
            return
        t, force = frames[-1]
        if t < self.suspect_until.get(pad, -1):
            return
        self.est.on_tactile(t, pad, force)

    def close(self) -> None:
        """Shut the bus down."""
        self.link.close()
