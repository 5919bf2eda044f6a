"""Link faults on the MAVLink link, plant -> controller direction (what the vehicle's radio would suffer).

They act on the bytes of each frame as the harness sends it (``Runner.byte_filters``). In lockstep the
tick marker (SYSTEM_TIME, msgid 2) is spared: it is the harness's clock synchronisation, not vehicle
traffic, and losing it would turn every link fault into "controller unresponsive". Frames the
controller sends are not touched (a lost answer in lockstep is the controller-hang fault's business).

| type       | effect                                                           | counter        |
|------------|------------------------------------------------------------------|----------------|
| loss       | each frame dropped with probability ``rate`` (seeded)            | frames_dropped |
| burst      | Gilbert-Elliott bursts of drops (``p_enter``, ``p_exit``)        | frames_dropped |
| latency    | frames held ``delay_s`` + U(0, ``jitter_s``) of sim time, then sent | frames_delayed |
| corruption | each byte replaced with probability ``byte_rate``                | bytes_altered  |
| partition  | every frame dropped                                              | frames_dropped |
"""

from __future__ import annotations

import heapq
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from faults.base import Fault, RunView

if TYPE_CHECKING:
    from faults.spec import FaultSpec

TICK_MSGID = mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME


def msgid(frame: bytes) -> int:
    """The message id of one MAVLink 1 or 2 frame (-1 when it is neither)."""
    if len(frame) >= 10 and frame[0] == 0xFD:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    if len(frame) >= 6 and frame[0] == 0xFE:
        return frame[5]
    return -1


class LinkFault(Fault):
    """Base of the link faults; ``spared`` message ids pass untouched."""

    EFFECT_KEYS = ("frames_dropped",)

    def __init__(self, spec: FaultSpec, name: str, rng: np.random.Generator) -> None:
        super().__init__(spec, name, rng)
        self.spared: frozenset[int] = frozenset()

    def data(self, direction: str, data: bytes) -> bytes | None:
        if direction != "plant->ctrl" or msgid(data) in self.spared:
            return data
        return self.apply(data)

    def apply(self, data: bytes) -> bytes | None:
        return data

    @property
    def wants_step(self) -> bool:
        return self.active


class Loss(LinkFault):
    def apply(self, data: bytes) -> bytes | None:
        if self.rng.random() < self.params.rate:
            self.count("frames_dropped")
            return None
        return data


class Burst(LinkFault):
    def __init__(self, spec: FaultSpec, name: str, rng: np.random.Generator) -> None:
        super().__init__(spec, name, rng)
        self._bad = False

    def apply(self, data: bytes) -> bytes | None:
        p = self.params
        if self._bad:
            self._bad = self.rng.random() >= p.p_exit
        elif self.rng.random() < p.p_enter:
            self._bad = True
            self.count("bursts")
        if self._bad:
            self.count("frames_dropped")
            return None
        return data


class Partition(LinkFault):
    def apply(self, data: bytes) -> bytes | None:
        self.count("frames_dropped")
        return None


class Corruption(LinkFault):
    EFFECT_KEYS = ("bytes_altered",)

    def apply(self, data: bytes) -> bytes | None:
        n = int(self.rng.binomial(len(data), self.params.byte_rate))
        if n == 0:
            return data
        buf = bytearray(data)
        where = self.rng.choice(len(buf), size=n, replace=False)
        for i in where:
            buf[int(i)] = (buf[int(i)] + int(self.rng.integers(1, 256))) % 256
        self.count("bytes_altered", n)
        self.count("frames_altered")
        return bytes(buf)


class Latency(LinkFault):
    """Holds frames and sends them from the step hook once their sim time has come."""

    EFFECT_KEYS = ("frames_delayed",)

    def __init__(self, spec: FaultSpec, name: str, rng: np.random.Generator) -> None:
        super().__init__(spec, name, rng)
        self._held: list[tuple[int, int, bytes]] = []  # (release sim time us, order, bytes)
        self._n = 0
        self._now_us = 0
        self._decoder = mavlink2.MAVLink(None)
        self._decoder.robust_parsing = True

    def step(self, runner: RunView, t_us: int) -> None:
        self._now_us = t_us
        if not self._held or self._held[0][0] > t_us or runner.link is None:
            return
        while self._held and self._held[0][0] <= t_us:
            _, _, data = heapq.heappop(self._held)
            runner.link.send_bytes(data)
            runner.record_raw("plant->ctrl", data, self._decode(data))
            self.count("frames_delayed")
        runner.link.flush()

    @property
    def wants_step(self) -> bool:
        return self.active or bool(self._held)

    def apply(self, data: bytes) -> bytes | None:
        p = self.params
        delay = p.delay_s + (self.rng.uniform(0.0, p.jitter_s) if p.jitter_s > 0 else 0.0)
        self._n += 1
        heapq.heappush(self._held, (self._now_us + int(round(delay * 1e6)), self._n, data))
        return None

    def _decode(self, data: bytes) -> Any:
        try:
            msgs = self._decoder.parse_buffer(data) or []
        except Exception:  # a frame we packed ourselves; never expected
            return None
        return msgs[0] if msgs else None


LINK_FAULTS: dict[str, type[LinkFault]] = {
    "loss": Loss,
    "burst": Burst,
    "latency": Latency,
    "corruption": Corruption,
    "partition": Partition,
}
