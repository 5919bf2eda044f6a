"""CAN faults: frame drop, stuck frame, bus-off, error frames, a second node babbling on an ID.

Declared in the scenario's ``faults:`` list like every other fault (target ``can``; trigger and end from
:mod:`faults.spec`), started and ended by the fault engine, reported on ``/fault/state`` and counted by
``fault_took_effect``. They sit between the harness's CAN node (``hil.can_bridge``) and its bus:

    faults:
      - {target: can, type: bus_off, trigger: {kind: mode, to: contact}, end: {kind: duration, s: 0.5}}
      - {target: can, type: drop, params: {messages: [TACTILE_FRONT], rate: 0.5}, trigger: {kind: time, t_s: 2}}
      - {target: can, type: stuck, params: {messages: [TACTILE_FRONT, TACTILE_BACK]}, trigger: {kind: time, t_s: 3}}
      - {target: can, type: error_frames, params: {rate_hz: 100}, trigger: {kind: time, t_s: 3}}
      - {target: can, type: babble, params: {message: TACTILE_FRONT, contact: true, force_n: 5.0},
         trigger: {kind: time, t_s: 1}}

| type         | effect                                                                 | counter           |
|--------------|------------------------------------------------------------------------|-------------------|
| drop         | each frame of ``messages`` lost with probability ``rate`` (seeded)     | frames_suppressed |
| stuck        | each of ``messages`` frozen at the last bytes sent before the fault    | frames_altered    |
| bus_off      | the harness's node sends nothing at all (HIL_TIME included)            | frames_suppressed |
| error_frames | a second node puts error frames on the bus at ``rate_hz``              | error_frames_sent |
| babble       | a second node sends ``message`` at ``rate_hz`` (contact flag, force)   | frames_babbled    |
"""

from __future__ import annotations

import can
import numpy as np

from faults.base import Fault, RunView
from faults.spec import FaultSpec
from hil.links.can import TACTILE_MESSAGES, encode_tactile

__all__ = ["CAN_FAULTS", "CanFault", "CanFaultSet", "ERROR_FRAME_ID"]

#: Arbitration id of the injected error frames: the error class CAN_ERR_PROT (protocol violation) of
#: SocketCAN, without its CAN_ERR_FLAG bit (python-can keeps only the 29-bit id).
ERROR_FRAME_ID = 0x00000080


class CanFault(Fault):
    """Base of the CAN faults: what the harness's node sends (:meth:`filter`) and what a second node adds
    (:meth:`disturb`) while active."""

    EFFECT_KEYS = ("frames_suppressed",)
    second_node = False  # needs a second node on the bus

    def __init__(self, spec: FaultSpec, name: str, rng: np.random.Generator) -> None:
        super().__init__(spec, name, rng)
        self.next_us = 0

    def on_start(self, runner: RunView, t_us: int) -> None:
        self.next_us = t_us

    def filter(self, msg: can.Message, name: str, last: dict[int, can.Message]) -> can.Message | None:
        """The frame the harness's node sends instead of ``msg`` (DBC ``name``); ``last``: the frame last
        sent per id."""
        return msg

    def disturb(self, t_us: int) -> list[can.Message]:
        """Frames the second node sends at ``t_us``."""
        return []


class Drop(CanFault):
    def filter(self, msg: can.Message, name: str, last: dict[int, can.Message]) -> can.Message | None:
        if name in self.params.messages and self.rng.random() < self.params.rate:
            self.count("frames_suppressed")
            return None
        return msg


class BusOff(CanFault):
    def filter(self, msg: can.Message, name: str, last: dict[int, can.Message]) -> can.Message | None:
        self.count("frames_suppressed")
        return None


class Stuck(CanFault):
    EFFECT_KEYS = ("frames_altered",)

    def __init__(self, spec: FaultSpec, name: str, rng: np.random.Generator) -> None:
        super().__init__(spec, name, rng)
        self.held: dict[int, can.Message] = {}

    def on_start(self, runner: RunView, t_us: int) -> None:
        super().on_start(runner, t_us)
        self.held = {}

    def filter(self, msg: can.Message, name: str, last: dict[int, can.Message]) -> can.Message | None:
        if name not in self.params.messages:
            return msg
        held = self.held.get(msg.arbitration_id)
        if held is None:
            # the last frame sent before the fault (or this one, when none was)
            self.held[msg.arbitration_id] = last.get(msg.arbitration_id, msg)
            held = self.held[msg.arbitration_id]
            if held is msg:
                return msg
        self.count("frames_altered")
        return can.Message(
            arbitration_id=held.arbitration_id,
            is_extended_id=held.is_extended_id,
            data=bytes(held.data),
            dlc=held.dlc,
        )


class ErrorFrames(CanFault):
    EFFECT_KEYS = ("error_frames_sent",)
    second_node = True

    def disturb(self, t_us: int) -> list[can.Message]:
        if t_us < self.next_us:
            return []
        self.next_us += int(round(1e6 / self.params.rate_hz))
        self.count("error_frames_sent")
        return [
            can.Message(
                arbitration_id=ERROR_FRAME_ID, is_extended_id=True, is_error_frame=True, dlc=8, data=bytes(8)
            )
        ]


class Babble(CanFault):
    EFFECT_KEYS = ("frames_babbled",)
    second_node = True

    def __init__(self, spec: FaultSpec, name: str, rng: np.random.Generator) -> None:
        super().__init__(spec, name, rng)
        self.counter = 0

    def disturb(self, t_us: int) -> list[can.Message]:
        p = self.params
        if t_us < self.next_us:
            return []
        self.next_us += int(round(1e6 / p.rate_hz))
        pad = next(k for k, m in TACTILE_MESSAGES.items() if m == p.message)
        msg = encode_tactile(pad, p.contact, p.force_n, t_us, counter=self.counter)
        self.counter = (self.counter + 1) % 16
        self.count("frames_babbled")
        return [msg]


CAN_FAULTS: dict[str, type[CanFault]] = {
    "drop": Drop,
    "stuck": Stuck,
    "bus_off": BusOff,
    "error_frames": ErrorFrames,
    "babble": Babble,
}


class CanFaultSet:
    """The CAN faults of a run as the harness's CAN node sees them: a filter on its frames and the second
    node's frames per step. The engine starts and stops them; this only applies the active ones."""

    def __init__(self, faults: list[CanFault]) -> None:
        self.faults = faults
        self._last: dict[int, can.Message] = {}  # frame id -> last frame the harness node sent
        self.needs_second_node = any(f.second_node for f in faults)

    def filter(self, msg: can.Message, name: str) -> can.Message | None:
        """The frame the harness's node puts on the bus instead of ``msg`` (DBC message ``name``), or None."""
        out: can.Message | None = msg
        for f in self.faults:
            if f.active and out is not None:
                out = f.filter(out, name, self._last)
        if out is not None:
            self._last[out.arbitration_id] = out
        return out

    def disturb(self, t_us: int) -> list[can.Message]:
        """Frames the second node sends at ``t_us`` (sim us)."""
        out: list[can.Message] = []
        for f in self.faults:
            if f.active:
                out.extend(f.disturb(t_us))
        return out
