"""Scenario ``links:`` section: which sensor channel goes over which link, and the CAN bus to use.

    links:
      route: {tactile: can}          # attitude, imu, mocap stay on mavlink (the default)
      can: {interface: udp_multicast, channel: "ff01::1:aeb1", port: 0}

``port: 0`` picks a free port per run (the harness opens the bus, then hands interface, channel and
port to the controller in its config JSON). ``virtual`` is an in-process bus: the controller is a
separate process, so a run that routes a channel over ``virtual`` is refused at start. Channel to CAN
frames (DBC ``aerial_hil.dbc``):

| channel  | CAN frames                              |
|----------|-----------------------------------------|
| attitude | ANGULAR_RATE, then ATTITUDE (same time) |
| imu      | ACCEL (+ ANGULAR_RATE when attitude is not on CAN) |
| mocap    | MOCAP_POSITION + MOCAP_POSITION_Z       |
| tactile  | TACTILE_FRONT, TACTILE_BACK             |

Every physics step that puts frames on CAN starts with HIL_TIME (the unwrap reference).
CAN faults are faults like any other (``faults:``, target ``can``; :mod:`faults.can`).
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

# hil.links.can (python-can, cantools: ~1 s) is imported inside the two functions that need it, so a
# scenario loads without it.

CHANNELS = ("attitude", "imu", "mocap", "tactile")
#: Tactile older than this (sim s) is "contact unknown", which the node treats as no contact.
TACTILE_TIMEOUT_S = 0.05


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class RouteCfg(_Model):
    """Link per sensor channel: ``mavlink`` (default) or ``can``."""

    attitude: Literal["mavlink", "can"] = "mavlink"
    imu: Literal["mavlink", "can"] = "mavlink"
    mocap: Literal["mavlink", "can"] = "mavlink"
    tactile: Literal["mavlink", "can"] = "mavlink"


class CanBusCfg(_Model):
    """The CAN bus: python-can interface, channel (udp_multicast: an ff01:: group; socketcan: e.g.
    vcan0; virtual: a name) and, for udp_multicast, the UDP port (0 = a free port per run)."""

    interface: Literal["udp_multicast", "virtual", "socketcan"] = "udp_multicast"
    channel: str | None = None
    port: int = Field(default=0, ge=0, le=65535)

    @model_validator(mode="after")
    def _group(self) -> CanBusCfg:
        if self.interface == "udp_multicast":
            if self.channel is not None:  # the default group is valid: the model's default skips the import
                from hil.links.can import check_group

                check_group(self.channel)
        elif self.port:
            raise ValueError(f"port is for udp_multicast only (interface {self.interface})")
        return self

    def resolved_channel(self) -> str:
        """The channel with the interface's default filled in."""
        if self.channel is not None:
            return self.channel
        from hil.links.can import DEFAULT_GROUP

        return {"udp_multicast": DEFAULT_GROUP, "virtual": "aerial-hil", "socketcan": "vcan0"}[self.interface]


class LinksCfg(_Model):
    """The plant's MAVLink link URL (``hil.links.link``; ``hil run --link`` overrides it), per-channel
    routing, the CAN bus, and the link profile: ``native`` (the harness's lockstep protocol) or
    ``px4-offboard`` (the plant side behaves as PX4 for an offboard application; hil.px4)."""

    mavlink: str = "udp:127.0.0.1:0"
    profile: Literal["native", "px4-offboard"] = "native"
    route: RouteCfg = RouteCfg()
    can: CanBusCfg = CanBusCfg()

    @field_validator("mavlink")
    @classmethod
    def _url(cls, v: str) -> str:
        from hil.links.link import parse_url  # pymavlink (~0.1 s): only for a scenario that names a URL

        parse_url(v)
        return v

    def can_channels(self) -> tuple[str, ...]:
        """Sensor channels routed over CAN."""
        return tuple(c for c in CHANNELS if getattr(self.route, c) == "can")


class NoStaleContactClaim(_Model):
    """The controller never reports contact (``mode_lon`` = PI in /ctrl/internal) at a tick when the
    newest tactile frame the harness delivered to it (MAVLink or CAN, after faults) is older than
    ``max_age_s`` (sim s). Measured: such ticks; bound ``max`` (0)."""

    type: Literal["no_stale_contact_claim"]
    name: str | None = None
    max_age_s: float = Field(TACTILE_TIMEOUT_S, gt=0)
    max: int = Field(0, ge=0)

    @field_validator("max_age_s")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError("max_age_s must be finite")
        return v
