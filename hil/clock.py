"""The plant's clock: integer-microsecond sim time, advanced in lockstep or paced to the wall clock.

Lockstep: sim time moves only when the controller has answered the current tick, so a run is as fast as
both processes can go and its outcome does not depend on the machine. Real time: the plant sleeps to keep
sim time on the wall clock and applies whatever setpoint arrived last, for controllers that know nothing
of lockstep. In both modes the wall clock only bounds waiting; it never enters the simulated state.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

ClockMode = Literal["lockstep", "realtime"]


@dataclass
class ClockStats:
    """What pacing cost: ticks answered late (lockstep: past the deadline; real time: no fresh answer)."""

    ticks: int = 0
    misses: int = 0
    overruns: int = 0  # real time: steps that started behind the wall clock by more than 5 ms


class Clock:
    """Sim time (us) and the policy of waiting for the controller."""

    def __init__(self, mode: ClockMode, dt_us: int, deadline_s: float) -> None:
        self.mode = mode
        self.dt_us = dt_us
        self.deadline_s = deadline_s
        self.t_us = 0
        self.stats = ClockStats()
        self._wall0 = 0.0

    @property
    def lockstep(self) -> bool:
        return self.mode == "lockstep"

    def start(self) -> None:
        """Mark sim time 0 on the wall clock (used by real-time pacing only)."""
        self._wall0 = time.monotonic()

    def advance(self) -> None:
        """Sim time moves one physics step; in real time, sleep until the wall clock catches up."""
        self.t_us += self.dt_us
        if self.mode == "realtime":
            ahead = self._wall0 + self.t_us * 1e-6 - time.monotonic()
            if ahead > 0.002:
                time.sleep(ahead)
            elif ahead < -0.005:
                self.stats.overruns += 1

    def lateness_s(self) -> float:
        """Real time: how far the current step starts behind its wall-clock slot (s, < 0 when early)."""
        return time.monotonic() - (self._wall0 + self.t_us * 1e-6)

    def miss(self) -> None:
        """Count a tick answered late or not at all."""
        self.stats.misses += 1

    def wait_answer(self, poll: Callable[[float], bool], deadline_s: float | None = None) -> bool:
        """Lockstep: call ``poll(timeout_s)`` until it reports the tick's answer or the wall-clock deadline
        passes (False). Real time: poll once without waiting; the latest setpoint stands, and whether the
        previous tick was answered in time is the caller's to count (:meth:`miss`)."""
        self.stats.ticks += 1
        if not self.lockstep:
            poll(0.0)
            return True
        limit = time.monotonic() + (self.deadline_s if deadline_s is None else deadline_s)
        while True:
            remaining = limit - time.monotonic()
            if remaining <= 0:
                self.stats.misses += 1
                return False
            if poll(min(remaining, 0.05)):
                return True


class _Check(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class LatencyP99(_Check):
    """The 99th percentile of the controller's answer latency (wall ms from the tick marker to the setpoint
    answering it) stays within ``max_ms``. Meant for ``--clock realtime`` and a board on the bench."""

    type: Literal["latency_p99"]
    name: str | None = None
    max_ms: float = Field(gt=0, le=86_400_000)


class MaxStepLateness(_Check):
    """In real time, no plant step starts more than ``max_ms`` (wall ms) behind its wall-clock slot."""

    type: Literal["max_step_lateness"]
    name: str | None = None
    max_ms: float = Field(gt=0, le=86_400_000)
