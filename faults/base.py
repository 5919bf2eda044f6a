"""The common shape of a running fault: its state (armed, active, ended), its effect counters, its hooks.

Each fault type module (sensor, link, actuator, world, process) subclasses :class:`Fault` and overrides
the hooks that concern it; the engine (``faults.engine``) calls them from the runner's hooks. Counters
are the evidence that a fault took effect (frames suppressed, bytes altered, thrust removed ...).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from faults.spec import FaultSpec, target_kind

if TYPE_CHECKING:  # numpy only in annotations: the scenario model imports this module's users
    import numpy as np

    from hil.links.channels import SensorFrame


class LinkView(Protocol):
    """The part of the plant's MAVLink link a fault may use: raw bytes out."""

    def send_bytes(self, buf: bytes) -> bool: ...
    def flush(self) -> None: ...


class RunView(Protocol):
    """What a run offers the parts that plug into it (faults, ground station, CAN node, excitation):
    read-only state, a log line, sending a message to the controller, and the recorder's raw-frame and
    fault-state entries. Nothing else of the runner is theirs to touch."""

    @property
    def seed(self) -> int: ...
    @property
    def lockstep(self) -> bool: ...
    @property
    def dt_us(self) -> int: ...
    @property
    def truth_period_us(self) -> int: ...
    @property
    def plant(self) -> Any: ...  # hil.plant.Plant
    @property
    def proc(self) -> Any: ...  # the controller process (subprocess.Popen), None for an external unit
    @property
    def trace(self) -> Any: ...  # hil.checks.Trace
    @property
    def link(self) -> LinkView | None: ...
    def log(self, level: str, text: str) -> None: ...
    def record_raw(self, direction: str, data: bytes, msg: Any, error: str = "") -> None: ...
    def fault_state(self, t_us: int, payload: dict[str, Any]) -> None: ...
    def record(
        self, topic: str, t_us: int, payload: dict[str, Any], schema: tuple[str, dict[str, Any]] | None = None
    ) -> None: ...
    def send(self, msg: Any) -> None: ...


@dataclass
class FaultRecord:
    """What a fault did, for /fault/state and the checks. Times in sim seconds (NaN: not yet)."""

    name: str
    target: str
    type: str
    trigger: str
    end: str
    started_s: float = float("nan")
    ended_s: float = float("nan")
    end_reason: str = ""
    skipped: str = ""  # why it never started on purpose (a random draw)
    counters: dict[str, float] = field(default_factory=dict)
    effect_keys: tuple[str, ...] = ()  # counters that count as "took effect" when > 0

    @property
    def started(self) -> bool:
        return self.started_s == self.started_s

    @property
    def ended(self) -> bool:
        return self.ended_s == self.ended_s

    def took_effect(self) -> bool:
        """True when one of the effect counters is positive."""
        return any(self.counters.get(k, 0) > 0 for k in self.effect_keys)

    def as_dict(self) -> dict[str, Any]:
        return {
            "fault": self.name,
            "target": self.target,
            "type": self.type,
            "trigger": self.trigger,
            "end": self.end,
            "started_s": self.started_s if self.started else None,
            "ended_s": self.ended_s if self.ended else None,
            "end_reason": self.end_reason,
            "counters": dict(self.counters),
            "took_effect": self.took_effect(),
        }


class Fault:
    """A fault instance in a run. ``active`` between :meth:`start` and :meth:`stop`."""

    #: counters whose positive value proves the fault did something
    EFFECT_KEYS: tuple[str, ...] = ()

    def __init__(self, spec: FaultSpec, name: str, rng: np.random.Generator) -> None:
        self.spec = spec
        self.params = spec.parsed_params()
        self.rng = rng
        self.active = False
        self.kind = target_kind(spec.target)
        self.record = FaultRecord(
            name,
            spec.target,
            spec.type,
            spec.trigger.kind,
            spec.end.kind,
            counters={k: 0 for k in self.EFFECT_KEYS},
            effect_keys=self.EFFECT_KEYS,
        )
        self.start_us = -1

    def count(self, key: str, n: float = 1) -> None:
        """Add ``n`` to counter ``key``."""
        self.record.counters[key] = self.record.counters.get(key, 0) + n

    # -- lifecycle, called by the engine ----------------------------------------------------------
    def start(self, runner: RunView, t_us: int) -> None:
        """The trigger fired at ``t_us``."""
        self.active = True
        self.start_us = t_us
        self.record.started_s = t_us / 1e6
        self.on_start(runner, t_us)

    def stop(self, runner: RunView, t_us: int, reason: str) -> None:
        """The end condition held at ``t_us`` (or the run ended)."""
        self.active = False
        self.record.ended_s = t_us / 1e6
        self.record.end_reason = reason
        self.on_stop(runner, t_us)

    # -- hooks for subclasses ----------------------------------------------------------------------
    def on_start(self, runner: RunView, t_us: int) -> None:
        """Apply the fault (actuators, world, process)."""

    def on_stop(self, runner: RunView, t_us: int) -> None:
        """Undo what on_start did."""

    def step(self, runner: RunView, t_us: int) -> None:
        """Once per physics step while active."""

    def frame(self, frame: SensorFrame) -> SensorFrame | None:
        """A sensor frame of this fault's channel while active: changed, or None (suppressed)."""
        return frame

    def data(self, direction: str, data: bytes) -> bytes | None:
        """Bytes of one frame on this fault's link while active: changed, or None (held or dropped)."""
        return data

    @property
    def wants_step(self) -> bool:
        """True while :meth:`step` must run at every physics step."""
        return False

    def wall_expired(self) -> bool:
        """For faults whose duration counts wall time (a controller hang): True once it elapsed."""
        return False
