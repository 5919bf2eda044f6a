"""CAN faults: frame drop, stuck frame, bus-off, error frames, a second node babbling on an ID.

Declared under the scenario's ``links.can.faults`` (self-contained: the generic fault engine does not
know CAN targets yet) and applied by :class:`hil.can_bridge.CanBridge`:

    links:
      route: {tactile: can}
      can:
        faults:
          - {type: bus_off, trigger: {kind: contact}, end: {kind: duration, s: 0.5}}
          - {type: drop, messages: [TACTILE_FRONT], rate: 0.5, trigger: {kind: time, t_s: 2}}
          - {type: stuck, messages: [TACTILE_FRONT, TACTILE_BACK], trigger: {kind: time, t_s: 3}}
          - {type: error_frames, rate_hz: 100, trigger: {kind: time, t_s: 3}}
          - {type: babble, message: TACTILE_FRONT, contact: true, force_n: 5.0, trigger: {kind: time, t_s: 1}}

- ``drop``: each frame of ``messages`` (default: every sensor frame, not HIL_TIME) the harness's CAN node
  would send is lost with probability ``rate`` (seeded).
- ``stuck``: the harness's node keeps sending, for each of ``messages``, the exact bytes of the last frame
  sent before the fault (counter and time_us frozen).
- ``bus_off``: the harness's CAN node sends nothing at all (HIL_TIME included) while active.
- ``error_frames``: a second node on the same bus puts error frames on it at ``rate_hz``.
- ``babble``: a second node (its own python-can bus instance in the harness process) sends ``message``
  at ``rate_hz`` with the given contact flag and force, its own rolling counter and the current sim time.

Triggers: ``{kind: time, t_s}``, ``{kind: contact}`` (a pad touches, plant truth), ``{kind: distance, below_m}``
(front pad closer than ``below_m`` to the surface). Ends: ``{kind: duration, s}`` (sim s) or ``{kind: never}``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

if TYPE_CHECKING:  # python-can, numpy and the DBC are imported when a fault runs, not when a scenario loads
    import can

    from hil.plant import Plant

SENSOR_MESSAGES = (
    "TACTILE_FRONT",
    "TACTILE_BACK",
    "ATTITUDE",
    "ANGULAR_RATE",
    "ACCEL",
    "MOCAP_POSITION",
    "MOCAP_POSITION_Z",
)
MessageName = Literal[
    "TACTILE_FRONT",
    "TACTILE_BACK",
    "ATTITUDE",
    "ANGULAR_RATE",
    "ACCEL",
    "MOCAP_POSITION",
    "MOCAP_POSITION_Z",
]
#: Arbitration id of the injected error frames: the error class CAN_ERR_PROT (protocol violation) of
#: SocketCAN, without its CAN_ERR_FLAG bit (python-can keeps only the 29-bit id).
ERROR_FRAME_ID = 0x00000080


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class AtTime(_Model):
    """At sim time ``t_s``."""

    kind: Literal["time"]
    t_s: float = Field(ge=0)


class OnContact(_Model):
    """When a pad first touches the surface (plant truth)."""

    kind: Literal["contact"]


class BelowDistance(_Model):
    """When the front pad comes closer than ``below_m`` (m) to the surface (plant truth)."""

    kind: Literal["distance"]
    below_m: float = Field(gt=0)


Trigger = Annotated[AtTime | OnContact | BelowDistance, Field(discriminator="kind")]


class ForDuration(_Model):
    """``s`` sim seconds after the start."""

    kind: Literal["duration"]
    s: float = Field(gt=0)


class Never(_Model):
    """Until the end of the run."""

    kind: Literal["never"]


End = Annotated[ForDuration | Never, Field(discriminator="kind")]


class _FaultBase(_Model):
    name: str | None = None
    trigger: Trigger = AtTime(kind="time", t_s=0.0)
    end: End = Never(kind="never")


class DropCfg(_FaultBase):
    """Frames of ``messages`` lost with probability ``rate``."""

    type: Literal["drop"]
    messages: list[MessageName] = list(SENSOR_MESSAGES)  # type: ignore[arg-type]
    rate: float = Field(1.0, gt=0, le=1)


class StuckCfg(_FaultBase):
    """Frames of ``messages`` frozen at the last bytes sent before the fault."""

    type: Literal["stuck"]
    messages: list[MessageName] = ["TACTILE_FRONT", "TACTILE_BACK"]


class BusOffCfg(_FaultBase):
    """The harness's CAN node sends nothing."""

    type: Literal["bus_off"]


class ErrorFramesCfg(_FaultBase):
    """A second node sends error frames at ``rate_hz``."""

    type: Literal["error_frames"]
    rate_hz: float = Field(100.0, gt=0, le=1000)


class BabbleCfg(_FaultBase):
    """A second node sends ``message`` (contact flag, force in N) at ``rate_hz``."""

    type: Literal["babble"]
    message: Literal["TACTILE_FRONT", "TACTILE_BACK"] = "TACTILE_FRONT"
    contact: bool = True
    force_n: float = Field(5.0, ge=-327.68, le=327.67)
    rate_hz: float = Field(100.0, gt=0, le=1000)


AnyCanFault = DropCfg | StuckCfg | BusOffCfg | ErrorFramesCfg | BabbleCfg
CanFaultCfg = Annotated[AnyCanFault, Field(discriminator="type")]


@dataclass
class CanFault:
    """One declared CAN fault in a run: its state (sim us, -1 = not yet) and the evidence counters."""

    cfg: AnyCanFault
    label: str
    active: bool = False
    started_us: int = -1
    ended_us: int = -1
    counters: dict[str, int] = field(default_factory=dict)
    held: dict[int, can.Message] = field(default_factory=dict)  # stuck: frame id -> frozen frame
    next_us: int = 0  # error_frames / babble: next send time (sim us)
    babble_counter: int = 0

    def count(self, key: str, n: int = 1) -> None:
        """Add ``n`` to counter ``key``."""
        self.counters[key] = self.counters.get(key, 0) + n

    def as_dict(self) -> dict[str, object]:
        """State for /log and the recording's metadata (times in sim s, None when not yet)."""
        return {
            "fault": self.label,
            "type": self.cfg.type,
            "started_s": self.started_us / 1e6 if self.started_us >= 0 else None,
            "ended_s": self.ended_us / 1e6 if self.ended_us >= 0 else None,
            "counters": dict(self.counters),
        }


class CanFaults:
    """The CAN faults of a run: trigger/end bookkeeping per step, and the frame filter for the harness node.

    :meth:`filter` decides what the harness's node actually sends; :meth:`disturb` returns the frames
    the second node (babbler, error frames) sends this step.
    """

    def __init__(self, cfgs: list[AnyCanFault], seed: int) -> None:
        import numpy as np

        self.faults = [CanFault(c, c.name or f"can:{c.type}#{i}") for i, c in enumerate(cfgs)]
        self.rng = np.random.default_rng([seed, 0xCA4])
        self._last: dict[int, can.Message] = {}  # frame id -> last frame the harness node sent
        self.needs_second_node = any(c.type in ("babble", "error_frames") for c in cfgs)

    def _due(self, f: CanFault, plant: Plant) -> bool:
        trig = f.cfg.trigger
        if isinstance(trig, AtTime):
            return plant.t_us >= int(round(trig.t_s * 1e6))
        truth = plant.truth()
        if isinstance(trig, OnContact):
            return truth.contact
        return truth.x_surface is not None and -truth.x_surface < trig.below_m

    def step(self, plant: Plant) -> list[tuple[CanFault, str]]:
        """Start/stop faults at the plant's current time; returns (fault, "started"/"ended") events."""
        t = plant.t_us
        events: list[tuple[CanFault, str]] = []
        for f in self.faults:
            if f.started_us < 0:
                if self._due(f, plant):
                    f.active, f.started_us, f.next_us = True, t, t
                    if isinstance(f.cfg, StuckCfg):
                        from hil.links.can import load_database

                        ids = {load_database().get_message_by_name(m).frame_id for m in f.cfg.messages}
                        f.held = {i: m for i, m in self._last.items() if i in ids}
                    events.append((f, "started"))
            elif (
                f.active
                and isinstance(f.cfg.end, ForDuration)
                and t >= f.started_us + int(round(f.cfg.end.s * 1e6))
            ):
                f.active, f.ended_us = False, t
                events.append((f, "ended"))
        return events

    def filter(self, msg: can.Message, name: str) -> can.Message | None:
        """The frame the harness's node puts on the bus instead of ``msg`` (DBC message ``name``), or None."""
        import can

        out: can.Message | None = msg
        for f in self.faults:
            if not f.active or out is None:
                continue
            cfg = f.cfg
            if isinstance(cfg, BusOffCfg):
                f.count("frames_suppressed")
                out = None
            elif isinstance(cfg, DropCfg) and name in cfg.messages:
                if self.rng.random() < cfg.rate:
                    f.count("frames_suppressed")
                    out = None
            elif isinstance(cfg, StuckCfg) and name in cfg.messages:
                held = f.held.get(out.arbitration_id)
                if held is None:
                    f.held[out.arbitration_id] = out  # nothing sent before: freeze at this one
                else:
                    f.count("frames_altered")
                    out = can.Message(
                        arbitration_id=held.arbitration_id,
                        is_extended_id=held.is_extended_id,
                        data=bytes(held.data),
                        dlc=held.dlc,
                    )
        if out is not None:
            self._last[out.arbitration_id] = out
        return out

    def disturb(self, t_us: int) -> list[can.Message]:
        """Frames the second node sends at ``t_us`` (sim us): babble on a tactile ID, error frames."""
        import can

        from hil.links.can import TACTILE_MESSAGES, encode_tactile

        out: list[can.Message] = []
        for f in self.faults:
            cfg = f.cfg
            if not f.active or not isinstance(cfg, BabbleCfg | ErrorFramesCfg) or t_us < f.next_us:
                continue
            f.next_us += int(round(1e6 / cfg.rate_hz))
            if isinstance(cfg, BabbleCfg):
                pad = next(p for p, m in TACTILE_MESSAGES.items() if m == cfg.message)
                out.append(encode_tactile(pad, cfg.contact, cfg.force_n, t_us, counter=f.babble_counter))
                f.babble_counter = (f.babble_counter + 1) % 16
                f.count("frames_babbled")
            else:
                out.append(
                    can.Message(
                        arbitration_id=ERROR_FRAME_ID,
                        is_extended_id=True,
                        is_error_frame=True,
                        dlc=8,
                        data=bytes(8),
                    )
                )
                f.count("error_frames_sent")
        return out

    def states(self) -> list[dict[str, object]]:
        """Every fault's state and counters."""
        return [f.as_dict() for f in self.faults]
