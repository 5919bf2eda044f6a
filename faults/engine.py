"""The fault engine: turns a scenario's ``faults:`` (and ground-station INJECT_FAILUREs) into what each
frame, link, actuator, the world and the controller process suffer during one run.

It sees the run through :class:`faults.base.RunView` only; the runner calls it:

- :meth:`FaultEngine.step` once per physics step, before the frames of that step are published: triggers
  and ends are evaluated on the plant's truth, actuator/world/latency faults act;
- :meth:`FaultEngine.frame` between a sensor channel and its link (sensor faults change or suppress
  frames), :meth:`FaultEngine.link_bytes` between the plant and its MAVLink link (link faults);
- :meth:`FaultEngine.wait` while lockstep waits for the controller (a hung controller's wall-clock end);
- :meth:`FaultEngine.rx` on each frame from the controller (estimator error from /ctrl/internal);
- :meth:`FaultEngine.end` once the run is over: running faults are ended ("run ended") and summarised.

Every start and end goes to ``/fault/state`` with sim time, target, type and effect counters; the
records and the estimator-error samples stay in memory (``FaultEvidence``, on ``runner.trace.faults``)
for the checks of ``hil.fault_checks``. Each fault draws from its own generator seeded by (run seed,
fault index), so faults never perturb the sensor noise and a run stays deterministic per seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from faults import spec as fs
from faults.actuator import ACTUATOR_FAULTS
from faults.base import Fault, FaultRecord, RunView
from faults.can import CAN_FAULTS, CanFault, CanFaultSet
from faults.link import LINK_FAULTS, TICK_MSGID, LinkFault
from faults.process import PROCESS_FAULTS
from faults.sensor import SENSOR_FAULTS, SensorFault
from faults.triggers import EndState, StepContext, TriggerState
from faults.units import map_failure, name_of
from faults.world import WORLD_FAULTS
from hil.links import protocol
from hil.links.frames import world_to_ned

if TYPE_CHECKING:
    from hil.links.channels import SensorFrame
    from hil.links.udp import Received

_CLASSES: dict[str, dict[str, type[Fault]]] = {
    "sensor": dict(SENSOR_FAULTS),
    "link": dict(LINK_FAULTS),
    "rotor": ACTUATOR_FAULTS,
    "world": WORLD_FAULTS,
    "controller": PROCESS_FAULTS,
    "can": dict(CAN_FAULTS),
}


@dataclass
class FaultEvidence:
    """What the fault checks read: every fault's record, and the estimator's position error samples
    (sim time s, |est - truth| m, CoG, from /ctrl/internal est_x/y/z against the truth at the tick)."""

    records: list[FaultRecord] = field(default_factory=list)
    est_t: list[float] = field(default_factory=list)
    est_err: list[float] = field(default_factory=list)

    def find(self, name: str) -> FaultRecord | None:
        """The record of fault ``name``."""
        return next((r for r in self.records if r.name == name), None)

    def with_implicit_checks(self, checks: list[Any]) -> list[Any]:
        """``checks`` plus a fault_took_effect check when the run had faults and none is listed."""
        if self.records and not any(isinstance(c, fs.FaultTookEffect) for c in checks):
            return [*checks, fs.FaultTookEffect(type="fault_took_effect")]
        return checks


@dataclass
class _Slot:
    fault: Fault
    trigger: TriggerState
    end: EndState


class FaultEngine:
    """Runs the faults of one run; construct it with the runner, before :meth:`hil.runner.Runner.run`."""

    def __init__(self, runner: RunView, specs: list[fs.FaultSpec]) -> None:
        self.runner = runner
        self.evidence = FaultEvidence()
        self.slots: list[_Slot] = []
        self._by_channel: dict[str, list[SensorFault]] = {}
        self._links: list[LinkFault] = []
        self._has_world = False
        self._isolate = False
        self._runtime = 0
        for spec in specs:
            self.add(spec)
        runner.trace.faults = self.evidence
        # the CAN node's view of the CAN faults (hil.can_bridge applies them to its frames)
        self.can = CanFaultSet([s.fault for s in self.slots if isinstance(s.fault, CanFault)])

    # -- building ------------------------------------------------------------------------------------
    def add(self, spec: fs.FaultSpec, name: str | None = None) -> _Slot:
        """Add a fault (declared, or injected at run time); returns its slot."""
        index = len(self.slots)
        label = name or spec.label(index)
        if any(s.fault.record.name == label for s in self.slots):
            label = f"{label}#{index}"
        rng = np.random.default_rng(np.random.SeedSequence([self.runner.seed & 0xFFFFFFFF, 0xFA17, index]))
        cls = _CLASSES[fs.target_kind(spec.target)][spec.type]
        fault = cls(spec, label, rng)
        trigger = TriggerState(spec.trigger, rng)
        slot = _Slot(fault, trigger, EndState(spec.end, wall=spec.type == "hang"))
        fault.record.trigger = trigger.describe()
        fault.record.skipped = trigger.skipped
        self.slots.append(slot)
        self.evidence.records.append(fault.record)
        if isinstance(fault, SensorFault):
            self._by_channel.setdefault(spec.target, []).append(fault)
        elif isinstance(fault, LinkFault):
            if self.runner.lockstep:
                fault.spared = frozenset({TICK_MSGID})
            self._links.append(fault)
        if fault.kind == "world":
            self._has_world = True
        return slot

    # -- the hooks -------------------------------------------------------------------------------------
    def _write(self, event: str, fault: Fault, t_us: int) -> None:
        self.runner.fault_state(t_us, {"event": event, "t_s": t_us / 1e6, **fault.record.as_dict()})

    def _start(self, slot: _Slot, t_us: int) -> None:
        f = slot.fault
        f.start(self.runner, t_us)
        self._write("start", f, t_us)
        self.runner.log(
            "warning", f"fault {f.record.name} started: {f.spec.target} {f.spec.type} ({f.record.trigger})"
        )

    def _stop(self, slot: _Slot, t_us: int, reason: str) -> None:
        f = slot.fault
        f.stop(self.runner, t_us, reason)
        self._write("end", f, t_us)
        counters = ", ".join(f"{k}={v:g}" for k, v in f.record.counters.items())
        self.runner.log("info", f"fault {f.record.name} ended ({reason}): {counters}")

    def step(self, runner: RunView) -> None:
        if not self.slots:
            return  # the hot path of a run without faults: one call, nothing else
        t = runner.plant.t_us
        ctx = StepContext(runner, t)
        if self._has_world:
            runner.plant.external_force[:] = 0.0
        for slot in self.slots:
            f = slot.fault
            if f.active:
                reason = slot.end.reason(ctx, f.start_us)
                if reason:
                    self._stop(slot, t, reason)
            elif not f.record.started and slot.trigger.fires(ctx):
                self._start(slot, t)
            if f.wants_step:
                f.step(runner, t)

    def wait(self, runner: RunView) -> None:
        for slot in self.slots:
            if slot.fault.active and slot.fault.wall_expired():
                self._stop(slot, runner.plant.t_us, "duration (wall clock)")

    def frame(self, frame: SensorFrame) -> SensorFrame | None:
        faults = self._by_channel.get(frame.channel)
        if not faults:
            return frame
        for f in faults:
            f.watch(frame)
        out = frame
        for f in faults:
            if f.active:
                changed = f.frame(out)
                if changed is None:
                    return None
                out = changed
            elif f.record.ended:
                c = f.record.counters
                if "frames_after_end" not in c:
                    c["first_frame_after_end_s"] = frame.t_us / 1e6
                f.count("frames_after_end")
        return out

    def link_bytes(self, direction: str, data: bytes) -> bytes | None:
        link = self.runner.link
        if self._isolate and link is not None:
            link.flush()  # the altered frame before this one leaves in a datagram of its own
            self._isolate = False
        out = data
        for f in self._links:
            if f.active:
                changed = f.data(direction, out)
                if changed is None:
                    return None
                out = changed
        if out is not data and link is not None:
            # Altered bytes travel alone: a corrupted length field must not swallow the frames that share
            # its datagram (the spared lockstep tick among them).
            link.flush()
            self._isolate = True
        return out

    def rx(self, runner: RunView, frame: Received) -> None:
        msg = frame.msg
        if msg is None or msg.get_type() != "DEBUG_FLOAT_ARRAY" or msg.name != "CTRL":
            return
        d = protocol.decode_internals(msg)
        est = np.array([d.get("est_x", math.nan), d.get("est_y", math.nan), d.get("est_z", math.nan)])
        if not np.all(np.isfinite(est)):
            return
        tr = runner.trace
        i = int(round(int(msg.time_usec) / runner.truth_period_us))
        if not 0 <= i < len(tr.pos):
            return
        err = float(np.linalg.norm(est - world_to_ned(tr.pos[i])))
        self.evidence.est_t.append(tr.t[i])
        self.evidence.est_err.append(err)

    def end(self, runner: RunView) -> None:
        t = runner.plant.t_us
        for slot in self.slots:
            f = slot.fault
            if f.active:
                self._stop(slot, t, "run ended")
            self._write("summary", f, t)

    # -- ground-station injection -------------------------------------------------------------------------
    def inject(self, unit: int, failure_type: int, instance: int) -> int:
        """A MAV_CMD_INJECT_FAILURE: start (or clear) the matching fault; returns the MAV_RESULT."""
        what = f"{name_of('FAILURE_UNIT', unit)} {name_of('FAILURE_TYPE', failure_type)} instance {instance}"
        m = map_failure(unit, failure_type, instance)
        if m is None:
            self.runner.log("warning", f"INJECT_FAILURE {what}: unsupported here")
            return int(mavlink2.MAV_RESULT_UNSUPPORTED)
        if m.type is None:
            for slot in self.slots:
                if slot.fault.active and slot.fault.spec.target in m.targets:
                    slot.end.cleared = True
            self.runner.log("info", f"INJECT_FAILURE {what}: clearing faults of {', '.join(m.targets)}")
            return int(mavlink2.MAV_RESULT_ACCEPTED)
        for target in m.targets:
            waiting = next(
                (
                    s
                    for s in self.slots
                    if isinstance(s.trigger.spec, fs.Command)
                    and not s.fault.record.started
                    and s.fault.spec.target == target
                    and s.fault.spec.type == m.type
                ),
                None,
            )
            if waiting is None:
                self._runtime += 1
                spec = fs.FaultSpec(
                    target=target,
                    type=m.type,
                    trigger=fs.Command(kind="command"),
                    end=fs.ClearCommand(kind="command"),
                )
                waiting = self.add(spec, f"gcs{self._runtime}:{target}:{m.type}")
            waiting.trigger.commanded = True
        self.runner.log("info", f"INJECT_FAILURE {what}: {m.type} on {', '.join(m.targets)}")
        return int(mavlink2.MAV_RESULT_ACCEPTED)
