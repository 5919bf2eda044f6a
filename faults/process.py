"""Controller-process faults: the unit under test hangs (SIGSTOP) or crashes (SIGKILL).

- hang: SIGSTOP at the trigger, SIGCONT when the fault ends. A stopped controller stops lockstep sim
  time (the plant waits for its answer), so a ``duration`` end of a hang counts wall seconds since the
  SIGSTOP; a hang longer than the clock's ``deadline_s`` ends the run as "controller unresponsive".
- crash: SIGKILL at the trigger; the runner's next poll reports "controller exited (signal 9)".

Counters: ``signals_sent``, ``stopped_wall_s``.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np

from faults.base import Fault, RunView
from faults.spec import Duration, FaultSpec


class ProcessFault(Fault):
    EFFECT_KEYS = ("signals_sent",)

    def _signal(self, runner: RunView, sig: signal.Signals) -> bool:
        proc = runner.proc
        if proc is None or proc.poll() is not None:
            self.count("signal_failed")
            return False
        try:
            os.kill(proc.pid, sig)
        except ProcessLookupError:
            self.count("signal_failed")
            return False
        self.count("signals_sent")
        return True


class Hang(ProcessFault):
    def __init__(self, spec: FaultSpec, name: str, rng: np.random.Generator) -> None:
        super().__init__(spec, name, rng)
        self._stopped_at = 0.0

    def on_start(self, runner: RunView, t_us: int) -> None:
        if self._signal(runner, signal.SIGSTOP):
            self._stopped_at = time.monotonic()

    def on_stop(self, runner: RunView, t_us: int) -> None:
        if self._stopped_at:
            self._signal(runner, signal.SIGCONT)
            self.count("stopped_wall_s", time.monotonic() - self._stopped_at)
            self._stopped_at = 0.0

    def wall_expired(self) -> bool:
        end = self.spec.end
        return (
            isinstance(end, Duration)
            and self._stopped_at > 0
            and time.monotonic() - self._stopped_at >= end.s
        )


class Crash(ProcessFault):
    def on_start(self, runner: RunView, t_us: int) -> None:
        self._signal(runner, signal.SIGKILL)


PROCESS_FAULTS: dict[str, type[Fault]] = {"hang": Hang, "crash": Crash}
