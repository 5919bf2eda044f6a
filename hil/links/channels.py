"""Sensor channels and their frames: what a channel hands its link (MAVLink or CAN) and what a fault
between the two may drop or alter."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["CHANNELS", "SensorFrame"]

CHANNELS = ("attitude", "imu", "mocap", "tactile")


@dataclass
class SensorFrame:
    """One sensor sample as it goes on the wire: channel name, sim time (us), values (NED/FRD, SI)."""

    channel: str
    t_us: int
    data: dict[str, np.ndarray] = field(default_factory=dict)
