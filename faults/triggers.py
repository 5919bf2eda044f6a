"""When faults start and end: triggers and ends evaluated once per physics step on the plant's truth.

Triggers: ``time`` (sim time), ``distance`` (front pad to surface below d, from the plant's truth
x_surface), ``mode`` (true contact mode changes), ``command`` (MAV_CMD_INJECT_FAILURE, set by the
engine), ``random`` (a start time drawn from the fault's seeded generator: deterministic per seed).
Ends: ``duration`` (sim s; wall s for a controller hang), ``contact`` (a pad touches), ``command``
(FAILURE_TYPE_OK), ``never``. The plant's truth is computed at most once per step, and only when an
armed trigger or a running end needs it.
"""

from __future__ import annotations

import math
from functools import cached_property
from typing import Any

import numpy as np

from faults import spec as fs
from faults.base import RunView


class StepContext:
    """What triggers may look at during one physics step: sim time and (lazily) the plant's truth."""

    def __init__(self, runner: RunView, t_us: int) -> None:
        self.runner = runner
        self.t_us = t_us

    @cached_property
    def truth(self) -> Any:  # hil.plant.Truth
        return self.runner.plant.truth()

    @property
    def distance_m(self) -> float:
        """Front pad to surface (m, >= 0 in free flight); inf without a surface."""
        xs = self.truth.x_surface
        return math.inf if xs is None else -xs

    @property
    def contact(self) -> bool:
        """A pad touches something (truth touch force > 0)."""
        return self.truth.contact


class TriggerState:
    """Decides when a fault starts; ``skipped`` says why it never will (a random draw)."""

    def __init__(
        self,
        trigger: fs.AtTime | fs.Distance | fs.ModeChange | fs.Command | fs.Random,
        rng: np.random.Generator,
    ) -> None:
        self.spec = trigger
        self.commanded = False
        self.skipped = ""
        self._last_contact: bool | None = None
        self.at_us: int | None = None
        if isinstance(trigger, fs.AtTime):
            self.at_us = int(round(trigger.t_s * 1e6))
        elif isinstance(trigger, fs.Random):
            happens = rng.random() < trigger.probability
            t = rng.uniform(trigger.from_s, trigger.to_s)
            self.at_us = int(round(t * 1e6))
            if not happens:
                self.skipped = f"random draw (probability {trigger.probability:g}) chose no fault"

    def describe(self) -> str:
        t = self.spec
        if isinstance(t, fs.Distance):
            return f"distance < {t.below_m:g} m"
        if isinstance(t, fs.ModeChange):
            return f"mode -> {t.to}"
        if isinstance(t, fs.Command):
            return "MAV_CMD_INJECT_FAILURE"
        assert self.at_us is not None
        return f"{t.kind} t={self.at_us / 1e6:.3f} s"

    def fires(self, ctx: StepContext) -> bool:
        """True at the step where the fault must start."""
        t = self.spec
        if self.skipped:
            return False
        if isinstance(t, fs.Command):
            return self.commanded
        if self.at_us is not None:
            return ctx.t_us >= self.at_us
        if isinstance(t, fs.Distance):
            return ctx.distance_m < t.below_m
        if isinstance(t, fs.ModeChange):
            now = ctx.contact
            prev, self._last_contact = self._last_contact, now
            return prev is not None and prev != now and now == (t.to == "contact")
        return False


class EndState:
    """Decides when a running fault ends; :meth:`reason` gives why, or ''."""

    def __init__(
        self, end: fs.Duration | fs.ContactDetected | fs.ClearCommand | fs.Never, wall: bool
    ) -> None:
        self.spec = end
        self.wall = wall  # a duration counted in wall time (controller hang)
        self.cleared = False

    def reason(self, ctx: StepContext, start_us: int) -> str:
        e = self.spec
        if self.cleared:
            return "FAILURE_TYPE_OK"
        if isinstance(e, fs.Duration):
            if not self.wall and ctx.t_us - start_us >= int(round(e.s * 1e6)):
                return f"duration {e.s:g} s"
        elif isinstance(e, fs.ContactDetected) and ctx.contact:
            return "contact detected"
        return ""
