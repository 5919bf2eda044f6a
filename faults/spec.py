"""Fault declarations: what a scenario's ``faults:`` list holds, validated with pydantic.

A fault is a target (what suffers), a type (how), a trigger (when it starts), an end (when it stops) and
params (how much). Names follow MAVLink's FAILURE_TYPE vocabulary for sensors (off, stuck, garbage,
wrong, slow, delayed, intermittent; plus drift), then link, rotor, world and controller-process types.

    faults:
      - name: mocap_blackout
        target: mocap
        type: off
        trigger: {kind: distance, below_m: 0.4} # front pad 0.4 m from the surface (plant truth)
        end: {kind: contact}                   # until a pad touches

Units: SI, sim time in seconds; positions and offsets in the wire's NED/FRD frame, world forces in
the world frame (z up, x towards the surface). The check configurations that read fault evidence
(fault_took_effect, estimator_error, docked_within) live here too, so ``hil.scenario`` needs one import.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

SENSOR_TARGETS = ("attitude", "imu", "mocap", "tactile")
LINK_TARGETS = ("mavlink",)
ROTOR_TARGETS = ("rotor0", "rotor1", "rotor2", "rotor3")
TARGETS = (*SENSOR_TARGETS, *LINK_TARGETS, "can", *ROTOR_TARGETS, "world", "controller")

SENSOR_TYPES = ("off", "stuck", "garbage", "wrong", "slow", "delayed", "intermittent", "drift")
LINK_TYPES = ("loss", "burst", "latency", "corruption", "partition")
ROTOR_TYPES = ("thrust_loss",)
WORLD_TYPES = ("gust", "wall_turbulence")
CONTROLLER_TYPES = ("hang", "crash")
CAN_TYPES = ("drop", "stuck", "bus_off", "error_frames", "babble")
#: the sensor frames of the DBC (hil/links/aerial_hil.dbc) a CAN fault may name
CAN_SENSOR_MESSAGES = (
    "TACTILE_FRONT",
    "TACTILE_BACK",
    "ATTITUDE",
    "ANGULAR_RATE",
    "ACCEL",
    "MOCAP_POSITION",
    "MOCAP_POSITION_Z",
)
CanMessage = Literal[
    "TACTILE_FRONT", "TACTILE_BACK", "ATTITUDE", "ANGULAR_RATE", "ACCEL", "MOCAP_POSITION", "MOCAP_POSITION_Z"
]


def target_kind(target: str) -> str:
    """The family of ``target``: sensor, link, rotor, world or controller."""
    if target in SENSOR_TARGETS:
        return "sensor"
    if target in LINK_TARGETS:
        return "link"
    if target in ROTOR_TARGETS:
        return "rotor"
    return target  # world, controller, can


TYPES_BY_KIND: dict[str, tuple[str, ...]] = {
    "sensor": SENSOR_TYPES,
    "link": LINK_TYPES,
    "rotor": ROTOR_TYPES,
    "world": WORLD_TYPES,
    "controller": CONTROLLER_TYPES,
    "can": CAN_TYPES,
}


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# -- params, one model per type ---------------------------------------------------------------------
class NoParams(_Model):
    """off, stuck, partition, crash: nothing to set."""


class GarbageParams(_Model):
    """Every value replaced by a uniform draw in [-amplitude, amplitude] (quaternions: random unit)."""

    amplitude: float = Field(10.0, gt=0)


class WrongParams(_Model):
    """Plausible but wrong: ``value * scale + offset`` on the channel's main field (mocap/attitude: NED
    position m / Euler rad; imu: specific force m/s^2; tactile: [front, back] N)."""

    offset: tuple[float, ...] = (0.5, 0.0, 0.0)
    scale: float = 1.0


class SlowParams(_Model):
    """Frames published at ``rate_hz`` instead of the channel's rate (the rest suppressed)."""

    rate_hz: float = Field(10.0, gt=0)


class DelayedParams(_Model):
    """Each frame arrives ``delay_s`` late, with its original time stamp (granularity: the channel period)."""

    delay_s: float = Field(0.1, gt=0)


class IntermittentParams(_Model):
    """Each frame dropped with probability ``drop_p`` (seeded)."""

    drop_p: float = Field(0.5, gt=0, le=1)


class DriftParams(_Model):
    """A bias on the main field growing at ``rate`` per second from the fault's start (units as WrongParams)."""

    rate: tuple[float, ...] = (0.05, 0.0, 0.0)


class LossParams(_Model):
    """Each plant->ctrl frame dropped with probability ``rate``."""

    rate: float = Field(0.1, gt=0, le=1)


class BurstParams(_Model):
    """Gilbert-Elliott loss: per frame, good->bad with ``p_enter``, bad->good with ``p_exit``; bad drops."""

    p_enter: float = Field(0.02, gt=0, le=1)
    p_exit: float = Field(0.2, gt=0, le=1)


class LatencyParams(_Model):
    """Frames held ``delay_s`` (+ uniform jitter in [0, ``jitter_s``]) of sim time, then sent."""

    delay_s: float = Field(0.05, gt=0)
    jitter_s: float = Field(0.0, ge=0)


class CorruptionParams(_Model):
    """Each byte of a plant->ctrl frame replaced by a random other value with probability ``byte_rate``."""

    byte_rate: float = Field(0.01, gt=0, le=1)


class ThrustLossParams(_Model):
    """The rotor delivers (1 - ``fraction``) of its thrust."""

    fraction: float = Field(1.0, gt=0, le=1)


class GustParams(_Model):
    """A world-frame force (N) ramped in over ``rise_s``."""

    force_n: tuple[float, float, float] = (-1.0, 0.0, 0.0)
    rise_s: float = Field(0.1, ge=0)


class WallTurbulenceParams(_Model):
    """Repelling force near the surface (the paper's "repelling forces"): along -x (away from the wall)
    ``max_force_n * exp(-d / decay_m)`` for pad distance d < ``range_m``, plus white noise ``noise_n`` (1 sigma)
    on all three world axes."""

    max_force_n: float = Field(0.3, ge=0)
    decay_m: float = Field(0.1, gt=0)
    range_m: float = Field(0.5, gt=0)
    noise_n: float = Field(0.05, ge=0)


class HangParams(_Model):
    """SIGSTOP, then SIGCONT when the fault ends (a duration end counts wall seconds while stopped: a
    stopped controller stops lockstep sim time)."""


class CanDropParams(_Model):
    """Each frame of ``messages`` the harness's CAN node would send is lost with probability ``rate``
    (seeded); HIL_TIME is never dropped by this type (bus_off silences everything)."""

    messages: list[CanMessage] = list(CAN_SENSOR_MESSAGES)  # type: ignore[arg-type]
    rate: float = Field(1.0, gt=0, le=1)


class CanStuckParams(_Model):
    """The harness's node keeps sending, for each of ``messages``, the exact bytes of the last frame sent
    before the fault (counter and time_us frozen)."""

    messages: list[CanMessage] = ["TACTILE_FRONT", "TACTILE_BACK"]


class CanErrorFramesParams(_Model):
    """A second node on the bus puts error frames on it at ``rate_hz`` (sim time)."""

    rate_hz: float = Field(100.0, gt=0, le=1000)


class CanBabbleParams(_Model):
    """A second node sends ``message`` at ``rate_hz`` with the given contact flag and force (N), its own
    rolling counter and the current sim time."""

    message: Literal["TACTILE_FRONT", "TACTILE_BACK"] = "TACTILE_FRONT"
    contact: bool = True
    force_n: float = Field(5.0, ge=-327.68, le=327.67)
    rate_hz: float = Field(100.0, gt=0, le=1000)


PARAMS: dict[str, type[_Model]] = {
    "off": NoParams,
    "stuck": NoParams,
    "garbage": GarbageParams,
    "wrong": WrongParams,
    "slow": SlowParams,
    "delayed": DelayedParams,
    "intermittent": IntermittentParams,
    "drift": DriftParams,
    "loss": LossParams,
    "burst": BurstParams,
    "latency": LatencyParams,
    "corruption": CorruptionParams,
    "partition": NoParams,
    "thrust_loss": ThrustLossParams,
    "gust": GustParams,
    "wall_turbulence": WallTurbulenceParams,
    "hang": HangParams,
    "crash": NoParams,
    "drop": CanDropParams,
    "stuck_can": CanStuckParams,
    "bus_off": NoParams,
    "error_frames": CanErrorFramesParams,
    "babble": CanBabbleParams,
}


def params_model(target: str, type_: str) -> type[_Model]:
    """The params model of fault ``type_`` on ``target`` (``stuck`` on CAN freezes frames, not a sensor)."""
    if type_ == "stuck" and target_kind(target) == "can":
        return PARAMS["stuck_can"]
    return PARAMS[type_]


# -- triggers ------------------------------------------------------------------------------------------
class AtTime(_Model):
    """At sim time ``t_s``."""

    kind: Literal["time"]
    t_s: float = Field(ge=0)


class Distance(_Model):
    """When the front pad's distance to the surface (plant truth, m) drops below ``below_m``."""

    kind: Literal["distance"]
    below_m: float = Field(gt=0)


class ModeChange(_Model):
    """On the true contact mode changing ``to`` contact (a pad touches) or free (no pad touches)."""

    kind: Literal["mode"]
    to: Literal["contact", "free"] = "contact"


class Command(_Model):
    """On a MAV_CMD_INJECT_FAILURE from the ground station naming this fault's unit and type."""

    kind: Literal["command"]


class Random(_Model):
    """At a time drawn uniformly in [``from_s``, ``to_s``] from the run's seed; happens at all with
    ``probability``."""

    kind: Literal["random"]
    from_s: float = Field(0.0, ge=0)
    to_s: float = Field(gt=0)
    probability: float = Field(1.0, ge=0, le=1)

    @model_validator(mode="after")
    def _window(self) -> Random:
        if self.to_s < self.from_s:
            raise ValueError(f"random window: to_s {self.to_s} is before from_s {self.from_s}")
        return self


Trigger = Annotated[AtTime | Distance | ModeChange | Command | Random, Field(discriminator="kind")]


# -- ends ----------------------------------------------------------------------------------------------
class Duration(_Model):
    """``s`` seconds after the start (sim time; wall time for a controller hang)."""

    kind: Literal["duration"]
    s: float = Field(gt=0)


class ContactDetected(_Model):
    """When a pad touches the surface (plant truth touch force > 0)."""

    kind: Literal["contact"]


class ClearCommand(_Model):
    """On a MAV_CMD_INJECT_FAILURE with FAILURE_TYPE_OK for this fault's unit."""

    kind: Literal["command"]


class Never(_Model):
    """Lasts to the end of the run."""

    kind: Literal["never"]


End = Annotated[Duration | ContactDetected | ClearCommand | Never, Field(discriminator="kind")]


class FaultSpec(_Model):
    """One fault: ``target`` suffers ``type`` from ``trigger`` to ``end``, with ``params`` (see PARAMS)."""

    name: str | None = None
    target: str
    type: str
    trigger: Trigger
    end: End = Never(kind="never")
    params: dict[str, Any] = {}

    @field_validator("type", mode="before")
    @classmethod
    def _yaml_off(cls, v: Any) -> Any:
        return "off" if v is False else v  # YAML 1.1 reads a bare `off` as false

    @model_validator(mode="after")
    def _known(self) -> FaultSpec:
        if self.target not in TARGETS:
            raise ValueError(f"unknown fault target {self.target!r} (expected one of: {', '.join(TARGETS)})")
        valid = TYPES_BY_KIND[target_kind(self.target)]
        if self.type not in valid:
            raise ValueError(
                f"unknown fault type {self.type!r} for target {self.target!r} (expected one of: {', '.join(valid)})"
            )
        model = params_model(self.target, self.type)
        try:
            model.model_validate(self.params)
        except ValueError as exc:
            first = str(exc).splitlines()
            detail = " ".join(line.strip() for line in first[1:3]) if len(first) > 1 else str(exc)
            fields = ", ".join(model.model_fields) or "none"
            raise ValueError(f"params of {self.type}: {detail} (keys: {fields})") from None
        return self

    def parsed_params(self) -> Any:
        """The params validated into the type's model."""
        return params_model(self.target, self.type).model_validate(self.params)

    def label(self, index: int) -> str:
        """The fault's name, or ``target:type#index``."""
        return self.name or f"{self.target}:{self.type}#{index}"


# -- checks on fault evidence (evaluated by hil.fault_checks) -----------------------------------------------
class FaultTookEffect(_Model):
    """Every fault (or the one named ``fault``) that started changed something (frames suppressed, bytes
    altered, thrust removed, ...), and every declared fault started (unless its random draw skipped it).
    Added implicitly to a run with faults when not listed."""

    type: Literal["fault_took_effect"]
    name: str | None = None
    fault: str | None = None


class EstimatorError(_Model):
    """Largest |estimate - truth| of the CoG position (m, norm over xyz) from /ctrl/internal est_x/y/z
    over the window of fault ``fault`` (its start to its end)."""

    type: Literal["estimator_error"]
    name: str | None = None
    fault: str
    bound_m: float = Field(0.03, gt=0)


class DockedWithin(_Model):
    """Contact within ``within_s`` seconds after the ``after`` (start or end) of fault ``fault``."""

    type: Literal["docked_within"]
    name: str | None = None
    fault: str
    after: Literal["start", "end"] = "start"
    within_s: float = Field(gt=0)


FAULT_CHECKS = (FaultTookEffect, EstimatorError, DockedWithin)
