"""Sensor-channel faults (attitude, imu, mocap, tactile), in MAVLink's FAILURE_TYPE vocabulary.

They act on :class:`hil.links.channels.SensorFrame` objects before the link encodes them, so the same fault
works on MAVLink and CAN. Frame values are NED/FRD, SI. The "main field" that wrong and drift bias is
the NED position (m) for mocap, the Euler angles (rad) for attitude, the specific force (m/s^2) for imu
and the [front, back] pad forces (N) for tactile.

| type         | effect on the channel's frames                                   | counter           |
|--------------|------------------------------------------------------------------|-------------------|
| off          | none published                                                   | frames_suppressed |
| stuck        | values frozen at the last frame before the fault, fresh stamps   | frames_altered    |
| garbage      | every value uniform in [-amplitude, amplitude]                   | frames_altered    |
| wrong        | main field * scale + offset                                      | frames_altered    |
| slow         | only frames on a ``rate_hz`` grid published                      | frames_suppressed |
| delayed      | frames arrive ``delay_s`` late, with their original stamps       | frames_delayed    |
| intermittent | each frame dropped with probability ``drop_p`` (seeded)          | frames_suppressed |
| drift        | main field + rate * (t - start)                                  | frames_altered    |
"""

from __future__ import annotations

from collections import deque
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from faults.base import Fault, RunView
from hil.links.frames import euler_to_quat, quat_to_euler

if TYPE_CHECKING:
    from faults.spec import FaultSpec
    from hil.links.channels import SensorFrame


def _bias(frame: SensorFrame, offset: np.ndarray, scale: float) -> SensorFrame:
    """``frame`` with its main field scaled and offset."""
    d = dict(frame.data)
    ch = frame.channel
    if ch == "mocap":
        d["pos"] = np.asarray(d["pos"]) * scale + _pad(offset, 3)
    elif ch == "attitude":
        rpy = np.array(quat_to_euler(d["q"])) * scale + _pad(offset, 3)
        d["q"] = euler_to_quat(*rpy)
    elif ch == "imu":
        d["acc"] = np.asarray(d["acc"]) * scale + _pad(offset, 3)
    elif ch == "tactile":
        o = _pad(offset, 2)
        d["front"] = np.maximum(np.asarray(d["front"]) * scale + o[0], 0.0)
        d["back"] = np.maximum(np.asarray(d["back"]) * scale + o[1], 0.0)
    return replace(frame, data=d)


def _pad(v: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros(n)
    k = min(n, v.size)
    out[:k] = v[:k]
    return out


class SensorFault(Fault):
    """Base of the sensor faults; :meth:`watch` sees every frame of the channel, active or not."""

    EFFECT_KEYS = ("frames_altered",)

    def watch(self, frame: SensorFrame) -> None:
        """A frame of this channel went by (before any fault changed it)."""


class Off(SensorFault):
    EFFECT_KEYS = ("frames_suppressed",)

    def frame(self, frame: SensorFrame) -> SensorFrame | None:
        self.count("frames_suppressed")
        return None


class Stuck(SensorFault):
    def __init__(self, spec: FaultSpec, name: str, rng: np.random.Generator) -> None:
        super().__init__(spec, name, rng)
        self._last: SensorFrame | None = None
        self._held: SensorFrame | None = None

    def watch(self, frame: SensorFrame) -> None:
        if not self.active:
            self._last = frame

    def on_start(self, runner: RunView, t_us: int) -> None:
        self._held = self._last

    def frame(self, frame: SensorFrame) -> SensorFrame | None:
        if self._held is None:
            self._held = frame  # nothing seen before the fault: freeze at the first frame
            return frame
        self.count("frames_altered")
        return replace(frame, data=dict(self._held.data))


class Garbage(SensorFault):
    def frame(self, frame: SensorFrame) -> SensorFrame | None:
        a = self.params.amplitude
        d = {}
        for k, v in frame.data.items():
            arr = np.asarray(v, dtype=float)
            if k == "q":
                q = self.rng.standard_normal(4)
                d[k] = q / np.linalg.norm(q)
            elif frame.channel == "tactile":
                d[k] = self.rng.uniform(0.0, a, arr.shape)
            else:
                d[k] = self.rng.uniform(-a, a, arr.shape)
        self.count("frames_altered")
        return replace(frame, data=d)


class Wrong(SensorFault):
    def frame(self, frame: SensorFrame) -> SensorFrame | None:
        self.count("frames_altered")
        return _bias(frame, np.asarray(self.params.offset, dtype=float), self.params.scale)


class Drift(SensorFault):
    def frame(self, frame: SensorFrame) -> SensorFrame | None:
        dt = (frame.t_us - self.start_us) * 1e-6
        self.count("frames_altered")
        return _bias(frame, np.asarray(self.params.rate, dtype=float) * dt, 1.0)


class Slow(SensorFault):
    EFFECT_KEYS = ("frames_suppressed",)

    def frame(self, frame: SensorFrame) -> SensorFrame | None:
        period = int(round(1e6 / self.params.rate_hz))
        if (frame.t_us - self.start_us) % period == 0:
            return frame
        self.count("frames_suppressed")
        return None


class Delayed(SensorFault):
    EFFECT_KEYS = ("frames_delayed",)

    def __init__(self, spec: FaultSpec, name: str, rng: np.random.Generator) -> None:
        super().__init__(spec, name, rng)
        self._queue: deque[SensorFrame] = deque()

    def on_stop(self, runner: RunView, t_us: int) -> None:
        self.count("frames_lost", len(self._queue))
        self._queue.clear()

    def frame(self, frame: SensorFrame) -> SensorFrame | None:
        self._queue.append(frame)
        due_us = frame.t_us - int(round(self.params.delay_s * 1e6))
        out = None
        while self._queue and self._queue[0].t_us <= due_us:
            if out is not None:
                self.count("frames_lost")
            out = self._queue.popleft()
        if out is None:
            self.count("frames_suppressed")
            return None
        self.count("frames_delayed")
        return out


class Intermittent(SensorFault):
    EFFECT_KEYS = ("frames_suppressed",)

    def frame(self, frame: SensorFrame) -> SensorFrame | None:
        if self.rng.random() < self.params.drop_p:
            self.count("frames_suppressed")
            return None
        self.count("frames_passed")
        return frame


SENSOR_FAULTS: dict[str, type[SensorFault]] = {
    "off": Off,
    "stuck": Stuck,
    "garbage": Garbage,
    "wrong": Wrong,
    "slow": Slow,
    "delayed": Delayed,
    "intermittent": Intermittent,
    "drift": Drift,
}
